"""Figures and the HTML report of a stored campaign.

:func:`write_report` reads one campaign from a :class:`~graspilc.store.Store` and writes
a folder with every figure as PNG and SVG and one ``index.html`` that shows them (no
JavaScript, no external address; it links only the figure files next to it, so the
folder moves and is shared whole). Per
object and finger the figures are, named ``{kind}_{object}_{finger}.png`` / ``.svg``:

``fit``
    Identification: measured force and the identified ARX model's simulated force over
    the identification log, with the fit in percent; the servo command below.
``bode``
    Magnitude (dB) and phase (degrees) of the plant P and the controller C up to the
    Nyquist frequency (Hz).
``loop``
    Sensitivity S, complementary sensitivity T and loop gain P·C of the design (dB), the
    loop's phase below, with the gain and phase margins marked at their crossovers.
``convergence``
    The convergence bound of the campaign's learning law, analysed with the stored
    design's closed loop T as the true loop (:func:`graspilc.convergence.analyze`).
``force_time``
    Measured force against the reference (N) over time (s) for iterations 0, 1, 2 and
    the last one: mean over the ``ok`` runs with the min-max band.
``feedforward``
    The learned feedforward u^f (N) over time, mean over runs, one line per iteration.
``error_time``
    Mean tracking error (N) over time (s) for iterations 0, 1 and 2, with the min-max
    band over the learning runs (``ok`` iterations only).
``model_path``
    The model the runs fitted to their learning grasps against the identified one
    (``|P|`` at T's bandwidth), the design's stated uncertainty, and the redesigns.
``error_norm``
    Mean error norm ``||e||_2`` (N) per iteration with the min-max band over runs, and
    the norm the convergence analysis predicts from the measured iteration 0 (with the
    sensor noise); a visible warning when measurement and prediction disagree.

The campaign's records are read by :mod:`graspilc.report.data`; the first four figures
are drawn by :mod:`graspilc.report.design_figures`, the others by
:mod:`graspilc.report.learning_figures` (:data:`FIGURE_MAKERS`). Next to every figure a
``stem.json`` holds the arrays it draws (written by the same calls that draw them,
:mod:`graspilc.report.plotting`), so the figures can be checked and re-plotted from data.

The page also has tables of the error norms per iteration (as
:meth:`Store.iteration_stats` computes them, with the reduction from iteration 0), the
identified models, the design checks and the configuration. A partial campaign
(running, interrupted, failed iterations, runs stopped early) gets every figure its data
allows, and a list of what is missing.
"""

from __future__ import annotations

import html
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import matplotlib.style
import numpy as np
import numpy.typing as npt
from matplotlib.figure import Figure

from graspilc.atomicfile import written_into
from graspilc.errors import GraspilcError, StoreError
from graspilc.library import held_force
from graspilc.report.data import FigureFile, Pair, Report, collect, note_missing
from graspilc.report.design_figures import bode_figure, convergence_figure, fit_figure, loop_figure
from graspilc.report.learning_figures import (
    error_norm_figure,
    error_time_figure,
    feedforward_figure,
    force_time_figure,
    model_path_figure,
)
from graspilc.report.plotting import STYLE, Sidecar, save_figure, slug
from graspilc.report.tables import (
    CSS,
    flatten,
    format_number,
    format_setting,
    html_table,
    shown_config,
)
from graspilc.store import Store

__all__ = ["FIGURE_KINDS", "FIGURE_MAKERS", "write_report"]

Array = npt.NDArray[np.float64]

FIGURE_KINDS: tuple[str, ...] = (
    "fit",
    "bode",
    "loop",
    "convergence",
    "force_time",
    "feedforward",
    "error_time",
    "model_path",
    "error_norm",
)
"""Figures drawn per object and finger, in page order; files ``{kind}_{object}_{finger}``."""

FIGURE_MAKERS: dict[str, Callable[[Pair, Report, Sidecar], tuple[Figure, str]]] = {
    "fit": fit_figure,
    "bode": bode_figure,
    "loop": loop_figure,
    "convergence": convergence_figure,
    "force_time": force_time_figure,
    "feedforward": feedforward_figure,
    "error_time": error_time_figure,
    "model_path": model_path_figure,
    "error_norm": error_norm_figure,
}
"""The function drawing each figure kind: ``(pair, report, sidecar) -> (figure, caption)``."""


