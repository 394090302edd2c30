"""Figures that keep the data they draw: the reports' style, canvas, lines and files.

Every figure of :mod:`graspilc.report.page` and :mod:`graspilc.report.compare` is drawn on
its own Agg canvas (:func:`new_figure`, never registered with pyplot) under :data:`STYLE`. Its
lines and bands are drawn by :func:`plot_line`, :func:`plot_band` and
:func:`plot_spread`, which record exactly the arrays drawn in a :data:`Sidecar`;
:func:`save_figure` writes ``stem.png``, ``stem.svg`` and that record as ``stem.json``
(:func:`write_sidecar`, strict JSON), so a figure can be checked and re-plotted from data;
the figures of :mod:`graspilc.report.study` are saved by it too, without a record.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

__all__ = [
    "STYLE",
    "BAND_ALPHA",
    "Sidecar",
    "slug",
    "new_figure",
    "plot_line",
    "plot_band",
    "plot_spread",
    "write_sidecar",
    "save_figure",
]

Array = npt.NDArray[np.float64]

STYLE: dict[str, Any] = {
    "figure.figsize": (7.0, 3.8),
    "figure.dpi": 100,
    "savefig.dpi": 130,
    "font.size": 10,
    "axes.titlesize": 11,
    "axes.labelsize": 10,
    "axes.grid": True,
    "grid.alpha": 0.35,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "legend.fontsize": 9,
    "legend.framealpha": 0.85,
    "lines.linewidth": 1.6,
    "svg.hashsalt": "graspilc",
}
"""Matplotlib settings every report figure is drawn with (only inside the report)."""

BAND_ALPHA = 0.2
"""Opacity of a shaded min-max band."""

Sidecar = dict[str, Any]
"""The arrays a figure draws, by series name, as written to ``stem.json``."""


def slug(text: str) -> str:
    """``text`` as a file-name part: runs of other characters than ``A-Za-z0-9_-`` as ``-``."""
    return re.sub(r"[^A-Za-z0-9_-]+", "-", text).strip("-") or "x"


def new_figure(rows: int = 1, height: float | None = None) -> tuple[Figure, list[Axes]]:
    """A Figure on its own Agg canvas (not registered with pyplot) with stacked axes.

    Parameters
    ----------
    rows : int
        Axes stacked vertically, sharing the x axis.
    height : float, optional
        Figure height (inches); default: :data:`STYLE`'s.
    """
    width, default_height = STYLE["figure.figsize"]
    fig = Figure(figsize=(width, height or default_height), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, 1, sharex=True, squeeze=False)[:, 0]
    return fig, list(axes)


def plot_line(ax: Axes, data: Sidecar, name: str, x: Any, y: Any, *args: Any, **kw: Any) -> None:
    """Plot one line and record exactly the arrays drawn under ``name``."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    ax.plot(x, y, *args, **kw)
    data[name] = {"x": x, "y": y}


def plot_band(
    ax: Axes, data: Sidecar, name: str, x: Any, low: Any, high: Any, color: Any, **kw: Any
) -> None:
    """Shade a min-max band and record the arrays drawn under ``name``."""
    x, low, high = (np.asarray(v, dtype=float) for v in (x, low, high))
    ax.fill_between(x, low, high, color=color, alpha=BAND_ALPHA, linewidth=0, **kw)
    data[name] = {"x": x, "low": low, "high": high}


def plot_spread(
    ax: Axes, data: Sidecar, name: str, x: Array, runs: Array, color: str, label: str
) -> None:
    """Mean over runs (rows) as a line, min-max band around it: ``name_mean_n``, ``name_band_n``."""
    plot_band(ax, data, f"{name}_band_n", x, runs.min(axis=0), runs.max(axis=0), color)
    plot_line(ax, data, f"{name}_mean_n", x, runs.mean(axis=0), color=color, label=label)


def _jsonable(value: Any) -> Any:
    """Arrays to lists, NaN and infinities to None (strict JSON)."""
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, float | np.floating):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer | np.bool_):
        return value.item()
    return value


def write_sidecar(path: Path, data: Sidecar) -> None:
    """Write a figure's data as strict JSON (NaN as null)."""
    path.write_text(json.dumps(_jsonable(data), indent=1, allow_nan=False), encoding="utf-8")


def save_figure(
    fig: Figure, folder: Path, stem: str, data: Sidecar | None, dpi: float | None = None
) -> None:
    """Write ``stem.png``, ``stem.svg`` and ``stem.json`` and release the figure.

    Parameters
    ----------
    fig : Figure
        The figure; drawn on an Agg canvas if it has none.
    folder : Path
        Existing folder to write into.
    stem : str
        File name without suffix.
    data : Sidecar or None
        What the figure draws, written as ``stem.json``; None writes no sidecar.
    dpi : float, optional
        Resolution of the PNG (dots per inch); default: the style's ``savefig.dpi``.
    """
    if not isinstance(fig.canvas, FigureCanvasAgg):
        FigureCanvasAgg(fig)
    resolution: dict[str, Any] = {} if dpi is None else {"dpi": dpi}
    try:
        fig.savefig(folder / f"{stem}.png", metadata={"Software": None}, **resolution)
        fig.savefig(folder / f"{stem}.svg", metadata={"Date": None})
        if data is not None:
            write_sidecar(folder / f"{stem}.json", data)
    finally:
        if fig.canvas.manager is not None:  # created through pyplot
            import matplotlib.pyplot as plt

            plt.close(fig)
        fig.clear()
