"""The figures of a campaign's learning, and the check of its error norms against the analysis.

Each figure takes one object and finger's :class:`~graspilc.report.data.Pair`, the
:class:`~graspilc.report.data.Report` (its notes of what is left out) and a
:data:`~graspilc.report.plotting.Sidecar` it records the drawn arrays in, and returns the figure
and its caption; only ``ok`` iterations are drawn:

:func:`force_time_figure`
    Measured force against the reference (N) over time (s) for iterations 0, 1, 2 and
    the last one: mean over the ``ok`` runs with the min-max band.
:func:`feedforward_figure`
    The learned feedforward u^f (N) over time, mean over runs, one line per iteration.
:func:`error_time_figure`
    Mean tracking error (N) over time (s) for iterations :data:`TIME_ITERATIONS`, with
    the min-max band over the learning runs.
:func:`model_path_figure`
    The model the runs fitted to their learning grasps: ``|P|`` at T's bandwidth over the
    identified model's per iteration (median, min-max over runs), the design's stated
    uncertainty around 1, and the grasps after which a run redesigned its learning filter.
:func:`error_norm_figure`
    Mean error norm ``||e||_2`` (N) per iteration with the min-max band over runs, and
    the norm the convergence analysis predicts from the measured iteration 0 with the
    sensor noise (:func:`predict`); when measurement and prediction at the last
    iteration differ by more than :data:`DISAGREE_RATIO`, a warning on the figure and in
    ``report.disagreements``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import matplotlib
import numpy as np
import numpy.typing as npt
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from graspilc import convergence
from graspilc.config import CampaignConfig, make_config
from graspilc.errors import DataError, GraspilcError
from graspilc.lti import make_tf
from graspilc.report.data import (
    Pair,
    Report,
    campaign_law,
    format_ranges,
    last_ok_iteration,
    ok_iterations,
    stack_runs,
)
from graspilc.report.plotting import STYLE, Sidecar, new_figure, plot_band, plot_line, plot_spread

__all__ = [
    "TIME_ITERATIONS",
    "DISAGREE_RATIO",
    "Prediction",
    "predict",
    "error_time_figure",
    "force_time_figure",
    "feedforward_figure",
    "error_norm_figure",
    "model_path_figure",
]

Array = npt.NDArray[np.float64]

TIME_ITERATIONS: tuple[int, ...] = (0, 1, 2)
"""Iterations shown in the error-over-time figure (the force figure adds the last)."""

DISAGREE_RATIO = 1.5
"""Measured and predicted error norm at the last iteration disagree when their ratio is
above this (or below its inverse): then the figure and the page say so."""


def error_time_figure(p: Pair, report: Report, data: Sidecar) -> tuple[Figure, str]:
    """Mean tracking error (N) over time of :data:`TIME_ITERATIONS`, band min-max."""
    fig, (ax,) = new_figure()
    shown = []
    for color, j in enumerate(TIME_ITERATIONS):
        if not ok_iterations(p, j):
            report.missing.append(
                f"{p.label}: no ok iteration {j} stored, the error-over-time figure leaves it out"
            )
            continue
        t, errors = stack_runs(p, report, j, "error", "error-over-time")
        label = f"iteration {j}: mean of {len(errors)} run(s), band min-max"
        plot_spread(ax, data, f"iteration_{j}", t, errors, f"C{color}", label)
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


def force_time_figure(p: Pair, report: Report, data: Sidecar) -> tuple[Figure, str]:
    """Force against reference (N) over time for iterations 0, 1, 2 and the last."""
    last = last_ok_iteration(p)
    wanted = sorted({*(j for j in TIME_ITERATIONS if j <= last), last})
    shown = [j for j in wanted if ok_iterations(p, j)]
    width, _ = STYLE["figure.figsize"]
    fig = Figure(figsize=(width, 5.2), layout="constrained")
    FigureCanvasAgg(fig)
    rows = (len(shown) + 1) // 2
    axes = fig.subplots(
        rows, 2 if len(shown) > 1 else 1, sharex=True, sharey=True, squeeze=False
    ).ravel()
    for k, (ax, j) in enumerate(zip(axes, shown, strict=False)):
        t, force = stack_runs(p, report, j, "force", "force")
        _, ref = stack_runs(p, report, j, "reference", "force")
        plot_line(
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
        plot_spread(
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
            f"{p.label}: no ok iteration {format_ranges(absent)} stored, the force figure "
            "leaves it out"
        )
    fig.suptitle(f"{p.label}: force against reference")
    return fig, (
        f"Measured fingertip force against the reference for iteration(s) "
        f"{', '.join(map(str, shown))}: mean over the ok runs, the band spans min and max."
    )


def feedforward_figure(p: Pair, report: Report, data: Sidecar) -> tuple[Figure, str]:
    """The learned feedforward u^f (N) over time, one line per iteration."""
    last = last_ok_iteration(p)
    fig, (ax,) = new_figure()
    cmap = matplotlib.colormaps["viridis"]
    shown = [j for j in range(last + 1) if ok_iterations(p, j)]
    for j in shown:
        t, uf = stack_runs(p, report, j, "feedforward", "feedforward")
        color = cmap(j / max(last, 1))
        if j == last:
            plot_band(ax, data, f"iteration_{j}_band_n", t, uf.min(axis=0), uf.max(axis=0), color)
        plot_line(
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
        f"{format_ranges(shown)} (iteration 0 applies none); the band spans the runs at the "
        "last one."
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
        Expected ``sqrt(E||e_j||²)`` with the sensor noise σ
        (:func:`graspilc.convergence.predict`: it enters the error through ``I - T`` and
        the learning through the law).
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


def predict(p: Pair, report: Report, last: int) -> Prediction:
    """The analysis' error norm per iteration, on the identified plant with the design."""
    if p.model is None or p.design is None:
        raise DataError(f"{p.label}: a prediction needs the identified model and the design")
    config = make_config(report.info.config, f"campaign {report.info.id}")
    _, errors = stack_runs(p, report, 0, "error", "error-norm")
    _, ref = stack_runs(p, report, 0, "reference", "error-norm")
    n = errors.shape[1]
    if n != config.samples:
        raise DataError(
            f"{p.label}: iteration 0 has {n} samples, the configuration {config.samples}; "
            "the analysis is lifted over the configured trial"
        )
    law, _ = campaign_law(config, p.design)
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


