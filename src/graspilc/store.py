"""Crash-safe SQLite experiment store: campaigns, models, designs and every iteration.

One file (standard-library :mod:`sqlite3`, WAL journal, foreign keys on) holds, per
campaign, its configuration, the identified model and the design of each object and
finger, and every iteration of every learning run with its arrays. Each saved iteration
is one transaction together with its run's learning memory, so a campaign killed at any
moment (``SIGKILL`` included) loses at most the iteration in flight, and
:meth:`Store.done` and :meth:`Store.run_state` let it continue exactly where it stopped.

Arrays are stored as little-endian float64 BLOBs next to their length and round-trip
bit for bit. An iteration is keyed by (campaign, object, finger, run, iteration); saving
the same key twice is an error (:class:`~graspilc.errors.StoreError`), never a silent
overwrite, so a resume that skips the done set can neither lose nor duplicate an
iteration.

The error norm of an iteration is the Euclidean 2-norm of its stored error array, the
definition used throughout graspilc; :meth:`Store.iteration_stats` recomputes it from
the stored arrays so a campaign's printed summary can be reproduced from the store.

The records it writes and returns, and their array encoding, are
:mod:`graspilc.records`; this module holds the schema, the writes, the queries and the
export.
"""

from __future__ import annotations

import csv
import fcntl
import functools
import json
import os
import socket
import sqlite3
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import closing, contextmanager, suppress
from datetime import UTC, datetime
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
import numpy.typing as npt

from graspilc import __version__
from graspilc.errors import DataError, StoreError
from graspilc.records import (
    ARRAY_FIELDS,
    ITERATION_STATUSES,
    CampaignInfo,
    DesignRecord,
    Grouped,
    Iteration,
    IterationKey,
    IterationStats,
    ModelRecord,
    RunInfo,
    RunState,
    StudyInfo,
    StudySample,
    decode_array,
    encode_array,
)

__all__ = [
    "DEFAULT_STORE_PATH",
    "SCHEMA_VERSION",
    "APPLICATION_ID",
    "CAMPAIGN_STATUSES",
    "ITERATION_STATUSES",
    "ARRAY_FIELDS",
    "EXPORT_UNITS",
    "EXPORT_COLUMNS",
    "encode_array",
    "decode_array",
    "IterationKey",
    "Iteration",
    "ModelRecord",
    "DesignRecord",
    "CampaignInfo",
    "RunInfo",
    "RunState",
    "IterationStats",
    "StudySample",
    "StudyInfo",
    "Grouped",
    "Store",
]

DEFAULT_STORE_PATH = Path("graspilc.sqlite")
"""Store used when none is given: ``graspilc.sqlite`` in the current folder."""

SCHEMA_VERSION = 2
"""Schema version this graspilc writes and reads (``PRAGMA user_version``); version 2
added the tolerance studies (:data:`_STUDY_SCHEMA`), and a version 1 store gets their
tables when it is opened."""

APPLICATION_ID = 0x47494C43
"""``PRAGMA application_id`` marking a SQLite file as a graspilc store ("GILC")."""

WAL_AUTOCHECKPOINT_PAGES = 100
"""Pages (4 KiB each) the WAL may hold before a commit copies them into the store: the
WAL of a running campaign stays near 0.4 MB instead of SQLite's default 4 MB."""

JOURNAL_SIZE_LIMIT_BYTES = 1 << 20
"""A checkpointed WAL is truncated to at most this size, so the disk it takes is bounded."""

CAMPAIGN_STATUSES: tuple[str, ...] = ("running", "finished", "interrupted", "failed")
"""Allowed campaign statuses."""


EXPORT_UNITS: dict[str, str] = {
    "time_s": "time_s",
    "reference": "reference_n",
    "force": "force_n",
    "servo": "servo_deg",
    "feedforward": "feedforward_n",
    "error": "error_n",
}
"""Exported name, with its unit, of each array of :data:`ARRAY_FIELDS`."""

EXPORT_COLUMNS: tuple[str, ...] = (
    "campaign",
    "object",
    "finger",
    "run",
    "iteration",
    "sample",
    *(EXPORT_UNITS[name] for name in ARRAY_FIELDS),
    "status",
)
"""Columns of the long-form export, one row per sample (units in the names)."""

_SQLITE_MAGIC = b"SQLite format 3\x00"

_SCHEMA = """
CREATE TABLE campaigns (
    id INTEGER PRIMARY KEY,
    created TEXT NOT NULL,
    status TEXT NOT NULL,
    config TEXT NOT NULL,
    seed INTEGER,
    version TEXT NOT NULL
);
CREATE TABLE models (
    campaign_id INTEGER NOT NULL REFERENCES campaigns(id),
    object TEXT NOT NULL,
    finger TEXT NOT NULL,
    dt REAL NOT NULL,
    num BLOB NOT NULL,
    den BLOB NOT NULL,
    theta BLOB NOT NULL,
    fit TEXT NOT NULL,
    u BLOB NOT NULL,
    y BLOB NOT NULL,
    contact_deg REAL,
    PRIMARY KEY (campaign_id, object, finger)
);
CREATE TABLE designs (
    campaign_id INTEGER NOT NULL REFERENCES campaigns(id),
    object TEXT NOT NULL,
    finger TEXT NOT NULL,
    dt REAL NOT NULL,
    q_num BLOB NOT NULL,
    q_den BLOB NOT NULL,
    c_num BLOB NOT NULL,
    c_den BLOB NOT NULL,
    l_num BLOB NOT NULL,
    l_den BLOB NOT NULL,
    t_num BLOB NOT NULL,
    t_den BLOB NOT NULL,
    checks TEXT NOT NULL,
    PRIMARY KEY (campaign_id, object, finger)
);
CREATE TABLE runs (
    campaign_id INTEGER NOT NULL REFERENCES campaigns(id),
    object TEXT NOT NULL,
    finger TEXT NOT NULL,
    run INTEGER NOT NULL CHECK (run >= 0),
    stop_reason TEXT,
    memory_iteration INTEGER,
    guard TEXT NOT NULL DEFAULT '{}',
    PRIMARY KEY (campaign_id, object, finger, run)
);
CREATE TABLE iterations (
    campaign_id INTEGER NOT NULL,
    object TEXT NOT NULL,
    finger TEXT NOT NULL,
    run INTEGER NOT NULL,
    iteration INTEGER NOT NULL CHECK (iteration >= 0),
    saved TEXT NOT NULL,
    status TEXT NOT NULL,
    note TEXT NOT NULL,
    n_samples INTEGER NOT NULL CHECK (n_samples >= 0),
    error_norm REAL,
    time_s BLOB NOT NULL,
    reference BLOB NOT NULL,
    force BLOB NOT NULL,
    servo BLOB NOT NULL,
    feedforward BLOB NOT NULL,
    error BLOB NOT NULL,
    PRIMARY KEY (campaign_id, object, finger, run, iteration),
    FOREIGN KEY (campaign_id, object, finger, run) REFERENCES runs
);
"""

