"""Figures and the HTML report of a stored campaign.

:func:`write_report` reads one campaign from a :class:`~graspilc.store.Store` and writes
a folder with every figure as PNG and SVG and one self-contained ``index.html`` (no
JavaScript, no external address; it links only the figure files next to it). Per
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
``error_norm``
    Mean error norm ``||e||_2`` (N) per iteration with the min-max band over runs, and
    the norm the convergence analysis predicts from the measured iteration 0 (with the
    sensor noise); a visible warning when measurement and prediction disagree.

Next to every figure a ``stem.json`` holds the arrays it draws (written by the same
calls that draw them), so the figures can be checked and re-plotted from data.

The page also has tables of the error norms per iteration (as
:meth:`Store.iteration_stats` computes them, with the reduction from iteration 0), the
identified models, the design checks and the configuration. A partial campaign
(running, interrupted, failed iterations, runs stopped early) gets every figure its data
allows, and a list of what is missing.
"""

from __future__ import annotations

import html
import json
import math
import re
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import matplotlib.style
import numpy as np
import numpy.typing as npt
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from graspilc import campaign, convergence, ilc, youla
from graspilc.config import CampaignConfig, make_config
from graspilc.errors import DataError, GraspilcError, StoreError
from graspilc.lti import freq_response, make_tf
from graspilc.records import (
    CampaignInfo,
    DesignRecord,
    Grouped,
    Iteration,
    IterationStats,
    ModelRecord,
    RunInfo,
)
from graspilc.store import Store
from graspilc.sysid import ArxModel

__all__ = [
    "FIGURE_KINDS",
    "TIME_ITERATIONS",
    "DISAGREE_RATIO",
    "STYLE",
    "Sidecar",
    "write_sidecar",
    "Prediction",
    "predict",
    "PLANT_GAINS",
    "write_report",
]

Array = npt.NDArray[np.float64]

FIGURE_KINDS: tuple[str, ...] = (
    "fit",
    "bode",
    "loop",
    "convergence",
    "force_time",
    "feedforward",
    "error_time",
    "error_norm",
)
"""Figures drawn per object and finger, in page order; files ``{kind}_{object}_{finger}``."""

TIME_ITERATIONS: tuple[int, ...] = (0, 1, 2)
"""Iterations shown in the error-over-time figure (the force figure adds the last)."""

DISAGREE_RATIO = 1.5
"""Measured and predicted error norm at the last iteration disagree when their ratio is
above this (or below its inverse): then the figure and the page say so."""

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

_BAND_ALPHA = 0.2
_CSS = """
body { font-family: system-ui, sans-serif; max-width: 60rem; margin: 2rem auto;
       padding: 0 1rem; color: #222; line-height: 1.4; }
h1, h2, h3 { line-height: 1.2; }
table { border-collapse: collapse; margin: 0.5rem 0 1.5rem; font-size: 0.9rem; }
th, td { border: 1px solid #ccc; padding: 0.2rem 0.5rem; text-align: left; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
th { background: #f2f2f2; }
figure { margin: 1rem 0 2rem; }
figure img { max-width: 100%; height: auto; border: 1px solid #eee; }
figcaption { font-size: 0.9rem; color: #444; }
.missing li { color: #8a4b00; }
.disagree li { color: #b00020; font-weight: bold; }
code { font-size: 0.85rem; }
"""


# --- what the campaign holds --------------------------------------------------------


@dataclass
class _Pair:
    """Everything stored for one object and finger."""

    object: str
    finger: str
    model: ModelRecord | None
    design: DesignRecord | None
    runs: dict[int, dict[int, Iteration]]
    stats: list[IterationStats]

    @property
    def label(self) -> str:
        return f"{self.object} / {self.finger}"


@dataclass
class _Figure:
    """One figure written to the report folder (``stem.png`` and ``stem.svg``)."""

    kind: str
    stem: str
    caption: str


@dataclass
class _Report:
    """What the page is built from; ``missing`` collects what could not be shown."""

    info: CampaignInfo
    pairs: list[_Pair]
    run_info: list[RunInfo]
    figures: dict[tuple[str, str], list[_Figure]] = field(default_factory=dict)
    missing: list[str] = field(default_factory=list)
    disagreements: list[str] = field(default_factory=list)


def _names(values: Iterable[Any]) -> list[str]:
    """Distinct strings, in first-seen order; anything else is dropped."""
    return list(dict.fromkeys(v for v in values if isinstance(v, str)))


