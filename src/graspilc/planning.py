"""The identification and design step of a campaign, one object at a time.

For each object, one open-loop grasp identifies every controlled finger (an ARX model
by RLS, its input delay identified too, :func:`identify`); each model gets its Youla
design Q, C, L (:func:`design_finger`), the paper's law its D and gain schedule from
the model (:func:`learning_design`), and the configuration's law is built
(:func:`make_law`). A finger whose grasp gives no usable model, a poor fit or no
design is refused for that object, with the reason. :func:`plan_object` does all of
it, or rebuilds it from what the campaign already stored, so a resume learns with the
same laws; the result is an :class:`ObjectPlan`.
"""

from __future__ import annotations

import dataclasses
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import control
import numpy as np
import numpy.typing as npt

from graspilc import carryover, ilc, loop, reidentify, sysid, tuning, youla
from graspilc.config import CampaignConfig, WarmEntry
from graspilc.errors import DesignError, HandError, IdentificationError, ReflexError
from graspilc.hands.base import FINGERS, Hand, SafetyLimits
from graspilc.library import held_force
from graspilc.lti import make_tf, parts, relative_degree
from graspilc.progress import Job, Sink
from graspilc.seeds import object_key, trial_seed
from graspilc.store import Store
from graspilc.store.records import DesignRecord, ModelRecord

__all__ = [
    "IDENT_SAMPLES",
    "MIN_FIT_PERCENT",
    "IDENT_ATTEMPTS",
    "WARN_FIT_PERCENT",
    "MAX_FAILED_IN_A_ROW",
    "IDENTIFICATION_KEY",
    "REFUSED",
    "reference_n",
    "identify",
    "law_settings",
    "make_law",
    "learning_design",
    "FORCE_MARGIN",
    "constrained",
    "FingerPlan",
    "redesigned",
    "model_track",
    "plant_delay",
    "design_finger",
    "warm_feedforward",
    "ObjectPlan",
    "plan_object",
    "StoredInputs",
    "stored_inputs",
    "nothing_learns",
]

Array = npt.NDArray[np.float64]


IDENT_SAMPLES = 150
"""Samples of the identification staircase: enough for a weak finger to reach its force
cap (about 10 degrees past contact), while a strong one holds at its cap."""
MIN_FIT_PERCENT = 20.0
"""An identified model whose simulation fit on a fresh grasp is below this is not
designed for."""
IDENT_ATTEMPTS = 3
"""Identification experiments (each a new grasp validating the model of the one before)
before a finger is refused for an object."""
WARN_FIT_PERCENT = 50.0
"""A model whose simulation fit is below this is designed for, with a warning."""
MAX_FAILED_IN_A_ROW = 3
"""A learning run stops after this many consecutive failed grasps."""
IDENTIFICATION_KEY = 1 << 20
"""Seed key of an object's identification grasp (never a run index: runs <= 1000)."""
REFUSED = "refused: "
"""Start of the stop reason stored for every run of a finger refused for an object."""


def reference_n(config: CampaignConfig, object_name: str, finger: str) -> float:
    """The configured reference, or the object's own default for this finger (N)."""
    from graspilc.objects import object_spec

    if config.reference_n is not None:
        return config.reference_n
    return object_spec(object_name).reference_n(finger)


def _grasp(
    hand: Hand,
    fingers: list[int],
    config: CampaignConfig,
    seed: int,
    reference_n: Array,
    scale: float = 1.0,
) -> tuple[tuple[Array, Array, Array], float]:
    """One identification grasp and the step scale it took; a damaged one is repeated,
    like a damaged learning grasp, with steps half as large where the force reflex
    tripped (a finger stiffer or less damped than the steps allow)."""
    for attempt in range(MAX_FAILED_IN_A_ROW):
        try:
            log = loop.identification_grasp(
                hand,
                fingers,
                trial_seed(seed, attempt),
                n_samples=IDENT_SAMPLES,
                threshold_n=config.contact_threshold_n,
                max_force_n=np.minimum(1.2 * reference_n, 0.9 * hand.limits.force_limit_n),
                scale=scale,
            )
            return log, scale
        except HandError as exc:
            if attempt == MAX_FAILED_IN_A_ROW - 1:
                raise
            if isinstance(exc, ReflexError):
                scale *= 0.5
    raise AssertionError("unreachable")


