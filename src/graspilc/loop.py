"""The sampled closed loop on a hand: controllers stepping once per sample, and trials.

A trial (one grasp) is: reset the hand, close the controlled fingers at a constant
speed until each touches the object (force above a threshold), then N samples of
force control with the servo command taken relative to the contact position.

Timing, identical on every backend: at sample k the host has the force y[k], computes
``u[k] = C (r[k] + uf[k] - y[k])`` and commands ``contact + u[k]``; the hand then runs
one period and returns y[k+1]. So ``y = T (r + uf)`` with the design's T, and the error
learned from is ``e = r - y`` over the N samples.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass, replace

import control
import numpy as np
import numpy.typing as npt

from graspilc.errors import DataError, HandError, ReflexError
from graspilc.hands.base import Fault, Hand, Reading
from graspilc.lti import DiscreteFilter
from graspilc.objects import (
    APPROACH_SPEED_DEG_PER_S,
    PREGRASP_SETTLE,
    RISE_S,
    force_reference,
)
from graspilc.sysid import trim_to_contact

__all__ = [
    "PREGRASP_SETTLE",
    "APPROACH_SPEED_DEG_PER_S",
    "PREGRASP_MARGIN_DEG",
    "Observer",
    "observe",
    "TrialLog",
    "RISE_S",
    "force_reference",
    "approach",
    "open_loop_trial",
    "run_trial",
    "STEP_MIN_DEG",
    "STEP_MAX_DEG",
    "HOLD_SAMPLES",
    "RISE_FRACTION",
    "BAND",
    "SWING_FRACTION",
    "next_level",
    "identification_grasp",
]

Array = npt.NDArray[np.float64]
PREGRASP_MARGIN_DEG = 4.0
"""How far short of the identified contact position the pre-grasp posture is (degrees)."""


Observer = Callable[[int, int, tuple[int, ...], Array, Array], None]
"""Told at every force-control sample of a grasp: sample k, samples N, finger indices,
reference (N) and measured force (N) of those fingers at k."""
_OBSERVER: ContextVar[Observer | None] = ContextVar("graspilc_sample_observer", default=None)


@contextmanager
def observe(observer: Observer) -> Iterator[None]:
    """Call ``observer`` at every force-control sample of the grasps run inside.

    For live displays: it costs one function call per sample, and it is local to this
    thread and process (grasps run in worker processes are not observed).
    """
    token = _OBSERVER.set(observer)
    try:
        yield
    finally:
        _OBSERVER.reset(token)


@dataclass(frozen=True)
class TrialLog:
    """Arrays of one trial for the controlled fingers, shape ``(fingers, N)``.

    Attributes
    ----------
    fingers : tuple of int
        Indices into :data:`graspilc.hands.base.FINGERS`.
    reference_n, force_n, feedforward, error_n : ndarray
        Reference (N), measured force (N), learning signal (N), error ``r - y`` (N).
    servo_deg : ndarray
        Controller output: the servo command relative to contact (degrees), between
        contact and the end of the range, before the hand's slew limit and quantization
        (the reading's ``servo_deg`` has what was applied).
    contact_deg : ndarray, shape (fingers,)
        Servo position at contact (degrees).
    time_s : ndarray, shape (N,)
        Time stamps of the force samples (s).
    faults : Fault
        Union of the faults seen during the trial.
    """

    fingers: tuple[int, ...]
    reference_n: Array
    force_n: Array
    servo_deg: Array
    feedforward: Array
    error_n: Array
    contact_deg: Array
    time_s: Array
    faults: Fault

    @property
    def ok(self) -> bool:
        """No fault: the trial may be learned from."""
        return self.faults == Fault.NONE


def approach(
    hand: Hand,
    fingers: Sequence[int] | npt.NDArray[np.int_],
    threshold_n: float = 0.2,
    speed_deg_per_s: float = 60.0,
    first: Reading | None = None,
    pregrasp_deg: npt.ArrayLike | None = None,
) -> tuple[Array, Reading]:
    """Close the fingers at constant speed until each one's force exceeds the threshold.

    Fingers that have touched hold their contact position while the others go on;
    fingers not listed stay open. With ``pregrasp_deg`` the fingers first move (as fast
    as the slew limit allows) to that pre-grasp posture and settle there, so the slow
    closing that keeps the contact gentle starts just short of the object.

    Parameters
    ----------
    hand : Hand
        The hand, just reset.
    fingers : sequence of int
        Finger indices to close.
    threshold_n : float
        Contact threshold (N).
    speed_deg_per_s : float
        Closing speed (degrees per second).
    first : Reading, optional
        The reading returned by ``hand.reset()``.
    pregrasp_deg : array_like, optional
        Pre-grasp position of each listed finger (degrees), short of contact.

    Returns
    -------
    contact_deg : ndarray, shape (len(fingers),)
        Command at which each finger first read a force above the threshold (degrees).
    reading : Reading
        The latest reading (the first sample of force control), its faults those of the
        whole approach.

    Raises
    ------
    HandError
        A finger reached the end of its range without contact.
    """
    idx = np.asarray(fingers, dtype=int)
    limits = hand.limits
    command = np.full(hand.n_fingers, limits.open_deg, dtype=float)
    contact = np.full(idx.size, np.nan)
    reading = first if first is not None else hand.step(command)
    seen = reading.faults  # faults spoil the trial; they are not a reason to stop here
    if pregrasp_deg is not None:
        target = np.broadcast_to(np.asarray(pregrasp_deg, dtype=float), idx.shape)
        slew = limits.max_slew_deg_per_s * hand.period_s
        n_move = int(np.ceil(np.max(np.abs(target - limits.open_deg)) / slew)) + PREGRASP_SETTLE
        for _ in range(n_move):
            command[idx] = np.clip(target, limits.min_deg, limits.max_deg)
            reading = hand.step(command)
            seen |= reading.faults
        if np.any(reading.force_n[idx] > threshold_n):
            raise HandError(
                f"fingers {idx[reading.force_n[idx] > threshold_n].tolist()} already touch the "
                f"object at their pre-grasp position {np.round(target, 1).tolist()} degrees; "
                "the object moved: identify again"
            )
    step = speed_deg_per_s * hand.period_s
    n_max = int(np.ceil((limits.max_deg - limits.open_deg) / step)) + 2
    for _ in range(n_max):
        seen |= reading.faults
        touched = reading.force_n[idx] > threshold_n
        newly = touched & np.isnan(contact)
        contact[newly] = command[idx[newly]]
        if not np.any(np.isnan(contact)):
            return contact, replace(reading, faults=seen)
        moving = idx[np.isnan(contact)]
        command[moving] = np.minimum(command[moving] + step, limits.max_deg)
        reading = hand.step(command)
    raise HandError(
        f"fingers {idx[np.isnan(contact)].tolist()} reached {limits.max_deg} degrees without "
        f"a force above {threshold_n} N; check that the object is in the hand and the "
        "sensors are connected"
    )


def open_loop_trial(
    hand: Hand,
    fingers: Sequence[int],
    command_deg: npt.ArrayLike,
    threshold_n: float = 0.2,
    seed: int | None = None,
) -> TrialLog:
    """Approach, then play a position command relative to contact (identification grasp).

    Parameters
    ----------
    command_deg : array_like, shape (N,) or (fingers, N)
        Servo position relative to contact for each sample (degrees).
    seed : int, optional
        Seed of the trial's randomness (see :meth:`Hand.reset`).
    """
    first = hand.reset(seed)
    contact, reading = approach(hand, fingers, threshold_n, first=first)
    cmd = np.broadcast_to(
        np.asarray(command_deg, dtype=float), (len(fingers), np.shape(command_deg)[-1])
    )
    return _run(hand, fingers, contact, reading, lambda k, y: cmd[:, k], cmd.shape[1])


def run_trial(
    hand: Hand,
    fingers: Sequence[int],
    controllers: Sequence[control.TransferFunction],
    reference_n: npt.ArrayLike,
    feedforward: npt.ArrayLike | None = None,
    threshold_n: float = 0.2,
    seed: int | None = None,
    approach_speed_deg_per_s: float = APPROACH_SPEED_DEG_PER_S,
    pregrasp_deg: npt.ArrayLike | None = None,
) -> TrialLog:
    """One grasp under force control: approach, then N samples of ``u = C (r + uf - y)``.

    The command stays between the contact position and the end of the servo's range (a
    cable finger pulls, it cannot push), and C integrates the command it applied, so it
    never winds up against either bound.

    Parameters
    ----------
    hand : Hand
        Backend.
    fingers : sequence of int
        Controlled fingers.
    controllers : sequence of control.TransferFunction
        One feedback controller C per finger (proper, same period as the hand).
    reference_n : array_like, shape (N,) or (fingers, N)
        Force reference (N).
    feedforward : array_like, optional
        Learning signal uf, same shape as the reference (N); zero when omitted.
    threshold_n : float
        Contact threshold (N).
    seed : int, optional
        Seed of the trial's randomness (see :meth:`Hand.reset`).
    approach_speed_deg_per_s : float
        Closing speed before contact (degrees per second); a servo's lag carries it past
        the contact position, so a faster approach starts force control with more force.
    pregrasp_deg : array_like, optional
        Pre-grasp posture of each finger (degrees), see :func:`approach`.
    """
    if len(controllers) != len(fingers):
        raise DataError(
            f"expected one controller per finger ({len(fingers)}), found {len(controllers)}"
        )
    n = np.shape(reference_n)[-1]
    r = np.broadcast_to(np.asarray(reference_n, dtype=float), (len(fingers), n))
    uf = (
        np.zeros_like(r)
        if feedforward is None
        else np.broadcast_to(np.asarray(feedforward, dtype=float), r.shape)
    )
    for C in controllers:
        if C.dt is True or not np.isclose(float(C.dt), hand.period_s, rtol=1e-9):
            raise DataError(
                f"expected controllers at the hand's period {hand.period_s} s, found dt = "
                f"{C.dt}; design C at the hand's sample period"
            )
    filters = [DiscreteFilter(C) for C in controllers]
    first = hand.reset(seed)
    contact, reading = approach(
        hand, fingers, threshold_n, approach_speed_deg_per_s, first, pregrasp_deg
    )

    watch = _OBSERVER.get()

    # A cable finger cannot push: no command below contact, none beyond the servo's range;
    # C integrates the command it was allowed (no wind-up against either bound).
    upper = hand.limits.max_deg - contact

    def control_law(k: int, y: Array) -> Array:
        if watch is not None:
            watch(k, n, tuple(int(i) for i in fingers), r[:, k], y)
        e = r[:, k] + uf[:, k] - y
        return np.array([f.step(e[i : i + 1], 0.0, upper[i])[0] for i, f in enumerate(filters)])

    log = _run(hand, fingers, contact, reading, control_law, n)
    return TrialLog(
        log.fingers,
        r.copy(),
        log.force_n,
        log.servo_deg,
        uf.copy(),
        r - log.force_n,
        contact,
        log.time_s,
        log.faults,
    )


def _run(
    hand: Hand,
    fingers: Sequence[int],
    contact: Array,
    reading: Reading,
    law: Callable[[int, Array], Array],
    n: int,
) -> TrialLog:
    idx = np.asarray(fingers, dtype=int)
    command = np.full(hand.n_fingers, hand.limits.open_deg, dtype=float)
    command[idx] = contact
    force = np.empty((idx.size, n))
    servo = np.empty((idx.size, n))
    time = np.empty(n)
    faults = Fault.NONE
    for k in range(n):
        force[:, k] = reading.force_n[idx]
        time[k] = reading.time_s
        faults |= reading.faults
        u = law(k, force[:, k])
        servo[:, k] = u
        command[idx] = contact + u
        reading = hand.step(command)
    faults |= reading.faults
    zeros = np.zeros_like(force)
    return TrialLog(
        tuple(int(i) for i in idx), zeros, force, servo, zeros, zeros, contact, time, faults
    )


STEP_MIN_DEG, STEP_MAX_DEG = 0.3, 1.0
"""Range of the identification staircase's steps (degrees): most steps clear a hobby
servo's dead band (0.45 degrees for the thumb's, 0.9 for the 9 g fingers')."""
HOLD_SAMPLES = (3, 7)
"""Shortest and longest hold of a staircase step (samples, drawn uniformly): about one
to three time constants of the paper's plant, long enough to see each step settle."""
RISE_FRACTION = 0.35
"""The staircase rises to the force cap over at most this fraction of its samples; the
rest steps up and down around the operating range (:func:`next_level`)."""
BAND = (0.5, 1.0)
"""After the rise the force is kept between these fractions of the cap: the range the
learning holds (the cap is 1.2 times the reference)."""
SWING_FRACTION = 0.25
"""Size of an up-and-down step after the rise, as a fraction of the cap (force)."""
MAX_LEVEL_DEG = 10.0
"""The identification input never goes further past contact (degrees): a finger whose
force does not follow its servo (a dead sensor, a slipping object) must not be driven
on until its cable or the board's force reflex stops it."""


