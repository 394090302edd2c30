"""Several stored campaigns side by side: error norms, converged errors, differing settings.

:func:`compare` reads campaigns from one or more stores (a campaign is named ``ID`` in
the default store or ``PATH:ID``) and returns :class:`Comparison`, the numbers;
:func:`write_comparison` draws them on shared axes into a folder with an ``index.html``:

``compare_error_norm``
    Per object and finger: every campaign's mean error norm ``||e||_2`` (N) per
    iteration with its min-max band over the ``ok`` runs.
``compare_converged``
    Per object and finger: every campaign's converged error
    (:func:`graspilc.campaign.converged_error`: the mean error norm over its last four
    iterations with an ``ok`` run, 3-6 by default), with the mean of those iterations'
    min and max over runs as its band, as grouped bars.

Only the configuration fields whose values differ between the campaigns are listed;
everything shown is recomputed from the stored error arrays
(:meth:`graspilc.store.Store.iteration_stats`).
"""

from __future__ import annotations

import html
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import matplotlib.style
import numpy as np
from matplotlib.ticker import MaxNLocator

from graspilc.atomicfile import written_into
from graspilc.errors import DataError, StoreError
from graspilc.report.plotting import (
    STYLE,
    Sidecar,
    new_figure,
    plot_band,
    plot_line,
    save_figure,
    slug,
)
from graspilc.report.tables import CSS, flatten, format_setting, html_table, shown_config
from graspilc.store import DEFAULT_STORE_PATH, Store
from graspilc.store.records import CampaignInfo, IterationStats

__all__ = ["CampaignRef", "parse_ref", "Entry", "Comparison", "compare", "write_comparison"]


@dataclass(frozen=True)
class CampaignRef:
    """A campaign in a store: ``store`` file and campaign ``id``."""

    store: Path
    id: int

    @property
    def label(self) -> str:
        """``PATH:ID``, as given on the command line."""
        return f"{self.store}:{self.id}"


def parse_ref(text: str, default_store: str | Path | None = None) -> CampaignRef:
    """``"ID"`` (in ``default_store``) or ``"PATH:ID"`` -> :class:`CampaignRef`.

    Raises
    ------
    DataError
        If the text names no integer campaign id.
    """
    path, sep, ident = text.rpartition(":")
    store = Path(path) if sep else Path(default_store or DEFAULT_STORE_PATH)
    if not (ident.isascii() and ident.isdigit() and 1 <= int(ident) <= 2**63 - 1):
        raise DataError(
            f"campaign: expected ID or PATH:ID such as 3 or runs.sqlite:3 (an ID of 1 to "
            f"{2**63 - 1}), found {text!r}"
        )
    return CampaignRef(store, int(ident))


@dataclass(frozen=True)
class Entry:
    """One campaign of a comparison and its error-norm statistics."""

    ref: CampaignRef
    info: CampaignInfo
    stats: list[IterationStats]
    name: str
    """Short name on the figures: ``A``, ``B``, ... (the table maps it to ``PATH:ID``)."""

    def pairs(self) -> list[tuple[str, str]]:
        """(object, finger) pairs with statistics, in stored order."""
        return list(dict.fromkeys((s.object, s.finger) for s in self.stats))

    def series(self, obj: str, finger: str) -> list[IterationStats]:
        """This campaign's statistics of one object and finger, by iteration."""
        return [s for s in self.stats if (s.object, s.finger) == (obj, finger)]

    def converged(self, obj: str, finger: str) -> dict[str, Any] | None:
        """The converged error (N) with its band and iterations, or None without data."""
        from graspilc.campaign import converged_error

        ok = {s.iteration: s for s in self.series(obj, finger) if s.runs}
        found = converged_error({j: s.mean for j, s in ok.items()})
        if found is None:
            return None
        mean, (lo, hi) = found
        window = [s for j, s in ok.items() if lo <= j <= hi]
        return {
            "mean": mean,
            "min": float(np.mean([s.min for s in window])),
            "max": float(np.mean([s.max for s in window])),
            "iterations": [lo, hi],
        }


