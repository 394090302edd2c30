"""Section 2, learning quality: the learning laws tuned alike, then compared on MuJoCo.

The paper's law, P-type, norm-optimal and no learning, each tuned on a small grid with
separate seeds, then run as campaigns on the three MuJoCo objects with the same seeds
and noise; every number read back from the store; the noise floor σ√N measured on the
simulated sensor.

Run alone: ``.venv/bin/python benchmarks/bench_learning.py [--quick] [--out DIR]`` (the
options of ``benchmarks/run.py``). A measurement, not a test.
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import matplotlib.ticker
import numpy as np

from common import LAWS, NO_GUARD, OBJECTS, Plan, fmt, save_figure, temporary_campaign
from graspilc import campaign, loop
from graspilc.config import CampaignConfig
from graspilc.floor import campaign_floor
from graspilc.hands.mujoco import FSR_NOISE_STD_N, MujocoHand

__all__ = ["FIGURE", "figure", "law_config", "markdown", "run_campaign", "section", "seed_spread"]

FIGURE = "learning.png"


def measure_sigma(plan: Plan) -> dict[str, Any]:
    """FSR noise on the MuJoCo hand: thumb on the spool, servo held 3 degrees past contact."""
    hand = MujocoHand("spool", seed=12345)
    first = hand.reset(12345)
    contact, _ = loop.approach(hand, [0], 0.2, 10.0, first)
    command = np.zeros(hand.n_fingers)
    command[0] = contact[0] + 3.0
    for _ in range(60):  # settle (about 3.4 s)
        hand.step(command)
    read, true = np.empty(plan.sigma_samples), np.empty(plan.sigma_samples)
    for k in range(plan.sigma_samples):
        read[k] = hand.step(command).force_n[0]
        true[k] = hand.true_force_n()[0]
    resid = read - true
    return {
        "method": "MujocoHand('spool'), thumb closed at 10 deg/s to contact, held at contact + "
                  "3 deg, 60 samples to settle, then std of the FSR reading",
        "samples": plan.sigma_samples,
        "held_force_n": float(read.mean()),
        "sigma_reading_n": float(read.std(ddof=1)),
        "sigma_true_force_n": float(true.std(ddof=1)),
        "sigma_reading_minus_true_n": float(resid.std(ddof=1)),
        "configured_noise_std_n": FSR_NOISE_STD_N,
        "adc_step_n": 19.62 / 1023,
    }


def law_config(law: str, setting: dict[str, Any], runs: int, iterations: int,
               seed: int) -> CampaignConfig:
    """A campaign configuration for one law and one setting of its parameters."""
    fields: dict[str, Any] = {"law": law, "runs": runs, "iterations": iterations,
                              "seed": seed, "divergence_growth": NO_GUARD}
    return CampaignConfig(**fields, **setting)


def run_campaign(config: CampaignConfig) -> dict[str, Any]:
    """Run a campaign in a temporary store; per object and iteration the stored statistics."""
    with temporary_campaign(config) as (store, cid, wall):
        summary = campaign.summary(store, cid)
        first = config.fingers[0]
        norms: dict[str, dict[int, list[float]]] = {}
        for (obj, finger), runs in store.iterations(cid).items():
            if finger != first:
                continue
            for its in runs.values():
                for j, it in its.items():
                    if it.status == "ok":
                        norms.setdefault(obj, {}).setdefault(j, []).append(it.error_norm)
    objects: dict[str, Any] = {}
    for obj, o in summary["objects"].items():
        its = o["iterations"]
        objects[obj] = {
            "mean": [i["error_norm_mean"] for i in its],
            "min": [i["error_norm_min"] for i in its],
            "max": [i["error_norm_max"] for i in its],
            "std": [float(np.std(norms[obj][i["index"]])) if norms.get(obj, {}).get(i["index"])
                    else float("nan") for i in its],
            "runs": [i["runs"] for i in its],
            "failed": [i["failed"] for i in its],
        }
    return {"campaign_status": summary["status"], "wall_s": wall, "objects": objects}


def tuning_score(result: dict[str, Any]) -> tuple[float, int, list[str]]:
    """Mean over objects of the mean error norm at iterations 2.. relative to iteration 0
    (NaN when an iteration had no ok run), the number of failed (faulted) grasps, and the
    objects the finger was refused on (its identified model fit too poorly: no score)."""
    scores, failed, refused = [], 0, []
    for name, o in result["objects"].items():
        m = np.asarray(o["mean"], dtype=float)
        if m.size == 0:
            refused.append(name)
            continue
        scores.append(float(np.mean(m[2:7]) / m[0]))
        failed += int(sum(o["failed"]))
    return (float(np.mean(scores)) if scores else float("nan")), failed, refused


def tune(plan: Plan) -> dict[str, Any]:
    """A grid per law on all three objects with separate seeds; the best mean score wins."""
    grids: dict[str, list[dict[str, Any]]] = {
        # "auto": D and the gain schedule designed from each identified model; a fixed
        # cutoff keeps a constant gain (the law before the design existed)
        "paper": [{"gain": g, "cutoff_hz": c} | ({} if c == "auto" else {"decay_from": None})
                  for g, c in plan.paper_grid],
        "p-type": [{"ptype_gain": k} for k in plan.ptype_grid],
        "norm-optimal": [{"step_weight": lam, "input_weight": rho}
                         for lam, rho in plan.normopt_grid],
    }
    out: dict[str, Any] = {"seed": 1000, "runs": plan.tune_runs,
                           "iterations": plan.tune_iterations + 1,
                           "score": "mean over objects of mean(error norm, iterations 2..6) "
                                    "/ error norm at iteration 0 over the objects the thumb "
                                    "was not refused on; settings with fewer refused "
                                    "objects, then fewer failed (faulted) grasps first, then "
                                    "the lowest score",
                           "laws": {}}
    for law, grid in grids.items():
        points = []
        for setting in grid:
            res = run_campaign(law_config(law, setting, plan.tune_runs, plan.tune_iterations,
                                          seed=1000))
            score, failed, refused = tuning_score(res)
            points.append({"setting": setting, "score": score, "failed_grasps": failed,
                           "refused_objects": refused})
        # A setting whose grasps trip the force reflex is unusable: fewest failures first.
        best = min(points, key=lambda p: (len(p["refused_objects"]), p["failed_grasps"],
                                          nan_last(p["score"])))
        out["laws"][law] = {"grid": points, "best": best["setting"]}
    out["laws"]["none"] = {"grid": [], "best": {}}
    return out


def nan_last(x: float) -> float:
    """``x``, or +inf when it is NaN (for sorting)."""
    return float("inf") if math.isnan(x) else x


def iterations_to_10pct(mean: list[float]) -> int:
    """First iteration whose mean error norm is within 10 % of the law's own best."""
    m = np.asarray(mean, dtype=float)
    return int(np.flatnonzero(m <= 1.1 * np.nanmin(m))[0])


