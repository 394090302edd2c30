"""What a campaign's report is drawn from: its records per object and finger, and its gaps.

:func:`collect` reads one campaign from a :class:`~graspilc.store.Store` into a
:class:`Report`: a :class:`Pair` (model, design, iterations, error-norm statistics) per
object and finger. :func:`note_missing` lists what a partial campaign lacks (status,
records, iterations, failed iterations, runs stopped early); the figures add to that
list what they leave out. :func:`stack_runs` lines up the ``ok`` runs of one iteration
for a figure, and :func:`campaign_law` rebuilds the campaign's learning law for a
stored design.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from graspilc import ilc, planning
from graspilc.campaign import model_path
from graspilc.config import CampaignConfig, WarmEntry
from graspilc.errors import DataError
from graspilc.library import entries
from graspilc.lti import make_tf
from graspilc.store import Store
from graspilc.store.records import (
    CampaignInfo,
    DesignRecord,
    Grouped,
    Iteration,
    IterationStats,
    ModelRecord,
    RunInfo,
)

__all__ = [
    "Pair",
    "FigureFile",
    "Report",
    "collect",
    "format_ranges",
    "note_missing",
    "ok_iterations",
    "stack_runs",
    "last_ok_iteration",
    "campaign_law",
]

Array = npt.NDArray[np.float64]


@dataclass
class Pair:
    """Everything stored for one object and finger."""

    object: str
    finger: str
    model: ModelRecord | None
    design: DesignRecord | None
    runs: dict[int, dict[int, Iteration]]
    stats: list[IterationStats]
    model_path: dict[str, Any] | None = None
    """The model the runs fitted to their grasps (:func:`graspilc.campaign.model_path`)."""

    @property
    def label(self) -> str:
        return f"{self.object} / {self.finger}"


@dataclass
class FigureFile:
    """One figure written to the report folder (``stem.png`` and ``stem.svg``)."""

    kind: str
    stem: str
    caption: str


@dataclass
class Report:
    """What the page is built from; ``missing`` collects what could not be shown."""

    info: CampaignInfo
    pairs: list[Pair]
    run_info: list[RunInfo]
    figures: dict[tuple[str, str], list[FigureFile]] = field(default_factory=dict)
    missing: list[str] = field(default_factory=list)
    disagreements: list[str] = field(default_factory=list)
    library: list[WarmEntry] = field(default_factory=list)
    """What the store's grasp library keeps from this campaign (its best grasps)."""


def _names(values: Iterable[Any]) -> list[str]:
    """Distinct strings, in first-seen order; anything else is dropped."""
    return list(dict.fromkeys(v for v in values if isinstance(v, str)))


def collect(store: Store, campaign_id: int) -> Report:
    """Read one campaign: a :class:`Pair` per configured or stored object and finger.

    Raises
    ------
    StoreError
        If the campaign does not exist.
    DataError
        If the campaign has no model, design or iteration stored.
    """
    info = store.campaign(campaign_id)
    grouped: Grouped = store.iterations(campaign_id)
    stats = store.iteration_stats(campaign_id)
    config = info.config
    objects = _names([*config.get("objects", []), *info.objects, *(o for o, _ in grouped)])
    fingers = _names([*config.get("fingers", []), *(f for _, f in grouped)])
    configured = {(o, f) for o in config.get("objects", []) for f in config.get("fingers", [])}
    run_info = store.runs(campaign_id)
    pairs = []
    for obj in objects:
        for finger in fingers:
            pair = Pair(
                obj,
                finger,
                store.model(campaign_id, obj, finger),
                store.design(campaign_id, obj, finger),
                grouped.get((obj, finger), {}),
                [s for s in stats if (s.object, s.finger) == (obj, finger)],
            )
            if pair.model or pair.design or pair.runs or (obj, finger) in configured:
                pair.model_path = model_path(store, campaign_id, obj, finger, run_info)
                pairs.append(pair)
    if not any(p.model or p.design or p.runs for p in pairs):
        raise DataError(
            f"campaign {campaign_id} ({info.status}) has nothing to report: expected an "
            "identified model, a design or a stored iteration, found none; run or resume "
            "the campaign first, or pick another id (`graspilc runs list`)"
        )
    return Report(info, pairs, run_info, library=entries(store, campaign_id))


def format_ranges(values: Sequence[int]) -> str:
    """``[0, 1, 2, 5]`` -> ``"0-2, 5"``."""
    out: list[str] = []
    for v in sorted(values):
        if out and v == int(out[-1].split("-")[-1]) + 1:
            out[-1] = f"{out[-1].split('-')[0]}-{v}"
        else:
            out.append(str(v))
    return ", ".join(out)


