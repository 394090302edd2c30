"""Section 4, the achievable floor where the learning is measured, before and after.

Run 0's last feedforward replayed on the MuJoCo hand (:func:`graspilc.floor.campaign_floor`)
for the default campaign and for the previous board and law; each law of section 2 judged
against the "after" floor, when section 2 was measured in the same run or is recorded in
the results of ``--out``.

Run alone: ``.venv/bin/python benchmarks/bench_floor.py [--quick] [--out DIR]`` (the
options of ``benchmarks/run.py``). A measurement, not a test.
"""

from __future__ import annotations

import math
import sys
import time
from typing import Any

import numpy as np

from common import NO_GUARD, Plan, fmt, temporary_campaign
from graspilc import campaign
from graspilc.config import CampaignConfig
from graspilc.floor import campaign_floor
from graspilc.hands.mujoco import MujocoHand

__all__ = ["markdown", "section"]


def section(plan: Plan, results: dict[str, Any]) -> dict[str, Any]:
    """Section 4: the achievable floor where the learning is measured, before and after.

    "after": the default campaign (servo frames restarted at every tick with the pulse
    dither, D and gain schedule designed from the model); "before": the previous firmware
    (free-running 20 ms frames, no dither) and the previous fixed law (γ = 1, D 2 Hz, the
    identified model kept).
    For each, run 0's last feedforward is replayed ``floor_replays`` times per object
    (:func:`graspilc.floor.campaign_floor`); each law of section 2 is judged against the
    "after" floor when ``results`` has section 2 (``"learning"``).
    """
    t0 = time.perf_counter()

    def old_board(config: CampaignConfig, obj: str) -> MujocoHand:
        return MujocoHand(obj, seed=config.seed, dither_deg=0.0, frame_sync=False)

    cases = {
        "after": (CampaignConfig(runs=plan.floor_runs, divergence_growth=NO_GUARD), None),
        "before": (
            CampaignConfig(runs=plan.floor_runs, divergence_growth=NO_GUARD, cutoff_hz=2.0,
                           decay_from=None, reidentify=False),
            old_board,
        ),
    }
    out: dict[str, Any] = {"replays": plan.floor_replays, "runs": plan.floor_runs,
                           "converged_definition": "mean of the per-iteration means, "
                                                   "iterations 3-6", "cases": {}}
    for name, (config, factory) in cases.items():
        make_hand = factory or campaign.make_hand
        with temporary_campaign(config, hand_factory=make_hand) as (store, cid, _):
            summary = campaign.summary(store, cid)
            objects = {}
            for obj in config.objects:
                fl = campaign_floor(store, cid, obj, plan.floor_replays, 0,
                                    make_hand)["fingers"]["thumb"]
                # an iteration where every run failed has no mean: NaN in the tables
                means = [math.nan if i["error_norm_mean"] is None else i["error_norm_mean"]
                         for i in summary["objects"][obj]["iterations"]]
                objects[obj] = fl | {"mean": means, "first_over_initial": means[1] / means[0]}
        out["cases"][name] = {"objects": objects}
    floors = {o: v["floor_n"] for o, v in out["cases"]["after"]["objects"].items()}
    out["laws_over_floor"] = {
        law: {o: float(np.mean(v["mean"][3:7])) / floors[o]
              for o, v in res["objects"].items() if o in floors}
        for law, res in results.get("learning", {"laws": {}})["laws"].items()
    }
    out["section_wall_s"] = time.perf_counter() - t0
    return out


def markdown(results: dict[str, Any]) -> list[str]:
    """Section 4's tables, in markdown lines."""
    fl = results["floor"]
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
    if not fl["laws_over_floor"]:  # section 2 not measured
        return lines
    objects = fl["cases"]["after"]["objects"]
    lines += ["", "Each law of section 2 (its tuned setting, on the new board) against the "
              "\"after\" floor: converged (iterations 3-6) / floor.", "",
              "| law | " + " | ".join(objects) + " |", "|---|" + "---|" * len(objects)]
    for law, per in fl["laws_over_floor"].items():
        lines.append(f"| {law} | " + " | ".join(fmt(per.get(o, float("nan"))) for o in objects)
                     + " |")
    return lines


if __name__ == "__main__":
    import run

    sys.exit(run.main(["--only", "floor", *sys.argv[1:]]))
