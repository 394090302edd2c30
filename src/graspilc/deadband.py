"""The servo dead band of each finger, measured from the force of a finger in contact.

A hobby servo ignores a pulse that is within its dead band of its potentiometer. With a
finger pressing on an object, a servo that moves changes the fingertip force, so the
force tells, without any sensor on the servo, the smallest change of pulse width that
moves it. :func:`measure_deadband` closes the fingers on the object, presses them
lightly, and steps each command down and up in small pulse increments, reversing
after every move: a servo at rest sits at the edge of its band on the side it came from,
so the smallest reversing step that moves it is the width of the band, the datasheets'
"dead band width". It works on any
:class:`~graspilc.hands.base.Hand`; the board's dither, which exists to hide the dead
band, hides it from this measurement too, so measure with it off where the hand allows.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from graspilc.errors import ConfigError, HandError
from graspilc.hands.base import Hand
from graspilc.hands.calibration import MAX_DEADBAND_US
from graspilc.hands.servo import BOARD, ServoCalibration
from graspilc.loop import approach
from graspilc.objects import FINGERS

__all__ = ["DeadbandResult", "measure_deadband"]

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class DeadbandResult:
    """What :func:`measure_deadband` found for each finger measured.

    Attributes
    ----------
    fingers : tuple of str
        The fingers measured, in :data:`FINGERS` order.
    reversals_us : ndarray, shape (fingers, reversals)
        Each reversing pulse step that moved the servo (us); NaN where no step up to
        the largest tried did.
    us_per_deg : ndarray, shape (fingers,)
        Pulse width per degree of each finger's servo (the board's ``pins.h``).
    """

    fingers: tuple[str, ...]
    reversals_us: Array
    us_per_deg: Array

    @property
    def deadband_us(self) -> Array:
        """Width of the band of pulses the servo ignores (us): the median reversing step."""
        return np.asarray(np.median(self.reversals_us, axis=1), dtype=float)

    @property
    def deadband_deg(self) -> Array:
        """The dead band in degrees of each servo."""
        return self.deadband_us / self.us_per_deg


def measure_deadband(
    hand: Hand,
    fingers: Sequence[str] = FINGERS,
    seed: int = 0,
    preload_deg: float = 1.0,
    step_us: float = 1.0,
    max_step_us: float = MAX_DEADBAND_US,
    reversals: int = 4,
    hold_samples: int = 6,
    average_samples: int = 3,
    moved_n: float = 0.15,
    contact_threshold_n: float = 0.2,
    calibration: ServoCalibration = BOARD,
) -> DeadbandResult:
    """Find each finger's servo dead band from its force, stepping the command in contact.

    The fingers close on the object at 10 deg/s to contact, go ``preload_deg`` further
    and settle; then each command steps down by ``step_us`` more every
    ``hold_samples`` samples until the force (the mean of the last ``average_samples``
    of a hold) falls by more than ``moved_n`` from its value at rest before the first
    step: that step moved the servo (or, for a servo that follows every change, made the
    force change by ``moved_n``). The command then reverses from where it is and steps
    up until the force rises, and so on for ``reversals`` steps. The fingers are
    measured together, each on its own steps.

    Parameters
    ----------
    hand : Hand
        Any backend holding an object within reach of ``fingers``.
    fingers : sequence of str
        Fingers to measure, among :data:`FINGERS`.
    seed : int
        Seed of the hand's reset.
    preload_deg : float
        Command past contact before the steps (degrees): enough to keep the band taut,
        little enough that the servo holds the load without driving.
    step_us, max_step_us : float
        Increment of the reversing step and its largest value (us of pulse width).
    reversals : int
        Reversing steps per finger (each one moves the servo once).
    hold_samples, average_samples : int
        Samples each command is held, and the last of them averaged for its force.
    moved_n : float
        Force change that means the servo moved (N): several times the noise of an
        average, well below the force of a dead band of travel.
    contact_threshold_n : float
        Force of first contact in the approach (N).
    calibration : ServoCalibration
        Pulse widths per degree of each finger (default: the board's ``pins.h``).

    Returns
    -------
    DeadbandResult
        The reversing steps of each finger, its dead band in us and degrees.

    Notes
    -----
    The force shows the dead band only while the gear train holds the load between the
    servo's drive pulses. Under a load that back-drives it (on the analog model of
    :mod:`graspilc.hands.servo`, above its gear friction: about 1.8 N at the thumb's pad,
    0.4 N at a finger's) the servo sits at the edge of its band the load pushes it to and
    follows every change of the command, and so does a servo dithered by the board.

    Raises
    ------
    ConfigError
        Unknown fingers or parameters out of range.
    HandError
        The hand reported a fault.
    """
    unknown = [f for f in fingers if f not in FINGERS]
    if unknown or not fingers:
        raise ConfigError(f"expected fingers among {FINGERS}, found {list(fingers)}")
    if not (0 < step_us <= max_step_us and reversals >= 1 and moved_n > 0):
        raise ConfigError(
            f"expected 0 < step_us <= max_step_us, reversals >= 1 and moved_n > 0, found "
            f"{step_us}, {max_step_us}, {reversals}, {moved_n}"
        )
    if not 1 <= average_samples <= hold_samples:
        raise ConfigError(
            f"expected 1 <= average_samples <= hold_samples, found {average_samples}, "
            f"{hold_samples}"
        )
    idx = np.array([FINGERS.index(f) for f in FINGERS if f in fingers])
    us_per_deg = calibration.us_per_deg[idx]
    contact, reading = approach(
        hand, idx, contact_threshold_n, speed_deg_per_s=10.0, first=hand.reset(seed)
    )
    command = reading.servo_deg.copy()
    base = contact + preload_deg

    def hold(target: Array) -> Array:
        nonlocal reading
        command[idx] = target
        forces = []
        for _ in range(hold_samples):
            reading = hand.step(command)
            if reading.faults:
                raise HandError(f"the hand reported {reading.faults.names} while measuring")
            forces.append(reading.force_n[idx])
        return np.mean(forces[-average_samples:], axis=0)

    for _ in range(3):
        rest_force = hold(base)
    n = idx.size
    found = np.full((n, reversals), np.nan)
    count = np.zeros(n, dtype=int)
    sign = -np.ones(n)  # the servo came from below: the first step down reverses
    offset = np.zeros(n)
    while (count < reversals).any():
        active = count < reversals
        offset = np.where(active, offset + step_us, 0.0)
        force = hold(base + sign * offset / us_per_deg)
        moved = active & (sign * (force - rest_force) > moved_n)
        lost = active & ~moved & (offset >= max_step_us)
        for i in np.flatnonzero(moved | lost):
            found[i, count[i]] = offset[i] if moved[i] else np.nan
            count[i] += 1
        turn = moved | lost
        base = np.where(turn, base + sign * offset / us_per_deg, base)
        sign = np.where(turn, -sign, sign)
        offset = np.where(turn, 0.0, offset)
        if turn.any():  # a turned finger's rest force is read before its next step
            rest = hold(base + sign * offset / us_per_deg)
            rest_force = np.where(turn, rest, rest_force)
    return DeadbandResult(tuple(FINGERS[i] for i in idx), found, us_per_deg)
