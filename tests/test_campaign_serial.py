"""Campaigns over the serial protocol: the emulated board on a pseudo-terminal."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from graspilc import campaign
from graspilc.campaign import make_hand
from graspilc.config import make_config
from graspilc.errors import HandError
from graspilc.hands.emulator import BoardTiming, LinkFaults, emulated_port
from graspilc.store import Store

FIELDS = {"objects": ["spool"], "runs": 2, "iterations": 2, "seed": 5}


def arrays(db: Store, cid: int) -> dict:
    out = {}
    for key, runs in db.iterations(cid).items():
        for run, its in runs.items():
            for j, it in its.items():
                out[(*key, run, j)] = (it.status, it.force, it.servo, it.feedforward, it.error)
    return out


def test_campaign_through_the_emulator_equals_the_backend_a_tick_late(tmp_path):
    direct = make_config({"backend": "lti", **FIELDS})
    with Store(tmp_path / "direct.sqlite") as db:
        cid = campaign.start(direct, db, hand_factory=lambda c, o: BoardTiming(make_hand(c, o)))
        expected, expected_summary = arrays(db, cid), campaign.summary(db, cid)["objects"]
    with emulated_port(campaign.make_hand(direct, "spool"), watchdog_s=5.0) as port:
        serial = make_config({"backend": "serial", "port": port, **FIELDS})
        with Store(tmp_path / "serial.sqlite") as db:
            cid = campaign.start(serial, db)
            got, got_summary = arrays(db, cid), campaign.summary(db, cid)["objects"]
    assert got.keys() == expected.keys()
    for key in expected:
        for a, b in zip(expected[key], got[key], strict=True):
            assert_array_equal(a, b)
    assert got_summary == expected_summary
    thumb = got_summary["spool"]["fingers"]["thumb"]
    assert thumb["delay_samples"] == 2  # the board's sample on top of the plant's
    norms = [it["error_norm_mean"] for it in thumb["iterations"]]
    assert norms[2] < 0.5 * norms[0]


def test_damaged_frames_fail_grasps_that_are_never_learned_from(tmp_path):
    cfg_lti = make_config({"backend": "lti", **FIELDS})
    faults = LinkFaults(drop=0.001, corrupt=0.001, duplicate=0.002)
    with emulated_port(
        campaign.make_hand(cfg_lti, "spool"), link=faults, seed=1, watchdog_s=5.0
    ) as port:
        cfg = make_config({"backend": "serial", "port": port, **FIELDS, "iterations": 4})
        with Store(tmp_path / "s.sqlite") as db:
            cid = campaign.start(cfg, db)
            grouped = db.iterations(cid)[("spool", "thumb")]
            status = db.campaign(cid).status
    assert status == "finished"
    its = [it for run in grouped.values() for it in run.values()]
    failed = [it for it in its if it.status == "failed"]
    assert failed, "the injected faults should have damaged at least one grasp"
    assert all("LOST_FRAMES" in it.note for it in failed)
    for run in grouped.values():
        ok = [j for j in sorted(run) if run[j].status == "ok"]
        for j in sorted(run):
            if run[j].status == "failed" and j + 1 in run:
                # The grasp after a damaged one uses the same feedforward: nothing was
                # learned, and a lost frame does not shorten the step.
                assert_array_equal(run[j + 1].feedforward, run[j].feedforward)
        assert ok, "every run keeps some usable grasps"


def test_a_disconnect_interrupts_the_campaign_and_it_resumes(tmp_path):
    cfg_lti = make_config({"backend": "lti", **FIELDS})
    store = tmp_path / "s.sqlite"
    # mid-way through the learning grasps, after the identification's (two or more grasps)
    cut = LinkFaults(disconnect_after=800)
    with emulated_port(campaign.make_hand(cfg_lti, "spool"), link=cut, watchdog_s=5.0) as port:
        cfg = make_config({"backend": "serial", "port": port, **FIELDS})
        with Store(store) as db, pytest.raises(HandError):
            cid = db.create_campaign(cfg.model_dump(), seed=cfg.seed)
            campaign.execute(db, cid, cfg)
    with Store(store, create=False) as db:
        assert db.campaign(1).status == "interrupted"
        done_before = len(db.done(1))
    assert 0 < done_before < 6
    with (
        emulated_port(campaign.make_hand(cfg_lti, "spool"), watchdog_s=5.0) as port,
        Store(store, create=False) as db,
    ):
        # The port of the new session differs: resume with the stored config but this port.
        stored = db.campaign(1).config | {"port": port}
        campaign.execute(db, 1, make_config(stored))
        assert db.campaign(1).status == "finished"
        keys = sorted(db.done(1))
    assert len(keys) == len(set(keys)) == 2 * 3
    assert all(np.isfinite(k.iteration) for k in keys)
