"""Tests of graspilc.store: exact round trips, resume state, stats, errors, SIGKILL, CLI."""

from __future__ import annotations

import csv
import json
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from graspilc import __version__
from graspilc.cli import app
from graspilc.errors import DataError, StoreError
from graspilc.store import Store
from graspilc.store.file import SCHEMA_VERSION
from graspilc.store.queries import EXPORT_COLUMNS, StoreQueries
from graspilc.store.records import (
    ARRAY_FIELDS,
    DesignRecord,
    Iteration,
    IterationKey,
    ModelRecord,
    decode_array,
    encode_array,
)

DT = 0.0568
N = 40
OBJECTS = ("spool", "ball")
RUNS = 3
ITERATIONS = 4


def make_iteration(key: IterationKey, n: int = N) -> Iteration:
    """Deterministic arrays for a key; a failed iteration at run 1, iteration 2."""
    rng = np.random.default_rng([OBJECTS.index(key.object), key.run, key.iteration])
    arrays = {name: rng.normal(size=n) for name in ARRAY_FIELDS}
    arrays["time_s"] = DT * np.arange(n)
    failed = key.run == 1 and key.iteration == 2
    return Iteration(
        *key,
        **arrays,
        status="failed" if failed else "ok",
        note="fault: FORCE_LIMIT" if failed else "",
    )


def plan() -> list[IterationKey]:
    """Every key of the test campaign, in the order a campaign runs them."""
    return [
        IterationKey(obj, "thumb", run, k)
        for obj in OBJECTS
        for run in range(RUNS)
        for k in range(ITERATIONS)
    ]


def bits(a: np.ndarray) -> np.ndarray:
    """The raw 64-bit patterns, so NaN and -0.0 compare exactly."""
    return np.ascontiguousarray(a, dtype=np.float64).view(np.uint64)


def assert_same_iteration(got: Iteration, want: Iteration) -> None:
    assert got.key == want.key
    assert (got.status, got.note) == (want.status, want.note)
    for name in ARRAY_FIELDS:
        np.testing.assert_array_equal(bits(getattr(got, name)), bits(getattr(want, name)))


@pytest.fixture
def filled(tmp_path: Path) -> tuple[Path, int]:
    """A store with one full campaign (with model, design and a stopped run)."""
    path = tmp_path / "store.sqlite"
    with Store(path) as store:
        cid = store.create_campaign({"objects": list(OBJECTS), "runs": RUNS}, seed=7)
        for key in plan():
            store.save_iteration(cid, make_iteration(key), guard={"last": key.iteration})
        store.stop_run(cid, "ball", "thumb", 2, "converged: improvement 0.8% < 1%")
        store.set_status(cid, "finished")
    return path, cid


# --- encoding --------------------------------------------------------------------------


def test_encode_decode_is_exact_for_special_values() -> None:
    values = np.array([0.0, -0.0, np.nan, np.inf, -np.inf, 5e-324, 1 / 3, -1e308])
    blob = encode_array(values)
    assert len(blob) == 8 * len(values)
    assert blob[:8] == b"\x00" * 8 and blob[8:16] == b"\x00" * 7 + b"\x80"  # little endian
    np.testing.assert_array_equal(bits(decode_array(blob, len(values))), bits(values))
    assert decode_array(blob).flags.writeable


def test_decode_rejects_a_damaged_length() -> None:
    with pytest.raises(StoreError, match=r"expected 24 bytes \(3 samples\), found 16"):
        decode_array(b"\x00" * 16, 3)
    with pytest.raises(StoreError, match="multiple of 8 bytes, found 7"):
        decode_array(b"\x00" * 7)


# --- round trips -----------------------------------------------------------------------


def test_iterations_round_trip_exactly_and_grouped(filled: tuple[Path, int]) -> None:
    path, cid = filled
    with Store(path) as store:
        grouped = store.iterations(cid)
    assert list(grouped) == [("spool", "thumb"), ("ball", "thumb")]
    for (obj, finger), runs in grouped.items():
        assert list(runs) == list(range(RUNS))
        for run, iterations in runs.items():
            assert list(iterations) == list(range(ITERATIONS))
            for k, it in iterations.items():
                assert_same_iteration(it, make_iteration(IterationKey(obj, finger, run, k)))
                assert it.saved.endswith("+00:00")


