"""Tolerance studies: does learning still converge on another build of the hand?

A study specification (TOML) names a campaign and what to vary:

- ``[hand]``: parameters of the simulated hand
  (:class:`~graspilc.hands.parameters.HandParameters`), each a range ``[low, high]``
  drawn by Latin hypercube sampling (``samples`` draws, seeded), or one fixed value;
- ``[learning]``: a grid of learning settings, each a list of values of a campaign field
  (``gain = [0.5, 1.0]``), every combination tried.

Each sample is one campaign on a MuJoCo hand built with its values, stored and tagged
with the study (:meth:`graspilc.store.Store.add_study_sample`). Every sample uses the
campaign's seed, so all of them see the same sensor noise and the differences between
samples come from the parameters alone (common random numbers).

What a sample achieved, per object (the first learning finger, as ``graspilc run``):
the *converged error* is :func:`graspilc.campaign.converged_error` (the mean error norm
over the last four iterations, never iteration 0 when there is a later one), the
*reduction* is ``1 - converged / iteration 0``.
Over the samples, the study reports their spread (min, median, max, mean, standard
deviation) and, for every varied parameter, Spearman's rank correlation with each
outcome and the standardized regression coefficient (SRC, least squares on
standardized values, with the fit's R²) where there are enough samples; the parameter
that "moves an outcome most" is the one with the largest |Spearman ρ|.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from graspilc import campaign
from graspilc.config import CampaignConfig, make_config
from graspilc.errors import ConfigError
from graspilc.hands.parameters import PARAMETER_NAMES, HandParameters
from graspilc.parallel import Pool
from graspilc.progress import Job, Progress
from graspilc.readfile import read_toml
from graspilc.store import Store

__all__ = [
    "SPEC_KEYS",
    "OUTCOMES",
    "MAX_SAMPLES",
    "StudySpec",
    "latin_hypercube",
    "load_spec",
    "prepare",
    "run_study",
    "outcomes",
    "sensitivity",
    "study_result",
]

SPEC_KEYS = ("name", "seed", "samples", "campaign", "hand", "learning")
"""Top-level keys of a study specification."""
OUTCOMES = ("converged_error_n", "reduction")
"""What each sample's campaign achieved on each object."""
MAX_SAMPLES = 10_000
"""Most campaigns one study may ask for."""


