"""Tests of the MuJoCo hand: physics sanity, closed loop, calibration, version floor."""

from __future__ import annotations

import numpy as np
import pytest

from graspilc.calibrate import calibrate, dc_gain_and_time_constant
from graspilc.errors import ConfigError, HandError
from graspilc.hands.base import FINGERS, Fault
from graspilc.hands.mujoco import MujocoHand
from graspilc.loop import approach, run_trial
from graspilc.objects import OBJECTS
from graspilc.youla import design, target_from_poles

THUMB = 0


def close_thumb(hand: MujocoHand, extra_deg: float, n: int = 40) -> np.ndarray:
    """Approach with the thumb, then hold ``extra_deg`` past contact; true forces (N)."""
    contact, _ = approach(hand, [THUMB], 0.2, speed_deg_per_s=20.0, first=hand.reset(seed=0))
    command = np.zeros(5)
    command[THUMB] = contact[0] + extra_deg
    out = []
    for _ in range(n):
        hand.step(command)
        out.append(hand.true_force_n()[THUMB])
    return np.array(out)


def test_open_hand_reads_zero() -> None:
    hand = MujocoHand("spool", seed=1)
    first = hand.reset(seed=1)
    forces = [hand.step(np.zeros(5)).force_n for _ in range(10)]
    np.testing.assert_array_equal(first.force_n, np.zeros(5))
    np.testing.assert_array_equal(np.array(forces), np.zeros((10, 5)))


@pytest.mark.parametrize("name", sorted(OBJECTS))
def test_force_rises_and_settles_on_each_object(name: str) -> None:
    force = close_thumb(MujocoHand(name, noise_std_n=0.0), 2.0)
    assert force[-1] > 1.0  # pressing
    assert force[-1] > force[0]  # rose after contact
    np.testing.assert_allclose(force[-5:], force[-1], atol=0.05 * force[-1])  # settled


def test_ball_deforms_more_than_spool_at_equal_force() -> None:
    depth = {}
    for name in ("spool", "ball"):
        hand = MujocoHand(name, noise_std_n=0.0)
        contact, _ = approach(hand, [THUMB], 0.2, speed_deg_per_s=20.0, first=hand.reset())
        command = np.zeros(5)
        command[THUMB] = contact[0]
        while hand.true_force_n()[THUMB] < 4.0:  # close until 4 N, measure there
            command[THUMB] += 0.1
            for _ in range(5):
                hand.step(command)
        depth[name] = hand.penetration_m()
    assert depth["spool"] < 2e-4  # rigid: below 0.2 mm
    assert depth["ball"] > 10 * depth["spool"]


def test_cable_never_pushes() -> None:
    hand = MujocoHand("spool", noise_std_n=0.0)
    hand.reset()
    tension = []
    for k in range(60):  # close all fingers, then open fast while they are flexed
        deg = 70.0 if k < 35 else 0.0
        hand.step(np.full(5, deg))
        tension.append(hand.cable_tension_n())
    t = np.array(tension)
    assert t.min() >= 0.0
    assert t[:35, THUMB].max() > 5.0  # it did pull
    # After opening, wherever the band is shorter than its rest length (slack, knuckles
    # still flexed) a two-sided spring would push; the band's force is exactly zero.
    m, d = hand.model, hand.data
    cables = hand._cables
    slack = d.ten_length[cables] < m.tendon_lengthspring[cables, 1]
    assert slack[1:].all()
    np.testing.assert_array_equal(t[-1][slack], 0.0)


def test_all_five_fingers_press_on_the_spool() -> None:
    hand = MujocoHand("spool", seed=3)
    contact, _ = approach(hand, range(5), 0.2, first=hand.reset(seed=3))
    for _ in range(20):
        reading = hand.step(contact + 5.0)
    assert np.all(reading.force_n > 0.2), reading.force_n  # every pad presses
    assert reading.force_n[THUMB] > 10.0
    assert list(OBJECTS["spool"].pad_fingers) == list(FINGERS)


def test_step_applies_limits_and_checks_shape() -> None:
    hand = MujocoHand("spool")
    hand.reset()
    reading = hand.step(np.full(5, 170.0))
    np.testing.assert_allclose(reading.servo_deg, 600.0 * hand.period_s)  # slew limit
    with pytest.raises(HandError, match="expected 5 servo commands"):
        hand.step(np.zeros(3))
    with pytest.raises(ConfigError, match="expected an object among"):
        MujocoHand("teapot")


def test_physics_step_divides_the_control_period() -> None:
    hand = MujocoHand("spool")
    hand.reset()
    for _ in range(3):
        reading = hand.step(np.zeros(5))
    assert hand.period_s / hand.model.opt.timestep == pytest.approx(hand.substeps)
    assert reading.time_s == pytest.approx(3 * hand.period_s)


