"""Stores that cannot be written, are full, damaged or busy: clear errors, data intact."""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from numpy.testing import assert_array_equal
from typer.testing import CliRunner

from graspilc import campaign
from graspilc.cli import app
from graspilc.config import make_config
from graspilc.errors import StoreError
from graspilc.store import Store
from graspilc.store.writes import JOURNAL_SIZE_LIMIT_BYTES

runner = CliRunner()
LTI = ["run", "--backend", "lti", "--object", "spool", "--runs", "2", "--iterations", "2"]


def snapshot(folder: Path) -> dict[str, tuple[int, bytes]]:
    return {p.name: (p.stat().st_mtime_ns, p.read_bytes()) for p in sorted(folder.iterdir())}


def refused(args: list[str], *expected: str) -> str:
    result = runner.invoke(app, args)
    assert result.exit_code == 2, (result.output, result.exception)
    assert "Traceback" not in result.output
    text = " ".join(result.stderr.split())
    for phrase in expected:
        assert phrase in text, text
    return text


def small_store(path: Path) -> None:
    result = runner.invoke(app, [*LTI, "--store", str(path), "--json"])
    assert result.exit_code == 0, result.output


def arrays(path: Path, cid: int = 1) -> dict:
    with Store(path, readonly=True) as db:
        out = {}
        for key, runs in db.iterations(cid).items():
            for run, its in runs.items():
                for j, it in its.items():
                    out[(*key, run, j)] = (it.time_s, it.force, it.servo, it.feedforward, it.error)
    return out


def assert_same(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for key in a:
        for x, y in zip(a[key], b[key], strict=True):
            assert_array_equal(x, y)


@pytest.fixture
def read_only(tmp_path: Path) -> Iterator[tuple[Path, Path]]:
    """(a folder, the same folder read-only): a read-only bind mount (read-only media) as
    root, whom no permission bit stops; a folder without write permission otherwise."""
    folder = tmp_path / "store"
    folder.mkdir()
    if os.geteuid() != 0:
        yield folder, folder  # the test makes it read-only once the store is written
        folder.chmod(0o755)
        return
    view = tmp_path / "view"
    view.mkdir()
    mounted = subprocess.run(["mount", "--bind", str(folder), str(view)], capture_output=True)
    if mounted.returncode != 0:
        pytest.skip(f"cannot bind-mount here ({mounted.stderr.strip()!r})")
    try:
        subprocess.run(["mount", "-o", "remount,ro,bind", str(view)], check=True)
        yield folder, view
    finally:
        subprocess.run(["umount", str(view)], check=False)


def test_a_store_in_a_read_only_folder_reads_and_refuses_writes(read_only, tmp_path):
    folder, view = read_only
    small_store(folder / "graspilc.sqlite")
    if view == folder:
        folder.chmod(0o555)
    with pytest.raises(OSError):
        (view / "probe").write_text("x")  # really read-only
    before = snapshot(view)
    store = ["--store", str(view / "graspilc.sqlite")]
    listed = runner.invoke(app, ["runs", "list", "--json", *store])
    assert listed.exit_code == 0, listed.output
    (row,) = json.loads(listed.stdout)
    assert (row["id"], row["status"], row["grasps_done"], row["grasps_planned"]) == (
        1,
        "finished",
        6,
        6,
    )
    shown = runner.invoke(app, ["runs", "show", "1", "--json", *store])
    assert shown.exit_code == 0, shown.output
    assert len(json.loads(shown.stdout)["error_norm"]) == 3
    out = tmp_path / "out"
    exported = runner.invoke(app, ["runs", "export", "1", "--out", str(out / "c.csv"), *store])
    assert exported.exit_code == 0, exported.output
    assert len((out / "c.csv").read_text().splitlines()) == 1 + 6 * 90
    reported = runner.invoke(app, ["report", "1", "--out", str(out / "report"), *store])
    assert reported.exit_code == 0, reported.output
    text = refused(["run", "--resume", "1", "--iterations", "3", *store], "it is read-only here")
    assert "reading works" in text
    refused(["run", "--backend", "lti", "--object", "spool", *store], "it is read-only here")
    refused(["runs", "delete", "1", "--yes", *store], "it is read-only here")
    assert snapshot(view) == before  # nothing created, nothing changed


def test_a_missing_table_is_a_damaged_store_not_a_traceback(tmp_path):
    path = tmp_path / "s.sqlite"
    small_store(path)
    with sqlite3.connect(path) as conn:
        conn.execute("DROP TABLE iterations")
    for args in (["runs", "show", "1"], ["runs", "list"], ["report", "1"]):
        refused([*args, "--store", str(path)], f"the store {path} is damaged", "no such table")
    refused(["run", "--resume", "1", "--store", str(path)], "is damaged", "restore it")


def test_a_damaged_store_is_refused_without_files_beside_it(tmp_path):
    path = tmp_path / "s.sqlite"
    small_store(path)
    data = bytearray(path.read_bytes())
    data[4096 : 4096 + 64] = b"\xff" * 64  # a page of the schema, header intact
    path.write_bytes(bytes(data))
    before = snapshot(tmp_path)
    refused(["runs", "list", "--store", str(path)], "damaged")
    refused([*LTI, "--store", str(path)], "damaged")
    assert snapshot(tmp_path) == before  # no -wal, no -shm


def test_a_failed_export_leaves_no_partial_file_and_missing_folders_are_made(tmp_path):
    path = tmp_path / "s.sqlite"
    small_store(path)
    out = tmp_path / "new" / "folder" / "c.csv"
    result = runner.invoke(app, ["runs", "export", "1", "--out", str(out), "--store", str(path)])
    assert result.exit_code == 0, result.output
    good = out.read_bytes()
    with sqlite3.connect(path) as conn:  # damage the last iteration's force array
        conn.execute("UPDATE iterations SET force = x'00' WHERE run = 1 AND iteration = 2")
    refused(
        ["runs", "export", "1", "--out", str(out), "--store", str(path)], "stored array is damaged"
    )
    assert out.read_bytes() == good  # the old export is untouched
    assert sorted(p.name for p in out.parent.iterdir()) == ["c.csv"]


def test_the_wal_stays_bounded_during_a_long_campaign(tmp_path):
    path = tmp_path / "s.sqlite"
    wal = tmp_path / "s.sqlite-wal"
    sizes: list[int] = []

    def measure(*_: object) -> None:
        sizes.append(wal.stat().st_size if wal.exists() else 0)

    cfg = make_config(
        {"backend": "lti", "objects": ["spool"], "runs": 10, "iterations": 29, "samples": 200}
    )
    with Store(path) as db:
        cid = campaign.start(cfg, db, measure)
        store_bytes = path.stat().st_size
        assert len(sizes) == len(db.done(cid)) > 250  # one size after each stored grasp
    assert store_bytes > 2_000_000
    assert max(sizes) < 0.6e6 < JOURNAL_SIZE_LIMIT_BYTES  # ~100 pages of 4 KiB
    assert not wal.exists()  # closed cleanly: checkpointed and removed


@pytest.fixture
def small_disk() -> Iterator[Path]:
    """A 384 KiB tmpfs: a real file system that fills up."""
    mount = Path(tempfile.mkdtemp(prefix="graspilc-full-"))
    done = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=384k", "tmpfs", str(mount)], capture_output=True
    )
    if done.returncode != 0:
        mount.rmdir()
        pytest.skip(f"cannot mount a small tmpfs here ({done.stderr.strip()!r}); needs root")
    try:
        yield mount
    finally:
        subprocess.run(["umount", str(mount)], check=False)
        mount.rmdir()