class StudySpec:
    """A validated study specification.

    Attributes
    ----------
    name : str
        The study's name (default: the file's stem).
    seed : int
        Seed of the Latin hypercube draws.
    samples : int or None
        Draws of the hand ranges when ``--samples`` is not given.
    campaign : dict
        Fields of the campaign every sample runs (as in ``graspilc run --config``).
    fixed : dict
        Hand parameters given one value.
    ranges : dict
        Hand parameters given ``[low, high]``.
    grid : dict
        Campaign fields given a list of values to try.
    source : str
        Where it came from, for messages.
    """

    def __init__(self, data: dict[str, Any], source: str) -> None:
        self.source = source
        unknown = sorted(set(data) - set(SPEC_KEYS))
        if unknown:
            raise ConfigError(
                f"{source}: unknown key(s) {unknown}; expected only {list(SPEC_KEYS)} "
                "(see examples/tolerance.toml)"
            )
        self.name = _typed(data, "name", str, Path(source).stem, source)
        self.seed = _typed(data, "seed", int, 0, source)
        self.samples = _typed(data, "samples", int, None, source)
        self.campaign = _typed(data, "campaign", dict, {}, source)
        hand = _typed(data, "hand", dict, {}, source)
        grid = _typed(data, "learning", dict, {}, source)
        if self.seed < 0:
            raise ConfigError(f"{source}: seed: expected an integer >= 0, found {self.seed}")
        if "hand" in self.campaign:
            raise ConfigError(
                f"{source}: [campaign] has a 'hand' table; put the hand parameters in "
                "[hand], where each is a value or a [low, high] range"
            )
        self.fixed: dict[str, float] = {}
        self.ranges: dict[str, tuple[float, float]] = {}
        for key, value in hand.items():
            self._hand_parameter(key, value)
        self.grid: dict[str, list[Any]] = {}
        for key, values in grid.items():
            if key not in CampaignConfig.model_fields or key in ("hand", "backend", "seed"):
                raise ConfigError(
                    f"{source}: [learning] {key}: expected a campaign field to try several "
                    "values of (gain, cutoff_hz, law, ptype_gain, step_weight, ...), found "
                    f"{key!r}; hand parameters go in [hand]"
                )
            if not isinstance(values, list) or not values:
                raise ConfigError(
                    f"{source}: [learning] {key}: expected a non-empty list of values to "
                    f"try, found {values!r}; write {key} = [a, b, ...]"
                )
            self.grid[key] = values
        if not self.ranges and not self.grid:
            raise ConfigError(
                f"{source}: nothing to vary: expected [hand] parameters with a "
                "[low, high] range or a [learning] grid, found neither "
                "(see examples/tolerance.toml)"
            )
        self.base = make_config(
            self.campaign | ({"hand": self.fixed} if self.fixed else {}),
            f"{source} [campaign]",
        )
        if self.base.backend != "mujoco":
            raise ConfigError(
                f"{source}: [campaign] backend: a study builds simulated hands, expected "
                f"'mujoco', found {self.base.backend!r}"
            )

    def _hand_parameter(self, key: str, value: Any) -> None:
        where = f"{self.source}: [hand] {key}"
        if key not in PARAMETER_NAMES:
            raise ConfigError(
                f"{where}: unknown hand parameter; expected one of {list(PARAMETER_NAMES)}"
            )
        if isinstance(value, list):
            if len(value) != 2 or not all(_is_number(v) for v in value):
                raise ConfigError(
                    f"{where}: expected a range [low, high] of two numbers, found {value!r}"
                )
            low, high = (float(v) for v in value)
            if not low < high:
                raise ConfigError(
                    f"{where}: expected low < high, found [{low}, {high}]; give one number "
                    "to fix the parameter instead"
                )
            for v in (low, high):
                _hand_value(key, v, where)
            self.ranges[key] = (low, high)
        elif _is_number(value):
            _hand_value(key, float(value), where)
            self.fixed[key] = float(value)
        else:
            raise ConfigError(f"{where}: expected a number or a range [low, high], found {value!r}")

    def points(self, samples: int | None = None) -> list[dict[str, Any]]:
        """The parameters of every sample, in order: hand draws, each under every grid point.

        Raises
        ------
        ConfigError
            ``samples`` below 1, missing for hand ranges, or given to a grid-only study.
        """
        k = samples if samples is not None else self.samples
        if not self.ranges:
            size = math.prod(len(v) for v in self.grid.values())
            if samples is not None and samples != size:
                raise ConfigError(
                    f"--samples: {self.source} varies only a [learning] grid of {size} "
                    f"point(s), found --samples {samples}; leave it out, or add [hand] ranges"
                )
            draws: list[dict[str, float]] = [{}]
        else:
            if k is None:
                raise ConfigError(
                    f"{self.source}: expected a number of samples for the [hand] ranges, "
                    "found none; give samples = K in the file or --samples K"
                )
            if not 1 <= k <= MAX_SAMPLES:
                raise ConfigError(
                    f"samples: expected 1 to {MAX_SAMPLES} draws, found {k}; give a smaller K"
                )
            draws = latin_hypercube(self.ranges, k, self.seed)
        size = len(draws) * math.prod(len(v) for v in self.grid.values())
        if size > MAX_SAMPLES:  # counted before a single sample is built
            raise ConfigError(
                f"{self.source}: expected at most {MAX_SAMPLES} samples (hand draws x "
                f"[learning] grid points), found {size}; fewer draws or grid values"
            )
        grid = [dict(zip(self.grid, combo, strict=True)) for combo in _product(self.grid)]
        return [d | g for d in draws for g in grid]

    def config(self, point: dict[str, Any]) -> CampaignConfig:
        """The campaign of one sample (validated)."""
        hand = self.fixed | {k: v for k, v in point.items() if k in PARAMETER_NAMES}
        learning = {k: v for k, v in point.items() if k not in PARAMETER_NAMES}
        values = self.campaign | learning | ({"hand": hand} if hand else {})
        return make_config(values, f"{self.source}, sample {point}")

    def as_dict(self) -> dict[str, Any]:
        """The specification as stored with the study."""
        return {
            "name": self.name,
            "seed": self.seed,
            "samples": self.samples,
            "campaign": self.campaign,
            "hand": self.fixed | {k: list(v) for k, v in self.ranges.items()},
            "learning": self.grid,
        }


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _hand_value(key: str, value: float, where: str) -> None:
    try:
        HandParameters(**{key: value})
    except ValueError as exc:
        reason = exc.errors()[0]["msg"] if hasattr(exc, "errors") else str(exc)
        raise ConfigError(f"{where}: {reason} (found {value}); change the value") from None


