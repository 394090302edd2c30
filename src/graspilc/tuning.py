"""A learning filter designed from the model: choosing D and the gain schedule.

The paper's law ``uf_j = D (uf_{j-1} + γ_j L e_{j-1})`` has two settings the model
can decide instead of a constant: the robustness filter D (a zero-phase Butterworth
cutoff, or none) and the gain schedule (γ constant, or decaying from some iteration on
so that later updates average the grasps' non-repeating error). Every candidate is
judged on what it predicts (:func:`graspilc.convergence.predict`, the code's own updates
lifted) over an uncertainty set of plants around the identified one:

- **robustness**: the monotone-convergence bound ``sup_ω |D_eff (1 - γ L T_i)|`` on
  every plant T_i of the set; its margin is ``1 -`` the worst bound;
- **converged error**: the expected error norm, bias and noise together, averaged over
  the converged iterations, on the worst plant of the set (gain extremes);
- **initial error**: the predicted error of iteration 0.

Every candidate also predicts the effort learning costs the servo: the feedforward's RMS
sample-to-sample change (N) and the servo command's (degrees, as a multiple of
iteration 0's), over the converged iterations on the nominal plant. The learning filter
is ``1/T`` or its zero-phase inverse (:func:`graspilc.ilc.zero_phase_inverse`: the zeros
of T near -1, the zero-order hold's, are not inverted, so the feedforward does not ring
at the Nyquist frequency).

The choice is made among the candidates whose margin is positive and whose converged
error is below the initial error. With effort in the criterion (the default), those with
the zero-phase inverse come first when there are any (what they leave out never reaches
the force: it is servo work alone), and among them the smoothest feedforward whose
worst-case converged error is within :data:`EFFORT_PRICE` (10 %) of their smallest; an
``effort_price`` of 1 chooses the smallest predicted error among all candidates. A
candidate that fails either test is never chosen silently: with no acceptable candidate
the result says so (``acceptable`` False, with the reason), and a setting the user forces
is reported with the same numbers and a warning.

The uncertainty set comes from the identification when it is available (the
parameter covariance ``σ_e² (ΦᵀΦ)⁻¹`` of the ARX fit: plants drawn from it, and a gain
error of two standard deviations of the plant's magnitude at the closed loop's
bandwidth, where the learning acts; not at DC, where integral action makes the loop
insensitive to the gain), else from a stated relative gain error.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import control
import numpy as np
import numpy.typing as npt

from graspilc import ilc, lti, sysid
from graspilc.convergence import closed_loop, predict, scaled_plant
from graspilc.errors import DesignError
from graspilc.youla import UNIT_CIRCLE_MARGIN

__all__ = [
    "CUTOFFS_HZ",
    "DECAY_FROM",
    "MIN_GAIN_ERROR",
    "DESIGN_ITERATIONS",
    "COVARIANCE_DRAWS",
    "EFFORT_PRICE",
    "INVERSES",
    "Uncertainty",
    "stated_uncertainty",
    "bandwidth_rad_s",
    "fit_uncertainty",
    "Candidate",
    "LearningDesign",
    "learning_law",
    "design_learning",
]

Array = npt.NDArray[np.float64]
CUTOFFS_HZ: tuple[float, ...] = (8.0, 6.0, 4.0, 3.0, 2.0, 1.5, 1.0)
"""Candidate D cutoffs (Hz), besides no D; those above 0.8 × Nyquist are skipped."""
DECAY_FROM: tuple[int, ...] = (2, 3)
"""Candidate schedules: γ for the first two (three) updates, which remove the repeatable
error, then γ/2, γ/3, ..., which average the rest."""
MIN_GAIN_ERROR = 0.1
"""Smallest relative gain error assumed, however tight the fit's covariance."""
DESIGN_ITERATIONS = 6
"""Horizon a campaign's design judges (iterations 3-6 converged): the default K, fixed,
so a campaign that learns on later keeps the law it was designed with."""
COVARIANCE_DRAWS = 12
"""Plants drawn from the parameter covariance for the robustness check."""
EFFORT_PRICE = 1.1
"""Default trade-off: the smoothest feedforward whose predicted converged error is at most
this multiple of the smallest one (among the zero-phase inverse's candidates)."""
INVERSES: tuple[str, ...] = ("exact", "zero-phase")
"""Learning filters: ``1/T``, or its zero-phase inverse (the zeros near -1 not inverted)."""