@dataclass(frozen=True)
class Comparison:
    """Several campaigns, their shared (object, finger) pairs and differing settings."""

    entries: list[Entry]
    pairs: list[tuple[str, str]]
    differing: dict[str, list[Any]]

    def as_dict(self) -> dict[str, Any]:
        """The numbers the figures show, JSON-ready (NaN stays NaN; print strictly)."""
        out: dict[str, Any] = {
            "campaigns": [
                {
                    "name": e.name,
                    "store": str(e.ref.store),
                    "id": e.ref.id,
                    "status": e.info.status,
                    "config": e.info.config,
                }
                for e in self.entries
            ],
            "differing_settings": self.differing,
            "pairs": [],
        }
        for obj, finger in self.pairs:
            pair: dict[str, Any] = {"object": obj, "finger": finger, "campaigns": {}}
            for e in self.entries:
                pair["campaigns"][e.name] = {
                    "error_norm": [_stat(s) for s in e.series(obj, finger)],
                    "converged": e.converged(obj, finger),
                }
            out["pairs"].append(pair)
        return out


def _stat(s: IterationStats) -> dict[str, Any]:
    d = asdict(s)
    return {k: d[k] for k in ("iteration", "runs", "failed", "mean", "min", "max", "std")}


def _differing(infos: Sequence[CampaignInfo]) -> dict[str, list[Any]]:
    """Configuration fields (flattened, dotted) whose values are not all equal."""
    flat = [dict(flatten(shown_config(i.config))) for i in infos]
    keys = list(dict.fromkeys(k for f in flat for k in f))
    missing = object()
    out = {}
    for k in keys:
        values = [f.get(k, missing) for f in flat]
        if any(v != values[0] for v in values[1:]):
            out[k] = [None if v is missing else v for v in values]
    return out


def compare(refs: Sequence[CampaignRef]) -> Comparison:
    """Read the campaigns and line them up.

    Raises
    ------
    DataError
        Fewer than two campaigns, or a campaign without any stored iteration.
    StoreError
        A store or campaign that does not exist.
    """
    if len(refs) < 2:
        raise DataError(
            f"expected at least two campaigns to compare, found {len(refs)}; give several "
            "IDs or PATH:ID (`graspilc report ID` reports on one)"
        )
    entries = []
    for k, ref in enumerate(refs):
        with Store(ref.store, readonly=True) as store:  # a comparison only reads
            info, stats = store.campaign(ref.id), store.iteration_stats(ref.id)
        if not stats:
            raise DataError(
                f"campaign {ref.label} ({info.status}) has no stored iteration to compare; "
                "run or resume it first, or pick another (`graspilc runs list`)"
            )
        name = chr(ord("A") + k) if k < 26 else f"#{k + 1}"
        entries.append(Entry(ref, info, stats, name))
    pairs = list(dict.fromkeys(p for e in entries for p in e.pairs()))
    return Comparison(entries, pairs, _differing([e.info for e in entries]))


def _error_norm_figure(c: Comparison, obj: str, finger: str, data: Sidecar) -> Any:
    fig, (ax,) = new_figure()
    for k, e in enumerate(c.entries):
        series = e.series(obj, finger)
        if not series:
            continue
        it = np.array([s.iteration for s in series], dtype=float)
        mean, low, high = (
            np.array([getattr(s, a) for s in series]) for a in ("mean", "min", "max")
        )
        plot_band(ax, data, f"{e.name}_band_n", it, low, high, f"C{k}")
        plot_line(
            ax,
            data,
            f"{e.name}_mean_n",
            it,
            mean,
            color=f"C{k}",
            marker="o",
            label=f"{e.name}: {e.ref.label}",
        )
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel("iteration")
    ax.set_ylabel("error norm ||e||$_2$ (N)")
    ax.set_ylim(bottom=0.0)
    ax.set_title(f"{obj} / {finger}: error norm per iteration (mean, band min-max)")
    ax.legend(loc="best")
    return fig