def seed_spread(plan: Plan) -> dict[str, Any]:
    """The default campaign on several seeds: per object, per seed and min/median/max.

    Each seed's campaign (``CampaignConfig(runs=plan.spread_runs, seed=s)``: its own
    identification experiment, design and learning) is judged against its own floor, run
    0's last feedforward replayed ``plan.floor_replays`` times
    (:func:`graspilc.floor.campaign_floor`): converged (the summary's, mean of the last four
    iterations) / floor,
    iteration 1 / iteration 0, the identification's validation fit; a refused object is
    counted, not scored.
    """
    seeds: dict[str, dict[str, Any]] = {}
    for seed in plan.spread_seeds:
        config = CampaignConfig(runs=plan.spread_runs, seed=seed)
        with temporary_campaign(config) as (store, cid, _):
            summary = campaign.summary(store, cid)
            per: dict[str, Any] = {}
            for obj in config.objects:
                thumb = summary["objects"][obj]["fingers"].get("thumb")
                if not thumb or not thumb["iterations"]:
                    per[obj] = {"refused": True}
                    continue
                means = [i["error_norm_mean"] for i in thumb["iterations"]]
                fl = campaign_floor(store, cid, obj, plan.floor_replays, 0)["fingers"]["thumb"]
                converged = float(thumb["converged_n"])
                per[obj] = {"refused": False, "mean": means, "fit_percent": thumb["fit_percent"],
                            "floor_n": fl["floor_n"], "converged_n": converged,
                            "converged_over_floor": converged / fl["floor_n"],
                            "first_over_initial": means[1] / means[0]}
        seeds[str(seed)] = per
    spread: dict[str, Any] = {}
    for obj in OBJECTS:
        scored = [s[obj] for s in seeds.values() if not s[obj]["refused"]]
        spread[obj] = {"refused": len(seeds) - len(scored)} | {
            key: {"min": float(np.min(v)), "median": float(np.median(v)), "max": float(np.max(v))}
            for key in ("converged_over_floor", "first_over_initial", "fit_percent",
                        "converged_n")
            if (v := [s[key] for s in scored])
        }
    return {"seeds": list(plan.spread_seeds), "runs": plan.spread_runs,
            "replays": plan.floor_replays, "per_seed": seeds, "spread": spread}


