"""Serial edges: the board twin's counters wrap, a lost link keeps its cause, a resume
continues a serial campaign on a new port."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from graspilc import campaign
from graspilc.cli import app
from graspilc.config import make_config
from graspilc.errors import HandError
from graspilc.hands import protocol as p
from graspilc.hands.emulator import BoardLogic, LinkFaults, emulated_port
from graspilc.store import Store

runner = CliRunner()
FIELDS = {"objects": ["spool"], "runs": 1, "seed": 5}


def test_the_board_twin_wraps_its_refused_frame_counter_like_the_firmware():
    sent: list[bytes] = []
    board = BoardLogic(lambda frame, _type: sent.append(frame))
    for _ in range(65_537):  # a frame that does not decode, 65 537 times
        for byte in b"\x05\x01\x02\x00":
            board.receive(byte)
    faults = [p.parse(p.decode_frame(f[:-1])) for f in sent[-2:]]
    assert [f[-1] for f in faults] == [0, 1]  # 65 536 -> 0, 65 537 -> 1 (a uint16)


def test_a_link_lost_during_identification_names_the_cause(tmp_path):
    lti = make_config({"backend": "lti", **FIELDS, "iterations": 1})
    cut = LinkFaults(disconnect_after=60)  # inside the identification grasp
    with emulated_port(campaign.make_hand(lti, "spool"), link=cut, watchdog_s=5.0) as port:
        cfg = make_config({"backend": "serial", "port": port, **FIELDS, "iterations": 1})
        with Store(tmp_path / "s.sqlite") as db, pytest.raises(HandError) as info:
            campaign.start(cfg, db)
    assert "found the link lost" in str(info.value)
    assert "open a new SerialHand" not in str(info.value)


def test_a_serial_campaign_resumes_on_another_port(tmp_path):
    store = str(tmp_path / "s.sqlite")
    lti = make_config({"backend": "lti", **FIELDS})
    with (
        emulated_port(campaign.make_hand(lti, "spool"), watchdog_s=5.0) as first,
        emulated_port(campaign.make_hand(lti, "spool"), watchdog_s=5.0) as second,
    ):
        result = runner.invoke(
            app,
            ["run", "--backend", "serial", "--port", first, "--object", "spool", "--runs", "1"]
            + ["--iterations", "1", "--seed", "5", "--store", store, "--json"],
        )
        assert result.exit_code == 0, result.output
        assert second != first  # another device, as after a replug
        result = runner.invoke(
            app,
            ["run", "--resume", "1", "--iterations", "3", "--port", second]
            + ["--store", store, "--json"],
        )
        assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    assert [it["index"] for it in out["objects"]["spool"]["iterations"]] == [0, 1, 2, 3]
    with Store(store, readonly=True) as db:
        assert db.campaign(1).config["port"] == second
        assert db.campaign(1).status == "finished"
