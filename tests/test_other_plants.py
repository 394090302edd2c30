"""``simulate``'s defaults on plants that are not the paper's: a lightly damped plant, a
slow zero near -1, a high-gain plant near the force reflex and a non-minimum-phase
plant. Learning never ends above iteration 0, never trips the reflex (every update is
projected onto the hand's limits), and ends within 2x the printed prediction or a
warning names why not."""

from __future__ import annotations

import numpy as np
import pytest

from graspilc.studies import study

PAPER_DEN = (1.0, -0.9748, 0.3442)
PLANTS = {
    # poles 0.95 at ±0.5 rad (damping ratio 0.10), the paper's DC gain
    "lightly damped": ((0.5, 0.4), (1.0, -1.6674, 0.9025), "lightly damped pole"),
    "slow zero near -1": ((0.4, 0.38), PAPER_DEN, None),
    # five times the paper's gain: 19 N per degree, one servo step is 1.9 N
    "high gain": ((3.951, 3.104), PAPER_DEN, "one servo step"),
    "zero at 1.8": ((-0.5, 0.9), PAPER_DEN, None),
}


@pytest.mark.parametrize("name", list(PLANTS))
def test_defaults_never_end_above_iteration_0_and_say_why_they_miss(name):
    num, den, cause = PLANTS[name]
    res = study(num, den, runs=6, iterations=8)
    mean = res.error_norms.mean(axis=0)
    assert not res.faulted.any()  # the projection keeps the force below the reflex
    # not above iteration 0 beyond the runs' own noise
    assert mean[-1] <= mean[0] + 3 * np.hypot(*res.error_norms[:, [0, -1]].std(axis=0)) / 6**0.5
    assert not any("ends above iteration 0" in w for w in res.warnings())
    assert not any("end of the servo's range" in c for c in res.causes)  # no wind-up
    measured = float(mean[3:].mean())
    predicted = float(res.predicted_error_norms[3:].mean())
    if cause is None:
        assert measured < 0.25 * mean[0]
        assert measured <= 2.0 * predicted
    else:  # the prediction misses (the warning's threshold: 1.25x), and it says why
        assert measured > 1.25 * predicted
        assert any("rises above the prediction" in w and cause in w for w in res.warnings())


def _design(num, den):
    from graspilc import tuning
    from graspilc.lti import make_tf
    from graspilc.objects import force_reference
    from graspilc.youla import design, target_from_poles

    d = design(make_tf(num, den, 0.0568), target_from_poles([-3, -3], 0.0568, 1), invert=False)
    r = force_reference(10.0, 90, 0.0568, 0.5)
    ld = tuning.design_learning(
        d.P, d.C, d.L, r, noise_std_n=0.05, uncertainty=tuning.stated_uncertainty(0.3)
    )
    return d, ld.law(d.L), r


def test_the_design_is_tried_on_the_model_hand_and_says_where_it_misses():
    from graspilc.studies import model_hand_check

    d, law, r = _design((0.7902, 0.6208), PAPER_DEN)
    check = model_hand_check(d, law, r, 0.3, 6, 0.05)
    nominal = check["plants"][0]
    assert [x["plant_gain"] for x in check["plants"]] == [1.0, 0.7, 1.3]
    # on the paper's plant the linear prediction is what the model hand does
    assert nominal["simulated_converged_n"] < 1.25 * nominal["predicted_converged_n"]
    assert nominal["simulated_converged_n"] < 0.1 * nominal["simulated_initial_n"]
    d, law, r = _design((0.5, 0.4), (1.0, -1.6674, 0.9025))
    check = model_hand_check(d, law, r, 0.3, 6, 0.05)
    nominal = check["plants"][0]
    assert nominal["simulated_converged_n"] > 1.25 * nominal["predicted_converged_n"]
    assert check["warning"] and "lightly damped pole" in check["warning"]
    assert nominal["faulted_trials"] == 0  # held below the reflex by the projection


def test_design_prints_the_model_hand_next_to_the_prediction():
    from typer.testing import CliRunner

    from graspilc.cli import app

    res = CliRunner().invoke(app, ["design", "--plant-num", "0.5,0.4", "--plant-den",
                                   "1,-1.6674,0.9025"])  # fmt: skip
    assert res.exit_code == 0, res.output
    assert "on the model-based hand" in res.stdout
    assert "lightly damped pole" in res.stderr


@pytest.mark.parametrize("name", ["lightly damped", "high gain"])
def test_identification_steps_smaller_where_the_reflex_trips(name):
    from graspilc import loop
    from graspilc.errors import ReflexError
    from graspilc.hands.lti import LtiHand
    from graspilc.lti import make_tf

    num, den, _ = PLANTS[name]
    P = make_tf(num, den, 0.0568)

    def hand():
        return LtiHand(P, seed=0, noise_std_n=0.05, servo_resolution_deg=0.1)

    with pytest.raises(ReflexError, match="FORCE_LIMIT"):
        loop.identification_grasp(hand(), [0], seed=1, max_force_n=12.0)
    _, y, _ = loop.identification_grasp(hand(), [0], seed=1, max_force_n=12.0, scale=0.5)
    assert 0.5 * 12.0 < y.max() < 18.0  # it still reaches the learning's range


@pytest.mark.parametrize("name", ["lightly damped", "high gain"])
def test_a_campaign_on_your_own_plant_identifies_and_learns_below_the_reflex(name, tmp_path):
    import json

    from typer.testing import CliRunner

    from graspilc.cli import app

    num, den, _ = PLANTS[name]
    res = CliRunner().invoke(
        app,
        ["run", "--backend", "lti", f"--plant-num={','.join(map(str, num))}",
         f"--plant-den={','.join(map(str, den))}", "--object", "spool", "--runs", "2",
         "--iterations", "4", "--store", str(tmp_path / "s.sqlite"), "--json"],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    spool = json.loads(res.stdout)["objects"]["spool"]
    assert not spool["refused"]
    its = spool["iterations"]
    assert all(it["failed"] == 0 for it in its)
    assert its[-1]["error_norm_mean"] < 0.5 * its[0]["error_norm_mean"]
    warnings = spool["fingers"]["thumb"]["warnings"]
    if name == "lightly damped":
        assert any("lightly damped pole" in w for w in warnings)
