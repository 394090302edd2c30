"""The model a learning run keeps learning from its grasps (graspilc.reidentify).

On the model-based hand (the paper's plant) a campaign is planned from an identified model
whose gain is made wrong by a known factor; the learning grasps must find the true gain,
redesign the learning filter, and learn near the true model's design. On the true model
nothing may change, and a resume must continue with the redesigned law.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from typer.testing import CliRunner

from graspilc import campaign, reidentify, scheduler, sysid, tuning
from graspilc.cli import app
from graspilc.config import make_config
from graspilc.errors import DataError
from graspilc.lti import freq_response, nyquist_grid
from graspilc.store import Store
from graspilc.store.records import RunState

FIELDS = {"backend": "lti", "objects": ["spool"], "runs": 1, "iterations": 6}


@pytest.fixture(scope="module")
def identified():
    """The identified model of the paper's plant on the model-based hand (DC gain 3.9)."""
    config = make_config(FIELDS)
    nothing = ({"thumb": None}, {"thumb": False}, {"thumb": ""})
    planned = scheduler.plan_task(config, "spool", nothing, campaign.make_hand)
    (model,) = [args[1]["thumb"] for name, args in planned.events.events if name == "save_models"]
    return model


def scaled(model, factor):
    """The identified model with its gain times ``factor`` (a wrong identification)."""
    theta = model.theta.copy()
    theta[2:] *= factor
    return dataclasses.replace(model, theta=theta, num=model.num * factor)


def learned(model, reid, states=(None,)):
    """One learning run planned from ``model``: its grasps and the stored states."""
    config = make_config(FIELDS | {"reidentify": reid})
    stored = ({"thumb": model}, {"thumb": False}, {"thumb": ""})
    planned = scheduler.plan_task(config, "spool", stored, campaign.make_hand)
    assert planned.plan is not None, planned.error
    done = scheduler.run_task(config, planned.plan, 0, list(states), campaign.make_hand)
    assert done.error is None, done.error
    grasps = [args for name, args in done.events.events if name == "grasp"]
    return [(records[0], guards[0]) for records, guards in grasps]


def converged(grasps):
    return float(np.mean([np.linalg.norm(r.error) for r, _ in grasps if 3 <= r.iteration <= 6]))


def test_a_wrong_gain_is_found_from_the_learning_grasps_and_learning_recovers(identified):
    true = converged(learned(identified, reid=False))
    wrong = scaled(identified, 0.6)  # the real finger has 1 / 0.6 = 1.67 x the model's gain
    kept = converged(learned(wrong, reid=False))
    grasps = learned(wrong, reid=True)
    path = grasps[-1][1]["model"]["path"]
    # the fused model finds the real gain (|P| at T's bandwidth over the model's) ...
    assert path[-1][1] == pytest.approx(1 / 0.6, rel=0.04)
    # ... and redesigns the learning filter once, as soon as two grasps are fused (the
    # first, feedback alone, fits too)
    assert [j for j, _, redesign in path if redesign] == [1]
    assert grasps[-1][1]["model"]["since"] == 2
    measured = converged(grasps)
    # measured: 1.08 N with the true model, 5.1 N kept wrong, 1.64 N re-identified
    assert kept > 4 * true
    assert measured < 0.4 * kept
    assert measured < 1.7 * true


def test_on_the_true_model_the_law_is_never_redesigned_and_learning_is_unchanged(identified):
    grasps = learned(identified, reid=True)
    plain = learned(identified, reid=False)
    path = grasps[-1][1]["model"]["path"]
    assert len(path) >= 5  # grasps whose fit has a problem are passed over
    assert not any(redesign for _, _, redesign in path)
    assert all(abs(ratio - 1) < 0.05 for _, ratio, _ in path)
    assert "model" not in plain[-1][1]
    for (a, _), (b, _) in zip(grasps, plain, strict=True):
        np.testing.assert_array_equal(a.feedforward, b.feedforward)


