"""Section 3, robustness: the paper's law designed on the nominal plant, run on others.

True plant gain and pole radius swept on the model-based hand; the contraction predicted
by :func:`graspilc.convergence.analyze` on the true loop against the one measured, for several
D and γ.

Run alone: ``.venv/bin/python benchmarks/bench_robustness.py [--quick] [--out DIR]`` (the
options of ``benchmarks/run.py``). A measurement, not a test.
"""

from __future__ import annotations

import math
import sys
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import control
import matplotlib.pyplot as plt
import numpy as np

from common import (
    PAPER_DEN,
    PAPER_NUM,
    TS,
    Array,
    Plan,
    campaign_reference,
    paper_design,
    save_figure,
)
from graspilc import convergence, ilc, lti, youla
from graspilc.hands.lti import UNLIMITED, LtiHandBatch

__all__ = [
    "CRITERIA",
    "FIGURE",
    "figure",
    "markdown",
    "measured_contraction",
    "region_summary",
    "section",
    "true_plant",
]

FIGURE = "robustness.png"


def true_plant(gain: float, radius: float) -> control.TransferFunction:
    """The paper's plant with its pole pair moved to ``radius`` (same angle, same DC gain)."""
    poles = np.roots(PAPER_DEN)
    angle = float(np.abs(np.angle(poles[0])))
    den = np.real(np.poly(radius * np.exp(np.array([1j, -1j]) * angle)))
    num = np.asarray(PAPER_NUM) * (sum(PAPER_NUM) / np.sum(PAPER_DEN)) / (
        sum(PAPER_NUM) / np.sum(den))
    return lti.make_tf(gain * num, den, TS)


def measured_contraction(norms: Array, increments: Array) -> dict[str, Any]:
    """Contraction of one noise-free run from its error norms and feedforward increments.

    Parameters
    ----------
    norms : ndarray, shape (K + 1,)
        ``‖e_j‖`` of iterations 0..K (N).
    increments : ndarray, shape (K,)
        ``‖uf_{j+1} - uf_j‖`` of the updates 0..K-1 (N); with a linear loop
        ``Δuf_{j+1} = M Δuf_j``, so their ratios measure what σ̄(M) bounds and tend to ρ(M).
    """
    ratios = norms[1:] / norms[:-1]
    k = min(5, ratios.size)
    tol = 1e-6 * norms[0]
    live = increments > 1e-9 * max(increments[0], 1e-300)
    inc_ratios = increments[1:][live[1:]] / increments[:-1][live[1:]]
    return {
        "error_ratio_first": float(ratios[0]),
        "error_ratio_geomean_first5": float(np.exp(np.mean(np.log(ratios[:k])))),
        "error_norm_monotone": bool(np.all(np.diff(norms) <= tol)),
        "feedforward_increment_ratio_max": float(inc_ratios.max()) if inc_ratios.size else 0.0,
        "feedforward_increment_ratio_last5": float(np.exp(np.mean(np.log(inc_ratios[-5:]))))
        if inc_ratios.size else 0.0,
        "feedforward_increment_monotone": bool(np.all(np.diff(increments) <= 1e-6 *
                                                       increments[0])),
        "final_over_initial_error": float(norms[-1] / norms[0]),
        "final_above_initial": bool(not np.isfinite(norms[-1]) or norms[-1] > norms[0]),
    }