def section(plan: Plan, results: dict[str, Any]) -> dict[str, Any]:
    """Section 2: tuned laws against each other on the three MuJoCo objects."""
    t0 = time.perf_counter()
    sigma = measure_sigma(plan)
    tuning = tune(plan)
    n = CampaignConfig().samples
    floor = sigma["sigma_reading_n"] * math.sqrt(n)
    laws: dict[str, Any] = {}
    for law in LAWS:
        setting = tuning["laws"][law]["best"]
        res = run_campaign(law_config(law, setting, plan.eval_runs, plan.eval_iterations, 0))
        for o in res["objects"].values():
            o["iterations_to_10pct_of_best"] = iterations_to_10pct(o["mean"])
            o["converged_error_norm"] = float(np.mean(o["mean"][-2:]))
            o["converged_over_noise_floor"] = o["converged_error_norm"] / floor
            o["best_mean"] = float(np.nanmin(o["mean"]))
        laws[law] = {"setting": setting, **res}
    return {
        "sigma": sigma,
        "samples": n,
        "noise_floor_n": floor,
        "noise_floor_definition": "sigma_reading_n * sqrt(N)",
        "converged_definition": "mean of the per-iteration means of the last two iterations",
        "guard": f"divergence_growth={NO_GUARD:g} (guard never trips; every run has every "
                 "iteration)",
        "seed": 0,
        "runs": plan.eval_runs,
        "iterations": plan.eval_iterations + 1,
        "tuning": tuning,
        "laws": laws,
        "seed_spread": seed_spread(plan),
        "section_wall_s": time.perf_counter() - t0,
    }


def figure(learning: dict[str, Any], path: Path) -> None:
    """Error norm per iteration (mean, min-max band) per object and law, with the floor."""
    fig, axes = plt.subplots(1, len(OBJECTS), figsize=(13, 4), sharey=False)
    for ax, obj in zip(axes, OBJECTS, strict=True):
        for c, law in enumerate(LAWS):
            o = learning["laws"][law]["objects"].get(obj)
            if o is None:
                continue
            mean, lo, hi = (np.array(o[k], dtype=float) for k in ("mean", "min", "max"))
            j = np.arange(mean.size)
            ax.plot(j, mean, "o-", color=f"C{c}", label=law, ms=3)
            ax.fill_between(j, lo, hi, color=f"C{c}", alpha=0.15)
        ax.axhline(learning["noise_floor_n"], color="k", ls=":", lw=0.8, label="σ√N")
        ax.set_yscale("log")
        ax.set_title(obj)
        ax.set_xlabel("iteration")
        ax.xaxis.set_major_locator(matplotlib.ticker.MaxNLocator(integer=True))
    axes[0].set_ylabel("error norm ‖r − y‖ (N), mean and min–max")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)


