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


def _one_step_at_a_time(hand: MujocoHand, frames: dict[int, np.ndarray]) -> None:
    """The servo's period as the model defines it: one mj_step per substep, the controls
    set before each (what MujocoHand._advance groups into runs of equal controls)."""
    import mujoco

    from graspilc.hands.servo import drive_fraction

    m, d = hand.model, hand.data
    frame_steps = 0.020 / m.opt.timestep
    for k in range(hand.substeps):
        pulse = frames.get(k)
        if pulse is not None and hand.servo == "analog":
            pot = np.degrees(d.qpos[hand._servo_qpos])
            pot = pot + hand._pot_noise * hand.rng.standard_normal(hand.n_fingers)
            drive = drive_fraction(pulse - pot, hand._deadband, hand._full_drive)
            hand._drive, hand._on_steps = np.sign(drive), np.abs(drive) * frame_steps
        elif pulse is not None:
            moved = np.abs(pulse - hand._target) >= hand._deadband
            hand._target = np.where(moved, pulse, hand._target)
            d.ctrl[hand._ideal] = np.radians(hand._target)
        if hand.servo == "analog":
            d.ctrl[hand._motors] = hand._drive * np.clip(hand._on_steps, 0.0, 1.0)
            hand._on_steps = hand._on_steps - 1.0
        mujoco.mj_step(m, d)


@pytest.mark.parametrize("servo", ["ideal", "analog"])
def test_stepping_runs_of_equal_controls_at_once_changes_no_bit(servo, monkeypatch):
    """Grasps of two fingers in contact, each period once grouped and once step by step."""
    from graspilc import loop
    from graspilc.hands.servo import SERVO_FRAME_S
    from graspilc.lti import make_tf
    from graspilc.youla import design, target_from_poles

    assert SERVO_FRAME_S == 0.020
    d = design(make_tf([0.7902, 0.6208], [1, -0.9748, 0.3442], 0.0568),
               target_from_poles([-3.0, -3.0], 0.0568, 1))  # fmt: skip
    r = np.array([loop.force_reference(10.0, 40, 0.0568)] * 2)
    logs = []
    for grouped in (True, False):
        hand = MujocoHand("spool", seed=5, servo=servo)
        if not grouped:
            monkeypatch.setattr(hand, "_advance", lambda f, h=hand: _one_step_at_a_time(h, f))
        log = loop.run_trial(hand, [0, 1], [d.C, d.C], r, None, seed=1)
        logs.append((log.force_n, log.servo_deg, hand.data.qpos.copy(), hand.data.time))
    for a, b in zip(*logs, strict=True):
        assert np.array_equal(a, b)