def test_a_full_disk_interrupts_the_campaign_and_it_resumes_exactly(tmp_path, small_disk):
    args = ["run", "--backend", "lti", "--object", "spool", "--runs", "4", "--iterations", "20"]
    whole = tmp_path / "whole.sqlite"
    assert runner.invoke(app, [*args, "--store", str(whole), "--json"]).exit_code == 0
    full = small_disk / "s.sqlite"
    text = refused(
        [*args, "--store", str(full), "--json"], "the disk is full", "--resume 1 --store"
    )
    assert "every grasp stored before is intact" in text
    with Store(full, readonly=True) as db:
        stored = len(db.done(1))
        assert db.campaign(1).status in ("running", "interrupted")
    assert 0 < stored < 4 * 21
    subprocess.run(["mount", "-o", "remount,size=16m", str(small_disk)], check=True)
    result = runner.invoke(app, ["run", "--resume", "1", "--store", str(full), "--json"])
    assert result.exit_code == 0, result.output
    assert_same(arrays(whole), arrays(full))


INTERRUPTIBLE = (
    "import signal, sys\n"
    "signal.signal(signal.SIGINT, signal.default_int_handler)\n"
    "from graspilc.cli import app\n"
    "app(sys.argv[1:], prog_name='graspilc')\n"
)
"""``graspilc`` whose Ctrl+C works wherever the tests run: a job a shell starts in the
background (``cmd &``) inherits SIGINT ignored, and Python then leaves it ignored (as it
should for a user's background campaign; a test that sends SIGINT needs it handled)."""


def long_campaign(path: Path, stderr: int) -> subprocess.Popen:
    """An lti campaign (10 runs x 41 grasps) into ``path`` in its own process, to interrupt."""
    args = ["--backend", "lti", "--object", "spool", "--runs", "10", "--iterations", "40"]
    return subprocess.Popen(
        [sys.executable, "-c", INTERRUPTIBLE, "run", *args, "--store", str(path)],
        stdout=subprocess.DEVNULL,
        stderr=stderr,
        text=True,
    )


