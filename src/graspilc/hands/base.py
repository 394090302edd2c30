"""The Hand interface every backend implements, its readings and its safety limits.

A hand is driven one control period at a time: :meth:`Hand.step` takes one servo
command per finger (degrees, 0 = open, larger = more closed) and returns a
:class:`Reading` of every fingertip. The controller and campaign code are the same for
every backend; backends differ only in where the physics is.
"""

from __future__ import annotations

import abc
import enum
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from graspilc.closing import Closing
from graspilc.errors import DataError
from graspilc.objects import FINGERS, SAMPLE_PERIOD_S

__all__ = ["FINGERS", "SAMPLE_PERIOD_S", "Fault", "SafetyLimits", "Reading", "Hand"]


class Fault(enum.IntFlag):
    """Fault flags of a reading; any flag set makes a trial unusable for learning."""

    NONE = 0
    WATCHDOG = 1  # the board saw no valid command in time and opened the hand
    FORCE_LIMIT = 2  # a finger's force exceeded the reflex limit; it stopped closing
    LOST_FRAMES = 4  # telemetry frames were missing or damaged
    DISCONNECTED = 8  # the link to the hand is gone
    SENSOR = 16  # a sensor reading is implausible

    @property
    def names(self) -> list[str]:
        """Names of the flags that are set, for logs and the store."""
        return [f.name for f in Fault if f and f in self and f.name]


@dataclass(frozen=True)
class SafetyLimits:
    """Limits every backend enforces on the commands it is given.

    Parameters
    ----------
    min_deg, max_deg : float
        Servo range (degrees); commands are clamped into it.
    open_deg : float
        Position the hand is released to (degrees).
    max_slew_deg_per_s : float
        Fastest the command may move (degrees per second); hobby servos without load
        turn at about 0.1 s per 60 degrees, so 600 deg/s is their physical bound.
    force_limit_n : float
        Force reflex: above it a finger is not allowed to close further (N).
    """

    min_deg: float = 0.0
    max_deg: float = 180.0
    open_deg: float = 0.0
    max_slew_deg_per_s: float = 600.0
    force_limit_n: float = 18.0

    def __post_init__(self) -> None:
        if not self.min_deg <= self.open_deg <= self.max_deg:
            raise DataError(
                f"expected min_deg <= open_deg <= max_deg, found {self.min_deg}, "
                f"{self.open_deg}, {self.max_deg}; set open_deg inside the servo range"
            )
        if self.max_slew_deg_per_s <= 0 or self.force_limit_n <= 0:
            raise DataError("max_slew_deg_per_s and force_limit_n must be positive")

    def clamp(
        self,
        command_deg: npt.ArrayLike,
        previous_deg: npt.ArrayLike,
        period_s: float,
        force_n: npt.ArrayLike | None = None,
    ) -> npt.NDArray[np.float64]:
        """Clamp commands to the range, the slew rate, and the force reflex.

        Parameters
        ----------
        command_deg : array_like
            Requested servo positions (degrees), one per finger.
        previous_deg : array_like
            Positions commanded in the previous period (degrees).
        period_s : float
            Control period (s), for the slew limit.
        force_n : array_like, optional
            Latest fingertip forces (N); a finger above ``force_limit_n`` may open but
            not close.

        Returns
        -------
        ndarray
            The commands the backend will apply.
        """
        cmd = np.asarray(command_deg, dtype=float)
        prev = np.asarray(previous_deg, dtype=float)
        if not np.all(np.isfinite(cmd)):
            raise DataError(f"expected finite servo commands in degrees, found {cmd}")
        step = self.max_slew_deg_per_s * period_s
        # minimum/maximum: np.clip's numbers at a fraction of its cost (called every sample)
        out = np.minimum(np.maximum(cmd, prev - step), prev + step)
        if force_n is not None:
            over = np.asarray(force_n, dtype=float) > self.force_limit_n
            out = np.where(over, np.minimum(out, prev), out)
        return np.minimum(np.maximum(out, self.min_deg), self.max_deg)


@dataclass(frozen=True)
class Reading:
    """One sample of the whole hand.

    Attributes
    ----------
    time_s : float
        Time stamp of the sample (s), on the clock of the backend (the board's for
        the real hand).
    force_n : ndarray, shape (5,)
        Fingertip forces after the sensor path (N), in :data:`FINGERS` order.
    servo_deg : ndarray, shape (5,)
        Servo positions commanded in this period (degrees), after the limits.
    faults : Fault
        Fault flags; anything but ``Fault.NONE`` spoils the trial.
    sequence : int
        Sample counter of the backend.
    """

    time_s: float
    force_n: npt.NDArray[np.float64]
    servo_deg: npt.NDArray[np.float64]
    faults: Fault = Fault.NONE
    sequence: int = 0
    extras: dict[str, float] = field(default_factory=dict)


class Hand(Closing):
    """A five-finger hand driven one control period at a time.

    Subclasses set ``period_s`` and ``limits`` and implement :meth:`reset`,
    :meth:`step` and :meth:`release`. A hand is a context manager that releases (opens)
    the hand and closes the connection on exit, whatever happened inside.
    """

    period_s: float = SAMPLE_PERIOD_S
    limits: SafetyLimits = SafetyLimits()
    n_fingers: int = len(FINGERS)

    @abc.abstractmethod
    def reset(self, seed: int | None = None) -> Reading:
        """Open the hand, place the object, and return the first reading.

        Parameters
        ----------
        seed : int, optional
            Reseed the backend's randomness (sensor noise, plant spread) for the trial
            that follows, so that a trial is a deterministic function of its seed and
            a resumed campaign repeats exactly what an uninterrupted one does. A real
            hand has no randomness to seed and ignores it.
        """

    @abc.abstractmethod
    def step(self, servo_deg: npt.ArrayLike) -> Reading:
        """Apply one command per finger (degrees) for one period and read the hand."""

    @abc.abstractmethod
    def release(self) -> None:
        """Open every finger now (safe state)."""

    def close(self) -> None:
        """Release the hand and free its resources; default: release only."""
        self.release()
