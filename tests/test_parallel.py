"""Campaigns on worker processes and on a real Dask cluster store what a serial one stores."""

from __future__ import annotations

import json
import os
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from graspilc import campaign, parallel, scheduler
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
    assert result.exit_code == 2 and "--workers: expected 1 to 256, found 0" in result.stderr
    assert not (tmp_path / "n.sqlite").exists()  # a refusal writes nothing


def test_an_unreachable_scheduler_says_how_to_start_one(monkeypatch, tmp_path):
    monkeypatch.setattr(parallel, "CONNECT_TIMEOUT_S", 0.5)
    path = tmp_path / "s.sqlite"
    result = runner.invoke(app, ["run", "--scheduler", "tcp://127.0.0.1:9", "--store", str(path)])
    assert result.exit_code == 2
    assert "cannot reach a Dask scheduler at 'tcp://127.0.0.1:9'" in result.stderr
    assert "dask worker ADDRESS" in result.stderr
    assert not path.exists()


BLAS_THREADS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def users_environment() -> dict[str, str]:
    """This environment without the one-thread BLAS settings the test session makes: a
    user's shell, where NumPy would start one BLAS thread per core."""
    return {k: v for k, v in os.environ.items() if k not in BLAS_THREADS}


@pytest.mark.slow
def test_a_real_dask_cluster_runs_the_campaign_the_serial_campaign_runs(tmp_path):
    """One worker (in a user's environment), two worker processes and a Dask cluster
    store the same campaign byte for byte."""
    distributed = pytest.importorskip("distributed")
    common = ["--object", "spool,ball", "--runs", "3", "--iterations", "2", "--json"]
    here = [sys.executable, "-m", "graspilc", "run", *common, "--workers", "1"]
    serial = subprocess.run(
        [*here, "--store", str(tmp_path / "a.sqlite")],
        capture_output=True,
        text=True,
        env=users_environment(),
    )
    assert serial.returncode == 0, serial.stderr
    two = runner.invoke(
        app, ["run", *common, "--workers", "2", "--store", str(tmp_path / "c.sqlite")]
    )
    assert two.exit_code == 0, two.output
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
    assert store_rows(tmp_path / "a.sqlite") == store_rows(tmp_path / "c.sqlite")


