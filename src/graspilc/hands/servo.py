"""The hobby servo behind each finger, and the pulses the board sends it.

An analog hobby servo (the thumb's MG995-class, the fingers' SG90s) reads one pulse every
servo frame and compares its width with its potentiometer's: within the dead band it does
nothing; outside, its pulse stretcher drives the motor at full voltage, toward the pulse,
for a time proportional to the position error (the whole frame from
:attr:`ServoSpec.full_drive_deg` of error on). The motor's torque falls linearly with
speed from the stall torque to zero at the no-load speed; the gear train between motor and
horn has backlash. :class:`ServoSpec` holds those numbers, from the datasheets where they
give them; :func:`drive_fraction` is the comparator and the pulse stretcher.

What the board sends is defined once, in the firmware's pin map (``firmware/pins.h``,
shipped with the package as ``assets/pins.h``): the pulse width of 0 and 180 degrees per
finger and the pulse dither (:class:`ServoCalibration`). Every model of the board reads it
from there.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np
import numpy.typing as npt

from graspilc.errors import HandError

__all__ = [
    "SERVO_FRAME_S",
    "ServoSpec",
    "MG995",
    "SG90",
    "HAND_SERVOS",
    "ServoCalibration",
    "BOARD",
    "pins_h_path",
    "drive_fraction",
]

Array = npt.NDArray[np.float64]

SERVO_FRAME_S = 0.020
"""Servo pulse frame (s): a hobby servo reads one pulse width every 20 ms (50 Hz)."""


@dataclass(frozen=True)
class ServoSpec:
    """One hobby servo's figures.

    Attributes
    ----------
    name : str
        The servo class.
    stall_torque_nm : float
        Stall torque at the supply used (N m).
    s_per_60deg : float
        No-load speed, as datasheets give it: seconds per 60 degrees.
    deadband_us : float
        Dead band width (us of pulse width): a position error smaller than this is not
        driven.
    backlash_deg : float
        Play of the gear train at the horn (degrees, total); not on the datasheets.
    pot_noise_deg : float
        Standard deviation of the potentiometer's reading per frame (degrees).
    full_drive_deg : float
        Pulse stretcher: the position error from which the motor is driven for the whole
        frame (degrees); below it the drive time is proportional to the error. Not on the
        datasheets: chosen so that a free horn moves about one error per frame
        (no-load speed x 20 ms / full_drive_deg = 1.2 MG995, 1.5 SG90); more hunts.
    rotor_inertia_kgm2 : float
        Motor and gears reflected to the output shaft (kg m^2).
    gear_friction_nm : float
        Dry friction of the gear train at the output shaft (N m): what holds the horn
        between the motor's drive pulses against a load smaller than it.
    """

    name: str
    stall_torque_nm: float
    s_per_60deg: float
    deadband_us: float
    backlash_deg: float
    pot_noise_deg: float
    full_drive_deg: float
    rotor_inertia_kgm2: float
    gear_friction_nm: float

    @property
    def no_load_speed_rad_s(self) -> float:
        """No-load speed of the output shaft (rad/s)."""
        return float(np.radians(60.0) / self.s_per_60deg)

    @property
    def back_emf_damping_nms(self) -> float:
        """Slope of the torque-speed line (N m s/rad): what the motor's stall torque less
        the gears' friction leaves at the no-load speed is taken by the back-EMF."""
        return (self.stall_torque_nm - self.gear_friction_nm) / self.no_load_speed_rad_s


MG995 = ServoSpec(
    # TowerPro MG995 datasheet: stall torque 9.4 kgf cm at 4.8 V, 11 kgf cm at 6 V (the
    # thumb's own 5-6 V supply: 1.0 N m); operating speed 0.17 s/60 deg at 4.8 V (0.13 s
    # at 6 V; the slower figure is taken); dead band width 5 us.
    name="MG995",
    stall_torque_nm=1.0,
    s_per_60deg=0.17,
    deadband_us=5.0,
    # Metal gears, about half a degree of play at the horn; a pot read to +-0.05 deg.
    backlash_deg=0.5,
    pot_noise_deg=0.05,
    full_drive_deg=6.0,
    rotor_inertia_kgm2=1e-3,
    gear_friction_nm=0.1,
)
"""The thumb's 55 g servo."""