def test_nan_arrays_and_zero_samples_round_trip(tmp_path: Path) -> None:
    arrays = {name: np.full(3, np.nan) for name in ARRAY_FIELDS}
    with Store(tmp_path / "s.sqlite") as store:
        cid = store.create_campaign({}, seed=None)
        store.save_iteration(
            cid, Iteration("spool", "thumb", 0, 0, **arrays, status="failed", note="fault: SENSOR")
        )
        empty = {name: np.zeros(0) for name in ARRAY_FIELDS}
        store.save_iteration(cid, Iteration("spool", "thumb", 0, 1, **empty))
        got = store.iterations(cid)[("spool", "thumb")][0]
    assert np.isnan(got[0].error).all() and len(got[0].error) == 3
    assert got[1].n_samples == 0 and got[1].error_norm == 0.0


def test_model_and_design_round_trip(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    model = ModelRecord(
        num=np.array([0.7902, 0.6208]),
        den=np.array([1.0, -0.9748, 0.3442]),
        dt=DT,
        theta=np.array([-0.9748, 0.3442, 0.7902, 0.6208]),
        fit={"one_step": 97.5, "simulation": 88.25},
        u=rng.normal(size=50),
        y=rng.normal(size=50),
    )
    tfs = {name: (rng.normal(size=4), rng.normal(size=5)) for name in "QCLT"}
    design = DesignRecord(**tfs, dt=DT, checks={"stable": True, "margin_db": 6.5})
    with Store(tmp_path / "s.sqlite") as store:
        cid = store.create_campaign({}, seed=1)
        assert store.model(cid, "spool", "thumb") is None
        store.save_model(cid, "spool", "thumb", model)
        store.save_design(cid, "spool", "thumb", design)
        with pytest.raises(StoreError, match="already stored"):
            store.save_model(cid, "spool", "thumb", model)
        got_model = store.model(cid, "spool", "thumb")
        got_design = store.design(cid, "spool", "thumb")
        assert store.campaign(cid).objects == ("spool",)
    assert got_model is not None and got_design is not None
    for name in ("num", "den", "theta", "u", "y"):
        np.testing.assert_array_equal(getattr(got_model, name), getattr(model, name))
    assert (got_model.dt, got_model.fit) == (DT, {"one_step": 97.5, "simulation": 88.25})
    for name in "QCLT":
        for got, want in zip(getattr(got_design, name), tfs[name], strict=True):
            np.testing.assert_array_equal(got, want)
    assert got_design.checks == {"stable": True, "margin_db": 6.5}


def test_campaign_row(filled: tuple[Path, int]) -> None:
    path, cid = filled
    with Store(path) as store:
        second = store.create_campaign({"objects": ["dowel"]}, seed=None)
        newest, first = store.campaigns()
    assert (newest.id, first.id) == (second, cid)
    assert first.status == "finished" and first.seed == 7 and first.version == __version__
    assert first.config == {"objects": list(OBJECTS), "runs": RUNS}
    assert first.objects == OBJECTS and first.iterations_done == len(plan())
    assert first.created.endswith("+00:00") and "T" in first.created
    assert newest.objects == () and newest.iterations_done == 0


# --- resume --------------------------------------------------------------------------


def test_done_set_and_run_state(tmp_path: Path) -> None:
    with Store(tmp_path / "s.sqlite") as store:
        cid = store.create_campaign({}, seed=0)
        assert store.run_state(cid, "spool", "thumb", 1) is None
        keys = [IterationKey("spool", "thumb", 1, k) for k in range(4)]
        store.save_iteration(cid, make_iteration(keys[0]), guard={"best": 3.0})
        store.save_iteration(cid, make_iteration(keys[1]), guard={"best": 2.0})
        store.save_iteration(cid, make_iteration(keys[2]))  # failed, guard unchanged
        state = store.run_state(cid, "spool", "thumb", 1)
        assert store.done(cid) == set(keys[:3])
        assert state is not None
        assert (state.last_iteration, state.memory_iteration) == (2, 1)
        assert state.guard == {"best": 2.0} and state.stop_reason is None
        assert state.feedforward is not None and state.error is not None
        np.testing.assert_array_equal(state.feedforward, make_iteration(keys[1]).feedforward)
        np.testing.assert_array_equal(state.error, make_iteration(keys[1]).error)

        store.save_iteration(cid, make_iteration(keys[3]), guard={"best": 1.0})
        store.stop_run(cid, "spool", "thumb", 1, "diverged: norm grew 3 times")
        state = store.run_state(cid, "spool", "thumb", 1)
        assert state is not None
        assert (state.last_iteration, state.memory_iteration) == (3, 3)
        assert state.stop_reason == "diverged: norm grew 3 times"
        [info] = store.runs(cid)
        assert (info.run, info.iterations, info.stop_reason) == (1, 4, state.stop_reason)


def test_duplicate_iteration_is_an_error_and_changes_nothing(filled: tuple[Path, int]) -> None:
    path, cid = filled
    key = IterationKey("spool", "thumb", 0, 1)
    other = Iteration(*key, **{name: np.zeros(N) for name in ARRAY_FIELDS})
    with Store(path) as store:
        with pytest.raises(
            StoreError,
            match="spool/thumb run 0 iteration 1 of campaign 1 is "
            "already stored.*never overwrites.*Store.done",
        ):
            store.save_iteration(cid, other, guard={"last": -1})
        assert_same_iteration(store.iterations(cid)[("spool", "thumb")][0][1], make_iteration(key))
        state = store.run_state(cid, "spool", "thumb", 0)
        assert state is not None and state.guard == {"last": ITERATIONS - 1}


def test_bad_records_are_refused() -> None:
    arrays = {name: np.zeros(3) for name in ARRAY_FIELDS}
    with pytest.raises(DataError, match="one length N, found lengths"):
        Iteration("spool", "thumb", 0, 0, **{**arrays, "force": np.zeros(4)})
    with pytest.raises(DataError, match="1-D array of samples, found shape"):
        Iteration("spool", "thumb", 0, 0, **{**arrays, "error": np.zeros((3, 1))})
    with pytest.raises(DataError, match="failed iteration needs its fault reason"):
        Iteration("spool", "thumb", 0, 0, **arrays, status="failed")
    with pytest.raises(DataError, match="expected status in"):
        Iteration("spool", "thumb", 0, 0, **arrays, status="great")


def test_unknown_campaign_lists_the_stored_ones(filled: tuple[Path, int]) -> None:
    path, cid = filled
    with Store(path) as store, pytest.raises(StoreError, match=r"no campaign 99 .*\[1\]"):
        store.done(99)


# --- stats -----------------------------------------------------------------------------


def test_iteration_stats_equal_numpy_on_the_arrays(filled: tuple[Path, int]) -> None:
    path, cid = filled
    with Store(path) as store:
        stats = store.iteration_stats(cid)
    assert [(s.object, s.iteration) for s in stats] == [
        (obj, k) for obj in OBJECTS for k in range(ITERATIONS)
    ]
    for s in stats:
        its = [make_iteration(IterationKey(s.object, "thumb", r, s.iteration)) for r in range(RUNS)]
        norms = np.array([np.linalg.norm(it.error) for it in its if it.status == "ok"])
        assert (s.runs, s.failed) == (len(norms), RUNS - len(norms))
        assert (s.mean, s.min, s.max, s.std) == (
            np.mean(norms),
            np.min(norms),
            np.max(norms),
            np.std(norms),
        )
    assert [s.failed for s in stats if s.object == "spool"] == [0, 0, 1, 0]


# --- opening: new, newer, foreign, damaged -------------------------------------------


def test_new_path_and_empty_file_create_a_store(tmp_path: Path) -> None:
    (tmp_path / "empty.sqlite").touch()
    for name in ("new.sqlite", "empty.sqlite"):
        with Store(tmp_path / name) as store:
            assert store.campaigns() == []
        with sqlite3.connect(tmp_path / name) as conn:
            assert conn.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION
            assert conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    with pytest.raises(StoreError, match="no store at .*missing.sqlite.*--store PATH"):
        Store(tmp_path / "missing.sqlite", create=False)
    with pytest.raises(StoreError, match="cannot open store .*folder exists"):
        Store(tmp_path / "no" / "such" / "folder.sqlite")


def test_store_of_a_newer_graspilc_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "s.sqlite"
    Store(path).close()
    with sqlite3.connect(path) as conn:
        conn.execute(f"PRAGMA user_version = {SCHEMA_VERSION + 1}")
    with pytest.raises(
        StoreError,
        match=rf"newer graspilc: store schema version {SCHEMA_VERSION + 1}, but graspilc "
        rf"{__version__} reads schema version {SCHEMA_VERSION}; upgrade graspilc",
    ):
        Store(path)


def _foreign_sqlite(path: Path) -> None:
    with sqlite3.connect(path) as conn:
        conn.execute("CREATE TABLE photos (id INTEGER PRIMARY KEY, name TEXT)")
        conn.execute("INSERT INTO photos (name) VALUES ('cat.jpg')")
    conn.close()


def _damaged_store(path: Path) -> None:
    with Store(path) as store:
        store.create_campaign({}, seed=0)
    data = bytearray(path.read_bytes())
    data[100:] = b"\xff" * (len(data) - 100)
    path.write_bytes(bytes(data))


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda p: p.write_text("time,servo,force\n0,1,2\n"), "expected a SQLite database"),
        (lambda p: p.write_bytes(b"SQLite format 3\x00" + b"\x00" * 50), "of 66 bytes"),
        (_foreign_sqlite, r"another application \(application id 0x0\)"),
        (_damaged_store, "damaged SQLite file"),
    ],
    ids=["text", "truncated", "foreign-sqlite", "damaged-store"],
)
def test_foreign_or_damaged_file_is_refused_and_unchanged(
    tmp_path: Path, make: object, message: str
) -> None:
    path = tmp_path / "given.sqlite"
    make(path)  # type: ignore[operator]
    before = (path.read_bytes(), path.stat().st_mtime_ns)
    with pytest.raises(StoreError, match=message):
        Store(path).iteration_stats(1)
    assert (path.read_bytes(), path.stat().st_mtime_ns) == before
    if make is not _damaged_store:  # SQLite may add its -wal/-shm files to a graspilc store
        assert sorted(p.name for p in tmp_path.iterdir()) == ["given.sqlite"]


