"""Opening an experiment store, and every write: :class:`Store`.

A :class:`Store` opens (or creates) the SQLite file of :mod:`graspilc.store.file`, answers
every query of :class:`~graspilc.store.queries.StoreQueries` and writes campaigns, models,
designs, iterations and tolerance studies. Each saved iteration is one transaction
together with its run's learning memory; saving the same iteration key twice is a
:class:`~graspilc.errors.StoreError`, never a silent overwrite.
"""

from __future__ import annotations

import json
import sqlite3
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from graspilc import __version__
from graspilc.closing import Closing
from graspilc.errors import DataError, StoreError
from graspilc.store.file import (
    CampaignLock,
    connect,
    explain_sqlite,
    initialize,
    inspect_existing,
    is_read_only,
    migrate,
    translate_sqlite_errors,
    utc_now,
)
from graspilc.store.queries import StoreQueries
from graspilc.store.records import ARRAY_FIELDS, DesignRecord, Iteration, ModelRecord, encode_array

__all__ = [
    "DEFAULT_STORE_PATH",
    "CAMPAIGN_STATUSES",
    "Store",
]

DEFAULT_STORE_PATH = Path("graspilc.sqlite")
"""Store used when none is given: ``graspilc.sqlite`` in the current folder."""

WAL_AUTOCHECKPOINT_PAGES = 100
"""Pages (4 KiB each) the WAL may hold before a commit copies them into the store: the
WAL of a running campaign stays near 0.4 MB instead of SQLite's default 4 MB."""

JOURNAL_SIZE_LIMIT_BYTES = 1 << 20
"""A checkpointed WAL is truncated to at most this size, so the disk it takes is bounded."""

CAMPAIGN_STATUSES: tuple[str, ...] = ("running", "finished", "interrupted", "failed")
"""Allowed campaign statuses."""


def _dumps(name: str, data: Mapping[str, Any]) -> str:
    """JSON-encode a mapping or raise a DataError naming it."""
    try:
        return json.dumps(dict(data), sort_keys=True, allow_nan=True)
    except (TypeError, ValueError) as exc:
        raise DataError(
            f"{name}: expected a JSON-serializable mapping (numbers, strings, lists), "
            f"found {exc}; convert arrays with .tolist() first"
        ) from exc


def _check_campaign_status(status: str) -> None:
    if status not in CAMPAIGN_STATUSES:
        raise DataError(f"campaign status: expected one of {CAMPAIGN_STATUSES}, found {status!r}")


@translate_sqlite_errors
class Store(Closing, StoreQueries):
    """A graspilc experiment store in one SQLite file: its queries, and every write.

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
        fresh = inspect_existing(self.path)
        if not readonly and is_read_only(self.path):
            raise StoreError(
                f"cannot write to the store {self.path}: it is read-only here (file or "
                "folder permissions, or read-only media); reading works (`graspilc runs "
                "list`, `runs show`, `report`, `runs export`); to run or resume a campaign, "
                "copy the store to a writable folder or give another --store"
            )
        try:
            self._conn = connect(self.path, readonly=readonly)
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
                initialize(self._conn, self.path)
            else:
                migrate(self._conn)
            self._conn.execute("PRAGMA journal_mode = WAL")
            self._conn.execute("PRAGMA synchronous = FULL")
            self._conn.execute(f"PRAGMA wal_autocheckpoint = {WAL_AUTOCHECKPOINT_PAGES}")
            self._conn.execute(f"PRAGMA journal_size_limit = {JOURNAL_SIZE_LIMIT_BYTES}")
        except (sqlite3.Error, StoreError) as exc:
            self._conn.close()
            if isinstance(exc, StoreError):
                raise
            raise explain_sqlite(exc, self.path) from exc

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
        lock = CampaignLock(self.path, campaign_id)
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
                (utc_now(), status, _dumps("config", config), seed, __version__),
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
        stored in the same transaction as the stop reason of each of its ``runs`` runs,
        replacing an earlier refusal (a resume identifies a refused finger again). A finger
        given its model has never learned, so the stop reason of its runs (an earlier
        refusal) is cleared.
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
        cleared = [
            (
                "UPDATE runs SET stop_reason = NULL WHERE campaign_id = ? AND object = ? "
                "AND finger = ?",
                (campaign_id, object, finger),
            )
            for finger in models
        ]
        upserts = [
            (
                "INSERT INTO runs (campaign_id, object, finger, run, stop_reason) "
                "VALUES (?, ?, ?, ?, ?) ON CONFLICT (campaign_id, object, finger, run) "
                "DO UPDATE SET stop_reason = excluded.stop_reason",
                tuple(v.values()),
            )
            for v in stops
        ]
        self._insert_rows([("models", rows)], cleared + upserts)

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

    def _insert(self, table: str, *rows: Mapping[str, Any]) -> None:
        """Insert rows in one transaction (all or none); a duplicate key is a StoreError."""
        for values in rows:
            self._require_campaign(values["campaign_id"])
        self._insert_rows([(table, list(rows))])

    def _insert_rows(
        self,
        tables: Sequence[tuple[str, Sequence[Mapping[str, Any]]]],
        then: Sequence[tuple[str, tuple[Any, ...]]] = (),
    ) -> None:
        """Insert rows into several tables, then run ``then``'s statements, in one
        transaction (all or none)."""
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
                for sql, params in then:
                    self._conn.execute(sql, params)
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
                utc_now(),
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

    # --- tolerance studies ----------------------------------------------------------

    def create_study(self, name: str, spec: Mapping[str, Any]) -> int:
        """Store a new study (its specification, JSON-serializable) and return its id."""
        with self._conn:
            cursor = self._conn.execute(
                "INSERT INTO studies (created, name, spec, version) VALUES (?, ?, ?, ?)",
                (utc_now(), name, _dumps("spec", spec), __version__),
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