SG90 = ServoSpec(
    # TowerPro SG90 datasheet: stall torque 1.8 kgf cm (0.176 N m) at 4.8 V; operating
    # speed 0.1 s/60 deg at 4.8 V; dead band width 10 us.
    name="SG90",
    stall_torque_nm=0.176,
    s_per_60deg=0.10,
    deadband_us=10.0,
    # Nylon gears: about a degree of play at the horn.
    backlash_deg=1.0,
    pot_noise_deg=0.1,
    full_drive_deg=8.0,
    rotor_inertia_kgm2=1.5e-4,
    gear_friction_nm=0.018,
)
"""The four fingers' 9 g micro servos."""

HAND_SERVOS: tuple[ServoSpec, ...] = (MG995, SG90, SG90, SG90, SG90)
"""The servo of each finger, in :data:`~graspilc.hands.base.FINGERS` order."""


def pins_h_path() -> Path:
    """The firmware's pin map as the package ships it (``firmware/pins.h``)."""
    return Path(str(resources.files("graspilc.hands") / "assets" / "pins.h"))


@dataclass(frozen=True)
class ServoCalibration:
    """Pulse widths at 0 and 180 degrees per finger (us), as in ``firmware/pins.h``, and
    the pulse dither (``DITHER_COUNTS``, us): frames of a period carry +, -, + it."""

    min_us: Array
    max_us: Array
    dither_us: Array = field(default_factory=lambda: np.zeros(5))

    @classmethod
    def from_pins_h(cls, path: Path | None = None) -> ServoCalibration:
        """Read ``SERVO_MIN_US``, ``SERVO_MAX_US`` and ``DITHER_COUNTS`` from the pin map.

        ``DITHER_COUNTS`` are Timer1 counts of 0.5 us.
        """
        source = path or pins_h_path()
        text = source.read_text()
        arrays = {}
        for name in ("SERVO_MIN_US", "SERVO_MAX_US", "DITHER_COUNTS"):
            m = re.search(rf"{name}\[[^\]]*\]\s*=\s*\{{([^}}]*)\}}", text)
            if m is None:
                raise HandError(f"expected {name} = {{...}} in {source}, found none")
            arrays[name] = np.array([float(v) for v in m[1].split(",")])
            if arrays[name].shape != (5,):
                raise HandError(
                    f"expected five values (one per finger) in {name} of {source}, found "
                    f"{arrays[name].size}"
                )
        return cls(arrays["SERVO_MIN_US"], arrays["SERVO_MAX_US"], 0.5 * arrays["DITHER_COUNTS"])

    @property
    def us_per_deg(self) -> Array:
        """Pulse width per degree of each finger (us)."""
        return (self.max_us - self.min_us) / 180.0

    @property
    def dither_deg(self) -> Array:
        """The pulse dither of each finger in degrees of its servo."""
        return self.dither_us / self.us_per_deg

    def intended_us(self, cdeg: npt.ArrayLike) -> Array:
        """The pulse width the firmware means for a position in centidegrees (us).

        ``cdeg_to_us`` of ``pins.h``: ``min + round(cdeg * span / 18000)``, half up.
        """
        c = np.asarray(cdeg, dtype=np.int64)
        span = (self.max_us - self.min_us).astype(np.int64)
        return self.min_us + (c * span + 9000) // 18000

    def to_deg(self, width_us: npt.ArrayLike) -> Array:
        """Servo position (degrees) a pulse of this width commands; 0 before any pulse."""
        w = np.asarray(width_us, dtype=float)
        deg = 180.0 * (w - self.min_us) / (self.max_us - self.min_us)
        return np.where(w > 0, np.clip(deg, 0.0, 180.0), 0.0)


BOARD = ServoCalibration.from_pins_h()
"""The board's pulse calibration and dither, read from the shipped ``pins.h``."""


def drive_fraction(error_deg: Array, deadband_deg: Array, full_drive_deg: Array) -> Array:
    """The analog servo's comparator and pulse stretcher for one frame.

    Parameters
    ----------
    error_deg : ndarray
        Pulse position minus potentiometer reading (degrees).
    deadband_deg : ndarray
        Dead band width (degrees): errors of this size or smaller are not driven.
    full_drive_deg : ndarray
        Error from which the motor is on for the whole frame (degrees).

    Returns
    -------
    ndarray
        Signed fraction of the frame the motor is driven at full voltage (-1 to 1).
    """
    e = np.asarray(error_deg, dtype=float)
    on = np.minimum(np.abs(e) / full_drive_deg, 1.0)
    return np.where(np.abs(e) > deadband_deg, np.sign(e) * on, 0.0)
