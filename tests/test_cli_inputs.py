"""Bad command-line input: exit 2, a message saying what was expected and what to do."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import warnings

import control
import numpy as np
import pytest
import scipy.signal
from numpy.testing import assert_allclose
from typer.testing import CliRunner

from graspilc import __version__
from graspilc.cli import app
from graspilc.errors import DesignError
from graspilc.lti import make_tf, parts
from graspilc.youla import design, margins, target_from_poles

runner = CliRunner()


def refused(args: list[str], *expected: str) -> str:
    result = runner.invoke(app, args)
    assert result.exit_code == 2, (result.output, result.exception)
    assert result.stdout == ""
    for phrase in expected:
        assert phrase in result.stderr, result.stderr
    return result.stderr


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--dt", "-0.02"], "--dt: expected 0.0001 to 10 s, found -0.02"),
        (["--dt", "nan"], "found nan"),
        (["--dt", "inf"], "found inf"),
        (["--plant-num", "0"], "the plant P is zero"),
        (["--plant-num", "0,0"], "the plant P is zero"),
        (["--plant-num", ""], "give at least one number"),
        (
            ["--plant-num", "nan,0.6"],
            "--plant-num: expected finite numbers from -1e+06 to 1e+06, found nan",
        ),
        (["--poles=nan"], "--poles: expected finite numbers"),
        (["--poles=2"], "found [2.0]"),
        (["--plant-num", "1,0.5,0.1", "--plant-den", "1,0.2"], "the plant P is improper"),
        (["--delay", "70"], "expected a delay of 0 to 20 samples, found 70"),
        (["--target-num", "0", "--target-den", "1"], "the target T is zero"),
    ],
)
def test_design_refuses_bad_input(args, message):
    refused(["design", *args, "--json"], message)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--dt", "-1"], "--dt: expected 0.0001 to 10 s, found -1"),
        (["--dt", "nan"], "found nan"),
        (["--runs", "100000000"], "--runs: expected 1 to 10000, found 100000000"),
        (["--samples", "200000"], "--samples: expected 10 to 2000"),
        (["--rise-s", "-1"], "--rise-s: expected 0 to 60 s"),
        (["--reference-n", "50"], "--reference-n: expected 0 to 19.62 N"),
        (["--seed", "99999999999999999999999"], "--seed: expected 0 to"),
        (["--delay", "70"], "expected a delay of 0 to 20 samples"),
    ],
)
def test_simulate_refuses_bad_input(args, message):
    refused(["simulate", *args, "--json"], message)


def test_a_stable_plants_design_is_not_called_unstable_for_a_long_delay():
    # A delay of 20 samples is resolved; the old refusal blamed an unstable plant.
    d = design(
        make_tf([0.7902, 0.6208], [1, -0.9748, 0.3442], 0.0568),
        target_from_poles([-3, -3], 0.0568, 20),
    )
    assert d.internal_stability["T"] < 1


def test_margins_count_the_nyquist_frequency_and_agree_with_python_control(paper_design):
    # T = 0.3/(z - 0.7) makes PC = 0.3/(z - 1): negative real at z = -1, |PC| = 0.15.
    P = make_tf([0.7902, 0.6208], [1, -0.9748, 0.3442], 0.0568)
    d = design(P, make_tf([0.3], [1, -0.7], 0.0568))
    assert_allclose(d.margins.gain_margin, 1 / 0.15, rtol=1e-9)
    assert_allclose(d.margins.phase_crossover_rad_s, np.pi / 0.0568, rtol=1e-12)
    out = json.loads(
        runner.invoke(
            app, ["design", "--target-num", "0.3", "--target-den", "1,-0.7", "--json"]
        ).stdout
    )
    assert_allclose(out["checks"]["gain_margin"], 6.666666666666667, rtol=1e-9)
    # The paper's design: the same numbers as python-control (no crossover at Nyquist).
    pn, pd, dt = parts(paper_design.P)
    cn, cd, _ = parts(paper_design.C)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gm, pm, _, wpc, wgc, _ = control.stability_margins(
            make_tf(np.polymul(pn, cn), np.polymul(pd, cd), dt)
        )
    m = margins(paper_design.P, paper_design.C)
    assert_allclose([m.gain_margin, m.phase_margin_deg], [gm, pm], rtol=1e-6)
    assert_allclose([m.phase_crossover_rad_s, m.gain_crossover_rad_s], [wpc, wgc], rtol=1e-6)


def test_make_tf_refuses_what_is_not_a_transfer_function():
    with pytest.raises(DesignError, match=r"found the numerator \[nan, 0.6\]"):
        make_tf([float("nan"), 0.6], [1, 0.5], 0.1)  # not trimmed away like a leading zero
    with pytest.raises(DesignError, match="sample period dt > 0 s"):
        make_tf([1], [1, 0.5], True)


def csv_log(path, header: str, n: int = 300) -> None:
    rng = np.random.default_rng(3)
    u = np.concatenate([np.zeros(11), np.repeat(rng.uniform(0, 3, n // 10), 10)])[:n]
    y = scipy.signal.lfilter([0, 0.7902, 0.6208], [1, -0.9748, 0.3442], u) + 0.3
    y[:10] = 0.0  # before contact
    y[10:] += rng.normal(0, 0.01, n - 10)
    path.write_text(header + "\n" + "\n".join(f"{k},{40 + u[k]:.6f},{y[k]:.6f}" for k in range(n)))


def test_identify_refuses_a_bad_period_and_says_when_it_assumes_one(tmp_path):
    log = tmp_path / "log.csv"
    csv_log(log, "sample,servo_deg,force_n")
    refused(
        ["identify", str(log), "--dt", "inf"],
        "--dt: expected 0.0001 to 10 s, found inf",
    )
    result = runner.invoke(app, ["identify", str(log), "--json"])
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    assert out["dt"] == 0.0568 and out["dt_assumed"] is True
    assert "dt = 0.0568 s assumed" in " ".join(result.stderr.split())
    result = runner.invoke(app, ["identify", str(log), "--dt", "0.05", "--json"])
    assert json.loads(result.stdout)["dt_assumed"] is False and "assumed" not in result.stderr


def test_identify_warns_of_a_poor_fit(tmp_path):
    log = tmp_path / "log.csv"
    rng = np.random.default_rng(5)
    u = np.concatenate([np.zeros(11), np.repeat(rng.uniform(0, 3, 30), 10)])
    y = np.concatenate([np.zeros(10), 1.0 + rng.normal(0, 0.5, u.size - 10)])  # no dynamics
    log.write_text(
        "sample,servo_deg,force_n\n" + "\n".join(f"{k},{u[k]},{y[k]}" for k in range(u.size))
    )
    result = runner.invoke(app, ["identify", str(log), "--json"])
    assert result.exit_code == 0, result.output
    fit = json.loads(result.stdout)["fit_percent"]["simulation"]
    assert fit < 50
    assert f"the model explains the log only {fit:.0f} %" in " ".join(result.stderr.split())


def test_identify_refuses_options_of_the_other_source(tmp_path):
    log = tmp_path / "log.csv"
    csv_log(log, "sample,servo_deg,force_n")
    refused(["identify", str(log), "--object", "ball"], "--object: options of --backend mujoco")
    refused(["identify", "--backend", "mujoco", "--na", "3"], "--na: options for a CSV log")


def test_view_refuses_bad_frames_and_an_existing_file(tmp_path):
    refused(["view", "--frames", "0", "--out", str(tmp_path / "f")], "expected 1 to 1000 frames")
    refused(["view", "--frames", "-3", "--out", str(tmp_path / "f")], "found -3")
    existing = tmp_path / "frames.png"
    existing.write_bytes(b"x")
    refused(["view", "--out", str(existing)], "expected a folder for the frames")
    assert existing.read_bytes() == b"x" and not (tmp_path / "f").exists()


def test_a_bad_mujoco_gl_is_a_clear_error(tmp_path):
    env = os.environ | {"MUJOCO_GL": "bogus"}
    out = subprocess.run(
        [sys.executable, "-m", "graspilc", "view", "--out", str(tmp_path / "f")],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert "cannot load MuJoCo with MUJOCO_GL='bogus'" in out.stderr
    assert not (tmp_path / "f").exists()


def test_version_short_help_and_flags_without_a_type():
    result = runner.invoke(app, ["--version"])
    assert result.exit_code == 0 and result.stdout == f"graspilc {__version__}\n"
    for args in (["-h"], ["run", "-h"], ["runs", "list", "-h"]):
        result = runner.invoke(app, args)
        assert result.exit_code == 0 and "Usage:" in result.stdout
    text = runner.invoke(app, ["run", "--help"]).stdout
    assert "<bool>" not in text
    assert re.search(r"--runs\s+<int>", text)  # options that take a value keep their type
