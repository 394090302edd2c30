"""Monte Carlo learning studies on the model-based hand.

:func:`study` designs the paper's loop for a plant, builds a law, and runs it on a
batch of identified-model hands (:class:`~graspilc.hands.lti.LtiHandBatch`), each with
its own plant gain error and sensor noise (:func:`monte_carlo`), next to what the lifted
analysis and :func:`graspilc.convergence.predict` expect. It drives hands, so it sits above the
laws, the hands and the loop.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import control
import numpy as np
import numpy.typing as npt

from graspilc import divergence, lti
from graspilc.convergence import (
    ConvergenceAnalysis,
    Prediction,
    analyze,
    closed_loop,
    predict,
    scaled_plant,
)
from graspilc.divergence import DivergenceGuard
from graspilc.errors import DataError
from graspilc.hands.lti import CONTACT_DEG, DEFAULT_LIMITS, LtiHandBatch
from graspilc.ilc import ConstrainedLaw, Law, LawName, lowpass, make_law
from graspilc.objects import RISE_S, force_reference
from graspilc.youla import Design, closed_loop_maps, design, target_from_poles

__all__ = ["StudyResult", "cancelled_light_poles", "model_hand_check", "monte_carlo", "study"]

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class StudyResult:
    """A Monte Carlo learning study on the model-based hand.

    Attributes
    ----------
    error_norms : ndarray, shape (runs, iterations + 1)
        2-norm of ``r - y`` of every trial (N); column 0 is feedback alone.
    predicted_error_norms : ndarray, shape (iterations + 1,)
        Expected error norm from :func:`graspilc.convergence.predict` at the nominal gain,
        the gain schedule and the sensor noise included (N).
    analysis : ConvergenceAnalysis
        Of the law on the loop with the nominal plant gain.
    plant_gains : ndarray, shape (runs,)
        Multiplier on the plant of each run.
    faulted : ndarray of bool, shape (runs, iterations + 1)
        Trials with a fault (not learned from).
    guard_tripped : ndarray of bool, shape (runs,)
        Runs whose divergence guard stopped learning.
    """

    error_norms: Array
    predicted_error_norms: Array
    analysis: ConvergenceAnalysis
    plant_gains: Array
    faulted: npt.NDArray[np.bool_]
    guard_tripped: npt.NDArray[np.bool_]
    learning: dict[str, Any] | None = None
    """The learning design the law came from (:mod:`graspilc.tuning`), if any."""
    causes: tuple[str, ...] = ()
    """What in the plant and in the trials the linear prediction leaves out, named (see
    :func:`study` and :func:`graspilc.divergence.named_causes`)."""
    guard_reasons: tuple[str, ...] = ()
    """Why each stopped run's guard tripped."""

    def warnings(self) -> list[str]:
        """What the user must hear: the measured error above the prediction or above
        iteration 0, and a learning setting that fails the design's tests."""
        mean = self.error_norms.mean(axis=0)
        std = self.error_norms.std(axis=0)
        out = []
        if self.learning is not None and self.learning.get("warning"):
            out.append(str(self.learning["warning"]))
        last = mean.size - 1
        runs = self.error_norms.shape[0]
        # the runs' own spread: a last trial within noise of the first is not worse
        if last > 0 and mean[last] > mean[0] + 3.0 * np.hypot(std[0], std[last]) / np.sqrt(runs):
            out.append(
                f"the error ends above iteration 0 ({mean[last]:.3g} N at iteration {last} vs "
                f"{mean[0]:.3g} N): learning made it worse; lower the gain or add a D"
            )
        if self.guard_reasons:
            out.append(
                f"the divergence guard stopped learning on {len(self.guard_reasons)} of {runs} "
                f"runs, which keep their best feedforward (the first: {self.guard_reasons[0]})"
            )
        # a prediction is an expectation over runs: allow 3 standard errors and 25 %
        slack = 3.0 * std / np.sqrt(runs)
        above = np.flatnonzero(mean > 1.25 * self.predicted_error_norms + slack)
        if above.size:
            j = int(above[0])
            why = "; ".join(self.causes) or (
                "servo steps, limits, the force reflex, or a plant error beyond the stated one"
            )
            out.append(
                f"the measured error rises above the prediction from iteration {j} "
                f"({mean[j]:.3g} N vs {self.predicted_error_norms[j]:.3g} N predicted): the "
                f"hand differs from the model more than the design assumed: {why}"
            )
        faults = int(self.faulted.sum())
        if faults:
            out.append(
                f"the force reflex or another fault spoiled {faults} of {self.faulted.size} "
                "trials, which are not learned from"
            )
        return out

    def as_dict(self) -> dict[str, Any]:
        """The study's JSON form (iterations with mean and spread, analysis)."""
        mean = self.error_norms.mean(axis=0)
        std = self.error_norms.std(axis=0)
        return {
            "iterations": [
                {
                    "index": j,
                    "error_norm_mean": float(mean[j]),
                    "error_norm_std": float(std[j]),
                    "predicted_error_norm": float(self.predicted_error_norms[j]),
                    "faulted_runs": int(self.faulted[:, j].sum()),
                }
                for j in range(mean.size)
            ],
            "analysis": self.analysis.as_dict(),
            "guard_tripped_runs": int(self.guard_tripped.sum()),
            "learning": self.learning,
            "warnings": self.warnings(),
        }