def _typed(data: dict[str, Any], key: str, kind: type, default: Any, source: str) -> Any:
    value = data.get(key, default)
    if value is not default and (not isinstance(value, kind) or isinstance(value, bool)):
        raise ConfigError(
            f"{source}: {key}: expected {'a table' if kind is dict else kind.__name__}, "
            f"found {value!r}"
        )
    return value


def _product(grid: dict[str, list[Any]]) -> list[tuple[Any, ...]]:
    return list(itertools.product(*grid.values())) if grid else [()]


def latin_hypercube(
    ranges: dict[str, tuple[float, float]], n: int, seed: int
) -> list[dict[str, float]]:
    """``n`` points in the box ``ranges``, one per stratum of each parameter (seeded)."""
    unit = stats.qmc.LatinHypercube(d=len(ranges), seed=np.random.default_rng(seed)).random(n)
    return [
        {k: float(lo + u[i] * (hi - lo)) for i, (k, (lo, hi)) in enumerate(ranges.items())}
        for u in unit
    ]


def load_spec(path: str | Path) -> StudySpec:
    """Read and validate a study specification (TOML).

    Raises
    ------
    ConfigError
        The file is missing, not TOML, or a key, range or campaign field is wrong.
    """
    p = Path(path)
    data = read_toml(p, "the study specification", error=ConfigError)  # regular, bounded
    return StudySpec(data, str(p))


def prepare(
    spec: StudySpec, samples: int | None = None
) -> list[tuple[dict[str, Any], CampaignConfig]]:
    """Every sample's parameters and campaign, each checked as ``graspilc run`` would.

    Nothing is stored or grasped: a study refused here leaves the store unchanged.
    """
    prepared = [(p, spec.config(p)) for p in spec.points(samples)]
    for _, cfg in prepared:
        campaign.check(cfg)
    return prepared


def run_study(
    spec: StudySpec,
    store: Store,
    samples: int | None = None,
    progress: Progress | None = None,
    pool: Pool | None = None,
) -> int:
    """Create and run a study: one stored campaign per sample; returns the study's id.

    A sample whose campaign fails (a hand that cannot be identified or designed for) is
    recorded with its reason and the study goes on: it is a result, not an accident.
    """
    prepared = prepare(spec, samples)
    sid = store.create_study(spec.name, spec.as_dict() | {"drawn": len(prepared)})
    jobs = []
    for i, (point, cfg) in enumerate(prepared):
        cid = store.create_campaign(cfg.model_dump(), seed=cfg.seed, status="interrupted")
        store.add_study_sample(sid, i, cid, point)
        jobs.append(Job(cid, cfg, f"sample {i + 1}/{len(prepared)}: "))
    failed = campaign.execute_jobs(store, jobs, progress, pool=pool, keep_going=True)
    for i, job in enumerate(jobs):
        if job.cid in failed:
            store.note_study_sample(sid, i, failed[job.cid])
    return sid


def outcomes(iterations: Sequence[dict[str, Any]]) -> dict[str, float | None]:
    """Converged error (N) and reduction of one object's ``run --json`` iterations."""
    means = [it["error_norm_mean"] for it in iterations]
    if not means or not all(math.isfinite(m) for m in means):
        return dict.fromkeys(OUTCOMES)
    found = campaign.converged_error({it["index"]: it["error_norm_mean"] for it in iterations})
    assert found is not None
    converged = found[0]
    return {
        "converged_error_n": converged,
        "reduction": 1.0 - converged / means[0] if means[0] > 0 else None,
    }


