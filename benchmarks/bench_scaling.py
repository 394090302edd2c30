"""Scaling and physics cost of a campaign: workers, a Dask cluster, and mj_step's share.

Run ``.venv/bin/python benchmarks/bench_scaling.py [--repeats 3] [--quick] [--json FILE]``
(about 3 minutes on 2 cores; ``--quick``: one object, under a minute), or as section 5 of
``benchmarks/run.py --scaling``. A measurement, not a test: nothing here asserts on a number.

1. scaling: the default campaign (:class:`graspilc.config.CampaignConfig`) through
   :func:`graspilc.campaign.start` with 1 and 2 worker processes and on a Dask
   ``LocalCluster`` of 2 worker processes (1 thread each; its start-up is not counted),
   ``repeats`` rounds in alternating order so that a change of machine load hits every
   mode alike; the load average is read before each run and every store is compared
   with the serial one (arrays, models, designs, stop reasons: equal or not).
2. physics: the serial default campaign with every ``mujoco.mj_step`` call timed: the
   campaign's wall time over the time inside ``mj_step`` (physics-only time), and what
   the rest is (the hand's sensor path, the controller, identification and design,
   the store); and the raw cost of one control period (``mj_step(nstep=28)``) of the
   same model in contact, against what it costs inside the campaign.
3. solver: MuJoCo solver settings (tolerance, iterations, line-search iterations) on
   grasps of the thumb on each object and of five fingers on the spool, noise off: the
   FSR readings in ADC counts against the nominal settings, and the time in mj_step.
   A setting is only worth taking if every count is equal (the sensor cannot tell).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from common import TS, Plan, paper_design
from graspilc import campaign, loop
from graspilc.config import CampaignConfig
from graspilc.hands import fsr
from graspilc.hands import mujoco as hand_module
from graspilc.hands.mujoco import MujocoHand
from graspilc.parallel import Pool, open_pool
from graspilc.store import Store

SOLVER_SETTINGS: dict[str, dict[str, Any]] = {
    "nominal (Newton, 20 it., tol 1e-8, 10 ls)": {},
    "tolerance 1e-6": {"tolerance": 1e-6},
    "tolerance 1e-5": {"tolerance": 1e-5},
    "iterations 10": {"iterations": 10},
    "iterations 4": {"iterations": 4},
    "ls_iterations 5": {"ls_iterations": 5},
    "ls_iterations 3": {"ls_iterations": 3},
}


def load() -> list[float]:
    """1, 5 and 15 minute load averages."""
    return [round(v, 2) for v in os.getloadavg()]


def store_digest(path: Path, cid: int) -> tuple[Any, ...]:
    """Everything a campaign stored that does not depend on the wall clock."""
    with Store(path, create=False) as db:
        arrays = tuple(
            (
                key,
                run,
                j,
                it.status,
                it.note,
                *(
                    getattr(it, n).tobytes()
                    for n in ("time_s", "force", "servo", "feedforward", "error")
                ),
            )
            for key, runs in db.iterations(cid).items()
            for run, its in runs.items()
            for j, it in its.items()
        )
        models = tuple(
            (o, f, db.model(cid, o, f).theta.tobytes())  # type: ignore[union-attr]
            for (o, f) in db.iterations(cid)
        )
        return arrays, models, tuple(db.runs(cid)), db.campaign(cid).status


def timed_campaign(config: CampaignConfig, pool: Pool | None) -> tuple[float, tuple[Any, ...]]:
    """Wall time (s) of one campaign into a fresh store, and what it stored."""
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "s.sqlite"
        with Store(path) as db:
            t0 = time.perf_counter()
            cid = campaign.start(config, db, pool=pool)
            wall = time.perf_counter() - t0
        return wall, store_digest(path, cid)


@contextmanager
def cluster(workers: int) -> Iterator[tuple[Pool | None, float]]:
    """A Dask LocalCluster of worker processes as a pool, and its start-up time (s)."""
    try:
        from distributed import LocalCluster
    except ImportError:
        yield None, float("nan")
        return
    t0 = time.perf_counter()
    with (
        LocalCluster(
            n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None
        ) as c,
        open_pool(scheduler=c.scheduler_address) as pool,
    ):
        yield pool, time.perf_counter() - t0


def scaling(config: CampaignConfig, repeats: int) -> dict[str, Any]:
    """Wall times of the campaign with 1, 2 workers and on a 2-worker Dask cluster."""
    runs: dict[str, list[dict[str, Any]]] = {"workers_1": [], "workers_2": [], "cluster_2": []}
    with open_pool(2) as two, cluster(2) as (dask_pool, startup):
        reference = None
        for r in range(repeats):
            order = [("workers_1", None), ("workers_2", two), ("cluster_2", dask_pool)]
            for name, pool in order if r % 2 == 0 else order[::-1]:
                if name == "cluster_2" and pool is None:
                    continue
                before = load()
                wall, digest = timed_campaign(config, pool)
                reference = digest if name == "workers_1" and reference is None else reference
                runs[name].append({"wall_s": wall, "load_before": before, "digest": digest})
    out: dict[str, Any] = {"cluster_startup_s": startup, "modes": {}}
    serial = statistics.median(x["wall_s"] for x in runs["workers_1"])
    for name, xs in runs.items():
        if not xs:
            continue
        walls = [x["wall_s"] for x in xs]
        out["modes"][name] = {
            "wall_s": walls,
            "median_s": statistics.median(walls),
            "min_s": min(walls),
            "speedup_median": serial / statistics.median(walls),
            "speedup_best": min(x["wall_s"] for x in runs["workers_1"]) / min(walls),
            "load_before": [x["load_before"] for x in xs],
            "store_equals_serial": all(x["digest"] == reference for x in xs),
        }
    return out


@contextmanager
def step_clock() -> Iterator[list[float]]:
    """Time every mujoco.mj_step call made by the MuJoCo hand: [seconds, calls]."""
    acc = [0.0, 0.0]
    real = mujoco.mj_step

    def timed(*args: Any, **kwargs: Any) -> None:
        t0 = time.perf_counter()
        real(*args, **kwargs)
        acc[0] += time.perf_counter() - t0
        acc[1] += 1

    hand_module.mujoco.mj_step = timed  # type: ignore[assignment]
    try:
        yield acc
    finally:
        hand_module.mujoco.mj_step = real  # type: ignore[assignment]


@contextmanager
def clocked(owner: Any, name: str, acc: dict[str, float]) -> Iterator[None]:
    """Add the time spent in ``owner.name`` to ``acc[name]``."""
    real: Callable[..., Any] = getattr(owner, name)

    def timed(*args: Any, **kwargs: Any) -> Any:
        t0 = time.perf_counter()
        try:
            return real(*args, **kwargs)
        finally:
            acc[name] = acc.get(name, 0.0) + time.perf_counter() - t0

    setattr(owner, name, timed)
    try:
        yield
    finally:
        setattr(owner, name, real)


def physics(config: CampaignConfig) -> dict[str, Any]:
    """The serial campaign against the time inside mj_step, and the raw step cost."""
    with step_clock() as acc:
        wall, _ = timed_campaign(config, None)
    physics_s, calls = acc
    # Where the rest goes: a second, instrumented run (the wrappers cost a little).
    parts: dict[str, float] = {}
    with (
        step_clock() as acc2,
        clocked(MujocoHand, "_read", parts),
        clocked(loop, "run_trial", parts),
        clocked(campaign, "plan_object", parts),
        clocked(Store, "save_iterations", parts),
    ):
        wall2, _ = timed_campaign(config, None)
    # Raw cost of one control period of the same model, in contact (thumb 3 deg past it).
    hand = MujocoHand("spool", seed=0, noise_std_n=0.0)
    contact, _ = loop.approach(hand, [0], 0.2, 10.0, hand.reset(0))
    command = np.zeros(5)
    command[0] = contact[0] + 3.0
    for _ in range(20):
        hand.step(command)
    # interleaved in short blocks: two long loops one after the other read 1.02-1.37x on
    # an idle machine (it drifts between them), blocks of 50 1.18-1.28x
    raw_s = hand_s = 0.0
    blocks, block = 40, 50
    for _ in range(blocks):
        t0 = time.perf_counter()
        for _ in range(block):
            mujoco.mj_step(hand.model, hand.data, nstep=hand.substeps)
        t1 = time.perf_counter()
        for _ in range(block):
            hand.step(command)
        raw_s, hand_s = raw_s + t1 - t0, hand_s + time.perf_counter() - t1
    raw_period_s, hand_period_s = raw_s / (blocks * block), hand_s / (blocks * block)
    return {
        "campaign_wall_s": wall,
        "mj_step_s": physics_s,
        "mj_step_calls": int(calls),
        "campaign_over_physics": wall / physics_s,
        "instrumented": {
            "campaign_wall_s": wall2,
            "mj_step_s": acc2[0],
            "hand_read_s": parts.get("_read", 0.0),
            "run_trial_s": parts.get("run_trial", 0.0),
            "plan_object_s": parts.get("plan_object", 0.0),
            "store_save_s": parts.get("save_iterations", 0.0),
        },
        "raw_period_us": 1e6 * raw_period_s,
        "hand_step_period_us": 1e6 * hand_period_s,
        "hand_step_over_raw": hand_period_s / raw_period_s,
    }


def solver(repeats: int = 2) -> dict[str, Any]:
    """Each solver setting's FSR counts against the nominal ones, and its mj_step time."""
    d = paper_design()
    cases = [("spool", [0, 1, 2, 3, 4]), ("spool", [0]), ("ball", [0]), ("dowel", [0])]
    reference: dict[int, np.ndarray] = {}
    out: dict[str, Any] = {}
    for name, options in SOLVER_SETTINGS.items():
        counts, step_s = [], 0.0
        for obj, fingers in cases:
            hand = MujocoHand(obj, seed=0, noise_std_n=0.0)
            for key, value in options.items():
                setattr(hand.model.opt, key, value)
            spec = hand_module.OBJECTS[obj]
            r = np.array(
                [
                    loop.force_reference(spec.reference_n(hand_module.FINGERS[f]), 90, TS)
                    for f in fingers
                ]
            )
            for s in range(repeats):
                with step_clock() as acc:
                    log = loop.run_trial(hand, fingers, [d.C] * len(fingers), r, None, seed=s)
                step_s += acc[0]
                counts.append(fsr.force_to_counts(log.force_n))
        for i, c in enumerate(counts):
            reference.setdefault(i, c)
        worst = max(int(np.max(np.abs(c - reference[i]))) for i, c in enumerate(counts))
        out[name] = {"mj_step_s": step_s, "max_count_difference": worst}
    nominal = next(iter(out.values()))["mj_step_s"]
    for v in out.values():
        v["time_vs_nominal"] = v["mj_step_s"] / nominal
    return out


