"""The achievable floor of learning on a hand, measured where the learning is measured.

Replay one fixed feedforward in K grasps that differ only in their randomness (seed):
the mean error trajectory ē is what a learner could still remove (it repeats), the
grasp-to-grasp part ``F = sqrt(mean_i |e_i - ē|²)`` is what no learner can (it does
not repeat), and the first d samples of ē (d = the loop's delay from feedforward to
force) cannot be reached by any feedforward at all. The achievable floor of a learning
run is therefore ``sqrt(|ē[:d]|² + F²)``: the error norm left when everything
repeatable and reachable has been learned. A law that learns from each single grasp
with gain 1 settles near ``sqrt(|ē[:d]|² + 2 F²)`` (it re-learns each grasp's
non-repeating part); one whose gain decreases averages it out toward the floor.

K must be large enough to see the rare grasps that carry much of F: on the MuJoCo ball a
contact read a sample late (the first force 0.45-0.52 N above the reference instead of
0-0.23 N) happens in about 2.5 % of grasps and makes that grasp's error norm 1.2-1.33 N
against 0.48-0.71 N. Ten replays miss every such grasp three times in four, forty one time
in three: the ball's floor on seed 0 is 0.498 N from 40 replays and 0.540 N from 160 (4 late
contacts), on seed 4 0.478 N from 10, 0.537 N from 40 and 0.542 N from 160. The default, 40,
is four minutes of a real hand; on a simulated one replay 160.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from graspilc import loop
from graspilc.config import CampaignConfig
from graspilc.errors import DataError
from graspilc.hands.base import FINGERS, Hand
from graspilc.store import Store

__all__ = ["REPLAY_KEY", "Floor", "replay", "campaign_floor"]

Array = npt.NDArray[np.float64]
REPLAY_KEY = 1 << 21
"""Seed key of replayed grasps (no learning or identification grasp uses it)."""


@dataclass(frozen=True)
class Floor:
    """The floor of one finger, from K replays of one feedforward.

    Attributes
    ----------
    errors : ndarray, shape (K, N)
        Error ``r - y`` of every replayed grasp that had no fault (N).
    unreachable_samples : int
        d: samples at the start of the trial no feedforward can change.
    failed : int
        Replayed grasps with a fault (left out).
    """

    errors: Array
    unreachable_samples: int
    failed: int = 0

    @property
    def mean_error(self) -> Array:
        """ē, the repeatable error trajectory (N)."""
        return np.asarray(self.errors.mean(axis=0), dtype=float)

    @property
    def grasp_to_grasp_n(self) -> float:
        """F = sqrt(mean |e_i - ē|²) (N), with the K/(K-1) small-sample correction."""
        k = self.errors.shape[0]
        spread = float(np.mean(np.sum((self.errors - self.mean_error) ** 2, axis=1)))
        return math.sqrt(spread * k / (k - 1))

    @property
    def mean_error_norm_n(self) -> float:
        """|ē| (N): what a perfect learner could still remove, plus the start."""
        return float(np.linalg.norm(self.mean_error))

    @property
    def unreachable_n(self) -> float:
        """|ē[:d]| (N): the start of the trial that no feedforward reaches."""
        return float(np.linalg.norm(self.mean_error[: self.unreachable_samples]))

    @property
    def floor_n(self) -> float:
        """Achievable floor ``sqrt(|ē[:d]|² + F²)`` (N)."""
        return math.hypot(self.unreachable_n, self.grasp_to_grasp_n)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready numbers (no arrays)."""
        return {
            "grasps": int(self.errors.shape[0]),
            "failed": self.failed,
            "grasp_to_grasp_n": self.grasp_to_grasp_n,
            "mean_error_norm_n": self.mean_error_norm_n,
            "unreachable_n": self.unreachable_n,
            "unreachable_samples": self.unreachable_samples,
            "floor_n": self.floor_n,
        }


def replay(
    hand: Hand,
    fingers: Sequence[int],
    controllers: Sequence[Any],
    reference_n: npt.ArrayLike,
    feedforward: npt.ArrayLike,
    grasps: int,
    seeds: Sequence[int],
    unreachable_samples: Sequence[int],
    threshold_n: float = 0.2,
    approach_speed_deg_per_s: float = loop.APPROACH_SPEED_DEG_PER_S,
    pregrasp_deg: npt.ArrayLike | None = None,
    progress: Callable[[int], None] | None = None,
) -> list[Floor]:
    """Replay one feedforward in ``grasps`` grasps and measure each finger's floor.

    Parameters
    ----------
    hand, fingers, controllers, reference_n, feedforward
        As :func:`graspilc.loop.run_trial` (reference and feedforward shape (fingers, N)).
    grasps : int
        K >= 2 replays.
    seeds : sequence of int
        One seed per replay (the only thing that differs between them).
    unreachable_samples : sequence of int
        d per finger (the relative degree of its closed loop T).
    progress : callable, optional
        Told the number of grasps done after each one.
    """
    if grasps < 2 or len(seeds) != grasps:
        raise DataError(
            f"expected 2 or more replays with one seed each, found {grasps} and {len(seeds)} "
            "seeds; replay at least twice"
        )
    errors: list[Array] = []
    failed = 0
    for i, s in enumerate(seeds):
        log = loop.run_trial(
            hand,
            fingers,
            controllers,
            reference_n,
            feedforward,
            threshold_n,
            seed=int(s),
            approach_speed_deg_per_s=approach_speed_deg_per_s,
            pregrasp_deg=pregrasp_deg,
        )
        if log.ok:
            errors.append(log.error_n)
        else:
            failed += 1
        if progress is not None:
            progress(i + 1)
    if len(errors) < 2:
        raise DataError(
            f"expected at least 2 replays without a fault, found {len(errors)} of {grasps}; "
            "check the hand (the notes of the campaign's failed grasps name the faults)"
        )
    stack = np.stack(errors)  # (K, fingers, N)
    return [
        Floor(np.asarray(stack[:, i], dtype=float), int(unreachable_samples[i]), failed)
        for i in range(len(fingers))
    ]


