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
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from graspilc.errors import DataError, HandError
from graspilc.hands.base import FINGERS, Fault, Hand, Reading
from graspilc.hands.fsr import DEFAULT_FSR, FsrSpec, counts_to_force

__all__ = [
    "DEFAULT_CALIBRATION_PATH",
    "MODEL",
    "DEFAULT_WEIGHTS_N",
    "SAMPLES_PER_WEIGHT",
    "FORMAT_VERSION",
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
    """The calibration curves of a hand's fingertips (fingers left out use the datasheet)."""

    curves: Mapping[str, FingerCurve]
    spec: FsrSpec = DEFAULT_FSR
    created: str = ""
    source: str = ""
    model: str = MODEL
    meta: Mapping[str, Any] = field(default_factory=dict)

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
        }

    def save(self, path: str | Path = DEFAULT_CALIBRATION_PATH) -> Path:
        """Write the calibration as JSON; returns the path."""
        path = Path(path)
        try:
            path.write_text(json.dumps(self.as_dict(), indent=2), encoding="utf-8")
        except OSError as exc:
            raise HandError(f"cannot write the calibration {path}: {exc}; pass --out") from exc
        return path


def load_calibration(path: str | Path = DEFAULT_CALIBRATION_PATH) -> Calibration:
    """Read a calibration written by :meth:`Calibration.save`.

    Raises
    ------
    DataError
        The file is missing, not a graspilc calibration, or of another format version.
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        if data.get("format") != FORMAT_VERSION or "fingers" not in data:
            raise ValueError(f"format {data.get('format')!r}, expected {FORMAT_VERSION}")
        spec = FsrSpec(**data["spec"])
        curves = {}
        for name, c in data["fingers"].items():
            if name not in FINGERS:
                raise ValueError(f"unknown finger {name!r}")
            points = tuple(
                Point(**{k: v for k, v in p.items() if k != "residual_n"}) for p in c["points"]
            )
            curves[name] = FingerCurve(name, c["a_n"], c["b"], points, c["linear_rms_n"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise DataError(
            f"expected a graspilc calibration in {path}, found {exc}; run "
            "`graspilc hand calibrate --port P` again"
        ) from exc
    return Calibration(curves, spec, data.get("created", ""), data.get("source", ""),
                       data.get("model", MODEL), data.get("meta", {}))  # fmt: skip


def default_calibration() -> Calibration | None:
    """The calibration in the current folder, if ``graspilc hand calibrate`` wrote one."""
    return load_calibration() if DEFAULT_CALIBRATION_PATH.is_file() else None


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