_STUDY_SCHEMA = """
CREATE TABLE IF NOT EXISTS studies (
    id INTEGER PRIMARY KEY,
    created TEXT NOT NULL,
    name TEXT NOT NULL,
    spec TEXT NOT NULL,
    version TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS study_samples (
    study_id INTEGER NOT NULL REFERENCES studies(id),
    sample INTEGER NOT NULL CHECK (sample >= 0),
    campaign_id INTEGER NOT NULL UNIQUE REFERENCES campaigns(id),
    parameters TEXT NOT NULL,
    note TEXT NOT NULL DEFAULT '',
    PRIMARY KEY (study_id, sample)
);
"""
"""Tolerance studies (schema version 2): each sample is a campaign, tagged here with its
study, its index and the parameters it was run with."""

Float64Array = npt.NDArray[np.float64]


# --- helpers ------------------------------------------------------------------------


def _utc_now() -> str:
    """Current UTC time in ISO 8601 with seconds, e.g. ``2024-05-01T12:00:00+00:00``."""
    return datetime.now(UTC).isoformat(timespec="seconds")


def _dumps(name: str, data: Mapping[str, Any]) -> str:
    """JSON-encode a mapping or raise a DataError naming it."""
    try:
        return json.dumps(dict(data), sort_keys=True, allow_nan=True)
    except (TypeError, ValueError) as exc:
        raise DataError(
            f"{name}: expected a JSON-serializable mapping (numbers, strings, lists), "
            f"found {exc}; convert arrays with .tolist() first"
        ) from exc


def _explain_sqlite(exc: sqlite3.Error, path: Path) -> StoreError:
    """A StoreError saying what a SQLite failure on ``path`` means and what to do."""
    name = getattr(exc, "sqlite_errorname", "") or ""
    text = str(exc)
    if name == "SQLITE_FULL" or "disk is full" in text:
        why = (
            f"cannot write to the store {path}: the disk is full ({text}); free space on "
            "that disk, then continue with `graspilc run --resume ID --store "
            f"{path}`: every grasp stored before is intact"
        )
    elif name.startswith("SQLITE_READONLY") or "readonly" in text:
        why = (
            f"cannot write to the store {path}: it is read-only here ({text}: file or folder "
            "permissions, or read-only media); reading works (`graspilc runs list`); to "
            "write, copy it to a writable folder or give another --store"
        )
    elif (
        "no such table" in text
        or "no such column" in text
        or name
        in (
            "SQLITE_CORRUPT",
            "SQLITE_NOTADB",
        )
    ):
        why = (
            f"the store {path} is damaged ({text}; expected the tables of store schema "
            f"{SCHEMA_VERSION}); restore it from a backup, or pass a new path to create a store"
        )
    elif name.startswith("SQLITE_BUSY") or name.startswith("SQLITE_LOCKED"):
        why = (
            f"the store {path} stayed locked by another process for 30 s ({text}); wait "
            "for that process to finish, then try again"
        )
    elif name.startswith("SQLITE_IOERR") or name == "SQLITE_CANTOPEN":
        why = (
            f"cannot read or write the store {path} ({text}); check that its disk is there, "
            "not full and writable, then try again (or resume the campaign)"
        )
    else:
        why = f"the store {path} failed: {text}; check the file, or restore it from a backup"
    return StoreError(why)


_F = Callable[..., Any]


def _sqlite_errors(fn: _F) -> _F:
    """Wrap a Store method: a SQLite failure becomes a StoreError that says what to do."""

    @functools.wraps(fn)
    def wrapper(self: Store, *args: Any, **kwargs: Any) -> Any:
        try:
            return fn(self, *args, **kwargs)
        except sqlite3.Error as exc:
            raise _explain_sqlite(exc, self.path) from exc

    return wrapper


def _translating(cls: type[Store]) -> type[Store]:
    """Class decorator: every public method of the store translates SQLite failures."""
    for name, value in list(vars(cls).items()):
        if callable(value) and not name.startswith("_") and name not in ("close",):
            setattr(cls, name, _sqlite_errors(value))
    return cls


def _read_only(path: Path) -> bool:
    """Whether this process may not change ``path`` (or create it in its existing folder).

    A missing folder is not read-only: opening the store then fails and says so.
    """
    folder = path.parent
    if path.exists() and not os.access(path, os.W_OK):
        return True
    return folder.is_dir() and not os.access(folder, os.W_OK)


