"""The learning design of one finger: ``tuning.design_learning``, idle and beside busy loops.

Run ``.venv/bin/python benchmarks/bench_design.py [--calls 7] [--json FILE]`` (about 10
seconds). A measurement, not a test: nothing here asserts on a number.

The design a campaign makes for each finger (42 candidates: 2 learning filters x 7 cutoffs
x 3 gain schedules, 90 samples, 6 iterations) on the paper's plant with the defaults of
``graspilc design`` (gain error +-30 %: 3 loops), with one BLAS thread as campaigns have it.
Every call starts cold: the prediction's kept matrices and states are forgotten first, so a
call costs what a campaign's first design of a plant costs. Each case is timed ``--calls``
times, idle and then with two busy processes on the machine (one per core of the 2-core
machines this project is measured on); the choice must be the same in both.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import statistics
import time
from pathlib import Path
from typing import Any

from threadpoolctl import threadpool_limits

from common import campaign_reference, paper_design
from graspilc import convergence, tuning


def _spin() -> None:
    while True:
        pass


def one_design() -> tuple[float, str]:
    """Seconds of one cold design, and what it chose."""
    d = paper_design()
    r = campaign_reference(10.0)
    convergence._LIFTED.clear()
    convergence._STATES.clear()
    t0 = time.perf_counter()
    ld = tuning.design_learning(
        d.P, d.C, d.L, r, noise_std_n=0.05, uncertainty=tuning.stated_uncertainty(0.3)
    )
    return time.perf_counter() - t0, ld.choice.describe()


def timed(calls: int) -> dict[str, Any]:
    """min / median / max seconds over ``calls`` cold designs."""
    runs = [one_design() for _ in range(calls)]
    seconds = [s for s, _ in runs]
    return {
        "seconds": [min(seconds), statistics.median(seconds), max(seconds)],
        "choice": sorted({c for _, c in runs}),
    }


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=7)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--idle-only", action="store_true", help="skip the busy loops")
    args = ap.parse_args(argv)
    with threadpool_limits(1):
        one_design()  # imports and first-call set-up outside the timing
        out: dict[str, Any] = {"idle": timed(args.calls)}
        if args.idle_only:
            print(f"idle: {out['idle']['seconds'][1]:.3f} s median")
            return out
        busy = [multiprocessing.Process(target=_spin, daemon=True) for _ in range(2)]
        for p in busy:
            p.start()
        try:
            out["two_busy_loops"] = timed(args.calls)
        finally:
            for p in busy:
                p.terminate()
    out["busy_over_idle"] = out["two_busy_loops"]["seconds"][1] / out["idle"]["seconds"][1]
    for case in ("idle", "two_busy_loops"):
        lo, med, hi = out[case]["seconds"]
        print(f"{case}: {med:.3f} s median ({lo:.3f}-{hi:.3f}), chose {out[case]['choice']}")
    print(f"with two busy loops / idle: {out['busy_over_idle']:.2f}")
    if args.json is not None:
        args.json.write_text(json.dumps(out, indent=1) + "\n")
    return out


if __name__ == "__main__":
    main()