MAX_ZERO = 0.95
"""For the paper's law the identified zero is kept within this radius: L = 1/T has it as
a pole, and noise puts a zero near -1 (the plant's is at -0.79) outside the unit circle."""


def _candidate(
    u: Array, y: Array, u_val: Array, y_val: Array, dt: float, invertible: bool
) -> tuple[sysid.ArxModel, dict[str, float]] | str:
    """The output-error model of one estimation log, with its fits, or what is wrong.

    ``invertible``: the law inverts the plant (the paper's L = 1/T), so the fit keeps
    the model's zero within :data:`MAX_ZERO`.
    """
    try:
        bound = MAX_ZERO if invertible else None
        m, by_delay, _ = sysid.fit_oe_delay(u, y, 2, 2, dt=dt, max_zero=bound)
    except IdentificationError as exc:
        return str(exc)
    fit = {
        "simulation": sysid.validation_fit_percent(m, u_val, y_val),
        "estimation": m.fit_percent(u, y, "simulation"),
        "one_step": m.fit_percent(u, y, "one_step"),
    }
    fit |= {f"simulation_nk{nk}": f for nk, f in by_delay.items()}
    if not fit["simulation"] >= MIN_FIT_PERCENT:
        return (
            f"fit: the model explains a fresh grasp only {fit['simulation']:.0f} % "
            f"(< {MIN_FIT_PERCENT:.0f} %, the least a design needs): the force did not follow "
            "the servo the same way twice"
        )
    return m, fit


def _outside_zero(m: sysid.ArxModel) -> str | None:
    """Why the paper's L = 1/T cannot use a model: a zero on or outside the unit circle
    (None: every zero inside). The zero of a ``b1 z + b2`` near -1 rests on the small
    difference of two coefficients, which one staircase determines poorly: a plant zero
    at -0.79 came out at -1.03 in one of 8 experiments of the lti hand behind the board."""
    b = np.trim_zeros(m.theta[m.na :], "b")
    zeros = np.roots(b) if b.size > 1 else np.zeros(0)
    if not zeros.size or np.max(np.abs(zeros)) < 1.0:
        return None
    worst = complex(zeros[np.argmax(np.abs(zeros))])
    return (
        f"zero: the model has a zero at {sysid.format_root(worst)} (|z| = {abs(worst):.3f} "
        ">= 1), which the paper's L = 1/T cannot invert; identified again"
    )