@pytest.fixture(scope="module")
def calibration():  # type: ignore[no-untyped-def]
    return calibrate("spool", "thumb", seed=0)


def test_calibration_matches_paper_within_factor_two(calibration) -> None:  # type: ignore[no-untyped-def]
    c = calibration
    assert 0.5 < c.dc_gain_n_per_deg / c.paper_dc_gain_n_per_deg < 2.0
    assert 0.5 < c.time_constant_s / c.paper_time_constant_s < 2.0
    assert c.fit_percent > 80.0
    np.testing.assert_allclose(c.paper_dc_gain_n_per_deg, 3.82, atol=0.01)
    np.testing.assert_allclose(c.paper_time_constant_s, 0.1065, atol=0.001)


def test_dc_gain_and_time_constant_of_first_order() -> None:
    gain, tau = dc_gain_and_time_constant([0.5], [1.0, -0.5], 0.1)
    assert gain == pytest.approx(1.0)
    assert tau == pytest.approx(-0.1 / np.log(0.5))


def test_youla_closed_loop_holds_ten_newtons_on_spool(calibration) -> None:  # type: ignore[no-untyped-def]
    P = calibration.model.tf
    d = design(P, target_from_poles([-3.0, -3.0], P.dt))
    hand = MujocoHand("spool", seed=5)
    log = run_trial(hand, [THUMB], [d.C], np.full(90, 10.0), seed=5)
    settled = log.force_n[0, 45:]  # after ~2.5 s (poles at -3 rad/s)
    assert np.all(np.abs(settled - 10.0) < 1.0), settled


def test_finger_pads_press_harder_as_the_servo_closes_on_the_spool() -> None:
    # 12 / 8 / 4 mm cable arms: the pad force rises steadily past contact instead of the
    # tip rolling off (equal arms held 0.3-1 N whatever the servo did). The SG90 stall
    # torque caps it near 4 N (README.md, "finger force capacity").
    hand = MujocoHand("spool", noise_std_n=0.0)
    contact, _ = approach(hand, range(5), 0.2, speed_deg_per_s=10.0, first=hand.reset())
    forces = []
    for extra in range(0, 7, 2):  # up to 6 degrees past contact, below stall
        for _ in range(20):
            hand.step(contact + extra)
        forces.append(hand.true_force_n()[1:])
    f = np.array(forces)
    assert np.all(np.diff(f, axis=0) > -0.05), f  # never drops as the servo closes
    assert np.all(f[-1] > 3.0), f[-1]
    assert np.all(np.abs(hand.data.actuator_force[hand._ideal[1:]]) <= 0.176 + 1e-9)


@pytest.mark.parametrize("name", sorted(OBJECTS))
def test_pad_forces_hold_at_a_constant_command(name: str) -> None:
    # MuJoCo's soft friction lets a pad creep under a steady tangential load (about 1 mm/s
    # at 0.3 N on these 9 g fingers), where a silicone pad at friction 1 sticks. With the
    # cable arms of README.md ("Pad creep") creeping no longer unloads the pad, so at a
    # constant command every pad finger holds its force (the little finger on the spool
    # used to fall from 3.1 to 1.6 N over 5 s).
    hand = MujocoHand(name, noise_std_n=0.0)
    pads = [FINGERS.index(f) for f in OBJECTS[name].pad_fingers]
    contact, _ = approach(hand, pads, 0.2, speed_deg_per_s=10.0, first=hand.reset())
    command = np.zeros(5)
    command[pads] = contact + 4.0
    for _ in range(18):  # settle for 1 s
        hand.step(command)
    start = hand.true_force_n()[pads]
    held = []
    for _ in range(53):  # then 3 s at the same command
        hand.step(command)
        held.append(hand.true_force_n()[pads])
    assert np.all(start > 1.0), start
    change = np.max(np.abs(np.array(held) - start), axis=0) / start
    assert np.all(change < 0.10), dict(zip(OBJECTS[name].pad_fingers, change.round(3), strict=True))


def test_a_diverged_simulation_is_reported_not_read_as_force():
    # One 56.8 ms physics step per period is far beyond the cable's stability limit.
    hand = MujocoHand("spool", noise_std_n=0.0, substeps=1)
    faults = hand.reset().faults
    for k in range(60):
        faults |= hand.step(np.full(5, min(60.0, 5.0 * k))).faults
    assert Fault.SENSOR in faults
    stable = MujocoHand("spool", noise_std_n=0.0)  # the default step: never flagged
    assert stable.reset().faults == Fault.NONE
    assert all(
        Fault.SENSOR not in stable.step(np.full(5, min(60.0, 5.0 * k))).faults for k in range(60)
    )