def _collect(store: Store, campaign_id: int) -> _Report:
    info = store.campaign(campaign_id)
    grouped: Grouped = store.iterations(campaign_id)
    stats = store.iteration_stats(campaign_id)
    config = info.config
    objects = _names([*config.get("objects", []), *info.objects, *(o for o, _ in grouped)])
    fingers = _names([*config.get("fingers", []), *(f for _, f in grouped)])
    configured = {(o, f) for o in config.get("objects", []) for f in config.get("fingers", [])}
    pairs = []
    for obj in objects:
        for finger in fingers:
            pair = _Pair(
                obj,
                finger,
                store.model(campaign_id, obj, finger),
                store.design(campaign_id, obj, finger),
                grouped.get((obj, finger), {}),
                [s for s in stats if (s.object, s.finger) == (obj, finger)],
            )
            if pair.model or pair.design or pair.runs or (obj, finger) in configured:
                pairs.append(pair)
    if not any(p.model or p.design or p.runs for p in pairs):
        raise DataError(
            f"campaign {campaign_id} ({info.status}) has nothing to report: expected an "
            "identified model, a design or a stored iteration, found none; run or resume "
            "the campaign first, or pick another id (`graspilc runs list`)"
        )
    return _Report(info, pairs, store.runs(campaign_id))


def _ranges(values: Sequence[int]) -> str:
    """``[0, 1, 2, 5]`` -> ``"0-2, 5"``."""
    out: list[str] = []
    for v in sorted(values):
        if out and v == int(out[-1].split("-")[-1]) + 1:
            out[-1] = f"{out[-1].split('-')[0]}-{v}"
        else:
            out.append(str(v))
    return ", ".join(out)


def _completeness(report: _Report) -> None:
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
                    gaps.append(f"run {run}: iteration(s) {_ranges(absent)}")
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


# --- figures ------------------------------------------------------------------------


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_-]+", "-", text).strip("-") or "x"


def _new_figure(rows: int = 1, height: float | None = None) -> tuple[Figure, list[Axes]]:
    """A Figure on its own Agg canvas (not registered with pyplot) with stacked axes."""
    width, default_height = STYLE["figure.figsize"]
    fig = Figure(figsize=(width, height or default_height), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, 1, sharex=True, squeeze=False)[:, 0]
    return fig, list(axes)


Sidecar = dict[str, Any]
"""The arrays a figure draws, by series name, as written to ``stem.json``."""


