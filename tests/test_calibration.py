"""Force calibration: a curve per fingertip, through the emulated board and an off-datasheet FSR."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose
from typer.testing import CliRunner

from graspilc.cli import app
from graspilc.errors import DataError
from graspilc.hands.calibration import (
    Calibration,
    WeightBench,
    calibrate,
    conductance_us,
    fit_curve,
    load_calibration,
)
from graspilc.hands.emulator import emulated_port
from graspilc.hands.fsr import DEFAULT_FSR, FsrSpec, counts_to_force, force_to_counts
from graspilc.hands.serial import SerialHand

PART = FsrSpec(resistance_at_full_scale_ohm=2600.0, conductance_exponent=1.15)
"""A sensor off the datasheet: 30 % more resistance, conductance growing as F^1.15."""
WEIGHTS = (0.0, 0.98, 1.96, 4.9, 9.81, 14.7)
runner = CliRunner()


def mean_force(hand: SerialHand, samples: int = 20) -> np.ndarray:
    hand.reset()
    forces = [hand.step(np.zeros(hand.n_fingers)).force_n for _ in range(samples)]
    hand.release()
    return np.mean(forces, axis=0)


def test_an_off_datasheet_part_round_trips_through_its_own_spec() -> None:
    f = np.array([0.0, 0.5, 2.0, 7.0, 15.0])
    assert_allclose(counts_to_force(force_to_counts(f, PART), PART), f, atol=0.05)
    # Read with the datasheet's curve, the same part is far off (7 N reads about 4.5 N).
    off = counts_to_force(force_to_counts(f, PART)) - f
    assert off[3] < -2.0
    with pytest.raises(DataError, match="conductance_exponent: expected 0.2..5"):
        FsrSpec(conductance_exponent=0.0)


def test_fit_recovers_a_power_law_and_says_what_the_line_leaves() -> None:
    f = np.array([0.0, 1.0, 3.0, 6.0, 12.0])
    g = (f / 0.12) ** (1 / 0.87)  # µS, for F = 0.12 G^0.87
    counts = g * DEFAULT_FSR.divider_ohm * 1023 / (1e6 + g * DEFAULT_FSR.divider_ohm)
    assert_allclose(conductance_us(counts), g)
    curve = fit_curve("thumb", f, counts)
    assert_allclose([curve.a_n, curve.b], [0.12, 0.87], rtol=1e-9)
    assert curve.rms_residual_n < 1e-9 < 0.05 < curve.linear_rms_n
    assert_allclose(curve.force_n(np.rint(counts).astype(int)), f, atol=0.03)
    assert curve.force_n(0) == 0.0 and curve.force_n(1023) == DEFAULT_FSR.full_scale_n


def test_bad_calibrations_are_refused_with_the_reason() -> None:
    with pytest.raises(DataError, match="at least two weights above 0 N"):
        fit_curve("thumb", [0.0, 5.0], [0.0, 400.0])
    with pytest.raises(DataError, match="expected counts rising with the weight"):
        fit_curve("index", [0.0, 2.0, 5.0], [0.0, 400.0, 390.0])
    with pytest.raises(DataError, match="reads full scale"):
        fit_curve("ring", [0.0, 2.0, 50.0], [0.0, 200.0, 1023.0])


def test_calibrating_through_the_emulated_board_fixes_an_off_datasheet_fsr(
    tmp_path: Path,
) -> None:
    fingers = ("thumb", "index")
    bench = WeightBench(WEIGHTS, fingers, seed=3)
    asked: list[tuple[str, float]] = []
    with emulated_port(bench, spec=PART) as port, SerialHand(port) as hand:
        cal = calibrate(hand, lambda f, w: asked.append((f, w)), WEIGHTS, fingers, source=port)
        path = cal.save(tmp_path / "cal.json")
        bench.load([3.0, 12.0, 0.0, 0.0, 0.0])  # loads the calibration never saw
        datasheet = mean_force(hand)
        hand.calibration = load_calibration(path)
        calibrated = mean_force(hand)
    assert asked == [(f, w) for f in fingers for w in WEIGHTS]
    for curve in cal.curves.values():
        assert_allclose(curve.b, 1 / 1.15, rtol=0.01)  # the part's exponent, recovered
        assert curve.rms_residual_n < 0.05 < 0.2 < curve.linear_rms_n
        assert [p.force_n for p in curve.points] == list(WEIGHTS)
    assert_allclose(calibrated[:2], [3.0, 12.0], atol=0.08)
    assert np.all(np.abs(datasheet[:2] - [3.0, 12.0]) > 1.0)  # the datasheet misses
    assert calibrated[2] == 0.0  # an unloaded pad reads nothing either way
    stored = json.loads(path.read_text())
    assert stored["model"].startswith("F = a*G^b") and set(stored["fingers"]) == set(fingers)
    assert_allclose(stored["fingers"]["thumb"]["b"], cal.curves["thumb"].b)


def test_cli_calibrate_against_the_emulator_and_hand_check_uses_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    weights = "0,1.96,4.9,9.81"
    emulator = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "graspilc",
            "emulate",
            "--backend",
            "bench",
            "--fsr-exponent",
            "1.15",
            "--fsr-ohm",
            "2600",
            "--fingers",
            "thumb",
            "--weights",
            weights,
        ],
        stdout=subprocess.PIPE,
        text=True,
        env=os.environ | {"COLUMNS": "200"},
    )
    try:
        assert emulator.stdout is not None
        emulator.stdout.readline()  # "emulating the hand ... on"
        port = emulator.stdout.readline().strip()
        monkeypatch.chdir(tmp_path)
        Calibration({}, deadband_us={"thumb": 4.0}).save()  # hand deadband's, kept below
        # The README's order: check the hand first; that reading moves no weight.
        first = runner.invoke(app, ["hand", "check", "--port", port])
        assert first.exit_code == 0, first.output
        result = runner.invoke(
            app,
            ["hand", "calibrate", "--port", port, "--fingers", "thumb", "--weights", weights],
            input="\n" * 4,
        )
        assert result.exit_code == 0, result.output
        assert "put 9.81 N (1000 g) on the thumb's pad alone" in result.stderr
        assert "RMS residual" in result.stdout and "graspilc-calibration.json" in result.stdout
        cal = load_calibration(tmp_path / "graspilc-calibration.json")
        assert_allclose(cal.curves["thumb"].b, 1 / 1.15, rtol=0.02)
        assert cal.deadband_us == {"thumb": 4.0}
        # The bench keeps the last weight, 9.81 N: hand check reads it through the curve.
        check = runner.invoke(app, ["hand", "check", "--port", port])
        assert check.exit_code == 0, check.output
        lines = check.stdout.splitlines()
        forces = lines[lines.index("thumb index middle ring little (N)") + 1]
        assert_allclose(float(forces.split()[0]), 9.81, atol=0.25)
        assert lines[-2].startswith("forces from graspilc-calibration.json (made ")
        assert lines[-1] == "servo pulse dither from the dead bands stored there: thumb 4 us"
    finally:
        emulator.terminate()
        emulator.wait(10)