@dataclass(frozen=True)
class Uncertainty:
    """What the design assumes the true plant may be.

    Attributes
    ----------
    gain_error : float
        Relative DC-gain error: the true plant may be ``g P`` with
        ``g in [1 - gain_error, 1 + gain_error]``.
    plants : list of control.TransferFunction
        Further plants (e.g. drawn from the parameter covariance) checked for robustness.
    source : str
        Where the numbers come from (for the report).
    """

    gain_error: float
    plants: list[control.TransferFunction] = field(default_factory=list)
    source: str = "stated"


def stated_uncertainty(gain_error: float) -> Uncertainty:
    """A stated relative gain error, nothing else (for a plant given by its numbers)."""
    if not 0.0 <= gain_error < 1.0:
        raise DesignError(f"expected a relative gain error in [0, 1), found {gain_error}")
    return Uncertainty(float(gain_error), [], f"stated gain error ±{100 * gain_error:.0f} %")


def bandwidth_rad_s(target: control.TransferFunction) -> float:
    """The -3 dB bandwidth of a closed loop (rad/s; Nyquist if it never falls that far):
    where the design states the plant's gain error."""
    w = lti.nyquist_grid(float(target.dt), 400)
    mag_t = np.abs(lti.freq_response(target, w))
    below = np.flatnonzero(mag_t < mag_t[0] / math.sqrt(2.0))
    return float(w[below[0]] if below.size else w[-1])


def fit_uncertainty(
    u: npt.ArrayLike,
    y: npt.ArrayLike,
    theta: npt.ArrayLike,
    na: int,
    nk: int,
    dt: float,
    target: control.TransferFunction,
    seed: int = 0,
) -> tuple[Uncertainty, float]:
    """Uncertainty and noise from the identification log of an ARX(na, nb, nk) model.

    The parameter covariance is ``σ_e² (ΦᵀΦ)⁻¹`` (σ_e: the one-step residual std). The
    gain error is two standard deviations of ``|P(e^{jω_b})|`` over draws from it (ω_b:
    the -3 dB bandwidth of ``target``), at least :data:`MIN_GAIN_ERROR`; the robustness
    plants are stable draws.

    Parameters
    ----------
    u, y : array_like
        Identification log: servo position (degrees) and force (N).
    theta : array_like
        ``[a1 .. a_na, b1 .. b_nb]`` of the fitted model.
    na, nk : int
        Output order and input delay (nb follows from theta).
    dt : float
        Sample period (s).
    target : control.TransferFunction
        The designed closed loop T (its bandwidth is where the gain error is taken).
    seed : int
        Seed of the draws.

    Returns
    -------
    uncertainty : Uncertainty
    noise_std_n : float
        ``σ_e / |(1, a1, .., a_na)|`` (N): the noise on the force reading that would leave
        this one-step residual (sensor noise n gives ``A(q) n`` in the ARX equation);
        what the model does not explain counts as noise too, so it is an upper bound.
    """
    th0 = np.asarray(theta, dtype=float)
    nb = th0.size - na
    phi, y_next = sysid.regressors(
        np.asarray(u, dtype=float), np.asarray(y, dtype=float), na, nb, nk
    )
    resid = y_next - phi @ th0
    sigma = float(np.sqrt(resid @ resid / max(resid.size - th0.size, 1)))
    cov = sigma**2 * np.linalg.pinv(phi.T @ phi)
    rng = np.random.default_rng(seed)

    def model(th: Array) -> sysid.ArxModel:
        return sysid.ArxModel(na, nb, nk, dt, th)

    w_b = np.array([bandwidth_rad_s(target)])
    m0 = abs(complex(lti.freq_response(model(th0).tf, w_b)[0]))
    mags = []
    plants: list[control.TransferFunction] = []
    for th in rng.multivariate_normal(th0, cov, size=200, method="eigh"):
        m = model(th)
        if np.max(np.abs(np.roots(m.den))) >= 1.0:
            continue
        mags.append(abs(complex(lti.freq_response(m.tf, w_b)[0])))
        if len(plants) < COVARIANCE_DRAWS:
            plants.append(m.tf)
    spread = float(2.0 * np.std(mags) / m0) if mags and m0 else 1.0
    gain_error = min(max(spread, MIN_GAIN_ERROR), 0.9)
    source = (
        f"identification: one-step residual std {sigma:.3g} N, |P| at the "
        f"{w_b[0] / (2 * np.pi):.2g} Hz bandwidth ±{100 * spread:.0f} % "
        f"(2σ; used ±{100 * gain_error:.0f} %), "
        f"{len(plants)} plants drawn from the covariance"
    )
    return Uncertainty(gain_error, plants, source), sigma / float(np.linalg.norm([1.0, *th0[:na]]))