def _line(ax: Axes, data: Sidecar, name: str, x: Any, y: Any, *args: Any, **kw: Any) -> None:
    """Plot one line and record exactly the arrays drawn under ``name``."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    ax.plot(x, y, *args, **kw)
    data[name] = {"x": x, "y": y}


def _band(
    ax: Axes, data: Sidecar, name: str, x: Any, low: Any, high: Any, color: Any, **kw: Any
) -> None:
    """Shade a min-max band and record the arrays drawn under ``name``."""
    x, low, high = (np.asarray(v, dtype=float) for v in (x, low, high))
    ax.fill_between(x, low, high, color=color, alpha=_BAND_ALPHA, linewidth=0, **kw)
    data[name] = {"x": x, "low": low, "high": high}


def _spread(
    ax: Axes, data: Sidecar, name: str, x: Array, runs: Array, color: str, label: str
) -> None:
    """Mean over runs (rows) as a line, min-max band around it: ``name_mean_n``, ``name_band_n``."""
    _band(ax, data, f"{name}_band_n", x, runs.min(axis=0), runs.max(axis=0), color)
    _line(ax, data, f"{name}_mean_n", x, runs.mean(axis=0), color=color, label=label)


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


def _save(fig: Figure, folder: Path, stem: str, data: Sidecar) -> None:
    """Write ``stem.png``, ``stem.svg`` and ``stem.json`` and release the figure."""
    try:
        fig.savefig(folder / f"{stem}.png", metadata={"Software": None})
        fig.savefig(folder / f"{stem}.svg", metadata={"Date": None})
        write_sidecar(folder / f"{stem}.json", data)
    finally:
        if fig.canvas.manager is not None:  # created through pyplot
            import matplotlib.pyplot as plt

            plt.close(fig)
        fig.clear()


def _fit_figure(p: _Pair, report: _Report, data: Sidecar) -> tuple[Figure, str]:
    model = p.model
    assert model is not None
    theta = model.theta
    if theta.size != 4:
        raise DataError(
            f"{p.label}: expected an ARX(2, 2, nk) model with 4 parameters, found "
            f"{theta.size}; the fit figure draws ARX(2, 2, nk) models only"
        )
    nk = (model.den.size - 1) - (model.num.size - 1)  # the identified input delay
    arx = ArxModel(na=2, nb=2, nk=nk, dt=model.dt, theta=theta)
    if model.y.size <= arx.lag:
        raise DataError(
            f"{p.label}: expected an identification log of more than {arx.lag} samples, "
            f"found {model.y.size}"
        )
    simulated = arx.simulate(model.u, model.y)
    t = model.dt * np.arange(model.y.size)
    fits = ", ".join(f"{k.replace('_', '-')} {v:.1f} %" for k, v in model.fit.items())
    fig, (ax, ax_u) = _new_figure(2, 4.6)
    _line(ax, data, "measured_force_n", t, model.y, color="0.25", label="measured force")
    _line(
        ax,
        data,
        "simulated_force_n",
        t,
        simulated,
        color="C3",
        linestyle="--",
        label="model, simulated"
        + (f" (fit {model.fit['simulation']:.1f} %)" if "simulation" in model.fit else ""),
    )
    ax.set_ylabel("force (N)")
    ax.set_title(f"{p.label}: identification fit, ARX(2, 2, 1)")
    ax.legend(loc="best")
    ax_u.step(t, model.u, where="post", color="C0")
    data["servo_deg"] = {"x": t, "y": model.u}
    ax_u.set_ylabel("servo (deg)")
    ax_u.set_xlabel("time from contact (s)")
    return fig, f"Measured force and the model's free-run simulation ({fits})."


def _frequencies_hz(dt: float) -> Array:
    """Log-spaced grid from 0.01 Hz to the Nyquist frequency (Hz)."""
    return np.logspace(-2, np.log10(0.5 / dt), 600)


def _bode_figure(p: _Pair, report: _Report, data: Sidecar) -> tuple[Figure, str]:
    dt = (p.model or p.design).dt  # type: ignore[union-attr]
    nyquist_hz = 0.5 / dt
    f_hz = _frequencies_hz(dt)
    systems = []
    if p.model is not None:
        systems.append(("P", "P, plant (N/deg)", make_tf(p.model.num, p.model.den, p.model.dt)))
    if p.design is not None:
        systems.append(("C", "C, controller (deg/N)", make_tf(*p.design.C, p.design.dt)))
    fig, (ax_m, ax_p) = _new_figure(2, 5.0)
    for (name, label, G), color in zip(systems, ("C0", "C3"), strict=False):
        g = freq_response(G, 2 * np.pi * f_hz)
        _line(
            ax_m,
            data,
            f"{name}_magnitude_db",
            f_hz,
            20 * np.log10(np.abs(g)),
            color=color,
            label=label,
        )
        _line(
            ax_p,
            data,
            f"{name}_phase_deg",
            f_hz,
            np.degrees(np.unwrap(np.angle(g))),
            color=color,
            label=label,
        )
    for ax in (ax_m, ax_p):
        ax.set_xscale("log")
    ax_m.set_ylabel("magnitude (dB)")
    ax_m.set_title(f"{p.label}: Bode plot (Nyquist frequency {nyquist_hz:.2f} Hz)")
    ax_m.legend(loc="best")
    ax_p.set_ylabel("phase (deg)")
    ax_p.set_xlabel("frequency (Hz)")
    ax_p.set_xlim(f_hz[0], nyquist_hz)
    shown = " and ".join(name for name, _, _ in systems)
    return fig, f"Frequency response of {shown} up to the Nyquist frequency {nyquist_hz:.2f} Hz."


def _loop_figure(p: _Pair, report: _Report, data: Sidecar) -> tuple[Figure, str]:
    assert p.model is not None and p.design is not None
    dt = p.design.dt
    P = make_tf(p.model.num, p.model.den, p.model.dt)
    C = make_tf(*p.design.C, dt)
    f_hz = _frequencies_hz(dt)
    w = 2 * np.pi * f_hz
    loop = freq_response(P, w) * freq_response(C, w)
    S, T = 1.0 / (1.0 + loop), loop / (1.0 + loop)
    m = youla.margins(P, C)
    fig, (ax_m, ax_p) = _new_figure(2, 5.4)
    db = lambda g: 20 * np.log10(np.abs(g))  # noqa: E731
    _line(ax_m, data, "loop_gain_db", f_hz, db(loop), color="C0", label="loop gain P·C")
    _line(ax_m, data, "S_db", f_hz, db(S), color="C3", label="S = 1/(1 + PC)")
    _line(ax_m, data, "T_db", f_hz, db(T), color="C2", label="T = PC/(1 + PC)")
    ax_m.axhline(0.0, color="0.4", lw=0.8)
    phase = np.degrees(np.unwrap(np.angle(loop)))
    _line(ax_p, data, "loop_phase_deg", f_hz, phase, color="C0", label="phase of P·C")
    # Unwrapping may put the phase crossover at -180 - 360 k: mark the branch drawn.
    branch = -180.0 + 360.0 * np.round((np.interp(m.gain_crossover_rad_s, w, phase) + 180) / 360)
    ax_p.axhline(branch, color="0.4", lw=0.8, ls="--")
    ms = float(np.max(np.abs(S)))
    marks: dict[str, float] = {"peak_sensitivity": ms, "peak_sensitivity_db": 20 * math.log10(ms)}
    notes = [f"peak |S| = {ms:.3g} ({20 * math.log10(ms):.1f} dB)"]
    if math.isfinite(m.gain_crossover_rad_s) and m.gain_crossover_rad_s > 0:
        fc = m.gain_crossover_rad_s / (2 * np.pi)
        phase_c = float(np.interp(fc, f_hz, phase))
        ax_m.plot([fc], [0.0], "o", color="k")
        ax_p.vlines(fc, branch, phase_c, color="k", lw=2.0)
        ax_p.annotate(
            f"phase margin {m.phase_margin_deg:.1f}°",
            (fc, phase_c),
            textcoords="offset points",
            xytext=(6, 6),
        )
        marks |= {"gain_crossover_hz": fc, "phase_margin_deg": m.phase_margin_deg}
        notes.append(f"phase margin {m.phase_margin_deg:.1f}° at {fc:.3g} Hz")
    if math.isfinite(m.gain_margin) and math.isfinite(m.phase_crossover_rad_s):
        fp = m.phase_crossover_rad_s / (2 * np.pi)
        gain_p = float(np.interp(fp, f_hz, db(loop)))
        ax_m.vlines(fp, gain_p, 0.0, color="k", lw=2.0)
        ax_m.annotate(
            f"gain margin {20 * math.log10(m.gain_margin):.1f} dB",
            (fp, gain_p),
            textcoords="offset points",
            xytext=(-120, -12),
        )
        marks |= {"phase_crossover_hz": fp, "gain_margin_db": 20 * math.log10(m.gain_margin)}
        notes.append(f"gain margin {20 * math.log10(m.gain_margin):.1f} dB at {fp:.3g} Hz")
    else:
        notes.append("gain margin infinite (the phase of P·C never crosses -180°)")
    data["margins"] = marks
    for ax in (ax_m, ax_p):
        ax.set_xscale("log")
    ax_m.set_ylabel("magnitude (dB)")
    ax_m.set_title(f"{p.label}: loop shapes of the design")
    ax_m.legend(loc="lower left")
    ax_p.set_ylabel("phase (deg)")
    ax_p.set_xlabel("frequency (Hz)")
    ax_p.set_xlim(f_hz[0], f_hz[-1])
    return fig, (
        "Sensitivity S, complementary sensitivity T and loop gain P·C of the identified "
        "plant with the designed C; " + "; ".join(notes) + "."
    )


def _ok_errors(p: _Pair, iteration: int) -> list[Iteration]:
    return [
        runs[iteration]
        for runs in p.runs.values()
        if iteration in runs and runs[iteration].status == "ok"
    ]


def _stack(p: _Pair, report: _Report, j: int, field_name: str, what: str) -> tuple[Array, Array]:
    """Time (s) and the ``ok`` runs' arrays of iteration j, cut to the shortest run."""
    its = _ok_errors(p, j)
    if not its:
        raise DataError(f"{p.label}: no ok iteration {j} stored")
    n = min(it.n_samples for it in its)
    if any(it.n_samples != n for it in its):
        report.missing.append(
            f"{p.label}: iteration {j} runs have different lengths, the {what} figure shows "
            f"their first {n} samples"
        )
    return its[0].time_s[:n], np.array([getattr(it, field_name)[:n] for it in its])


