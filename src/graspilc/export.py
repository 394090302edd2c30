"""Exports of a stored campaign for other tools: samples, models, designs, MATLAB.

:func:`export` writes one file:

``iterations`` (CSV or Parquet)
    Long form, one row per sample, the columns of :data:`graspilc.store.queries.EXPORT_COLUMNS`
    (units in the names: ``force_n``, ``servo_deg``, ...); :meth:`Store.export`.
``models`` (CSV)
    One row per identified model: sample period, ARX coefficients of ``P(z)`` in
    descending powers of z (space-separated, shortest round-trip floats), the parameter
    vector, fit in percent, contact position.
``designs`` (CSV)
    One row per design: Q, C, L and T as numerator and denominator in descending powers
    of z, and the design checks (margins, stability, integral action).
``mat`` (MATLAB ``.mat``, everything)
    Written with :func:`scipy.io.savemat`: a struct ``campaign`` (id, status, seed,
    configuration as JSON) and a struct ``data`` with one field per object and finger
    (``data.spool_thumb``) holding ``model``, ``design`` and the sample arrays stacked
    as runs x iterations x samples (``force_n(run, iteration, :)``, NaN where nothing is
    stored), ``status`` (1 ok, 0 failed, NaN absent) and ``error_norm_n``. MATLAB
    indices are 1-based: run r, iteration j is ``(r + 1, j + 1, :)``.
"""

from __future__ import annotations

import csv
import json
import re
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from graspilc.atomicfile import written_atomically
from graspilc.errors import StoreError
from graspilc.report.tables import flatten
from graspilc.store import Store
from graspilc.store.queries import EXPORT_UNITS
from graspilc.store.records import ARRAY_FIELDS, Grouped

__all__ = [
    "WHAT",
    "FORMATS",
    "MODEL_COLUMNS",
    "SYSTEMS",
    "MAT_LIMIT_SAMPLES",
    "model_rows",
    "design_rows",
    "mat_data",
    "export",
]

WHAT: tuple[str, ...] = ("iterations", "models", "designs")
"""What a CSV or Parquet export holds; a ``mat`` export holds all of it."""
FORMATS: tuple[str, ...] = ("csv", "parquet", "mat")
"""Export formats."""
MODEL_COLUMNS: tuple[str, ...] = (
    "campaign",
    "object",
    "finger",
    "dt_s",
    "num_desc_z",
    "den_desc_z",
    "theta",
    "fit_simulation_percent",
    "fit_one_step_percent",
    "contact_deg",
    "identification_samples",
)
"""Columns of the models export."""
SYSTEMS: tuple[str, ...] = ("Q", "C", "L", "T")
"""Transfer functions of a design, in export order."""
MAT_LIMIT_SAMPLES = 1 << 25
"""Most samples of one stacked array of a ``.mat`` export (256 MiB of float64); the
runs x iterations x samples of a real campaign are far fewer."""


def _coefficients(values: Iterable[float]) -> str:
    """Coefficients as space-separated shortest round-trip floats."""
    return " ".join(repr(float(v)) for v in values)


def _pairs(store: Store, campaign_id: int, grouped: Grouped) -> list[tuple[str, str]]:
    """(object, finger) pairs with a model, a design or an iteration, in stored order."""
    info = store.campaign(campaign_id)
    objects = dict.fromkeys([*info.objects, *(o for o, _ in grouped)])
    fingers = dict.fromkeys([*info.config.get("fingers", []), *(f for _, f in grouped)])
    return [
        (o, f)
        for o in objects
        for f in fingers
        if (o, f) in grouped
        or store.model(campaign_id, o, f) is not None
        or store.design(campaign_id, o, f) is not None
    ]


def model_rows(store: Store, campaign_id: int) -> list[dict[str, Any]]:
    """One row per identified model of a campaign (the models export)."""
    rows = []
    for obj, finger in _pairs(store, campaign_id, store.iterations(campaign_id)):
        m = store.model(campaign_id, obj, finger)
        if m is None:
            continue
        rows.append(
            {
                "campaign": campaign_id,
                "object": obj,
                "finger": finger,
                "dt_s": m.dt,
                "num_desc_z": _coefficients(m.num),
                "den_desc_z": _coefficients(m.den),
                "theta": _coefficients(m.theta),
                "fit_simulation_percent": m.fit.get("simulation", float("nan")),
                "fit_one_step_percent": m.fit.get("one_step", float("nan")),
                "contact_deg": m.contact_deg,
                "identification_samples": int(m.y.size),
            }
        )
    return rows


def design_rows(store: Store, campaign_id: int) -> list[dict[str, Any]]:
    """One row per design of a campaign (the designs export); checks flattened by name."""
    rows = []
    for obj, finger in _pairs(store, campaign_id, store.iterations(campaign_id)):
        d = store.design(campaign_id, obj, finger)
        if d is None:
            continue
        row: dict[str, Any] = {"campaign": campaign_id, "object": obj, "finger": finger}
        row["dt_s"] = d.dt
        for name in SYSTEMS:
            num, den = getattr(d, name)
            row[f"{name}_num_desc_z"] = _coefficients(num)
            row[f"{name}_den_desc_z"] = _coefficients(den)
        checks = dict(flatten(d.checks))
        row |= {f"check.{k}": v for k, v in checks.items()}
        rows.append(row)
    return rows