def identify(
    hand: Hand, fingers: list[int], config: CampaignConfig, seed: int, reference_n: Array
) -> list[ModelRecord | str]:
    """The identification experiment: an output-error ARX(2, 2, nk) model per finger,
    validated on a grasp it was not fitted on, with its log.

    Attempt ``a`` fits each finger's model on grasp ``a`` (:func:`graspilc.sysid.fit_oe_delay`:
    offset and initial state estimated, the input delay nk chosen from 1 to 3 samples by
    fit, models the data do not support refitted or passed over) and validates it on grasp
    ``a + 1`` (:func:`graspilc.sysid.validation_fit_percent`), which is stored as the fit
    ``simulation``; ``estimation`` and ``one_step`` are on the estimation grasp, and
    ``simulation_nk<d>`` the fit of every delay tried. A finger whose model has a problem
    (:func:`graspilc.sysid.model_problems`, a validation fit below
    :data:`MIN_FIT_PERCENT`, for the paper's law a zero on or outside the unit circle)
    is identified again with the next grasp, up to
    :data:`IDENT_ATTEMPTS` attempts; each finger keeps its first model without a problem,
    else its first with only an outside zero (whose design is refused with the advice of
    another law), or gets the problems of every attempt as its reason.
    """
    first, scale = _grasp(hand, fingers, config, trial_seed(seed, 0), reference_n)
    grasps = [first]
    Found = tuple[sysid.ArxModel, dict[str, float], int]
    best: list[Found | None] = [None] * len(fingers)
    inverse_only: list[Found | None] = [None] * len(fingers)  # kept if nothing better
    why: list[list[str]] = [[] for _ in fingers]
    for attempt in range(IDENT_ATTEMPTS):
        if all(b is not None for b in best):
            break
        log, scale = _grasp(
            hand, fingers, config, trial_seed(seed, attempt + 1), reference_n, scale
        )
        grasps.append(log)
        (u, y, _), (u_val, y_val, _) = grasps[attempt], grasps[attempt + 1]
        for i in range(len(fingers)):
            if best[i] is not None:
                continue
            found = _candidate(u[i], y[i], u_val[i], y_val[i], hand.period_s, config.law == "paper")
            if isinstance(found, str):
                why[i].append(f"attempt {attempt + 1}: {found}")
                continue
            zero = _outside_zero(found[0]) if config.law == "paper" else None
            if zero is None:
                best[i] = (*found, attempt)
                continue
            why[i].append(f"attempt {attempt + 1}: {zero}")
            if inverse_only[i] is None:
                inverse_only[i] = (*found, attempt)
    records: list[ModelRecord | str] = []
    for i, b in enumerate(best):
        b = b or inverse_only[i]  # its design refuses it with the advice of another law
        if b is None:
            records.append(
                f"{IDENT_ATTEMPTS} identification experiments give no model a design can use "
                f"({'; '.join(why[i])}); leave the finger out of --fingers, or give it a "
                "--reference-n its staircase can rise to"
            )
            continue
        m, fit, attempt = b
        u, y, contact = grasps[attempt]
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
        inverse = (learning or {}).get("choice", {}).get("inverse", config.inverse)
        return tuning.learning_law(
            L,
            None if inverse == "auto" else inverse,
            cutoff,
            decay,
            config.gain,
            config.filter_order,
        )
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

    # the campaign's ARX(2, 2, nk): nk is the plant's relative degree; the residual is
    # taken without the log's force offset, which is no noise
    nk = relative_degree(d.P)
    arx = sysid.ArxModel(2, model.theta.size - 2, nk, d.dt, model.theta)
    offset = sysid.estimated_offset(arx, model.u, model.y)
    unc, sigma = tuning.fit_uncertainty(model.u, model.y - offset, model.theta, 2, nk, d.dt, d.T)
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
        inverse=config.inverse,
        effort_price=config.effort_price,
    )
    return ld.as_dict()


FORCE_MARGIN = 0.9
"""The learned feedforward may ask for this fraction of the board's force reflex at most."""


def constrained(
    law: ilc.Law, d: youla.Design, reference: Array, limits: SafetyLimits, contact_deg: float
) -> ilc.ConstrainedLaw:
    """``law`` with every update projected onto the hand's limits (:class:`ConstrainedLaw`):
    no command below contact nor past the servo's range, the hand's slew limit, and a
    force below :data:`FORCE_MARGIN` of its reflex.

    The design's period is the hand's; ``contact_deg`` is where the finger touches.
    """
    lim = ilc.GraspLimits(
        command_min_deg=0.0,
        command_max_deg=limits.max_deg - contact_deg,
        slew_deg=limits.max_slew_deg_per_s * d.dt,
        force_max_n=FORCE_MARGIN * limits.force_limit_n,
    )
    return ilc.ConstrainedLaw(law, d.T, d.C, tuning.command_map(d.P, d.C), reference, lim)


@dataclass
class FingerPlan:
    """What one finger needs during its learning runs."""

    name: str
    index: int
    design: youla.Design
    law: ilc.Law
    pregrasp_deg: float
    """Where the finger waits before closing slowly (degrees); NaN: from open."""
    warm: Array | None = None
    """Feedforward of every run's first grasp (N); None: zero (a cold start)."""
    learning: dict[str, Any] | None = None
    """The stored learning design the law was made with (the paper's law)."""
    contact_deg: float = 0.0
    """Servo position at contact in the identification (degrees)."""
    track: reidentify.ModelTrack | None = None
    """Where a run's model from its learning grasps starts (None: not re-identified)."""


