"""Hostile files and inputs: the runner that re-measures issue 22's counts.

Each case runs one command of the real command line (in-process, on a real SQLite store,
real files, links, FIFOs and devices) in a fresh folder and is judged on what a hostile
input must never cause: a traceback, a hang (every case runs under a 20 s alarm; a FIFO
opened for reading blocks forever without O_NONBLOCK), a file written or changed by a
refused command, a write through a link or over a device. A refusal must exit 2 with a
message naming the input. The categories are the issue's: ``write`` (links, devices,
FIFOs where a file is written), ``read`` (FIFOs, devices, oversized or deeply nested
files, altered stores), ``bound`` (counts and numbers a user types), ``nowrite`` (a
refused command leaves every file as it was), ``signal`` (Ctrl+C, a closed stdin,
escape sequences in stored strings).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import socket
import sqlite3
import stat
import subprocess
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from typer.testing import CliRunner

from graspilc.atomicfile import written_atomically, written_together
from graspilc.cli import app
from graspilc.errors import DataError, HandError, StoreError
from graspilc.hands.calibration import (
    Calibration,
    fit_curve,
    load_calibration,
)
from graspilc.readfile import MAX_DEPTH, read_json, read_text
from graspilc.store import Store
from graspilc.store.file import CampaignLock

runner = CliRunner()
BIG = str(2**63)  # one above the largest 64-bit integer
VICTIM = b"the user's file: keep me\n"


class HangError(Exception):
    """A case ran past its alarm: it would have hung."""


@pytest.fixture
def alarm() -> Iterator[None]:
    """Fail a case that blocks (a FIFO, a network wait) instead of hanging the suite."""

    def ring(*_: object) -> None:
        raise HangError("the command blocked for 20 s")

    old = signal.signal(signal.SIGALRM, ring)
    signal.alarm(20)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


@pytest.fixture(scope="module")
def base_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small real campaign (lti, one run, iterations 0..1), copied into every case."""
    path = tmp_path_factory.mktemp("base") / "s.sqlite"
    args = ["run", "--backend", "lti", "--object", "spool", "--runs", "1", "--iterations", "1"]
    result = runner.invoke(app, [*args, "--store", str(path), "--json"])
    assert result.exit_code == 0, result.output
    return path


def snapshot(folder: Path) -> dict[str, tuple[str, bytes]]:
    """Every entry below ``folder``: its kind and, for regular files, its bytes."""
    out = {}
    for p in sorted(folder.rglob("*")):
        mode = p.lstat().st_mode
        kind = stat.S_IFMT(mode)
        body = p.read_bytes() if stat.S_ISREG(mode) else os.readlink(p).encode() if (
            stat.S_ISLNK(mode)) else b""  # fmt: skip
        out[str(p.relative_to(folder))] = (oct(kind), body)
    return out


def victim(folder: Path) -> Path:
    path = folder / "victim.txt"
    path.write_bytes(VICTIM)
    return path


def link(folder: Path, name: str) -> Path:
    """A symbolic link ``name`` to a victim file outside what the command was asked to write."""
    target = victim(folder)
    (folder / name).parent.mkdir(parents=True, exist_ok=True)
    os.symlink(target, folder / name)
    return folder / name


def fifo(path: Path) -> Path:
    os.mkfifo(path)
    return path


def nested(depth: int) -> str:
    return "[" * depth + "]" * depth


@dataclass(frozen=True)
class Case:
    """One hostile command: its set-up (in a fresh folder ``d`` holding ``s.sqlite``)."""

    category: str
    name: str
    args: Callable[[Path], list[str]]
    code: int = 2
    says: tuple[str, ...] = ()
    writes: bool = False  # the command may write (it is not refused)
    stdin: str | None = None
    extra: dict[str, str] = field(default_factory=dict)


def store_args(d: Path) -> list[str]:
    return ["--store", str(d / "s.sqlite")]


def sql(d: Path, statement: str, *params: object) -> None:
    with sqlite3.connect(d / "s.sqlite") as conn:
        conn.execute(statement, params)
    conn.close()


def export_to(target: Callable[[Path], Path], *more: str) -> Callable[[Path], list[str]]:
    return lambda d: ["runs", "export", "1", "--out", str(target(d)), *more, *store_args(d)]