def _last_ok(p: _Pair) -> int | None:
    done = [j for j in {j for runs in p.runs.values() for j in runs} if _ok_errors(p, j)]
    return max(done) if done else None


def _error_time_figure(p: _Pair, report: _Report, data: Sidecar) -> tuple[Figure, str]:
    fig, (ax,) = _new_figure()
    shown = []
    for color, j in enumerate(TIME_ITERATIONS):
        if not _ok_errors(p, j):
            report.missing.append(
                f"{p.label}: no ok iteration {j} stored, the error-over-time figure leaves it out"
            )
            continue
        t, errors = _stack(p, report, j, "error", "error-over-time")
        label = f"iteration {j}: mean of {len(errors)} run(s), band min-max"
        _spread(ax, data, f"iteration_{j}", t, errors, f"C{color}", label)
        shown.append(j)
    if not shown:
        raise DataError(
            f"{p.label}: expected an ok iteration among {list(TIME_ITERATIONS)}, found none"
        )
    ax.axhline(0.0, color="0.5", linewidth=0.8)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("error r - y (N)")
    ax.set_title(f"{p.label}: tracking error over time")
    ax.legend(loc="best")
    return fig, (
        f"Mean tracking error over the ok learning runs for iteration(s) "
        f"{', '.join(map(str, shown))}; the shaded band spans the min and max over runs."
    )