def monte_carlo(
    P: control.TransferFunction,
    C: control.TransferFunction,
    law: Law,
    reference_n: npt.ArrayLike,
    *,
    runs: int = 10,
    iterations: int = 10,
    seed: int = 0,
    plant_gain: float = 1.0,
    plant_error: float = 0.0,
    guard: DivergenceGuard | None = None,
    **hand_options: Any,
) -> StudyResult:
    """Run ``runs`` learning runs of ``iterations`` updates on model-based hands at once.

    Parameters
    ----------
    P, C : control.TransferFunction
        Nominal plant of the hand and the feedback controller.
    law : Law
        Learning law (shared by every run; it has no state).
    reference_n : array_like, shape (N,)
        Force reference (N).
    runs, iterations : int
        Learning runs, and updates per run (each run has ``iterations + 1`` trials).
    seed : int
        Seeds everything: the runs' plant gains and each run's sensor noise.
    plant_gain : float
        Fixed multiplier on the plant for every run (1 = exact model).
    plant_error : float
        Gain spread across runs: run i's multiplier is
        ``plant_gain · (1 + U(-plant_error, plant_error))`` (0.3 = ±30 %).
    guard : DivergenceGuard, optional
        Template: each run gets its own guard with these settings.
    **hand_options
        Keyword arguments of :class:`~graspilc.hands.lti.LtiHandBatch` (noise_std_n,
        contact_deg, servo_resolution_deg, limits, sensor, drift_n_per_trial).
    """
    if runs < 1 or iterations < 0:
        raise DataError(f"expected runs >= 1 and iterations >= 0, found {runs}, {iterations}")
    if not 0.0 <= plant_error < 1.0:
        raise DataError(f"expected a plant gain spread in [0, 1), found {plant_error}")
    r = np.asarray(reference_n, dtype=float)
    n = r.size
    ss = np.random.SeedSequence(seed)
    gain_seq, hand_seq = ss.spawn(2)
    spread = np.random.default_rng(gain_seq).uniform(-plant_error, plant_error, runs)
    gains = plant_gain * (1.0 + spread) if plant_error > 0 else np.full(runs, float(plant_gain))
    hands = LtiHandBatch(P, hand_seq.spawn(runs), plant_gain_error=gains, **hand_options)
    # as a campaign (graspilc.learning_run): a guard per run, which also halves the step
    # after a reflex trip (the model hand's only fault); without ``guard`` it never stops
    template = guard or DivergenceGuard(growth=math.inf)
    guards = [DivergenceGuard(template.growth, template.patience) for _ in range(runs)]
    uf = np.zeros((runs, n))
    memory_uf, memory_e = np.zeros((runs, n)), np.zeros((runs, n))
    memory_j = np.full(runs, -1)  # the last good trial of each run (-1: none yet)
    norms = np.empty((runs, iterations + 1))
    faulted = np.zeros((runs, iterations + 1), dtype=bool)
    learning = np.ones(runs, dtype=bool)
    first_error: Array | None = None
    forces: list[Array] = []
    servos: list[Array] = []
    for j in range(iterations + 1):
        trial = hands.run_trial(C, r, uf)
        forces.extend(trial.force_n[trial.ok])
        servos.extend(trial.servo_deg[trial.ok])
        norms[:, j] = np.linalg.norm(trial.error_n, axis=1)
        if j == 0 and trial.ok.any():
            first_error = trial.error_n[trial.ok]
        faulted[:, j] = ~trial.ok
        for i in np.flatnonzero(learning & trial.ok):  # as a campaign: faulted trials
            if not guards[i].observe(norms[i, j], uf[i]):  # are not evidence
                learning[i] = False
                uf[i] = guards[i].best_feedforward
        if j == iterations:
            break
        for i in np.flatnonzero(learning & ~trial.ok & (memory_j >= 0)):
            guards[i].back_off()
        good = learning & trial.ok
        memory_uf[good], memory_e[good], memory_j[good] = uf[good], trial.error_n[good], j
        go = learning & (memory_j >= 0)
        for m in np.unique(memory_j[go]):  # one batched update per memory iteration
            rows = np.flatnonzero(go & (memory_j == m))
            nxt = law.update(memory_uf[rows], memory_e[rows], int(m))
            for k, i in enumerate(rows):
                uf[i] = guards[i].step(memory_uf[i], nxt[k])
    loop_ = closed_loop(P, C, plant_gain)
    # the prediction is linear: inside the hand's limits a projected law is its inner law
    linear = law.law if isinstance(law, ConstrainedLaw) else law
    analysis = analyze(linear, loop_, n)
    noise = float(hand_options.get("noise_std_n", 0.0))
    # from the measured first trial: the approach leaves the hand at contact with some
    # force and servo state, which (I - T) r alone does not describe
    e0 = first_error.mean(axis=0) if first_error is not None else None
    step = float(hand_options.get("servo_resolution_deg", hands.servo_resolution_deg))
    ps = lti.make_tf(*closed_loop_maps(scaled_plant(P, plant_gain), C)["PS"], float(P.dt))
    pred = predict(
        linear,
        loop_,
        r,
        iterations,
        noise,
        initial_error=e0,
        input_noise=([ps], step / math.sqrt(12)),
    )
    assert isinstance(pred, Prediction)
    limits = hand_options.get("limits", DEFAULT_LIMITS)
    causes = divergence.named_causes(
        forces,
        servos,
        norms.mean(axis=0),
        ["faults: FORCE_LIMIT"] * int(faulted.sum()),  # the only fault the model hand has
        limits.max_deg - float(np.min(hands.contact_deg)),
    )
    return StudyResult(
        norms,
        pred.error_norms,
        analysis,
        gains,
        faulted,
        ~learning,
        causes=tuple(causes),
        guard_reasons=tuple(g.reason for g in guards if g.tripped),
    )