def device(d: Path) -> Path:
    """A character device twin of /dev/null inside the case folder (needs root)."""
    path = d / "null"
    try:
        os.mknod(path, 0o666 | stat.S_IFCHR, os.makedev(1, 3))
    except PermissionError:
        pytest.skip("making a device needs root")
    return path


def report_folder_with(name: str) -> Callable[[Path], list[str]]:
    def args(d: Path) -> list[str]:
        (d / "r").mkdir()
        link(d, f"r/{name}")
        return ["report", "1", "--out", str(d / "r"), *store_args(d)]

    return args


def rollback_journal(d: Path) -> None:
    """Turn the case's store into a rollback-journal (non-WAL) store, as an older tool wrote."""
    conn = sqlite3.connect(d / "s.sqlite")
    conn.execute("PRAGMA journal_mode = DELETE")
    conn.close()


def resume_refused(d: Path) -> list[str]:
    rollback_journal(d)
    return ["run", "--resume", "1", "--iterations", "0", *store_args(d)]


def compare_rollback(d: Path) -> list[str]:
    rollback_journal(d)
    return ["compare", "1", "1", "--json", *store_args(d)]


def altered(statement: str, *params: object, then: list[str]) -> Callable[[Path], list[str]]:
    def args(d: Path) -> list[str]:
        sql(d, statement, *params)
        return [*then, *store_args(d)]

    return args


def file_with(name: str, text: str, *before: str, after: tuple[str, ...] = ()) -> Callable[
    [Path], list[str]
]:  # fmt: skip
    def args(d: Path) -> list[str]:
        (d / name).write_text(text)
        return [*before, str(d / name), *after]

    return args


def fifo_as(*before: str, after: tuple[str, ...] = ()) -> Callable[[Path], list[str]]:
    return lambda d: [*before, str(fifo(d / "pipe")), *after]


def lock_is_fifo(d: Path) -> list[str]:
    fifo(d / "s.sqlite.campaign-1.lock")
    return ["runs", "list", *store_args(d)]


def grid_study(d: Path) -> list[str]:
    values = ", ".join(str(0.1 * k) for k in range(1, 101))
    keys = ["gain", "ptype_gain", "step_weight", "input_weight", "converge_tol"]
    body = "\n".join(f"{k} = [{values}]" for k in keys)
    (d / "grid.toml").write_text(
        f'name = "g"\n[campaign]\nobjects = ["spool"]\n[learning]\n{body}\n'
    )
    return ["study", str(d / "grid.toml"), *store_args(d)]


def big_file(d: Path) -> list[str]:
    path = d / "big.toml"
    with path.open("wb") as f:
        f.truncate(64 << 20)  # sparse: 64 MiB of zeros in no disk space
    return ["run", "--config", str(path), *store_args(d)]


SERIAL = ["run", "--backend", "serial", "--object", "spool"]
LISTENING: list[socket.socket] = []  # servers kept open while their case runs


def silent_server(d: Path) -> list[str]:
    """A server that accepts and never answers (as an HTTP server waits for a request)."""
    server = socket.create_server(("127.0.0.1", 0))
    LISTENING.append(server)
    return ["run", "--backend", "lti", "--scheduler", f"tcp://127.0.0.1:{server.getsockname()[1]}"]


def closed_port(d: Path) -> list[str]:
    with socket.create_server(("127.0.0.1", 0)) as server:
        port = server.getsockname()[1]
    return ["study", "x.toml", "--scheduler", f"tcp://127.0.0.1:{port}"]