def _converged_figure(c: Comparison, data: Sidecar) -> Any:
    fig, (ax,) = new_figure()
    width = 0.8 / len(c.entries)
    x = np.arange(len(c.pairs), dtype=float)
    for k, e in enumerate(c.entries):
        last = [e.converged(o, f) for o, f in c.pairs]
        mean = np.array([math.nan if s is None else s["mean"] for s in last])
        low = np.array([math.nan if s is None else s["min"] for s in last])
        high = np.array([math.nan if s is None else s["max"] for s in last])
        at = x + (k - (len(c.entries) - 1) / 2) * width
        ax.bar(at, mean, width, color=f"C{k}", label=f"{e.name}: {e.ref.label}")
        ax.errorbar(at, mean, yerr=[mean - low, high - mean], fmt="none", ecolor="k", lw=1)
        data[f"{e.name}_converged_n"] = {
            "x": at,
            "y": mean,
            "low": low,
            "high": high,
            "iterations": [None if s is None else s["iterations"] for s in last],
        }
    ax.set_xticks(x, [f"{o} / {f}" for o, f in c.pairs])
    ax.set_ylabel("converged ||e||$_2$ (N)")
    ax.set_title("converged error: mean of the last four iterations (band: their min-max)")
    ax.legend(loc="best")
    return fig


def write_comparison(c: Comparison, out_dir: str | Path) -> Path:
    """Draw the comparison into a folder and write its ``index.html``.

    Returns
    -------
    Path
        The page, ``out_dir / "index.html"``.

    Raises
    ------
    StoreError
        If the folder cannot be written.
    """
    folder = Path(out_dir)
    e = html.escape
    try:
        with written_into(folder, "comparison") as stage:  # whole, or as it was
            stems = []
            with matplotlib.style.context(STYLE):
                for obj, finger in c.pairs:
                    data: Sidecar = {}
                    fig = _error_norm_figure(c, obj, finger, data)
                    stem = f"compare_error_norm_{slug(obj)}_{slug(finger)}"
                    save_figure(fig, stage, stem, data)
                    stems.append(stem)
                data = {}
                save_figure(_converged_figure(c, data), stage, "compare_converged", data)
                stems.append("compare_converged")
            numbers = c.as_dict()
            rows = [
                [
                    pair["object"],
                    pair["finger"],
                    name,
                    "{}-{}".format(*s["iterations"]),
                    s["mean"],
                    s["min"],
                    s["max"],
                ]
                for pair in numbers["pairs"]
                for name, v in pair["campaigns"].items()
                if (s := v["converged"]) is not None
            ]
            parts = [
                "<!DOCTYPE html>",
                '<html lang="en"><head><meta charset="utf-8">',
                f"<title>graspilc comparison</title><style>{CSS}</style></head><body>",
                "<h1>graspilc: campaigns compared</h1>",
                html_table(
                    ["name", "campaign", "status", "created"],
                    [[x.name, x.ref.label, x.info.status, x.info.created] for x in c.entries],
                    "campaign-table",
                    numeric=[False] * 4,
                ),
                '<h2 id="differing">Settings that differ</h2>',
                html_table(
                    ["setting", *(x.name for x in c.entries)],
                    [[k, *(format_setting(v) for v in vs)] for k, vs in c.differing.items()],
                    "differing-table",
                    numeric=[False] * (1 + len(c.entries)),
                ),
                '<h2 id="converged">Converged error</h2>',
                html_table(
                    [
                        "object",
                        "finger",
                        "campaign",
                        "iterations",
                        "mean (N)",
                        "min (N), mean",
                        "max (N), mean",
                    ],
                    rows,
                    "converged-table",
                ),
            ]
            for stem in stems:
                parts.append(
                    f'<figure id="{e(stem)}"><a href="{e(stem)}.svg"><img src="{e(stem)}.png" '
                    f'alt="{e(stem)}"></a><figcaption>{e(stem.replace("_", " "))} '
                    f'(<a href="{e(stem)}.svg">SVG</a>, <a href="{e(stem)}.json">data</a>)'
                    "</figcaption></figure>"
                )
            parts.append("</body></html>")
            (stage / "index.html").write_text("\n".join(parts) + "\n", encoding="utf-8")
        page = folder / "index.html"
    except StoreError:
        raise
    except OSError as exc:
        raise StoreError(
            f"cannot write the comparison into {folder}: {exc}; pass a writable folder (--out DIR)"
        ) from exc
    return page