def _draw(report: Report, folder: Path) -> None:
    """Draw every figure the data allows; note each one that cannot be drawn."""
    used: set[str] = set()
    for p in report.pairs:
        drawable = {
            "fit": p.model is not None,
            "bode": p.model is not None or p.design is not None,
            "loop": p.model is not None and p.design is not None,
            "convergence": p.design is not None,
            "force_time": bool(p.runs),
            "feedforward": bool(p.runs),
            "error_time": bool(p.runs),
            "model_path": bool(p.model_path and p.model_path["ratios"]),
            "error_norm": bool(p.runs),
        }
        figures = report.figures.setdefault((p.object, p.finger), [])
        for kind in FIGURE_KINDS:
            if not drawable[kind]:
                continue  # the missing record is already noted
            data: Sidecar = {}
            try:
                fig, caption = FIGURE_MAKERS[kind](p, report, data)
            except GraspilcError as exc:
                report.missing.append(f"{kind} figure of {p.label} not drawn: {exc}")
                continue
            stem = base = f"{kind}_{slug(p.object)}_{slug(p.finger)}"
            suffix = 2
            while stem in used:
                stem, suffix = f"{base}-{suffix}", suffix + 1
            used.add(stem)
            save_figure(fig, folder, stem, data)
            figures.append(FigureFile(kind, stem, caption))


def _poly(coeffs: Array) -> str:
    return "[" + ", ".join(f"{c:.6g}" for c in coeffs) + "]"


def _stats_rows(report: Report) -> list[list[Any]]:
    rows = []
    for p in report.pairs:
        first = next((s.mean for s in p.stats if s.iteration == 0), math.nan)
        for s in p.stats:
            reduction = 100.0 * (1.0 - s.mean / first) if first else math.nan
            rows.append(
                [s.object, s.finger, s.iteration, s.runs, s.failed, s.mean, s.min, s.max, reduction]
            )
    return rows


def _check_rows(report: Report) -> list[list[Any]]:
    rows: list[list[Any]] = []
    for p in report.pairs:
        if p.design is None:
            continue
        for name, value in flatten(p.design.checks):
            if _is_records(value):  # the learning candidates: a table of their own
                continue
            shown = value
            if name == "gain_margin" and isinstance(value, float) and value > 0:
                shown = f"{value:.4g} ({20 * math.log10(value):.1f} dB)"
            elif isinstance(value, list):
                shown = ", ".join(format_number(v) for v in value)
            rows.append([p.object, p.finger, name, format_number(shown)])
    return rows


def _is_records(value: Any) -> bool:
    return isinstance(value, list) and bool(value) and all(isinstance(v, dict) for v in value)


def _candidate_table(report: Report) -> str:
    """Every design's learning-filter candidates, one row each, one column per field."""
    rows: list[dict[str, Any]] = []
    for p in report.pairs:
        if p.design is None:
            continue
        for _name, value in flatten(p.design.checks):
            if _is_records(value):
                rows += [{"object": p.object, "finger": p.finger} | dict(flatten(c)) for c in value]
    columns = list(dict.fromkeys(k for r in rows for k in r))
    return html_table(
        columns or ["object", "finger"],
        [[_cell(r.get(c)) for c in columns] for r in rows],
        "candidate-table",
    )


def _cell(value: Any) -> Any:
    if value is None:
        return "none"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, list):
        return ", ".join(format_number(v) for v in value)
    return value


def _figure_html(fig: FigureFile, label: str) -> str:
    png, svg = html.escape(f"{fig.stem}.png"), html.escape(f"{fig.stem}.svg")
    data = html.escape(f"{fig.stem}.json")
    alt = html.escape(f"{fig.kind.replace('_', ' ')} figure of {label}")
    return (
        f'<figure id="{html.escape(fig.stem)}"><a href="{svg}"><img src="{png}" alt="{alt}">'
        f"</a><figcaption>{html.escape(fig.caption)} "
        f'(<a href="{svg}">SVG</a>, <a href="{png}">PNG</a>, <a href="{data}">data</a>)'
        "</figcaption></figure>"
    )