CASES = [
    # --- write: never through a link, never over a device or a FIFO ---
    Case("write", "export onto a link", export_to(lambda d: link(d, "out.csv")),
         says=("symbolic link",)),
    Case("write", "export onto a FIFO", export_to(lambda d: fifo(d / "out.csv")), says=("FIFO",)),
    Case("write", "library export onto a link",
         lambda d: ["library", "export", str(link(d, "lib.json")), *store_args(d)],
         says=("symbolic link",)),
    Case("write", "library export onto a device",
         lambda d: ["library", "export", str(device(d)), *store_args(d)],
         says=("character device",)),
    Case("write", "library export over a file", lambda d: ["library", "export",
         str(victim(d)), *store_args(d)], says=("exists",)),
    Case("read", "--warm-store is a FIFO", lambda d: ["run", "--backend", "lti", "--warm-start",
         "1", "--warm-store", str(fifo(d / "w.sqlite")), *store_args(d)], says=("no store file",)),
    Case("read", "--warm-store is /dev/zero", lambda d: ["run", "--backend", "lti",
         "--warm-start", "1", "--warm-store", "/dev/zero", *store_args(d)],
         says=("no store file",)),
    Case("read", "--warm-store is not a store", lambda d: ["run", "--backend", "lti",
         "--warm-start", "1", "--warm-store", str(victim(d)), *store_args(d)],
         says=("not a graspilc store",)),
    Case("read", "stored warm-start entries altered", altered(
        "UPDATE campaigns SET config = json_set(config, '$.warm_start', "
        "json('{\"entries\": [{\"object\": 1}]}'))",
        then=["run", "--resume", "1"]), says=("warm_start",)),
    Case("bound", "library show 2^63", lambda d: ["library", "show", BIG, *store_args(d)],
         says=("ENTRY",)),
    Case("bound", "library show -1", lambda d: ["library", "show", "--", "-1", *store_args(d)],
         says=("ENTRY: expected 0 to 100000, found -1",)),
    Case("bound", "--warm-start not an ID", lambda d: ["run", "--backend", "lti",
         "--warm-start", "1e9", *store_args(d)], says=("--warm-start takes a campaign ID",)),
    Case("write", "export onto a device", export_to(device), says=("character device",)),
    Case("write", "mat export onto a link",
         export_to(lambda d: link(d, "o.mat"), "--format", "mat"), says=("symbolic link",)),
    Case("write", "a link at the old temporary name is never used",
         export_to(lambda d: (link(d, ".out.partial.csv"), d / "out.csv")[1]), code=0,
         writes=True),
    Case("write", "report over a linked index.html", report_folder_with("index.html"),
         says=("symbolic link", "index.html")),
    Case("write", "report over a linked figure", report_folder_with("error_norm_spool_thumb.png"),
         says=("symbolic link",)),
    Case("write", "compare over a linked index.html",
         lambda d: (link(d, "c/index.html"), ["compare", "1", "1", "--out", str(d / "c"),
                                               *store_args(d)])[1], says=("symbolic link",)),
    Case("write", "an export name of 250 characters",
         export_to(lambda d: d / ("x" * 246 + ".csv")), code=0, writes=True),
    Case("write", "view frames below a file",
         lambda d: (victim(d), ["view", "--frames", "2", "--out", str(d / "victim.txt" / "f")])[1],
         says=("victim.txt to be a folder",)),
    # --- read: regular files only, bounded, shallow; altered stores refused ---
    Case("read", "--config is a FIFO", fifo_as("run", "--config"), says=("FIFO",)),
    Case("read", "--config is /dev/zero", lambda d: ["run", "--config", "/dev/zero"],
         says=("character device",)),
    Case("read", "--config of 64 MiB", big_file, says=("at most",)),
    Case("read", "--config nested deeply", file_with("c.toml", f"a = {nested(5000)}\n", "run",
                                                     "--config"), says=("nested",)),
    Case("read", "--config nested 40 deep", file_with("c.toml", f"a = {nested(40)}\n", "run",
                                                      "--config"), says=("nested",)),
    Case("read", "--config not UTF-8", lambda d: ((d / "c.toml").write_bytes(b"a = '\xff'\n"),
                                                  ["run", "--config", str(d / "c.toml")])[1],
         says=("UTF-8",)),
    Case("read", "identify log is a FIFO", fifo_as("identify"), says=("FIFO",)),
    Case("read", "identify log sampled every 1e306 s",
         file_with("l.csv", "time_s,servo_deg,force_n\n0,1,0\n1e306,2,1\n2e306,3,2\n", "identify"),
         says=("sample period",)),
    Case("read", "identify log sampled every 1e-300 s",
         file_with("l.csv", "time_s,servo_deg,force_n\n0,1,0\n1e-300,2,1\n2e-300,3,2\n",
                   "identify"), says=("sample period",)),
    Case("read", "identify log is /dev/zero", lambda d: ["identify", "/dev/zero"],
         says=("character device",)),
    Case("read", "study spec is a FIFO", fifo_as("study"), says=("FIFO",)),
    Case("read", "study spec nested deeply", file_with("s.toml", f"a = {nested(5000)}\n", "study"),
         says=("nested",)),
    Case("read", "the store is a FIFO", lambda d: ["runs", "list", "--store",
                                                   str(fifo(d / "p.sqlite"))], says=("FIFO",)),
    Case("read", "the lock file is a FIFO", lock_is_fifo, code=0),
    Case("read", "stored configuration is not JSON",
         altered("UPDATE campaigns SET config = '{'", then=["runs", "list"]), says=("damaged",)),
    Case("read", "stored configuration nested deeply",
         altered("UPDATE campaigns SET config = ?", nested(100000), then=["runs", "show", "1"]),
         says=("nested",)),
    Case("read", "stored configuration a list",
         altered("UPDATE campaigns SET config = '[1]'", then=["runs", "show", "1"]),
         says=("damaged",)),
    Case("read", "stored iteration 1e9: mat export",
         altered("UPDATE iterations SET iteration = 1000000000 WHERE iteration = 1",
                 then=["runs", "export", "1", "--format", "mat"]), says=("damaged", "1000000000")),
    Case("read", "stored iteration 1e9: report",
         altered("UPDATE iterations SET iteration = 1000000000 WHERE iteration = 1",
                 then=["report", "1"]), says=("damaged",)),
    Case("read", "stored fit not JSON",
         altered("UPDATE models SET fit = 'x'", then=["runs", "export", "1", "--what", "models"]),
         says=("damaged",)),
    # --- bound: every count and number a user can type ---
    *[Case("bound", f"{' '.join(a[:2])} ID 2^63", lambda d, a=a: [*a, *store_args(d)],
           says=(BIG,)) for a in (
        ["runs", "show", BIG], ["runs", "export", BIG], ["runs", "delete", BIG, "--yes"],
        ["report", BIG], ["floor", BIG], ["run", "--resume", BIG],
        ["view", "--film", "f.gif", "--campaign", BIG])],
    Case("bound", "compare ID 2^63", lambda d: ["compare", "1", f"{d / 's.sqlite'}:{BIG}"],
         says=(BIG,)),
    Case("bound", "Unicode digits as an ID", lambda d: ["runs", "show", "١", *store_args(d)],
         says=("ASCII",)),
    Case("bound", "Unicode digits in --poles", lambda d: ["design", "--poles=-٣,-3"],
         says=("--poles",)),
    Case("bound", "design --iterations -1", lambda d: ["design", "--iterations", "-1"],
         says=("--iterations",)),
    Case("bound", "design --iterations 10^6", lambda d: ["design", "--iterations", "1000000"],
         says=("--iterations",)),
    Case("bound", "design --dt 1e300", lambda d: ["design", "--dt", "1e300"], says=("--dt",)),
    Case("bound", "design 200 poles", lambda d: ["design", "--poles=" + ",".join(["-3"] * 200)],
         says=("--poles", "200")),
    Case("bound", "design --poles -1e308", lambda d: ["design", "--poles=-1e308"],
         says=("--poles",)),
    Case("bound", "design --noise-n nan", lambda d: ["design", "--noise-n", "nan"],
         says=("--noise-n",)),
    Case("bound", "design --noise-n -1", lambda d: ["design", "--noise-n", "-1"],
         says=("--noise-n",)),
    Case("bound", "design --reference-n -5", lambda d: ["design", "--reference-n", "-5"],
         says=("--reference-n",)),
    Case("bound", "design --rise-s nan", lambda d: ["design", "--rise-s", "nan"],
         says=("--rise-s",)),
    Case("bound", "simulate --noise-n 1e308", lambda d: ["simulate", "--noise-n", "1e308"],
         says=("--noise-n",)),
    Case("bound", "simulate --servo-resolution -1",
         lambda d: ["simulate", "--servo-resolution", "-1"], says=("--servo-resolution",)),
    Case("bound", "simulate --step-weight nan", lambda d: ["simulate", "--step-weight", "nan"],
         says=("--step-weight",)),
    Case("bound", "floor --grasps 10^9", lambda d: ["floor", "1", "--grasps", "1000000000",
                                                    *store_args(d)], says=("--grasps",)),
    Case("bound", "hand calibrate --samples 10^9",
         lambda d: ["hand", "calibrate", "--port", "/dev/null", "--samples", "1000000000"],
         says=("--samples",)),
    Case("bound", "run --workers 10^6", lambda d: ["run", "--workers", "1000000",
                                                   *store_args(d)], says=("--workers",)),
    Case("bound", "study --samples 10^9", lambda d: ["study", "x.toml", "--samples",
                                                     "1000000000"], says=("--samples",)),
    Case("bound", "a study grid of 10^10 points", grid_study, says=("10000000000",)),
    Case("bound", "emulate --fsr-ohm 0", lambda d: ["emulate", "--fsr-ohm", "0"],
         says=("--fsr-ohm",)),
    Case("bound", "emulate --fsr-ohm nan", lambda d: ["emulate", "--fsr-ohm", "nan"],
         says=("--fsr-ohm",)),
    Case("bound", "emulate bench --fingers pinky",
         lambda d: ["emulate", "--backend", "bench", "--fingers", "pinky"], says=("--fingers",)),
    Case("bound", "emulate --object nosuch", lambda d: ["emulate", "--object", "nosuch"],
         says=("--object", "nosuch")),
    Case("bound", "emulate bench-only --weights on mujoco",
         lambda d: ["emulate", "--backend", "mujoco", "--weights", "1,2"],
         says=("--weights", "--backend bench")),
    Case("bound", "emulate bench --weights nan",
         lambda d: ["emulate", "--backend", "bench", "--weights", "nan,1"], says=("--weights",)),
    Case("bound", "emulate bench --weights below 0",
         lambda d: ["emulate", "--backend", "bench", "--weights", "1,-2"], says=("--weights",)),
    Case("bound", "identify --backend mujoco --seed -1",
         lambda d: ["identify", "--backend", "mujoco", "--seed", "-1"], says=("--seed",)),
    Case("bound", "identify --forgetting 1e-300",
         lambda d: ["identify", "x.csv", "--forgetting", "1e-300"], says=("--forgetting",)),
    Case("bound", "run --object ''", lambda d: ["run", "--object", "", *store_args(d)],
         says=("--object",)),
    Case("bound", "run --object ,,,", lambda d: ["run", "--object", ",,,", *store_args(d)],
         says=("--object",)),
    Case("bound", "run --fingers ''", lambda d: ["run", "--fingers", "", *store_args(d)],
         says=("--fingers",)),
    # --- nowrite: a refused command leaves every file as it was ---
    Case("nowrite", "serial run on a port that does not exist",
         lambda d: [*SERIAL, "--port", str(d / "ttyNONE"), "--store", str(d / "new.sqlite")],
         says=("ttyNONE",)),
    Case("nowrite", "serial run on a regular file as port",
         lambda d: (victim(d), [*SERIAL, "--port", str(d / "victim.txt"), "--store",
                                str(d / "new.sqlite")])[1], says=("serial device",)),
    Case("nowrite", "serial run on a device that is no serial port",
         lambda d: [*SERIAL, "--port", "/dev/null", "--store", str(d / "new.sqlite")],
         says=("/dev/null", "not one")),
    Case("nowrite", "floor on a missing store",
         lambda d: ["floor", "1", "--store", str(d / "missing.sqlite")], says=("no store",)),
    Case("nowrite", "compare reads a rollback-journal store", compare_rollback, code=0),
    Case("nowrite", "a refused resume of a rollback-journal store", resume_refused,
         says=("iterations",)),
    # --- network: a wrong --scheduler fails within seconds ---
    Case("network", "--scheduler is a server that never answers", silent_server,
         says=("sent no Dask handshake",)),
    Case("network", "--scheduler is a closed port", closed_port, says=("cannot reach",)),
    Case("nowrite", "runs delete with stdin at its end",
         lambda d: ["runs", "delete", "1", *store_args(d)], stdin="", says=("not deleted",)),
]  # fmt: skip