@dataclass(frozen=True)
class Candidate:
    """One setting of D and the schedule, with what it predicts."""

    cutoff_hz: float | None
    decay_from: int | None
    margin: float
    initial_n: float
    converged_n: float
    bias_n: float
    noise_amplification: float
    inverse: str = "exact"
    feedforward_roughness_n: float = float("nan")
    """Predicted RMS sample-to-sample change of the converged feedforward (N)."""
    command_roughness_ratio: float = float("nan")
    """Predicted RMS sample-to-sample change of the converged servo command over
    iteration 0's."""

    @property
    def acceptable(self) -> bool:
        """Monotone on every plant of the set, and ending below the initial error."""
        return self.margin > 0.0 and self.converged_n < self.initial_n

    def describe(self) -> str:
        """``D 4 Hz, γ decaying from update 2`` style text."""
        d = "no D" if self.cutoff_hz is None else f"D {self.cutoff_hz:g} Hz"
        s = "constant γ" if self.decay_from is None else f"γ decaying from update {self.decay_from}"
        inv = "L = 1/T" if self.inverse == "exact" else "zero-phase inverse of T"
        return f"{inv}, {d}, {s}"

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return {
            "cutoff_hz": self.cutoff_hz,
            "decay_from": self.decay_from,
            "margin": self.margin,
            "predicted_initial_n": self.initial_n,
            "predicted_converged_n": self.converged_n,
            "predicted_bias_n": self.bias_n,
            "noise_amplification": self.noise_amplification,
            "inverse": self.inverse,
            "predicted_feedforward_roughness_n": self.feedforward_roughness_n,
            "predicted_command_roughness_ratio": self.command_roughness_ratio,
            "acceptable": self.acceptable,
        }


@dataclass(frozen=True)
class LearningDesign:
    """The chosen D and schedule, and every candidate it was chosen from.

    Attributes
    ----------
    choice : Candidate
        The setting used (the best acceptable one, or the forced one).
    candidates : list of Candidate
        Every setting evaluated (empty when forced).
    gain : float
        γ of the first updates.
    order : int
        Order of D.
    noise_std_n : float
        Noise assumed (N).
    uncertainty : Uncertainty
        The plant set.
    forced : bool
        The user gave the cutoff and schedule.
    converged_from : int
        First iteration of the converged average.
    """

    choice: Candidate
    candidates: list[Candidate]
    gain: float
    order: int
    noise_std_n: float
    uncertainty: Uncertainty
    forced: bool
    converged_from: int
    effort_price: float = EFFORT_PRICE
    error_alone: Candidate | None = None
    """The candidate the error alone would choose (None: the same as the choice)."""

    @property
    def acceptable(self) -> bool:
        """The setting used passes both tests."""
        return self.choice.acceptable

    def warning(self) -> str | None:
        """Why the setting used is not acceptable (None when it is)."""
        c = self.choice
        why = []
        if c.margin <= 0.0:
            why.append(
                f"monotone convergence is not robust (bound {1 - c.margin:.3g} >= 1 on the "
                f"worst plant of the set: {self.uncertainty.source})"
            )
        if c.converged_n >= c.initial_n:
            why.append(
                f"the predicted converged error {c.converged_n:.3g} N is not below the "
                f"initial error {c.initial_n:.3g} N"
            )
        if not why:
            return None
        what = "the forced setting" if self.forced else "no candidate passes; the best one"
        return f"{what} ({c.describe()}): " + "; ".join(why)

    def law(self, L: control.TransferFunction) -> ilc.LearningLaw:
        """The paper's law with this design's learning filter, D, γ and schedule."""
        c = self.choice
        return learning_law(L, c.inverse, c.cutoff_hz, c.decay_from, self.gain, self.order)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready: the choice, its predictions and margin, every candidate."""
        return {
            "choice": self.choice.as_dict() | {"describe": self.choice.describe()},
            "gain": self.gain,
            "order": self.order,
            "noise_std_n": self.noise_std_n,
            "uncertainty": {
                "gain_error": self.uncertainty.gain_error,
                "plants": len(self.uncertainty.plants),
                "source": self.uncertainty.source,
            },
            "forced": self.forced,
            "converged_from": self.converged_from,
            "effort_price": self.effort_price,
            "error_alone": None
            if self.error_alone is None
            else self.error_alone.as_dict() | {"describe": self.error_alone.describe()},
            "acceptable": self.acceptable,
            "warning": self.warning(),
            "candidates": [c.as_dict() for c in self.candidates],
        }


def learning_law(
    L: control.TransferFunction,
    inverse: str | None,
    cutoff_hz: float | None,
    decay_from: int | None,
    gain: float,
    order: int,
) -> ilc.LearningLaw:
    """The paper's law from ``L = 1/T`` with a chosen learning filter, D and schedule.

    Parameters
    ----------
    L : control.TransferFunction
        ``1/T`` of the design.
    inverse : {"exact", "zero-phase"} or None
        ``1/T`` itself, or :func:`graspilc.ilc.zero_phase_inverse` of T (None: exact).
    cutoff_hz, decay_from : float or None, int or None
        D's cutoff (Hz; None: no D) and the first decaying update (None: constant γ).
    gain : float
        γ of the first updates.
    order : int
        Order of D.
    """
    dt = float(L.dt)
    D = None if cutoff_hz is None else ilc.lowpass(float(cutoff_hz), order, dt)
    if inverse in (None, "exact"):
        return ilc.LearningLaw(L, D, gain, decay_from=decay_from)
    if inverse != "zero-phase":
        raise DesignError(f"expected a learning filter among {list(INVERSES)}, found {inverse!r}")
    num, den, _ = lti.parts(L)
    T = lti.make_tf(den, num, dt)
    return ilc.LearningLaw(ilc.zero_phase_inverse(T), D, gain, decay_from=decay_from)


def command_map(
    P: control.TransferFunction, C: control.TransferFunction
) -> control.TransferFunction:
    """The loop's ``C/(1 + P C)``: from ``r + uf - n`` to the servo command (degrees/N)."""
    from graspilc.youla import closed_loop_maps

    num, den = closed_loop_maps(P, C)["CS"]
    return lti.make_tf(num, den, float(P.dt))