def test_every_query_of_a_read_only_store_changes_no_byte(
    filled: tuple[Path, int], tmp_path_factory: pytest.TempPathFactory
) -> None:
    """The read side (StoreQueries) answers a store opened read-only and writes nothing."""
    path, cid = filled
    with Store(path) as store:
        study = store.create_study("tolerance", {"samples": 1})
        store.add_study_sample(study, 0, cid, {"gain": 1.0})
    folder, out = path.parent, tmp_path_factory.mktemp("export") / "c.csv"
    before = {p.name: (p.stat().st_mtime_ns, p.read_bytes()) for p in folder.iterdir()}
    calls = {
        "holder": lambda s: s.holder(cid),
        "campaign": lambda s: s.campaign(cid),
        "campaigns": lambda s: s.campaigns(),
        "model": lambda s: s.model(cid, "spool", "thumb"),
        "design": lambda s: s.design(cid, "spool", "thumb"),
        "done": lambda s: s.done(cid),
        "run_state": lambda s: s.run_state(cid, "ball", "thumb", 2),
        "runs": lambda s: s.runs(cid),
        "iterations": lambda s: s.iterations(cid),
        "iteration_stats": lambda s: s.iteration_stats(cid),
        "best_grasp": lambda s: s.best_grasp(cid, "ball", "thumb"),
        "study": lambda s: s.study(study),
        "studies": lambda s: s.studies(),
        "export": lambda s: s.export(cid, out),
    }
    assert set(calls) == {n for n in vars(StoreQueries) if not n.startswith("_")}
    with Store(path, readonly=True) as store:
        answers = {name: call(store) for name, call in calls.items()}
        with pytest.raises(StoreError, match="read-only here"):
            store.set_status(cid, "failed")
    after = {p.name: (p.stat().st_mtime_ns, p.read_bytes()) for p in folder.iterdir()}
    assert after == before
    assert answers["holder"] is None and answers["model"] is None
    assert answers["run_state"].stop_reason == "converged: improvement 0.8% < 1%"
    assert len(answers["done"]) == len(plan()) and answers["campaign"].status == "finished"
    assert [s.campaign_id for s in answers["studies"][0].samples] == [cid]
    assert len(out.read_text().splitlines()) == 1 + len(plan()) * N
    best = answers["best_grasp"]
    ball = [it for r in answers["iterations"][("ball", "thumb")].values() for it in r.values()]
    assert best.error_norm == min(it.error_norm for it in ball if it.status == "ok")


