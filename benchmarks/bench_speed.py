"""Section 1, speed: real-time factors, host time of one controller step, peak memory.

Real-time factors of a MuJoCo grasp with one and five fingers, of a full default campaign
through :func:`graspilc.campaign.start`, and of the model-based hand one sample at a time
and vectorized; the host time of one controller step (``loop.run_trial`` on a hand with
no physics, and :class:`graspilc.loop.DiscreteFilter` alone); peak memory.

Run alone: ``.venv/bin/python benchmarks/bench_speed.py [--quick] [--out DIR]`` (the
options of ``benchmarks/run.py``). A measurement, not a test.
"""

from __future__ import annotations

import contextlib
import gc
import sys
import time
import tracemalloc
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import control
import matplotlib.pyplot as plt
import numpy as np
import numpy.typing as npt

import bench_mujoco
from common import (
    TS,
    Array,
    Plan,
    campaign_reference,
    fmt,
    maxrss_mib,
    paper_design,
    paper_plant,
    save_figure,
    temporary_campaign,
)
from graspilc import campaign, convergence, ilc, loop, studies
from graspilc.config import CampaignConfig
from graspilc.hands.base import Fault, Hand, Reading
from graspilc.hands.lti import LtiHand, LtiHandBatch, simulate_trials
from graspilc.hands.mujoco import FSR_NOISE_STD_N, MujocoHand

__all__ = ["FIGURE", "CountingBatch", "InstantHand", "figure", "markdown", "section"]

FIGURE = "speed.png"


def stats(values: npt.ArrayLike) -> dict[str, float]:
    """Median, 99th percentile, mean, min and max of a sample."""
    v = np.asarray(values, dtype=float)
    return {
        "median": float(np.median(v)),
        "p99": float(np.percentile(v, 99)),
        "mean": float(v.mean()),
        "min": float(v.min()),
        "max": float(v.max()),
        "count": int(v.size),
    }


@contextlib.contextmanager
def counting(cls: type) -> Iterator[dict[str, int]]:
    """Count ``step`` and ``reset`` calls on every instance of a Hand class meanwhile."""
    counts = {"step": 0, "reset": 0}
    step, reset = cls.step, cls.reset

    def counted_step(self: Any, servo_deg: Any) -> Reading:
        counts["step"] += 1
        return step(self, servo_deg)

    def counted_reset(self: Any, seed: int | None = None) -> Reading:
        counts["reset"] += 1
        return reset(self, seed)

    cls.step, cls.reset = counted_step, counted_reset  # type: ignore[method-assign]
    try:
        yield counts
    finally:
        cls.step, cls.reset = step, reset  # type: ignore[method-assign]


@contextlib.contextmanager
def counting_identification() -> Iterator[dict[str, int]]:
    """Count the identification grasps a campaign runs in this process meanwhile (each
    experiment takes two or more: a grasp fits, the next one validates)."""
    counts = {"grasps": 0}
    grasp = loop.identification_grasp

    def counted(*args: Any, **kwargs: Any) -> tuple[Array, Array, Array]:
        counts["grasps"] += 1
        return grasp(*args, **kwargs)

    loop.identification_grasp = counted  # type: ignore[assignment]
    try:
        yield counts
    finally:
        loop.identification_grasp = grasp  # type: ignore[assignment]


def traced_peak_mib(fn: Callable[[], object]) -> float:
    """Peak of Python allocations (tracemalloc) while ``fn`` runs (MiB)."""
    gc.collect()
    tracemalloc.start()
    try:
        fn()
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    return peak / 2**20