def _force_time_figure(p: _Pair, report: _Report, data: Sidecar) -> tuple[Figure, str]:
    last = _last_ok(p)
    if last is None:
        raise DataError(f"{p.label}: expected an ok iteration, found none")
    wanted = sorted({*(j for j in TIME_ITERATIONS if j <= last), last})
    shown = [j for j in wanted if _ok_errors(p, j)]
    width, _ = STYLE["figure.figsize"]
    fig = Figure(figsize=(width, 5.2), layout="constrained")
    FigureCanvasAgg(fig)
    rows = (len(shown) + 1) // 2
    axes = fig.subplots(
        rows, 2 if len(shown) > 1 else 1, sharex=True, sharey=True, squeeze=False
    ).ravel()
    for k, (ax, j) in enumerate(zip(axes, shown, strict=False)):
        t, force = _stack(p, report, j, "force", "force")
        _, ref = _stack(p, report, j, "reference", "force")
        _line(
            ax,
            data,
            f"iteration_{j}_reference_n",
            t,
            ref.mean(axis=0),
            color="k",
            linestyle="--",
            lw=1.0,
            label="reference r",
        )
        _spread(
            ax, data, f"iteration_{j}_force", t, force, f"C{k}", f"force y, mean of {len(force)}"
        )
        ax.set_title(f"iteration {j}" + (" (last)" if j == last else ""))
        ax.legend(loc="lower right", fontsize=8)
    for ax in axes[len(shown) :]:
        ax.set_visible(False)
    for ax in axes[-2:]:
        ax.set_xlabel("time (s)")
    for ax in axes[::2]:
        ax.set_ylabel("force (N)")
    absent = [j for j in wanted if j not in shown]
    if absent:
        report.missing.append(
            f"{p.label}: no ok iteration {_ranges(absent)} stored, the force figure leaves it out"
        )
    fig.suptitle(f"{p.label}: force against reference")
    return fig, (
        f"Measured fingertip force against the reference for iteration(s) "
        f"{', '.join(map(str, shown))}: mean over the ok runs, the band spans min and max."
    )


def _feedforward_figure(p: _Pair, report: _Report, data: Sidecar) -> tuple[Figure, str]:
    last = _last_ok(p)
    if last is None:
        raise DataError(f"{p.label}: expected an ok iteration, found none")
    fig, (ax,) = _new_figure()
    cmap = matplotlib.colormaps["viridis"]
    shown = [j for j in range(last + 1) if _ok_errors(p, j)]
    for j in shown:
        t, uf = _stack(p, report, j, "feedforward", "feedforward")
        color = cmap(j / max(last, 1))
        if j == last:
            _band(ax, data, f"iteration_{j}_band_n", t, uf.min(axis=0), uf.max(axis=0), color)
        _line(
            ax,
            data,
            f"iteration_{j}_mean_n",
            t,
            uf.mean(axis=0),
            color=color,
            label=f"iteration {j}",
        )
    ax.axhline(0.0, color="0.5", linewidth=0.8)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("feedforward u$^f$ (N)")
    ax.set_title(f"{p.label}: learned feedforward over iterations")
    ax.legend(loc="best", ncols=2, fontsize=8)
    return fig, (
        "The feedforward u^f each grasp applied, mean over the ok runs, for iterations "
        f"{_ranges(shown)} (iteration 0 applies none); the band spans the runs at the last one."
    )


@dataclass(frozen=True)
class Prediction:
    """Error norms the convergence analysis predicts for a stored campaign (N).

    Attributes
    ----------
    iterations : ndarray
        Iterations 0..K.
    noise_free_n : ndarray
        ``||e_j||`` of the analysis from the measured mean error of iteration 0.
    with_noise_n : ndarray
        Expected ``sqrt(E||e_j||²)`` with the sensor noise σ (:func:`graspilc.convergence.predict`:
        it enters the error through ``I - T`` and the learning through the law).
    noise_std_n : float or None
        σ (N) used; None when the backend's is unknown (a real hand).
    floor_n : float
        ``σ √N``, the irreducible noise floor (nan when σ is unknown).
    """

    iterations: Array
    noise_free_n: Array
    with_noise_n: Array
    noise_std_n: float | None
    floor_n: float