@pytest.mark.parametrize("case", CASES, ids=[f"{c.category}: {c.name}" for c in CASES])
def test_a_hostile_input_is_refused_cleanly(
    case: Case, base_store: Path, tmp_path: Path, alarm: None
) -> None:
    shutil.copy(base_store, tmp_path / "s.sqlite")
    args = case.args(tmp_path)
    before = snapshot(tmp_path)
    result = runner.invoke(app, args, input=case.stdin)
    exc = result.exception
    assert exc is None or isinstance(exc, SystemExit), f"traceback: {exc!r}"  # no traceback
    assert result.exit_code == case.code, result.output
    for phrase in case.says:
        assert phrase in " ".join(result.output.split()), result.output
    if case.code == 2:
        assert case.stdin is not None or result.stdout == "", result.stdout  # (a prompt may)
        assert "error:" in result.output or "Error" in result.output
    after = snapshot(tmp_path)
    if not case.writes:
        assert after == before  # nothing written, nothing changed, not even the journal mode
    else:
        assert {k: v for k, v in after.items() if k in before} == before  # no file changed
    if (tmp_path / "victim.txt").exists():
        assert (tmp_path / "victim.txt").read_bytes() == VICTIM


# --- signals: Ctrl+C anywhere is clean: a message, exit 130, no partial output -------------


