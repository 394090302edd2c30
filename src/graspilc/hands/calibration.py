"""Force calibration of the fingertip sensors: known weights, raw counts, a curve per finger.

The datasheet turns ADC counts into newtons with one curve for every FSR
(:func:`graspilc.hands.fsr.counts_to_force`); a real part is off that curve by tens of
percent (part-to-part spread of its resistance, a conductance not quite proportional to
force). Calibrating puts known weights on each fingertip (or presses it on a reference
scale), records the raw counts, and fits a curve per finger.

Model and why: the FSR's conductance G (the divider gives it from the counts,
``G = c / (R_m (c_max - c))``) is close to proportional to force (Interlink FSR 402
integration guide), and the datasheet draws resistance against force as a straight
line on log-log axes: a power law. So the curve is ``F = a G^b``, fitted by least
squares on ``log F = log a + b log G`` (equal weight to equal relative errors over the
range); b = 1 is the conductance proportional to force, and an unloaded FSR (an open
circuit, G = 0) reads 0 N. Two unknowns, so at least two weights above zero; more give
residuals (in N) that say how good the curve is, shown next to those of the best line
``F = a G`` (b = 1). Counts that do not rise with the weight, full-scale readings and an
exponent outside 0.3..3 are refused.

:class:`Calibration` is stored as JSON (``graspilc-calibration.json`` in the current
folder by default) and :class:`graspilc.hands.serial.SerialHand` converts counts with it
from then on.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from graspilc.atomicfile import written_atomically
from graspilc.errors import DataError, HandError
from graspilc.hands.base import FINGERS, Fault, Hand, Reading
from graspilc.hands.fsr import DEFAULT_FSR, FsrSpec, counts_to_force
from graspilc.hands.protocol import MAX_DITHER_COUNTS
from graspilc.readfile import read_json

__all__ = [
    "DEFAULT_CALIBRATION_PATH",
    "MODEL",
    "DEFAULT_WEIGHTS_N",
    "SAMPLES_PER_WEIGHT",
    "FORMAT_VERSION",
    "MAX_DEADBAND_US",
    "conductance_us",
    "Point",
    "FingerCurve",
    "fit_curve",
    "Calibration",
    "load_calibration",
    "default_calibration",
    "Place",
    "record_counts",
    "calibrate",
    "WeightBench",
]

Array = npt.NDArray[np.float64]
DEFAULT_CALIBRATION_PATH = Path("graspilc-calibration.json")
"""Where ``graspilc hand calibrate`` writes and the serial backend looks for it."""
MODEL = "F = a*G^b, G = FSR conductance (uS), least squares on log F = log a + b log G"
"""The calibration curve, as stored with it."""
DEFAULT_WEIGHTS_N: tuple[float, ...] = (0.0, 0.98, 1.96, 4.9, 9.81, 14.7)
"""0, 100 g, 200 g, 500 g, 1 kg and 1.5 kg: weights most labs have (N)."""
SAMPLES_PER_WEIGHT = 20
"""Readings averaged per weight (1.1 s at the board's period)."""
FORMAT_VERSION = 1


def conductance_us(counts: npt.ArrayLike, spec: FsrSpec = DEFAULT_FSR) -> Array:
    """FSR conductance (µS) from ADC counts through the divider; inf at full counts."""
    c = np.asarray(counts, dtype=float)
    with np.errstate(divide="ignore"):
        return 1e6 * c / (spec.divider_ohm * (spec.max_counts - c))


@dataclass(frozen=True)
class Point:
    """One weight on one fingertip: what was put there and what the sensor read."""

    force_n: float
    counts_mean: float
    counts_std: float
    fitted_n: float
    datasheet_n: float

    @property
    def residual_n(self) -> float:
        """Fitted minus applied force (N)."""
        return self.fitted_n - self.force_n


@dataclass(frozen=True)
class FingerCurve:
    """The calibration curve of one fingertip: ``F = a G^b`` (F in N, G in µS).

    Attributes
    ----------
    finger : str
        Name of :data:`FINGERS`.
    a_n : float
        Force at a conductance of 1 µS (N).
    b : float
        Exponent (1: conductance proportional to force).
    points : tuple of Point
        The weights it was fitted on, with their residuals.
    linear_rms_n : float
        RMS residual of the best line ``F = a G`` (b = 1) on the same points (N).
    """

    finger: str
    a_n: float
    b: float
    points: tuple[Point, ...]
    linear_rms_n: float

    @property
    def rms_residual_n(self) -> float:
        """RMS of the fit's residuals (N)."""
        return float(np.sqrt(np.mean([p.residual_n**2 for p in self.points])))

    def force_n(self, counts: npt.ArrayLike, spec: FsrSpec = DEFAULT_FSR) -> Array:
        """Force (N) from counts, in ``[0, spec.full_scale_n]``."""
        g = conductance_us(counts, spec)
        with np.errstate(over="ignore", invalid="ignore"):
            f = self.a_n * g**self.b
        f = np.where(np.asarray(counts) >= spec.max_counts, spec.full_scale_n, f)
        return np.clip(np.nan_to_num(f, nan=0.0), 0.0, spec.full_scale_n)


def fit_curve(
    finger: str,
    force_n: npt.ArrayLike,
    counts: npt.ArrayLike,
    counts_std: npt.ArrayLike | None = None,
    spec: FsrSpec = DEFAULT_FSR,
) -> FingerCurve:
    """Fit ``F = a G^b`` to known forces and their mean counts.

    Raises
    ------
    DataError
        Fewer than two loaded points, counts at full scale, counts that do not rise with
        the force, or an exponent outside 0.3..3.
    """
    f = np.asarray(force_n, dtype=float)
    c = np.asarray(counts, dtype=float)
    sd = np.zeros_like(c) if counts_std is None else np.asarray(counts_std, dtype=float)
    if f.shape != c.shape or f.ndim != 1:
        raise DataError(f"{finger}: expected one count per force, found {f.shape} and {c.shape}")
    loaded = f > 0
    if np.count_nonzero(loaded) < 2:
        raise DataError(
            f"{finger}: expected at least two weights above 0 N to fit a and b, found "
            f"{np.count_nonzero(loaded)}; add weights (e.g. --weights 0,1,2,5,10)"
        )
    if np.any(c >= spec.max_counts):
        raise DataError(
            f"{finger}: a weight of {f[c >= spec.max_counts].max():g} N reads full scale "
            f"({spec.max_counts} counts), beyond the sensor's range; use lighter weights"
        )
    order = np.argsort(f)
    if np.any(np.diff(c[order]) <= 0) or np.any(c[loaded] <= 0):
        raise DataError(
            f"{finger}: expected counts rising with the weight, found {c[order].round(1).tolist()} "
            f"for {f[order].tolist()} N; is the weight resting on the pad alone?"
        )
    g = conductance_us(c, spec)
    b, log_a = np.polyfit(np.log(g[loaded]), np.log(f[loaded]), 1)
    if not 0.3 <= b <= 3.0:
        raise DataError(
            f"{finger}: the fitted exponent b = {b:.3g} is outside 0.3..3: these counts are "
            "not an FSR's; check the wiring and repeat with the weights centred on the pad"
        )
    a = float(np.exp(log_a))
    line = float(g @ f / (g @ g))
    fitted = a * g**b
    datasheet = counts_to_force(np.rint(c).astype(np.int64), spec)
    points = tuple(
        Point(float(fi), float(ci), float(si), float(yi), float(di))
        for fi, ci, si, yi, di in zip(f, c, sd, fitted, datasheet, strict=True)
    )
    return FingerCurve(finger, a, float(b), points, float(np.sqrt(np.mean((line * g - f) ** 2))))


@dataclass(frozen=True)
class Calibration:
    """The calibration curves of a hand's fingertips (fingers left out use the datasheet),
    and the servo dead bands ``graspilc hand deadband`` measured (us, by finger): the
    pulse dither the board is given (:meth:`dither_us`)."""

    curves: Mapping[str, FingerCurve]
    spec: FsrSpec = DEFAULT_FSR
    created: str = ""
    source: str = ""
    model: str = MODEL
    meta: Mapping[str, Any] = field(default_factory=dict)
    deadband_us: Mapping[str, float] = field(default_factory=dict)

    def dither_us(self, default_us: npt.ArrayLike) -> Array:
        """Each finger's pulse dither (us): its measured dead band, to the board's 0.5 us
        step and at most the largest dither the board takes
        (:data:`~graspilc.hands.protocol.MAX_DITHER_COUNTS`), or ``default_us`` where none
        was."""
        out = np.array(np.broadcast_to(np.asarray(default_us, dtype=float), len(FINGERS)))
        for i, finger in enumerate(FINGERS):
            if finger in self.deadband_us:
                counts = min(round(2.0 * self.deadband_us[finger]), MAX_DITHER_COUNTS)
                out[i] = counts / 2.0
        return out

    def force_n(self, counts: npt.ArrayLike) -> Array:
        """Forces (N) of a reading's counts, one per finger of :data:`FINGERS`."""
        c = np.asarray(counts)
        out = counts_to_force(c, self.spec)
        for i, finger in enumerate(FINGERS):
            if finger in self.curves:
                out[i] = self.curves[finger].force_n(c[i], self.spec)
        return out

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready, as stored."""
        return {
            "format": FORMAT_VERSION,
            "model": self.model,
            "created": self.created,
            "source": self.source,
            "spec": asdict(self.spec),
            "meta": dict(self.meta),
            "fingers": {
                name: {
                    "a_n": c.a_n,
                    "b": c.b,
                    "rms_residual_n": c.rms_residual_n,
                    "linear_rms_n": c.linear_rms_n,
                    "points": [asdict(p) | {"residual_n": p.residual_n} for p in c.points],
                }
                for name, c in self.curves.items()
            },
            "deadband_us": dict(self.deadband_us),
        }

    def save(self, path: str | Path = DEFAULT_CALIBRATION_PATH) -> Path:
        """Write the calibration as JSON; returns the path."""
        path = Path(path)
        text = json.dumps(self.as_dict(), indent=2, allow_nan=False)
        try:
            with written_atomically(path, "calibration") as staged:  # never through a link
                staged.write_text(text, encoding="utf-8")
        except OSError as exc:
            raise HandError(f"{exc}; pass another --out") from exc
        return path


def load_calibration(path: str | Path = DEFAULT_CALIBRATION_PATH) -> Calibration:
    """Read and validate a calibration written by :meth:`Calibration.save`.

    The file must be a regular file of at most :data:`CALIBRATION_LIMIT_BYTES`; every
    value is checked by name against its type and range (:data:`SPEC_RANGES`,
    :data:`CURVE_RANGES`), and each curve must read below full scale at the smallest
    count and above a tenth of it near the top, so a calibration that would read 0 N or
    full scale whatever the pad feels is never used.

    Raises
    ------
    DataError
        The file is missing or not a regular file, not a graspilc calibration, of
        another format version, or a value is missing, of the wrong type or out of range
        (the message names it).
    """
    path = Path(path)
    data = read_json(path, "the calibration", CALIBRATION_LIMIT_BYTES)
    where = f"calibration {path}"
    if not isinstance(data, dict) or data.get("format") != FORMAT_VERSION:
        found = data.get("format") if isinstance(data, dict) else type(data).__name__
        raise DataError(
            f"{where}: expected a graspilc calibration of format {FORMAT_VERSION}, found "
            f"format {found!r}; run `graspilc hand calibrate --port P` again"
        )
    spec_data = _table(data, "spec", where)
    unknown = sorted(set(spec_data) - set(SPEC_RANGES))
    if unknown:
        raise DataError(f"{where}: spec: unknown fields {unknown}; expected {list(SPEC_RANGES)}")
    spec = FsrSpec(**{k: _number(spec_data, k, f"{where}: spec", *r) for k, r in SPEC_RANGES.items()
                      if k in spec_data})  # fmt: skip
    curves = {}
    for name, c in _table(data, "fingers", where).items():
        if name not in FINGERS:
            raise DataError(f"{where}: unknown finger {name!r}; expected {', '.join(FINGERS)}")
        if not isinstance(c, dict):
            raise DataError(f"{where}: fingers.{name}: expected a table, found {c!r}")
        at = f"{where}: fingers.{name}"
        a, b, linear = (_number(c, k, at, *CURVE_RANGES[k]) for k in ("a_n", "b", "linear_rms_n"))
        points = c.get("points")
        if not isinstance(points, list) or len(points) > MAX_POINTS:
            raise DataError(f"{at}.points: expected a list of at most {MAX_POINTS} points")
        curve = FingerCurve(name, a, b, tuple(_point(p, f"{at}.points", spec) for p in points),
                            linear)  # fmt: skip
        _check_reads(curve, spec, at)
        curves[name] = curve
    bands = data.get("deadband_us", {})
    if not isinstance(bands, dict) or not set(bands) <= set(FINGERS):
        raise DataError(
            f"{where}: deadband_us: expected a table by finger ({', '.join(FINGERS)}), found "
            f"{bands!r}"
        )
    deadband = {f: _number(bands, f, f"{where}: deadband_us", 0.0, MAX_DEADBAND_US) for f in bands}
    text = {k: data.get(k, d) for k, d in (("created", ""), ("source", ""), ("model", MODEL))}
    meta = data.get("meta", {})
    if not all(isinstance(v, str) for v in text.values()) or not isinstance(meta, dict):
        raise DataError(f"{where}: expected created, source and model as text, meta a table")
    return Calibration(curves, spec, text["created"], text["source"], text["model"], meta, deadband)


MAX_DEADBAND_US = 40.0
"""Largest dead band stored (us): the largest step ``graspilc hand deadband`` tries
(:func:`graspilc.deadband.measure_deadband`); the dither it gives is capped lower."""
CALIBRATION_LIMIT_BYTES = 1 << 20
"""Largest calibration file read (bytes); a real one is a few kilobytes."""
MAX_POINTS = 1000
"""Most weights a calibration curve may list."""
SPEC_RANGES: dict[str, tuple[float, float, bool]] = {
    "full_scale_n": (0.1, 1000.0, False),
    "divider_ohm": (1.0, 1e8, False),
    "resistance_at_full_scale_ohm": (1.0, 1e8, False),
    "adc_bits": (8, 16, True),
    "pad_area_mm2": (0.1, 1e4, False),
    "conductance_exponent": (0.2, 5.0, False),
}
"""Accepted range of each field of a stored :class:`FsrSpec`: (low, high, integer)."""
CURVE_RANGES: dict[str, tuple[float, float, bool]] = {
    "a_n": (1e-9, 1e6, False),
    "b": (0.3, 3.0, False),
    "linear_rms_n": (0.0, 1e6, False),
}
"""Accepted range of each value of a stored curve (``b`` as :func:`fit_curve` refuses)."""


def _table(data: dict[str, Any], key: str, where: str) -> dict[str, Any]:
    value = data.get(key)
    if not isinstance(value, dict):
        raise DataError(f"{where}: expected a table {key!r}, found {value!r}")
    return value


def _number(data: dict[str, Any], key: str, where: str, low: float, high: float,
            integer: bool = False) -> Any:  # fmt: skip
    """``data[key]``, a finite number (an integer if asked) in ``low..high``, or a DataError."""
    value = data.get(key)
    kind = int if integer else (int, float)
    if isinstance(value, bool) or not isinstance(value, kind):
        raise DataError(
            f"{where}.{key}: expected {'an integer' if integer else 'a number'} in "
            f"{low:g}..{high:g}, found {value!r}"
        )
    if not (math.isfinite(value) and low <= value <= high):
        raise DataError(f"{where}.{key}: expected {low:g}..{high:g}, found {value!r}")
    return value if integer else float(value)


def _point(p: Any, where: str, spec: FsrSpec) -> Point:
    if not isinstance(p, dict):
        raise DataError(f"{where}: expected a table per point, found {p!r}")
    big = 1e6
    return Point(
        _number(p, "force_n", where, 0.0, big),
        _number(p, "counts_mean", where, 0.0, spec.max_counts),
        _number(p, "counts_std", where, 0.0, spec.max_counts),
        _number(p, "fitted_n", where, -big, big),
        _number(p, "datasheet_n", where, -big, big),
    )


def _check_reads(curve: FingerCurve, spec: FsrSpec, where: str) -> None:
    """Refuse a curve that reads full scale at 1 count, or a tenth of it at most near the top."""
    low, high = curve.force_n([1, spec.max_counts - 1], spec)
    if not (low < spec.full_scale_n and high > 0.1 * spec.full_scale_n):
        raise DataError(
            f"{where}: the curve a_n = {curve.a_n:g}, b = {curve.b:g} reads {low:.3g} N at 1 "
            f"count and {high:.3g} N at {spec.max_counts - 1} counts: expected below full "
            f"scale ({spec.full_scale_n:g} N) and above a tenth of it; this curve would read "
            "nonsense: run `graspilc hand calibrate --port P` again"
        )


def default_calibration() -> Calibration | None:
    """The calibration in the current folder, if ``graspilc hand calibrate`` wrote one.

    Anything at that name (a folder, a FIFO, a broken link) is read and refused, never
    ignored: a serial campaign must not run on the datasheet's curve by mistake.
    """
    return load_calibration() if os.path.lexists(DEFAULT_CALIBRATION_PATH) else None


Place = Callable[[str, float], None]
"""Asks the operator to put a weight (N) on a finger's pad and returns when it is there."""


def record_counts(hand: Any, finger: str, samples: int = SAMPLES_PER_WEIGHT) -> Array:
    """Raw counts of one finger over ``samples`` readings of the open, armed hand."""
    index = FINGERS.index(finger)
    reading: Reading = hand.reset()
    out = []
    command = np.full(hand.n_fingers, hand.limits.open_deg)
    for _ in range(samples):
        reading = hand.step(command)
        if reading.faults & ~Fault.FORCE_LIMIT:
            raise HandError(
                f"the hand reported {reading.faults.names} while reading the {finger}; check "
                "the cable and repeat the calibration"
            )
        out.append(hand.counts[index])
    hand.release()
    return np.array(out, dtype=float)


def calibrate(
    hand: Any,
    place: Place,
    weights_n: Sequence[float] = DEFAULT_WEIGHTS_N,
    fingers: Sequence[str] = FINGERS,
    samples: int = SAMPLES_PER_WEIGHT,
    source: str = "",
) -> Calibration:
    """Record the counts of known weights on each fingertip and fit a curve per finger.

    Parameters
    ----------
    hand : SerialHand
        An open connection (anything with ``reset``, ``step``, ``release`` and the raw
        ``counts`` of its latest reading).
    place : callable
        ``place(finger, force_n)`` returns once that weight rests on that pad alone.
    weights_n : sequence of float
        Forces of the weights (N), 0 for an unloaded pad.
    fingers : sequence of str
        Fingers to calibrate, names of :data:`FINGERS`.
    samples : int
        Readings averaged per weight.
    source : str
        Where the readings came from (the port), stored with the calibration.
    """
    unknown = [f for f in fingers if f not in FINGERS]
    if unknown or not fingers:
        raise DataError(f"fingers: expected names among {', '.join(FINGERS)}, found {unknown}")
    if any(w < 0 for w in weights_n):
        raise DataError(f"weights: expected forces of 0 N or more, found {list(weights_n)}")
    curves = {}
    for finger in fingers:
        means, stds = [], []
        for w in weights_n:
            place(finger, float(w))
            counts = record_counts(hand, finger, samples)
            means.append(counts.mean())
            stds.append(counts.std())
        curves[finger] = fit_curve(finger, weights_n, means, stds, hand.spec)
    created = datetime.now(UTC).isoformat(timespec="seconds")
    return Calibration(curves, hand.spec, created, source, meta={"samples_per_weight": samples})


class WeightBench(Hand):
    """The calibration bench in simulation: an open hand with dead weights on its pads.

    The weights follow the order an operator is asked for them by :func:`calibrate`
    (finger by finger, weight by weight): each :meth:`reset` after a weight was read
    (stepped on) puts the next load on its pad, so a reset that reads nothing (``graspilc
    hand check``, before the calibration as the README orders) keeps the weight in place.
    Put it behind :class:`graspilc.hands.emulator.Emulator` with an FSR off the
    datasheet's curve to calibrate the serial path end to end.

    Parameters
    ----------
    weights_n : sequence of float
        The weights (N), as given to :func:`calibrate`.
    fingers : sequence of str
        Fingers, in the order calibrated; after the schedule, :meth:`load` sets any load.
    noise_std_n : float
        Sensor noise on a loaded pad (N).
    seed : int
        Seed of the noise.
    """

    def __init__(
        self,
        weights_n: Sequence[float] = DEFAULT_WEIGHTS_N,
        fingers: Sequence[str] = FINGERS,
        noise_std_n: float = 0.05,
        seed: int = 0,
    ) -> None:
        self.schedule = [(FINGERS.index(f), float(w)) for f in fingers for w in weights_n]
        self.noise_std_n = noise_std_n
        self._rng = np.random.default_rng(seed)
        self._load = np.zeros(self.n_fingers)
        self._next = 0  # the schedule's next weight
        self._read = True  # the weight on the pad was read: the next reset moves on
        self._tick = 0

    def load(self, force_n: npt.ArrayLike) -> None:
        """Put these forces (N, one per finger) on the pads from now on."""
        self._load = np.broadcast_to(np.asarray(force_n, dtype=float), (self.n_fingers,)).copy()
        self.schedule = []

    def _reading(self) -> Reading:
        # The true force on the pad: the emulator's FSR and ADC turn it into counts.
        noise = self._rng.normal(0.0, self.noise_std_n, self.n_fingers)
        force = np.where(self._load > 0, np.maximum(self._load + noise, 0.0), 0.0)
        self._tick += 1
        return Reading(self._tick * self.period_s, force, np.zeros(self.n_fingers),
                       sequence=self._tick)  # fmt: skip

    def reset(self, seed: int | None = None) -> Reading:
        if self._read and self._next < len(self.schedule):
            finger, w = self.schedule[self._next]
            self._load = np.zeros(self.n_fingers)
            self._load[finger] = w
            self._next += 1
            self._read = False
        return self._reading()

    def step(self, servo_deg: npt.ArrayLike) -> Reading:
        self._read = True
        return self._reading()

    def release(self) -> None:
        """Nothing moves on the bench."""
