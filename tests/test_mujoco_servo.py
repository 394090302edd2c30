"""The MuJoCo servo model: one pulse width per servo frame, dead band frame by frame, the
firmware's frames restarted at every tick and its pulse dither."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from graspilc.errors import ConfigError
from graspilc.hands.mujoco import DEADBAND_DEG, DITHER_DEG, MujocoHand

FREE_DEG = 10.0  # the thumb short of the spool: no contact, the shaft follows its set point


def _thumb_angles(hand: MujocoHand, commands: list[float]) -> np.ndarray:
    out = []
    for c in commands:
        cmd = np.zeros(5)
        cmd[0] = c
        hand.step(cmd)
        out.append(hand.servo_angle_deg()[0])
    return np.array(out)


def test_dither_lets_the_servo_follow_a_step_smaller_than_its_dead_band():
    small = 0.6 * DEADBAND_DEG[0]  # 0.27 degrees
    steps = [FREE_DEG] * 40 + [FREE_DEG + small] * 40
    plain = MujocoHand("spool", noise_std_n=0.0, dither_deg=0.0)
    plain.reset()
    a = _thumb_angles(plain, steps)
    # without dither the set point sticks: the small step never reaches the servo
    assert_allclose(a[-10:].mean() - a[30:40].mean(), 0.0, atol=0.02)
    dithered = MujocoHand("spool", noise_std_n=0.0)
    dithered.reset()
    b = _thumb_angles(dithered, steps)
    # with it the mean shaft angle follows the command (the ripple is mostly filtered)
    assert_allclose(b[-10:].mean() - b[30:40].mean(), small, atol=0.03)
    # the board's +, -, + frames (20, 20, 16.8 ms) average d * 16.8 / 56.8 above the command
    bias = DITHER_DEG[0] * 16.8 / 56.8
    assert_allclose(b[-10:].mean(), FREE_DEG + small, atol=bias)
    assert np.ptp(b[-10:]) < DITHER_DEG[0]


def test_synchronised_frames_make_the_response_independent_of_when_the_grasp_starts():
    """A command step after 1 or 2 idle periods: with frames restarted at every tick the
    responses are identical; with free-running 20 ms frames the step takes effect
    16.8 or 13.6 ms into the period and the responses differ."""

    def response(idle: int, sync: bool) -> np.ndarray:
        hand = MujocoHand("spool", noise_std_n=0.0, frame_sync=sync, dither_deg=0.0)
        hand.reset()
        _thumb_angles(hand, [FREE_DEG] * 30)
        _thumb_angles(hand, [FREE_DEG] * idle)
        return _thumb_angles(hand, [FREE_DEG + 3.0] * 6)

    assert_allclose(response(1, True), response(2, True), atol=1e-6)
    assert np.max(np.abs(response(1, False) - response(2, False))) > 0.05


def test_dither_is_checked():
    with pytest.raises(ConfigError, match="pulse dither of 0 to 2 degrees"):
        MujocoHand("spool", dither_deg=-0.1)