def sensitivity(x: dict[str, list[float]], y: list[float]) -> dict[str, dict[str, float | None]]:
    """Spearman ρ (and its p-value) of ``y`` with each parameter, and the SRCs with R².

    SRCs need more samples than parameters plus one; with fewer they are None.
    """
    out: dict[str, dict[str, float | None]] = {}
    yv = np.asarray(y, dtype=float)
    for name, values in x.items():
        xv = np.asarray(values, dtype=float)
        if len(yv) >= 3 and np.ptp(xv) > 0 and np.ptp(yv) > 0:
            res = stats.spearmanr(xv, yv)
            out[name] = {"spearman": float(res.statistic), "p_value": float(res.pvalue)}
        else:
            out[name] = {"spearman": None, "p_value": None}
        out[name] |= {"src": None, "r2": None}
    names = [n for n in x if np.ptp(np.asarray(x[n], dtype=float)) > 0]
    if names and len(yv) > len(names) + 1 and np.ptp(yv) > 0:
        X = np.column_stack([np.asarray(x[n], dtype=float) for n in names])
        Xs = (X - X.mean(axis=0)) / X.std(axis=0)
        ys = (yv - yv.mean()) / yv.std()
        coef, *_ = np.linalg.lstsq(Xs, ys, rcond=None)
        r2 = 1.0 - float(np.sum((ys - Xs @ coef) ** 2) / np.sum(ys**2))
        for n, c in zip(names, coef, strict=True):
            out[n] |= {"src": float(c), "r2": r2}
    return out


def study_result(store: Store, study_id: int) -> dict[str, Any]:
    """Every sample (parameters, ``run --json`` objects, outcomes), spread and sensitivity.

    ``failed`` lists the samples whose campaign did not finish or whose last grasps all
    failed on some object (no outcome): on that hand, learning did not work.
    """
    info = store.study(study_id)
    samples = []
    for s in info.samples:
        summ = campaign.summary(store, s.campaign_id)
        samples.append(
            {
                "sample": s.sample,
                "campaign": s.campaign_id,
                "status": summ["status"],
                "note": s.note,
                "parameters": s.parameters,
                "objects": summ["objects"],
                "outcomes": {o: outcomes(v["iterations"]) for o, v in summ["objects"].items()},
            }
        )
    numeric = [
        k
        for k in dict.fromkeys(k for s in samples for k in s["parameters"])
        if all(_is_number(s["parameters"].get(k)) for s in samples)
        and len({s["parameters"][k] for s in samples}) > 1
    ]
    objects = list(dict.fromkeys(o for s in samples for o in s["outcomes"]))
    spread: dict[str, Any] = {}
    moves: dict[str, Any] = {}
    for obj in objects:
        spread[obj], moves[obj] = {}, {}
        for what in OUTCOMES:
            have = [s for s in samples if s["outcomes"].get(obj, {}).get(what) is not None]
            y = [s["outcomes"][obj][what] for s in have]
            spread[obj][what] = _spread(y)
            sens = sensitivity({k: [s["parameters"][k] for s in have] for k in numeric}, y)
            ranking = sorted(
                (k for k in sens if sens[k]["spearman"] is not None),
                key=lambda k: -abs(sens[k]["spearman"] or 0.0),
            )
            moves[obj][what] = {
                "parameters": sens,
                "ranking": ranking,
                "moves_most": ranking[0] if ranking else None,
            }
    return {
        "study": info.id,
        "name": info.name,
        "created": info.created,
        "spec": info.spec,
        "varied": numeric,
        "samples": samples,
        "failed": [
            s["sample"]
            for s in samples
            if s["status"] != "finished"
            or any(v is None for o in s["outcomes"].values() for v in o.values())
        ],
        "spread": spread,
        "sensitivity": moves,
    }


def _spread(values: Sequence[float]) -> dict[str, float | int | None]:
    v = np.asarray(values, dtype=float)
    if not v.size:
        return {"samples": 0, "min": None, "median": None, "max": None, "mean": None, "std": None}
    return {
        "samples": int(v.size),
        "min": float(v.min()),
        "median": float(np.median(v)),
        "max": float(v.max()),
        "mean": float(v.mean()),
        "std": float(v.std()),
    }
