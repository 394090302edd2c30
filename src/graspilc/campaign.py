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
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, wait
from contextlib import ExitStack, suppress
from dataclasses import dataclass
from typing import Any, Protocol

import control
import numpy as np
import numpy.typing as npt

from graspilc import divergence, ilc, loop, sysid, tuning, youla
from graspilc.config import CampaignConfig
from graspilc.errors import (
    ConfigError,
    DesignError,
    GraspilcError,
    HandError,
    IdentificationError,
    StoreError,
)
from graspilc.hands.base import FINGERS, SAMPLE_PERIOD_S, Hand
from graspilc.lti import make_tf, parts, relative_degree
from graspilc.parallel import Pool
from graspilc.records import DesignRecord, Iteration, ModelRecord, RunState
from graspilc.store import Store

__all__ = [
    "IDENT_SAMPLES",
    "MIN_FIT_PERCENT",
    "WARN_FIT_PERCENT",
    "MAX_FAILED_IN_A_ROW",
    "IDENTIFICATION_KEY",
    "REFUSED",
    "PAPER_PLANT",
    "Progress",
    "HandFactory",
    "trial_seed",
    "object_key",
    "check",
    "reference_n",
    "make_hand",
    "identify",
    "law_settings",
    "make_law",
    "learning_design",
    "next_feedforward",
    "FingerPlan",
    "plant_delay",
    "ObjectPlan",
    "Sink",
    "StoreSink",
    "Recorder",
    "plan_object",
    "learn",
    "Job",
    "TaskResult",
    "plan_task",
    "run_task",
    "execute_jobs",
    "execute",
    "start",
    "resume",
    "MEASURED_OVER_PREDICTED",
    "learning_warnings",
    "summary",
]

Array = npt.NDArray[np.float64]
IDENT_SAMPLES = 150
"""Samples of the identification staircase: enough for a weak finger to reach its force
cap (about 10 degrees past contact), while a strong one holds at its cap."""
MIN_FIT_PERCENT = 20.0
"""An identified model whose simulation fit is below this is refused, not designed for."""
WARN_FIT_PERCENT = 50.0
"""A model whose simulation fit is below this is designed for, with a warning."""
MAX_FAILED_IN_A_ROW = 3
"""A learning run stops after this many consecutive failed grasps."""
IDENTIFICATION_KEY = 1 << 20
"""Seed key of an object's identification grasp (never a run index: runs <= 1000)."""
REFUSED = "refused: "
"""Start of the stop reason stored for every run of a finger refused for an object."""
PAPER_PLANT = ([0.7902, 0.6208], [1.0, -0.9748, 0.3442])


Progress = Callable[[str, int, int, int, int], None]
"""Told after every grasp: object, run, iteration, grasps done, grasps in all."""
HandFactory = Callable[[CampaignConfig, str], Hand]
"""Makes the hand a campaign drives for one object: ``(config, object name) -> Hand``."""


def trial_seed(seed: int, *keys: int) -> int:
    """A 32-bit seed for one grasp, derived from the campaign seed and its position."""
    return int(np.random.SeedSequence([seed, *keys]).generate_state(1)[0])


def object_key(name: str) -> int:
    """A 64-bit seed key from an object's name (the first 8 bytes of its SHA-256).

    Seeds come from the name, never from the object's place in the list, so
    ``--object ball`` alone grasps exactly as the ball does in the default campaign.
    """
    return int.from_bytes(hashlib.sha256(name.encode("utf-8")).digest()[:8], "little")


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
    if config.backend == "serial" and config.port is None:
        raise ConfigError(_NO_PORT)
    T = youla.target_from_poles(config.poles, SAMPLE_PERIOD_S, config.delay)
    d = youla.design(make_tf(*PAPER_PLANT, SAMPLE_PERIOD_S), T)
    make_law(config, d.L, d.T)


def reference_n(config: CampaignConfig, object_name: str, finger: str) -> float:
    """The configured reference, or the object's own default for this finger (N)."""
    from graspilc.objects import object_spec

    if config.reference_n is not None:
        return config.reference_n
    return object_spec(object_name).reference_n(finger)