def next_level(
    level_deg: float,
    force_n: float,
    threshold_n: float,
    cap_n: float,
    rising: bool,
    rng: np.random.Generator,
    scale: float = 1.0,
) -> tuple[float, bool]:
    """The next level of the identification input (degrees past contact).

    Two phases. While ``rising``, a step up sized from the force so far: the gain seen
    (``(force_n - threshold_n) / level_deg``) turns a quarter of the force left to the cap
    into degrees, within :data:`STEP_MIN_DEG` to :data:`STEP_MAX_DEG` (the largest before
    any force has risen). The rise ends when the next step would pass the cap. Then steps
    of random sign and size (0.5-1.5 times :data:`SWING_FRACTION` of the cap, in degrees
    through the gain seen) keep the force within :data:`BAND` of the cap: a step that
    would leave the band goes the other way. The level stays within 0 to
    :data:`MAX_LEVEL_DEG`. The up-and-down steps are what show the
    plant's poles (a rising staircase alone identifies the DC gain well and the poles
    poorly: on the paper's plant with 0.15 N of noise, pole errors up to 0.17 against 0.03).
    ``scale`` shrinks every step (a repeated experiment after the force reflex tripped).

    Returns
    -------
    level_deg : float
        The new level (degrees).
    rising : bool
        Whether the rise goes on.
    """
    factor = rng.uniform(0.5, 1.5)
    rise = force_n - threshold_n
    least, most = scale * STEP_MIN_DEG, scale * STEP_MAX_DEG
    if level_deg <= 0.0 or rise <= 0.0:
        return min(level_deg + most, MAX_LEVEL_DEG), True
    gain = rise / level_deg  # N per degree seen so far
    if rising:
        step = float(np.clip(factor * 0.25 * (cap_n - force_n) / gain, least, most))
        if force_n + step * gain < cap_n:
            return min(level_deg + step, MAX_LEVEL_DEG), True
    step = max(scale * factor * SWING_FRACTION * cap_n / gain, least)
    lo, hi = BAND[0] * cap_n, BAND[1] * cap_n
    sign = 1.0 if rng.uniform() < 0.5 else -1.0
    if not lo <= force_n + sign * step * gain <= hi:
        sign = -sign
    return float(np.clip(level_deg + sign * step, 0.0, MAX_LEVEL_DEG)), False


