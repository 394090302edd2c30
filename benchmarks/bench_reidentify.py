"""Re-identification from the learning grasps: a wrong model found and learned past.

Run ``.venv/bin/python benchmarks/bench_reidentify.py [--runs 3] [--json FILE]`` (about
15 seconds on one core; the model-based hand). A measurement, not a test: nothing here
asserts on a number.

The spool on the model-based hand (the paper's plant), planned from its identified model
with the gain times 0.6, 1 and 1.6 (an identification that is wrong by that much), each
learning with the model kept (``reidentify = false``) and re-identified from its grasps.
Per case, min / median / max over the runs of: the converged error (mean of the grasps'
error norms over iterations 3-6, N), the fused model's ``|P|`` at T's bandwidth over the
planned model's after the last grasp (the truth is 1 / factor), and the iteration after
which the learning filter was first redesigned. Also: the time one grasp's fit and fusion
takes (``reidentify.grasp_fit`` and ``ModelTrack.observe``, median over the grasps).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from graspilc import campaign, reidentify, scheduler
from graspilc.config import make_config

FACTORS = (0.6, 1.0, 1.6)
FIELDS = {"backend": "lti", "objects": ["spool"], "iterations": 6}


def spread(values: list[float]) -> list[float]:
    """min, median, max."""
    return [min(values), statistics.median(values), max(values)]


def identified_model() -> Any:
    """The spool's identified model on the model-based hand (seed 0)."""
    config = make_config(FIELDS | {"runs": 1})
    nothing = ({"thumb": None}, {"thumb": False}, {"thumb": ""})
    planned = scheduler.plan_task(config, "spool", nothing, campaign.make_hand)
    (model,) = [a[1]["thumb"] for name, a in planned.events.events if name == "save_models"]
    return model


def case(model: Any, factor: float, reid: bool, runs: int) -> dict[str, Any]:
    """Learning runs planned from ``model`` with its gain times ``factor``."""
    theta = model.theta.copy()
    theta[2:] *= factor
    wrong = dataclasses.replace(model, theta=theta, num=model.num * factor)
    config = make_config(FIELDS | {"runs": runs, "reidentify": reid})
    stored = ({"thumb": wrong}, {"thumb": False}, {"thumb": ""})
    plan = scheduler.plan_task(config, "spool", stored, campaign.make_hand).plan
    assert plan is not None
    converged, ratios, first = [], [], []
    for run in range(runs):
        done = scheduler.run_task(config, plan, run, [None], campaign.make_hand)
        grasps = [a for name, a in done.events.events if name == "grasp"]
        norms = [float(np.linalg.norm(r[0].error)) for r, _ in grasps]
        converged.append(float(np.mean(norms[3:7])))
        track = grasps[-1][1][0].get("model")
        if track:
            ratios.append(track["path"][-1][1])
            redesigned = [j for j, _, r in track["path"] if r]
            if redesigned:
                first.append(redesigned[0])
    return {
        "converged_n": spread(converged),
        "fused_over_planned": spread(ratios) if ratios else None,
        "first_redesign_after": spread(first) if first else None,
        "runs_redesigned": len(first),
    }


def fit_cost(model: Any) -> float:
    """Median time of one grasp's fit and fusion (s), on a campaign's learning grasps."""
    config = make_config(FIELDS | {"runs": 1})
    stored = ({"thumb": model}, {"thumb": False}, {"thumb": ""})
    plan = scheduler.plan_task(config, "spool", stored, campaign.make_hand).plan
    assert plan is not None
    done = scheduler.run_task(config, plan, 0, [None], campaign.make_hand)
    logs = [r[0] for name, (r, _) in done.events.events if name == "grasp"]
    track = plan.plans[0].track
    assert track is not None
    times = []
    for j, it in enumerate(logs):
        t = time.perf_counter()
        fit = reidentify.grasp_fit(track, it.servo, it.force, 0.95)
        track.observe(None if isinstance(fit, str) else fit, it.servo, it.force, j)
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    model = identified_model()
    out: dict[str, Any] = {"runs": args.runs, "cases": {}}
    for factor in FACTORS:
        for reid in (False, True):
            name = f"gain x{factor:g}, " + ("re-identified" if reid else "model kept")
            out["cases"][name] = case(model, factor, reid, args.runs)
            print(name, json.dumps(out["cases"][name]), flush=True)
    out["grasp_fit_s"] = fit_cost(model)
    print("one grasp's fit and fusion (median):", f"{1000 * out['grasp_fit_s']:.1f} ms")
    if args.json:
        args.json.write_text(json.dumps(out, indent=1) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