def model_track(
    config: CampaignConfig, m: ModelRecord, d: youla.Design, learning: Mapping[str, Any] | None
) -> reidentify.ModelTrack | None:
    """The start of a run's model from its learning grasps (None: the configuration does
    not re-identify): the identified model and the design's stated gain error."""
    if not config.reidentify:
        return None
    unc = (learning or {}).get("uncertainty", {})
    gain_error = float(unc.get("gain_error", tuning.MIN_GAIN_ERROR))
    return reidentify.ModelTrack(
        np.asarray(m.theta, dtype=float),
        plant_delay(m),
        m.dt,
        tuning.bandwidth_rad_s(d.T),
        gain_error,
        staircase=(np.asarray(m.u, dtype=float), np.asarray(m.y, dtype=float)),
    )


def redesigned(
    config: CampaignConfig,
    plan: FingerPlan,
    P: control.TransferFunction,
    reference: Array,
    limits: SafetyLimits,
) -> FingerPlan:
    """``plan`` with its law redesigned for the plant ``P`` (:func:`graspilc.reidentify.
    loop_design`: the loop the run's C makes with it; D and the schedule as designed)."""
    d = reidentify.loop_design(plan.design, P)
    law = make_law(config, d.L, d.T, plan.learning)
    if config.constrained:
        law = constrained(law, d, reference, limits, plan.contact_deg)
    return dataclasses.replace(plan, design=d, law=law)


def plant_delay(m: ModelRecord) -> int:
    """Samples of delay of an identified model (its relative degree: the ARX nk)."""
    return relative_degree(make_tf(m.num, m.den, m.dt))


def design_finger(
    obj: str, finger: str, m: ModelRecord, config: CampaignConfig
) -> youla.Design | str:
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


def warm_feedforward(
    config: CampaignConfig,
    obj: str,
    finger: str,
    m: ModelRecord,
    d: youla.Design,
    law: ilc.Law,
    reference: Array,
) -> tuple[Array | None, dict[str, Any]]:
    """The first grasp's feedforward from ``config.warm_start``, and what was done.

    The entry of this finger on this object nearest in force, else the entry on the
    object whose identified model is nearest this one's (:func:`carryover.plant_distance`),
    carried to this reference by ``config.warm_carry`` (:mod:`graspilc.carryover`).
    It is used only if the design's loop predicts a first grasp better than from zero;
    the returned record says which entry, the predictions, and why not where not.
    """
    if config.warm_start is None:
        return None, {}
    mine = [e for e in config.warm_start.entries if e.finger == finger and e.dt == m.dt]
    if not mine:
        return None, {
            "used": False,
            "why": f"no entry for the {finger} at a sample period of {m.dt} s",
        }
    P = make_tf(m.num, m.den, m.dt)

    def distance(e: WarmEntry) -> float:
        return carryover.plant_distance(make_tf(e.plant_num, e.plant_den, e.dt), P)

    same = [e for e in mine if e.object == obj]
    if same:  # this object's: the nearest force, its plant's distance for the record alone
        entry = min(same, key=lambda e: abs(held_force(e) - reference[-1]))
        entry_distance = distance(entry)
    else:
        entry_distance, entry = min(((distance(e), e) for e in mine), key=lambda de: de[0])
    if config.warm_carry == "scaled":
        uf = carryover.scaled(entry.feedforward, entry.reference, reference)
    else:
        uf = carryover.through_model(law, d.T, entry.feedforward, entry.reference, reference)
    cold = carryover.predicted_error_n(d.T, reference, np.zeros_like(reference))
    warm = carryover.predicted_error_n(d.T, reference, uf)
    record: dict[str, Any] = {
        "source": entry.source,
        "object": entry.object,
        "force_n": [held_force(entry), float(reference[-1])],
        "carry": config.warm_carry,
        "plant_distance": entry_distance,
        "predicted_first_error_n": {"cold": cold, "warm": warm},
    }
    if not warm < cold:
        why = (
            f"not used: this design's model predicts a first grasp of {warm:.3g} N from it, "
            f"against {cold:.3g} N from zero"
        )
        return None, record | {"used": False, "why": why}
    return uf, record | {"used": True}