def _page(report: Report) -> str:
    info = report.info
    e = html.escape
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>graspilc campaign {info.id}</title><style>{CSS}</style></head><body>",
        f"<h1>graspilc campaign {info.id}</h1>",
        f"<p>Status <strong>{e(info.status)}</strong>, created {e(info.created)}, "
        f"seed {e(str(info.seed))}, graspilc {e(info.version)}; "
        f"{info.iterations_done} stored iteration(s); objects: "
        f"{e(', '.join(info.objects) or 'none')}.</p>",
    ]
    if report.disagreements:
        items = "".join(f"<li>{e(m)}</li>" for m in report.disagreements)
        parts += [
            '<h2 id="disagreements">Measurement and analysis disagree</h2>',
            f'<ul class="disagree">{items}</ul>',
        ]
    parts += ['<h2 id="missing">What is missing</h2>']
    if report.missing:
        items = "".join(f"<li>{e(m)}</li>" for m in report.missing)
        parts.append(f'<ul class="missing">{items}</ul>')
    else:
        parts.append("<p>Nothing: every configured iteration is stored and succeeded.</p>")
    parts += [
        '<h2 id="error-norms">Error norm per iteration</h2>',
        "<p>Euclidean norm ||e||<sub>2</sub> (N) of each run's error array over the "
        "<code>ok</code> runs; reduction is 1 - mean / mean of iteration 0.</p>",
        html_table(
            [
                "object",
                "finger",
                "iteration",
                "runs ok",
                "failed",
                "mean (N)",
                "min (N)",
                "max (N)",
                "reduction from iteration 0 (%)",
            ],
            _stats_rows(report),
            "error-norm-table",
        ),
    ]
    for p in report.pairs:
        parts.append(f"<h2>{e(p.label)}</h2>")
        figures = report.figures.get((p.object, p.finger), [])
        parts += [_figure_html(f, p.label) for f in figures] or ["<p>No figure.</p>"]
    parts += [
        '<h2 id="models">Identified models</h2>',
        html_table(
            [
                "object",
                "finger",
                "numerator (descending z)",
                "denominator (descending z)",
                "dt (s)",
                "fit (%)",
            ],
            [
                [
                    p.object,
                    p.finger,
                    _poly(p.model.num),
                    _poly(p.model.den),
                    p.model.dt,
                    ", ".join(f"{k}: {v:.2f}" for k, v in p.model.fit.items()),
                ]
                for p in report.pairs
                if p.model is not None
            ],
            "model-table",
            numeric=[False, False, False, False, True, False],
        ),
        '<h2 id="checks">Design checks</h2>',
        html_table(
            ["object", "finger", "check", "value"],
            _check_rows(report),
            "check-table",
            numeric=[False, False, False, True],
        ),
        '<h3 id="candidates">Learning filter candidates</h3>',
        "<p>Every D and gain schedule the design judged on the worst plant of the model's "
        "uncertainty set; the choice is in the checks above.</p>",
        _candidate_table(report),
        '<h2 id="failed">Failed iterations</h2>',
        html_table(
            ["object", "finger", "run", "iteration", "fault"],
            [
                [it.object, it.finger, it.run, it.iteration, it.note]
                for p in report.pairs
                for runs in p.runs.values()
                for it in runs.values()
                if it.status != "ok"
            ],
            "failed-table",
        ),
        '<h2 id="library">What the grasp library keeps from this campaign</h2>',
        "<p>Per object and finger, the stored grasp with the smallest error norm: its "
        "feedforward is what <code>graspilc run --warm-start</code> begins from.</p>",
        html_table(
            ["object", "finger", "force (N)", "||e|| (N)", "from"],
            [[w.object, w.finger, held_force(w), w.error_norm, w.source] for w in report.library],
            "library-table",
            numeric=[False, False, True, True, False],
        ),
        '<h2 id="config">Configuration</h2>',
        html_table(
            ["field", "value"],
            [[k, format_setting(v)] for k, v in flatten(shown_config(info.config))],
            "config-table",
            numeric=[False, False],
        ),
        "</body></html>",
    ]
    return "\n".join(parts) + "\n"


def write_report(store: Store, campaign_id: int, out_dir: str | Path) -> Path:
    """Write the figures and the HTML page of one campaign into a folder.

    Parameters
    ----------
    store : Store
        Open experiment store.
    campaign_id : int
        Campaign to report on.
    out_dir : str or Path
        Folder to write into (created if needed); files of the same name are replaced.

    Returns
    -------
    Path
        The page, ``out_dir / "index.html"``.

    Raises
    ------
    StoreError
        If the campaign does not exist, or the folder cannot be written.
    DataError
        If the campaign has no model, design or iteration stored.
    """
    report = collect(store, campaign_id)
    note_missing(report)
    folder = Path(out_dir)
    try:
        with written_into(folder, "report") as stage:  # whole, or the folder as it was
            with matplotlib.style.context(STYLE):
                _draw(report, stage)
            (stage / "index.html").write_text(_page(report), encoding="utf-8")
        page = folder / "index.html"
    except StoreError:
        raise
    except OSError as exc:
        raise StoreError(
            f"cannot write the report into {folder}: {exc}; pass a writable folder (--out DIR)"
        ) from exc
    return page
