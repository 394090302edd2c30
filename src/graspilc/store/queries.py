"""The read side of the experiment store: every query, and the long-form export.

:class:`StoreQueries` is what :class:`graspilc.store.Store` answers without writing:
campaigns, models, designs, learning runs and their resume state, iterations and their
statistics, tolerance studies, the process running a campaign, and the export of a
campaign's samples in long form (:data:`EXPORT_COLUMNS`). It only reads, so a store
opened read-only (``Store(path, readonly=True)``: a read-only folder, read-only media)
answers all of it and stays byte for byte as it was.
"""

from __future__ import annotations

import csv
import sqlite3
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from graspilc.atomicfile import written_atomically
from graspilc.errors import StoreError
from graspilc.readfile import parse_json
from graspilc.store.file import CampaignLock, translate_sqlite_errors
from graspilc.store.records import (
    ARRAY_FIELDS,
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
)

__all__ = [
    "EXPORT_UNITS",
    "EXPORT_COLUMNS",
    "StoreQueries",
    "MAX_STORED_INDEX",
]

MAX_STORED_INDEX = 100_000
"""Largest run or iteration index read from a store: a campaign has at most 1000 of each;
an index beyond this one is a damaged or altered store, refused before anything is sized
by it (a report's axes, a .mat export's arrays)."""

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

Float64Array = npt.NDArray[np.float64]


@translate_sqlite_errors
class StoreQueries:
    """The queries of a :class:`graspilc.store.Store` over its open connection.

    Not opened by itself: :class:`graspilc.store.Store` opens the file (for reading
    only with ``readonly=True``) and adds the writes. Every public method turns a
    SQLite failure into a :class:`~graspilc.errors.StoreError` that says what to do.
    """

    path: Path
    """The store file."""
    _conn: sqlite3.Connection

    # --- campaigns ------------------------------------------------------------------

    def holder(self, campaign_id: int) -> str | None:
        """The live process running a campaign (pid, host, since), or None.

        A campaign stored as ``running`` with no holder was killed: resume it.
        """
        return CampaignLock(self.path, campaign_id).holder()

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
                    config=self._json(config, f"campaign {cid}'s configuration"),
                    seed=seed,
                    version=version,
                    objects=tuple(dict.fromkeys(o for (o,) in objects)),
                    iterations_done=done,
                    grasps_done=grasps,
                    grasps_planned=_planned(self._json(config, f"campaign {cid}'s configuration")),
                )
            )
        return result

    def _json(self, text: Any, what: str) -> dict[str, Any]:
        """A stored JSON mapping, or a StoreError saying the store is damaged (never a crash)."""
        try:
            value = parse_json(text, what, StoreError) if isinstance(text, str) else None
        except StoreError as exc:
            raise StoreError(
                f"the store {self.path} is damaged: {exc}; restore it from a backup"
            ) from None
        if not isinstance(value, dict):
            raise StoreError(
                f"the store {self.path} is damaged: {what} is not a JSON table (found "
                f"{str(text)[:40]!r}); restore it from a backup"
            )
        return value

    def _require_campaign(self, campaign_id: int) -> None:
        found = self._conn.execute("SELECT 1 FROM campaigns WHERE id = ?", (campaign_id,))
        if found.fetchone() is None:
            ids = [r[0] for r in self._conn.execute("SELECT id FROM campaigns ORDER BY id")]
            raise StoreError(
                f"no campaign {campaign_id!r} in {self.path}: stored campaigns are "
                f"{ids or 'none'}; `graspilc runs list` shows them"
            )

    # --- models and designs ---------------------------------------------------------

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
            fit=self._json(fit, f"the model fit of {object}, {finger}"),
            u=decode_array(u),
            y=decode_array(y),
        )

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
            checks=self._json(values["checks"], f"the design checks of {object}, {finger}"),
        )

    # --- learning runs and their resume state ---------------------------------------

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
            guard=self._json(guard, f"the guard of run {run} of {object}, {finger}"),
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

    # --- iterations -----------------------------------------------------------------

    def _iter_iterations(
        self, campaign_id: int, where: str = "", params: tuple[Any, ...] = ()
    ) -> Iterator[Iteration]:
        """Yield a campaign's iterations (those ``where`` adds a condition for) in run order."""
        self._require_campaign(campaign_id)
        rows = self._conn.execute(
            "SELECT object, finger, run, iteration, status, note, saved, n_samples, "
            + ", ".join(ARRAY_FIELDS)
            + f" FROM iterations WHERE campaign_id = ? {where} "
            "ORDER BY (SELECT rowid FROM runs r WHERE r.campaign_id = iterations.campaign_id "
            "AND r.object = iterations.object AND r.finger = iterations.finger "
            "AND r.run = iterations.run), iteration",
            (campaign_id, *params),
        )
        for obj, finger, run, iteration, status, note, saved, n, *blobs in rows:
            if not (0 <= run <= MAX_STORED_INDEX and 0 <= iteration <= MAX_STORED_INDEX):
                raise StoreError(
                    f"the store {self.path} is damaged: campaign {campaign_id} holds run "
                    f"{run}, iteration {iteration} of {obj}, {finger}; expected indices of "
                    f"0 to {MAX_STORED_INDEX}; restore it from a backup"
                )
            arrays = {name: decode_array(b, n) for name, b in zip(ARRAY_FIELDS, blobs, strict=True)}
            yield Iteration(
                obj, finger, run, iteration, **arrays, status=status, note=note, saved=saved
            )

    def best_grasp(self, campaign_id: int, object: str, finger: str) -> Iteration | None:
        """The ``ok`` grasp of an object and finger with the smallest error norm, or None.

        Its feedforward is what the grasp library keeps: validated by the grasp that
        applied it. Ties go to the earliest run and iteration.
        """
        self._require_campaign(campaign_id)
        row = self._conn.execute(
            "SELECT run, iteration FROM iterations WHERE campaign_id = ? AND object = ? "
            "AND finger = ? AND status = 'ok' AND error_norm IS NOT NULL "
            "ORDER BY error_norm, run, iteration LIMIT 1",
            (campaign_id, object, finger),
        ).fetchone()
        if row is None:
            return None
        for it in self._iter_iterations(campaign_id, "AND object = ? AND finger = ? "
                                        "AND run = ? AND iteration = ?",
                                        (object, finger, *row)):  # fmt: skip
            return it
        return None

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
                    self._json(spec, f"study {sid}'s specification"),
                    version,
                    tuple(
                        StudySample(k, c, self._json(p, f"study {sid}, sample {k}"), n)
                        for k, c, p, n in samples
                    ),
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
        with written_atomically(path) as partial:
            if format == "csv":
                self._export_csv(campaign_id, partial)
            else:
                self._export_parquet(campaign_id, partial)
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