def campaign_floor(
    store: Store,
    cid: int,
    object_name: str,
    grasps: int = 40,
    run: int = 0,
    hand_factory: Callable[[CampaignConfig, str], Hand] | None = None,
    progress: Callable[[int], None] | None = None,
) -> dict[str, Any]:
    """The floor of a stored campaign's object: replay a run's last learned feedforward.

    The feedforward of the run's last grasp without a fault is replayed ``grasps`` times
    on the campaign's hand with its stored design, with seeds no learning grasp used.
    Each finger's converged error (:func:`graspilc.campaign.converged_error`: the mean
    over the last four iterations, 3-6 by default, from the store) is reported as a
    multiple of its floor.

    Returns
    -------
    dict
        ``{"campaign", "object", "run", "replayed_iteration", "fingers": {name: {...}}}``
        with the :meth:`Floor.as_dict` numbers, ``converged_error_n``,
        ``converged_iterations`` and ``converged_over_floor`` per finger.
    """
    from graspilc import campaign
    from graspilc.config import make_config
    from graspilc.lti import make_tf, relative_degree
    from graspilc.planning import reference_n
    from graspilc.seeds import object_key, trial_seed

    info = store.campaign(cid)
    config = make_config(info.config, f"campaign {cid}")
    if object_name not in config.objects:
        raise DataError(
            f"campaign {cid} grasped {', '.join(config.objects)}, found {object_name!r}; "
            "pass one of those objects"
        )
    if not 0 <= run < config.runs:
        raise DataError(f"expected a run of 0..{config.runs - 1}, found {run}")
    states = [store.run_state(cid, object_name, f, run) for f in config.fingers]
    designs = [store.design(cid, object_name, f) for f in config.fingers]
    models = [store.model(cid, object_name, f) for f in config.fingers]
    if any(s is None or s.feedforward is None for s in states) or any(d is None for d in designs):
        raise DataError(
            f"campaign {cid} has no learned feedforward for {object_name} run {run}; run or "
            "resume the campaign first"
        )
    ff = np.array([s.feedforward for s in states if s is not None])
    controllers = [make_tf(*d.C, d.dt) for d in designs if d is not None]
    delays = [relative_degree(make_tf(*d.T, d.dt)) for d in designs if d is not None]
    make = hand_factory or campaign.make_hand
    key = object_key(object_name)
    seeds = [trial_seed(config.seed, key, REPLAY_KEY, run, i) for i in range(grasps)]
    with make(config, object_name) as hand:
        r = np.array(
            [
                loop.force_reference(
                    reference_n(config, object_name, f),
                    config.samples,
                    hand.period_s,
                    config.rise_s,
                    config.contact_threshold_n,
                )
                for f in config.fingers
            ]
        )
        postures = np.array(
            [
                max(m.contact_deg - loop.PREGRASP_MARGIN_DEG, hand.limits.open_deg)
                for m in models
                if m is not None
            ]
        )
        floors = replay(
            hand,
            [FINGERS.index(f) for f in config.fingers],
            controllers,
            r,
            ff,
            grasps,
            seeds,
            delays,
            config.contact_threshold_n,
            config.approach_speed_deg_per_s,
            None if np.any(np.isnan(postures)) else postures,
            progress,
        )
    converged = _converged_errors(store, cid, object_name)
    fingers: dict[str, Any] = {}
    for f, fl in zip(config.fingers, floors, strict=True):
        c, window = converged.get(f, (float("nan"), None))
        fingers[f] = fl.as_dict() | {
            "converged_error_n": c,
            "converged_iterations": window,
            "converged_over_floor": c / fl.floor_n if fl.floor_n > 0 else float("nan"),
        }
    first = states[0]
    return {
        "campaign": cid,
        "object": object_name,
        "run": run,
        "replayed_iteration": None if first is None else first.memory_iteration,
        "fingers": fingers,
    }


def _converged_errors(
    store: Store, cid: int, object_name: str
) -> dict[str, tuple[float, list[int]]]:
    """Each finger's converged error (N) and the iterations (first, last) it averages."""
    from graspilc.campaign import converged_error

    per: dict[str, dict[int, float]] = {}
    for s in store.iteration_stats(cid):
        if s.object == object_name and s.runs:
            per.setdefault(s.finger, {})[s.iteration] = s.mean
    out = {}
    for f, means in per.items():
        found = converged_error(means)
        if found is not None:
            out[f] = (found[0], list(found[1]))
    return out
