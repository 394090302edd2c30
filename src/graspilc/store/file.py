"""The SQLite file of an experiment store: schema, opening checks, errors, campaign locks.

What every :class:`graspilc.store.Store` stands on: the schema (:data:`SCHEMA_VERSION`,
marked by :data:`APPLICATION_ID`), the checks that refuse a file that is not a graspilc
store before SQLite touches it (:func:`inspect_existing`), the connection that never
writes a byte when opened for reading (:func:`connect`), the creation and migration of
the schema, what a SQLite failure means and what to do about it
(:func:`explain_sqlite`), and the lock file beside the store that lets one process at a
time run a campaign (:class:`CampaignLock`).
"""

from __future__ import annotations

import errno
import fcntl
import functools
import os
import socket
import sqlite3
import stat
import time
from collections.abc import Callable
from contextlib import closing, suppress
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, TypeVar

from graspilc import __version__
from graspilc.errors import StoreError

__all__ = [
    "SCHEMA_VERSION",
    "APPLICATION_ID",
    "utc_now",
    "explain_sqlite",
    "translate_sqlite_errors",
    "is_read_only",
    "inspect_existing",
    "connect",
    "initialize",
    "migrate",
    "CampaignLock",
]

SCHEMA_VERSION = 2
"""Schema version this graspilc writes and reads (``PRAGMA user_version``); version 2
added the tolerance studies (:data:`_STUDY_SCHEMA`), and a version 1 store gets their
tables when it is opened."""

APPLICATION_ID = 0x47494C43
"""``PRAGMA application_id`` marking a SQLite file as a graspilc store ("GILC")."""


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


def utc_now() -> str:
    """Current UTC time in ISO 8601 with seconds, e.g. ``2024-05-01T12:00:00+00:00``."""
    return datetime.now(UTC).isoformat(timespec="seconds")


def explain_sqlite(exc: sqlite3.Error, path: Path) -> StoreError:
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
    """Wrap a store method: a SQLite failure becomes a StoreError that says what to do."""

    @functools.wraps(fn)
    def wrapper(self: Any, *args: Any, **kwargs: Any) -> Any:
        try:
            return fn(self, *args, **kwargs)
        except sqlite3.Error as exc:
            raise explain_sqlite(exc, self.path) from exc

    return wrapper


_C = TypeVar("_C", bound=type)


def translate_sqlite_errors(cls: _C) -> _C:
    """Class decorator: every public method defined in ``cls`` translates SQLite failures.

    Inherited methods are not touched: decorate each class of the store that defines
    some. ``cls`` needs a ``path`` attribute (the store file) for the messages.
    """
    for name, value in list(vars(cls).items()):
        if callable(value) and not name.startswith("_") and name not in ("close",):
            setattr(cls, name, _sqlite_errors(value))
    return cls


def is_read_only(path: Path) -> bool:
    """Whether this process may not change ``path`` (or create it in its existing folder).

    A missing folder is not read-only: opening the store then fails and says so.
    """
    folder = path.parent
    if path.exists() and not os.access(path, os.W_OK):
        return True
    return folder.is_dir() and not os.access(folder, os.W_OK)