def study(
    plant_num: Sequence[float] = (0.7902, 0.6208),
    plant_den: Sequence[float] = (1.0, -0.9748, 0.3442),
    dt: float = 0.0568,
    poles_s: Sequence[complex] = (-3.0, -3.0),
    delay: int = 1,
    law: LawName = "paper",
    gain: float = 1.0,
    cutoff_hz: float | None | str = "auto",
    order: int = 2,
    n_samples: int = 90,
    reference_n: float = 10.0,
    runs: int = 10,
    iterations: int = 10,
    seed: int = 0,
    noise_std_n: float = 0.05,
    plant_error: float = 0.0,
    plant_gain: float = 1.0,
    use_guard: bool = True,
    constrained: bool = True,
    input_weight: float = 0.0,
    step_weight: float = 1e-3,
    servo_resolution_deg: float = 0.1,
    rise_s: float = RISE_S,
    decay_from: int | None | str = "auto",
    gain_error: float | None = None,
    inverse: str = "auto",
    effort_price: float | None = None,
) -> StudyResult:
    """A learning study from plain numbers: design, law, Monte Carlo on the model hand.

    The reference rises to ``reference_n`` in ``rise_s`` as in a campaign
    (:func:`graspilc.loop.force_reference`; 0 for the paper's step from sample 0).
    The hand has its default realism (servo steps of ``servo_resolution_deg``, slew and
    range limits, the force reflex, the FSR path and its ADC) plus ``noise_std_n``; see
    :func:`monte_carlo` for the gains.

    For the paper's law, D's cutoff and the gain schedule left at "auto" are designed
    from the model (:func:`graspilc.tuning.design_learning`) with the noise
    ``noise_std_n`` and a stated gain error ``gain_error`` (default: the larger of
    ``plant_error`` and 0.3, and of ``|plant_gain - 1|``); the other laws take D and γ
    as given ("auto" meaning no D) and use T as a model only, so a plant zero outside the
    unit circle is kept in T (:func:`graspilc.youla.design` with ``invert=False``).
    ``inverse`` and ``effort_price`` go to the learning design (None: its default).

    As a campaign's defaults, each run has the divergence guard (``use_guard``), which
    also halves the step after the force reflex tripped, and every update is projected onto the
    hand's limits (``constrained``: :func:`graspilc.planning.constrained`).
    """
    P = lti.make_tf(plant_num, plant_den, dt)
    # only 1/T itself needs the plant invertible: the zero-phase inverse takes T keeping a zero
    invert = law == "paper" and inverse == "exact"
    d = design(P, target_from_poles(poles_s, dt, delay), invert=invert)
    r = force_reference(reference_n, n_samples, dt, rise_s)
    learning = None
    if law == "paper":
        from graspilc import tuning

        stated = max(plant_error, 0.3, abs(plant_gain - 1.0)) if gain_error is None else gain_error
        ld = tuning.design_learning(
            d.P,
            d.C,
            d.L,
            r,
            noise_std_n=noise_std_n,
            uncertainty=tuning.stated_uncertainty(min(stated, 0.95)),
            iterations=max(iterations, 1),
            gain=gain,
            order=order,
            cutoff_hz=cutoff_hz,
            decay_from=decay_from,
            converged_from=min(3, iterations),
            inverse=inverse,
            effort_price=tuning.EFFORT_PRICE if effort_price is None else effort_price,
        )
        the_law: Law = ld.law(d.L)
        learning = ld.as_dict()
    else:
        cut = None if cutoff_hz in (None, "auto") else float(cutoff_hz)
        D = None if cut is None else lowpass(cut, order, dt)
        the_law = make_law(
            law,
            d.L,
            d.T,
            n_samples,
            gain=gain,
            D=D,
            input_weight=input_weight,
            step_weight=step_weight,
        )
    if constrained:
        from graspilc.planning import constrained as within_limits

        the_law = within_limits(the_law, d, r, DEFAULT_LIMITS, CONTACT_DEG)
    result = monte_carlo(
        d.P,
        d.C,
        the_law,
        r,
        runs=runs,
        iterations=iterations,
        seed=seed,
        plant_gain=plant_gain,
        plant_error=plant_error,
        guard=DivergenceGuard(growth=_campaign_growth()) if use_guard else None,
        noise_std_n=noise_std_n,
        servo_resolution_deg=servo_resolution_deg,
    )
    causes = (*plant_causes(d, servo_resolution_deg), *result.causes)
    return replace(result, learning=learning, causes=causes)