class InstantHand(Hand):
    """A hand with no physics, for timing the host's per-sample work.

    Force = ``gain · max(command - contact, 0)`` at once; it stamps
    ``time.perf_counter_ns()`` on entry to and exit from every :meth:`step`, so the time
    between one step's exit and the next step's entry is the host's work for one sample.
    """

    def __init__(self, contact_deg: float = 20.0, gain_n_per_deg: float = 2.0):
        self.contact_deg = contact_deg
        self.gain = gain_n_per_deg
        self.entries: list[int] = []
        self.exits: list[int] = []
        self._seq = 0

    def _reading(self, command: Array) -> Reading:
        force = self.gain * np.maximum(command - self.contact_deg, 0.0)
        self._seq += 1
        return Reading(self._seq * self.period_s, force, command, Fault.NONE, self._seq)

    def reset(self, seed: int | None = None) -> Reading:
        """Open and at rest; forget the time stamps."""
        self.entries.clear()
        self.exits.clear()
        self._seq = 0
        return self._reading(np.zeros(self.n_fingers))

    def step(self, servo_deg: npt.ArrayLike) -> Reading:
        """Instant response, time-stamped."""
        self.entries.append(time.perf_counter_ns())
        reading = self._reading(np.array(servo_deg, dtype=float))
        self.exits.append(time.perf_counter_ns())
        return reading

    def release(self) -> None:
        """Nothing to release."""


class CountingBatch(LtiHandBatch):
    """An :class:`LtiHandBatch` that counts hand-samples stepped (active runs per step)."""

    stepped = 0

    def _step(self, command: Array, mask: npt.NDArray[np.bool_]) -> Any:
        CountingBatch.stepped += int(np.count_nonzero(mask))
        return super()._step(command, mask)


def bench_grasps(plan: Plan, C: control.TransferFunction, r: Array) -> dict[str, Any]:
    """Closed-loop grasps (approach + N samples) on the MuJoCo hand, 1 and 5 fingers."""
    out: dict[str, Any] = {}
    for n_fingers in (1, 5):
        hand = MujocoHand("spool", seed=0)
        walls, steps = [], []
        for rep in range(plan.grasp_repeats):
            with counting(MujocoHand) as counts:
                t0 = time.perf_counter()
                log = loop.run_trial(hand, list(range(n_fingers)), [C] * n_fingers, r, seed=rep)
                walls.append(time.perf_counter() - t0)
            steps.append(counts["step"])
        wall = np.array(walls)
        sim = np.array(steps) * TS
        raw = bench_mujoco.grasp_seconds(n_fingers, repeats=plan.grasp_repeats)
        out[f"{n_fingers}_finger"] = {
            "wall_s": stats(wall),
            "samples_stepped": stats(steps),
            "real_time_factor_median": float(np.median(sim / wall)),
            "real_time_factor_best": float(np.max(sim / wall)),
            "last_grasp_ok": bool(log.ok),
            "position_only_90_samples_wall_s_best": raw,
            "position_only_real_time_factor": float(bench_mujoco.N_SAMPLES * TS / raw),
        }
    return out


def bench_campaign(plan: Plan) -> dict[str, Any]:
    """A default campaign through campaign.start with a temporary store; wall vs simulated.

    Its stored summary (:func:`graspilc.campaign.summary`) under ``"stored_summary"``.
    """
    config = CampaignConfig(runs=plan.campaign_runs, iterations=plan.campaign_iterations)
    with (
        counting(MujocoHand) as counts,
        counting_identification() as ident,
        temporary_campaign(config) as (store, cid, wall),
    ):
        summary = campaign.summary(store, cid)
        stored = sum(s.runs + s.failed for s in store.iteration_stats(cid))
        stops = [r for r in store.runs(cid) if getattr(r, "stop_reason", None)]
    planned = len(config.objects) * config.runs * (config.iterations + 1)
    sim = counts["step"] * TS
    result = {
        "config": {"objects": config.objects, "runs": config.runs,
                   "iterations": config.iterations + 1, "samples": config.samples},
        "grasps_planned": planned,
        "grasps_stored": stored,
        "identification_grasps": ident["grasps"],
        "runs_stopped_early": len(stops),
        "samples_stepped": counts["step"],
        "resets": counts["reset"],
        "wall_s": wall,
        "simulated_s": sim,
        "real_time_factor": sim / wall,
        "wall_per_grasp_s": wall / max(stored, 1),
        "stored_summary": summary,
    }
    return result