def rows_then_ctrl_c(original: Callable[..., Iterator[list]]) -> Callable[..., Iterator[list]]:
    def rows(self: object, cid: int) -> Iterator[list]:
        for k, row in enumerate(original(self, cid)):
            if k == 50:  # midway through the CSV
                raise KeyboardInterrupt
            yield row

    return rows


def ctrl_c_after(calls: int, original: Callable[..., object]) -> Callable[..., object]:
    count = [0]

    def hooked(*a: object, **k: object) -> object:
        count[0] += 1
        if count[0] > calls:
            raise KeyboardInterrupt
        return original(*a, **k)

    return hooked


@pytest.mark.parametrize(
    ("owner", "name", "hook", "args"),
    [
        ("graspilc.store.queries:StoreQueries", "_export_rows", rows_then_ctrl_c,
         ["runs", "export", "1", "--out", "{d}/out.csv"]),
        ("graspilc.store.queries:StoreQueries", "_export_rows", rows_then_ctrl_c,
         ["runs", "export", "1", "--format", "parquet", "--out", "{d}/out.parquet"]),
        ("graspilc.report.plotting", "write_sidecar", lambda f: ctrl_c_after(1, f),
         ["report", "1", "--out", "{d}/r"]),
        ("graspilc.report.plotting", "write_sidecar", lambda f: ctrl_c_after(1, f),
         ["compare", "1", "1", "--out", "{d}/c"]),
        ("graspilc.store.queries:StoreQueries", "campaigns", lambda f: ctrl_c_after(0, f),
         ["runs", "list"]),
        ("graspilc.store.queries:StoreQueries", "campaign", lambda f: ctrl_c_after(0, f),
         ["runs", "show", "1"]),
    ],
)  # fmt: skip
def test_ctrl_c_exits_130_with_a_message_and_no_partial_output(
    owner: str, name: str, hook: Callable[..., object], args: list[str], base_store: Path,
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
) -> None:  # fmt: skip
    import importlib

    module, _, cls = owner.partition(":")
    target = getattr(importlib.import_module(module), cls) if cls else importlib.import_module(
        module)  # fmt: skip
    monkeypatch.setattr(target, name, hook(getattr(target, name)))
    shutil.copy(base_store, tmp_path / "s.sqlite")
    before = snapshot(tmp_path)
    typed = [a.format(d=tmp_path) for a in args]
    result = runner.invoke(app, [*typed, *store_args(tmp_path)])
    assert result.exit_code == 130, (result.output, result.exception)
    assert "interrupted" in result.output
    assert snapshot(tmp_path) == before  # no figure without its page, no half a CSV


