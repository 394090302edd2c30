"""The divergence guard: it trips on a growing error, keeps the best, and resumes."""

from __future__ import annotations

import json

import numpy as np
import pytest
from numpy.testing import assert_allclose

from graspilc import divergence, ilc, loop
from graspilc.errors import DataError
from graspilc.hands.base import SafetyLimits
from graspilc.hands.lti import LtiHand

N = 90
R = np.full(N, 10.0)


def test_guard_trips_on_three_times_the_plant_gain_and_keeps_the_best(paper_design):
    d = paper_design
    law = ilc.LearningLaw(d.L)
    # the rig's realism; the reflex is set above the FSR's full scale so that no trial
    # faults and the guard is the only protection
    hand = LtiHand(
        d.P, seed=1, noise_std_n=0.05, plant_gain_error=3.0, limits=SafetyLimits(force_limit_n=25.0)
    )
    guard = divergence.DivergenceGuard(growth=0.05, patience=2)
    uf = np.zeros(N)
    seen = []
    for _ in range(10):
        log = loop.run_trial(hand, [0], [d.C], R, uf)
        assert log.ok
        norm = float(np.linalg.norm(log.error_n[0]))
        seen.append((norm, uf.copy()))
        if not guard.observe(norm, uf):
            break
        uf = law.update(uf, log.error_n[0])
    assert guard.tripped
    assert len(seen) == 3  # two consecutive increases after the first trial
    best = min(range(len(seen)), key=lambda j: seen[j][0])
    assert guard.best_iteration == best == 0
    assert_allclose(guard.best_feedforward, seen[best][1], atol=0)
    assert "grew by more than 5% for 2 consecutive iterations" in guard.reason
    assert "keeping the feedforward of iteration 0" in guard.reason
    assert not guard.observe(0.0, np.zeros(N))  # stays tripped


def test_guard_state_round_trips_through_json_and_resumes():
    norms = [10.0, 6.0, 7.0, 6.5, 7.0, 7.5, 9.0]
    ffs = [np.full(3, float(j)) for j in range(len(norms))]
    straight = divergence.DivergenceGuard()
    for n, f in zip(norms, ffs, strict=True):
        straight.observe(n, f)
    resumed = divergence.DivergenceGuard()
    for n, f in zip(norms[:4], ffs[:4], strict=True):
        resumed.observe(n, f)
    resumed = divergence.DivergenceGuard.from_dict(json.loads(json.dumps(resumed.to_dict())))
    for n, f in zip(norms[4:], ffs[4:], strict=True):
        resumed.observe(n, f)
    assert straight.tripped and resumed.tripped
    assert resumed.to_dict() == straight.to_dict()
    assert straight.best_iteration == 1
    with pytest.raises(DataError, match="to_dict"):
        divergence.DivergenceGuard.from_dict({"growth": 0.05})


def test_named_causes_count_what_the_grasps_show():
    from graspilc.divergence import named_causes

    n = 20
    ok = np.full(n, 2.0)
    at_contact = np.r_[np.full(5, 1.0), np.zeros(n - 5)]  # held at contact from sample 5
    at_top = np.full(n, 7.5)
    starts = [np.r_[y0, np.full(n - 1, 5.0)] for y0 in (0.2, 0.6, 0.25, 0.7)]
    out = named_causes(
        starts,
        [ok, at_contact, at_top, ok],
        [20.0, 2.0, 1.0, 1.5],
        ["faults: FORCE_LIMIT", "faults: LOST_FRAMES"],
        command_max_deg=7.5,
    )
    text = "\n".join(out)
    assert "reflex tripped on 1 of 6 grasps" in text
    assert "held at the contact position on 1 of 6 grasps" in text
    assert "end of the servo's range on 1 of 6 grasps" in text
    assert "varies from grasp to grasp (0.2-0.7 N" in text
    assert "rises again after its minimum (1 N at iteration 2, 1.5 N at iteration 3)" in text
    quiet = named_causes([np.full(n, 5.0)] * 3, [ok] * 3, [20.0, 2.0, 1.0], [], 7.5)
    assert quiet == []


def test_guard_trips_when_the_error_stays_above_iteration_0():
    # rises of 20 % at most (no streak of growth), but learning is worse than none
    guard = divergence.DivergenceGuard(growth=0.2, patience=2)
    for j, norm in enumerate([10.0, 11.9, 11.5]):
        keep = guard.observe(norm, np.full(3, float(j)))
    assert not keep and guard.tripped
    assert "stayed above iteration 0's (10 N) for 2 consecutive iterations" in guard.reason
    assert guard.best_iteration == 0
    # without a guard (growth infinite, as a campaign's divergence_growth = None) it never trips
    free = divergence.DivergenceGuard(growth=float("inf"))
    assert all(free.observe(n, np.zeros(3)) for n in [10.0, 30.0, 40.0, 50.0])


def test_back_off_halves_the_step_from_the_feedforward_that_held():
    guard = divergence.DivergenceGuard()
    held, update = np.array([1.0, 2.0]), np.array([5.0, -2.0])
    assert guard.step(held, update) is update  # full step: the law's update itself
    guard.back_off()
    guard.back_off()
    assert_allclose(guard.step(held, update), [2.0, 1.0])
    restored = divergence.DivergenceGuard.from_dict(json.loads(json.dumps(guard.to_dict())))
    assert restored.step_scale == 0.25 and restored.backoffs == 2
    old = guard.to_dict()
    del old["step_scale"], old["backoffs"], old["first_norm"], old["above"]
    assert divergence.DivergenceGuard.from_dict(old).step_scale == 1.0  # stored before
    with pytest.raises(DataError, match="to_dict"):
        divergence.DivergenceGuard.from_dict(guard.to_dict() | {"step_scale": 0.0})
