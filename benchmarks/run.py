"""graspilc benchmarks: speed, learning quality against baselines, robustness, in one run.

Run ``.venv/bin/python benchmarks/run.py`` (about 10-15 minutes on 2 cores) or
``benchmarks/run.py --quick`` (under 2 minutes, smaller counts, every section). Writes
``<out>/results.json`` (every number), ``<out>/figures/*.png`` (one figure per section)
and the tables in markdown: between the markers of ``<out>/README.md`` when it has them,
else to ``<out>/summary.md``. ``--out`` defaults to this folder; ``--compare OLD.json``
prints the numbers that moved by more than 10 % against an earlier run.

Sections
--------
1. speed: real-time factors (MuJoCo grasp with one and five fingers, a full default
   campaign through :func:`graspilc.campaign.start`, the model-based hand one sample at a
   time and vectorized), host time of one controller step, peak memory.
2. learning: the paper's law, P-type, norm-optimal and no learning, each tuned on a small
   grid with separate seeds, then run as campaigns on the three MuJoCo objects with the
   same seeds and noise; numbers read back from the store.
3. robustness: true plant gain and pole radius swept on the model-based hand, predicted
   (:func:`graspilc.convergence.analyze`) against measured contraction, for several D and γ.

A measurement, not a test: nothing here asserts on a number.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime as dt
import gc
import json
import math
import platform
import resource
import subprocess
import sys
import tempfile
import time
import tracemalloc
import warnings
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import control  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import matplotlib.ticker  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import numpy.typing as npt  # noqa: E402
import scipy  # noqa: E402

from graspilc import campaign, convergence, ilc, loop, lti, studies, youla  # noqa: E402
from graspilc.config import CampaignConfig  # noqa: E402
from graspilc.hands.base import SAMPLE_PERIOD_S, Fault, Hand, Reading  # noqa: E402
from graspilc.hands.lti import UNLIMITED, LtiHand, LtiHandBatch, simulate_trials  # noqa: E402
from graspilc.hands.mujoco import FSR_NOISE_STD_N, MujocoHand  # noqa: E402
from graspilc.store import Store  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_mujoco  # noqa: E402
import bench_scaling  # noqa: E402

Array = npt.NDArray[np.float64]
HERE = Path(__file__).resolve().parent
TS = SAMPLE_PERIOD_S
PAPER_NUM, PAPER_DEN = campaign.PAPER_PLANT
LAWS = ("paper", "p-type", "norm-optimal", "none")
OBJECTS = ("spool", "ball", "dowel")
NO_GUARD = 1e9
"""``divergence_growth`` that never trips: the laws are compared on every iteration."""
MARK_START, MARK_END = "<!-- results:start -->", "<!-- results:end -->"


@dataclass(frozen=True)
class Plan:
    """Counts of one benchmark run (full or quick)."""

    name: str
    grasp_repeats: int
    campaign_runs: int
    campaign_iterations: int
    batch_sizes: tuple[int, ...]
    latency_trials: int
    filter_steps: int
    tune_runs: int
    tune_iterations: int
    paper_grid: tuple[tuple[float, float | str | None], ...]
    ptype_grid: tuple[float, ...]
    normopt_grid: tuple[tuple[float, float], ...]
    eval_runs: int
    eval_iterations: int
    sigma_samples: int
    robust_gains: tuple[float, ...]
    robust_radii: tuple[float, ...]
    robust_iterations: int
    robust_settings: tuple[tuple[float, float | None], ...]
    floor_runs: int = 10
    floor_replays: int = 10


FULL = Plan(
    name="full",
    grasp_repeats=10,
    campaign_runs=10,
    campaign_iterations=6,
    batch_sizes=(1, 10, 100, 1000, 10000),
    latency_trials=200,
    filter_steps=100_000,
    tune_runs=3,
    tune_iterations=6,
    paper_grid=((1.0, "auto"), *((g, c) for g in (0.25, 0.5, 1.0) for c in (1.0, 2.0, 4.0))),
    ptype_grid=(0.1, 0.2, 0.3, 0.5, 0.7, 1.0, 1.5, 2.0, 3.0),
    normopt_grid=tuple((lam, rho) for lam in (1e-3, 1e-2, 1e-1) for rho in (0.0, 1e-2, 1e-1)),
    eval_runs=10,
    eval_iterations=6,
    sigma_samples=600,
    robust_gains=(0.3, 0.4, 0.5, 0.6, 0.7, 0.85, 1.0, 1.2, 1.5, 1.8, 2.2, 2.6, 3.0),
    robust_radii=(0.35, 0.45, 0.5, 0.55, 0.5867, 0.62, 0.68, 0.75, 0.85),
    robust_iterations=20,
    robust_settings=((1.0, 2.0), (1.0, 1.0), (1.0, 4.0), (1.0, None), (0.5, 2.0), (0.25, 2.0)),
)
QUICK = Plan(
    name="quick",
    grasp_repeats=2,
    campaign_runs=2,
    campaign_iterations=2,
    batch_sizes=(1, 100, 1000),
    latency_trials=20,
    filter_steps=10_000,
    tune_runs=1,
    tune_iterations=3,
    paper_grid=((1.0, "auto"), (1.0, 2.0)),
    ptype_grid=(0.5, 1.0),
    normopt_grid=((1e-3, 0.0), (1e-2, 0.0)),
    eval_runs=2,
    eval_iterations=3,
    sigma_samples=150,
    robust_gains=(0.3, 1.0, 3.0),
    robust_radii=(0.45, 0.5867, 0.75),
    robust_iterations=6,
    robust_settings=((1.0, 2.0), (0.5, 2.0), (1.0, None)),
    floor_runs=2,
    floor_replays=3,
)


# --------------------------------------------------------------------------- helpers


def paper_plant() -> control.TransferFunction:
    """The published thumb-on-spool plant."""
    return lti.make_tf(PAPER_NUM, PAPER_DEN, TS)


def paper_design(P: control.TransferFunction | None = None) -> youla.Design:
    """The default design (poles -3, -3, one sample of delay) for P (default: the paper's)."""
    return youla.design(paper_plant() if P is None else P, youla.target_from_poles([-3, -3], TS, 1))


def campaign_reference(target_n: float, config: CampaignConfig | None = None) -> Array:
    """The force reference (N) that :func:`campaign.execute` builds for a target (N)."""
    c = CampaignConfig() if config is None else config
    return loop.force_reference(target_n, c.samples, TS, c.rise_s, c.contact_threshold_n)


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


def maxrss_mib() -> float:
    """Peak resident set size of this process so far (MiB; Linux reports KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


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


def finite(x: Any) -> Any:
    """JSON-safe copy: numpy scalars to Python, non-finite floats to None."""
    if isinstance(x, dict):
        return {str(k): finite(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [finite(v) for v in x]
    if isinstance(x, np.ndarray):
        return finite(x.tolist())
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def machine() -> dict[str, Any]:
    """Where and with what the numbers were measured."""
    model = platform.processor() or "unknown"
    with contextlib.suppress(OSError, subprocess.SubprocessError):
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
        for line in out.splitlines():
            if line.startswith("Model name:"):
                model = line.split(":", 1)[1].strip()
    commit, dirty = "unknown", []
    with contextlib.suppress(OSError, subprocess.SubprocessError):
        commit = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True,
            cwd=HERE,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--", "src"], capture_output=True, text=True,
            check=True, cwd=HERE,
        ).stdout.split("\n")
    import hashlib
    import os

    from graspilc.hands.mujoco import model_path

    load = os.getloadavg()
    model_sha = hashlib.sha256(model_path().read_bytes()).hexdigest()[:12]
    return {
        "cpu_model": model,
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "control": control.__version__,
        "mujoco": mujoco.__version__,
        "matplotlib": matplotlib.__version__,
        "platform": platform.platform(),
        "date_utc": dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M"),
        "git_commit": commit,
        "src_changes_not_committed": [d.strip() for d in dirty if d.strip()],
        "mujoco_model_sha256_12": model_sha,
        "load_average_at_start": list(load),
    }


# --------------------------------------------------------------------------- section 1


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


def bench_campaign(plan: Plan) -> tuple[dict[str, Any], dict[str, Any]]:
    """A default campaign through campaign.start with a temporary store; wall vs simulated."""
    config = CampaignConfig(runs=plan.campaign_runs, iterations=plan.campaign_iterations)
    with tempfile.TemporaryDirectory() as tmp, Store(Path(tmp) / "bench.sqlite") as store:
        with counting(MujocoHand) as counts:
            t0 = time.perf_counter()
            cid = campaign.start(config, store)
            wall = time.perf_counter() - t0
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
        "identification_grasps": len(config.objects),
        "runs_stopped_early": len(stops),
        "samples_stepped": counts["step"],
        "resets": counts["reset"],
        "wall_s": wall,
        "simulated_s": sim,
        "real_time_factor": sim / wall,
        "wall_per_grasp_s": wall / max(stored, 1),
    }
    return result, summary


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
        with tempfile.TemporaryDirectory() as tmp, Store(Path(tmp) / "m.sqlite") as store:
            campaign.start(config, store)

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


def section_speed(plan: Plan) -> tuple[dict[str, Any], dict[str, Any]]:
    """Section 1: speed, latency, memory."""
    P = paper_plant()
    C = paper_design(P).C
    r = campaign_reference(10.0)
    t0 = time.perf_counter()
    out: dict[str, Any] = {}
    out["mujoco_grasp"] = bench_grasps(plan, C, r)
    out["default_campaign"], summary = bench_campaign(plan)
    out["model_hand"] = bench_lti(plan, P, C, r)
    out["latency"] = bench_latency(plan, C, r)
    out["memory"] = bench_memory(C, P, r)
    out["section_wall_s"] = time.perf_counter() - t0
    return out, summary


# --------------------------------------------------------------------------- section 2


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
    with tempfile.TemporaryDirectory() as tmp, Store(Path(tmp) / "c.sqlite") as store:
        t0 = time.perf_counter()
        cid = campaign.start(config, store)
        wall = time.perf_counter() - t0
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


def section_learning(plan: Plan) -> dict[str, Any]:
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
        "section_wall_s": time.perf_counter() - t0,
    }


# --------------------------------------------------------------------------- section 4


def section_floor(plan: Plan, learning: dict[str, Any]) -> dict[str, Any]:
    """Section 4: the achievable floor where the learning is measured, before and after.

    "after": the default campaign (servo frames restarted at every tick with the pulse
    dither, D and gain schedule designed from the model); "before": the previous firmware
    (free-running 20 ms frames, no dither) and the previous fixed law (γ = 1, D 2 Hz).
    For each, run 0's last feedforward is replayed ``floor_replays`` times per object
    (:func:`graspilc.floor.campaign_floor`); each law of section 2 is judged against the
    "after" floor.
    """
    from graspilc.floor import campaign_floor

    t0 = time.perf_counter()

    def old_board(config: CampaignConfig, obj: str) -> MujocoHand:
        return MujocoHand(obj, seed=config.seed, dither_deg=0.0, frame_sync=False)

    cases = {
        "after": (CampaignConfig(runs=plan.floor_runs, divergence_growth=NO_GUARD), None),
        "before": (
            CampaignConfig(runs=plan.floor_runs, divergence_growth=NO_GUARD, cutoff_hz=2.0,
                           decay_from=None),
            old_board,
        ),
    }
    out: dict[str, Any] = {"replays": plan.floor_replays, "runs": plan.floor_runs,
                           "converged_definition": "mean of the per-iteration means, "
                                                   "iterations 3-6", "cases": {}}
    for name, (config, factory) in cases.items():
        with tempfile.TemporaryDirectory() as tmp, Store(Path(tmp) / "c.sqlite") as store:
            cid = campaign.start(config, store, hand_factory=factory or campaign.make_hand)
            summary = campaign.summary(store, cid)
            objects = {}
            for obj in config.objects:
                fl = campaign_floor(store, cid, obj, plan.floor_replays, 0,
                                    factory or campaign.make_hand)["fingers"]["thumb"]
                means = [i["error_norm_mean"] for i in summary["objects"][obj]["iterations"]]
                objects[obj] = fl | {"mean": means, "first_over_initial": means[1] / means[0]}
        out["cases"][name] = {"objects": objects}
    floors = {o: v["floor_n"] for o, v in out["cases"]["after"]["objects"].items()}
    out["laws_over_floor"] = {
        law: {o: float(np.mean(v["mean"][3:7])) / floors[o]
              for o, v in res["objects"].items() if o in floors}
        for law, res in learning["laws"].items()
    }
    out["section_wall_s"] = time.perf_counter() - t0
    return out


# --------------------------------------------------------------------------- section 3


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


def section_robustness(plan: Plan) -> dict[str, Any]:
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


# --------------------------------------------------------------------------- figures


def figure_speed(speed: dict[str, Any], path: Path) -> None:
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
    fig.savefig(path, dpi=110)
    plt.close(fig)


def figure_learning(learning: dict[str, Any], path: Path) -> None:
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
    fig.savefig(path, dpi=110)
    plt.close(fig)


def figure_robustness(robust: dict[str, Any], path: Path) -> None:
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
    fig.savefig(path, dpi=110)
    plt.close(fig)


# --------------------------------------------------------------------------- markdown


def fmt(x: float | None, digits: int = 3) -> str:
    """A number for a table."""
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "–"
    return f"{x:.{digits}g}"


def markdown(results: dict[str, Any]) -> str:
    """The tables of a run, in markdown."""
    m, sp = results["machine"], results["speed"]
    lines = [
        f"Run `{results['plan']}` on {m['date_utc']} UTC, {m['cpu_model']}, {m['cores']} cores, "
        f"Python {m['python']}, numpy {m['numpy']}, mujoco {m['mujoco']}, scipy {m['scipy']}, "
        f"control {m['control']}; graspilc at {m['git_commit']}, MuJoCo model sha256 "
        f"{m['mujoco_model_sha256_12']}…"
        + (f" with uncommitted changes in {', '.join(m['src_changes_not_committed'])}"
           if m["src_changes_not_committed"] else "")
        + f". Load average at start {', '.join(f'{v:.2f}' for v in m['load_average_at_start'])};"
        f" total wall time {results['total_wall_s']:.0f} s.",
        "",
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
    le = results["learning"]
    sg = le["sigma"]
    lines += [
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
    rb = results["robustness"]
    lines += ["", "### 3. Robustness (model-based hand, design from the nominal plant)", "",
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
    lines += ["", "Figures: `figures/speed.png`, `figures/learning.png`, "
              "`figures/robustness.png`."]
    lines += floor_markdown(results["floor"])
    return "\n".join(lines) + "\n"


def floor_markdown(fl: dict[str, Any]) -> list[str]:
    """Section 4's tables."""
    lines = ["", "### 4. Achievable floor, before and after", "",
             f"Run 0's last feedforward replayed {fl['replays']} times per object on the "
             f"MuJoCo hand ({fl['runs']} learning runs; converged = {fl['converged_definition']})."
             " F: grasp-to-grasp part; |ē|: the repeatable error; start: |ē| over the "
             "2 unreachable samples; floor = sqrt(start² + F²).", "",
             "| case | object | F (N) | |ē| (N) | start (N) | floor (N) | it 0 | it 1 / it 0 | "
             "converged (N) | converged / floor |", "|---|---|---|---|---|---|---|---|---|---|"]
    label = {"before": "before (free frames, no dither; γ = 1, D 2 Hz)",
             "after": "after (synchronised frames + dither; designed D and γ)"}
    for case in ("before", "after"):
        for obj, v in fl["cases"][case]["objects"].items():
            conv = float(np.mean(v["mean"][3:7]))
            lines.append(
                f"| {label[case]} | {obj} | {fmt(v['grasp_to_grasp_n'])} | "
                f"{fmt(v['mean_error_norm_n'])} | {fmt(v['unreachable_n'])} | "
                f"{fmt(v['floor_n'])} | {fmt(v['mean'][0])} | {fmt(v['first_over_initial'])} | "
                f"{fmt(conv)} | {fmt(conv / v['floor_n'])} |")
    lines += ["", "Each law of section 2 (its tuned setting, on the new board) against the "
              "\"after\" floor: converged (iterations 3-6) / floor.", "",
              "| law | " + " | ".join(fl["cases"]["after"]["objects"]) + " |",
              "|---|" + "---|" * len(fl["cases"]["after"]["objects"])]
    for law, per in fl["laws_over_floor"].items():
        lines.append(f"| {law} | " + " | ".join(fmt(per.get(o, float('nan')))
                                                for o in fl["cases"]["after"]["objects"]) + " |")
    return lines


def write_markdown(out: Path, text: str) -> Path:
    """Into ``out/README.md`` between the markers if it has them, else ``out/summary.md``."""
    readme = out / "README.md"
    if readme.exists():
        old = readme.read_text(encoding="utf-8")
        if MARK_START in old and MARK_END in old:
            head, rest = old.split(MARK_START, 1)
            _, tail = rest.split(MARK_END, 1)
            readme.write_text(f"{head}{MARK_START}\n{text}{MARK_END}{tail}", encoding="utf-8")
            return readme
    path = out / "summary.md"
    path.write_text(text, encoding="utf-8")
    return path


def flatten(x: Any, prefix: str = "") -> dict[str, float]:
    """Numeric leaves of a results tree by dotted path."""
    out: dict[str, float] = {}
    if isinstance(x, dict):
        for k, v in x.items():
            out |= flatten(v, f"{prefix}.{k}" if prefix else str(k))
    elif isinstance(x, list):
        for i, v in enumerate(x):
            out |= flatten(v, f"{prefix}[{i}]")
    elif isinstance(x, int | float) and not isinstance(x, bool):
        out[prefix] = float(x)
    return out


def compare(old_path: Path, new: dict[str, Any], threshold: float = 0.1) -> list[str]:
    """Numbers that moved by more than ``threshold`` (relative) since an earlier results file."""
    old = flatten(json.loads(old_path.read_text(encoding="utf-8")))
    lines = []
    for key, value in flatten(new).items():
        if key.startswith("machine") or key not in old:
            continue
        before = old[key]
        scale = max(abs(before), abs(value), 1e-12)
        if abs(value - before) / scale > threshold:
            lines.append(f"{key}: {before:.4g} -> {value:.4g}")
    return lines


# --------------------------------------------------------------------------- main


def main(argv: list[str] | None = None) -> int:
    """Run every section, write the JSON, the figures and the tables."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--quick", action="store_true", help="small counts (under 2 minutes)")
    parser.add_argument("--out", type=Path, default=HERE,
                        help="folder for results.json, figures/ and the tables (default: here)")
    parser.add_argument("--compare", type=Path, default=None,
                        help="an earlier results.json: print what moved by more than 10 %%")
    parser.add_argument("--scaling", action="store_true",
                        help="also section 5: workers, a Dask cluster, physics-only ratio")
    args = parser.parse_args(argv)
    plan = QUICK if args.quick else FULL
    out: Path = args.out
    figures = out / "figures"
    figures.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    results: dict[str, Any] = {"plan": plan.name, "plan_counts": asdict(plan),
                               "machine": machine()}
    print(f"[{plan.name}] section 1: speed", flush=True)
    results["speed"], default_summary = section_speed(plan)
    results["speed"]["default_campaign"]["stored_summary"] = default_summary
    print(f"  done in {results['speed']['section_wall_s']:.0f} s; section 2: learning", flush=True)
    results["learning"] = section_learning(plan)
    print(f"  done in {results['learning']['section_wall_s']:.0f} s; section 3: robustness",
          flush=True)
    results["robustness"] = section_robustness(plan)
    print(f"  done in {results['robustness']['section_wall_s']:.0f} s; section 4: floor",
          flush=True)
    results["floor"] = section_floor(plan, results["learning"])
    print(f"  done in {results['floor']['section_wall_s']:.0f} s", flush=True)
    if args.scaling:
        print("section 5: scaling (bench_scaling.py)", flush=True)
        results["scaling"] = bench_scaling.section(plan.name == "quick")
    results["maxrss_mib_end"] = maxrss_mib()
    results["total_wall_s"] = time.perf_counter() - t0
    results = finite(results)
    figure_speed(results["speed"], figures / "speed.png")
    figure_learning(results["learning"], figures / "learning.png")
    figure_robustness(results["robustness"], figures / "robustness.png")
    (out / "results.json").write_text(json.dumps(results, indent=1, allow_nan=False) + "\n",
                                      encoding="utf-8")
    text = markdown(results)
    if "scaling" in results:
        text += "\n\n### 5. Scaling\n\n" + bench_scaling.markdown(results["scaling"])
    where = write_markdown(out, text)
    print(text)
    print(f"wrote {out / 'results.json'}, {figures}/*.png, tables in {where}; "
          f"{results['total_wall_s']:.0f} s in all")
    if args.compare is not None:
        moved = compare(args.compare, results)
        print(f"{len(moved)} numbers moved by more than 10 % since {args.compare}:")
        print("\n".join(moved))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