def measure(quick: bool = False, repeats: int = 3) -> dict[str, Any]:
    """Every measurement of this file: one object and one round when ``quick``."""
    config = CampaignConfig(objects=["spool"], runs=4) if quick else CampaignConfig()
    t0 = time.perf_counter()
    result = {
        "campaign": "spool only, 4 runs" if quick else "default (3 objects x 10 runs x 7)",
        "cores": os.cpu_count(),
        "load_at_start": load(),
        "scaling": scaling(config, 1 if quick else repeats),
        "physics": physics(config),
        "solver": solver(1 if quick else 2),
    }
    result["load_at_end"] = load()
    result["section_wall_s"] = time.perf_counter() - t0
    return result


def tables(res: dict[str, Any]) -> str:
    """The tables of :func:`measure`'s results, in markdown."""
    sc, ph = res["scaling"], res["physics"]
    lines = [
        f"Campaign: {res['campaign']}; {res['cores']} cores; load average at start "
        f"{res['load_at_start']}, at end {res['load_at_end']}.",
        "",
        "| mode | wall (s), each round | median (s) | speed-up (median / best) | store equals "
        "serial | load before each |",
        "|---|---|---|---|---|---|",
    ]
    label = {
        "workers_1": "1 worker (this process)",
        "workers_2": "2 worker processes",
        "cluster_2": "Dask LocalCluster, 2 workers",
    }
    for name, m in sc["modes"].items():
        lines.append(
            f"| {label[name]} | {', '.join(f'{w:.1f}' for w in m['wall_s'])} | "
            f"{m['median_s']:.1f} | {m['speedup_median']:.2f} / {m['speedup_best']:.2f} | "
            f"{'yes' if m['store_equals_serial'] else 'NO'} | "
            f"{'; '.join(str(x[0]) for x in m['load_before'])} |"
        )
    i = ph["instrumented"]
    rest = i["campaign_wall_s"] - i["mj_step_s"]
    lines += [
        "",
        f"Cluster start-up (not counted above): {sc['cluster_startup_s']:.1f} s.",
        "",
        f"Physics-only ratio: the serial campaign took {ph['campaign_wall_s']:.2f} s, "
        f"{ph['mj_step_s']:.2f} s of it inside mj_step ({ph['mj_step_calls']} calls): "
        f"**{ph['campaign_over_physics']:.3f}x** the physics-only time. Of the rest "
        f"({rest:.2f} s in an instrumented run): the hand's sensor path (contact forces, "
        f"FSR, reading) {i['hand_read_s']:.2f} s, identification and design "
        f"{i['plan_object_s']:.2f} s (its grasps' physics included), the store "
        f"{i['store_save_s']:.2f} s. One control period of the spool in contact: raw "
        f"mj_step(nstep=28) {ph['raw_period_us']:.0f} µs, MujocoHand.step "
        f"{ph['hand_step_period_us']:.0f} µs ({ph['hand_step_over_raw']:.3f}x).",
        "",
        "| solver setting | max ADC count difference vs nominal | mj_step time vs nominal |",
        "|---|---|---|",
    ]
    for name, v in res["solver"].items():
        lines.append(f"| {name} | {v['max_count_difference']} | {v['time_vs_nominal']:.3f} |")
    return "\n".join(lines)


def section(plan: Plan, results: dict[str, Any]) -> dict[str, Any]:
    """Section 5 of ``benchmarks/run.py`` (``results``, the run's other sections, unused)."""
    return measure(plan.name == "quick")


def markdown(results: dict[str, Any]) -> list[str]:
    """Section 5's tables, in markdown lines."""
    return ["", "", "### 5. Scaling", "", tables(results["scaling"])]


def main(argv: list[str] | None = None) -> int:
    """Measure, print the tables, optionally write the JSON."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--quick", action="store_true", help="one object, one round")
    parser.add_argument("--repeats", type=int, default=3, help="rounds of the scaling runs")
    parser.add_argument("--json", type=Path, default=None, help="write every number here")
    args = parser.parse_args(argv)
    res = measure(args.quick, args.repeats)
    if args.json is not None:
        strip = json.loads(json.dumps(res, default=lambda o: None))
        args.json.write_text(json.dumps(strip, indent=1) + "\n", encoding="utf-8")
    print(tables(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