def note_missing(report: Report) -> None:
    """Note campaign status, missing records and iterations, and failed iterations."""
    info, config = report.info, report.info.config
    if info.status != "finished":
        report.missing.append(
            f"campaign status is '{info.status}': the report shows the "
            f"{info.iterations_done} iterations stored so far"
        )
    runs, last = config.get("runs"), config.get("iterations")
    stops = {(r.object, r.finger, r.run): r.stop_reason for r in report.run_info}
    for p in report.pairs:
        if p.model is None:
            report.missing.append(f"{p.label}: no identified model (no fit or Bode plot of P)")
        if p.design is None:
            report.missing.append(f"{p.label}: no design (no Bode plot of C, no convergence bound)")
        if not p.runs:
            report.missing.append(f"{p.label}: no learning iterations stored")
        elif isinstance(runs, int) and isinstance(last, int):
            gaps = []
            for run in range(runs):
                if stops.get((p.object, p.finger, run)):
                    continue
                absent = [j for j in range(last + 1) if j not in p.runs.get(run, {})]
                if absent:
                    gaps.append(f"run {run}: iteration(s) {format_ranges(absent)}")
            stored = sum(len(r) for r in p.runs.values())
            if gaps:
                report.missing.append(
                    f"{p.label}: {stored} of {runs * (last + 1)} configured iterations "
                    f"stored; missing {'; '.join(gaps)}"
                )
        failed = sum(it.status != "ok" for r in p.runs.values() for it in r.values())
        if failed:
            report.missing.append(
                f"{p.label}: {failed} failed iteration(s) left out of every figure and "
                "statistic (listed under Failed iterations)"
            )
    for (obj, finger, run), reason in stops.items():
        if reason:
            report.missing.append(f"{obj} / {finger} run {run} stopped early: {reason}")


def ok_iterations(p: Pair, iteration: int) -> list[Iteration]:
    """The ``ok`` runs' records of one iteration, by run."""
    return [
        runs[iteration]
        for runs in p.runs.values()
        if iteration in runs and runs[iteration].status == "ok"
    ]


def stack_runs(p: Pair, report: Report, j: int, field_name: str, what: str) -> tuple[Array, Array]:
    """Time (s) and the ``ok`` runs' arrays of iteration j, cut to the shortest run.

    ``field_name`` is the :class:`~graspilc.store.records.Iteration` array stacked (one row a
    run); ``what`` names the figure in the note a cut adds to ``report.missing``.
    """
    its = ok_iterations(p, j)
    if not its:
        raise DataError(f"{p.label}: no ok iteration {j} stored")
    n = min(it.n_samples for it in its)
    if any(it.n_samples != n for it in its):
        report.missing.append(
            f"{p.label}: iteration {j} runs have different lengths, the {what} figure shows "
            f"their first {n} samples"
        )
    return its[0].time_s[:n], np.array([getattr(it, field_name)[:n] for it in its])


def last_ok_iteration(p: Pair) -> int:
    """The last iteration with an ``ok`` run.

    Raises
    ------
    DataError
        If no iteration has an ``ok`` run.
    """
    done = [j for j in {j for runs in p.runs.values() for j in runs} if ok_iterations(p, j)]
    if not done:
        raise DataError(f"{p.label}: expected an ok iteration, found none")
    return max(done)


def campaign_law(config: CampaignConfig, design: DesignRecord) -> tuple[ilc.Law, str]:
    """The campaign's learning law for one design, and a one-line description of it."""
    learning = design.checks.get("learning")
    law = planning.make_law(
        config, make_tf(*design.L, design.dt), make_tf(*design.T, design.dt), learning
    )
    cutoff, decay = planning.law_settings(config, learning)
    described = {
        "paper": f"paper's law D (uf + γ_j L e), γ = {config.gain:g}"
        + ("" if decay is None else f" decaying from update {decay} (γ/2, γ/3, ...)")
        + ", "
        + (
            f"D: zero-phase Butterworth order {config.filter_order}, cutoff {cutoff:g} Hz (|D|²)"
            if cutoff is not None
            else "D = 1"
        )
        + (" (designed from the model)" if learning is not None else ""),
        "p-type": f"P-type law, gain {config.ptype_gain:g}",
        "norm-optimal": f"norm-optimal law, ρ = {config.input_weight:g}, "
        f"λ = {config.step_weight:g}",
        "none": "no learning",
    }
    return law, described[config.law]