def _noise_std(config: CampaignConfig) -> float | None:
    """The campaign's sensor noise (N): configured, a simulated backend's, or unknown."""
    if config.noise_n is not None:
        return config.noise_n
    if config.backend in ("mujoco", "lti"):
        from graspilc.hands.mujoco import FSR_NOISE_STD_N

        return FSR_NOISE_STD_N
    return None


def predict(p: _Pair, report: _Report, last: int) -> Prediction:
    """The analysis' error norm per iteration, on the identified plant with the design."""
    if p.model is None or p.design is None:
        raise DataError(f"{p.label}: a prediction needs the identified model and the design")
    config = make_config(report.info.config, f"campaign {report.info.id}")
    _, errors = _stack(p, report, 0, "error", "error-norm")
    _, ref = _stack(p, report, 0, "reference", "error-norm")
    n = errors.shape[1]
    if n != config.samples:
        raise DataError(
            f"{p.label}: iteration 0 has {n} samples, the configuration {config.samples}; "
            "the analysis is lifted over the configured trial"
        )
    law, _ = _law(config, p.design)
    C = make_tf(*p.design.C, p.design.dt)
    learning = p.design.checks.get("learning") or {}
    # The noise the design assumed (identified from the model's residual), else the
    # configured or simulated sensor's; a real hand without a design: unknown.
    sigma = learning.get("noise_std_n", _noise_std(config))
    predicted = convergence.predict(
        law,
        convergence.closed_loop(make_tf(p.model.num, p.model.den, p.model.dt), C),
        ref.mean(axis=0),
        last,
        0.0 if sigma is None else float(sigma),
        initial_error=errors.mean(axis=0),
    )
    assert isinstance(predicted, convergence.Prediction)
    return Prediction(
        np.arange(last + 1.0),
        predicted.noise_free_norms,
        predicted.error_norms,
        None if sigma is None else float(sigma),
        math.nan if sigma is None else float(sigma) * math.sqrt(n),
    )


def _error_norm_figure(p: _Pair, report: _Report, data: Sidecar) -> tuple[Figure, str]:
    stats = p.stats
    if not any(s.runs for s in stats):
        raise DataError(f"{p.label}: expected at least one ok iteration, found none")
    k = np.array([s.iteration for s in stats], dtype=float)
    mean, low, high = (np.array([getattr(s, a) for s in stats]) for a in ("mean", "min", "max"))
    fig, (ax,) = _new_figure()
    _band(ax, data, "measured_band_n", k, low, high, "C0", label="min-max over runs")
    _line(
        ax,
        data,
        "measured_mean_n",
        k,
        mean,
        color="C0",
        marker="o",
        label="measured, mean over ok runs",
    )
    gaps = [int(s.iteration) for s in stats if not s.runs]
    if gaps:
        ax.plot(
            gaps,
            np.zeros(len(gaps)),
            "x",
            color="C3",
            markersize=9,
            clip_on=False,
            label="no ok run",
        )
    note = f" Iteration(s) {_ranges(gaps)} have no ok run (gap)." if gaps else ""
    last = int(k[np.isfinite(mean)][-1])
    try:
        pred = predict(p, report, int(k[-1]))
    except GraspilcError as exc:
        note += f" No prediction: {exc}."
        report.missing.append(f"{p.label}: no predicted error norm ({exc})")
    else:
        sigma = pred.noise_std_n
        label = "predicted" + (f", σ = {sigma:.3g} N" if sigma else ", no noise")
        _line(
            ax,
            data,
            "predicted_n",
            pred.iterations,
            pred.with_noise_n,
            color="C1",
            linestyle="--",
            marker="s",
            markersize=4,
            label=label,
        )
        if math.isfinite(pred.floor_n):
            ax.axhline(pred.floor_n, color="0.4", lw=0.8, ls=":", label="noise floor σ√N")
        data["noise_floor_n"] = pred.floor_n
        measured, predicted = float(mean[k == last][0]), float(pred.with_noise_n[last])
        ratio = measured / predicted if predicted > 0 else math.inf
        agree = bool(1 / DISAGREE_RATIO <= ratio <= DISAGREE_RATIO)
        data["last"] = {
            "iteration": last,
            "measured_n": measured,
            "predicted_n": predicted,
            "ratio": ratio,
            "agree": agree,
        }
        note += (
            f" The analysis (identified plant, designed C, the campaign's law, from the "
            f"measured iteration 0) predicts {predicted:.3g} N at iteration {last}; "
            f"measured {measured:.3g} N."
        )
        if not agree:
            text = (
                f"measured {measured:.3g} N vs predicted {predicted:.3g} N at iteration {last} "
                f"(x{ratio:.2g}): the linear analysis does not explain the measurement"
            )
            report.disagreements.append(
                f"{p.label}: {text}; what the identified model leaves out (dead band, "
                "friction, saturation, a plant that changed) sets the error"
            )
            ax.text(
                0.5,
                0.5,
                "DISAGREE: " + text.replace(": ", ":\n"),
                transform=ax.transAxes,
                ha="center",
                va="center",
                color="C3",
                fontsize=9,
                wrap=True,
                bbox={"facecolor": "white", "edgecolor": "C3"},
            )
            note += " They disagree (see the warning)."
    ax.set_xlabel("iteration")
    ax.set_ylabel("error norm ||e||$_2$ (N)")
    ax.set_xticks(k)
    ax.set_ylim(bottom=0.0)
    ax.set_title(f"{p.label}: error norm over iterations")
    ax.legend(loc="best")
    return fig, "Mean error norm per iteration over the ok runs, with the min-max band." + note