class CampaignLock:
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

    def _open(self, flags: int) -> int | None:
        """The lock file, opened without following a link and without blocking.

        Returns None if there is none. Raises a StoreError if something other than a
        regular file of one name sits there (a link, FIFO, device, a hard link to
        another file): a lock file is never followed nor written through.
        """
        try:
            fd = os.open(self.path, flags | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC)
        except FileNotFoundError:
            return None
        except OSError as exc:
            if exc.errno != errno.ELOOP:
                raise
            raise self._not_a_lock("a symbolic link") from None
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode) or info.st_nlink != 1:
            os.close(fd)
            kind = "a hard link to another file" if stat.S_ISREG(info.st_mode) else (
                "a FIFO" if stat.S_ISFIFO(info.st_mode) else "not a regular file"
            )  # fmt: skip
            raise self._not_a_lock(kind)
        return fd

    def _create_or_open(self) -> int | None:
        """The lock file created exclusively, or the existing one (a holder's, or a dead one's)."""
        flags = os.O_RDWR | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC
        try:
            return os.open(self.path, flags, 0o644)
        except FileExistsError:
            return self._open(os.O_RDWR)

    def _not_a_lock(self, kind: str) -> StoreError:
        return StoreError(
            f"the lock file {self.path} of campaign {self.campaign_id} is {kind}, not a lock "
            "graspilc made; nothing was written through it: remove it "
            f"(rm '{self.path}') if no campaign is running, then try again"
        )

    def holder(self) -> str | None:
        """Who holds the lock (pid, host, since), or None if no live process does.

        A lock file that is not a regular file (a link, a FIFO) is reported as its
        holder, so the campaign is never taken for a killed one.
        """
        try:
            fd = self._open(os.O_RDONLY)
        except StoreError as exc:
            return f"unknown: {exc}"
        except OSError:
            return None
        if fd is None:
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
        """Take the lock, or raise a StoreError naming the process that runs the campaign.

        The lock file is created exclusively (``O_CREAT | O_EXCL | O_NOFOLLOW``); one
        left by a killed process is taken over only if it is a regular file of one link.
        """
        deadline = time.monotonic() + patience_s
        while True:
            fd = self._create_or_open()
            if fd is None:
                continue  # removed between the two: create it again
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
            try:
                same = os.lstat(self.path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)  # the file was removed by the holder that released it: retry
        os.ftruncate(fd, 0)
        note = f"pid {os.getpid()} on {socket.gethostname()}, since {utc_now()}"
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


def inspect_existing(path: Path) -> bool:
    """Check that an existing file is a graspilc store this version reads.

    Never changes the file: a file that is not marked as a graspilc store in its SQLite
    header is refused before SQLite opens it. Returns True if the file must be
    initialized (a new path, an empty file or an empty SQLite database), False if it is
    a store of this schema.
    """
    if path.is_dir():
        raise StoreError(f"{path} is a folder: expected a store file; pass a file path")
    if not path.exists():
        return True
    header = _header(path)
    if not header:
        return True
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
        with closing(sqlite3.connect(_read_only_uri(path), uri=True)) as conn:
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


def _header(path: Path) -> bytes:
    """The first 100 bytes of a regular file; a FIFO or a device is refused without blocking."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC | os.O_NOCTTY)
    except OSError as exc:
        raise StoreError(f"cannot read the store {path}: {exc.strerror or exc}") from None
    try:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):
            raise StoreError(
                f"{path} is not a graspilc store: expected a regular file, found "
                f"{'a FIFO' if stat.S_ISFIFO(mode) else 'a device or socket'}; pass the "
                "path of a store, or a new path to create one"
            )
        return os.pread(fd, 100, 0)
    finally:
        os.close(fd)


def connect(path: Path, *, readonly: bool) -> sqlite3.Connection:
    """A connection to the store at ``path``: read-write, or read-only that never writes a byte.

    Read-only where the folder is writable: an ordinary connection with
    ``query_only`` (SQLite removes its WAL files on close, as after any reader).
    Where nothing may be written: ``mode=ro``, and ``immutable`` when no WAL file is
    beside the store (SQLite could not create the shared-memory file, and no
    process can be writing: it could not create its WAL either).
    """
    if not readonly:
        return sqlite3.connect(path, timeout=30.0)
    if not is_read_only(path):
        conn = sqlite3.connect(path, timeout=30.0)
        conn.execute("PRAGMA query_only = ON")
        return conn
    return sqlite3.connect(_read_only_uri(path), uri=True, timeout=30.0)


def initialize(conn: sqlite3.Connection, path: Path) -> None:
    """Create the schema in one transaction (a second creator waits, then skips)."""
    conn.isolation_level = None
    try:
        conn.execute("BEGIN IMMEDIATE")
        if conn.execute("PRAGMA user_version").fetchone()[0] == 0:
            if conn.execute("SELECT count(*) FROM sqlite_master").fetchone()[0]:
                raise StoreError(
                    f"{path} is not a graspilc store: expected an empty database, "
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


def migrate(conn: sqlite3.Connection) -> None:
    """Bring a store of an older schema up to this one, in one transaction.

    A store that cannot be written (read-only file or folder) stays as it is: it reads
    as before, with no studies.
    """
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


def _read_only_uri(path: Path) -> str:
    """URI opening ``path`` read-only, and immutable when no WAL file is beside it."""
    wal = path.with_name(path.name + "-wal").exists()
    return f"{path.resolve().as_uri()}?mode=ro" + ("" if wal else "&immutable=1")