@pytest.mark.slow
def test_a_lost_cluster_interrupts_the_campaign_and_it_resumes_exactly(tmp_path):
    """The whole cluster dies mid-campaign: the campaign is interrupted (exit 2, the
    --resume line), and resumed on worker processes it ends as an uninterrupted one."""
    distributed = pytest.importorskip("distributed")
    # Many short runs: tasks are still in flight when the first one is stored.
    common = ["--backend", "lti", "--object", "spool", "--runs", "100", "--iterations", "3"]
    lost = tmp_path / "lost.sqlite"
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        command = [sys.executable, "-m", "graspilc", "run", *common]
        process = subprocess.Popen(
            [*command, "--scheduler", cluster.scheduler_address, "--store", str(lost)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        while process.poll() is None and not stored_grasps(lost):
            time.sleep(0.05)
    out, err = process.communicate(timeout=120)
    assert process.returncode == 2, out + err
    assert "went away mid-campaign" in err and "Traceback" not in err
    assert f"`graspilc run --resume 1 --store {lost}`" in " ".join(err.split())
    with Store(lost, create=False) as db:
        assert db.campaign(1).status == "interrupted"
        assert 0 < len(db.done(1)) < 400  # the runs in flight are lost, the stored kept
    resumed = runner.invoke(app, ["run", "--resume", "1", "--workers", "2", "--store", str(lost)])
    assert resumed.exit_code == 0, resumed.output
    whole = tmp_path / "whole.sqlite"
    done = runner.invoke(app, ["run", *common, "--workers", "1", "--store", str(whole)])
    assert done.exit_code == 0, done.output
    assert store_rows(lost) == store_rows(whole)


def stored_grasps(path: Path) -> int:
    """Grasps a running campaign has stored so far (0 before its store exists)."""
    if not path.exists():
        return 0
    try:
        with sqlite3.connect(f"file:{path}?mode=ro", uri=True) as conn:
            return conn.execute("SELECT COUNT(*) FROM iterations").fetchone()[0]
    except sqlite3.OperationalError:  # not created yet
        return 0


DIE_AFTER_ONE_GRASP = """
import os, sys
from graspilc.store.writes import Store
save = Store.save_iterations
def save_then_die(self, *args, **kwargs):
    save(self, *args, **kwargs)
    os._exit(9)  # as SIGKILL would: no cleanup, no stop record, the lock left behind
Store.save_iterations = save_then_die
from graspilc.cli import app
app(sys.argv[1:], prog_name="graspilc")
"""
"""A campaign's process that dies right after storing its first grasp (the workers with it)."""


@pytest.mark.slow
def test_death_after_every_stored_grasp_resumes_to_the_uninterrupted_store(tmp_path):
    """Each process stores one grasp and dies; the chain of resumes on two workers ends
    with the store of one uninterrupted campaign, the convergence stop included."""
    options = ["--backend", "lti", "--object", "spool", "--runs", "2", "--iterations", "4"]
    options += ["--converge-tol", "0.2", "--workers", "2"]
    whole = tmp_path / "whole.sqlite"
    done = runner.invoke(app, ["run", *options, "--store", str(whole)])
    assert done.exit_code == 0, done.output
    chain = tmp_path / "chain.sqlite"
    command = [sys.executable, "-c", DIE_AFTER_ONE_GRASP, "run"]
    deaths = 0
    result = subprocess.run([*command, *options, "--store", str(chain)], capture_output=True)
    while result.returncode == 9:
        deaths += 1
        assert deaths <= 10, "more deaths than grasps: the resume stores nothing new"
        resume = ["--resume", "1", "--workers", "2", "--store", str(chain)]
        result = subprocess.run([*command, *resume], capture_output=True)
    assert result.returncode == 0, result.stderr.decode()
    with sqlite3.connect(whole) as conn:
        (grasps,) = conn.execute("SELECT COUNT(*) FROM iterations").fetchone()
        stops = [why for (why,) in conn.execute("SELECT stop_reason FROM runs")]
    assert any(s and s.startswith("converged") for s in stops), stops  # the stop rule acted
    assert grasps < 2 * 5  # ... and stopped a run early
    assert deaths == grasps  # every grasp was the last act of a process
    assert store_rows(chain) == store_rows(whole)


def test_the_state_a_worker_records_with_each_grasp_holds_that_grasps_norms_alone():
    """A worker records every grasp of a run before the store's process writes any: the
    learning memory written with grasp j must hold the error norms of grasps 0..j only
    (a resume after a kill between two of them reads it)."""
    config = make_config({"backend": "lti", "objects": ["spool"], "runs": 1, "iterations": 3})
    nothing_stored = ({"thumb": None}, {"thumb": False}, {"thumb": ""})
    planned = scheduler.plan_task(config, "spool", nothing_stored, campaign.make_hand)
    assert planned.plan is not None and planned.error is None
    done = scheduler.run_task(config, planned.plan, 0, [None], campaign.make_hand)
    assert done.error is None
    grasps = [args for name, args in done.events.events if name == "grasp"]
    assert len(grasps) == 4
    for j, (records, guards) in enumerate(grasps):
        assert records[0].iteration == j
        norms = guards[0]["norms"]
        assert len(norms) == j + 1
        assert norms[-1] == pytest.approx(float(np.linalg.norm(records[0].error)))


EARLY = """
import multiprocessing.forkserver as fs, os
from graspilc import parallel
parallel.start_workers_early()
started = fs._forkserver._forkserver_pid
with parallel.open_pool(2) as pool:
    worker = pool.executor.submit(os.getenv, "OPENBLAS_NUM_THREADS").result()
# read once a worker has forked from it: before its exec, /proc shows this process's
# environment as it was at start (a race a loaded machine loses)
with open(f"/proc/{started}/environ", "rb") as f:
    env = dict(kv.split(b"=", 1) for kv in f.read().split(b"\\0") if b"=" in kv)
print(started == fs._forkserver._forkserver_pid, env.get(b"OPENBLAS_NUM_THREADS"), worker,
      os.environ.get("OPENBLAS_NUM_THREADS"))
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="a forkserver and /proc")
def test_workers_started_early_are_the_pools_with_one_blas_thread():
    env = {k: v for k, v in os.environ.items() if k not in parallel.ONE_THREAD}
    out = subprocess.run(
        [sys.executable, "-c", EARLY], capture_output=True, text=True, timeout=120, env=env
    )
    assert out.returncode == 0, out.stderr
    # the pool forks from the server started early, which (and so every worker) has one
    # BLAS thread, while this process keeps its own environment
    assert out.stdout.split() == ["True", "b'1'", "1", "None"]