def _draw(report: _Report, folder: Path) -> None:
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
            "error_norm": bool(p.runs),
        }
        figures = report.figures.setdefault((p.object, p.finger), [])
        for kind in FIGURE_KINDS:
            if not drawable[kind]:
                continue  # the missing record is already noted
            data: Sidecar = {}
            try:
                fig, caption = _MAKERS[kind](p, report, data)
            except GraspilcError as exc:
                report.missing.append(f"{kind} figure of {p.label} not drawn: {exc}")
                continue
            stem = base = f"{kind}_{_slug(p.object)}_{_slug(p.finger)}"
            suffix = 2
            while stem in used:
                stem, suffix = f"{base}-{suffix}", suffix + 1
            used.add(stem)
            _save(fig, folder, stem, data)
            figures.append(_Figure(kind, stem, caption))


def _law(config: CampaignConfig, design: DesignRecord) -> tuple[ilc.Law, str]:
    """The campaign's learning law for one design, and a one-line description of it."""
    learning = design.checks.get("learning")
    law = campaign.make_law(
        config, make_tf(*design.L, design.dt), make_tf(*design.T, design.dt), learning
    )
    cutoff, decay = campaign.law_settings(config, learning)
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


PLANT_GAINS = (0.7, 1.0, 1.3)
"""True-plant gains the convergence figure analyses the law at (x the identified one)."""


def _convergence_figure(p: _Pair, report: _Report, data: Sidecar) -> tuple[Figure, str]:
    assert p.design is not None
    config = make_config(report.info.config, f"campaign {report.info.id}")
    law, described = _law(config, p.design)
    C = make_tf(*p.design.C, p.design.dt)
    fig, (ax,) = _new_figure()
    lines = []
    for g in PLANT_GAINS if p.model is not None else (1.0,):
        # The true loop: the identified plant with its gain off by g (or the design's T).
        true_loop = (
            convergence.closed_loop(make_tf(p.model.num, p.model.den, p.model.dt), C, g)
            if p.model is not None
            else make_tf(*p.design.T, p.design.dt)
        )
        a = convergence.analyze(law, true_loop, config.samples)
        _line(
            ax,
            data,
            f"plant_gain_{g:g}",
            a.omega_rad_s / (2 * np.pi),
            np.abs(a.frequency_map),
            label=f"plant gain x{g:g}: sup |M| = {a.frequency_bound:.3g}",
        )
        verdict = "converges" if a.converges else "does not converge"
        lines.append(
            f"x{g:g}: ρ(M) = {a.spectral_radius:.4g} ({verdict}), σ̄(M) = "
            f"{a.max_singular_value:.4g}, sup |M(e^jω)| = {a.frequency_bound:.4g}"
        )
    ax.axhline(1.0, color="k", lw=0.8, ls="--", label="monotone bound")
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("|M(e^jω)|, contraction per iteration")
    ax.set_title(f"{p.label}: convergence of the learning law")
    ax.set_ylim(bottom=0.0)
    ax.legend(loc="best")
    return fig, (
        f"Iteration map M of the {described} over N = {config.samples} samples, with the "
        "identified plant as the true plant and its gain off by the factors shown (the "
        "nominal map of L = 1/T is zero). " + "; ".join(lines) + ". ρ and σ̄ are of the "
        "lifted map, edge effects included; |M| uses |D|² for a zero-phase D."
    )


_MAKERS: dict[str, Callable[[_Pair, _Report, Sidecar], tuple[Figure, str]]] = {
    "fit": _fit_figure,
    "bode": _bode_figure,
    "loop": _loop_figure,
    "convergence": _convergence_figure,
    "force_time": _force_time_figure,
    "feedforward": _feedforward_figure,
    "error_time": _error_time_figure,
    "error_norm": _error_norm_figure,
}


