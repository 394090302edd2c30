"""One learning run: K+1 grasps of one object from zero (or a warm start's) feedforward.

Every grasp drives the fingers of an :class:`~graspilc.planning.ObjectPlan` with their
controllers and the current feedforward (:func:`graspilc.loop.run_trial`, seeded by
:func:`graspilc.seeds.trial_seed`), goes to the sink with each finger's divergence
guard, and the laws learn the next feedforward from it; a damaged grasp is never
learned from, and after a grasp the force reflex stopped every later update goes only
half as far again from the last feedforward that held (the update may have asked for
that force). The
same rules decide after a grasp and on a resume what comes next and whether the run
stops (converged, diverged, or too many failed grasps in a row), so a campaign killed
between a grasp and its stop record ends as an uninterrupted one would.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from graspilc import divergence, ilc, loop, reidentify
from graspilc.config import CampaignConfig
from graspilc.errors import DesignError
from graspilc.hands.base import Fault, Hand
from graspilc.planning import MAX_FAILED_IN_A_ROW, MAX_ZERO, FingerPlan, ObjectPlan, redesigned
from graspilc.progress import Job, Sink
from graspilc.seeds import trial_seed
from graspilc.store import Store
from graspilc.store.records import Iteration, RunState

__all__ = ["next_feedforward", "learn", "run_states"]

Array = npt.NDArray[np.float64]


def next_feedforward(
    law: ilc.Law, guard: divergence.DivergenceGuard, uf: Array, error: Array, iteration: int = 0
) -> Array:
    """The law's update after trial ``iteration`` (the guard's fraction of it, after failed
    grasps), or the best feedforward once the guard has tripped."""
    if guard.tripped and guard.best_feedforward is not None:
        return guard.best_feedforward.copy()
    return guard.step(uf, law.update(uf, error, iteration))


def learn(
    hand: Hand,
    config: CampaignConfig,
    plan: ObjectPlan,
    run: int,
    states: Sequence[RunState | None],
    sink: Sink,
) -> None:
    """One learning run of K+1 grasps from the plan's first feedforward (zero, or a warm
    start's), continued where it stopped.

    ``states`` holds each finger's stored run state (all None for a new run); every grasp,
    skip and stop goes to ``sink``.
    """
    plans, k_last = list(plan.plans), config.iterations  # a redesign replaces this run's
    # each run's model from its learning grasps starts at the identified model
    tracks: list[reidentify.ModelTrack | None] = [copy.deepcopy(p.track) for p in plans]
    uf = np.zeros((len(plans), config.samples))
    for i, p in enumerate(plans):
        if p.warm is not None:
            uf[i] = p.warm
    growth = float("inf") if config.divergence_growth is None else config.divergence_growth
    guards = [divergence.DivergenceGuard(growth=growth) for _ in plans]
    norms: list[list[float]] = [[] for _ in plans]
    # per finger, the last good grasp's feedforward, error and iteration (the law's memory)
    last_good: list[tuple[Array, Array, int] | None] = [None] * len(plans)
    start_at = failed_in_a_row = 0

    def stop(why: list[str]) -> None:
        sink.stop(plan.name, run, {p.name: w for p, w in zip(plans, why, strict=True)})

    if states[0] is not None:  # a resume: every finger of a grasp is stored together
        if any(s is not None and s.stop_reason for s in states):
            sink.skip(k_last + 1)
            return
        for i, s in enumerate(states):
            assert s is not None
            guard_state = dict(s.guard)
            norms[i] = list(guard_state.pop("norms", []))
            stored_track = guard_state.pop("model", None)
            guards[i] = divergence.DivergenceGuard.from_dict(guard_state)
            template = tracks[i]
            if template is not None and stored_track is not None:
                restored = tracks[i] = reidentify.ModelTrack.from_dict(stored_track)
                restored.check_same_model(template)
                restored.staircase = template.staircase
                plans[i] = _relearned(config, hand, plans[i], plan.reference[i], restored)
            if s.feedforward is not None and s.error is not None:
                good = last_good[i] = (s.feedforward, s.error, s.memory_iteration or 0)
                uf[i] = next_feedforward(plans[i].law, guards[i], *good)
        start_at = states[0].last_iteration + 1
        memory = states[0].memory_iteration
        failed_in_a_row = start_at - (memory + 1 if memory is not None else 0)
        sink.skip(start_at)
        # A kill between the last grasp's transaction and its stop record: decide again.
        why = _should_stop(config, guards, norms, failed_in_a_row)
        if why and start_at <= k_last:
            stop(why)
            sink.skip(k_last + 1 - start_at)
            return
    postures = np.array([p.pregrasp_deg for p in plans])
    pregrasp = None if np.any(np.isnan(postures)) else postures
    for j in range(start_at, k_last + 1):
        log = loop.run_trial(
            hand,
            [p.index for p in plans],
            [p.design.C for p in plans],
            plan.reference,
            uf,
            config.contact_threshold_n,
            seed=trial_seed(config.seed, plan.key, run, j),
            approach_speed_deg_per_s=config.approach_speed_deg_per_s,
            pregrasp_deg=pregrasp,
        )
        status, note = (
            ("ok", "") if log.ok else ("failed", "faults: " + ", ".join(log.faults.names))
        )
        # the update may have asked for the force that tripped the reflex; a lost frame or
        # a watchdog is the link's doing, and the next grasp repeats the step
        reflex = bool(log.faults & Fault.FORCE_LIMIT)
        records, guard_states = [], []
        for i, p in enumerate(plans):
            if log.ok:
                norm = float(np.linalg.norm(log.error_n[i]))
                guards[i].observe(norm, uf[i])
                norms[i].append(norm)
                track = tracks[i]
                if track is not None:
                    plans[i] = _observe(config, hand, p, plan.reference[i], track, log, i, j)
            elif reflex and last_good[i] is not None:  # stored with the grasp: a resume
                guards[i].back_off()  # steps alike
            records.append(
                Iteration(
                    plan.name,
                    p.name,
                    run,
                    j,
                    _relative_time(log.time_s),
                    log.reference_n[i],
                    log.force_n[i],
                    log.servo_deg[i],
                    log.feedforward[i],
                    log.error_n[i],
                    status=status,
                    note=note,
                )
            )
            # a copy: a worker records every grasp before any is stored, and the state stored
            # with a grasp must hold the norms up to that grasp alone (a resume reads it)
            state = guards[i].to_dict() | {"norms": list(norms[i])}
            track = tracks[i]
            guard_states.append(state if track is None else state | {"model": track.to_dict()})
        sink.grasp(records, guard_states)
        if log.ok:
            failed_in_a_row = 0
            for i, p in enumerate(plans):
                good = last_good[i] = (uf[i].copy(), log.error_n[i], j)
                uf[i] = next_feedforward(p.law, guards[i], *good)
        else:  # never learn from a damaged grasp: a step from the last good one (shorter
            failed_in_a_row += 1  # after the reflex)
            for i, (p, held) in enumerate(zip(plans, last_good, strict=True)):
                if held is not None:
                    uf[i] = next_feedforward(p.law, guards[i], *held)
        why = _should_stop(config, guards, norms, failed_in_a_row)
        if why and j < k_last:
            stop(why)
            sink.skip(k_last - j)
            return


def _observe(
    config: CampaignConfig,
    hand: Hand,
    plan: FingerPlan,
    reference: Array,
    track: reidentify.ModelTrack,
    log: loop.TrialLog,
    i: int,
    j: int,
) -> FingerPlan:
    """Fuse finger ``i`` of good grasp ``j`` into its run's model: the plan to learn on
    with, redesigned once the model has moved (:mod:`graspilc.reidentify`)."""
    max_zero = MAX_ZERO if config.law == "paper" else None
    u, y = log.servo_deg[i], log.force_n[i]
    fit = reidentify.grasp_fit(track, u, y, max_zero)
    theta = track.observe(None if isinstance(fit, str) else fit, u, y, j, max_zero)
    if theta is None:
        return plan
    try:
        new = redesigned(config, plan, track.model(theta), reference, hand.limits)
    except DesignError:  # e.g. a fused zero the law cannot invert: keep the law
        return plan
    track.adopt(theta, j)
    return new


def _relearned(
    config: CampaignConfig,
    hand: Hand,
    plan: FingerPlan,
    reference: Array,
    track: reidentify.ModelTrack,
) -> FingerPlan:
    """The finger's plan with the law of its track's last redesign (unchanged if none)."""
    if track.designed is None:
        return plan
    return redesigned(config, plan, track.model(track.designed), reference, hand.limits)


def _relative_time(time_s: Array) -> Array:
    """Time from the first sample (s), to the nanosecond.

    No hand's clock is finer; rounding makes the difference of two large time stamps
    exact, so a resumed campaign (a fresh hand, whose clock starts anew) stores the
    same times as an uninterrupted one.
    """
    return np.round(time_s - time_s[0], 9)


def _stop_reason(norms: list[float], tol: float | None) -> str | None:
    if tol is None or len(norms) < 2 or norms[-2] == 0:
        return None
    gain = (norms[-2] - norms[-1]) / norms[-2]
    if 0.0 <= gain < tol:  # a rise is not convergence: the divergence guard judges it
        return f"converged: error norm improved {100 * gain:.2f} % < {100 * tol:.2f} %"
    return None


def _should_stop(
    config: CampaignConfig,
    guards: list[divergence.DivergenceGuard],
    norms: list[list[float]],
    failed_in_a_row: int,
) -> list[str] | None:
    """Why a run stops after its latest grasp (one reason per finger), or None.

    The same rule decides after a grasp and on a resume, so a campaign killed between
    a grasp and its stop record ends as an uninterrupted one would.
    """
    if failed_in_a_row >= MAX_FAILED_IN_A_ROW:
        why = (
            f"aborted: {failed_in_a_row} grasps in a row failed (their notes name the "
            "faults); check the hand, and lower the learning gain if it is FORCE_LIMIT"
        )
        return [why] * len(guards)
    if failed_in_a_row:
        return None
    reasons = [
        g.reason or _stop_reason(nm, config.converge_tol)
        for g, nm in zip(guards, norms, strict=True)
    ]
    return [str(r) for r in reasons] if all(reasons) and all(norms) else None


def run_states(store: Store, job: Job, plan: ObjectPlan, run: int) -> list[RunState | None]:
    """What :func:`learn` reads from the store: each learning finger's stored run state."""
    return [store.run_state(job.cid, plan.name, p.name, run) for p in plan.plans]