def bench_lti(plan: Plan, P: control.TransferFunction, C: control.TransferFunction,
              r: Array) -> dict[str, Any]:
    """Model-based hand: one sample at a time through loop.run_trial, and vectorized."""
    options = {"noise_std_n": FSR_NOISE_STD_N, "servo_resolution_deg": 0.1}
    hand = LtiHand(P, seed=0, **options)
    walls, steps = [], []
    for rep in range(max(3, plan.grasp_repeats)):
        with counting(LtiHand) as counts:
            t0 = time.perf_counter()
            loop.run_trial(hand, [0], [C], r, seed=rep)
            walls.append(time.perf_counter() - t0)
        steps.append(counts["step"])
    single = float(np.median(np.array(steps) * TS / np.array(walls)))
    batch: dict[str, Any] = {}
    for runs in plan.batch_sizes:
        CountingBatch.stepped = 0
        CountingBatch(P, list(range(runs)), **options).run_trial(C, r, np.zeros((runs, r.size)))
        sim = CountingBatch.stepped * TS
        times = []
        for rep in range(3 if runs <= 1000 else 1):
            seeds = list(range(rep * runs, (rep + 1) * runs))
            t0 = time.perf_counter()
            simulate_trials(P, C, r, np.zeros((runs, r.size)), seeds, **options)
            times.append(time.perf_counter() - t0)
        wall = float(np.median(times))
        batch[str(runs)] = {
            "wall_s": wall,
            "hand_samples": CountingBatch.stepped,
            "simulated_s": sim,
            "real_time_factor": sim / wall,
            "wall_per_grasp_ms": 1e3 * wall / runs,
        }
    study_runs = max(plan.batch_sizes[-2], 10)
    t0 = time.perf_counter()
    res = studies.study(runs=study_runs, iterations=10, seed=0, noise_std_n=FSR_NOISE_STD_N,
                    plant_error=0.3)
    study_wall = time.perf_counter() - t0
    approach = CountingBatch.stepped / plan.batch_sizes[-1] - r.size
    study_sim = res.error_norms.size * (r.size + approach) * TS
    return {"ilc_study": {"runs": study_runs, "iterations": 11, "wall_s": study_wall,
                          "simulated_s_estimate": study_sim,
                          "real_time_factor_estimate": study_sim / study_wall},
            "run_trial_one_hand_real_time_factor": single,
            "run_trial_one_hand_wall_s": stats(walls),
            "simulate_trials": batch}


def bench_latency(plan: Plan, C: control.TransferFunction, r: Array) -> dict[str, Any]:
    """Host time of one controller step: loop.run_trial on an instant hand, and the filter."""
    out: dict[str, Any] = {"period_ms": 1e3 * TS}
    for n_fingers in (1, 5):
        hand = InstantHand()
        per_sample: list[int] = []
        for rep in range(plan.latency_trials):
            loop.run_trial(hand, list(range(n_fingers)), [C] * n_fingers, r, seed=rep)
            entries = np.array(hand.entries[-r.size:])
            exits = np.array(hand.exits[-r.size:])
            per_sample.extend((entries[1:] - exits[:-1]).tolist())
        s = stats(np.array(per_sample) / 1e3)
        out[f"run_trial_host_us_{n_fingers}_finger"] = s
        out[f"run_trial_p99_fraction_of_period_{n_fingers}_finger"] = s["p99"] * 1e-6 / TS
    f = loop.DiscreteFilter(C)
    rng = np.random.default_rng(0)
    xs = rng.normal(0.0, 1.0, (plan.filter_steps, 1))
    times = np.empty(plan.filter_steps, dtype=np.int64)
    clock = time.perf_counter_ns
    for k in range(plan.filter_steps):
        t0 = clock()
        f.step(xs[k])
        times[k] = clock() - t0
    overhead = np.empty(10_000, dtype=np.int64)
    for k in range(overhead.size):
        t0 = clock()
        overhead[k] = clock() - t0
    out["discrete_filter_step_us"] = stats(times / 1e3)
    out["timer_overhead_us_median"] = float(np.median(overhead) / 1e3)
    out["discrete_filter_p99_fraction_of_period"] = float(np.percentile(times, 99) * 1e-9 / TS)
    return out