def markdown(results: dict[str, Any]) -> list[str]:
    """Section 2's tables, in markdown lines."""
    le = results["learning"]
    sg = le["sigma"]
    lines = [
        "### 2. Learning quality",
        "",
        f"σ = {sg['sigma_reading_n']:.4f} N (FSR reading on the spool held at "
        f"{sg['held_force_n']:.2f} N; true-force std {sg['sigma_true_force_n']:.4f} N; "
        f"configured {sg['configured_noise_std_n']} N); N = {le['samples']}; noise floor "
        f"σ√N = {le['noise_floor_n']:.3f} N. {le['runs']} runs x {le['iterations']} iterations "
        f"per object, seed {le['seed']}, {le['guard']}.",
        "",
        "Tuning (" + le["tuning"]["score"] + f", seed {le['tuning']['seed']}, "
        f"{le['tuning']['runs']} run(s) per point):",
        "",
        "| law | grid (setting: score) | chosen |",
        "|---|---|---|",
    ]
    for law in ("paper", "p-type", "norm-optimal"):
        t = le["tuning"]["laws"][law]
        grid = ", ".join(
            "/".join(f"{v}" for v in p["setting"].values()) + f": {fmt(p['score'])}"
            + (f" ({p['failed_grasps']} failed)" if p["failed_grasps"] else "")
            + (f" ({', '.join(p.get('refused_objects', []))} refused)"
               if p.get("refused_objects") else "")
            for p in t["grid"])
        keys = "/".join(t["grid"][0]["setting"].keys()) if t["grid"] else ""
        lines.append(f"| {law} ({keys}) | {grid} | {t['best']} |")
    n_it = le["iterations"]
    lines += ["", "Error norm (N) per iteration, mean ± std over the ok runs [min–max] "
              "(failed: grasps with a fault, not counted, not learned from):", "",
              "| law | object | " + " | ".join(f"it {j}" for j in range(n_it))
              + " | it. to 10 % of best | converged | converged / σ√N |",
              "|---|---|" + "---|" * n_it + "---|---|---|"]
    for law in LAWS:
        for obj in OBJECTS:
            o = le["laws"][law]["objects"].get(obj)
            if o is None:
                continue
            cells = [f"{fmt(mu, 4)} ± {fmt(sd, 2)} [{fmt(lo, 4)}–{fmt(hi, 4)}]"
                     + (f" ({nf} failed)" if nf else "")
                     for mu, sd, lo, hi, nf in zip(o["mean"], o["std"], o["min"], o["max"],
                                                   o["failed"], strict=True)]
            lines.append(f"| {law} | {obj} | " + " | ".join(cells)
                         + f" | {o['iterations_to_10pct_of_best']} | "
                         f"{fmt(o['converged_error_norm'], 4)} | "
                         f"{fmt(o['converged_over_noise_floor'])} |")
    sp = le.get("seed_spread")
    if sp:
        lines += ["", f"Seed spread: the default campaign on seeds {sp['seeds'][0]}-"
                  f"{sp['seeds'][-1]} ({sp['runs']} run(s) each, its own identification and "
                  f"design), each against its own floor (run 0's last feedforward replayed "
                  f"{sp['replays']} times); min / median / max over the seeds:", "",
                  "| object | refused | validation fit % | iteration 1 / 0 | converged (3-6) | "
                  "converged / floor |", "|---|---|---|---|---|---|"]
        for obj, o in sp["spread"].items():
            cells = [" / ".join(fmt(o[k][q]) for q in ("min", "median", "max")) if k in o
                     else "–" for k in ("fit_percent", "first_over_initial", "converged_n",
                                        "converged_over_floor")]
            lines.append(f"| {obj} | {o['refused']} of {len(sp['seeds'])} | "
                         + " | ".join(cells) + " |")
    return lines


if __name__ == "__main__":
    import run

    sys.exit(run.main(["--only", "learning", *sys.argv[1:]]))
