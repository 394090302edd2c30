import json

import numpy as np
import pytest
from numpy.testing import assert_allclose
from typer.testing import CliRunner

from graspilc import convergence, lti
from graspilc.cli import app
from graspilc.errors import DataError
from graspilc.floor import Floor, replay
from graspilc.hands.lti import LtiHand
from graspilc.loop import force_reference
from graspilc.paper import paper_design


def test_floor_numbers_from_known_errors():
    rng = np.random.default_rng(1)
    ebar = np.linspace(1.0, 0.0, 50)
    errors = ebar + 0.3 * rng.standard_normal((400, 50))
    fl = Floor(errors, unreachable_samples=2)
    # F estimates sqrt(N) σ; |ē| and the start come from the mean trajectory
    assert_allclose(fl.grasp_to_grasp_n, 0.3 * np.sqrt(50), rtol=0.03)
    assert_allclose(fl.unreachable_n, np.linalg.norm(ebar[:2]), atol=0.05)
    assert_allclose(fl.floor_n, np.hypot(fl.unreachable_n, fl.grasp_to_grasp_n))
    assert fl.as_dict()["grasps"] == 400


def test_replayed_spread_is_the_sensor_noise_through_the_loop():
    """On the model hand the only grasp-to-grasp randomness is the sensor noise, which
    reaches the error through I - T: F must equal σ |I - T|_F. (σ small against the
    0.2 N contact threshold; with σ = 0.1 N the contact itself varies and F is 2.7x.)"""
    d = paper_design()
    sigma, n = 0.02, 90
    hand = LtiHand(d.P, seed=3, noise_std_n=sigma, servo_resolution_deg=0.0, sensor=None)
    r = force_reference(10.0, n, d.dt)[None, :]
    floors = replay(hand, [0], [d.C], r, np.zeros_like(r), 40, list(range(40)), [2])
    T = lti.lifted(convergence.closed_loop(d.P, d.C), n)
    expected = sigma * np.linalg.norm(np.eye(n) - T)
    assert_allclose(floors[0].grasp_to_grasp_n, expected, rtol=0.1)
    # the repeatable part is the feedback-only error (I - T) r once the approach's
    # initial state (force and servo at contact) has decayed
    assert_allclose(floors[0].mean_error[40:], (r[0] - T @ r[0])[40:], atol=0.03)


def test_replay_needs_two_grasps():
    d = paper_design()
    hand = LtiHand(d.P, seed=0)
    r = force_reference(10.0, 30, d.dt)[None, :]
    with pytest.raises(DataError, match="2 or more replays"):
        replay(hand, [0], [d.C], r, np.zeros_like(r), 1, [0], [2])


def test_floor_command_on_a_stored_campaign(tmp_path):
    runner = CliRunner()
    db = str(tmp_path / "s.sqlite")
    res = runner.invoke(
        app,
        [
            "run",
            "--backend",
            "lti",
            "--object",
            "spool",
            "--runs",
            "1",
            "--iterations",
            "3",
            "--store",
            db,
            "--json",
        ],
    )
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["floor", "1", "--store", db, "--grasps", "4", "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    v = out["objects"][0]["fingers"]["thumb"]
    assert v["grasps"] == 4 and v["unreachable_samples"] == 2
    assert 0 < v["grasp_to_grasp_n"] < v["floor_n"]
    assert_allclose(v["converged_over_floor"], v["converged_error_n"] / v["floor_n"])
    res = runner.invoke(app, ["floor", "1", "--store", db, "--object", "ball"])
    assert res.exit_code == 2 and "grasped spool" in res.output