def test_a_resume_after_a_redesign_learns_with_the_redesigned_law(identified):
    wrong = scaled(identified, 0.6)
    whole = learned(wrong, reid=True)
    record, guard = whole[3]  # after the redesign at iteration 1
    assert guard["model"]["designed"] is not None
    state = RunState(3, 3, record.feedforward, record.error, json.loads(json.dumps(guard)), None)
    resumed = learned(wrong, reid=True, states=[state])
    assert [r.iteration for r, _ in resumed] == [4, 5, 6]
    for (a, ga), (b, gb) in zip(whole[4:], resumed, strict=True):
        np.testing.assert_array_equal(a.feedforward, b.feedforward)
        assert ga["model"] == gb["model"]
    # without the stored track the law would be the wrong model's: a different feedforward
    blind = dict(state.guard)
    del blind["model"]
    other = learned(wrong, reid=True, states=[dataclasses.replace(state, guard=blind)])
    assert not np.array_equal(other[0][0].feedforward, resumed[0][0].feedforward)


def test_the_loop_design_of_the_designed_plant_is_the_target(identified):
    config = make_config(FIELDS)
    stored = ({"thumb": identified}, {"thumb": False}, {"thumb": ""})
    plan = scheduler.plan_task(config, "spool", stored, campaign.make_hand).plan
    d = plan.plans[0].design
    same = reidentify.loop_design(d, d.P)
    w = nyquist_grid(d.dt, 200)
    np.testing.assert_allclose(freq_response(same.T, w), freq_response(d.T, w), atol=1e-9)
    np.testing.assert_allclose(
        freq_response(same.L, w) * freq_response(same.T, w), np.ones(w.size), atol=1e-9
    )
    assert same.C is d.C
    # where the stated gain error is taken: T's -3 dB bandwidth
    wb = tuning.bandwidth_rad_s(d.T)
    gain = abs(complex(freq_response(d.T, np.array([wb]))[0]))
    assert gain == pytest.approx(
        abs(complex(freq_response(d.T, np.array([0.0]))[0])) / 2**0.5, rel=0.03
    )


def test_a_track_round_trips_and_a_damaged_one_is_named(identified):
    track = reidentify.ModelTrack(identified.theta, 1, identified.dt, 2.0, 0.1)
    fit = reidentify.grasp_fit(track, identified.u, identified.y, 0.95)
    assert not isinstance(fit, str)
    # one grasp never redesigns: there is nothing fused before it for it to confirm
    assert track.observe(fit, identified.u, identified.y, 1) is None
    back = reidentify.ModelTrack.from_dict(json.loads(json.dumps(track.to_dict())))
    np.testing.assert_array_equal(back.fused, track.fused)
    assert back.path == track.path
    with pytest.raises(DataError, match="model track"):
        reidentify.ModelTrack.from_dict({"identified": [1.0]})
    damaged = track.to_dict() | {"weighted": [1.0]}
    with pytest.raises(DataError, match="weighted of a 4-parameter track"):
        reidentify.ModelTrack.from_dict(damaged)


def test_the_command_line_reports_the_models_path_and_can_keep_the_model(tmp_path):
    runner = CliRunner()
    common = ["run", "--backend", "lti", "--object", "spool", "--runs", "1", "--iterations", "3"]
    on = runner.invoke(app, [*common, "--store", str(tmp_path / "a.sqlite")])
    assert on.exit_code == 0, on.output
    assert "the learning grasps' model has" in " ".join(on.output.split())
    # the closing line names the store, not the model's path (a shadowed name printed it)
    assert "".join(f"stored in {tmp_path / 'a.sqlite'};".split()) in "".join(on.output.split())
    off = runner.invoke(app, [*common, "--no-reidentify", "--store", str(tmp_path / "b.sqlite")])
    assert off.exit_code == 0, off.output
    assert "learning grasps' model" not in " ".join(off.output.split())
    with Store(tmp_path / "b.sqlite") as db:
        assert db.campaign(1).config["reidentify"] is False
        assert campaign.summary(db, 1)["objects"]["spool"]["fingers"]["thumb"]["model_path"] is None