def bench_memory(C: control.TransferFunction, P: control.TransferFunction,
                 r: Array) -> dict[str, Any]:
    """Peak Python allocations (tracemalloc) of typical operations, and the process's maxrss."""

    def one_grasp() -> None:
        loop.run_trial(MujocoHand("spool", seed=0), [0], [C], r, seed=0)

    def small_campaign() -> None:
        config = CampaignConfig(objects=["spool"], runs=2, iterations=2)
        with temporary_campaign(config):
            pass

    def batch() -> None:
        simulate_trials(P, C, r, np.zeros((10_000, r.size)), list(range(10_000)),
                        noise_std_n=FSR_NOISE_STD_N)

    def analysis() -> None:
        d = paper_design(P)
        convergence.analyze(ilc.LearningLaw(d.L, ilc.lowpass(2.0, 2, TS)), d.T, r.size)
        ilc.NormOptimalLaw(d.T, r.size)

    return {
        "tracemalloc_peak_mib": {
            "mujoco_grasp_with_hand_construction": traced_peak_mib(one_grasp),
            "campaign_1_object_2_runs_3_iterations": traced_peak_mib(small_campaign),
            "lti_batch_10000_grasps": traced_peak_mib(batch),
            "analyze_and_norm_optimal_N90": traced_peak_mib(analysis),
        },
        "maxrss_mib_after_section": maxrss_mib(),
    }


def section(plan: Plan, results: dict[str, Any]) -> dict[str, Any]:
    """Section 1: speed, latency, memory (``results``, the run's other sections, unused)."""
    P = paper_plant()
    C = paper_design(P).C
    r = campaign_reference(10.0)
    t0 = time.perf_counter()
    out: dict[str, Any] = {}
    out["mujoco_grasp"] = bench_grasps(plan, C, r)
    out["default_campaign"] = bench_campaign(plan)
    out["model_hand"] = bench_lti(plan, P, C, r)
    out["latency"] = bench_latency(plan, C, r)
    out["memory"] = bench_memory(C, P, r)
    out["section_wall_s"] = time.perf_counter() - t0
    return out


def figure(speed: dict[str, Any], path: Path) -> None:
    """Real-time factors (log scale) and the host time per sample against the period."""
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    labels, values = [], []
    for k in ("1_finger", "5_finger"):
        labels.append(f"MuJoCo grasp {k.replace('_', ' ')}(s)")
        values.append(speed["mujoco_grasp"][k]["real_time_factor_median"])
    labels.append("default campaign")
    values.append(speed["default_campaign"]["real_time_factor"])
    labels.append("model hand run_trial")
    values.append(speed["model_hand"]["run_trial_one_hand_real_time_factor"])
    for runs, b in speed["model_hand"]["simulate_trials"].items():
        labels.append(f"model hand batch {runs}")
        values.append(b["real_time_factor"])
    ax1.bar(range(len(values)), values, color="C0")
    ax1.set_yscale("log")
    ax1.axhline(1.0, color="k", lw=0.8, ls="--")
    ax1.set_xticks(range(len(values)), labels, fontsize=7, rotation=45, ha="right")
    ax1.set_ylabel("real-time factor (simulated s / wall s)")
    ax1.set_title("Speed")
    lat = speed["latency"]
    names = ["run_trial 1 finger", "run_trial 5 fingers", "DiscreteFilter.step"]
    keys = ["run_trial_host_us_1_finger", "run_trial_host_us_5_finger", "discrete_filter_step_us"]
    med = [lat[k]["median"] for k in keys]
    p99 = [lat[k]["p99"] for k in keys]
    x = np.arange(len(names))
    ax2.bar(x - 0.2, med, 0.4, label="median")
    ax2.bar(x + 0.2, p99, 0.4, label="p99")
    ax2.set_yscale("log")
    ax2.axhline(lat["period_ms"] * 1e3, color="r", lw=0.8, ls="--", label="sample period")
    ax2.set_xticks(x, names, fontsize=8)
    ax2.set_ylabel("host time per sample (µs)")
    ax2.set_title("Controller step")
    ax2.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)


