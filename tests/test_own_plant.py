"""Your own plant from the command line: ``run --backend lti --plant-num ... --plant-den
... --dt ...`` (and in TOML), ``design --law norm-optimal`` and ``simulate --law
norm-optimal`` on a non-minimum-phase plant."""

from __future__ import annotations

import json

import numpy as np
import pytest
from numpy.testing import assert_allclose
from typer.testing import CliRunner

from graspilc.cli import app
from graspilc.config import make_config
from graspilc.errors import ConfigError
from graspilc.lti import dc_gain, make_tf
from graspilc.store import Store

runner = CliRunner()
OWN = ["--backend", "lti", "--plant-num", "0.35,0.12", "--plant-den", "1,-1.2,0.45"]
NMP = ["--plant-num=-0.5,0.9", "--plant-den", "1,-0.9748,0.3442"]
"""A plant with its zero at 1.8, outside the unit circle."""


def _json(args):
    res = runner.invoke(app, [*args, "--json"])
    assert res.exit_code == 0, res.output
    return json.loads(res.stdout)


def test_run_learns_on_your_own_plant_and_identifies_it(tmp_path):
    """A 50 Hz plant with a target as fast as it (poles -5, -8 from the TOML file; the
    default -3, -3 is slow for a 1.8 s trial at 50 Hz): identified, designed, learned on."""
    path = tmp_path / "own.sqlite"
    toml = tmp_path / "fast.toml"
    toml.write_text("poles = [-5.0, -8.0]\n")
    out = _json(
        [
            "run",
            "--config",
            str(toml),
            *OWN,
            "--dt",
            "0.02",
            "--object",
            "spool",
            "--runs",
            "1",
            "--iterations",
            "3",
            "--store",
            str(path),
        ]
    )
    spool = out["objects"]["spool"]
    its = [it["error_norm_mean"] for it in spool["iterations"]]
    assert its[-1] < 0.06 * its[0]
    predicted = spool["fingers"]["thumb"]["learning"]["choice"]["predicted_converged_n"]
    assert its[-1] < 2.0 * predicted
    with Store(path, create=False) as db:
        m = db.model(out["campaign"], "spool", "thumb")
        assert m is not None and m.dt == pytest.approx(0.02)
        true = make_tf([0.35, 0.12], [1, -1.2, 0.45], 0.02)
        assert_allclose(dc_gain(make_tf(m.num, m.den, m.dt)), dc_gain(true), rtol=0.1)
        assert db.campaign(out["campaign"]).config["plant_num"] == [0.35, 0.12]


def test_a_toml_plant_with_delay_and_its_refusals(tmp_path):
    cfg = make_config(
        {
            "backend": "lti",
            "plant_num": [0.35, 0.12],
            "plant_den": [1, -1.2, 0.45],
            "plant_dt": 0.02,
            "plant_delay": 1,
        }
    )
    from graspilc.campaign import lti_plant

    P = lti_plant(cfg)
    assert P.dt == pytest.approx(0.02)
    assert_allclose(np.roots(P.den[0][0]), np.r_[np.roots([1, -1.2, 0.45]), 0.0], atol=1e-12)
    bad = [
        ({"plant_num": [0.35, 0.12], "plant_den": [1, -1.2, 0.45]}, "add --backend lti"),
        ({"backend": "lti", "plant_num": [0.35, 0.12]}, "give both plant_num and plant_den"),
        ({"backend": "lti", "plant_num": [1, 0.3], "plant_den": [1, 0.5]}, "strictly proper"),
        ({"backend": "lti", "plant_dt": 0.02}, "go with your own plant_num"),
    ]
    for values, message in bad:
        with pytest.raises(ConfigError, match=message):
            make_config(values)
    toml = tmp_path / "plant.toml"
    toml.write_text('backend = "lti"\nplant_num = [0.35]\nplant_den = [1.0, 0.5, 0.1]\n')
    res = runner.invoke(app, ["run", "--config", str(toml), "--plant-num", "0.35,0.12,0.1"])
    assert res.exit_code == 2 and "strictly proper" in res.output


def test_design_and_simulate_norm_optimal_on_a_non_minimum_phase_plant():
    refused = runner.invoke(app, ["design", *NMP, "--inverse", "exact"])
    assert refused.exit_code == 2 and "--law norm-optimal" in refused.output
    paper = _json(["design", *NMP])  # the paper's law: T keeps the zero, ZPETC inverts it
    assert pytest.approx(1.8) in paper["T"]["zeros"]
    assert paper["learning"]["choice"]["inverse"] == "zero-phase"
    out = _json(["design", *NMP, "--law", "norm-optimal"])
    assert [complex(z) for z in out["prediction"]["kept_zeros"]] == [pytest.approx(1.8)]
    nominal = out["prediction"]["plants"][0]
    assert nominal["predicted_converged_n"] < 0.25 * nominal["predicted_initial_n"]
    sim = _json(["simulate", *NMP, "--law", "norm-optimal", "--runs", "3", "--iterations", "5"])
    means = [it["error_norm_mean"] for it in sim["iterations"]]
    predicted = [it["predicted_error_norm"] for it in sim["iterations"]]
    assert means[-1] < 0.15 * means[0]
    assert_allclose(means, predicted, rtol=0.1)  # the prediction is what it measures
    assert sim["warnings"] == []


def test_p_type_has_one_default_gain():
    from graspilc.cli.design import PTYPE_GAIN
    from graspilc.config import CampaignConfig
    from graspilc.tuning import EFFORT_PRICE

    assert CampaignConfig.model_fields["ptype_gain"].default == PTYPE_GAIN == 0.5
    assert CampaignConfig.model_fields["effort_price"].default == EFFORT_PRICE
