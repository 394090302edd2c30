"""Tolerance studies: specifications, sampling, sensitivity, and a study end to end."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose
from typer.testing import CliRunner

from graspilc import campaign, tolerance
from graspilc.cli import app
from graspilc.config import make_config
from graspilc.errors import ConfigError
from graspilc.hands.parameters import HandParameters
from graspilc.store import Store

runner = CliRunner()
EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "tolerance.toml"
BASE = {"campaign": {"objects": ["spool"], "runs": 1, "iterations": 1}}


def spec(**data: object) -> tolerance.StudySpec:
    return tolerance.StudySpec(BASE | data, "study.toml")


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"hand": {"pad_friction": [0.5, 1.0]}, "sample": 3}, r"unknown key\(s\) \['sample'\]"),
        ({"hand": {"friction": [0.5, 1.0]}}, "unknown hand parameter; expected one of"),
        ({"hand": {"pad_friction": [1.0, 0.5]}}, r"expected low < high, found \[1.0, 0.5\]"),
        ({"hand": {"pad_friction": [0.5]}}, r"expected a range \[low, high\] of two numbers"),
        ({"hand": {"servo_lag_s": [-0.1, 0.1]}}, "greater than 0 .found -0.1.; change the value"),
        ({"hand": {"pad_friction": "high"}}, "expected a number or a range"),
        ({"learning": {"colour": [1, 2]}}, "expected a campaign field to try several values"),
        ({"learning": {"gain": 0.5}}, "expected a non-empty list of values to try"),
        ({"hand": {"pad_friction": 0.9}}, "nothing to vary"),
        ({"seed": -1, "learning": {"gain": [1.0]}}, "seed: expected an integer >= 0"),
        ({"samples": "4", "learning": {"gain": [1.0]}}, "samples: expected int, found '4'"),
    ],
)
def test_a_bad_specification_says_what_was_expected_and_found(data, message):
    with pytest.raises(ConfigError, match=message):
        spec(**data)


def test_campaign_errors_name_the_field_and_the_file(tmp_path):
    with pytest.raises(
        ConfigError, match=r"(?s)study.toml \[campaign\].*runs: Input should be greater"
    ):
        tolerance.StudySpec({"campaign": {"runs": 0}, "learning": {"gain": [1.0]}}, "study.toml")
    with pytest.raises(ConfigError, match="a study builds simulated hands, expected 'mujoco'"):
        tolerance.StudySpec(
            {"campaign": {"backend": "lti"}, "learning": {"gain": [1.0]}}, "study.toml"
        )
    bad = tmp_path / "bad.toml"
    bad.write_text("samples = \n", encoding="utf-8")
    with pytest.raises(ConfigError, match="bad.toml is not valid TOML"):
        tolerance.load_spec(bad)
    with pytest.raises(ConfigError, match="cannot read the study specification"):
        tolerance.load_spec(tmp_path / "missing.toml")


def test_hand_ranges_are_latin_hypercube_draws_crossed_with_the_learning_grid():
    s = spec(
        hand={"pad_friction": [0.6, 1.2], "servo_lag_s": 0.07, "deadband_scale": [0.5, 2.0]},
        learning={"gain": [0.5, 1.0]},
        seed=3,
    )
    points = s.points(8)
    assert len(points) == 16 and [p["gain"] for p in points[:4]] == [0.5, 1.0, 0.5, 1.0]
    draws = points[::2]
    for name, (lo, hi) in s.ranges.items():
        strata = sorted(int(8 * (p[name] - lo) / (hi - lo)) for p in draws)
        assert strata == list(range(8))  # one draw in each eighth of every range
    assert s.points(8) == points  # seeded
    cfg = s.config(points[1])
    assert cfg.hand == HandParameters(
        pad_friction=points[1]["pad_friction"],
        servo_lag_s=0.07,
        deadband_scale=points[1]["deadband_scale"],
    )
    assert cfg.gain == 1.0
    with pytest.raises(ConfigError, match="give samples = K in the file or --samples K"):
        s.points()
    grid_only = spec(learning={"gain": [0.5, 1.0], "cutoff_hz": [2.0, 4.0]})
    assert len(grid_only.points()) == 4
    with pytest.raises(ConfigError, match="only a \\[learning\\] grid of 4 point"):
        grid_only.points(3)


def test_sensitivity_finds_the_parameter_that_moves_the_outcome():
    rng = np.random.default_rng(0)
    x = {"a": list(rng.uniform(0, 1, 30)), "b": list(rng.uniform(0, 1, 30))}
    y = [3.0 * a + 0.1 * b for a, b in zip(x["a"], x["b"], strict=True)]
    sens = tolerance.sensitivity(x, y)
    assert sens["a"]["spearman"] > 0.95 > abs(sens["b"]["spearman"])
    assert_allclose(sens["a"]["r2"], 1.0, atol=1e-12)
    ratio = sens["a"]["src"] / sens["b"]["src"]
    assert_allclose(ratio, 30.0 * np.std(x["a"]) / np.std(x["b"]), rtol=1e-9)
    few = tolerance.sensitivity({"a": [1.0, 2.0, 3.0], "b": [3.0, 1.0, 2.0]}, [1.0, 2.0, 4.0])
    assert few["a"]["spearman"] == pytest.approx(1.0) and few["a"]["src"] is None


def test_outcomes_are_the_campaigns_converged_error_against_iteration_0():
    its = [{"index": j, "error_norm_mean": v} for j, v in enumerate((20.0, 9.0, 6.0, 5.0, 3.0))]
    # iterations 1-4: the last four, as run and floor average them
    assert tolerance.outcomes(its) == {"converged_error_n": 5.75, "reduction": 0.7125}
    assert tolerance.outcomes(its[:2]) == {"converged_error_n": 9.0, "reduction": 0.55}
    six = [{"index": j, "error_norm_mean": float(10 - j)} for j in range(7)]
    assert tolerance.outcomes(six)["converged_error_n"] == 5.5  # iterations 3-6
    failed = [{"index": j, "error_norm_mean": v} for j, v in enumerate((20.0, float("nan")))]
    assert tolerance.outcomes(failed) == {"converged_error_n": None, "reduction": None}


@pytest.mark.slow
def test_the_example_study_prints_four_samples_each_a_stored_campaign(tmp_path):
    path = tmp_path / "s.sqlite"
    args = ["study", str(EXAMPLE), "--samples", "4", "--workers", "2", "--json"]
    result = runner.invoke(app, [*args, "--store", str(path)])
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    assert len(out["samples"]) == 4
    assert set(out["varied"]) == set(tolerance.load_spec(EXAMPLE).ranges)
    with Store(path, create=False) as db:
        info = db.study(out["study"])
        assert [s.campaign_id for s in info.samples] == [s["campaign"] for s in out["samples"]]
        for s in out["samples"]:
            assert set(s["objects"]) == {"spool", "ball"}
            assert [it["index"] for it in s["objects"]["spool"]["iterations"]] == [0, 1, 2, 3, 4]
            stored = make_config(db.campaign(s["campaign"]).config)
            assert stored.hand is not None and stored.hand.given() == s["parameters"]
        # A sample is the campaign `run` makes on that hand: rerun one in this process.
        cfg = make_config(db.campaign(out["samples"][2]["campaign"]).config)
        again = campaign.summary(db, campaign.start(cfg, db))
    assert again["objects"] == out["samples"][2]["objects"]
    conv = [s["outcomes"]["spool"]["converged_error_n"] for s in out["samples"]]
    assert len(set(conv)) == 4  # the hands differ, so the samples do
    spread = out["spread"]["spool"]["converged_error_n"]
    assert spread["min"] == min(conv) and spread["max"] == max(conv)
    most = out["sensitivity"]["spool"]["converged_error_n"]["moves_most"]
    assert most in out["varied"]
    report = runner.invoke(
        app, ["report", str(out["study"]), "--study", "--store", str(path), "--out", str(tmp_path)]
    )
    assert report.exit_code == 0, report.output
    assert (tmp_path / "spread.png").stat().st_size > 0
    assert (tmp_path / "sensitivity.svg").stat().st_size > 0
    assert "moves it most" in (tmp_path / "index.html").read_text(encoding="utf-8")


def test_a_refused_study_writes_nothing(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[campaign]\nobjects = ["cup"]\n[hand]\npad_friction = [0.5, 1.0]\n')
    path = tmp_path / "s.sqlite"
    result = runner.invoke(app, ["study", str(bad), "--samples", "2", "--store", str(path)])
    assert result.exit_code == 2 and "cup" in result.stderr
    assert not path.exists()
    result = runner.invoke(app, ["report", "7", "--study", "--store", str(path)])
    assert result.exit_code == 2 and "no store at" in result.stderr
