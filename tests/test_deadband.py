"""The dead band measured from the force of a finger in contact, against the modelled one."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose
from typer.testing import CliRunner

from graspilc.cli import app
from graspilc.deadband import measure_deadband
from graspilc.errors import ConfigError
from graspilc.hands.mujoco import MujocoHand

runner = CliRunner()


def test_finds_the_modelled_dead_band_of_a_servo_that_holds_its_load() -> None:
    # The idealised servo holds its set point whatever the load, so its force shows the
    # dead band the model was built with: 5 us (MG995 thumb), 10 us (SG90 index).
    hand = MujocoHand("spool", seed=0, servo="ideal", dither_deg=0.0)
    result = measure_deadband(hand, ("thumb", "index"), reversals=2)
    assert result.fingers == ("thumb", "index")
    assert_allclose(result.deadband_us, [5.0, 10.0], rtol=0.2)
    assert_allclose(result.deadband_deg, hand._deadband[:2], rtol=0.2)


def test_the_boards_dither_hides_the_dead_band() -> None:
    hand = MujocoHand("spool", seed=0, servo="ideal")  # the firmware's +-5 us dither
    result = measure_deadband(hand, ("thumb",), reversals=2)
    assert result.deadband_us[0] < 0.3 * 5.0


def test_refuses_unknown_fingers_and_bad_steps() -> None:
    hand = MujocoHand("spool", seed=0, servo="ideal")
    with pytest.raises(ConfigError, match=r"expected fingers among .*found \['pinky'\]"):
        measure_deadband(hand, ("pinky",))
    with pytest.raises(ConfigError, match="expected 0 < step_us <= max_step_us"):
        measure_deadband(hand, ("thumb",), step_us=0.0)


def test_command_line_reports_us_and_degrees() -> None:
    args = ["hand", "deadband", "--backend", "mujoco", "--fingers", "thumb"]  # the ideal servo
    result = runner.invoke(app, [*args, "--json"])
    assert result.exit_code == 0, result.output
    (row,) = json.loads(result.stdout)
    assert row["finger"] == "thumb"
    assert_allclose([row["deadband_us"], row["deadband_deg"]], [5.0, 0.485], rtol=0.2)
    refused = runner.invoke(app, ["hand", "deadband"])
    assert refused.exit_code == 2
    assert "give either --port" in refused.stderr


def test_through_a_board_the_dither_is_off_while_measuring_and_stored_after(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # The board's twin with the MuJoCo hand behind it: hand deadband sets the board's dither
    # to 0 (DITHER), so the force shows the band the model was built with; the dead bands go
    # into the calibration file, and from then on the board dithers by them (here at once,
    # and on the next connection). With --dither it measures what the dither leaves.
    from graspilc.hands.calibration import Calibration, load_calibration
    from graspilc.hands.emulator import Emulator
    from graspilc.hands.serial import SerialHand
    from graspilc.hands.servo import BOARD

    monkeypatch.chdir(tmp_path)
    Calibration({}, deadband_us={"ring": 2.5}).save()  # measured before, on another day
    hand = MujocoHand("spool", seed=0, servo="ideal")
    with Emulator(hand, watchdog_s=5.0) as emu:
        args = ["hand", "deadband", "--port", emu.path, "--fingers", "thumb,index"]
        result = runner.invoke(app, [*args, "--json"])
        assert result.exit_code == 0, result.output
        rows = json.loads(result.stdout)
        assert_allclose([r["deadband_us"] for r in rows], [5.0, 10.0], rtol=0.2)
        stored = load_calibration(tmp_path / "graspilc-calibration.json").deadband_us
        assert set(stored) == {"thumb", "index", "ring"} and stored["ring"] == 2.5
        dither_us = [stored["thumb"], stored["index"], 10.0, 2.5, 10.0]
        assert_allclose(np.array(emu._board.dither_counts) / 2, dither_us)
        assert_allclose(hand.dither_deg, np.array(dither_us) / BOARD.us_per_deg)
        hidden = runner.invoke(app, [*args[:4], "--fingers", "thumb", "--dither", "--json"])
        assert hidden.exit_code == 0, hidden.output
        assert json.loads(hidden.stdout)[0]["deadband_us"] < 0.3 * 5.0
        check = runner.invoke(app, ["hand", "check", "--port", emu.path])
        assert check.exit_code == 0, check.output
        assert "graspilc-calibration.json holds no force curves" in check.output
        assert "servo pulse dither from the dead bands stored there: ring 2.5 us" in check.output
        emu._board.dither_counts = boot = (10, 20, 20, 20, 20)  # as after a reboot
        cal = load_calibration(tmp_path / "graspilc-calibration.json")
        with SerialHand(emu.path, calibration=cal):
            assert emu._board.dither_counts != boot
            assert_allclose(np.array(emu._board.dither_counts) / 2, dither_us)