# --- stored strings are printed literally -------------------------------------------------


def test_escape_sequences_and_markup_in_a_store_print_literally(
    base_store: Path, tmp_path: Path
) -> None:
    shutil.copy(base_store, tmp_path / "s.sqlite")
    sql(
        tmp_path,
        "UPDATE campaigns SET version = ?, created = ?",
        "[/bold]\x1b[2J",
        "[red]\x1b]0;x\x07",
    )
    sql(tmp_path, "UPDATE runs SET stop_reason = ?", "[link=file:///etc]\r\x1b[31mgone")
    for args in (["runs", "list"], ["runs", "show", "1"]):
        result = runner.invoke(app, [*args, *store_args(tmp_path)])
        assert result.exit_code == 0, (result.output, result.exception)
        assert (
            "\x1b" not in result.output
            and "\r" not in result.output
            and "\x07" not in result.output
        )
        assert "\\x1b" in result.output  # shown, escaped


# --- the lock file: created exclusively, never followed -----------------------------------


@pytest.mark.parametrize("kind", ["symlink", "hardlink", "fifo"])
def test_a_planted_lock_file_is_refused_and_nothing_is_written_through_it(
    tmp_path: Path, kind: str, alarm: None
) -> None:
    store = tmp_path / "s.sqlite"
    lock = CampaignLock(store, 1)
    target = victim(tmp_path)
    if kind == "symlink":
        os.symlink(target, lock.path)
    elif kind == "hardlink":
        os.link(target, lock.path)
    else:
        fifo(lock.path)
    with pytest.raises(StoreError, match="not a lock graspilc made; nothing was written"):
        lock.acquire()
    assert target.read_bytes() == VICTIM
    assert os.path.lexists(lock.path)  # left for the user to look at
    assert lock.holder() is not None  # the campaign never reads as killed


