"""Learning campaigns: objects × learning runs × iterations, stored as they happen.

For each object: identify every controlled finger from one open-loop grasp, design its
Q, C and L, then do R independent learning runs of K+1 grasps each, every run starting
from zero feedforward. Each grasp is saved in one transaction together with the run's
learning memory, and each grasp's randomness comes from a seed derived from
(campaign seed, object name, run, iteration), so a campaign killed at any moment resumes
exactly where it stopped and ends with the same numbers as an uninterrupted one, and an
object's numbers do not depend on which other objects the campaign grasps.

Everything that can be checked without a grasp (objects, fingers, port, target, filter,
law) is checked by :func:`check` before a campaign is stored. A finger whose
identification grasp gives no usable model is refused for that object (the refusal is
stored as the reason its runs stopped) and the campaign goes on with the others.

This module starts, resumes and summarizes campaigns and runs them in this process;
the steps live below it: :mod:`graspilc.planning` (identification and design of an
object), :mod:`graspilc.learning_run` (one run of K+1 grasps), :mod:`graspilc.progress`
(where the grasps are written, the progress count), :mod:`graspilc.scheduler` (the
same work as tasks on a pool) and :mod:`graspilc.seeds` (every grasp's seed).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from contextlib import ExitStack
from typing import Any

import control
import numpy as np
from threadpoolctl import threadpool_limits

from graspilc import youla
from graspilc.config import CampaignConfig
from graspilc.errors import ConfigError, DataError, GraspilcError
from graspilc.hands.base import SAMPLE_PERIOD_S, Hand
from graspilc.learning_run import learn, run_states
from graspilc.lti import make_tf, relative_degree
from graspilc.parallel import Pool
from graspilc.planning import (
    REFUSED,
    make_law,
    nothing_learns,
    plan_object,
    plant_delay,
    reference_n,
    stored_inputs,
)
from graspilc.progress import HandFactory, Job, Progress, StoreSink, Tally, record_end
from graspilc.reidentify import ModelTrack
from graspilc.scheduler import Scheduler
from graspilc.store import Store
from graspilc.store.records import DesignRecord, Iteration, ModelRecord, RunInfo

__all__ = [
    "PAPER_PLANT",
    "check",
    "make_hand",
    "execute_jobs",
    "execute",
    "start",
    "resume",
    "MEASURED_OVER_PREDICTED",
    "CONVERGED_SPAN",
    "converged_window",
    "converged_error",
    "learning_warnings",
    "summary",
]


PAPER_PLANT = ([0.7902, 0.6208], [1.0, -0.9748, 0.3442])
"""The published thumb-on-spool plant (numerator, denominator in descending powers of z):
the model hand's plant, and the plant :func:`check` designs for."""


def check(config: CampaignConfig) -> None:
    """Refuse, before anything is stored or grasped, what a campaign would fail on later.

    Checks every object's name and default references, the fingers' pads on each object
    (MuJoCo), the port (serial), the target closed loop, the low-pass D and the learning
    law (built for the published plant at the hand's sample period).

    Raises
    ------
    ConfigError, DesignError
        Naming the field, what was expected and what was found.
    """
    from graspilc.objects import object_spec

    for obj in config.objects:
        spec = object_spec(obj)
        if config.backend == "mujoco":
            spec.check_pads(config.fingers)
        for f in config.fingers:
            reference_n(config, obj, f)
    if config.backend == "serial":
        _check_port(config.port)
    P = lti_plant(config) if config.backend == "lti" else make_tf(*PAPER_PLANT, SAMPLE_PERIOD_S)
    T = youla.target_from_poles(config.poles, float(P.dt), config.delay + relative_degree(P) - 1)
    d = youla.design(P, T, invert=config.law == "paper")
    make_law(config, d.L, d.T)


_NO_PORT = "port: the serial backend needs --port PORT, found none; `graspilc ports` lists them"