_NO_PORT = "port: the serial backend needs --port PORT, found none; `graspilc ports` lists them"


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

        # The published thumb-on-spool plant for every object, driven at the resolution
        # the firmware commands the servo with (writeMicroseconds: 1 us is about 0.1 deg).
        return LtiHand(
            plant=make_tf(*PAPER_PLANT, 0.0568),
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


def identify(
    hand: Hand, fingers: list[int], config: CampaignConfig, seed: int, reference_n: Array
) -> list[ModelRecord | str]:
    """One identification grasp; an ARX(2, 2, nk) model per finger by RLS, with its log.

    The staircase stops rising at 1.2 times the reference, so the model is fitted
    around the force the grasps will hold. The input delay nk is identified, not assumed
    (:func:`graspilc.sysid.fit_arx_delay`, 1 to 3 samples by simulation fit): a simulated
    hand stepped directly has one sample, a real board two (it reads its FSRs before a
    tick's command acts). The fit of every delay tried is kept as ``simulation_nk<d>``.
    A finger whose log identifies no model (its servo never moved, its force never
    changed) gets the reason instead of a model.
    """
    for attempt in range(MAX_FAILED_IN_A_ROW):
        try:  # a damaged identification grasp is repeated, like a damaged learning grasp
            u, y, contact = loop.identification_grasp(
                hand,
                fingers,
                trial_seed(seed, attempt),
                n_samples=IDENT_SAMPLES,
                threshold_n=config.contact_threshold_n,
                max_force_n=np.minimum(1.2 * reference_n, 0.9 * hand.limits.force_limit_n),
            )
            break
        except HandError:
            if attempt == MAX_FAILED_IN_A_ROW - 1:
                raise
    records: list[ModelRecord | str] = []
    for i in range(len(fingers)):
        try:
            m, by_delay = sysid.fit_arx_delay(u[i], y[i], 2, 2, dt=hand.period_s, method="rls")
        except IdentificationError as exc:
            records.append(
                f"its identification grasp gives no model ({exc}); leave the finger out "
                "of --fingers, or give it a --reference-n its staircase can rise to"
            )
            continue
        fit = {mode: m.fit_percent(u[i], y[i], mode) for mode in ("simulation", "one_step")}
        fit |= {f"simulation_nk{nk}": f for nk, f in by_delay.items()}
        records.append(ModelRecord(m.num, m.den, m.dt, m.theta, fit, u[i], y[i], contact[i]))
    return records


def law_settings(
    config: CampaignConfig, learning: Mapping[str, Any] | None
) -> tuple[float | None, int | None]:
    """D's cutoff (Hz, None: no D) and the first decaying update (None: constant γ) of the
    paper's law: the configuration's, or the stored learning design's where it says auto."""
    choice = (learning or {}).get("choice", {})
    cutoff = config.cutoff_hz if config.cutoff_hz != "auto" else choice.get("cutoff_hz")
    decay = config.decay_from if config.decay_from != "auto" else choice.get("decay_from")
    return cutoff, decay


def make_law(
    config: CampaignConfig,
    L: control.TransferFunction,
    T: control.TransferFunction,
    learning: Mapping[str, Any] | None = None,
) -> ilc.Law:
    """The learning law the configuration names, for one finger's L and T.

    ``learning`` is the finger's stored learning design (:func:`learning_design`); its
    choice fills the settings the configuration leaves to the design ("auto"). Without
    it an "auto" setting means no D and a constant gain (used to check a configuration
    before anything is identified).
    """
    cutoff, decay = law_settings(config, learning)
    D = None if cutoff is None else ilc.lowpass(float(cutoff), config.filter_order, float(L.dt))
    if config.law == "paper":
        return ilc.LearningLaw(L, D, config.gain, decay_from=decay)
    return ilc.make_law(
        config.law,
        L,
        T,
        config.samples,
        gain=config.ptype_gain if config.law == "p-type" else config.gain,
        D=D,
        input_weight=config.input_weight,
        step_weight=config.step_weight,
    )


def learning_design(
    config: CampaignConfig, model: ModelRecord, d: youla.Design, reference: Array
) -> dict[str, Any] | None:
    """The design step of the paper's law: D and the gain schedule from the model.

    Uses the identified model, its parameter covariance and residual noise from the
    identification log (:func:`graspilc.tuning.fit_uncertainty`), judged over the
    iterations 3-6 (:data:`graspilc.tuning.DESIGN_ITERATIONS`); settings the
    configuration gives are kept and only predicted. None for the other laws.
    """
    if config.law != "paper":
        return None

    # the campaign's ARX(2, 2, nk): nk is the plant's relative degree
    unc, sigma = tuning.fit_uncertainty(
        model.u, model.y, model.theta, 2, relative_degree(d.P), d.dt, d.T
    )
    ld = tuning.design_learning(
        d.P,
        d.C,
        d.L,
        reference,
        noise_std_n=sigma,
        uncertainty=unc,
        iterations=tuning.DESIGN_ITERATIONS,  # not the plan's K: learning on another
        gain=config.gain,  # day (resume --iterations) must use the law it started with
        order=config.filter_order,
        cutoff_hz=config.cutoff_hz,
        decay_from=config.decay_from,
    )
    return ld.as_dict()


def next_feedforward(
    law: ilc.Law, guard: divergence.DivergenceGuard, uf: Array, error: Array, iteration: int = 0
) -> Array:
    """The law's update after trial ``iteration``, or the best feedforward once the guard
    has tripped."""
    if guard.tripped and guard.best_feedforward is not None:
        return guard.best_feedforward.copy()
    return law.update(uf, error, iteration)


@dataclass
class FingerPlan:
    """What one finger needs during its learning runs."""

    name: str
    index: int
    design: youla.Design
    law: ilc.Law
    pregrasp_deg: float
    """Where the finger waits before closing slowly (degrees); NaN: from open."""


def plant_delay(m: ModelRecord) -> int:
    """Samples of delay of an identified model (its relative degree: the ARX nk)."""
    return relative_degree(make_tf(m.num, m.den, m.dt))


def _design(obj: str, finger: str, m: ModelRecord, config: CampaignConfig) -> youla.Design | str:
    """The design for an identified model, or why it cannot be learned on.

    The target closed loop has the plant's own delay plus ``config.delay - 1``: with the
    default ``delay = 1`` that is the paper's target (one sample more than the ZOH's) for
    a one-sample plant, and one more sample for a plant identified with two.
    """
    model = (
        f"the identified model P = {np.round(m.num, 4).tolist()} / {np.round(m.den, 4).tolist()}"
    )
    fit = m.fit["simulation"]
    if not fit >= MIN_FIT_PERCENT:
        return (
            f"{obj}, {finger}: {model} explains the identification grasp poorly "
            f"(simulation fit {fit:.0f} % < {MIN_FIT_PERCENT:.0f} %): the force did not "
            "follow the servo (a finger at its torque limit, slipping or rolling on the "
            "object); leave the finger out of --fingers or lower its --reference-n"
        )
    T = youla.target_from_poles(config.poles, m.dt, config.delay + plant_delay(m) - 1)
    try:  # only the paper's law needs L = 1/T: the others are not blocked by its inverse
        return youla.design(make_tf(m.num, m.den, m.dt), T, invert=config.law == "paper")
    except DesignError as exc:
        return f"{obj}, {finger}: {model} (simulation fit {fit:.0f} %) gives no design: {exc}"


@dataclass(frozen=True)
class ObjectPlan:
    """What the learning runs of one object need: each finger's plan and reference."""

    name: str
    key: int
    """Seed key of the object (:func:`object_key`)."""
    plans: list[FingerPlan]
    """The fingers that learn on this object (none: every finger was refused)."""
    reference: Array  # (fingers, N)
    refused: dict[str, str]
    """By finger, why it cannot learn on this object."""


class _Tally:
    """Grasps done (or skipped on a resume) out of the campaign's total, for the display."""

    def __init__(self, callback: Progress | None, total: int):
        self.callback, self.total, self.done = callback, total, 0

    def skip(self, n: int) -> None:
        self.done += n

    def grasp(self, obj: str, run: int, iteration: int) -> None:
        self.done += 1
        if self.callback is not None:
            self.callback(obj, run, iteration, self.done, self.total)


class Sink(Protocol):
    """Where a campaign's tasks put what they did, in the order they did it."""

    def save_models(
        self, obj: str, models: dict[str, ModelRecord], refused: dict[str, str], runs: int
    ) -> None: ...

    def save_design(self, obj: str, finger: str, design: DesignRecord) -> None: ...

    def grasp(self, records: list[Iteration], guards: list[dict[str, Any]]) -> None: ...

    def skip(self, n: int) -> None: ...

    def stop(self, obj: str, run: int, reasons: dict[str, str]) -> None: ...


class StoreSink:
    """Writes into the store and counts grasps for the progress display."""

    def __init__(self, store: Store, cid: int, tally: _Tally, label: str = "") -> None:
        self.store, self.cid, self.tally, self.label, self.done = store, cid, tally, label, 0

    def save_models(
        self, obj: str, models: dict[str, ModelRecord], refused: dict[str, str], runs: int
    ) -> None:
        self.store.save_models(self.cid, obj, models, refused, runs)

    def save_design(self, obj: str, finger: str, design: DesignRecord) -> None:
        self.store.save_design(self.cid, obj, finger, design)

    def grasp(self, records: list[Iteration], guards: list[dict[str, Any]]) -> None:
        self.store.save_iterations(self.cid, records, guards)
        self.done += 1
        first = records[0]
        self.tally.grasp(self.label + first.object, first.run, first.iteration)

    def skip(self, n: int) -> None:
        self.done += n
        self.tally.skip(n)

    def stop(self, obj: str, run: int, reasons: dict[str, str]) -> None:
        for finger, why in reasons.items():
            self.store.stop_run(self.cid, obj, finger, run, why)


class Recorder:
    """Keeps a task's writes, to be replayed into a StoreSink by the store's process."""

    def __init__(self) -> None:
        self.events: list[tuple[str, tuple[Any, ...]]] = []

    def save_models(
        self, obj: str, models: dict[str, ModelRecord], refused: dict[str, str], runs: int
    ) -> None:
        self.events.append(("save_models", (obj, models, refused, runs)))

    def save_design(self, obj: str, finger: str, design: DesignRecord) -> None:
        self.events.append(("save_design", (obj, finger, design)))

    def grasp(self, records: list[Iteration], guards: list[dict[str, Any]]) -> None:
        self.events.append(("grasp", (records, guards)))

    def skip(self, n: int) -> None:
        self.events.append(("skip", (n,)))

    def stop(self, obj: str, run: int, reasons: dict[str, str]) -> None:
        self.events.append(("stop", (obj, run, reasons)))

    def replay(self, sink: Sink) -> None:
        """Make the same calls on ``sink``, in the same order."""
        for name, args in self.events:
            getattr(sink, name)(*args)


def plan_object(
    hand: Hand,
    config: CampaignConfig,
    obj: str,
    stored: Mapping[str, ModelRecord | None],
    designed: Mapping[str, bool],
    reasons: Mapping[str, str],
    sink: Sink,
) -> ObjectPlan:
    """Identify and design each finger, or reuse what this campaign already stored.

    ``stored`` has each configured finger's stored model (None if not identified yet),
    ``designed`` whether its design is stored, ``reasons`` its runs' stored stop reason;
    what is new goes to ``sink``. Fingers that cannot learn on the object (no model, a
    poor fit, no design) are refused: the refusals go with the models, in one
    transaction, as the stop reason of each of the finger's runs, and a resume refuses
    the same fingers.
    """
    fresh = all(m is None for m in stored.values())
    refused: dict[str, str] = {}
    if fresh:
        seed = trial_seed(config.seed, object_key(obj), IDENTIFICATION_KEY)
        refs = np.array([reference_n(config, obj, f) for f in config.fingers])
        found = identify(hand, [FINGERS.index(f) for f in config.fingers], config, seed, refs)
        models: dict[str, ModelRecord] = {}
        for f, m in zip(config.fingers, found, strict=True):
            if isinstance(m, str):
                refused[f] = f"{obj}, {f}: {m}"
            else:
                models[f] = m
    else:
        models = {f: m for f, m in stored.items() if m is not None}
        for f in config.fingers:
            if f not in models:
                refused[f] = reasons.get(f, "").removeprefix(REFUSED)
    designs = {}
    for f, m in models.items():
        d = _design(obj, f, m, config)
        if isinstance(d, str):
            refused[f] = d
        else:
            designs[f] = d
    if fresh:
        why = {f: REFUSED + refused[f] for f in config.fingers if f in refused}
        sink.save_models(obj, models, why, config.runs)
    plans = []
    for f, d in designs.items():
        # deterministic from the stored model, so a resume designs the same law again
        r_f = loop.force_reference(
            reference_n(config, obj, f),
            config.samples,
            hand.period_s,
            config.rise_s,
            config.contact_threshold_n,
        )
        learning = learning_design(config, models[f], d, r_f)
        if not designed[f]:
            checks = d.as_dict()["checks"] | ({} if learning is None else {"learning": learning})
            sink.save_design(
                obj,
                f,
                DesignRecord(
                    parts(d.Q)[:2],
                    parts(d.C)[:2],
                    parts(d.L)[:2],
                    parts(d.T)[:2],
                    d.dt,
                    checks,
                ),
            )
        contact = models[f].contact_deg
        pregrasp = max(contact - loop.PREGRASP_MARGIN_DEG, hand.limits.open_deg)
        law = make_law(config, d.L, d.T, learning)
        plans.append(FingerPlan(f, FINGERS.index(f), d, law, pregrasp))
    r = np.array(
        [
            loop.force_reference(
                reference_n(config, obj, p.name),
                config.samples,
                hand.period_s,
                config.rise_s,
                config.contact_threshold_n,
            )
            for p in plans
        ]
    )
    return ObjectPlan(obj, object_key(obj), plans, r, refused)


def learn(
    hand: Hand,
    config: CampaignConfig,
    plan: ObjectPlan,
    run: int,
    states: Sequence[RunState | None],
    sink: Sink,
) -> None:
    """One learning run of K+1 grasps from zero feedforward, continued where it stopped.

    ``states`` holds each finger's stored run state (all None for a new run); every grasp,
    skip and stop goes to ``sink``.
    """
    plans, k_last = plan.plans, config.iterations
    uf = np.zeros((len(plans), config.samples))
    growth = float("inf") if config.divergence_growth is None else config.divergence_growth
    guards = [divergence.DivergenceGuard(growth=growth) for _ in plans]
    norms: list[list[float]] = [[] for _ in plans]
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
            guards[i] = divergence.DivergenceGuard.from_dict(guard_state)
            if s.feedforward is not None and s.error is not None:
                uf[i] = next_feedforward(
                    plans[i].law, guards[i], s.feedforward, s.error, s.memory_iteration or 0
                )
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
        records, guard_states = [], []
        for i, p in enumerate(plans):
            if log.ok:
                norm = float(np.linalg.norm(log.error_n[i]))
                guards[i].observe(norm, uf[i])
                norms[i].append(norm)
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
            guard_states.append(guards[i].to_dict() | {"norms": norms[i]})
        sink.grasp(records, guard_states)
        if log.ok:
            failed_in_a_row = 0
            for i, p in enumerate(plans):
                uf[i] = next_feedforward(p.law, guards[i], uf[i], log.error_n[i], j)
        else:  # never learn from a damaged grasp: the next one reuses uf
            failed_in_a_row += 1
        why = _should_stop(config, guards, norms, failed_in_a_row)
        if why and j < k_last:
            stop(why)
            sink.skip(k_last - j)
            return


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


# --- running campaigns: in this process, or as tasks on a pool --------------------------


@dataclass(frozen=True)
class Job:
    """A stored campaign to run (or continue); ``label`` prefixes its progress lines."""

    cid: int
    config: CampaignConfig
    label: str = ""

    @property
    def grasps(self) -> int:
        """Grasps of the whole campaign (done, skipped or to do)."""
        c = self.config
        return len(c.objects) * c.runs * (c.iterations + 1)


@dataclass
class TaskResult:
    """What a task on a pool did: its writes, its value, and the error that ended it."""

    events: Recorder
    plan: ObjectPlan | None = None
    error: Exception | None = None


def plan_task(
    config: CampaignConfig, obj: str, stored: _Stored, hand_factory: HandFactory
) -> TaskResult:
    """:func:`plan_object` on a hand of its own, its writes recorded (a pool's task)."""
    events = Recorder()
    try:
        with hand_factory(config, obj) as hand:
            return TaskResult(events, plan_object(hand, config, obj, *stored, events))
    except Exception as exc:  # replayed and raised in order by the store's process
        return TaskResult(events, None, exc)


def run_task(
    config: CampaignConfig,
    plan: ObjectPlan,
    run: int,
    states: Sequence[RunState | None],
    hand_factory: HandFactory,
) -> TaskResult:
    """:func:`learn` on a hand of its own, its writes recorded (a pool's task)."""
    events = Recorder()
    try:
        with hand_factory(config, plan.name) as hand:
            learn(hand, config, plan, run, states, events)
        return TaskResult(events)
    except Exception as exc:
        return TaskResult(events, None, exc)


_Stored = tuple[dict[str, ModelRecord | None], dict[str, bool], dict[str, str]]


def _stored(store: Store, job: Job, obj: str) -> _Stored:
    """What :func:`plan_object` reads from the store: models, designs, runs' stop reasons."""
    fingers = job.config.fingers
    return (
        {f: store.model(job.cid, obj, f) for f in fingers},
        {f: store.design(job.cid, obj, f) is not None for f in fingers},
        {r.finger: r.stop_reason or "" for r in store.runs(job.cid) if r.object == obj},
    )


def _nothing_learns(plans: Sequence[ObjectPlan]) -> DesignError | None:
    """The error of a campaign where every finger was refused on every object, or None."""
    if any(p.plans for p in plans):
        return None
    reasons = [why for p in plans for why in p.refused.values()]
    return DesignError("no finger could learn on any object:\n  " + "\n  ".join(reasons))


def _states(store: Store, job: Job, plan: ObjectPlan, run: int) -> list[RunState | None]:
    return [store.run_state(job.cid, plan.name, p.name, run) for p in plan.plans]


def _ended(store: Store, job: Job, exc: BaseException) -> str:
    """Record how a campaign ended on ``exc``; returns the message.

    Ctrl+C, a lost hand and a store that cannot be written (a full disk) interrupt it:
    it resumes where it stopped. If even the status cannot be written, it stays.
    """
    lost = isinstance(exc, KeyboardInterrupt | HandError | StoreError)
    with suppress(StoreError):  # the store refuses writes (a full disk): the grasps are intact
        store.set_status(job.cid, "interrupted" if lost else "failed")
    return str(exc) or type(exc).__name__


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
    tally = _Tally(progress, sum(j.grasps for j in jobs))
    with ExitStack() as held:  # one process runs a campaign: a second one is refused
        for job in jobs:
            held.enter_context(store.hold(job.cid))
        if pool is None:
            return _execute_here(store, jobs, tally, hand_factory, keep_going)
        return _Scheduler(store, jobs, tally, hand_factory, pool, keep_going).run()


def _execute_here(
    store: Store, jobs: Sequence[Job], tally: _Tally, hand_factory: HandFactory, keep_going: bool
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
                    plan = plan_object(hand, job.config, obj, *_stored(store, job, obj), sink)
                    plans.append(plan)
                    if not plan.plans:  # every finger refused: nothing to learn on it
                        sink.skip(job.config.runs * (job.config.iterations + 1))
                        continue
                    for run in range(job.config.runs):
                        learn(hand, job.config, plan, run, _states(store, job, plan, run), sink)
            error = _nothing_learns(plans)
            if error is not None:
                raise error
            store.set_status(job.cid, "finished")
        except BaseException as exc:
            message = _ended(store, job, exc)
            if not (keep_going and isinstance(exc, GraspilcError)):
                raise
            failed[job.cid] = message
            tally.skip(job.grasps - sink.done)
    return failed


@dataclass(eq=False)
class _Step:
    """One task of a campaign on a pool: an object's plan (run None) or a learning run."""

    job: Job
    obj_index: int
    run: int | None
    future: Future[TaskResult] | None = None

    @property
    def obj(self) -> str:
        return self.job.config.objects[self.obj_index]

    @property
    def key(self) -> tuple[int, int]:
        return self.job.cid, self.obj_index


class _Scheduler:
    """Submits the tasks of several campaigns and consumes them in serial order.

    A plan needs nothing and is submitted early; a run is submitted once its object's plan
    is known. Beyond the task at the head of the serial order, at most ``window`` tasks are
    submitted and not yet consumed: that bounds what waits in memory for a slow head.
    """

    def __init__(
        self,
        store: Store,
        jobs: Sequence[Job],
        tally: _Tally,
        hand_factory: HandFactory,
        pool: Pool,
        keep_going: bool,
    ) -> None:
        self.store, self.pool = store, pool
        self.hand_factory, self.keep_going = hand_factory, keep_going
        self.jobs = list(jobs)
        self.steps = [
            _Step(job, oi, run)
            for job in jobs
            for oi in range(len(job.config.objects))
            for run in (None, *range(job.config.runs))
        ]
        self.waiting = list(self.steps)  # not submitted yet, in serial order
        self.outstanding: set[Future[TaskResult]] = set()
        self.plans: dict[tuple[int, int], ObjectPlan | None] = {}  # None: the plan failed
        self.plan_futures: dict[tuple[int, int], Future[TaskResult]] = {}  # not known yet
        self.sinks = {job.cid: StoreSink(store, job.cid, tally, job.label) for job in jobs}
        self.failed: dict[int, str] = {}
        self.window = 4 * pool.slots

    def run(self) -> dict[int, str]:
        """Run every job; returns the failed ones' messages (with ``keep_going``)."""
        for job in self.jobs:
            self.store.set_status(job.cid, "running")
        try:
            for i, step in enumerate(self.steps):
                job = step.job
                if job.cid in self.failed:
                    continue
                if step.run is None or self._learns(step):
                    self._consume(step)
                last = i + 1 == len(self.steps) or self.steps[i + 1].job is not job
                if last and job.cid not in self.failed:
                    error = _nothing_learns(
                        [self._plan(job, k) for k in range(len(job.config.objects))]
                    )
                    if error is not None:
                        self._failed(step, error)
                    else:
                        self.store.set_status(job.cid, "finished")
        except BaseException as exc:
            for f in self.outstanding:
                f.cancel()
            for job in self.jobs:
                if self.store.campaign(job.cid).status == "running":
                    _ended(self.store, job, exc)
            raise
        return self.failed

    def _consume(self, step: _Step) -> None:
        """Wait for the head step (submitting what becomes ready), then store what it did."""
        self._submit()
        assert step.future is not None  # the head's input is always known
        while not step.future.done():
            wait({step.future, *self.plan_futures.values()}, return_when=FIRST_COMPLETED)
            self._submit()
        result = step.future.result()  # a lost worker or a task that did not pickle raises
        self.outstanding.discard(step.future)
        step.future = None  # let the result go once it is stored
        if step.run is None:
            self.plans[step.key] = result.plan
            self.plan_futures.pop(step.key, None)
        sink = self.sinks[step.job.cid]
        result.events.replay(sink)
        if result.error is not None:
            self._failed(step, result.error)
        elif step.run is None and result.plan is not None and not result.plan.plans:
            sink.skip(step.job.config.runs * (step.job.config.iterations + 1))

    def _plan(self, job: Job, obj_index: int) -> ObjectPlan:
        plan = self.plans[job.cid, obj_index]
        assert plan is not None  # a failed plan fails its campaign before this is asked
        return plan

    def _learns(self, step: _Step) -> bool:
        """Whether a run step has fingers to learn with (its plan is known by now)."""
        return bool(self._plan(step.job, step.obj_index).plans)

    def _failed(self, step: _Step, error: Exception) -> None:
        """A campaign ended on ``error``: raise it, or record it and drop its tasks."""
        job, sink = step.job, self.sinks[step.job.cid]
        message = _ended(self.store, job, error)
        if not (self.keep_going and isinstance(error, GraspilcError)):
            raise error
        self.failed[job.cid] = message
        sink.tally.skip(job.grasps - sink.done)
        for s in self.steps:
            if s.job is job and s.future is not None:
                s.future.cancel()
                self.outstanding.discard(s.future)
                s.future = None

    def _submit(self) -> None:
        """Submit, in serial order, the waiting steps whose input is known."""
        for key, f in list(self.plan_futures.items()):  # plans done: their runs can go
            if f.done():
                self.plans[key] = f.result().plan
                del self.plan_futures[key]
        keep: list[_Step] = []
        for i, step in enumerate(self.waiting):
            if len(self.outstanding) >= self.window and i > 0:
                keep += self.waiting[i:]
                break
            if step.job.cid in self.failed:
                continue
            if step.run is None:
                step.future = self.plan_futures[step.key] = self._task(step)
            elif step.key not in self.plans:
                keep.append(step)  # its object's plan is not known yet
                continue
            elif self.plans[step.key] is None or not self._learns(step):
                continue  # its object's plan failed or refused every finger: it never runs
            else:
                step.future = self._task(step)
            self.outstanding.add(step.future)
        self.waiting = keep

    def _task(self, step: _Step) -> Future[TaskResult]:
        job, submit = step.job, self.pool.executor.submit
        if step.run is None:
            stored = _stored(self.store, job, step.obj)
            return submit(plan_task, job.config, step.obj, stored, self.hand_factory)
        plan = self._plan(job, step.obj_index)
        states = _states(self.store, job, plan, step.run)
        return submit(run_task, job.config, plan, step.run, states, self.hand_factory)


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
    with store.hold(cid):  # a campaign another process runs is refused before any write
        if changes:
            store.set_config(cid, config.model_dump())
        execute(store, cid, config, progress, hand_factory, pool)
    return config


MEASURED_OVER_PREDICTED = 1.5
"""The measured converged error may exceed the design's prediction by this factor before
the user is warned: the prediction assumes a linear hand with the identified noise."""


def learning_warnings(
    iterations: Sequence[Mapping[str, Any]], learning: Mapping[str, Any] | None
) -> list[str]:
    """What the user must hear about one finger's learning: an unacceptable design, the
    error ending above iteration 0, or a converged error above the design's prediction."""
    out = []
    if learning is not None and learning.get("warning"):
        out.append(str(learning["warning"]))
    means = [float(it["error_norm_mean"]) for it in iterations if it["runs"]]
    if len(means) > 1 and means[-1] > means[0]:
        out.append(
            f"the error ends above iteration 0 ({means[-1]:.3g} N vs {means[0]:.3g} N): "
            "learning made it worse; lower --gain or give a --cutoff-hz"
        )
    lo, hi = 3, tuning.DESIGN_ITERATIONS
    late = [float(it["error_norm_mean"]) for it in iterations if lo <= it["index"] <= hi]
    if learning is not None and late:
        predicted = float(learning["choice"]["predicted_converged_n"])
        measured = float(np.mean(late))
        if measured > MEASURED_OVER_PREDICTED * predicted:
            out.append(
                f"the measured converged error {measured:.3g} N (iterations {lo}-{hi}) is "
                f"above {MEASURED_OVER_PREDICTED:g}x the design's prediction {predicted:.3g} N: "
                "the hand differs from the identified model more than its uncertainty says "
                "(identify again, or check `graspilc floor` for what is achievable)"
            )
    return out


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
    for name, o in objects.items():
        for f, entry in o["fingers"].items():
            m = store.model(cid, name, f)
            entry["fit_percent"] = None if m is None else m.fit.get("simulation")
            entry["delay_samples"] = None if m is None else plant_delay(m)
            d = store.design(cid, name, f)
            entry["learning"] = None if d is None else d.checks.get("learning")
            entry["warnings"] = learning_warnings(entry["iterations"], entry["learning"])
        first = next((f for f in info.config["fingers"] if f in o["fingers"]), None)
        o["iterations"] = o["fingers"][first]["iterations"] if first else []
    return {"campaign": cid, "status": info.status, "objects": objects}