def section(plan: Plan, results: dict[str, Any]) -> dict[str, Any]:
    """Section 3: the paper's law designed on the nominal plant, run on other plants."""
    t0 = time.perf_counter()
    nominal = paper_design()
    r = campaign_reference(10.0)
    n = r.size
    gains = np.array(plan.robust_gains)
    nominal_radius = float(np.abs(np.roots(PAPER_DEN)[0]))
    settings = []
    for gamma, cutoff in plan.robust_settings:
        D = None if cutoff is None else ilc.lowpass(cutoff, 2, TS)
        law = ilc.LearningLaw(nominal.L, D, gamma)
        grid = []
        for radius in plan.robust_radii:
            P = true_plant(1.0, radius)
            hands = LtiHandBatch(P, list(range(gains.size)), plant_gain_error=gains,
                                 noise_std_n=0.0, servo_resolution_deg=0.0, sensor=None,
                                 limits=UNLIMITED)
            uf = np.zeros((gains.size, n))
            norms = np.empty((gains.size, plan.robust_iterations + 1))
            increments = np.empty((gains.size, plan.robust_iterations))
            for j in range(plan.robust_iterations + 1):
                trial = hands.run_trial(nominal.C, r, uf)
                norms[:, j] = np.linalg.norm(trial.error_n, axis=1)
                if j < plan.robust_iterations:
                    nxt = law.update(uf, trial.error_n)
                    increments[:, j] = np.linalg.norm(nxt - uf, axis=1)
                    uf = nxt
            for i, g in enumerate(gains):
                loop_true = convergence.closed_loop(P, nominal.C, float(g))
                stable = max(youla.internal_stability(lti.make_tf(
                    float(g) * lti.parts(P)[0], lti.parts(P)[1], TS), nominal.C).values()) < 1
                with warnings.catch_warnings(), np.errstate(all="ignore"):
                    warnings.simplefilter("ignore", RuntimeWarning)
                    a = convergence.analyze(law, loop_true, n, n_frequencies=1000)
                grid.append({
                    "gain": float(g), "pole_radius": radius,
                    "time_constant_s": -TS / math.log(radius),
                    "feedback_stable": bool(stable),
                    "predicted": {k: a.as_dict()[k] for k in
                                  ("spectral_radius", "max_singular_value", "frequency_bound")},
                    "measured": measured_contraction(norms[i], increments[i]),
                })
        settings.append({"gamma": gamma, "cutoff_hz": cutoff, "points": grid,
                         "region": region_summary(grid, gains, plan.robust_radii)})
    return {
        "nominal_pole_radius": nominal_radius,
        "nominal_time_constant_s": -TS / math.log(nominal_radius),
        "pole_angle_rad": float(np.abs(np.angle(np.roots(PAPER_DEN)[0]))),
        "plant_family": "g * P with the pole pair at radius rho (angle and DC gain of the paper's "
                        "P kept); design, C, L and D from the nominal P",
        "simulation": "LtiHandBatch, noise 0, ideal sensor, no servo quantization, limits off; "
                      "approach and contact included; reference = campaign reference profile",
        "iterations": plan.robust_iterations + 1,
        "gains": gains.tolist(),
        "pole_radii": list(plan.robust_radii),
        "settings": settings,
        "section_wall_s": time.perf_counter() - t0,
    }


def intervals(values: list[float], mask: list[bool]) -> list[list[float]]:
    """Contiguous runs of ``values`` (sorted) where ``mask`` holds, as [first, last] pairs."""
    out: list[list[float]] = []
    for v, m in zip(values, mask, strict=True):
        if m and out and out[-1][2]:
            out[-1][1] = v
        elif m:
            out.append([v, v, True])
        elif out:
            out[-1][2] = False
    return [[lo, hi] for lo, hi, _ in out]


CRITERIA: dict[str, Callable[[dict[str, Any]], bool]] = {
    "sigma_max_below_1": lambda p: p["predicted"]["max_singular_value"] < 1.0,
    "spectral_radius_below_1": lambda p: p["predicted"]["spectral_radius"] < 1.0,
    "frequency_bound_below_1": lambda p: p["predicted"]["frequency_bound"] < 1.0,
    "measured_feedforward_monotone": lambda p: p["measured"]["feedforward_increment_monotone"],
    "measured_error_norm_monotone": lambda p: p["measured"]["error_norm_monotone"],
    "measured_final_below_initial": lambda p: not p["measured"]["final_above_initial"],
}
"""Predicted and measured convergence criteria of one grid point."""


def region_summary(grid: list[dict[str, Any]], gains: Array,
                   radii: tuple[float, ...]) -> dict[str, Any]:
    """Per pole radius, the gain intervals where each criterion holds; counts and agreement."""
    rows = []
    for radius in radii:
        pts = sorted((p for p in grid if p["pole_radius"] == radius), key=lambda p: p["gain"])
        g = [p["gain"] for p in pts]
        rows.append({"pole_radius": radius} | {
            name: intervals(g, [test(p) for p in pts]) for name, test in CRITERIA.items()})
    counts = {name: sum(test(p) for p in grid) for name, test in CRITERIA.items()}
    sig, ff = CRITERIA["sigma_max_below_1"], CRITERIA["measured_feedforward_monotone"]
    rho, conv = CRITERIA["spectral_radius_below_1"], CRITERIA["measured_final_below_initial"]
    return {
        "by_radius": rows,
        "counts": counts,
        "points": len(grid),
        "sigma_max_below_1_but_feedforward_not_monotone": sum(
            sig(p) and not ff(p) for p in grid),
        "spectral_radius_below_1_disagrees_with_final_below_initial": sum(
            rho(p) != conv(p) for p in grid),
    }