def _schedules(
    L: control.TransferFunction,
    inverse: str,
    cutoff_hz: float | None,
    decays: Sequence[int | None],
    gain: float,
    order: int,
) -> list[ilc.LearningLaw]:
    """:func:`learning_law` for each gain schedule, the filters built once."""
    first = learning_law(L, inverse, cutoff_hz, decays[0], gain, order)
    return [first] + [ilc.LearningLaw(first.L, first.D, gain, decay_from=m) for m in decays[1:]]


def _robust_bound(
    law: ilc.LearningLaw, robust_loops: Sequence[control.TransferFunction], omega: Array
) -> float:
    """The worst monotone-convergence bound ``sup_ω |D_eff (1 - γ L T_i)|`` of the set."""
    return max(float(np.max(np.abs(law.frequency_map(T, omega)))) for T in robust_loops)


def _evaluate(
    law: ilc.LearningLaw,
    cutoff_hz: float | None,
    bound: float,
    loops: Sequence[control.TransferFunction],
    reference: Array,
    iterations: int,
    noise_std_n: float,
    converged_from: int,
    inverse: str,
    command_maps: Sequence[control.TransferFunction],
) -> Candidate:
    preds = predict(law, list(loops), reference, iterations, noise_std_n, command_maps=command_maps)
    assert isinstance(preds, list)
    conv = [p.converged_n(converged_from) for p in preds]
    worst = int(np.argmax(conv))
    nominal = preds[0]
    rough_f, rough_u = nominal.converged_roughness(converged_from)
    noise_amp = (
        math.sqrt(max(nominal.error_norms[-1] ** 2 - nominal.noise_free_norms[-1] ** 2, 0.0))
        / (noise_std_n * math.sqrt(reference.size))
        if noise_std_n > 0
        else float("nan")
    )
    return Candidate(
        cutoff_hz,
        law.decay_from,
        1.0 - bound,
        float(max(p.error_norms[0] for p in preds)),
        float(conv[worst]),
        float(nominal.noise_free_norms[-1]),
        float(noise_amp),
        inverse,
        rough_f,
        rough_u / nominal.command_roughness[0],
    )