MODEL_HAND_RUNS = 4
"""Runs per plant gain of :func:`model_hand_check`."""


def model_hand_check(
    d: Design,
    law: Law,
    reference: npt.ArrayLike,
    gain_error: float,
    iterations: int,
    noise_std_n: float,
    converged_from: int = 3,
    servo_resolution_deg: float = 0.1,
    seed: int = 0,
) -> dict[str, Any]:
    """The learning design tried on the model-based hand, where the linear prediction
    leaves things out: servo steps, the hand's limits and reflex, contact detection.

    :data:`MODEL_HAND_RUNS` runs of the design's law (projected onto the hand's limits,
    with the campaign's guard) at the plant gains ``1, 1 - gain_error, 1 + gain_error``;
    per gain the simulated and the linearly predicted converged error (mean of
    iterations ``converged_from``..K, both from the simulated first grasp), and a warning
    naming the causes where the simulation is above 1.25x the prediction.
    """
    from graspilc.planning import constrained as within_limits

    r = np.asarray(reference, dtype=float)
    limited = within_limits(law, d, r, DEFAULT_LIMITS, CONTACT_DEG)
    rows: list[dict[str, Any]] = []
    for g in dict.fromkeys((1.0, 1.0 - gain_error, 1.0 + gain_error)):
        res = monte_carlo(
            d.P,
            d.C,
            limited,
            r,
            runs=MODEL_HAND_RUNS,
            iterations=iterations,
            seed=seed,
            plant_gain=g,
            guard=DivergenceGuard(growth=_campaign_growth()),
            noise_std_n=noise_std_n,
            servo_resolution_deg=servo_resolution_deg,
        )
        mean = res.error_norms.mean(axis=0)
        k = min(converged_from, iterations)
        rows.append(
            {
                "plant_gain": g,
                "simulated_initial_n": float(mean[0]),
                "simulated_converged_n": float(mean[k:].mean()),
                "predicted_converged_n": float(res.predicted_error_norms[k:].mean()),
                "faulted_trials": int(res.faulted.sum()),
                "guard_stopped_runs": int(res.guard_tripped.sum()),
                "causes": list(res.causes),
            }
        )
    plant = plant_causes(d, servo_resolution_deg)
    off = [x for x in rows if x["simulated_converged_n"] > 1.25 * x["predicted_converged_n"]]
    warning = None
    if off:
        worst = max(off, key=lambda x: x["simulated_converged_n"] / x["predicted_converged_n"])
        sim, lin = worst["simulated_converged_n"], worst["predicted_converged_n"]
        warning = (
            f"on the model-based hand the design converges to {sim:.3g} N at plant gain "
            f"{worst['plant_gain']:.2g}, {sim / lin:.1f}x its linear prediction ({lin:.3g} N): "
            + (
                "; ".join([*plant, *worst["causes"]])
                or "servo steps, limits or the reflex, which the prediction leaves out"
            )
        )
    return {"runs": MODEL_HAND_RUNS, "plants": rows, "plant_causes": plant, "warning": warning}


