"""Campaigns on worker processes and on a real Dask cluster store what a serial one stores."""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path

import pytest
from typer.testing import CliRunner

from graspilc import campaign, parallel
from graspilc.cli import app
from graspilc.config import CampaignConfig, make_config
from graspilc.errors import ConfigError, HandError
from graspilc.hands.base import Hand
from graspilc.store import Store

runner = CliRunner()
FIELDS = {"objects": ["spool", "ball"], "runs": 3, "iterations": 2}
"""Two objects (identification included) and six learning runs: more tasks than workers."""
CLOCK_COLUMNS = {"created", "saved"}
"""Wall-clock time stamps: the only columns that may differ between two runs."""


def store_rows(path: Path) -> dict[str, list[tuple]]:
    """Every row of every table, in rowid order, without the wall-clock columns."""
    with sqlite3.connect(path) as conn:
        tables = [t for (t,) in conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'")]
        out = {}
        for t in tables:
            cursor = conn.execute(f"SELECT * FROM {t} ORDER BY rowid")
            keep = [i for i, d in enumerate(cursor.description) if d[0] not in CLOCK_COLUMNS]
            out[t] = [tuple(row[i] for i in keep) for row in cursor]
    return out


def run_campaign(path: Path, pool: parallel.Pool | None, **changes: object) -> int:
    with Store(path) as db:
        return campaign.start(make_config(FIELDS | changes), db, pool=pool)


def test_two_worker_processes_store_exactly_what_the_serial_campaign_stores(tmp_path):
    run_campaign(tmp_path / "serial.sqlite", None)
    with parallel.open_pool(2) as pool:
        assert pool is not None and pool.slots == 2
        run_campaign(tmp_path / "pool.sqlite", pool)
    serial, pooled = store_rows(tmp_path / "serial.sqlite"), store_rows(tmp_path / "pool.sqlite")
    assert len(serial["iterations"]) == 2 * 3 * 3
    assert serial == pooled  # every array, model, design, stop reason and status, in order


def test_a_pooled_campaign_resumed_serially_equals_one_campaign(tmp_path):
    whole = tmp_path / "whole.sqlite"
    run_campaign(whole, None, objects=["spool"], iterations=3)
    split = tmp_path / "split.sqlite"
    with parallel.open_pool(2) as pool:
        cid = run_campaign(split, pool, objects=["spool"], iterations=1)
    with Store(split) as db:
        campaign.resume(db, cid, iterations=3)
    with Store(whole) as a, Store(split) as b:
        ia, ib = a.iterations(1), b.iterations(cid)
        assert ia.keys() == ib.keys()
        for key in ia:
            for run in ia[key]:
                for j, it in ia[key][run].items():
                    other = ib[key][run][j]
                    for name in ("time_s", "force", "servo", "feedforward", "error"):
                        assert getattr(it, name).tobytes() == getattr(other, name).tobytes()


def lost_on_the_ball(config: CampaignConfig, obj: str) -> Hand:
    """A hand factory whose ball is never there (module level: it goes to the workers)."""
    if obj == "ball":
        raise HandError("the ball's hand is gone (test)")
    return campaign.make_hand(config, obj)


def test_an_error_leaves_the_store_as_the_serial_campaign_leaves_it(tmp_path):
    paths = {w: tmp_path / f"w{w}.sqlite" for w in (1, 2)}
    for w, path in paths.items():
        with parallel.open_pool(w) as pool, Store(path) as db:
            with pytest.raises(HandError, match="ball's hand is gone"):
                campaign.start(make_config(FIELDS), db, hand_factory=lost_on_the_ball, pool=pool)
            assert db.campaign(1).status == "interrupted"
            assert db.campaign(1).objects == ("spool",)  # the spool's runs were all stored
    assert store_rows(paths[1]) == store_rows(paths[2])


def test_the_serial_backend_and_bad_pool_options_are_refused(tmp_path):
    cfg = make_config({"backend": "serial", "port": "loop://"})
    with (
        parallel.open_pool(2) as pool,
        Store(tmp_path / "s.sqlite") as db,
        pytest.raises(ConfigError, match="one real hand over one port.*--workers 1"),
    ):
        campaign.execute(db, db.create_campaign({}, seed=0), cfg, pool=pool)
    both = pytest.raises(ConfigError, match="either --workers or --scheduler")
    with both, parallel.open_pool(2, "tcp://127.0.0.1:8786"):
        pass
    with pytest.raises(ConfigError, match="expected --workers >= 1"), parallel.open_pool(0):
        pass
    result = runner.invoke(app, ["run", "--workers", "0", "--store", str(tmp_path / "n.sqlite")])
    assert result.exit_code == 2 and "--workers: expected 1 or more" in result.stderr
    assert not (tmp_path / "n.sqlite").exists()  # a refusal writes nothing


def test_an_unreachable_scheduler_says_how_to_start_one(monkeypatch, tmp_path):
    monkeypatch.setattr(parallel, "CONNECT_TIMEOUT_S", 0.5)
    path = tmp_path / "s.sqlite"
    result = runner.invoke(app, ["run", "--scheduler", "tcp://127.0.0.1:9", "--store", str(path)])
    assert result.exit_code == 2
    assert "cannot reach a Dask scheduler at 'tcp://127.0.0.1:9'" in result.stderr
    assert "dask worker ADDRESS" in result.stderr
    assert not path.exists()


@pytest.mark.slow
def test_a_real_dask_cluster_runs_the_campaign_the_serial_campaign_runs(tmp_path):
    distributed = pytest.importorskip("distributed")
    common = ["--object", "spool,ball", "--runs", "3", "--iterations", "2", "--json"]
    serial = runner.invoke(
        app, ["run", *common, "--workers", "1", "--store", str(tmp_path / "a.sqlite")]
    )
    assert serial.exit_code == 0, serial.output
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        result = runner.invoke(
            app,
            ["run", *common, "--scheduler", cluster.scheduler_address]
            + ["--store", str(tmp_path / "b.sqlite")],
        )
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["objects"] == json.loads(serial.stdout)["objects"]
    assert store_rows(tmp_path / "a.sqlite") == store_rows(tmp_path / "b.sqlite")