def test_a_moved_model_no_law_can_be_made_for_keeps_the_law(identified, monkeypatch):
    from graspilc import learning_run
    from graspilc.errors import DesignError

    def no_law(*args, **kwargs):
        raise DesignError("L has poles on or outside the unit circle")

    monkeypatch.setattr(learning_run, "redesigned", no_law)
    wrong = scaled(identified, 0.6)
    grasps = learned(wrong, reid=True)
    model = grasps[-1][1]["model"]
    assert model["designed"] is None and model["since"] is None
    assert not any(redesign for _, _, redesign in model["path"])
    for (a, _), (b, _) in zip(grasps, learned(wrong, reid=False), strict=True):
        np.testing.assert_array_equal(a.feedforward, b.feedforward)


def test_grasps_that_do_not_follow_the_servo_are_refuted_by_the_staircase(identified):
    """A servo stuck in its dead band: the command moves, the force hardly does (a
    twentieth of the model's gain). The fresh grasps confirm that tiny gain; the
    identification's staircase refutes it, so the law is never redesigned for it."""
    rng = np.random.default_rng(3)
    model = sysid.ArxModel(2, 2, 1, identified.dt, identified.theta)
    n = 90
    grasps = []
    for _ in range(4):
        u = np.cumsum(rng.normal(0.0, 0.3, n))  # a wandering command (degrees)
        y = 5.0 + 0.05 * model.simulate(u, np.zeros(n)) + rng.normal(0.0, 0.02, n)
        grasps.append((u, y))

    def redesigns(staircase):
        track = reidentify.ModelTrack(identified.theta, 1, identified.dt, 2.0, 0.1)
        track.staircase = staircase
        found = []
        for j, (u, y) in enumerate(grasps):
            fit = reidentify.grasp_fit(track, u, y, 0.95)
            assert not isinstance(fit, str), fit
            if track.observe(fit, u, y, j) is not None:
                found.append(j)
        return found, track.ratio(track.fused)

    blind, ratio = redesigns(None)
    assert ratio == pytest.approx(0.05, rel=0.2) and blind  # the grasps alone would redesign
    refuted, _ = redesigns((identified.u, identified.y))
    assert refuted == []


@pytest.mark.parametrize(
    ("field", "value", "named"),
    [
        ("designed", [1.0, 2.0, 3.0], "designed"),
        ("identified", [0.5, 0.1], "identified"),
        ("information", [[float("nan")] * 4] * 4, "not finite"),
        ("nk", 0, "nk"),
        ("dt", -1.0, "dt"),
        ("path", [[1, 1.0, "false"]], "path"),
    ],
)
def test_a_stored_track_with_a_damaged_field_is_refused_by_name(identified, field, value, named):
    track = reidentify.ModelTrack(identified.theta, 1, identified.dt, 2.0, 0.1)
    fit = reidentify.grasp_fit(track, identified.u, identified.y, 0.95)
    track.observe(fit, identified.u, identified.y, 1)
    stored = json.loads(json.dumps(track.to_dict())) | {field: value}
    with pytest.raises(DataError, match=named):
        reidentify.ModelTrack.from_dict(stored)


def test_a_resume_refuses_the_track_of_another_model(identified):
    wrong = scaled(identified, 0.6)
    record, guard = learned(wrong, reid=True)[3]
    state = RunState(3, 3, record.feedforward, record.error, json.loads(json.dumps(guard)), None)
    config = make_config(FIELDS | {"reidentify": True})
    stored = ({"thumb": identified}, {"thumb": False}, {"thumb": ""})  # not the run's model
    planned = scheduler.plan_task(config, "spool", stored, campaign.make_hand)
    done = scheduler.run_task(config, planned.plan, 0, [state], campaign.make_hand)
    assert isinstance(done.error, DataError) and "stored model track" in str(done.error)