def figure(robust: dict[str, Any], path: Path) -> None:
    """Predicted σ̄(M) map with the measured-monotone points, one panel per setting."""
    settings = robust["settings"]
    cols = min(3, len(settings))
    rows = math.ceil(len(settings) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.6 * cols, 3.9 * rows), squeeze=False,
                             layout="constrained")
    gains, radii = np.array(robust["gains"]), np.array(robust["pole_radii"])
    for ax, s in zip(axes.flat, settings, strict=False):
        sig = np.full((radii.size, gains.size), np.nan)
        rho = np.full_like(sig, np.nan)
        mono = np.zeros_like(sig, dtype=bool)
        emono = np.zeros_like(mono)
        div = np.zeros_like(mono)
        for p in s["points"]:
            i = int(np.flatnonzero(radii == p["pole_radius"])[0])
            k = int(np.argmin(np.abs(gains - p["gain"])))
            sig[i, k] = p["predicted"]["max_singular_value"]
            rho[i, k] = p["predicted"]["spectral_radius"]
            mono[i, k] = p["measured"]["feedforward_increment_monotone"]
            emono[i, k] = p["measured"]["error_norm_monotone"]
            div[i, k] = p["measured"]["final_above_initial"]
        xi, yi = np.arange(gains.size), np.arange(radii.size)
        im = ax.pcolormesh(xi, yi, np.log10(np.clip(sig, 1e-3, 1e3)), cmap="RdYlGn_r",
                           vmin=-1, vmax=1, shading="nearest")
        if gains.size > 1 and radii.size > 1:
            ax.contour(xi, yi, sig, levels=[1.0], colors="k", linewidths=1.2)
            ax.contour(xi, yi, rho, levels=[1.0], colors="b", linewidths=1.0,
                       linestyles="--")
        gg, rr = np.meshgrid(xi, yi)
        both = mono & emono
        ax.scatter(gg[both], rr[both], marker="o", s=14, facecolors="none", edgecolors="k")
        ax.scatter(gg[mono & ~emono], rr[mono & ~emono], marker="^", s=14,
                   facecolors="none", edgecolors="k")
        ax.scatter(gg[~mono & ~div], rr[~mono & ~div], marker="x", s=14, color="k")
        ax.scatter(gg[div], rr[div], marker="s", s=14, color="k")
        ax.set_xticks(xi, [f"{g:g}" for g in gains], fontsize=7, rotation=90)
        ax.set_yticks(yi, [f"{r:.3g}" for r in radii], fontsize=7)
        cutoff = "no D" if s["cutoff_hz"] is None else f"D {s['cutoff_hz']:g} Hz"
        ax.set_title(f"γ = {s['gamma']:g}, {cutoff}", fontsize=9)
        ax.set_xlabel("true plant gain / nominal", fontsize=8)
        ax.set_ylabel("true pole radius (nominal 0.587)", fontsize=8)
    for ax in list(axes.flat)[len(settings):]:
        ax.axis("off")
    fig.colorbar(im, ax=axes, label="log10 σ̄(M) (black: σ̄=1, blue dashed: ρ=1)")
    fig.suptitle("measured: o feedforward steps and error norm monotone, ^ feedforward only, "
                 "x neither, ■ final error norm above the first", fontsize=9)
    save_figure(fig, path)


def markdown(results: dict[str, Any]) -> list[str]:
    """Section 3's tables, in markdown lines."""
    rb = results["robustness"]
    lines = ["", "### 3. Robustness (model-based hand, design from the nominal plant)", "",
              f"Plant family: {rb['plant_family']}. Nominal pole radius "
              f"{rb['nominal_pole_radius']:.4f} (time constant "
              f"{rb['nominal_time_constant_s']:.3f} s). {rb['simulation']}; "
              f"{rb['iterations']} iterations.", "",
              "Gain intervals (true / nominal) where each criterion holds:", "",
              "| γ | D | pole radius | σ̄(M) < 1 | ρ(M) < 1 | sup|M| < 1 | "
              "measured Δuf monotone | measured ‖e‖ monotone | measured final ‖e‖ < initial |",
              "|---|---|---|---|---|---|---|---|---|"]

    def rng_txt(v: list[list[float]]) -> str:
        return ", ".join(f"{lo:g}–{hi:g}" if lo != hi else f"{lo:g}" for lo, hi in v) or "none"

    for s in rb["settings"]:
        cutoff = "none" if s["cutoff_hz"] is None else f"{s['cutoff_hz']:g} Hz"
        for row in s["region"]["by_radius"]:
            lines.append(f"| {s['gamma']:g} | {cutoff} | {row['pole_radius']:.3f} | "
                         + " | ".join(rng_txt(row[k]) for k in CRITERIA) + " |")
    lines += ["", "Grid points where each criterion holds:", "",
              "| γ | D | " + " | ".join(k.replace("_", " ") for k in CRITERIA)
              + " | σ̄<1 but Δuf not monotone | (ρ<1) ≠ (final ‖e‖ < initial) |",
              "|---|---|" + "---|" * (len(CRITERIA) + 2)]
    for s in rb["settings"]:
        cutoff = "none" if s["cutoff_hz"] is None else f"{s['cutoff_hz']:g} Hz"
        g = s["region"]
        lines.append(f"| {s['gamma']:g} | {cutoff} | "
                     + " | ".join(f"{g['counts'][k]}/{g['points']}" for k in CRITERIA)
                     + f" | {g['sigma_max_below_1_but_feedforward_not_monotone']} | "
                     f"{g['spectral_radius_below_1_disagrees_with_final_below_initial']} |")
    return lines


if __name__ == "__main__":
    import run

    sys.exit(run.main(["--only", "robustness", *sys.argv[1:]]))