def test_a_lock_left_by_a_killed_process_is_taken_over(tmp_path: Path) -> None:
    lock = CampaignLock(tmp_path / "s.sqlite", 1)
    lock.path.write_text("pid 1 on a host that died\n")
    lock.acquire()
    assert lock.path.read_text().startswith(f"pid {os.getpid()} ")
    lock.release()
    assert not lock.path.exists()


# --- the atomic writer ----------------------------------------------------------------


def test_a_file_not_asked_for_is_never_replaced(tmp_path: Path) -> None:
    film, sidecar = tmp_path / "calibration.gif", tmp_path / "calibration.json"
    sidecar.write_bytes(VICTIM)
    refused = pytest.raises(StoreError, match="exists and graspilc was not asked to replace it")
    with refused, written_together([sidecar, film], "film", keep=[sidecar]):
        raise AssertionError("refused before the block")  # pragma: no cover
    assert sidecar.read_bytes() == VICTIM and not film.exists()


def test_a_writer_interrupted_leaves_nothing_and_created_folders_go_again(tmp_path: Path) -> None:
    out = tmp_path / "new" / "deep" / "x.csv"
    with pytest.raises(KeyboardInterrupt), written_atomically(out) as staged:
        staged.write_text("half")
        raise KeyboardInterrupt
    assert list(tmp_path.iterdir()) == []


def test_a_device_is_never_replaced(tmp_path: Path) -> None:
    null = device(tmp_path)
    with pytest.raises(StoreError, match="character device"), written_atomically(null):
        pass  # pragma: no cover
    assert stat.S_ISCHR(null.lstat().st_mode)


# --- reading: the calibration's values, by name and range ------------------------------


def calibration_file(tmp_path: Path, change: Callable[[dict], None]) -> Path:
    curve = fit_curve("thumb", [0.0, 1.0, 5.0, 10.0], [0.0, 60.0, 250.0, 420.0])
    data = Calibration({"thumb": curve}).as_dict()
    change(data)
    path = tmp_path / "graspilc-calibration.json"
    path.write_text(json.dumps(data))
    return path


def thumb(key: str, value: object) -> Callable[[dict], None]:
    return lambda d: d["fingers"]["thumb"].__setitem__(key, value)


def spec(key: str, value: object) -> Callable[[dict], None]:
    return lambda d: d["spec"].__setitem__(key, value)


@pytest.mark.parametrize(
    ("change", "says"),
    [
        (thumb("a_n", math.nan), "a_n: expected"),
        (thumb("a_n", -1.0), "a_n: expected"),
        (thumb("a_n", 0.0), "a_n: expected"),
        (thumb("a_n", 1e300), "a_n: expected"),
        (thumb("a_n", 1e5), "reads"),
        (thumb("a_n", 1e-8), "reads"),
        (thumb("b", math.inf), "b: expected"),
        (thumb("b", "1"), "b: expected a number"),
        (thumb("b", True), "b: expected a number"),
        (thumb("points", "x"), "points: expected a list"),
        (thumb("points", [{"force_n": 1}]), "counts_mean"),
        (spec("divider_ohm", 0), "divider_ohm: expected"),
        (spec("adc_bits", 10.5), "adc_bits: expected an integer"),
        (spec("adc_bits", 64), "adc_bits: expected"),
        (spec("colour", 1), "unknown fields"),
        (lambda d: d.__setitem__("fingers", {"pinky": {}}), "unknown finger"),
        (lambda d: d.__setitem__("fingers", []), "expected a table 'fingers'"),
        (lambda d: d.__setitem__("format", 2), "format"),
        (lambda d: d.__setitem__("meta", json.loads(nested(MAX_DEPTH + 1))), "nested"),
        (lambda d: d.__setitem__("deadband_us", {"pinky": 5.0}), "deadband_us: expected a"),
        (lambda d: d.__setitem__("deadband_us", [5.0]), "deadband_us: expected a"),
        (lambda d: d.__setitem__("deadband_us", {"thumb": 45.0}), "thumb: expected 0..40"),
        (lambda d: d.__setitem__("deadband_us", {"thumb": math.nan}), "thumb: expected 0..40"),
        (lambda d: d.__setitem__("deadband_us", {"thumb": "5"}), "thumb: expected a number"),
    ],
)
def test_a_calibration_out_of_range_is_never_used(
    tmp_path: Path, change: Callable[[dict], None], says: str
) -> None:
    path = calibration_file(tmp_path, change)
    with pytest.raises(DataError, match=says):
        load_calibration(path)