def markdown(results: dict[str, Any]) -> list[str]:
    """Section 1's tables, in markdown lines."""
    sp = results["speed"]
    lines = [
        "### 1. Speed",
        "",
        "| what | real-time factor | wall |",
        "|---|---|---|",
    ]
    for k in ("1_finger", "5_finger"):
        g = sp["mujoco_grasp"][k]
        lines.append(
            f"| MuJoCo closed-loop grasp, {k.replace('_', ' ')}(s) (approach + 90 samples, "
            f"{g['samples_stepped']['median']:.0f} samples) | {fmt(g['real_time_factor_median'])}"
            f" (position-only 90 samples: {fmt(g['position_only_real_time_factor'])}) | "
            f"{1e3 * g['wall_s']['median']:.0f} ms |")
    c = sp["default_campaign"]
    lines.append(
        f"| default campaign, {len(c['config']['objects'])} objects x {c['config']['runs']} runs x "
        f"{c['config']['iterations']} iterations ({c['grasps_stored']} grasps + "
        f"{c['identification_grasps']} identification, {c['samples_stepped']} samples) | "
        f"{fmt(c['real_time_factor'])} | {c['wall_s']:.1f} s |")
    mh = sp["model_hand"]
    lines.append(f"| model hand, loop.run_trial one sample at a time | "
                 f"{fmt(mh['run_trial_one_hand_real_time_factor'])} | "
                 f"{1e3 * mh['run_trial_one_hand_wall_s']['median']:.1f} ms |")
    for runs, b in mh["simulate_trials"].items():
        lines.append(f"| model hand, simulate_trials x {runs} | {fmt(b['real_time_factor'])} | "
                     f"{1e3 * b['wall_s']:.1f} ms |")
    st = mh["ilc_study"]
    lines.append(f"| model hand, ilc.study {st['runs']} runs x {st['iterations']} iterations "
                 f"(simulated time estimated) | {fmt(st['real_time_factor_estimate'])} | "
                 f"{st['wall_s']:.2f} s |")
    lat = sp["latency"]
    so = c["stored_summary"]["objects"]
    lines += ["", f"The default campaign as stored (paper law, γ = 1, D and gain schedule "
              f"designed from the model, guard on; "
              f"{c['runs_stopped_early']} run(s) stopped early by the guard): mean error norm "
              "per iteration (runs) "
              + "; ".join(f"{o}: " + ", ".join(f"{fmt(i['error_norm_mean'])} ({i['runs']})"
                                             for i in v["iterations"]) for o, v in so.items())
              + "."]
    lines += ["", f"Host time of one controller step (sample period {lat['period_ms']:.1f} ms):",
              "", "| measured | median (µs) | p99 (µs) | max (µs) | p99 / period |",
              "|---|---|---|---|---|"]
    for name, key, frac in (
        ("loop.run_trial per-sample host work, 1 finger", "run_trial_host_us_1_finger",
         lat["run_trial_p99_fraction_of_period_1_finger"]),
        ("loop.run_trial per-sample host work, 5 fingers", "run_trial_host_us_5_finger",
         lat["run_trial_p99_fraction_of_period_5_finger"]),
        ("DiscreteFilter.step of C alone", "discrete_filter_step_us",
         lat["discrete_filter_p99_fraction_of_period"]),
    ):
        s = lat[key]
        lines.append(f"| {name} | {s['median']:.1f} | {s['p99']:.1f} | {s['max']:.0f} | "
                     f"{frac:.2e} |")
    mem = sp["memory"]
    lines += ["", "Peak memory (tracemalloc, Python allocations only): "
              + "; ".join(f"{k.replace('_', ' ')} {v:.1f} MiB"
                          for k, v in mem["tracemalloc_peak_mib"].items())
              + f". Process maxrss after section 1: {mem['maxrss_mib_after_section']:.0f} MiB; "
              f"after the whole run: {results['maxrss_mib_end']:.0f} MiB.", ""]
    return lines


if __name__ == "__main__":
    import run

    sys.exit(run.main(["--only", "speed", *sys.argv[1:]]))