@dataclass(frozen=True)
class ObjectPlan:
    """What the learning runs of one object need: each finger's plan and reference."""

    name: str
    key: int
    """Seed key of the object (:func:`graspilc.seeds.object_key`)."""
    plans: list[FingerPlan]
    """The fingers that learn on this object (none: every finger was refused)."""
    reference: Array  # (fingers, N)
    refused: dict[str, str]
    """By finger, why it cannot learn on this object."""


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
    what is new goes to ``sink``. Fingers that cannot learn on the object (no model
    passes :func:`identify`'s checks, no design) are refused: the refusals go with the
    models, in one transaction, as the stop reason of each of the finger's runs. A resume
    identifies a finger refused for want of a model again (with new grasps: their seed
    comes from the stored refusal) and, if it now gets a model, learns with it; a finger
    refused for its design is refused again, as its stored model gives the same design.
    """
    models = {f: m for f, m in stored.items() if m is not None}
    missing = [f for f in config.fingers if f not in models]
    refused: dict[str, str] = {}
    if missing:  # never identified, or refused before: a resume tries again
        retry = "".join(reasons.get(f, "") for f in missing)  # new grasps after a refusal
        keys = (IDENTIFICATION_KEY,) + ((zlib.crc32(retry.encode()),) if retry else ())
        seed = trial_seed(config.seed, object_key(obj), *keys)
        refs = np.array([reference_n(config, obj, f) for f in missing])
        found = identify(hand, [FINGERS.index(f) for f in missing], config, seed, refs)
        new: dict[str, ModelRecord] = {}
        for f, m in zip(missing, found, strict=True):
            if isinstance(m, str):
                refused[f] = f"{obj}, {f}: {m}"
            else:
                new[f] = m
        models |= new
    designs = {}
    for f, m in models.items():
        d = design_finger(obj, f, m, config)
        if isinstance(d, str):
            refused[f] = d
        else:
            designs[f] = d
    if missing:
        why = {f: REFUSED + refused[f] for f in config.fingers if f in refused}
        sink.save_models(obj, new, why, config.runs)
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
        law = make_law(config, d.L, d.T, learning)
        warm, carry = warm_feedforward(config, obj, f, models[f], d, law, r_f)
        if not designed[f]:
            checks = d.as_dict()["checks"] | ({} if learning is None else {"learning": learning})
            checks |= {"warm_start": carry} if carry else {}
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
        if config.constrained:
            law = constrained(law, d, r_f, hand.limits, contact)
        track = model_track(config, models[f], d, learning)
        plans.append(
            FingerPlan(f, FINGERS.index(f), d, law, pregrasp, warm, learning, contact, track)
        )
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


StoredInputs = tuple[dict[str, ModelRecord | None], dict[str, bool], dict[str, str]]


def stored_inputs(store: Store, job: Job, obj: str) -> StoredInputs:
    """What :func:`plan_object` reads from the store: models, designs, runs' stop reasons."""
    fingers = job.config.fingers
    return (
        {f: store.model(job.cid, obj, f) for f in fingers},
        {f: store.design(job.cid, obj, f) is not None for f in fingers},
        {r.finger: r.stop_reason or "" for r in store.runs(job.cid) if r.object == obj},
    )


def nothing_learns(plans: Sequence[ObjectPlan]) -> DesignError | None:
    """The error of a campaign where every finger was refused on every object, or None."""
    if any(p.plans for p in plans):
        return None
    reasons = [why for p in plans for why in p.refused.values()]
    return DesignError("no finger could learn on any object:\n  " + "\n  ".join(reasons))