def design_learning(
    P: control.TransferFunction,
    C: control.TransferFunction,
    L: control.TransferFunction,
    reference: npt.ArrayLike,
    *,
    noise_std_n: float,
    uncertainty: Uncertainty,
    iterations: int = 6,
    gain: float = 1.0,
    order: int = 2,
    cutoff_hz: float | None | str = "auto",
    decay_from: int | None | str = "auto",
    converged_from: int = 3,
    inverse: str = "auto",
    effort_price: float = EFFORT_PRICE,
) -> LearningDesign:
    """Choose D's cutoff (or none) and the gain schedule from the model (module notes).

    Parameters
    ----------
    P, C, L : control.TransferFunction
        Identified plant, feedback controller and learning filter (``1/T``).
    reference : array_like, shape (N,)
        Force reference of a trial (N).
    noise_std_n : float
        Sensor noise std σ (N), e.g. measured.
    uncertainty : Uncertainty
        The plant set (:func:`fit_uncertainty` or :func:`stated_uncertainty`).
    iterations : int
        Last iteration K of a run (the horizon of the prediction).
    gain : float
        γ of the first updates.
    order : int
        Order of D.
    cutoff_hz, decay_from : float, int, None or "auto"
        "auto" lets the design choose; a number (or None: no D / constant γ) forces it.
        Forcing both skips the search but still predicts and warns.
    converged_from : int
        First iteration of the converged average (the campaigns use 3..K).
    inverse : {"auto", "exact", "zero-phase"}
        The learning filter, or "auto" to choose it with D and the schedule.
    effort_price : float
        The trade-off (>= 1): the smoothest feedforward among the acceptable candidates
        (the zero-phase inverse's first) whose predicted converged error is within this
        multiple of the smallest; 1 chooses on the error alone.
    """
    if not (math.isfinite(effort_price) and effort_price >= 1.0):
        raise DesignError(f"expected an effort price >= 1, found {effort_price}")
    r = np.asarray(reference, dtype=float)
    dt = float(P.dt)
    nyquist = 0.5 / dt
    g = uncertainty.gain_error
    loops = [closed_loop(P, C)] + [closed_loop(P, C, 1.0 + s * g) for s in (-1.0, 1.0)]
    loops = loops if g > 0 else loops[:1]
    robust = loops + [closed_loop(Pi, C) for Pi in uncertainty.plants]
    maps = [command_map(P, C)] + [
        command_map(scaled_plant(P, 1.0 + s * g), C) for s in (-1.0, 1.0)
    ][: len(loops) - 1]
    omega = lti.nyquist_grid(dt, 600)
    cut_options: list[float | None] = (
        [None] + [c for c in CUTOFFS_HZ if c < 0.8 * nyquist]
        if cutoff_hz == "auto"
        else [None if cutoff_hz is None else float(cutoff_hz)]
    )
    decay_options: list[int | None] = (
        [None, *DECAY_FROM]
        if decay_from == "auto"
        else [None if decay_from is None else int(decay_from)]
    )
    inverse_options = list(INVERSES) if inverse == "auto" else [inverse]
    if inverse == "auto" and lti.outside_unit_circle(lti.parts(L)[1], UNIT_CIRCLE_MARGIN).size:
        inverse_options = ["zero-phase"]  # T keeps a zero 1/T cannot invert: only ZPETC runs
    forced = cutoff_hz != "auto" and decay_from != "auto" and inverse != "auto"
    cands = []
    for inv in inverse_options:
        for c in cut_options:
            # the schedules of one D share its bound (γ_j is not in it) and lifted updates
            laws = _schedules(L, inv, c, decay_options, gain, order)
            bound = _robust_bound(laws[0], robust, omega)
            for law in laws:
                cands.append(
                    _evaluate(
                        law, c, bound, loops, r, iterations, noise_std_n, converged_from, inv, maps
                    )
                )
    good = [c for c in cands if c.acceptable]
    alone = None
    if good:
        best = min(good, key=lambda c: c.converged_n)
        # what the force cannot see is pure servo work: prefer the zero-phase inverse
        smooth = [c for c in good if c.inverse == "zero-phase"] if effort_price > 1.0 else []
        family = smooth or good
        least = min(c.converged_n for c in family)
        near = [c for c in family if c.converged_n <= effort_price * least]
        choice = min(near, key=lambda c: (c.feedforward_roughness_n, c.converged_n))
        alone = None if choice is best else best
    else:  # the most robust, never silently: warning() says why it fails
        choice = max(cands, key=lambda c: (c.margin, -c.converged_n))
    return LearningDesign(
        choice,
        [] if forced else cands,
        float(gain),
        int(order),
        float(noise_std_n),
        uncertainty,
        forced,
        int(converged_from),
        float(effort_price),
        alone,
    )
