"""Model-based hand: an identified plant per finger, with the realism of the real rig.

Each finger is a discrete plant P from servo position beyond contact (degrees) to
fingertip force (N). The finger touches the object at ``contact_deg``; below it there is
no force, beyond it ``force = g · P (servo - contact_deg)``, with ``g`` an optional
multiplicative plant error. Around that linear core the hand has what the real one has:

- servo commands clamped by :class:`~graspilc.hands.base.SafetyLimits` (range, slew rate,
  force reflex) and quantized to ``servo_resolution_deg`` (nearest step, ties to even);
- the FSR path of :mod:`graspilc.hands.fsr`: Gaussian noise (only where the pad is loaded),
  a slow sensor drift that grows by ``drift_n_per_trial`` at every reset (also only where
  loaded), saturation at 0 and full scale, the 10-bit ADC and the host's
  counts-to-newtons conversion, i.e. the same code the real hand's readings go through;
- timing of :mod:`graspilc.loop`: ``step(u[k])`` applies the command for one period and
  returns ``y[k+1]``, so a strictly proper P (at least one sample of delay) is required.

Two drivers share every piece of that code:

- :class:`LtiHand`, a :class:`~graspilc.hands.base.Hand` stepped one sample at a time,
  which :func:`graspilc.loop.run_trial` drives like any backend;
- :class:`LtiHandBatch`, many independent hands (Monte Carlo runs) stepped together,
  one controlled finger each, arrays shaped ``(runs, samples)``.

Seeds: a hand seeded ``s`` draws its sensor noise from ``numpy.random.default_rng(s)`` in
blocks of :data:`NOISE_BLOCK` readings x 5 fingers, one row per reading (the reading of
``reset`` included). Run ``i`` of a batch seeded ``seeds`` is exactly the hand seeded
``seeds[i]``, trial after trial: same noise, same drift, same trajectories.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import control
import numpy as np
import numpy.typing as npt

from graspilc.errors import DataError, HandError
from graspilc.hands.base import FINGERS, Fault, Hand, Reading, SafetyLimits
from graspilc.hands.fsr import DEFAULT_FSR, FsrSpec, counts_to_force, force_to_counts
from graspilc.lti import DiscreteFilter, make_tf, parts, relative_degree
from graspilc.objects import APPROACH_SPEED_DEG_PER_S, PREGRASP_SETTLE

__all__ = [
    "Seed",
    "NOISE_BLOCK",
    "DEFAULT_LIMITS",
    "UNLIMITED",
    "quantize",
    "sense",
    "NoiseStreams",
    "servo_position",
    "advance_filter",
    "LtiHand",
    "BatchTrial",
    "LtiHandBatch",
    "simulate_trials",
]

Array = npt.NDArray[np.float64]
Seed = int | np.random.SeedSequence | None

NOISE_BLOCK = 256
"""Readings per block of sensor noise drawn at once (rows of 5 fingers)."""

DEFAULT_LIMITS = SafetyLimits()
CONTACT_DEG = 20.0
"""Where a model-based finger touches its object unless told (degrees)."""
"""The rig's limits: 0-180 degrees, 600 deg/s, force reflex at 18 N."""

UNLIMITED = SafetyLimits(
    min_deg=-1e9, max_deg=1e9, open_deg=0.0, max_slew_deg_per_s=1e15, force_limit_n=1e15
)
"""Limits that never bind: with ``servo_resolution_deg=0`` and ``sensor=None`` the hand is
the ideal linear loop (for checks against the lifted maths)."""


def quantize(angle_deg: npt.ArrayLike, resolution_deg: float) -> Array:
    """Servo positions rounded to the servo's resolution (nearest step, ties to even).

    Parameters
    ----------
    angle_deg : array_like
        Positions (degrees).
    resolution_deg : float
        Step of the servo (degrees); 0 leaves the positions as they are.
    """
    a = np.asarray(angle_deg, dtype=float)
    if resolution_deg <= 0.0:
        return a
    return np.rint(a / resolution_deg) * resolution_deg