def test_a_valid_calibration_reads_back_exactly(tmp_path: Path) -> None:
    path = calibration_file(tmp_path, lambda d: None)
    cal = load_calibration(path)
    assert cal.as_dict() == json.loads(path.read_text())
    measured = {"index": 7.2, "ring": 30.0}  # a dead band wider than the board's dither
    bands = calibration_file(tmp_path, lambda d: d.__setitem__("deadband_us", measured))
    cal = load_calibration(bands)
    assert cal.deadband_us == measured
    # the board's dither: the dead band to its 0.5 us step where measured (at most 20 us,
    # what DITHER takes), else the default
    assert cal.dither_us(5.0).tolist() == [5.0, 7.0, 5.0, 20.0, 5.0]
    assert "deadband_us" not in json.loads(
        calibration_file(tmp_path, lambda d: d.pop("deadband_us")).read_text()
    )
    assert load_calibration(tmp_path / "graspilc-calibration.json").deadband_us == {}


@pytest.mark.parametrize("kind", ["folder", "fifo", "deep", "link-to-fifo"])
def test_a_calibration_path_that_is_not_a_file_is_refused_not_ignored(
    tmp_path: Path, kind: str, monkeypatch: pytest.MonkeyPatch, alarm: None
) -> None:
    from graspilc.hands.calibration import default_calibration

    monkeypatch.chdir(tmp_path)
    path = tmp_path / "graspilc-calibration.json"
    if kind == "folder":
        path.mkdir()
    elif kind == "fifo":
        fifo(path)
    elif kind == "deep":
        path.write_text(nested(100000))
    else:
        os.symlink(fifo(tmp_path / "p"), path)
    with pytest.raises(DataError, match="folder|FIFO|nested"):
        default_calibration()


def test_hand_calibrate_out_never_follows_a_link(tmp_path: Path) -> None:
    curve = fit_curve("thumb", [0.0, 1.0, 5.0, 10.0], [0.0, 60.0, 250.0, 420.0])
    out = link(tmp_path, "cal.json")
    with pytest.raises(HandError, match="symbolic link"):
        Calibration({"thumb": curve}).save(out)
    assert (tmp_path / "victim.txt").read_bytes() == VICTIM


def test_read_text_refuses_a_file_that_grows_past_its_limit_and_a_device(tmp_path: Path) -> None:
    small = tmp_path / "a.txt"
    small.write_text("x" * 10)
    assert read_text(small, "a file", 10) == "x" * 10
    with pytest.raises(DataError, match="at most 9 bytes, found 10"):
        read_text(small, "a file", 9)
    with pytest.raises(DataError, match="character device"):
        read_json("/dev/zero", "a file")


# --- SIGTERM and SIGHUP end a campaign as Ctrl+C does ---------------------------------


@pytest.mark.slow  # a real campaign in its own process: ~30 s of start-up under load
@pytest.mark.parametrize("sig", [signal.SIGTERM], ids=["SIGTERM"])  # SIGHUP: same handler
def test_a_terminated_campaign_releases_its_lock_and_closes_its_store(
    tmp_path: Path, sig: signal.Signals
) -> None:
    from test_store_safety import long_campaign, wait_for_grasps

    path = tmp_path / "s.sqlite"
    child = long_campaign(path, stderr=subprocess.PIPE)
    wait_for_grasps(child, path, 2)
    child.send_signal(sig)
    _, err = child.communicate(timeout=60)
    assert child.returncode == 130, err
    assert "--resume 1" in " ".join(err.split())
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.sqlite"]  # no lock, -wal, -shm
    with Store(path, readonly=True) as db:
        assert db.campaign(1).status == "interrupted" and db.holder(1) is None
