"""The sampled loop: the controller filter, the reference, the approach and its faults."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.signal
from numpy.testing import assert_allclose

from graspilc import loop
from graspilc.errors import DataError, HandError
from graspilc.hands.base import Fault, Reading
from graspilc.hands.lti import LtiHand
from graspilc.lti import make_tf

DT = 0.0568


def test_discrete_filter_steps_like_lfilter_on_every_channel(paper_design):
    x = np.random.default_rng(0).normal(size=(3, 60))
    f = loop.DiscreteFilter(paper_design.C, n_channels=3)
    y = np.column_stack([f.step(x[:, k]) for k in range(x.shape[1])])
    num, den = paper_design.C.num[0][0], paper_design.C.den[0][0]
    b = np.concatenate([np.zeros(len(den) - len(num)), num])
    assert_allclose(y, scipy.signal.lfilter(b, den, x, axis=1), atol=1e-12)


def test_force_reference_rises_along_a_half_cosine_then_holds():
    r = loop.force_reference(10.0, 90, DT, rise_s=0.5, start_n=0.2)
    assert r[0] == pytest.approx(0.2)
    assert r[4] == pytest.approx(0.2 + 9.8 * (0.5 - 0.5 * np.cos(np.pi * 4 * DT / 0.5)))
    assert np.all(np.diff(r) >= 0) and np.all(r[9:] == 10.0)
    assert np.all(loop.force_reference(10.0, 5, DT, rise_s=0.0) == 10.0)


class LostFrame(LtiHand):
    """A model hand that reports a lost frame on one step after each reset."""

    bad_step = 2

    def reset(self, seed=None):
        self.steps = 0
        return super().reset(seed)

    def step(self, servo_deg) -> Reading:
        self.steps += 1
        r = super().step(servo_deg)
        if self.steps == self.bad_step:
            return Reading(r.time_s, r.force_n, r.servo_deg, Fault.LOST_FRAMES, r.sequence)
        return r


@pytest.mark.parametrize("pregrasp", [None, 15.0])
def test_a_fault_anywhere_in_the_approach_spoils_the_trial(paper_design, pregrasp):
    hand = LostFrame(paper_design.P, contact_deg=20.0)
    log = loop.run_trial(hand, [0], [paper_design.C], np.full(30, 5.0), pregrasp_deg=pregrasp)
    assert log.faults == Fault.LOST_FRAMES and not log.ok


def test_approach_refuses_a_finger_that_never_touches(paper_design):
    hand = LtiHand(paper_design.P, contact_deg=179.9)  # the object is out of reach
    hand.limits = hand.limits.__class__(max_deg=90.0)
    with pytest.raises(HandError, match=r"fingers \[0\] reached 90.0 degrees without a force"):
        loop.approach(hand, [0], speed_deg_per_s=600.0, first=hand.reset())


def test_run_trial_refuses_a_controller_at_another_period(paper_design):
    hand = LtiHand(paper_design.P)
    C = make_tf([0.1], [1, -1], 0.01)
    with pytest.raises(DataError, match="controllers at the hand's period 0.0568 s"):
        loop.run_trial(hand, [0], [C], np.full(10, 5.0))


def test_identification_input_rises_then_swings_within_the_force_band(paper_design):
    """The experiment on the paper's plant (3.82 N/deg): a rise of many steps, then steps up
    and down between half the cap and the cap; the output-error model recovers the plant."""
    from graspilc.sysid import fit_oe_delay

    gains, poles = [], []
    for seed in range(4):
        hand = LtiHand(paper_design.P, seed=seed, noise_std_n=0.15, servo_resolution_deg=0.1)
        u, y, _ = loop.identification_grasp(hand, [0], seed, n_samples=150, max_force_n=12.0)
        moves = np.diff(u[0])
        assert np.count_nonzero(moves > 0) >= 12 and np.count_nonzero(moves < 0) >= 6
        assert y[0].max() < 12.0 + 0.4 * 12.0  # one step above the cap at most
        assert np.median(y[0][60:]) > 0.5 * 12.0 - 1.0  # the swing stays in the band
        m = fit_oe_delay(u[0], y[0], dt=DT)[0]
        gains.append(m.dc_gain)
        poles.append(np.sort_complex(np.roots(m.den[:3])))
    true = np.sort_complex(np.roots(paper_design.P.den[0][0]))
    assert_allclose(gains, 3.8197, rtol=0.05)
    assert np.max(np.abs(np.array(poles) - true)) < 0.08


def test_next_level_steps_from_the_force_seen():
    rng = np.random.default_rng(0)
    assert loop.next_level(0.0, 0.1, 0.2, 12.0, True, rng) == (loop.STEP_MAX_DEG, True)
    level, rising = loop.next_level(1.0, 4.0, 0.0, 12.0, True, rng)  # 4 N/deg, 8 N to go
    assert rising and loop.STEP_MIN_DEG <= level - 1.0 <= 0.75
    level, rising = loop.next_level(3.0, 11.9, 0.0, 12.0, True, rng)  # at the cap: swings
    assert not rising and level < 3.0  # up would leave the band
    level, _ = loop.next_level(1.5, 6.1, 0.0, 12.0, False, rng)  # at the band's bottom
    assert level > 1.5
    # A force that never follows the servo (a dead sensor) never drives it past the bound.
    level, rising = 0.0, True
    for _ in range(200):
        level, rising = loop.next_level(level, 3.0, 0.2, 9.6, rising, rng)
        assert 0.0 <= level <= loop.MAX_LEVEL_DEG
    assert level > 0.5 * loop.MAX_LEVEL_DEG  # it did search upwards


def test_the_command_stays_between_contact_and_range_and_c_does_not_wind_up(paper_design):
    """A reference far above what the finger may give and then none: the command holds at
    the end of the range, and leaves it at once when the reference drops (an integrator
    wound up against the bound would hold it there for many samples)."""
    from graspilc.hands.base import SafetyLimits
    from graspilc.hands.lti import LtiHand
    from graspilc.loop import run_trial

    limits = SafetyLimits(max_deg=23.0, force_limit_n=100.0)
    hand = LtiHand(paper_design.P, contact_deg=20.0, servo_resolution_deg=0.0, limits=limits)
    r = np.r_[np.full(40, 30.0), np.zeros(40)]
    log = run_trial(hand, [0], [paper_design.C], r, threshold_n=0.2, seed=0)
    u = log.servo_deg[0]
    upper = 23.0 - log.contact_deg[0]
    assert np.max(u) <= upper + 1e-12 and np.min(u) >= 0.0
    assert u[39] == pytest.approx(upper)
    # it leaves the bound one sample after the drop (C's memory of the last errors; an
    # integrator wound up by 34 samples of 18 N would hold it there for as long), falls
    # at the loop's own pace and holds at contact, never below
    assert u[41] < upper - 0.2
    assert np.all(np.diff(u[40:]) <= 1e-12)
    assert np.all(u[60:] == 0.0)