def test_a_grasp_whose_force_is_constant_is_passed_over_not_lost(identified):
    """fit % of a constant force is undefined (a DataError): the grasp is neither fitted
    nor scores the fused model, and the run goes on."""
    track = reidentify.ModelTrack(identified.theta, 1, identified.dt, 2.0, 0.0)
    stronger = 1.05 * identified.y  # grasps with 5 % more gain than the identified model's
    for j in range(2):
        fit = reidentify.grasp_fit(track, identified.u, stronger, 0.95)
        track.observe(fit, identified.u, stronger, j)
    assert track.ratio(track.fused) != 1.0  # so the fresh grasp is asked to confirm it
    flat = np.full(identified.y.size, 3.0)
    assert isinstance(reidentify.grasp_fit(track, identified.u, flat, 0.95), str)
    assert track.observe(None, identified.u, flat, 2) is None
    assert track.grasps == 2


def test_a_fused_model_with_a_zero_beyond_the_bound_is_not_designed_for(identified):
    """Two grasps whose fits have their zeros inside the bound can fuse to one outside it
    (a weighted mean of parameters); the bound the identification keeps holds for it."""
    track = reidentify.ModelTrack(identified.theta, 1, identified.dt, 2.0, 0.0)
    theta = identified.theta.copy()
    theta[3] = -0.97 * theta[2]  # b2 / b1: a zero at 0.97, beyond 0.95
    track.information, track.weighted, track.grasps = np.eye(4), theta.copy(), 1
    assert track.fused is not None and abs(track.fused[3] / track.fused[2]) > 0.95
    model = sysid.ArxModel(2, 2, 1, identified.dt, theta)
    u = identified.u
    y = model.simulate(u, np.zeros(u.size))  # a grasp the fused model explains exactly
    assert track.observe(None, u, y, 1, max_zero=None) is not None
    track.path.clear()
    assert track.observe(None, u, y, 1, max_zero=0.95) is None


def test_the_summary_names_the_run_whose_stored_track_is_damaged(tmp_path):
    runner = CliRunner()
    db = str(tmp_path / "s.sqlite")
    args = ["run", "--backend", "lti", "--object", "spool", "--runs", "1", "--iterations", "1"]
    assert runner.invoke(app, [*args, "--store", db]).exit_code == 0
    import sqlite3

    with sqlite3.connect(db) as con:
        (guard,) = con.execute("SELECT guard FROM runs WHERE run = 0").fetchone()
        state = json.loads(guard)
        state["model"]["path"] = "damaged"
        con.execute("UPDATE runs SET guard = ? WHERE run = 0", (json.dumps(state),))
    with Store(db) as store, pytest.raises(DataError, match="campaign 1, spool, thumb, run 0"):
        campaign.summary(store, 1)


def test_a_fused_model_the_staircase_explains_worse_than_the_laws_is_not_designed_for(identified):
    """Grasps that show 0.85 x the gain (a servo sticking in a wide dead band) confirm that
    model; a staircase made by the identified plant explains it worse than the identified
    model and refutes it, while a staircase made by the 0.85 x plant lets it through."""
    low = identified.theta.copy()
    low[2:] *= 0.85
    u = identified.u
    lowered = sysid.ArxModel(2, 2, 1, identified.dt, low)
    rng = np.random.default_rng(5)

    def track_with(staircase_theta):
        track = reidentify.ModelTrack(identified.theta, 1, identified.dt, 2.0, 0.1)
        model = sysid.ArxModel(2, 2, 1, identified.dt, staircase_theta)
        track.staircase = (u, model.simulate(u, np.zeros(u.size)) + rng.normal(0, 0.05, u.size))
        track.information, track.weighted, track.grasps = np.eye(4), low.copy(), 1
        return track

    y = lowered.simulate(u, np.zeros(u.size)) + rng.normal(0, 0.05, u.size)  # a fresh grasp
    assert track_with(identified.theta).observe(None, u, y, 1) is None
    found = track_with(low).observe(None, u, y, 1)
    assert found is not None
    np.testing.assert_array_equal(found, low)