# --- the page -----------------------------------------------------------------------


def _num(value: Any, digits: int = 4) -> str:
    """A number for the tables: ``digits`` significant digits, NaN as an em dash."""
    if isinstance(value, bool | int) or not isinstance(value, float):
        return str(value)
    if isinstance(value, float) and math.isnan(value):
        return "—"
    return f"{value:.{digits}g}"


def _setting(value: Any) -> str:
    """A configuration value exactly as stored; lists comma-separated."""
    return ", ".join(map(str, value)) if isinstance(value, list) else str(value)


def _poly(coeffs: Array) -> str:
    return "[" + ", ".join(f"{c:.6g}" for c in coeffs) + "]"


def _table(
    headers: Sequence[str],
    rows: Iterable[Sequence[Any]],
    table_id: str,
    numeric: Sequence[bool] | None = None,
) -> str:
    """An HTML table; every cell is escaped, numbers formatted by :func:`_num`."""
    head = "".join(f"<th>{html.escape(h)}</th>" for h in headers)
    body = []
    for row in rows:
        cells = []
        for i, cell in enumerate(row):
            is_num = numeric[i] if numeric else not isinstance(cell, str)
            cls = ' class="num"' if is_num else ""
            cells.append(f"<td{cls}>{html.escape(_num(cell))}</td>")
        body.append("<tr>" + "".join(cells) + "</tr>")
    if not body:
        body.append(f'<tr><td class="none" colspan="{len(headers)}">none</td></tr>')
    return (
        f'<table id="{table_id}"><thead><tr>{head}</tr></thead>'
        f"<tbody>{''.join(body)}</tbody></table>"
    )


def _flatten(data: Mapping[str, Any], prefix: str = "") -> Iterator[tuple[str, Any]]:
    for key, value in data.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            yield from _flatten(value, f"{name}.")
        else:
            yield name, value


def _stats_rows(report: _Report) -> list[list[Any]]:
    rows = []
    for p in report.pairs:
        first = next((s.mean for s in p.stats if s.iteration == 0), math.nan)
        for s in p.stats:
            reduction = 100.0 * (1.0 - s.mean / first) if first else math.nan
            rows.append(
                [s.object, s.finger, s.iteration, s.runs, s.failed, s.mean, s.min, s.max, reduction]
            )
    return rows


def _check_rows(report: _Report) -> list[list[Any]]:
    rows: list[list[Any]] = []
    for p in report.pairs:
        if p.design is None:
            continue
        for name, value in _flatten(p.design.checks):
            shown = value
            if name == "gain_margin" and isinstance(value, float) and value > 0:
                shown = f"{value:.4g} ({20 * math.log10(value):.1f} dB)"
            elif isinstance(value, list):
                shown = ", ".join(_num(v) for v in value)
            rows.append([p.object, p.finger, name, _num(shown)])
    return rows


def _figure_html(fig: _Figure, label: str) -> str:
    png, svg = html.escape(f"{fig.stem}.png"), html.escape(f"{fig.stem}.svg")
    data = html.escape(f"{fig.stem}.json")
    alt = html.escape(f"{fig.kind.replace('_', ' ')} figure of {label}")
    return (
        f'<figure id="{html.escape(fig.stem)}"><a href="{svg}"><img src="{png}" alt="{alt}">'
        f"</a><figcaption>{html.escape(fig.caption)} "
        f'(<a href="{svg}">SVG</a>, <a href="{png}">PNG</a>, <a href="{data}">data</a>)'
        "</figcaption></figure>"
    )


def _page(report: _Report) -> str:
    info = report.info
    e = html.escape
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>graspilc campaign {info.id}</title><style>{_CSS}</style></head><body>",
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
        _table(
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
        _table(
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
        _table(
            ["object", "finger", "check", "value"],
            _check_rows(report),
            "check-table",
            numeric=[False, False, False, True],
        ),
        '<h2 id="failed">Failed iterations</h2>',
        _table(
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
        '<h2 id="config">Configuration</h2>',
        _table(
            ["field", "value"],
            [[k, _setting(v)] for k, v in _flatten(info.config)],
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
    report = _collect(store, campaign_id)
    _completeness(report)
    folder = Path(out_dir)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with matplotlib.style.context(STYLE):
            _draw(report, folder)
        page = folder / "index.html"
        page.write_text(_page(report), encoding="utf-8")
    except OSError as exc:
        raise StoreError(
            f"cannot write the report into {folder}: {exc}; pass a writable folder (--out DIR)"
        ) from exc
    return page
