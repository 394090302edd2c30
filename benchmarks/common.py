"""What every benchmark section shares: the counts of a run, the paper's design, campaigns.

:class:`Plan` holds the counts of one run (:data:`FULL` or :data:`QUICK`); the paper's
plant and default design; the force reference of a campaign; a campaign run into a store
in a temporary folder; the process's peak memory; saving a figure; a number in a table.
"""

from __future__ import annotations

import contextlib
import math
import resource
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import control
import matplotlib.pyplot as plt
import numpy as np
import numpy.typing as npt
from matplotlib.figure import Figure

from graspilc import campaign, loop, lti, youla
from graspilc.config import CampaignConfig
from graspilc.hands.base import SAMPLE_PERIOD_S
from graspilc.store import Store

__all__ = [
    "FULL",
    "LAWS",
    "NO_GUARD",
    "OBJECTS",
    "PAPER_DEN",
    "PAPER_NUM",
    "QUICK",
    "TS",
    "Array",
    "Plan",
    "campaign_reference",
    "fmt",
    "maxrss_mib",
    "paper_design",
    "paper_plant",
    "save_figure",
    "temporary_campaign",
]

Array = npt.NDArray[np.float64]
TS = SAMPLE_PERIOD_S
PAPER_NUM, PAPER_DEN = campaign.PAPER_PLANT
LAWS = ("paper", "p-type", "norm-optimal", "none")
OBJECTS = ("spool", "ball", "dowel")
NO_GUARD = 1e9
"""``divergence_growth`` that never trips: the laws are compared on every iteration."""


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
    floor_replays: int = 160
    spread_seeds: tuple[int, ...] = tuple(range(8))
    """Campaign seeds of the seed spread (section 2): the default campaign on each."""
    spread_runs: int = 10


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
    spread_seeds=(0, 1),
    spread_runs=1,
)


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


def maxrss_mib() -> float:
    """Peak resident set size of this process so far (MiB; Linux reports KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


@contextlib.contextmanager
def temporary_campaign(
    config: CampaignConfig, **start: Any
) -> Iterator[tuple[Store, int, float]]:
    """A campaign run into a store in a temporary folder (deleted on exit).

    Yields the open store, the campaign's id and the wall time (s) of
    :func:`graspilc.campaign.start`, called with ``config`` and the keywords ``start``.
    """
    with tempfile.TemporaryDirectory() as tmp, Store(Path(tmp) / "bench.sqlite") as store:
        t0 = time.perf_counter()
        cid = campaign.start(config, store, **start)
        yield store, cid, time.perf_counter() - t0


def save_figure(fig: Figure, path: Path) -> None:
    """Write a section's figure (PNG, 110 dpi) and free it."""
    fig.savefig(path, dpi=110)
    plt.close(fig)


def fmt(x: float | None, digits: int = 3) -> str:
    """A number for a table."""
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "–"
    return f"{x:.{digits}g}"