class _CampaignLock:
    """An exclusive lock on one campaign, held while a process runs it.

    A lock file beside the store (``STORE.campaign-ID.lock``) holds ``flock``'s exclusive
    lock and the holder's pid, host and start time. The kernel releases the lock when the
    process dies (SIGKILL included), so a ``running`` campaign whose lock is free is
    one whose process died; the file is removed when the lock is released.
    """

    def __init__(self, store_path: Path, campaign_id: int) -> None:
        self.path = store_path.with_name(f"{store_path.name}.campaign-{campaign_id}.lock")
        self.campaign_id = campaign_id
        self._fd: int | None = None

    def holder(self) -> str | None:
        """Who holds the lock (pid, host, since), or None if no live process does."""
        try:
            fd = os.open(self.path, os.O_RDONLY)
        except OSError:
            return None
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
            except BlockingIOError:
                return os.pread(fd, 200, 0).decode("utf-8", "replace").strip() or "?"
            fcntl.flock(fd, fcntl.LOCK_UN)
            return None
        finally:
            os.close(fd)

    def acquire(self, patience_s: float = 1.0) -> None:
        """Take the lock, or raise a StoreError naming the process that runs the campaign."""
        deadline = time.monotonic() + patience_s
        while True:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                if time.monotonic() < deadline:  # perhaps a reader's brief shared lock
                    time.sleep(0.05)
                    continue
                raise StoreError(
                    f"campaign {self.campaign_id} is running in another process "
                    f"({self.holder() or 'pid unknown'}); one process runs a campaign at a "
                    "time: wait for it to finish, or stop it (Ctrl+C there) and resume it "
                    "here"
                ) from None
            if os.path.exists(self.path) and os.stat(self.path).st_ino == os.fstat(fd).st_ino:
                break
            os.close(fd)  # the file was removed by the holder that released it: retry
        os.ftruncate(fd, 0)
        note = f"pid {os.getpid()} on {socket.gethostname()}, since {_utc_now()}"
        os.pwrite(fd, note.encode() + b"\n", 0)
        self._fd = fd

    def release(self) -> None:
        """Remove the lock file and release the lock (in that order: no one takes a stale one)."""
        if self._fd is None:
            return
        with suppress(OSError):
            os.unlink(self.path)
        os.close(self._fd)
        self._fd = None


# --- the store ----------------------------------------------------------------------


def _inspect_existing(path: Path) -> bool:
    """Check that an existing file is a graspilc store this version reads.

    Never changes the file: a file that is not marked as a graspilc store in its SQLite
    header is refused before SQLite opens it. Returns True if the file must be
    initialized (a new path, an empty file or an empty SQLite database), False if it is
    a store of this schema.
    """
    if path.is_dir():
        raise StoreError(f"{path} is a folder: expected a store file; pass a file path")
    if not path.exists() or path.stat().st_size == 0:
        return True
    with path.open("rb") as file:
        header = file.read(100)
    if len(header) < 100 or not header.startswith(_SQLITE_MAGIC):
        raise StoreError(
            f"{path} is not a graspilc store: expected a SQLite database, found a file of "
            f"{path.stat().st_size} bytes starting with {header[:16]!r}; pass the path of "
            "a store, or a new path to create one"
        )
    schema_cookie, app_id = (int.from_bytes(header[i : i + 4], "big") for i in (40, 68))
    if app_id == 0 and schema_cookie == 0:
        return True
    if app_id != APPLICATION_ID:
        raise StoreError(
            f"{path} is not a graspilc store: expected application id {APPLICATION_ID:#x}, "
            f"found a SQLite database of another application (application id {app_id:#x}); "
            "pass the path of a store, or a new path to create one"
        )
    try:  # immutable when no WAL is beside it: SQLite then creates no -shm or -wal file
        wal = path.with_name(path.name + "-wal").exists()
        uri = f"{path.resolve().as_uri()}?mode=ro" + ("" if wal else "&immutable=1")
        with closing(sqlite3.connect(uri, uri=True)) as conn:
            version = conn.execute("PRAGMA user_version").fetchone()[0]
            conn.execute("SELECT count(*) FROM sqlite_master").fetchone()
    except sqlite3.DatabaseError as exc:
        raise StoreError(
            f"{path} is a damaged SQLite file ({exc}); restore it from a backup, "
            "or pass a new path to create a store"
        ) from exc
    if version > SCHEMA_VERSION:
        raise StoreError(
            f"{path} was written by a newer graspilc: store schema version {version}, "
            f"but graspilc {__version__} reads schema version {SCHEMA_VERSION}; "
            "upgrade graspilc (pip install --upgrade graspilc) to open it"
        )
    if version < 1:
        raise StoreError(
            f"{path}: expected store schema version {SCHEMA_VERSION}, found {version}; "
            "the store is damaged, restore it from a backup"
        )
    return False