def _write_csv(path: Path, rows: list[dict[str, Any]], columns: Iterable[str]) -> None:
    names = list(dict.fromkeys([*columns, *(k for r in rows for k in r)]))
    with path.open("w", newline="", encoding="utf-8") as file:
        writer = csv.DictWriter(file, fieldnames=names, restval="")
        writer.writeheader()
        writer.writerows(rows)


def _field(text: str) -> str:
    """A valid MATLAB struct field name (letters, digits, underscores; a letter first)."""
    name = re.sub(r"\W", "_", text)
    return name if name[:1].isalpha() else f"x{name}"


def mat_data(store: Store, campaign_id: int) -> dict[str, Any]:
    """The variables of the ``.mat`` export, as :func:`scipy.io.savemat` takes them."""
    info = store.campaign(campaign_id)
    grouped = store.iterations(campaign_id)
    data: dict[str, Any] = {}
    for obj, finger in _pairs(store, campaign_id, grouped):
        entry: dict[str, Any] = {"object": obj, "finger": finger}
        m = store.model(campaign_id, obj, finger)
        if m is not None:
            entry["model"] = {
                "num": m.num,
                "den": m.den,
                "dt_s": m.dt,
                "theta": m.theta,
                "fit_simulation_percent": m.fit.get("simulation", np.nan),
                "fit_one_step_percent": m.fit.get("one_step", np.nan),
                "u_deg": m.u,
                "y_n": m.y,
                "contact_deg": m.contact_deg,
            }
        d = store.design(campaign_id, obj, finger)
        if d is not None:
            design: dict[str, Any] = {"dt_s": d.dt, "checks_json": json.dumps(dict(d.checks))}
            for name in SYSTEMS:
                design[f"{name}_num"], design[f"{name}_den"] = getattr(d, name)
            entry["design"] = design
        runs = grouped.get((obj, finger), {})
        if runs:
            its = [it for r in runs.values() for it in r.values()]
            shape = (max(runs) + 1, max(it.iteration for it in its) + 1)
            n = max(it.n_samples for it in its)
            if shape[0] * shape[1] * n > MAT_LIMIT_SAMPLES:
                raise StoreError(
                    f"a .mat export of {obj}, {finger} would hold {shape[0]} runs x "
                    f"{shape[1]} iterations x {n} samples, more than {MAT_LIMIT_SAMPLES} per "
                    "array; export it as CSV (--format csv), which streams the samples"
                )
            arrays = {EXPORT_UNITS[f]: np.full((*shape, n), np.nan) for f in ARRAY_FIELDS}
            status = np.full(shape, np.nan)
            norms = np.full(shape, np.nan)
            for it in its:
                for f in ARRAY_FIELDS:
                    arrays[EXPORT_UNITS[f]][it.run, it.iteration, : it.n_samples] = getattr(it, f)
                status[it.run, it.iteration] = 1.0 if it.status == "ok" else 0.0
                norms[it.run, it.iteration] = it.error_norm
            entry |= arrays | {"status": status, "error_norm_n": norms}
        data[_field(f"{obj}_{finger}")] = entry
    campaign = {
        "id": info.id,
        "status": info.status,
        "created": info.created,
        "seed": -1 if info.seed is None else info.seed,
        "version": info.version,
        "config_json": json.dumps(info.config, sort_keys=True),
    }
    return {"campaign": campaign, "data": data}


def export(
    store: Store, campaign_id: int, path: str | Path, format: str = "csv", what: str = "iterations"
) -> Path:
    """Write one export file of a campaign.

    Parameters
    ----------
    store : Store
        Open experiment store.
    campaign_id : int
        Campaign to export.
    path : str or Path
        Output file, written whole or not at all (:func:`graspilc.atomicfile.written_atomically`):
        missing folders are created, an existing file is replaced only once the export is
        complete.
    format : {"csv", "parquet", "mat"}
        ``parquet`` needs pyarrow and holds iterations only; ``mat`` holds everything.
    what : {"iterations", "models", "designs"}
        What a CSV holds (ignored by ``mat``).

    Returns
    -------
    Path
        The file written.

    Raises
    ------
    StoreError
        Unknown format or contents, a path that cannot hold a file, or the file cannot be
        written (nothing is then left at ``path`` nor beside it).
    """
    if format not in FORMATS:
        raise StoreError(f"export format: expected one of {', '.join(FORMATS)}, found {format!r}")
    if what not in WHAT:
        raise StoreError(f"export contents: expected one of {', '.join(WHAT)}, found {what!r}")
    path = Path(path)
    if format != "mat" and what == "iterations":
        return store.export(campaign_id, path, format)
    if format == "parquet":
        raise StoreError(
            f"a parquet export holds iterations only, found {what!r}; export {what} with "
            "--format csv or everything with --format mat"
        )
    # Everything is read before the file is opened: a refused read writes nothing.
    if format == "mat":
        from scipy.io import savemat

        data = mat_data(store, campaign_id)
        with written_atomically(path) as partial:
            savemat(partial, data, long_field_names=True, oned_as="row")
        return path
    if what == "models":
        rows, columns = model_rows(store, campaign_id), MODEL_COLUMNS
    else:
        rows, columns = design_rows(store, campaign_id), ("campaign", "object", "finger")
    with written_atomically(path) as partial:
        _write_csv(partial, rows, columns)
    return path