def _raise_faults(reading: Reading) -> None:
    """An identification grasp stops at the first fault, the reflex told apart."""
    if reading.faults:
        kind = ReflexError if reading.faults & Fault.FORCE_LIMIT else HandError
        raise kind(f"the hand reported {reading.faults.names} during identification")


def identification_grasp(
    hand: Hand,
    fingers: Sequence[int],
    seed: int,
    n_samples: int = 90,
    threshold_n: float = 0.2,
    max_force_n: npt.ArrayLike = 12.0,
    scale: float = 1.0,
) -> tuple[Array, Array, Array]:
    """The identification grasp on any hand, trimmed to contact, for each finger.

    A slow approach (10 deg/s, times ``scale``) finds each finger's contact position;
    then, from an open hand, a plain position command goes to 2 degrees short of contact,
    waits, and plays
    steps relative to contact, held 3-7 samples (:data:`HOLD_SAMPLES`), each chosen by
    :func:`next_level` from the force so far: a staircase rising from contact towards
    ``max_force_n`` (the paper's closing grasp), then steps up and down that keep the force
    between half the cap and the cap, the range the learning holds. A finger whose force
    passes ``max_force_n`` steps down at once, so a stiffer plant than expected never
    drives the sensor into saturation or the board into its force reflex. Each finger's
    log is kept from its first sample
    above ``threshold_n`` on (:func:`graspilc.sysid.trim_to_contact`), cut to the
    shortest so that the arrays stack. ``scale`` (at most 1) shrinks the approach's speed
    and every step, for a stiff or lightly damped finger whose overshoot tripped the force
    reflex.

    Raises
    ------
    ReflexError
        The force reflex tripped (a stiffer or less damped finger than the steps allow).
    HandError
        Any other fault.

    Returns
    -------
    u : ndarray, shape (fingers, M)
        Servo command relative to the contact position (degrees).
    y : ndarray, shape (fingers, M)
        Fingertip force through the FSR path (N).
    contact_deg : ndarray, shape (fingers,)
        Servo position at contact (degrees).
    """
    idx = np.asarray(fingers, dtype=int)
    contact, touched = approach(
        hand, idx, threshold_n, speed_deg_per_s=10.0 * scale, first=hand.reset(seed)
    )
    _raise_faults(touched)
    start = contact - 2.0
    lead = np.linspace(hand.limits.open_deg, start, 8)
    n_lead = lead.shape[0] + 10
    plan = np.concatenate(
        [lead.T, np.repeat(start[:, None], 10, axis=1), np.repeat(contact[:, None], n_samples, 1)],
        axis=1,
    )
    rng = np.random.default_rng(seed)
    reading = hand.reset(seed)
    command = np.full(hand.n_fingers, hand.limits.open_deg)
    force = np.empty(plan.shape)
    cap = np.broadcast_to(np.asarray(max_force_n, dtype=float), idx.shape)
    level = np.zeros(idx.size)
    hold = np.zeros(idx.size, dtype=int)
    rising = np.ones(idx.size, dtype=bool)
    lo, hi = HOLD_SAMPLES
    for k in range(plan.shape[1]):
        force[:, k] = reading.force_n[idx]
        _raise_faults(reading)
        j = k - n_lead  # sample of the staircase
        for i in range(idx.size):
            if j < 0:
                continue
            over = force[i, k] > cap[i]  # never held above the cap: step down at once
            if hold[i] == 0 or over:
                keep_rising = rising[i] and not over and j < RISE_FRACTION * n_samples
                level[i], rising[i] = next_level(
                    level[i], force[i, k], threshold_n, cap[i], bool(keep_rising), rng, scale
                )
                hold[i] = int(rng.integers(lo, hi + 1))
            hold[i] -= 1
            plan[i, k:] = contact[i] + level[i]
        command[idx] = plan[:, k]
        reading = hand.step(command)
    _raise_faults(reading)
    logs = [trim_to_contact(plan[i], force[i], threshold_n) for i in range(idx.size)]
    m = min(y.size for _, y, _ in logs)
    u = np.array([ur[:m] + plan[i, k0] - contact[i] for i, (ur, _, k0) in enumerate(logs)])
    return u, np.array([y[:m] for _, y, _ in logs]), contact