def _campaign_growth() -> float:
    """The divergence guard's growth of a campaign's defaults (``divergence_growth``)."""
    from graspilc.config import CampaignConfig

    growth = CampaignConfig.model_fields["divergence_growth"].default
    assert isinstance(growth, float)
    return growth


RINGING_POLE = 0.9
"""A pole of C with a negative real part beyond this radius rings at the Nyquist frequency."""
STEP_FORCE_N = 0.5
"""Force of one servo step (N) above which the quantization is named."""
LIGHT_DAMPING = 0.5
"""A plant pole with a damping ratio below this that C cancels is named."""


def cancelled_light_poles(P: control.TransferFunction, C: control.TransferFunction) -> list[str]:
    """The lightly damped poles of P (damping ratio below :data:`LIGHT_DAMPING`) that C
    cancels, in words: the Youla design puts the plant's poles into C's zeros, so they
    stay in the response to the start state."""
    out = []
    dt = float(P.dt)
    zeros_c = lti.roots(lti.parts(C)[0])
    for p in lti.roots(lti.parts(P)[1]):
        if p.imag < 0 or abs(p) < 1e-9 or not np.any(np.abs(zeros_c - p) < 1e-6):
            continue
        s_ = np.log(complex(p)) / dt
        zeta = -s_.real / abs(s_)
        if zeta < LIGHT_DAMPING:
            out.append(
                f"C cancels the plant's lightly damped pole at z = {np.round(p, 3)} (damping "
                f"ratio {zeta:.2f} at {abs(s_.imag) / (2 * math.pi):.2g} Hz): the start of each "
                "grasp, which contact detection makes different every time, rings with the "
                "plant's own damping, which neither C nor learning adds to"
            )
    return out


def plant_causes(d: Design, servo_resolution_deg: float) -> list[str]:
    """What in the plant the linear prediction leaves out: a servo step worth more than
    :data:`STEP_FORCE_N` of force, a controller that rings (it cancels a plant zero
    near -1), and a lightly damped plant pole that C cancels (the Youla design puts the
    plant's poles into C's zeros, so they stay in the response to the start state)."""
    out = []
    step_n = abs(lti.dc_gain(d.P)) * servo_resolution_deg
    if step_n > STEP_FORCE_N:
        out.append(
            f"one servo step ({servo_resolution_deg:g} degrees) is {step_n:.2g} N of force on "
            f"this plant (DC gain {lti.dc_gain(d.P):.3g} N/degree): the loop limit-cycles "
            "between steps, and learning cannot place the force between them"
        )
    poles = lti.roots(lti.parts(d.C)[1])
    ring = poles[(poles.real < 0) & (np.abs(poles) > RINGING_POLE)]
    if ring.size:
        out.append(
            f"C has a pole at z = {np.round(ring[0], 3)} (it cancels the plant's zero there), "
            "so its command rings at the Nyquist frequency, where the hand is not linear (no "
            "force below contact, servo steps): the linear prediction does not hold there"
        )
    out.extend(cancelled_light_poles(d.P, d.C))
    return out