def error_norm_figure(p: Pair, report: Report, data: Sidecar) -> tuple[Figure, str]:
    """Error norm per iteration, measured against predicted; DISAGREE if apart."""
    stats = p.stats
    if not any(s.runs for s in stats):
        raise DataError(f"{p.label}: expected at least one ok iteration, found none")
    k = np.array([s.iteration for s in stats], dtype=float)
    mean, low, high = (np.array([getattr(s, a) for s in stats]) for a in ("mean", "min", "max"))
    fig, (ax,) = new_figure()
    plot_band(ax, data, "measured_band_n", k, low, high, "C0", label="min-max over runs")
    plot_line(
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
    note = f" Iteration(s) {format_ranges(gaps)} have no ok run (gap)." if gaps else ""
    last = int(k[np.isfinite(mean)][-1])
    try:
        pred = predict(p, report, int(k[-1]))
    except GraspilcError as exc:
        note += f" No prediction: {exc}."
        report.missing.append(f"{p.label}: no predicted error norm ({exc})")
    else:
        sigma = pred.noise_std_n
        label = "predicted" + (f", σ = {sigma:.3g} N" if sigma else ", no noise")
        plot_line(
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


def model_path_figure(p: Pair, report: Report, data: Sidecar) -> tuple[Figure, str]:
    """Where the learning grasps moved the model, against the design's uncertainty."""
    path = p.model_path
    if not path or not path["ratios"]:
        raise DataError(f"{p.label}: expected a model fitted to the learning grasps, found none")
    k, low, mid, high = (np.array(c, dtype=float) for c in zip(*path["ratios"], strict=True))
    fig, (ax,) = new_figure()
    plot_band(ax, data, "ratio_band", k, low, high, "C0", label="min-max over runs")
    plot_line(ax, data, "ratio_median", k, mid, color="C0", marker="o", label="median")
    learning = (p.design.checks.get("learning") if p.design else None) or {}
    gain_error = learning.get("uncertainty", {}).get("gain_error")
    if gain_error is not None:
        for bound in (1 - gain_error, 1 + gain_error):
            ax.axhline(bound, color="0.4", lw=0.8, ls=":")
        data["stated_gain_error"] = gain_error
    ax.axhline(1.0, color="0.6", lw=0.8)
    redesigns = sorted(j for _, j in path["redesigned"])
    if redesigns:
        js, counts = np.unique(redesigns, return_counts=True)
        at = np.interp(js, k, mid)
        plot_line(
            ax,
            data,
            "redesigned",
            js,
            at,
            "v",
            color="C3",
            markersize=9,
            label="learning filter redesigned (after)",
        )
        data["redesign_runs"] = {"iteration": js, "runs": counts}
    ax.set_xlabel("iteration (grasp fused)")
    ax.set_ylabel("|P| at T's bandwidth / identified")
    ax.legend(loc="best", fontsize="small")
    n = len({run for run, _ in path["redesigned"]})
    caption = (
        f"{p.label}: the model fitted to each run's learning grasps (output-error fits fused "
        f"over the run), as |P| at the bandwidth of T over the identified model's; dotted: "
        f"the design's stated uncertainty. {n} of {path['runs']} runs redesigned their "
        "learning filter for it."
    )
    return fig, caption
