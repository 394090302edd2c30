import json

import numpy as np
import pytest
import scipy.signal
from numpy.testing import assert_allclose
from typer.testing import CliRunner

from graspilc.cli import app
from graspilc.paper import PAPER_GC_DEN, PAPER_GC_NUM, matches_printed

runner = CliRunner()


def run_json(*args):
    result = runner.invoke(app, [*args, "--json"])
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


def test_reproduce_gc_matches_paper_to_printed_precision():
    out = run_json("reproduce")
    t = out["design"]["T"]
    assert matches_printed(np.array(t["num"]), PAPER_GC_NUM)
    assert matches_printed(np.array(t["den"]), PAPER_GC_DEN)
    rows = {r["part"]: r for r in out["comparison"]}
    assert rows["Gc"]["agrees"] is True
    assert rows["Gc from 9/(s^2+3s+9)"]["agrees"] is False
    assert "pole at z = 1 (integral action)" in rows["C"]["explanation"]
    assert "improper by 2 samples" in rows["L"]["explanation"]


def test_matches_printed_is_strict():
    assert matches_printed(np.array([0.01297, 0.011577]), ("0.013", "0.0116"))
    assert not matches_printed(np.array([0.0124, 0.011577]), ("0.013", "0.0116"))
    assert not matches_printed(np.array([0.013]), ("0.013", "0.0116"))


def test_design_json_has_the_documented_keys_and_numbers():
    out = run_json(
        "design",
        "--plant-num",
        "0.7902,0.6208",
        "--plant-den",
        "1,-0.9748,0.3442",
        "--dt",
        "0.0568",
        "--poles=-3,-3",
        "--delay",
        "1",
    )
    assert {"dt", "Q", "C", "L", "T", "checks"} <= out.keys()
    assert out["dt"] == 0.0568
    checks = out["checks"]
    assert checks["internally_stable"] is True and checks["integral_action"] is True
    assert checks["gain_margin"] > 2 and checks["phase_margin_deg"] > 30
    assert_allclose(out["T"]["num"], [0.01296959, 0.01157671], rtol=1e-6)
    assert len(out["C"]["den"]) == 5


def test_design_bad_input_exits_2_with_error_on_stderr():
    result = runner.invoke(app, ["design", "--plant-num", "1,1.5", "--inverse", "exact", "--json"])
    assert result.exit_code == 2
    assert "zero on or outside the unit circle" in result.stderr
    assert result.stdout == ""
    result = runner.invoke(app, ["design", "--poles", "a,b"])
    assert result.exit_code == 2
    assert "expected comma-separated numbers" in result.stderr


def test_identify_json_from_csv(tmp_path):
    rng = np.random.default_rng(7)
    n = 400
    # At rest until contact at sample 10, then a random staircase of positions.
    u = np.concatenate([np.zeros(11), np.repeat(rng.uniform(0, 3, n // 10), 10)])[:n]
    y = scipy.signal.lfilter([0, 0.7902, 0.6208], [1, -0.9748, 0.3442], u) + 0.3
    y[:10] = 0.0  # before contact
    y[10:] += rng.normal(0, 0.01, n - 10)
    lines = ["time_s,servo_deg,force_n"] + [
        f"{k * 0.0568:.4f},{40 + u[k]:.6f},{y[k]:.6f}" for k in range(n)
    ]
    path = tmp_path / "grasp.csv"
    path.write_text("\n".join(lines))
    out = run_json("identify", str(path), "--na", "2", "--nb", "2", "--nk", "1")
    assert out["dt"] == pytest.approx(0.0568, rel=1e-3)
    assert set(out["fit_percent"]) == {"simulation", "one_step"}
    assert out["fit_percent"]["one_step"] > 90
    assert_allclose(out["den"], [1, -0.9748, 0.3442], atol=0.03)


def test_identify_bad_csv_exits_2(tmp_path):
    path = tmp_path / "bad.csv"
    path.write_text("when,servo,force\n0,1,2\n")
    result = runner.invoke(app, ["identify", str(path), "--json"])
    assert result.exit_code == 2
    assert "found columns ['when', 'servo', 'force']" in result.stderr


def test_identify_in_simulation_compares_with_the_paper():
    out = run_json("identify", "--backend", "mujoco", "--object", "spool")
    paper = out["paper"]
    assert paper["dc_gain_n_per_deg"] == pytest.approx(3.82, abs=0.01)
    assert 0.5 < out["dc_gain_n_per_deg"] / paper["dc_gain_n_per_deg"] < 2
    assert 0.5 < out["time_constant_s"] / paper["time_constant_s"] < 2
    assert out["fit_percent"]["simulation"] > 80
    assert set(out["fit_percent"]) == {"simulation", "one_step"}  # the keys of a CSV log
    assert out["fit_data"].startswith("a fresh grasp")


def test_identify_in_simulation_with_the_analog_servo():
    # The analog servo's pulse-stretched drive holds the thumb far more softly than the
    # ideal servo's stiff loop (bench_servo: 0.24-0.27 of the paper's DC gain against
    # 0.62-0.64), and the command line says which servo it simulated.
    analog = run_json("identify", "--backend", "mujoco", "--servo", "analog")
    assert analog["servo"] == "analog"
    assert 0.15 < analog["dc_gain_n_per_deg"] / analog["paper"]["dc_gain_n_per_deg"] < 0.4
    result = runner.invoke(app, ["identify", "log.csv", "--servo", "analog"])
    assert result.exit_code == 2
    assert "--servo: options of --backend mujoco" in result.stderr
