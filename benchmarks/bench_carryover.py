"""Carry-over: the first grasp's error with and without a warm start, to a new force or object.

Run ``.venv/bin/python benchmarks/bench_carryover.py [--backend mujoco] [--runs 10]
[--workers 2] [--json FILE]`` (about 5 minutes on 2 cores with MuJoCo). A measurement, not
a test: nothing here asserts on a number.

1. New force: the spool learned at 10 N (the source), then campaigns at 6 and 13 N cold
   and warm-started from the source in three ways: the feedforward copied as it is, scaled
   by the force (``(F' - 0.2) / (F - 0.2)``, everything assumed to scale: graspilc's
   default, :func:`graspilc.carryover.scaled`), and carried through the identified loop
   (``warm_carry = "through-model"``, :func:`graspilc.carryover.through_model`).
2. Same force from the library: the spool at 10 N warm-started from the source.
3. New object: each object warm-started from each other object's campaign alone, against
   the object's own cold campaign (the sources).

Iteration 0 is every run's first grasp; "converged" is the summary's (mean of the last
four iterations); the floor is :func:`graspilc.floor.campaign_floor` of the source.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from graspilc import campaign, library
from graspilc.config import CampaignConfig, WarmEntry, WarmStart
from graspilc.floor import campaign_floor
from graspilc.hands.parameters import HandParameters
from graspilc.objects import force_reference
from graspilc.parallel import open_pool
from graspilc.store import Store

OBJECTS = ("spool", "ball", "dowel")
FORCES_N = (6.0, 13.0)


def result(store: Store, cid: int, obj: str) -> dict[str, Any]:
    """Iteration 0 (mean, min, max over runs) and the converged error of a campaign."""
    s = campaign.summary(store, cid)["objects"][obj]
    thumb = s["fingers"]["thumb"]
    first = thumb["iterations"][0]
    return {
        "campaign": cid,
        "first_n": first["error_norm_mean"],
        "first_min_n": first["error_norm_min"],
        "first_max_n": first["error_norm_max"],
        "converged_n": thumb["converged_n"],
        "warm_start": thumb.get("warm_start"),
    }


def variant(entry: WarmEntry, config: CampaignConfig, obj: str) -> WarmEntry:
    """The entry as it is, its reference made the campaign's: a copy, carried by nothing."""
    from graspilc.hands.base import SAMPLE_PERIOD_S
    from graspilc.planning import reference_n

    target = reference_n(config, obj, "thumb")
    r = force_reference(target, config.samples, SAMPLE_PERIOD_S, config.rise_s,
                        config.contact_threshold_n)  # fmt: skip
    return entry.model_copy(update={"reference": [float(x) for x in r]})


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--backend", default="mujoco", choices=["mujoco", "lti"])
    parser.add_argument("--runs", type=int, default=10)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--hand", default=None, help="the MuJoCo hand's parameters, JSON: '{\"servo_lag_s\": 0.09}'"
    )
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    base = {"backend": args.backend, "runs": args.runs, "fingers": ["thumb"], "seed": args.seed}
    if args.hand:
        base["hand"] = HandParameters(**json.loads(args.hand))
    out: dict[str, Any] = {
        "backend": args.backend,
        "runs": args.runs,
        "seed": args.seed,
        "hand": args.hand,
        "started": time.time(),
    }
    with (
        tempfile.TemporaryDirectory() as tmp,
        Store(Path(tmp) / "c.sqlite") as store,
        open_pool(args.workers) as pool,
    ):

        def go(obj: str, **extra: Any) -> dict[str, Any]:
            cfg = CampaignConfig(**(base | {"objects": [obj]} | extra))
            cid = campaign.start(cfg, store, pool=pool)
            print(f"  campaign {cid}: {obj} {sorted(extra)}", file=sys.stderr)
            return result(store, cid, obj) | {"config": cfg}

        sources = {obj: go(obj) for obj in OBJECTS}
        spool = sources["spool"]
        floor = campaign_floor(store, spool["campaign"], "spool", 10)["fingers"]["thumb"]
        out["floor_spool_n"] = floor["floor_n"]
        ws = library.warm_start(store, spool["config"], spool["campaign"])
        (entry,) = [e for e in ws.entries if e.object == "spool"]
        forces: dict[str, Any] = {}
        for force in FORCES_N:
            row = {"cold": go("spool", reference_n=force)}
            cfg = row["cold"]["config"]
            e = variant(entry, cfg, "spool")
            row["copied"] = go("spool", reference_n=force, warm_start=WarmStart(entries=[e]))
            whole = WarmStart(entries=[entry])
            row["scaled"] = go("spool", reference_n=force, warm_start=whole)
            row["carried"] = go(
                "spool", reference_n=force, warm_start=whole, warm_carry="through-model"
            )
            forces[f"{force:g}"] = row
        out["forces"] = forces
        out["same_force"] = go("spool", warm_start=WarmStart(entries=[entry]))
        pairs: dict[str, Any] = {}
        for src in OBJECTS:
            src_ws = library.warm_start(store, sources[src]["config"], sources[src]["campaign"])
            for dst in OBJECTS:
                if dst != src:
                    pairs[f"{src}->{dst}"] = go(dst, warm_start=src_ws) | {"cold": sources[dst]}
        out["objects"] = pairs
    out["seconds"] = time.time() - out.pop("started")
    text = json.dumps(out, indent=1, default=lambda o: None)
    if args.json:
        args.json.write_text(text)
    print(markdown(json.loads(text)))


def markdown(out: dict[str, Any]) -> str:
    lines = [
        f"backend {out['backend']}, seed {out['seed']}, hand {out['hand'] or 'nominal'}, "
        f"{out['runs']} runs per campaign, {out['seconds']:.0f} s",
        "",
        "| spool at | start | iteration 0, mean (min-max) | vs cold | converged | vs cold |",
        "|---|---|---|---|---|---|",
    ]
    for force, row in out["forces"].items():
        cold = row["cold"]
        for how in ("cold", "copied", "scaled", "carried"):  # carried: through the model
            r = row[how]
            lines.append(
                f"| {force} N | {how} | {r['first_n']:.2f} ({r['first_min_n']:.2f}-"
                f"{r['first_max_n']:.2f}) | {r['first_n'] / cold['first_n']:.2f} | "
                f"{r['converged_n']:.2f} | {r['converged_n'] / cold['converged_n']:.2f} |"
            )
    same = out["same_force"]
    lines += [
        "",
        f"Spool at 10 N from the library: iteration 0 {same['first_n']:.2f} N "
        f"({same['first_min_n']:.2f}-{same['first_max_n']:.2f}), "
        f"{same['first_n'] / out['floor_spool_n']:.2f}x the floor {out['floor_spool_n']:.2f} N; "
        f"converged {same['converged_n']:.2f} N.",
        "",
        "| from -> to | used | plant distance | iteration 0 warm / cold (N) | ratio | "
        "converged warm / cold (N) | ratio |",
        "|---|---|---|---|---|---|---|",
    ]
    for pair, r in out["objects"].items():
        cold, w = r["cold"], r["warm_start"] or {}
        lines.append(
            f"| {pair} | {w.get('used')} | {w.get('plant_distance', float('nan')):.2f} | "
            f"{r['first_n']:.2f} / {cold['first_n']:.2f} | {r['first_n'] / cold['first_n']:.2f} "
            f"| {r['converged_n']:.2f} / {cold['converged_n']:.2f} | "
            f"{r['converged_n'] / cold['converged_n']:.2f} |"
        )
    return "\n".join(lines)


if __name__ == "__main__":
    main()