@_translating
class Store:
    """A graspilc experiment store in one SQLite file.

    Parameters
    ----------
    path : str or Path
        Store file; a new path (or an empty file) creates a fresh store.
    create : bool
        If False, a missing file is an error instead of a new store.
    readonly : bool
        Open for reading only: nothing is ever written (a store in a read-only folder
        or on read-only media reads as any other); writing raises a StoreError.

    Raises
    ------
    StoreError
        If the file is not a graspilc store (text, damaged, another application's
        database) -- the file is then left unchanged, with nothing created beside it --
        or was written by a newer graspilc, or cannot be opened, or cannot be written
        and ``readonly`` is False. Any SQLite failure later (a full disk, a missing
        table, ...) is a StoreError that says what happened and what to do; what was
        committed before stays intact.

    Examples
    --------
    >>> with Store("campaign.sqlite") as store:  # doctest: +SKIP
    ...     cid = store.create_campaign({"objects": ["spool"]}, seed=1)
    """

    def __init__(
        self,
        path: str | Path = DEFAULT_STORE_PATH,
        *,
        create: bool = True,
        readonly: bool = False,
    ) -> None:
        self.path = Path(path)
        self.readonly = readonly
        self._held: set[int] = set()
        if (readonly or not create) and not self.path.exists():
            raise StoreError(
                f"no store at {self.path}: expected a store file written by a campaign; "
                "run a campaign first or pass the store's path (--store PATH)"
            )
        fresh = _inspect_existing(self.path)
        if not readonly and _read_only(self.path):
            raise StoreError(
                f"cannot write to the store {self.path}: it is read-only here (file or "
                "folder permissions, or read-only media); reading works (`graspilc runs "
                "list`, `runs show`, `report`, `runs export`); to run or resume a campaign, "
                "copy the store to a writable folder or give another --store"
            )
        try:
            self._conn = self._connect()
        except sqlite3.Error as exc:
            raise StoreError(
                f"cannot open store {self.path}: {exc}; check that its folder exists and "
                "is readable"
            ) from exc
        try:
            self._conn.execute("PRAGMA foreign_keys = ON")
            if readonly:
                return
            if fresh:
                self._initialize()
            else:
                self._migrate()
            self._conn.execute("PRAGMA journal_mode = WAL")
            self._conn.execute("PRAGMA synchronous = FULL")
            self._conn.execute(f"PRAGMA wal_autocheckpoint = {WAL_AUTOCHECKPOINT_PAGES}")
            self._conn.execute(f"PRAGMA journal_size_limit = {JOURNAL_SIZE_LIMIT_BYTES}")
        except (sqlite3.Error, StoreError) as exc:
            self._conn.close()
            if isinstance(exc, StoreError):
                raise
            raise _explain_sqlite(exc, self.path) from exc

    def _connect(self) -> sqlite3.Connection:
        """A connection: read-write, or read-only that never writes a byte.

        Read-only where the folder is writable: an ordinary connection with
        ``query_only`` (SQLite removes its WAL files on close, as after any reader).
        Where nothing may be written: ``mode=ro``, and ``immutable`` when no WAL file is
        beside the store (SQLite could not create the shared-memory file, and no
        process can be writing: it could not create its WAL either).
        """
        if not self.readonly:
            return sqlite3.connect(self.path, timeout=30.0)
        if not _read_only(self.path):
            conn = sqlite3.connect(self.path, timeout=30.0)
            conn.execute("PRAGMA query_only = ON")
            return conn
        wal = self.path.with_name(self.path.name + "-wal").exists()
        uri = f"{self.path.resolve().as_uri()}?mode=ro" + ("" if wal else "&immutable=1")
        return sqlite3.connect(uri, uri=True, timeout=30.0)

    def _initialize(self) -> None:
        """Create the schema in one transaction (a second creator waits, then skips)."""
        conn = self._conn
        conn.isolation_level = None
        try:
            conn.execute("BEGIN IMMEDIATE")
            if conn.execute("PRAGMA user_version").fetchone()[0] == 0:
                if conn.execute("SELECT count(*) FROM sqlite_master").fetchone()[0]:
                    raise StoreError(
                        f"{self.path} is not a graspilc store: expected an empty database, "
                        "found tables of another application; pass a new path"
                    )
                for statement in (_SCHEMA + _STUDY_SCHEMA).split(";"):
                    if statement.strip():
                        conn.execute(statement)
                conn.execute(f"PRAGMA application_id = {APPLICATION_ID}")
                conn.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
            conn.execute("COMMIT")
        finally:
            if conn.in_transaction:
                conn.execute("ROLLBACK")
            conn.isolation_level = "DEFERRED"

    def _migrate(self) -> None:
        """Bring a store of an older schema up to this one, in one transaction.

        A store that cannot be written (read-only file or folder) stays as it is: it reads
        as before, with no studies.
        """
        conn = self._conn
        if conn.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION:
            return
        conn.isolation_level = None
        try:
            conn.execute("BEGIN IMMEDIATE")
            if conn.execute("PRAGMA user_version").fetchone()[0] == 1:
                for statement in _STUDY_SCHEMA.split(";"):
                    if statement.strip():
                        conn.execute(statement)
                conn.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
            conn.execute("COMMIT")
        except sqlite3.OperationalError as exc:
            if "readonly" not in str(exc):
                raise
        finally:
            if conn.in_transaction:
                conn.execute("ROLLBACK")
            conn.isolation_level = "DEFERRED"

    def close(self) -> None:
        """Close the connection; every saved iteration is already committed."""
        self._conn.close()

    # --- campaign locks -------------------------------------------------------------

    @contextmanager
    def hold(self, campaign_id: int) -> Iterator[None]:
        """Hold campaign ``campaign_id``'s lock while it runs: one process at a time.

        Raises
        ------
        StoreError
            Another live process holds it (the message names its pid and host).
        """
        self._require_campaign(campaign_id)
        if campaign_id in self._held:  # this store already holds it (a resume, then run)
            yield
            return
        lock = _CampaignLock(self.path, campaign_id)
        try:
            lock.acquire()
        except OSError as exc:
            if isinstance(exc, StoreError):
                raise
            raise StoreError(
                f"cannot create the lock file {lock.path} of campaign {campaign_id}: "
                f"{exc.strerror}; the store's folder must be writable to run a campaign"
            ) from exc
        self._held.add(campaign_id)
        try:
            yield
        finally:
            self._held.discard(campaign_id)
            lock.release()

    def holder(self, campaign_id: int) -> str | None:
        """The live process running a campaign (pid, host, since), or None.

        A campaign stored as ``running`` with no holder was killed: resume it.
        """
        return _CampaignLock(self.path, campaign_id).holder()

    def delete_campaign(self, campaign_id: int) -> None:
        """Delete a campaign and everything stored with it, in one transaction.

        Raises
        ------
        StoreError
            The campaign does not exist, is running in a live process, or is a sample of
            a tolerance study (delete it with its study).
        """
        self._require_campaign(campaign_id)
        who = self.holder(campaign_id)
        if who is not None:
            raise StoreError(
                f"campaign {campaign_id} is running ({who}); stop it first (Ctrl+C there), "
                "then delete it"
            )
        if self._has_studies():
            study = self._conn.execute(
                "SELECT study_id FROM study_samples WHERE campaign_id = ?", (campaign_id,)
            ).fetchone()
            if study is not None:
                raise StoreError(
                    f"campaign {campaign_id} is a sample of study {study[0]}; a study keeps "
                    "all its samples: leave it, or delete the whole store"
                )
        with self._conn:
            for table in ("iterations", "runs", "designs", "models"):
                self._conn.execute(f"DELETE FROM {table} WHERE campaign_id = ?", (campaign_id,))
            self._conn.execute("DELETE FROM campaigns WHERE id = ?", (campaign_id,))

    def __enter__(self) -> Store:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # --- campaigns ------------------------------------------------------------------

    def create_campaign(
        self, config: Mapping[str, Any], *, seed: int | None, status: str = "running"
    ) -> int:
        """Store a new campaign and return its id.

        Parameters
        ----------
        config : Mapping[str, Any]
            The campaign's configuration (JSON-serializable).
        seed : int or None
            Seed of the campaign's random generator.
        status : str
            Initial status, one of :data:`CAMPAIGN_STATUSES`.

        Returns
        -------
        int
            The new campaign's id.
        """
        _check_campaign_status(status)
        with self._conn:
            cursor = self._conn.execute(
                "INSERT INTO campaigns (created, status, config, seed, version) "
                "VALUES (?, ?, ?, ?, ?)",
                (_utc_now(), status, _dumps("config", config), seed, __version__),
            )
        assert cursor.lastrowid is not None
        return cursor.lastrowid

    def set_status(self, campaign_id: int, status: str) -> None:
        """Set a campaign's status (one of :data:`CAMPAIGN_STATUSES`)."""
        _check_campaign_status(status)
        self._require_campaign(campaign_id)
        with self._conn:
            self._conn.execute(
                "UPDATE campaigns SET status = ? WHERE id = ?", (status, campaign_id)
            )

    def set_config(self, campaign_id: int, config: Mapping[str, Any]) -> None:
        """Replace a campaign's configuration (a campaign continued with more iterations)."""
        self._require_campaign(campaign_id)
        with self._conn:
            self._conn.execute(
                "UPDATE campaigns SET config = ? WHERE id = ?",
                (_dumps("config", config), campaign_id),
            )

    def campaign(self, campaign_id: int) -> CampaignInfo:
        """Return one campaign; a StoreError lists the stored ids if it does not exist."""
        self._require_campaign(campaign_id)
        return self._campaigns("WHERE id = ?", (campaign_id,))[0]

    def campaigns(self) -> list[CampaignInfo]:
        """Return every campaign, newest first."""
        return self._campaigns("", ())

    def _campaigns(self, where: str, params: tuple[Any, ...]) -> list[CampaignInfo]:
        rows = self._conn.execute(
            "SELECT id, created, status, config, seed, version, "
            "(SELECT COUNT(*) FROM iterations i WHERE i.campaign_id = c.id), "
            "(SELECT COUNT(*) FROM (SELECT DISTINCT object, run, iteration FROM iterations i "
            "WHERE i.campaign_id = c.id)) "
            f"FROM campaigns c {where} ORDER BY created DESC, id DESC",
            params,
        ).fetchall()
        result = []
        for cid, created, status, config, seed, version, done, grasps in rows:
            objects = (
                self._conn.execute(
                    "SELECT object FROM models WHERE campaign_id = ? ORDER BY rowid", (cid,)
                ).fetchall()
                + self._conn.execute(
                    "SELECT object FROM runs WHERE campaign_id = ? ORDER BY rowid", (cid,)
                ).fetchall()
            )
            result.append(
                CampaignInfo(
                    id=cid,
                    created=created,
                    status=status,
                    config=json.loads(config),
                    seed=seed,
                    version=version,
                    objects=tuple(dict.fromkeys(o for (o,) in objects)),
                    iterations_done=done,
                    grasps_done=grasps,
                    grasps_planned=_planned(json.loads(config)),
                )
            )
        return result

    def _require_campaign(self, campaign_id: int) -> None:
        found = self._conn.execute("SELECT 1 FROM campaigns WHERE id = ?", (campaign_id,))
        if found.fetchone() is None:
            ids = [r[0] for r in self._conn.execute("SELECT id FROM campaigns ORDER BY id")]
            raise StoreError(
                f"no campaign {campaign_id!r} in {self.path}: stored campaigns are "
                f"{ids or 'none'}; `graspilc runs list` shows them"
            )

    # --- models and designs ---------------------------------------------------------

    def save_model(self, campaign_id: int, object: str, finger: str, model: ModelRecord) -> None:
        """Store the identified model of one object and finger (once per campaign)."""
        self.save_models(campaign_id, object, {finger: model})

    def save_models(
        self,
        campaign_id: int,
        object: str,
        models: Mapping[str, ModelRecord],
        refused: Mapping[str, str] | None = None,
        runs: int = 0,
    ) -> None:
        """Store the models of every finger identified in one grasp, in one transaction.

        A crash can then never leave some fingers' models stored without the others'.
        ``refused`` gives, by finger, why a finger cannot learn on this object; it is
        stored in the same transaction as the stop reason of each of its ``runs`` runs.
        """
        rows = [
            {
                "campaign_id": campaign_id,
                "object": object,
                "finger": finger,
                "dt": float(model.dt),
                "num": encode_array(model.num),
                "den": encode_array(model.den),
                "theta": encode_array(model.theta),
                "fit": _dumps("fit", model.fit),
                "u": encode_array(model.u),
                "y": encode_array(model.y),
                "contact_deg": float(model.contact_deg),
            }
            for finger, model in models.items()
        ]
        stops = [
            {
                "campaign_id": campaign_id,
                "object": object,
                "finger": finger,
                "run": run,
                "stop_reason": reason,
            }
            for finger, reason in (refused or {}).items()
            for run in range(runs)
        ]
        self._require_campaign(campaign_id)
        self._insert_rows([("models", rows), ("runs", stops)])

    def model(self, campaign_id: int, object: str, finger: str) -> ModelRecord | None:
        """Return the stored model of one object and finger, or None."""
        row = self._conn.execute(
            "SELECT num, den, dt, theta, fit, u, y, contact_deg FROM models "
            "WHERE campaign_id = ? AND object = ? AND finger = ?",
            (campaign_id, object, finger),
        ).fetchone()
        if row is None:
            return None
        num, den, dt, theta, fit, u, y, contact_deg = row
        return ModelRecord(
            contact_deg=float("nan") if contact_deg is None else contact_deg,
            num=decode_array(num),
            den=decode_array(den),
            dt=dt,
            theta=decode_array(theta),
            fit=json.loads(fit),
            u=decode_array(u),
            y=decode_array(y),
        )

    def save_design(self, campaign_id: int, object: str, finger: str, design: DesignRecord) -> None:
        """Store the design of one object and finger (once per campaign)."""
        values: dict[str, Any] = {
            "campaign_id": campaign_id,
            "object": object,
            "finger": finger,
            "dt": float(design.dt),
            "checks": _dumps("checks", design.checks),
        }
        for name in ("Q", "C", "L", "T"):
            num, den = getattr(design, name)
            values[f"{name.lower()}_num"] = encode_array(num)
            values[f"{name.lower()}_den"] = encode_array(den)
        self._insert("designs", values)

    def design(self, campaign_id: int, object: str, finger: str) -> DesignRecord | None:
        """Return the stored design of one object and finger, or None."""
        cursor = self._conn.execute(
            "SELECT * FROM designs WHERE campaign_id = ? AND object = ? AND finger = ?",
            (campaign_id, object, finger),
        )
        row = cursor.fetchone()
        if row is None:
            return None
        values = dict(zip([d[0] for d in cursor.description], row, strict=True))

        def tf(name: str) -> tuple[Float64Array, Float64Array]:
            return decode_array(values[f"{name}_num"]), decode_array(values[f"{name}_den"])

        return DesignRecord(
            Q=tf("q"),
            C=tf("c"),
            L=tf("l"),
            T=tf("t"),
            dt=values["dt"],
            checks=json.loads(values["checks"]),
        )

    def _insert(self, table: str, *rows: Mapping[str, Any]) -> None:
        """Insert rows in one transaction (all or none); a duplicate key is a StoreError."""
        for values in rows:
            self._require_campaign(values["campaign_id"])
        self._insert_rows([(table, list(rows))])

    def _insert_rows(self, tables: Sequence[tuple[str, Sequence[Mapping[str, Any]]]]) -> None:
        """Insert rows into several tables in one transaction (all or none)."""
        try:
            with self._conn:
                for table, rows in tables:
                    for values in rows:
                        columns = ", ".join(values)
                        marks = ", ".join("?" * len(values))
                        self._conn.execute(
                            f"INSERT INTO {table} ({columns}) VALUES ({marks})",
                            tuple(values.values()),
                        )
        except sqlite3.IntegrityError as exc:
            key = [
                {k: v[k] for k in ("campaign_id", "object", "finger")}
                for _, rows in tables
                for v in rows
            ]
            names = ", ".join(table for table, rows in tables if rows)
            raise StoreError(
                f"{names}: {key} is already stored ({exc}); a store keeps the first record, "
                "read it back instead of saving it again"
            ) from exc

    # --- iterations and learning memory --------------------------------------------

    def save_iteration(
        self,
        campaign_id: int,
        iteration: Iteration,
        *,
        guard: Mapping[str, Any] | None = None,
    ) -> None:
        """Store one iteration and update its run's learning memory, atomically.

        One transaction: the iteration row and the run's memory (the iteration whose
        feedforward and error the next one learns from, plus the guard state) are
        written together or not at all. An ``ok`` iteration becomes the run's memory;
        a ``failed`` one is stored but leaves the memory at the last ``ok`` iteration.

        Parameters
        ----------
        campaign_id : int
            Campaign the iteration belongs to.
        iteration : Iteration
            The iteration's key, arrays, status and note.
        guard : Mapping[str, Any], optional
            The divergence guard's state after this iteration (small, JSON-serializable);
            None keeps the stored one.

        Raises
        ------
        StoreError
            If the campaign does not exist, or this (object, finger, run, iteration) is
            already stored: a duplicate is an error, never an overwrite; skip the keys
            of :meth:`done` when resuming.
        """
        self.save_iterations(campaign_id, [iteration], [guard])

    def save_iterations(
        self,
        campaign_id: int,
        iterations: Sequence[Iteration],
        guards: Sequence[Mapping[str, Any] | None],
    ) -> None:
        """Store the iterations of one grasp (one per finger) in a single transaction.

        Several fingers grasp at once; saving them together means a crash can never
        leave one finger's grasp stored without the others'. Same rules and errors as
        :meth:`save_iteration`, with one guard state per iteration.
        """
        if len(guards) != len(iterations):
            raise DataError(
                f"expected one guard state per iteration, found {len(guards)} for "
                f"{len(iterations)} iterations"
            )
        self._require_campaign(campaign_id)
        try:
            with self._conn:
                for it, guard in zip(iterations, guards, strict=True):
                    self._write_iteration(campaign_id, it, guard)
        except sqlite3.IntegrityError as exc:
            keys = ", ".join(str(it) for it in iterations)
            raise StoreError(
                f"{keys} of campaign {campaign_id} is already stored ({exc}); "
                "a store never overwrites an iteration: resume from Store.done()"
            ) from exc

    def _write_iteration(
        self, campaign_id: int, it: Iteration, guard: Mapping[str, Any] | None
    ) -> None:
        run_key = (campaign_id, it.object, it.finger, it.run)
        guard_json = None if guard is None else _dumps("guard", guard)
        error_norm = it.error_norm
        self._conn.execute(
            "INSERT INTO runs (campaign_id, object, finger, run) VALUES (?, ?, ?, ?) "
            "ON CONFLICT (campaign_id, object, finger, run) DO NOTHING",
            run_key,
        )
        self._conn.execute(
            "INSERT INTO iterations (campaign_id, object, finger, run, iteration, "
            "saved, status, note, n_samples, error_norm, "
            + ", ".join(ARRAY_FIELDS)
            + ") VALUES ("
            + ", ".join("?" * (10 + len(ARRAY_FIELDS)))
            + ")",
            (
                *run_key,
                it.iteration,
                _utc_now(),
                it.status,
                it.note,
                it.n_samples,
                error_norm if np.isfinite(error_norm) else None,
                *(encode_array(getattr(it, name)) for name in ARRAY_FIELDS),
            ),
        )
        self._conn.execute(
            "UPDATE runs SET "
            "memory_iteration = CASE WHEN ? THEN ? ELSE memory_iteration END, "
            "guard = COALESCE(?, guard) "
            "WHERE campaign_id = ? AND object = ? AND finger = ? AND run = ?",
            (it.status == "ok", it.iteration, guard_json, *run_key),
        )

    def stop_run(self, campaign_id: int, object: str, finger: str, run: int, reason: str) -> None:
        """Record why a learning run stopped early (e.g. ``"converged: ..."``)."""
        if not reason:
            raise DataError("stop reason: expected a non-empty text such as 'converged: ...'")
        self._require_campaign(campaign_id)
        with self._conn:
            self._conn.execute(
                "INSERT INTO runs (campaign_id, object, finger, run, stop_reason) "
                "VALUES (?, ?, ?, ?, ?) ON CONFLICT (campaign_id, object, finger, run) "
                "DO UPDATE SET stop_reason = excluded.stop_reason",
                (campaign_id, object, finger, run, reason),
            )

    def done(self, campaign_id: int) -> set[IterationKey]:
        """Return the (object, finger, run, iteration) keys stored for a campaign."""
        self._require_campaign(campaign_id)
        rows = self._conn.execute(
            "SELECT object, finger, run, iteration FROM iterations WHERE campaign_id = ?",
            (campaign_id,),
        )
        return {IterationKey(*row) for row in rows}

    def run_state(self, campaign_id: int, object: str, finger: str, run: int) -> RunState | None:
        """Return the last stored state of a learning run, or None if it has no iteration.

        Parameters
        ----------
        campaign_id : int
            Campaign id.
        object, finger : str
            Object and finger of the run.
        run : int
            Learning run.

        Returns
        -------
        RunState or None
            Last iteration, learning memory and guard, stop reason.
        """
        self._require_campaign(campaign_id)
        key = (campaign_id, object, finger, run)
        row = self._conn.execute(
            "SELECT memory_iteration, guard, stop_reason, "
            "(SELECT MAX(iteration) FROM iterations i WHERE i.campaign_id = r.campaign_id "
            "AND i.object = r.object AND i.finger = r.finger AND i.run = r.run) "
            "FROM runs r WHERE campaign_id = ? AND object = ? AND finger = ? AND run = ?",
            key,
        ).fetchone()
        if row is None or row[3] is None:
            return None
        memory_iteration, guard, stop_reason, last = row
        feedforward = error = None
        if memory_iteration is not None:
            n, ff_blob, e_blob = self._conn.execute(
                "SELECT n_samples, feedforward, error FROM iterations WHERE campaign_id = ? "
                "AND object = ? AND finger = ? AND run = ? AND iteration = ?",
                (*key, memory_iteration),
            ).fetchone()
            feedforward, error = decode_array(ff_blob, n), decode_array(e_blob, n)
        return RunState(
            last_iteration=last,
            memory_iteration=memory_iteration,
            feedforward=feedforward,
            error=error,
            guard=json.loads(guard),
            stop_reason=stop_reason,
        )

    def runs(self, campaign_id: int) -> list[RunInfo]:
        """Return every learning run of a campaign with its iteration count and stop reason."""
        self._require_campaign(campaign_id)
        rows = self._conn.execute(
            "SELECT object, finger, run, "
            "(SELECT COUNT(*) FROM iterations i WHERE i.campaign_id = r.campaign_id "
            "AND i.object = r.object AND i.finger = r.finger AND i.run = r.run), stop_reason "
            "FROM runs r WHERE campaign_id = ? ORDER BY rowid",
            (campaign_id,),
        )
        return [RunInfo(*row) for row in rows]

    # --- queries for reports --------------------------------------------------------

    def _iter_iterations(self, campaign_id: int) -> Iterator[Iteration]:
        """Yield a campaign's iterations one at a time, in run order."""
        self._require_campaign(campaign_id)
        rows = self._conn.execute(
            "SELECT object, finger, run, iteration, status, note, saved, n_samples, "
            + ", ".join(ARRAY_FIELDS)
            + " FROM iterations WHERE campaign_id = ? "
            "ORDER BY (SELECT rowid FROM runs r WHERE r.campaign_id = iterations.campaign_id "
            "AND r.object = iterations.object AND r.finger = iterations.finger "
            "AND r.run = iterations.run), iteration",
            (campaign_id,),
        )
        for obj, finger, run, iteration, status, note, saved, n, *blobs in rows:
            arrays = {name: decode_array(b, n) for name, b in zip(ARRAY_FIELDS, blobs, strict=True)}
            yield Iteration(
                obj, finger, run, iteration, **arrays, status=status, note=note, saved=saved
            )

    def iterations(self, campaign_id: int) -> Grouped:
        """Return every iteration of a campaign, grouped.

        Returns
        -------
        dict
            ``result[(object, finger)][run][iteration]`` is an :class:`Iteration`, in
            the order the runs were stored and by increasing iteration.
        """
        grouped: Grouped = {}
        for it in self._iter_iterations(campaign_id):
            grouped.setdefault((it.object, it.finger), {}).setdefault(it.run, {})[it.iteration] = it
        return grouped

    def iteration_stats(self, campaign_id: int) -> list[IterationStats]:
        """Per object, finger and iteration: error-norm mean, min and max over runs.

        Norms are recomputed from the stored error arrays (Euclidean 2-norm, N) and
        only ``ok`` iterations count; ``failed`` counts the others. An iteration where
        every run failed has NaN statistics.

        Returns
        -------
        list of IterationStats
            Ordered by object and finger as stored, then iteration.
        """
        norms: dict[tuple[str, str, int], list[float]] = {}
        failed: dict[tuple[str, str, int], int] = {}
        for it in self._iter_iterations(campaign_id):
            key = (it.object, it.finger, it.iteration)
            norms.setdefault(key, [])
            failed.setdefault(key, 0)
            if it.status == "ok":
                norms[key].append(it.error_norm)
            else:
                failed[key] += 1
        order = {k: i for i, k in enumerate(dict.fromkeys((o, f) for o, f, _ in norms))}
        stats = []
        for key in sorted(norms, key=lambda k: (order[k[:2]], k[2])):
            values = np.array(norms[key], dtype=np.float64)
            mean, low, high, std = (
                (
                    float(np.mean(values)),
                    float(np.min(values)),
                    float(np.max(values)),
                    float(np.std(values)),
                )
                if len(values)
                else (np.nan, np.nan, np.nan, np.nan)
            )
            stats.append(IterationStats(*key, len(values), failed[key], mean, low, high, std))
        return stats

    # --- tolerance studies ----------------------------------------------------------

    def create_study(self, name: str, spec: Mapping[str, Any]) -> int:
        """Store a new study (its specification, JSON-serializable) and return its id."""
        with self._conn:
            cursor = self._conn.execute(
                "INSERT INTO studies (created, name, spec, version) VALUES (?, ?, ?, ?)",
                (_utc_now(), name, _dumps("spec", spec), __version__),
            )
        assert cursor.lastrowid is not None
        return cursor.lastrowid

    def add_study_sample(
        self, study_id: int, sample: int, campaign_id: int, parameters: Mapping[str, Any]
    ) -> None:
        """Tag campaign ``campaign_id`` as sample ``sample`` of a study, with its parameters."""
        self._require_study(study_id)
        self._require_campaign(campaign_id)
        try:
            with self._conn:
                self._conn.execute(
                    "INSERT INTO study_samples (study_id, sample, campaign_id, parameters) "
                    "VALUES (?, ?, ?, ?)",
                    (study_id, sample, campaign_id, _dumps("parameters", parameters)),
                )
        except sqlite3.IntegrityError as exc:
            raise StoreError(
                f"study {study_id} sample {sample} or campaign {campaign_id} is already "
                f"tagged ({exc}); a campaign is one sample of one study"
            ) from exc

    def note_study_sample(self, study_id: int, sample: int, note: str) -> None:
        """Record why a sample's campaign failed."""
        self._require_study(study_id)
        with self._conn:
            self._conn.execute(
                "UPDATE study_samples SET note = ? WHERE study_id = ? AND sample = ?",
                (note, study_id, sample),
            )

    def study(self, study_id: int) -> StudyInfo:
        """Return one study with its samples; a StoreError lists the stored ids if missing."""
        self._require_study(study_id)
        return self._studies("WHERE id = ?", (study_id,))[0]

    def studies(self) -> list[StudyInfo]:
        """Return every study, newest first (none in a read-only store of schema 1)."""
        return self._studies("", ()) if self._has_studies() else []

    def _studies(self, where: str, params: tuple[Any, ...]) -> list[StudyInfo]:
        rows = self._conn.execute(
            f"SELECT id, created, name, spec, version FROM studies {where} "
            "ORDER BY created DESC, id DESC",
            params,
        ).fetchall()
        out = []
        for sid, created, name, spec, version in rows:
            samples = self._conn.execute(
                "SELECT sample, campaign_id, parameters, note FROM study_samples "
                "WHERE study_id = ? ORDER BY sample",
                (sid,),
            ).fetchall()
            out.append(
                StudyInfo(
                    sid,
                    created,
                    name,
                    json.loads(spec),
                    version,
                    tuple(StudySample(k, c, json.loads(p), n) for k, c, p, n in samples),
                )
            )
        return out

    def _has_studies(self) -> bool:
        found = self._conn.execute(
            "SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = 'studies'"
        )
        return found.fetchone() is not None

    def _require_study(self, study_id: int) -> None:
        if self._has_studies():
            found = self._conn.execute("SELECT 1 FROM studies WHERE id = ?", (study_id,))
            if found.fetchone() is not None:
                return
            ids = [r[0] for r in self._conn.execute("SELECT id FROM studies ORDER BY id")]
        else:
            ids = []
        raise StoreError(
            f"no study {study_id!r} in {self.path}: stored studies are {ids or 'none'}; "
            "`graspilc study SPEC.toml` runs one and prints its id"
        )

    # --- export ---------------------------------------------------------------------

    def export(
        self,
        campaign_id: int,
        path: str | Path,
        format: str = "csv",
    ) -> Path:
        """Write a campaign's iterations in long form: one row per sample.

        Columns are :data:`EXPORT_COLUMNS`. Floats in CSV are written with Python's
        shortest round-trip representation, so they read back exactly.

        Parameters
        ----------
        campaign_id : int
            Campaign to export.
        path : str or Path
            Output file (overwritten only once the export is complete; missing folders
            are created, as for a report).
        format : {"csv", "parquet"}
            ``parquet`` needs the optional dependency pyarrow.

        Returns
        -------
        Path
            The file written.

        Raises
        ------
        StoreError
            Unknown format, pyarrow missing for parquet, or the file cannot be written.
        """
        path = Path(path)
        if format not in ("csv", "parquet"):
            raise StoreError(f"export format: expected 'csv' or 'parquet', found {format!r}")
        self._require_campaign(campaign_id)
        try:
            with written_atomically(path) as partial:
                if format == "csv":
                    self._export_csv(campaign_id, partial)
                else:
                    self._export_parquet(campaign_id, partial)
        except OSError as exc:
            if isinstance(exc, StoreError):
                raise
            raise StoreError(f"cannot write export {path}: {exc}; check the folder") from exc
        return path

    def _export_rows(self, campaign_id: int) -> Iterator[list[Any]]:
        for it in self._iter_iterations(campaign_id):
            arrays = [getattr(it, name).tolist() for name in ARRAY_FIELDS]
            head = [campaign_id, it.object, it.finger, it.run, it.iteration]
            for sample, values in enumerate(zip(*arrays, strict=True)):
                yield [*head, sample, *values, it.status]

    def _export_csv(self, campaign_id: int, path: Path) -> None:
        with path.open("w", newline="", encoding="utf-8") as file:
            writer = csv.writer(file)
            writer.writerow(EXPORT_COLUMNS)
            writer.writerows(self._export_rows(campaign_id))

    def _export_parquet(self, campaign_id: int, path: Path) -> None:
        try:
            import pyarrow as pa
            import pyarrow.parquet as pq
        except ImportError as exc:
            raise StoreError(
                "parquet export needs pyarrow, which is not installed: "
                "pip install pyarrow (or pip install 'graspilc[parquet]'), "
                "or export as CSV (--format csv)"
            ) from exc
        types = [pa.int64(), pa.string(), pa.string(), pa.int64(), pa.int64(), pa.int64()]
        types += [pa.float64()] * len(ARRAY_FIELDS) + [pa.string()]
        schema = pa.schema(list(zip(EXPORT_COLUMNS, types, strict=True)))
        columns = list(zip(*self._export_rows(campaign_id), strict=True))
        columns = columns or [() for _ in EXPORT_COLUMNS]
        pq.write_table(pa.table([list(c) for c in columns], schema=schema), path)


def _planned(config: Mapping[str, Any]) -> int:
    """Grasps a stored configuration plans: objects x runs x (last iteration + 1)."""
    try:
        return len(config["objects"]) * int(config["runs"]) * (int(config["iterations"]) + 1)
    except (KeyError, TypeError, ValueError):
        return 0


@contextmanager
def written_atomically(path: Path) -> Iterator[Path]:
    """A temporary file beside ``path`` that replaces it only if the block succeeds.

    A failed export (a full disk, a damaged array) then leaves neither a partial file
    nor a changed old one. Missing folders of ``path`` are created.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(f".{path.stem}.partial{path.suffix}")  # savemat keeps .mat
    try:
        yield partial
        os.replace(partial, path)
    finally:
        partial.unlink(missing_ok=True)


def _check_campaign_status(status: str) -> None:
    if status not in CAMPAIGN_STATUSES:
        raise DataError(f"campaign status: expected one of {CAMPAIGN_STATUSES}, found {status!r}")