def sense(
    force_n: npt.ArrayLike,
    noise_n: npt.ArrayLike,
    offset_n: npt.ArrayLike,
    sensor: FsrSpec | None = DEFAULT_FSR,
) -> Array:
    """Host reading of a true fingertip force: drift and noise, then the FSR path.

    Parameters
    ----------
    force_n : array_like
        True force (N).
    noise_n : array_like
        Noise sample (N), same shape; added only where the pad is loaded (force > 0).
    offset_n : array_like
        Sensor drift (N), broadcast; added only where the pad is loaded.
    sensor : FsrSpec or None
        FSR channel: saturation, ADC and conversion of :mod:`graspilc.hands.fsr`.
        None is an ideal sensor (no saturation, no quantization).

    Returns
    -------
    ndarray
        Force the host reads (N).
    """
    f = np.asarray(force_n, dtype=float)
    loaded = f > 0.0
    f = np.where(loaded, f + np.asarray(offset_n, dtype=float) + np.asarray(noise_n), f)
    if sensor is None:
        return f
    return counts_to_force(force_to_counts(f, sensor), sensor)


class NoiseStreams:
    """Seeded Gaussian sensor noise for independent hands, one row of 5 per reading.

    Each hand has its own ``numpy.random.Generator`` and a block of
    :data:`NOISE_BLOCK` pre-drawn rows; a new block is drawn when one is used up, so
    hands stepped one by one or together consume identical numbers.

    Parameters
    ----------
    seeds : sequence of int or SeedSequence or None
        One seed per hand.
    std_n : float
        Standard deviation of the noise (N); 0 draws nothing.
    n_fingers : int
        Columns per row.
    """

    def __init__(self, seeds: Sequence[Seed], std_n: float, n_fingers: int = len(FINGERS)):
        if not np.isfinite(std_n) or std_n < 0.0:
            raise DataError(f"expected a noise standard deviation >= 0 N, found {std_n}")
        self.std_n = float(std_n)
        self.n_fingers = n_fingers
        self.rngs = [np.random.default_rng(s) for s in seeds]
        n = len(self.rngs)
        self.block = np.zeros((n, NOISE_BLOCK if std_n > 0 else 1, n_fingers))
        self.index = np.full(n, NOISE_BLOCK if std_n > 0 else 0, dtype=np.int64)

    def reseed(self, seeds: Sequence[Seed]) -> None:
        """Restart every hand's generator from a new seed (its pending block discarded)."""
        if len(seeds) != len(self.rngs):
            raise DataError(f"expected {len(self.rngs)} seeds (one per hand), found {len(seeds)}")
        self.rngs = [np.random.default_rng(s) for s in seeds]
        self.index[:] = NOISE_BLOCK if self.std_n > 0 else 0

    def take(self, mask: npt.NDArray[np.bool_] | None = None) -> Array:
        """Next noise row (N) of every hand in ``mask``, zeros for the others.

        Returns
        -------
        ndarray, shape (hands, n_fingers)
        """
        n = len(self.rngs)
        if self.std_n == 0.0:
            return np.zeros((n, self.n_fingers))
        m = np.ones(n, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
        for i in np.flatnonzero(m & (self.index >= NOISE_BLOCK)):
            self.block[i] = self.rngs[i].normal(0.0, self.std_n, size=(NOISE_BLOCK, self.n_fingers))
            self.index[i] = 0
        rows = self.block[np.arange(n), np.minimum(self.index, NOISE_BLOCK - 1)]
        self.index[m] += 1
        return np.where(m[:, None], rows, 0.0)


def servo_position(
    command_deg: Array,
    previous_deg: Array,
    last_force_n: Array,
    limits: SafetyLimits,
    resolution_deg: float,
    period_s: float,
) -> Array:
    """Where the servos go for a command: the rig's limits, then the servo's steps."""
    applied = limits.clamp(command_deg, previous_deg, period_s, last_force_n)
    return np.clip(quantize(applied, resolution_deg), limits.min_deg, limits.max_deg)


def advance_filter(plant: control.TransferFunction, n_channels: int = 1) -> DiscreteFilter:
    """Filter of ``z·P``: stepped with the command u[k] it returns the force y[k+1].

    Raises
    ------
    DataError
        P is not strictly proper (the loop's timing needs at least one sample of delay).
    """
    num, den, dt = parts(plant)
    rel = relative_degree(plant)
    if rel < 1:
        raise DataError(
            f"expected a strictly proper plant (at least one sample from servo command to "
            f"force), found relative degree {rel}; identify the model with a delay nk >= 1"
        )
    return DiscreteFilter(make_tf(np.append(num, 0.0), den, dt), n_channels)


def _period(plants: Sequence[control.TransferFunction]) -> float:
    # Check dt itself: python-control's dt=True (period unspecified) would pass as 1 s.
    given = [p.dt for p in plants]
    if any(isinstance(d, bool) or d is None or not d > 0 for d in given) or len(set(given)) != 1:
        raise DataError(
            f"expected discrete plants sharing one sample period in seconds, found dt {given}"
        )
    return float(given[0])


def _per_finger(value: npt.ArrayLike, name: str, n: int) -> Array:
    a = np.asarray(value, dtype=float)
    if a.ndim == 0:
        return np.full(n, float(a))
    if a.shape != (n,):
        raise DataError(f"{name}: expected a number or {n} values, found shape {a.shape}")
    return a.astype(float)


class LtiHand(Hand):
    """Five fingers, each an identified plant, driven one sample at a time.

    Parameters
    ----------
    plant : control.TransferFunction or sequence of 5
        Strictly proper discrete plant(s), servo degrees beyond contact to force (N);
        one for every finger or one per finger. The hand's period is the plants' ``dt``.
    seed : int or SeedSequence, optional
        Seed of the sensor noise generator.
    noise_std_n : float
        Standard deviation of the Gaussian sensor noise (N), before the ADC.
    contact_deg : float or sequence of 5
        Servo position at which each finger touches the object (degrees).
    plant_gain_error : float or sequence of 5
        Multiplier on the true force (1 = the model is exact).
    drift_n_per_trial : float
        Sensor offset added per reset (N): trial t (from 0) reads ``t·drift`` high.
    servo_resolution_deg : float
        Servo command step (degrees); 0 for no quantization.
    limits : SafetyLimits
        Range, slew rate and force reflex enforced on every command.
    sensor : FsrSpec or None
        FSR channel; None for an ideal sensor.
    """

    def __init__(
        self,
        plant: control.TransferFunction | Sequence[control.TransferFunction],
        *,
        seed: Seed = None,
        noise_std_n: float = 0.0,
        contact_deg: npt.ArrayLike = CONTACT_DEG,
        plant_gain_error: npt.ArrayLike = 1.0,
        drift_n_per_trial: float = 0.0,
        servo_resolution_deg: float = 1.0,
        limits: SafetyLimits = DEFAULT_LIMITS,
        sensor: FsrSpec | None = DEFAULT_FSR,
    ):
        n = len(FINGERS)
        plants = [plant] * n if isinstance(plant, control.TransferFunction) else list(plant)
        if len(plants) != n:
            raise DataError(
                f"expected one plant or {n} plants (one per finger), found {len(plants)}"
            )
        self.period_s = _period(plants)
        self.limits = limits
        self.sensor = sensor
        self.servo_resolution_deg = float(servo_resolution_deg)
        self.contact_deg = _per_finger(contact_deg, "contact_deg", n)
        self.gain = _per_finger(plant_gain_error, "plant_gain_error", n)
        self.drift_n_per_trial = float(drift_n_per_trial)
        self._filters = [advance_filter(p) for p in plants]
        self._noise = NoiseStreams([seed], noise_std_n, n)
        self._trials = 0
        self._sequence = 0
        self._prev = np.full(n, limits.open_deg)
        self._last_force = np.zeros(n)

    @property
    def offset_n(self) -> float:
        """Sensor drift of the current trial (N)."""
        return self.drift_n_per_trial * max(self._trials - 1, 0)

    def _read(self, true_force: Array, servo: Array) -> Reading:
        measured = sense(true_force, self._noise.take()[0], self.offset_n, self.sensor)
        self._last_force = measured
        faults = Fault.FORCE_LIMIT if np.any(measured > self.limits.force_limit_n) else Fault.NONE
        reading = Reading(
            time_s=self._sequence * self.period_s,
            force_n=measured,
            servo_deg=servo.copy(),
            faults=faults,
            sequence=self._sequence,
            extras={
                f"true_force_n.{name}": float(v)
                for name, v in zip(FINGERS, true_force, strict=True)
            },
        )
        self._sequence += 1
        return reading

    def reset(self, seed: int | None = None) -> Reading:
        """Open the hand (plants at rest, no force) and return the first reading.

        Parameters
        ----------
        seed : int, optional
            Restart the sensor noise from this seed for the trial that follows (the
            drift still counts resets of this hand object).
        """
        if seed is not None:
            self._noise.reseed([seed])
        self._trials += 1
        for f in self._filters:
            f.reset()
        self._prev = np.full(self.n_fingers, self.limits.open_deg)
        return self._read(np.zeros(self.n_fingers), self._prev)

    def step(self, servo_deg: npt.ArrayLike) -> Reading:
        """Apply one command per finger (degrees) for one period and read the fingertips."""
        cmd = np.asarray(servo_deg, dtype=float)
        if cmd.shape != (self.n_fingers,):
            raise DataError(f"expected {self.n_fingers} servo commands, found shape {cmd.shape}")
        applied = servo_position(
            cmd, self._prev, self._last_force, self.limits, self.servo_resolution_deg, self.period_s
        )
        self._prev = applied
        beyond = np.maximum(applied - self.contact_deg, 0.0)
        true_force = self.gain * np.array(
            [f.step(beyond[i : i + 1])[0] for i, f in enumerate(self._filters)]
        )
        return self._read(true_force, applied)

    def release(self) -> None:
        """Open every finger: commands back to ``open_deg``, no force."""
        for f in self._filters:
            f.reset()
        self._prev = np.full(self.n_fingers, self.limits.open_deg)
        self._last_force = np.zeros(self.n_fingers)


@dataclass(frozen=True)
class BatchTrial:
    """One grasp of every hand of a batch, arrays shaped ``(runs, N)``.

    Attributes
    ----------
    reference_n, force_n, feedforward, error_n : ndarray
        Reference (N), measured force (N), learning signal (N), error ``r - y`` (N).
    servo_deg : ndarray
        Command relative to contact, as the controller gave it (degrees).
    contact_deg : ndarray, shape (runs,)
        Command at which each run detected contact (degrees).
    faults : ndarray of int, shape (runs,)
        Union of the :class:`~graspilc.hands.base.Fault` flags of each run's readings.
    """

    reference_n: Array
    force_n: Array
    servo_deg: Array
    feedforward: Array
    error_n: Array
    contact_deg: Array
    faults: npt.NDArray[np.int64]

    @property
    def ok(self) -> npt.NDArray[np.bool_]:
        """Runs whose trial had no fault (may be learned from)."""
        return self.faults == 0


class LtiHandBatch:
    """Many independent model-based hands stepped together, one controlled finger each.

    Run ``i`` behaves exactly like ``LtiHand(plant, seed=seeds[i], ...)`` driven by
    :func:`graspilc.loop.run_trial` on ``[finger]`` (the other fingers stay open and
    never touch), trial after trial.

    Parameters
    ----------
    plant : control.TransferFunction
        Strictly proper plant of the controlled finger.
    seeds : sequence of int or SeedSequence
        One noise seed per run.
    finger : int
        Index of the controlled finger (its noise column).
    plant_gain_error : float or array_like, shape (runs,)
        Multiplier on the true force, per run.
    noise_std_n, contact_deg, drift_n_per_trial, servo_resolution_deg, limits, sensor
        As for :class:`LtiHand` (``contact_deg`` may be per run).
    """

    def __init__(
        self,
        plant: control.TransferFunction,
        seeds: Sequence[Seed],
        *,
        finger: int = 0,
        noise_std_n: float = 0.0,
        contact_deg: npt.ArrayLike = CONTACT_DEG,
        plant_gain_error: npt.ArrayLike = 1.0,
        drift_n_per_trial: float = 0.0,
        servo_resolution_deg: float = 1.0,
        limits: SafetyLimits = DEFAULT_LIMITS,
        sensor: FsrSpec | None = DEFAULT_FSR,
    ):
        runs = len(seeds)
        if runs < 1:
            raise DataError("expected at least one seed (one per run), found none")
        if not 0 <= finger < len(FINGERS):
            raise DataError(f"expected a finger index in 0..{len(FINGERS) - 1}, found {finger}")
        self.runs = runs
        self.finger = finger
        self.period_s = _period([plant])
        self.limits = limits
        self.sensor = sensor
        self.servo_resolution_deg = float(servo_resolution_deg)
        self.contact_deg = _per_finger(contact_deg, "contact_deg", runs)
        self.gain = _per_finger(plant_gain_error, "plant_gain_error", runs)
        self.drift_n_per_trial = float(drift_n_per_trial)
        self._filter = advance_filter(plant, runs)
        self._noise = NoiseStreams(list(seeds), noise_std_n)
        self._trials = 0
        self._prev = np.full(runs, limits.open_deg)
        self._last_force = np.zeros(runs)

    @property
    def offset_n(self) -> float:
        """Sensor drift of the current trial (N)."""
        return self.drift_n_per_trial * max(self._trials - 1, 0)

    def _read(
        self, true_force: Array, mask: npt.NDArray[np.bool_]
    ) -> tuple[Array, npt.NDArray[np.bool_]]:
        noise = self._noise.take(mask)[:, self.finger]
        measured = sense(true_force, noise, self.offset_n, self.sensor)
        self._last_force = np.where(mask, measured, self._last_force)
        return self._last_force.copy(), measured > self.limits.force_limit_n

    def _reset(self, seeds: Sequence[Seed] | None) -> tuple[Array, npt.NDArray[np.bool_]]:
        if seeds is not None:
            self._noise.reseed(seeds)
        self._trials += 1
        self._filter.reset()
        self._prev = np.full(self.runs, self.limits.open_deg)
        return self._read(np.zeros(self.runs), np.ones(self.runs, dtype=bool))

    def _step(
        self, command: Array, mask: npt.NDArray[np.bool_]
    ) -> tuple[Array, npt.NDArray[np.bool_]]:
        applied = servo_position(
            command,
            self._prev,
            self._last_force,
            self.limits,
            self.servo_resolution_deg,
            self.period_s,
        )
        beyond = np.maximum(applied - self.contact_deg, 0.0)
        if mask.all():
            true_force = self.gain * self._filter.step(beyond)
        else:
            saved = self._filter.state.copy()
            true_force = self.gain * self._filter.step(beyond)
            self._filter.state[~mask] = saved[~mask]
        self._prev = np.where(mask, applied, self._prev)
        return self._read(true_force, mask)

    def run_trial(
        self,
        controller: control.TransferFunction,
        reference_n: npt.ArrayLike,
        feedforward: npt.ArrayLike | None = None,
        threshold_n: float = 0.2,
        seeds: Sequence[Seed] | None = None,
        approach_speed_deg_per_s: float = APPROACH_SPEED_DEG_PER_S,
        pregrasp_deg: npt.ArrayLike | None = None,
    ) -> BatchTrial:
        """One grasp on every run: approach to contact, then N samples of force control.

        The same sequence as :func:`graspilc.loop.run_trial` (with
        :func:`graspilc.loop.approach`): runs that have touched wait, unstepped, for the
        others, which changes nothing since a hand only moves when stepped.

        Parameters
        ----------
        controller : control.TransferFunction
            Feedback controller C (proper, the hand's period).
        reference_n : array_like, shape (N,) or (runs, N)
            Force reference (N).
        feedforward : array_like, shape (runs, N) or (N,), optional
            Learning signal uf (N); zero when omitted.
        threshold_n : float
            Contact threshold (N).
        seeds : sequence of int, optional
            Per-run trial seeds, as ``hand.reset(seed)`` of :class:`LtiHand`.
        approach_speed_deg_per_s : float
            Closing speed of the approach (degrees per second), as in
            :func:`graspilc.loop.run_trial`.
        pregrasp_deg : float or array_like, shape (runs,), optional
            Pre-grasp position short of contact (degrees), as in
            :func:`graspilc.loop.approach`.

        Raises
        ------
        HandError
            A run touched at its pre-grasp position or reached the end of the range
            without contact.
        """
        n = np.shape(reference_n)[-1]
        r = np.broadcast_to(np.asarray(reference_n, dtype=float), (self.runs, n))
        uf = (
            np.zeros((self.runs, n))
            if feedforward is None
            else np.broadcast_to(np.asarray(feedforward, dtype=float), (self.runs, n))
        )
        ctrl = DiscreteFilter(controller, self.runs)
        lim = self.limits
        force, fault = self._reset(seeds)
        faults = fault.astype(bool)  # the whole approach's faults spoil the trial, as in loop
        command = np.full(self.runs, lim.open_deg)
        if pregrasp_deg is not None:
            target = np.clip(
                _per_finger(pregrasp_deg, "pregrasp_deg", self.runs), lim.min_deg, lim.max_deg
            )
            slew = lim.max_slew_deg_per_s * self.period_s
            n_move = (
                np.ceil(
                    np.abs(_per_finger(pregrasp_deg, "pregrasp_deg", self.runs) - lim.open_deg)
                    / slew
                ).astype(int)
                + PREGRASP_SETTLE
            )
            for k in range(int(n_move.max())):
                moving = k < n_move
                command = np.where(moving, target, command)
                f, flt = self._step(command, moving)
                force, fault = np.where(moving, f, force), np.where(moving, flt, fault)
                faults |= fault.astype(bool) & moving
            if np.any(force > threshold_n):
                raise HandError(
                    f"runs {np.flatnonzero(force > threshold_n).tolist()} already touch the "
                    "object at their pre-grasp position; lower pregrasp_deg"
                )
        contact = np.full(self.runs, np.nan)
        step = approach_speed_deg_per_s * self.period_s
        active = np.ones(self.runs, dtype=bool)
        for _ in range(int(np.ceil((lim.max_deg - lim.open_deg) / step)) + 2):
            faults |= fault & active
            newly = (force > threshold_n) & active
            contact[newly] = command[newly]
            active = np.isnan(contact)
            if not active.any():
                break
            command = np.where(active, np.minimum(command + step, lim.max_deg), command)
            f, flt = self._step(command, active)
            force, fault = np.where(active, f, force), np.where(active, flt, fault)
        else:
            raise HandError(
                f"runs {np.flatnonzero(active).tolist()} reached {lim.max_deg} degrees without "
                f"a force above {threshold_n} N; check contact_deg against the servo range"
            )
        everyone = np.ones(self.runs, dtype=bool)
        forces = np.empty((self.runs, n))
        servo = np.empty((self.runs, n))
        for k in range(n):
            forces[:, k] = force
            faults |= fault
            # as loop.run_trial: between contact and the range's end, C not winding up
            u = ctrl.step(r[:, k] + uf[:, k] - force, 0.0, lim.max_deg - contact)
            servo[:, k] = u
            force, fault = self._step(contact + u, everyone)
        faults |= fault
        flags = np.where(faults, int(Fault.FORCE_LIMIT), 0).astype(np.int64)
        return BatchTrial(
            r.copy(), forces, servo, np.array(uf, dtype=float), r - forces, contact, flags
        )


def simulate_trials(
    plant: control.TransferFunction,
    controller: control.TransferFunction,
    reference_n: npt.ArrayLike,
    feedforward: npt.ArrayLike,
    seeds: Sequence[Seed],
    **hand_options: object,
) -> Array:
    """Forces of one closed-loop grasp on each of many fresh model-based hands.

    Parameters
    ----------
    plant, controller : control.TransferFunction
        Plant of the controlled finger and its feedback controller.
    reference_n : array_like, shape (N,) or (trials, N)
        Force reference (N).
    feedforward : array_like, shape (trials, N)
        Learning signal of each trial (N).
    seeds : sequence of int or SeedSequence
        Noise seed of each trial's hand.
    **hand_options
        Keyword arguments of :class:`LtiHandBatch` (noise, gain error, limits, ...).

    Returns
    -------
    ndarray, shape (trials, N)
        Measured force (N).
    """
    batch = LtiHandBatch(plant, seeds, **hand_options)  # type: ignore[arg-type]
    return batch.run_trial(controller, reference_n, feedforward).force_n