def _check_port(port: str | None) -> None:
    """Refuse a serial port that cannot open, and a calibration that would be refused.

    A port given as a path must be a character device there (a URL such as
    ``socket://`` or ``loop://`` is left to pyserial); the calibration of
    ``graspilc hand calibrate`` in the current folder, if any, must read and validate.
    Both fail here, before the store is opened, instead of leaving an empty campaign.
    """
    import os
    import stat

    from graspilc.hands.calibration import default_calibration

    if port is None:
        raise ConfigError(_NO_PORT)
    if "://" not in port:
        try:
            mode = os.stat(port).st_mode
        except OSError as exc:
            raise ConfigError(
                f"port: cannot open the serial port {port!r} ({exc.strerror}); plug the hand "
                "in, or pick a port `graspilc ports` lists"
            ) from None
        if not stat.S_ISCHR(mode):
            raise ConfigError(
                f"port: expected a serial device at {port!r}, found a file that is not one; "
                "pick a port `graspilc ports` lists"
            )
        # Open it as the campaign will (without waiting on a modem line): a device this
        # user may not open, or one that is no terminal (/dev/null), fails here.
        try:
            fd = os.open(port, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError as exc:
            raise ConfigError(
                f"port: cannot open the serial port {port!r} ({exc.strerror}); on Linux add "
                "yourself to the dialout group, or pick a port `graspilc ports` lists"
            ) from None
        try:
            if not os.isatty(fd):
                raise ConfigError(
                    f"port: expected a serial port at {port!r}, found a device that is not "
                    "one; pick a port `graspilc ports` lists"
                )
        finally:
            os.close(fd)
    try:
        default_calibration()
    except GraspilcError as exc:
        raise ConfigError(f"{exc}; or move it away to use the datasheet's curve") from None


def lti_plant(config: CampaignConfig) -> control.TransferFunction:
    """The lti backend's plant: the paper's, or the configuration's own (its ``plant_delay``
    extra samples of input delay included)."""
    if config.plant_num is None or config.plant_den is None:
        return make_tf(*PAPER_PLANT, SAMPLE_PERIOD_S)
    den = np.r_[config.plant_den, np.zeros(config.plant_delay)]
    return make_tf(config.plant_num, den, config.plant_dt)


def make_hand(config: CampaignConfig, object_name: str) -> Hand:
    """The backend the configuration asks for, with the object in the hand."""
    from graspilc.hands.mujoco import FSR_NOISE_STD_N, MujocoHand
    from graspilc.objects import object_spec

    noise = FSR_NOISE_STD_N if config.noise_n is None else config.noise_n
    if config.backend == "mujoco":
        object_spec(object_name).check_pads(config.fingers)
        return MujocoHand(
            object_name=object_name, seed=config.seed, noise_std_n=noise, parameters=config.hand
        )
    if config.backend == "lti":
        from graspilc.hands.lti import LtiHand

        # The published thumb-on-spool plant for every object (or your own), driven at the
        # resolution the firmware commands the servo with (1 us is about 0.1 deg).
        return LtiHand(
            plant=lti_plant(config),
            seed=config.seed,
            noise_std_n=noise,
            servo_resolution_deg=config.servo_resolution_deg,
        )
    if config.port is None:
        raise ConfigError(_NO_PORT)
    from graspilc.hands.calibration import default_calibration
    from graspilc.hands.serial import SerialHand

    # The per-finger force curves of `graspilc hand calibrate`, if it wrote them here.
    return SerialHand(config.port, baud=config.baud, calibration=default_calibration())


def execute_jobs(
    store: Store,
    jobs: Sequence[Job],
    progress: Progress | None = None,
    hand_factory: HandFactory = make_hand,
    pool: Pool | None = None,
    keep_going: bool = False,
) -> dict[int, str]:
    """Run (or continue) stored campaigns, in this process or on a pool.

    Every stored grasp is skipped. On a pool, each object's identification and each
    learning run is a task, and this process writes what they did in the order a serial
    campaign writes, so the store ends identical (a kill loses at most the runs in
    flight; a resume redoes them with the same numbers).

    Parameters
    ----------
    store : Store
        Where the campaigns are stored (only this process writes to it).
    jobs : sequence of Job
        Campaigns, run in this order.
    progress : callable, optional
        Told after every stored grasp: label and object, run, iteration, done, total.
    hand_factory : callable
        ``(config, object) -> Hand``; on a pool it must be picklable (a module function).
    pool : Pool, optional
        Worker processes or a cluster (:func:`graspilc.parallel.open_pool`); None: here.
    keep_going : bool
        A campaign that fails (a graspilc error) is recorded and the next one runs; its
        message is returned. Otherwise the error is raised (after what came before it
        in serial order is stored).

    Returns
    -------
    dict
        Campaign id -> message of the error that ended it, for the failed ones.
    """
    if pool is not None and any(j.config.backend == "serial" for j in jobs):
        raise ConfigError(
            f"the serial backend drives one real hand over one port: its grasps cannot run "
            f"on {pool.where}; give --workers 1"
        )
    tally = Tally(progress, sum(j.grasps for j in jobs))
    with ExitStack() as held:  # one process runs a campaign: a second one is refused
        # One BLAS thread, as on the workers: the same numbers here as on a pool.
        held.enter_context(threadpool_limits(limits=1, user_api="blas"))
        for job in jobs:
            held.enter_context(store.hold(job.cid))
        if pool is None:
            return _execute_here(store, jobs, tally, hand_factory, keep_going)
        return Scheduler(store, jobs, tally, hand_factory, pool, keep_going).run()


def _execute_here(
    store: Store, jobs: Sequence[Job], tally: Tally, hand_factory: HandFactory, keep_going: bool
) -> dict[int, str]:
    """The serial campaign: one hand per object, every grasp stored as it happens."""
    failed: dict[int, str] = {}
    for job in jobs:
        sink = StoreSink(store, job.cid, tally, job.label)
        store.set_status(job.cid, "running")
        try:
            plans = []
            for obj in job.config.objects:
                with hand_factory(job.config, obj) as hand:
                    plan = plan_object(hand, job.config, obj, *stored_inputs(store, job, obj), sink)
                    plans.append(plan)
                    if not plan.plans:  # every finger refused: nothing to learn on it
                        sink.skip(job.config.runs * (job.config.iterations + 1))
                        continue
                    for run in range(job.config.runs):
                        learn(hand, job.config, plan, run, run_states(store, job, plan, run), sink)
            error = nothing_learns(plans)
            if error is not None:
                raise error
            store.set_status(job.cid, "finished")
        except BaseException as exc:
            message = record_end(store, job, exc)
            if not (keep_going and isinstance(exc, GraspilcError)):
                raise
            failed[job.cid] = message
            tally.skip(job.grasps - sink.done)
    return failed


def execute(
    store: Store,
    cid: int,
    config: CampaignConfig,
    progress: Progress | None = None,
    hand_factory: HandFactory = make_hand,
    pool: Pool | None = None,
) -> None:
    """Run (or continue) campaign ``cid``: skip every stored grasp, do the rest.

    The status becomes ``finished`` at the end, ``interrupted`` on Ctrl+C or a lost
    hand (resume it later), ``failed`` on any other error. The hand is released in
    every case. With ``pool``, the work runs there (:func:`execute_jobs`).
    """
    execute_jobs(store, [Job(cid, config)], progress, hand_factory, pool)


def start(
    config: CampaignConfig,
    store: Store,
    progress: Progress | None = None,
    hand_factory: HandFactory = make_hand,
    pool: Pool | None = None,
    created: Callable[[int], None] | None = None,
) -> int:
    """Check the configuration, then create a campaign in the store, run it, return its id.

    A configuration :func:`check` refuses leaves the store unchanged. ``created`` is
    told the new id before the first grasp (to say which campaign to resume).
    """
    check(config)
    cid = store.create_campaign(config.model_dump(), seed=config.seed)
    if created is not None:
        created(cid)
    execute(store, cid, config, progress, hand_factory, pool)
    return cid


def resume(
    store: Store,
    cid: int,
    progress: Progress | None = None,
    iterations: int | None = None,
    hand_factory: HandFactory = make_hand,
    port: str | None = None,
    pool: Pool | None = None,
) -> CampaignConfig:
    """Continue a stored campaign where it stopped; returns its configuration.

    With ``iterations`` above the stored last iteration, a finished campaign learns on
    from each run's stored learning memory (another day, the same hand): every run that
    did not stop early gets grasps up to the new last iteration. ``port`` continues a
    serial campaign on another port (the board may enumerate anew after a replug); the
    stored configuration then records it. Nothing is stored before every check passed.
    """
    config, changes = resumed_config(store, cid, iterations, port)
    with store.hold(cid):  # a campaign another process runs is refused before any write
        if changes:
            store.set_config(cid, config.model_dump())
        execute(store, cid, config, progress, hand_factory, pool)
    return config


def resumed_config(
    store: Store, cid: int, iterations: int | None = None, port: str | None = None
) -> tuple[CampaignConfig, dict[str, Any]]:
    """The configuration :func:`resume` would continue with, and what it changes; checked.

    Reads only: the command line calls it on a read-only store first, so a refused
    resume leaves the store's file as it was (not even its journal mode changes).

    Raises
    ------
    ConfigError, DesignError, StoreError
        No such campaign, fewer iterations than stored, --port off the serial backend,
        or a configuration :func:`check` refuses.
    """
    from graspilc.config import make_config

    info = store.campaign(cid)
    config = make_config(info.config, f"campaign {cid}")
    changes: dict[str, Any] = {}
    if iterations is not None and iterations != config.iterations:
        if iterations < config.iterations:
            raise ConfigError(
                f"iterations: campaign {cid} already plans iterations 0..{config.iterations}; "
                f"found {iterations}: give a larger last iteration to learn on"
            )
        changes["iterations"] = iterations
    if port is not None and port != config.port:
        if config.backend != "serial":
            raise ConfigError(
                f"--port: campaign {cid} runs on the {config.backend} backend, which has no "
                f"port; found --port {port!r}: resume it without --port"
            )
        changes["port"] = port
    if changes:
        config = make_config(info.config | changes, f"campaign {cid}")
    check(config)
    return config, changes


CONVERGED_SPAN = 4
"""How many of the last iterations a campaign's *converged error* averages."""


def converged_window(last_iteration: int) -> tuple[int, int]:
    """Iterations (first, last) whose mean error norm is the converged error.

    The last :data:`CONVERGED_SPAN` iterations, never iteration 0 when there is a later
    one: 3-6 for the default 6 iterations, 1-3 for 3, 0-0 for a campaign without
    learning grasps. The one definition that ``run``, ``floor``, ``compare``, ``study``
    and the warnings use.
    """
    if last_iteration < 1:
        return (0, 0)
    return (max(1, last_iteration - CONVERGED_SPAN + 1), last_iteration)


def converged_error(means: Mapping[int, float]) -> tuple[float, tuple[int, int]] | None:
    """The converged error (N) and the iterations it averages, or None without data.

    Parameters
    ----------
    means : mapping
        Iteration -> the runs' mean error norm (N), for the iterations with an ok run;
        the window ends at the last of them.
    """
    if not means:
        return None
    lo, hi = converged_window(max(means))
    window = [m for j, m in means.items() if lo <= j <= hi]
    return float(np.mean(window)), (lo, hi)


MEASURED_OVER_PREDICTED = 1.5
"""The measured converged error may exceed the design's prediction by this factor before
the user is warned: the prediction assumes a linear hand with the identified noise."""


WARM_RISE = 1.2
"""A warm-started run may end this much above its first grasp (which was already learned,
so it is near the noise) before the user is warned."""


def learning_warnings(
    iterations: Sequence[Mapping[str, Any]],
    learning: Mapping[str, Any] | None,
    warm: bool = False,
) -> list[str]:
    """What the user must hear about one finger's learning: an unacceptable design, the
    error ending above iteration 0 (by :data:`WARM_RISE` after a warm start), or a
    converged error above the design's prediction."""
    out = []
    if learning is not None and learning.get("warning"):
        out.append(str(learning["warning"]))
    means = [float(it["error_norm_mean"]) for it in iterations if it["runs"]]
    if len(means) > 1 and means[-1] > (WARM_RISE if warm else 1.0) * means[0]:
        out.append(
            f"the error ends above iteration 0 ({means[-1]:.3g} N vs {means[0]:.3g} N): "
            "learning made it worse; lower --gain or give a --cutoff-hz"
        )
    converged = converged_error(
        {int(it["index"]): float(it["error_norm_mean"]) for it in iterations if it["runs"]}
    )
    if learning is not None and converged is not None and converged[1][0] > 0:
        predicted = float(learning["choice"]["predicted_converged_n"])
        measured, (lo, hi) = converged
        if measured > MEASURED_OVER_PREDICTED * predicted:
            out.append(
                f"the measured converged error {measured:.3g} N (iterations {lo}-{hi}) is "
                f"above {MEASURED_OVER_PREDICTED:g}x the design's prediction {predicted:.3g} N: "
                "the hand differs from the identified model more than its uncertainty says "
                "(identify again, or check `graspilc floor` for what is achievable)"
            )
    return out


def grasp_causes(
    runs: Mapping[int, Mapping[int, Iteration]],
    model: ModelRecord | None,
    design: DesignRecord | None,
    iterations: Sequence[Mapping[str, Any]],
) -> list[str]:
    """Where a finger's grasps (``runs[run][iteration]``) left the linear prediction
    (:func:`divergence.named_causes`), and a lightly damped pole its C cancels."""
    from graspilc.divergence import named_causes
    from graspilc.hands.base import SafetyLimits

    grasps = [it for run in runs.values() for it in run.values()]
    good = [it for it in grasps if it.status == "ok"]
    top = SafetyLimits().max_deg - model.contact_deg if model is not None else float("inf")
    causes = named_causes(
        [it.force for it in good],
        [it.servo for it in good],
        [float(it["error_norm_mean"]) for it in iterations if it["runs"]],
        [it.note for it in grasps if it.status != "ok"],
        top,
    )
    if model is None or design is None:
        return causes
    from graspilc.studies import cancelled_light_poles

    P = make_tf(model.num, model.den, model.dt)
    return cancelled_light_poles(P, make_tf(*design.C, design.dt)) + causes


def model_path(
    store: Store, cid: int, obj: str, finger: str, runs: Sequence[RunInfo]
) -> dict[str, Any] | None:
    """The model each run learned from its grasps (:mod:`graspilc.reidentify`), or None
    for a campaign that did not re-identify.

    ``ratios`` has, per iteration, ``[iteration, min, median, max]`` over the runs that
    fused that grasp of ``|P|`` at T's bandwidth of the fused model over the identified
    one's; ``redesigned`` a ``[run, iteration]`` pair for every grasp after which a run
    redesigned its learning filter (JSON-ready).
    """
    by_iteration: dict[int, list[float]] = {}
    redesigned: list[list[int]] = []
    tracked = 0
    for r in runs:
        if r.object != obj or r.finger != finger:
            continue
        state = store.run_state(cid, obj, finger, r.run)
        stored = None if state is None else state.guard.get("model")
        if not stored:
            continue
        try:
            track = ModelTrack.from_dict(stored)
        except DataError as exc:
            raise DataError(f"campaign {cid}, {obj}, {finger}, run {r.run}: {exc}") from exc
        tracked += 1
        for j, ratio, redesign in track.path:
            by_iteration.setdefault(j, []).append(ratio)
            if redesign:
                redesigned.append([r.run, j])
    if not tracked:
        return None
    ratios = [[j, min(v), float(np.median(v)), max(v)] for j, v in sorted(by_iteration.items())]
    return {"runs": tracked, "ratios": ratios, "redesigned": redesigned}


def summary(store: Store, cid: int) -> dict[str, Any]:
    """Error norm per iteration per object, recomputed from the stored arrays.

    ``objects[name]["iterations"]`` is for the first configured finger that learned on
    the object (the thumb by default); ``objects[name]["fingers"]`` has every finger
    with its identification fit (``fit_percent``, simulation) and ``objects[name]
    ["refused"]`` says, by finger, why a finger was refused for the object.
    """
    info = store.campaign(cid)
    objects: dict[str, Any] = {}
    for s in store.iteration_stats(cid):
        entry = {
            "index": s.iteration,
            "error_norm_mean": s.mean,
            "error_norm_min": s.min,
            "error_norm_max": s.max,
            "error_norm_std": s.std,
            "runs": s.runs,
            "failed": s.failed,
        }
        o = objects.setdefault(s.object, {"iterations": [], "fingers": {}, "refused": {}})
        o["fingers"].setdefault(s.finger, {"iterations": []})["iterations"].append(entry)
    for r in store.runs(cid):
        if r.stop_reason and r.stop_reason.startswith(REFUSED):
            o = objects.setdefault(r.object, {"iterations": [], "fingers": {}, "refused": {}})
            o["refused"][r.finger] = r.stop_reason.removeprefix(REFUSED)
    grouped = store.iterations(cid)  # every grasp's arrays, read once
    runs = store.runs(cid)
    for name, o in objects.items():
        for f, entry in o["fingers"].items():
            m = store.model(cid, name, f)
            entry["fit_percent"] = None if m is None else m.fit.get("simulation")
            entry["delay_samples"] = None if m is None else plant_delay(m)
            d = store.design(cid, name, f)
            entry["learning"] = None if d is None else d.checks.get("learning")
            entry["warm_start"] = None if d is None else d.checks.get("warm_start")
            warm = bool(entry["warm_start"] and entry["warm_start"]["used"])
            entry["warnings"] = learning_warnings(entry["iterations"], entry["learning"], warm)
            if entry["warm_start"] and not warm:
                entry["warnings"].append("cold start: " + entry["warm_start"]["why"])
            entry["warnings"] += grasp_causes(grouped.get((name, f), {}), m, d, entry["iterations"])
            converged = converged_error(
                {it["index"]: it["error_norm_mean"] for it in entry["iterations"] if it["runs"]}
            )
            entry["converged_n"] = None if converged is None else converged[0]
            entry["converged_iterations"] = None if converged is None else list(converged[1])
            entry["model_path"] = model_path(store, cid, name, f, runs)
        first = next((f for f in info.config["fingers"] if f in o["fingers"]), None)
        o["iterations"] = o["fingers"][first]["iterations"] if first else []
    return {"campaign": cid, "status": info.status, "objects": objects}