def wait_for_grasps(child: subprocess.Popen, path: Path, n: int) -> None:
    """Wait until campaign 1 in ``path`` has stored ``n`` grasps, the campaign still running."""
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        try:
            with Store(path, readonly=True) as db:
                if len(db.done(1)) >= n:
                    return
        except StoreError:
            pass  # not created yet
        assert child.poll() is None, "the campaign ended before it could be checked"
        time.sleep(0.05)
    raise AssertionError(f"fewer than {n} grasps stored in {path} within 120 s")


def test_one_process_runs_a_campaign_and_a_killed_one_reads_as_killed(tmp_path):
    path = tmp_path / "s.sqlite"
    child = long_campaign(path, stderr=subprocess.DEVNULL)
    try:
        wait_for_grasps(child, path, 3)
        listed = json.loads(
            runner.invoke(app, ["runs", "list", "--store", str(path), "--json"]).stdout
        )
        assert listed[0]["process"].startswith(f"pid {child.pid} on ")
        before = len(Store(path, readonly=True).done(1))
        refused(
            ["run", "--resume", "1", "--store", str(path)],
            "campaign 1 is running in another process (pid",
        )
        refused(["runs", "delete", "1", "--yes", "--store", str(path)], "is running (pid")
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=10)
    finally:
        if child.poll() is None:
            child.kill()
    with Store(path, readonly=True) as db:
        assert db.campaign(1).status == "running" and db.holder(1) is None
        assert len(db.done(1)) >= before
    table = runner.invoke(app, ["runs", "list", "--store", str(path)], terminal_width=200)
    assert "killed while running" in " ".join(table.stdout.split())
    result = runner.invoke(app, ["run", "--resume", "1", "--store", str(path), "--json"])
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.sqlite"]  # no lock file left


def test_runs_delete_removes_one_campaign_and_nothing_else(tmp_path):
    path = tmp_path / "s.sqlite"
    small_store(path)
    small_store(path)
    before = arrays(path, 2)
    refused(["runs", "delete", "3", "--yes", "--store", str(path)], "no campaign 3")
    result = runner.invoke(app, ["runs", "delete", "1", "--store", str(path)], input="n\n")
    assert result.exit_code != 0  # not confirmed
    result = runner.invoke(app, ["runs", "delete", "1", "--store", str(path)], input="y\n")
    assert result.exit_code == 0, result.output
    with Store(path, readonly=True) as db:
        assert [c.id for c in db.campaigns()] == [2]
        assert db.model(1, "spool", "thumb") is None and db.runs(2)
    assert_same(before, arrays(path, 2))
    with Store(path) as db, db.hold(2):
        refused(["runs", "delete", "2", "--yes", "--store", str(path)], "campaign 2 is running")


def test_ctrl_c_names_the_campaign_to_resume(tmp_path):
    path = tmp_path / "s.sqlite"
    child = long_campaign(path, stderr=subprocess.PIPE)
    wait_for_grasps(child, path, 2)
    child.send_signal(signal.SIGINT)
    _, err = child.communicate(timeout=60)
    assert child.returncode == 130, err
    assert f"continue with `graspilc run --resume 1 --store {path}`" in " ".join(err.split())
    with Store(path, readonly=True) as db:
        assert db.campaign(1).status == "interrupted" and db.holder(1) is None


DROPPED_INTERRUPT = """
import os, signal, sys, time
signal.signal(signal.SIGINT, signal.default_int_handler)  # as INTERRUPTIBLE
from graspilc import progress
grasp = progress.Tally.grasp
class Finalizer:
    def __del__(self):  # Python drops an exception raised here ("Exception ignored in")
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.2)
def grasp_then_interrupt_inside_a_finalizer(self, *args):
    grasp(self, *args)
    if self.done == 2:
        Finalizer()
progress.Tally.grasp = grasp_then_interrupt_inside_a_finalizer
from graspilc.cli import app
app(sys.argv[1:], prog_name="graspilc")
"""
"""A campaign whose Ctrl+C arrives while Python runs a finalizer (as one of the worker
pool's pipes may be), where the KeyboardInterrupt it raises is dropped."""


def test_a_ctrl_c_python_drops_in_a_finalizer_still_stops_the_campaign(tmp_path):
    path = tmp_path / "s.sqlite"
    args = ["--backend", "lti", "--object", "spool", "--runs", "2", "--iterations", "10"]
    done = subprocess.run(
        [
            sys.executable,
            "-c",
            DROPPED_INTERRUPT,
            "run",
            *args,
            "--workers",
            "1",
            "--store",
            str(path),
        ],  # fmt: skip
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert "Exception ignored" in done.stderr  # the interrupt was dropped where it was raised
    assert done.returncode == 130, done.stderr
    hint = f"continue with `graspilc run --resume 1 --store {path}`"
    assert hint in " ".join(done.stderr.split())
    with Store(path, readonly=True) as db:
        assert db.campaign(1).status == "interrupted" and len(db.done(1)) == 3
