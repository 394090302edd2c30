"""Error against effort: the learned feedforward's and the servo command's roughness.

Run ``.venv/bin/python benchmarks/bench_effort.py [--seeds 0 1 2] [--runs 5] [--workers 2]
[--json FILE]`` (about 5 minutes on 2 cores with MuJoCo). A measurement, not a test:
nothing here asserts on a number.

The default campaign's objects (thumb only) with the learning design's settings that move
along the error-effort frontier: the error alone (``effort_price = 1``), the default
trade-off (1.1), and D's cutoff forced to 4, 3 and 2 Hz. Per object and setting, min /
median / max over the seeds of: the converged error (mean of iterations 3-K, N), the
feedforward's RMS sample-to-sample change over those iterations (N), and the servo
command's over those iterations as a multiple of iteration 0's.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from graspilc import campaign
from graspilc.config import CampaignConfig
from graspilc.parallel import open_pool
from graspilc.store import Store

OBJECTS = ("spool", "ball", "dowel")
SETTINGS: dict[str, dict[str, Any]] = {
    "error alone": {"effort_price": 1.0},
    "default": {},
    "D 4 Hz": {"cutoff_hz": 4.0},
    "D 3 Hz": {"cutoff_hz": 3.0},
    "D 2 Hz": {"cutoff_hz": 2.0},
}
CONVERGED_FROM = 3


def rms_step(x: np.ndarray) -> float:
    """RMS sample-to-sample change of one grasp's signal."""
    return float(np.sqrt(np.mean(np.diff(x) ** 2)))


def measure(store: Store, cid: int, obj: str) -> dict[str, float]:
    """Converged error, feedforward roughness and command roughness ratio, over the runs."""
    runs = store.iterations(cid)[(obj, "thumb")]
    conv, ff, ratio = [], [], []
    for its in runs.values():
        ok = {j: it for j, it in its.items() if it.status == "ok"}
        late = [it for j, it in ok.items() if j >= CONVERGED_FROM]
        if 0 not in ok or not late:
            continue
        conv.append(np.mean([np.linalg.norm(it.error) for it in late]))
        ff.append(np.mean([rms_step(it.feedforward) for it in late]))
        ratio.append(np.mean([rms_step(it.servo) for it in late]) / rms_step(ok[0].servo))
    return {
        "converged_n": float(np.mean(conv)),
        "feedforward_roughness_n": float(np.mean(ff)),
        "command_roughness_ratio": float(np.mean(ratio)),
    }


def spread(values: list[float]) -> str:
    return f"{min(values):.2f} / {statistics.median(values):.2f} / {max(values):.2f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    started = time.time()
    rows: dict[str, dict[str, list[dict[str, float]]]] = {}
    with (
        tempfile.TemporaryDirectory() as tmp,
        Store(Path(tmp) / "e.sqlite") as store,
        open_pool(args.workers) as pool,
    ):
        for seed in args.seeds:
            for name, extra in SETTINGS.items():
                cfg = CampaignConfig(
                    runs=args.runs, fingers=["thumb"], seed=seed, objects=list(OBJECTS), **extra
                )
                cid = campaign.start(cfg, store, pool=pool)
                print(f"  campaign {cid}: seed {seed}, {name}", file=sys.stderr)
                for obj in OBJECTS:
                    rows.setdefault(obj, {}).setdefault(name, []).append(
                        measure(store, cid, obj) | {"seed": seed}
                    )
    out = {"seeds": args.seeds, "runs": args.runs, "seconds": time.time() - started, "rows": rows}
    if args.json:
        args.json.write_text(json.dumps(out, indent=1))
    print(markdown(out))


def markdown(out: dict[str, Any]) -> str:
    lines = [
        f"seeds {out['seeds']}, {out['runs']} runs per campaign, {out['seconds']:.0f} s; "
        "min / median / max over the seeds",
        "",
        "| object | setting | converged (N) | vs error alone | feedforward roughness (N) "
        "| servo command × iteration 0 |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for obj, settings in out["rows"].items():
        alone = [r["converged_n"] for r in settings["error alone"]]
        for name, rs in settings.items():
            conv = [r["converged_n"] for r in rs]
            lines.append(
                f"| {obj} | {name} | {spread(conv)} | "
                f"{spread([c / a for c, a in zip(conv, alone, strict=True)])} | "
                f"{spread([r['feedforward_roughness_n'] for r in rs])} | "
                f"{spread([r['command_roughness_ratio'] for r in rs])} |"
            )
    return "\n".join(lines)


if __name__ == "__main__":
    main()