# --- export ----------------------------------------------------------------------------


def test_csv_export_is_long_form_and_exact(filled: tuple[Path, int], tmp_path: Path) -> None:
    path, cid = filled
    with Store(path) as store:
        out = store.export(cid, tmp_path / "out.csv")
    with out.open(newline="") as file:
        rows = list(csv.reader(file))
    assert tuple(rows[0]) == EXPORT_COLUMNS
    assert len(rows) - 1 == len(plan()) * N
    index = {(r[1], int(r[3]), int(r[4]), int(r[5])): r for r in rows[1:]}
    for key in plan():
        want = make_iteration(key)
        for sample in (0, N - 1):
            row = index[(key.object, key.run, key.iteration, sample)]
            assert row[:3] == [str(cid), key.object, "thumb"] and row[-1] == want.status
            got = [float(v) for v in row[6:-1]]
            assert got == [getattr(want, name)[sample] for name in ARRAY_FIELDS]


def test_parquet_without_pyarrow_says_how_to_install(
    filled: tuple[Path, int], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path, cid = filled
    monkeypatch.setitem(sys.modules, "pyarrow", None)
    with Store(path) as store:
        with pytest.raises(
            StoreError, match=r"pip install pyarrow \(or pip install 'graspilc\[parquet\]'\)"
        ):
            store.export(cid, tmp_path / "out.parquet", format="parquet")
        with pytest.raises(StoreError, match="expected 'csv' or 'parquet', found 'xlsx'"):
            store.export(cid, tmp_path / "out.xlsx", format="xlsx")


def test_parquet_export_has_the_csv_columns(filled: tuple[Path, int], tmp_path: Path) -> None:
    pq = pytest.importorskip("pyarrow.parquet")
    path, cid = filled
    with Store(path) as store:
        table = pq.read_table(store.export(cid, tmp_path / "out.parquet", format="parquet"))
    assert tuple(table.column_names) == EXPORT_COLUMNS
    assert table.num_rows == len(plan()) * N


# --- SIGKILL -------------------------------------------------------------------------

CHILD = """
import sys
sys.path.insert(0, sys.argv[3])
from test_store import make_iteration, plan, KILL_N
from graspilc.store import Store

with Store(sys.argv[1]) as store:
    cid = int(sys.argv[2])
    done = store.done(cid)
    for key in plan():
        if key not in done:
            iteration = make_iteration(key, KILL_N)
            print("saving", flush=True)
            store.save_iteration(cid, iteration, guard={"last": key.iteration})
            print("saved", flush=True)
"""

KILL_N = 20_000  # samples per array: each saved iteration is about 1 MB, a few ms to write


def _check_store_after_kill(path: Path, cid: int) -> set[IterationKey]:
    """The store opens cleanly, the done set is a prefix of the plan, rows are complete."""
    with sqlite3.connect(path) as conn:
        assert conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    conn.close()
    with Store(path) as store:
        done = store.done(cid)
        assert done == set(plan()[: len(done)])
        for runs in store.iterations(cid).values():
            for iterations in runs.values():
                for it in iterations.values():
                    assert it.n_samples == KILL_N
                    assert_same_iteration(it, make_iteration(it.key, KILL_N))
        if done:
            last = plan()[len(done) - 1]
            state = store.run_state(cid, last.object, last.finger, last.run)
            assert state is not None
            assert state.last_iteration == last.iteration
            assert state.guard == {"last": last.iteration}
    return done


@pytest.mark.slow
def test_sigkill_loses_at_most_the_iteration_in_flight(tmp_path: Path) -> None:
    rng = np.random.default_rng(20240611)
    path = tmp_path / "store.sqlite"
    with Store(path) as store:
        cid = store.create_campaign({"objects": list(OBJECTS)}, seed=0)
    command = [sys.executable, "-c", CHILD, str(path), str(cid), str(Path(__file__).parent)]
    done: set[IterationKey] = set()
    for kill in (True, True, True, False):  # killed at a random moment, then left to finish
        child = subprocess.Popen(command, stdout=subprocess.PIPE, text=True)
        assert child.stdout is not None
        before = len(done)
        if kill:  # let it commit 1 to 3 iterations, then kill it while it saves the next
            commits = int(rng.integers(1, 4))
            lines = [child.stdout.readline().strip() for _ in range(2 * commits + 1)]
            assert lines == ["saving", "saved"] * commits + ["saving"]
            time.sleep(rng.uniform(0.0, 0.002))  # a save takes 2 to 15 ms
            child.send_signal(signal.SIGKILL)
        child.communicate(timeout=120)
        done = _check_store_after_kill(path, cid)
        if kill:
            assert child.returncode == -signal.SIGKILL
            assert len(done) - before in (commits, commits + 1)  # the one in flight: all or none
    assert done == set(plan())
    with Store(path) as store:
        assert store.campaign(cid).iterations_done == len(plan())
        with pytest.raises(StoreError, match="already stored"):
            store.save_iteration(cid, make_iteration(plan()[0], KILL_N))


# --- CLI -------------------------------------------------------------------------------

runner = CliRunner()


def test_cli_list_json_and_table(filled: tuple[Path, int]) -> None:
    path, cid = filled
    result = runner.invoke(app, ["runs", "list", "--store", str(path), "--json"])
    assert result.exit_code == 0, result.output
    [row] = json.loads(result.stdout)
    assert set(row) == {
        "id",
        "status",
        "process",
        "created",
        "objects",
        "iterations_done",
        "grasps_done",
        "grasps_planned",
    }
    assert (row["id"], row["status"], row["objects"], row["iterations_done"]) == (
        cid,
        "finished",
        list(OBJECTS),
        len(plan()),
    )
    # A grasp is one (object, run, iteration), whatever the fingers; no process runs it.
    assert row["grasps_done"] == len({(k.object, k.run, k.iteration) for k in plan()})
    assert row["process"] is None
    table = runner.invoke(app, ["runs", "list", "--store", str(path)])
    assert table.exit_code == 0 and "finished" in table.stdout and "spool, ball" in table.stdout


def test_cli_show_json_and_table(filled: tuple[Path, int]) -> None:
    path, cid = filled
    result = runner.invoke(app, ["runs", "show", str(cid), "--store", str(path), "--json"])
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    assert data["config"] == {"objects": list(OBJECTS), "runs": RUNS} and data["seed"] == 7
    with Store(path) as store:
        stats = store.iteration_stats(cid)
    assert len(data["error_norm"]) == len(stats)
    first = data["error_norm"][0]
    assert first == {
        "object": "spool",
        "finger": "thumb",
        "iteration": 0,
        "runs": RUNS,
        "failed": 0,
        "mean": stats[0].mean,
        "min": stats[0].min,
        "max": stats[0].max,
        "std": stats[0].std,
    }
    stopped = [r for r in data["runs"] if r["stop_reason"]]
    assert stopped == [
        {
            "object": "ball",
            "finger": "thumb",
            "run": 2,
            "iterations": ITERATIONS,
            "stop_reason": "converged: improvement 0.8% < 1%",
        }
    ]
    table = runner.invoke(app, ["runs", "show", str(cid), "--store", str(path)])
    assert table.exit_code == 0 and "converged: improvement 0.8% < 1%" in table.stdout


def test_cli_export_csv(
    filled: tuple[Path, int], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path, cid = filled
    monkeypatch.chdir(tmp_path)
    result = runner.invoke(app, ["runs", "export", str(cid), "--store", str(path)])
    assert result.exit_code == 0, result.output
    with (tmp_path / f"campaign-{cid}.csv").open() as file:
        assert sum(1 for _ in file) == 1 + len(plan()) * N
    out = tmp_path / "x.csv"
    result = runner.invoke(
        app,
        ["runs", "export", str(cid), "--format", "csv", "--out", str(out), "--store", str(path)],
    )
    assert result.exit_code == 0 and out.exists()


def test_cli_errors_exit_2_with_message(
    filled: tuple[Path, int], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path, cid = filled
    monkeypatch.chdir(tmp_path)
    monkeypatch.setitem(sys.modules, "pyarrow", None)
    cases = [
        (["runs", "list"], "no store at graspilc.sqlite"),
        (["runs", "show", "42", "--store", str(path)], "no campaign 42"),
        (
            ["runs", "export", str(cid), "--format", "parquet", "--store", str(path)],
            "pip install pyarrow",
        ),
    ]
    for args, message in cases:
        result = runner.invoke(app, args)
        assert result.exit_code == 2, result.output
        assert message in result.stderr and result.stdout == ""
