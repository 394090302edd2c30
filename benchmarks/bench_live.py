"""What the live grasp view costs a simulated campaign (``graspilc run --live``).

Runs the same campaign with the progress bar alone and with the progress bar and the
live view (:func:`graspilc.live.live_display`), alternating A and B so that the load of
the machine hits both alike, on a console that really renders every frame (a terminal
writing into memory). Prints wall and CPU times (the process's, every thread: the view's
redraws included) and the ratios B / A; on a loaded machine the CPU ratio is the steadier
measure of what the view adds.

Usage: ``.venv/bin/python benchmarks/bench_live.py [--repeats 5] [--backend mujoco]``.
A measurement, not a test.
"""

from __future__ import annotations

import argparse
import io
import statistics
import tempfile
import time
from contextlib import AbstractContextManager
from pathlib import Path

from rich.console import Console
from rich.progress import Progress

from graspilc import campaign
from graspilc.config import make_config
from graspilc.live import live_display
from graspilc.store import Store


def one_campaign(backend: str, live: bool, folder: Path, k: int) -> tuple[float, float, int]:
    """Wall and CPU time (s) of one campaign, and the grasps the view showed."""
    console = Console(file=io.StringIO(), force_terminal=True, width=120)
    progress = Progress(console=console)
    task = progress.add_task("grasps", total=None)
    config = make_config(
        {"backend": backend, "objects": ["spool"], "runs": 3, "iterations": 4, "seed": 0}
    )
    display: AbstractContextManager[object] = live_display(progress, console) if live else progress
    start, cpu = time.perf_counter(), time.process_time()
    with Store(folder / f"{k}-{live}.sqlite") as store, display as view:
        campaign.start(
            config, store, lambda o, r, j, d, t: progress.update(task, completed=d, total=t)
        )
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu
    return wall, cpu, getattr(view, "grasps", 0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--backend", default="mujoco", choices=("mujoco", "lti"))
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        one_campaign(args.backend, False, Path(tmp), -1)  # warm up imports and caches
        runs: dict[bool, list[tuple[float, float, int]]] = {False: [], True: []}
        for k in range(args.repeats):
            for live in (False, True) if k % 2 == 0 else (True, False):
                runs[live].append(one_campaign(args.backend, live, Path(tmp), k))
    print(f"backend {args.backend}, 1 object x 3 runs x 5 grasps, {args.repeats} repeats A/B")
    for i, what in ((0, "wall"), (1, "CPU")):
        a = [r[i] for r in runs[False]]
        b = [r[i] for r in runs[True]]
        ratios = [y / x for x, y in zip(a, b, strict=True)]
        print(
            f"{what}: progress bar only median {statistics.median(a):.3f} s (min {min(a):.3f}), "
            f"with --live median {statistics.median(b):.3f} s (min {min(b):.3f}); ratio "
            f"median {statistics.median(ratios):.3f}, of the minima {min(b) / min(a):.3f}"
        )
    print(f"grasps shown live per campaign: {runs[True][0][2]}")


if __name__ == "__main__":
    main()
