"""Figures and a page for a tolerance study (:mod:`graspilc.tolerance`).

``graspilc report ID --study`` writes into a folder: ``spread.png``/``.svg`` (converged
error and reduction of every sample, per object), ``sensitivity.png``/``.svg`` (each
outcome against each varied parameter, with Spearman's ρ) and ``index.html`` (the
figures, the spread and the rank correlations, and the samples that failed).
"""

from __future__ import annotations

import html
from pathlib import Path
from typing import Any

from matplotlib.figure import Figure

from graspilc.atomicfile import written_into
from graspilc.errors import StoreError
from graspilc.report.plotting import save_figure
from graspilc.store import Store
from graspilc.tolerance import OUTCOMES, study_result

__all__ = ["LABELS", "SCALE", "spread_figure", "sensitivity_figure", "write_study_report"]

LABELS = {"converged_error_n": "converged error (N)", "reduction": "reduction (%)"}
SCALE = {"converged_error_n": 1.0, "reduction": 100.0}


def _values(out: dict[str, Any], obj: str, what: str) -> list[tuple[dict[str, Any], float]]:
    """(parameters, outcome in display units) of the samples that have the outcome."""
    return [
        (s["parameters"], SCALE[what] * s["outcomes"][obj][what])
        for s in out["samples"]
        if s["outcomes"].get(obj, {}).get(what) is not None
    ]


def spread_figure(out: dict[str, Any]) -> Figure:
    """Every sample's converged error and reduction, one column per object."""
    objects = list(out["spread"])
    fig = Figure(figsize=(3.2 * max(len(objects), 1) + 1, 5.5), layout="constrained")
    axes = fig.subplots(2, max(len(objects), 1), squeeze=False)
    for j, obj in enumerate(objects):
        for i, what in enumerate(OUTCOMES):
            ax, y = axes[i][j], [v for _, v in _values(out, obj, what)]
            ax.boxplot(y, widths=0.5)
            ax.plot([1.0] * len(y), y, "o", alpha=0.6)
            ax.set_xticks([1], [f"{obj} ({len(y)} samples)"])
            ax.set_ylabel(LABELS[what])
            ax.grid(True, alpha=0.3)
    fig.suptitle(f"study {out['study']} ({out['name']}): spread over the samples")
    return fig


def sensitivity_figure(out: dict[str, Any]) -> Figure:
    """Converged error against each varied parameter, per object, with Spearman's ρ."""
    varied, objects = out["varied"], list(out["spread"])
    fig = Figure(figsize=(3.0 * max(len(varied), 1), 2.6 * max(len(objects), 1) + 0.6))
    fig.set_layout_engine("constrained")
    axes = fig.subplots(max(len(objects), 1), max(len(varied), 1), squeeze=False)
    what = "converged_error_n"
    for i, obj in enumerate(objects):
        pairs = _values(out, obj, what)
        sens = out["sensitivity"][obj][what]
        for j, name in enumerate(varied):
            ax = axes[i][j]
            ax.plot([p[name] for p, _ in pairs], [v for _, v in pairs], "o")
            rho = sens["parameters"][name]["spearman"]
            mark = " (most)" if name == sens["moves_most"] else ""
            ax.set_title("ρ = –" if rho is None else f"ρ = {rho:+.2f}{mark}", fontsize=9)
            ax.set_xlabel(name)
            if j == 0:
                ax.set_ylabel(f"{obj}: {LABELS[what]}")
            ax.grid(True, alpha=0.3)
    fig.suptitle("converged error against each parameter (Spearman rank correlation ρ)")
    return fig


def write_study_report(store: Store, study_id: int, out_dir: str | Path) -> Path:
    """Write the study's figures and ``index.html`` into ``out_dir``; returns the page.

    Raises
    ------
    StoreError
        No such study, or the folder cannot be written.
    """
    out = study_result(store, study_id)
    folder = Path(out_dir)
    try:
        with written_into(folder, "study report") as stage:  # whole, or the folder as it was
            save_figure(spread_figure(out), stage, "spread", None, dpi=120)
            if out["varied"]:
                save_figure(sensitivity_figure(out), stage, "sensitivity", None, dpi=120)
            (stage / "index.html").write_text(_page(out), encoding="utf-8")
        page = folder / "index.html"
    except StoreError:
        raise
    except OSError as exc:
        raise StoreError(f"cannot write the study report into {folder}: {exc}") from exc
    return page


def _page(out: dict[str, Any]) -> str:
    esc = html.escape
    rows = []
    for obj, per in out["spread"].items():
        for what in OUTCOMES:
            sp, sens = per[what], out["sensitivity"][obj][what]
            cells = [
                "–" if sp[k] is None else f"{SCALE[what] * sp[k]:.3g}"
                for k in ("min", "median", "max", "std")
            ]
            rhos = ", ".join(
                f"{esc(k)} {v['spearman']:+.2f}"
                for k, v in sens["parameters"].items()
                if v["spearman"] is not None
            )
            rows.append(
                f"<tr><td>{esc(obj)}</td><td>{LABELS[what]}</td><td>{sp['samples']}</td>"
                + "".join(f"<td>{c}</td>" for c in cells)
                + f"<td>{esc(str(sens['moves_most'] or '–'))}</td><td>{rhos}</td></tr>"
            )
    failed = "".join(
        f"<li>sample {s['sample']} (campaign {s['campaign']}, {esc(s['status'])}): "
        f"{esc(s['note'])}</li>"
        for s in out["samples"]
        if s["status"] != "finished"
    )
    figures = '<img src="spread.png" alt="spread">' + (
        '<img src="sensitivity.png" alt="sensitivity">' if out["varied"] else ""
    )
    return f"""<!doctype html>
<html><head><meta charset="utf-8"><title>study {out["study"]}</title>
<style>body{{font-family:sans-serif;max-width:1200px;margin:auto}}img{{max-width:100%}}
td,th{{padding:2px 8px;border-bottom:1px solid #ddd}}</style></head><body>
<h1>Study {out["study"]}: {esc(out["name"])}</h1>
<p>{len(out["samples"])} samples, created {esc(out["created"])} UTC; varied:
{esc(", ".join(out["varied"]) or "nothing numeric")}. Converged error: mean error norm of
the last four iterations (never iteration 0 with a later one); reduction: 1 − converged /
iteration 0; "moves it most": the largest |Spearman ρ|.</p>
{figures}
<table><tr><th>object</th><th>outcome</th><th>samples</th><th>min</th><th>median</th>
<th>max</th><th>std</th><th>moves it most</th><th>Spearman ρ</th></tr>{"".join(rows)}</table>
{f"<h2>Failed samples</h2><ul>{failed}</ul>" if failed else ""}
</body></html>
"""
