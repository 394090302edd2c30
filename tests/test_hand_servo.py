"""The analog hobby-servo model against what its datasheets state, and the one dither."""

import dataclasses
import re

import numpy as np
import pytest
from numpy.testing import assert_allclose

from graspilc.errors import ConfigError, HandError
from graspilc.hands.mujoco import DEADBAND_DEG, DITHER_DEG, MujocoHand
from graspilc.hands.servo import (
    BOARD,
    HAND_SERVOS,
    MG995,
    SG90,
    ServoCalibration,
    drive_fraction,
    pins_h_path,
)
from graspilc.hands.simavr import FIRMWARE_DIR

H = 0.0568 / 28  # the physics step


def _quiet(**changes: float) -> tuple:
    """The hand's servos without potentiometer noise (a test of one effect at a time)."""
    return tuple(dataclasses.replace(s, pot_noise_deg=0.0, **changes) for s in HAND_SERVOS)


def _hold(hand: MujocoHand, pulse_deg: np.ndarray, periods: int) -> np.ndarray:
    """Send the same pulses every frame for ``periods``; the horn angles after each."""
    out = []
    for _ in range(periods):
        hand.step_pulses([(0.0, pulse_deg), (0.020, pulse_deg), (0.040, pulse_deg)])
        out.append(hand.servo_angle_deg())
    return np.array(out)


def test_drive_is_zero_within_the_dead_band_and_grows_with_the_error():
    e = np.array([0.2, -0.4, 0.6, -2.0, 9.0])
    assert_allclose(drive_fraction(e, 0.5, 4.0), [0.0, 0.0, 0.15, -0.5, 1.0])


def test_a_step_smaller_than_the_dead_band_does_not_move_the_horn_a_larger_one_does():
    for finger in (0, 1):  # the MG995 thumb and an SG90 finger
        hand = MujocoHand("dowel", noise_std_n=0.0, servo="analog", servos=_quiet())
        hand.reset()
        pulse = np.full(5, 10.0)
        rest = _hold(hand, pulse, 20)[-1]
        # from rest a pulse 0.6 dead band away: never driven (the horn only creeps
        # under the band's load through the gears' soft friction, < 0.1 degree here)
        pulse[finger] = rest[finger] + 0.6 * DEADBAND_DEG[finger]
        small = _hold(hand, pulse, 3)[-1]
        assert small[finger] == pytest.approx(rest[finger], abs=0.1)
        pulse[finger] = small[finger] + 3.0 * DEADBAND_DEG[finger]
        large = _hold(hand, pulse, 3)[-1]
        assert large[finger] - small[finger] > 1.5 * DEADBAND_DEG[finger]


@pytest.mark.parametrize("finger, spec", [(0, MG995), (1, SG90)])
def test_no_load_speed_is_the_datasheets(finger: int, spec) -> None:
    hand = MujocoHand("dowel", noise_std_n=0.0, servo="analog", servos=_quiet(backlash_deg=0.0))
    hand.model.tendon_stiffness[hand._cables] = 0.0  # the band unhooked: no load at all
    hand.reset()
    pulse = np.zeros(5)
    pulse[finger] = 60.0
    angles = [hand.servo_angle_deg()[finger]]
    for _ in range(3):  # frame by frame, full drive all the way (error > full_drive_deg)
        hand.step_pulses([(0.0, pulse), (0.020, pulse), (0.040, pulse)])
        angles.append(hand.servo_angle_deg()[finger])
    speed = (angles[2] - angles[1]) / 0.0568  # past the motor's spin-up
    assert speed == pytest.approx(60.0 / spec.s_per_60deg, rel=0.12)


def test_stall_torque_reaches_the_band_and_the_pad():
    hand = MujocoHand("spool", noise_std_n=0.0, servo="analog")
    hand.reset()
    pulse = np.zeros(5)
    pulse[0] = 80.0  # far past contact: the motor driven the whole frame, stalled
    _hold(hand, pulse, 20)
    tension = hand.cable_tension_n()[0]
    horn_torque = tension * 0.012  # the MG995's 12 mm horn
    assert horn_torque == pytest.approx(MG995.stall_torque_nm - MG995.gear_friction_nm, rel=0.1)
    assert hand.true_force_n()[0] > 10.0  # the spool's reference is within the thumb's reach


def test_one_dither_the_board_emits_and_the_models_use():
    """firmware/pins.h's DITHER_COUNTS (0.5 us counts) are the models' dither."""
    text = (FIRMWARE_DIR / "pins.h").read_text()
    found = re.search(r"DITHER_COUNTS\[[^\]]*\]\s*=\s*\{([^}]*)\}", text)
    assert found is not None
    counts = [float(v) for v in found[1].split(",")]
    assert pins_h_path().resolve() == (FIRMWARE_DIR / "pins.h").resolve()
    assert_allclose(BOARD.dither_us, 0.5 * np.array(counts))
    assert_allclose(np.array(DITHER_DEG) * BOARD.us_per_deg, 0.5 * np.array(counts))
    assert_allclose(MujocoHand("spool").dither_deg, DITHER_DEG)


def test_the_pin_map_is_read_strictly(tmp_path):
    bad = tmp_path / "pins.h"
    bad.write_text("const uint16_t SERVO_MIN_US[5] = {544, 544};\n")
    with pytest.raises(HandError, match="expected five values"):
        ServoCalibration.from_pins_h(bad)


def test_servo_model_is_checked():
    with pytest.raises(ConfigError, match="servo model among"):
        MujocoHand("spool", servo="digital")
