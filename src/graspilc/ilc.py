"""Iterative learning laws: the paper's, P-type, norm-optimal, and none.

Every law maps the feedforward and the error of one trial to the next feedforward,
``law.update(feedforward, error) -> feedforward``, on arrays shaped ``(N,)`` or
``(trials, N)`` (row by row, for Monte Carlo studies). The learning signal enters at
the controller input, so with the true closed loop T: ``y = T (r + uf)`` and
``e = r - y = (I - T) r - T uf`` (see :mod:`graspilc.loop`).

The paper's law, :class:`LearningLaw`: ``uf_j = D (uf_{j-1} + γ_j L e_{j-1})`` with
``L = 1/T`` improper by d samples (γ_j constant, or decaying from some update on;
:mod:`graspilc.tuning` chooses D and the schedule from the model; d = relative degree
of T). What the code applies, in this order (and what
:func:`graspilc.convergence.analyze` lifts, so edge effects are part of every check):

1. **Unreachable start.** ``e[:d]`` is set to zero: the force of the first d samples
   does not depend on the feedforward at all (T delays by d). Left in, it leaks into
   the feedforward through the poles of L (the zeros of T) and, with any model error,
   makes the converged error far larger than the error it tries to remove.
2. **L, non-causally**, by :func:`graspilc.lti.apply` (the proper ``z^-d L`` run forward,
   then advanced by d samples; its end policy holds the error at its last value).
3. **Unreachable end.** The last d feedforward samples cannot change the force within
   the trial; they are held at the last sample that can (``v[N-d:] = v[N-d-1]``), so
   they do not integrate the end error from trial to trial (a neutral mode of the
   iteration, eigenvalue 1, otherwise).
4. **D**, zero phase by default: the forward pass starts in steady state at the first
   sample, the backward pass in steady state at the last sample of the forward output
   (the signal is taken as constant beyond both ends, so D leaves a constant unchanged;
   no padding). Its magnitude on the frequency axis is ``|D|²``. A causal D (zero
   initial state, :func:`graspilc.lti.apply`) acts as ``D``.

Their lifted and frequency-domain analysis is :mod:`graspilc.convergence`; the guard
that stops a diverging run is :mod:`graspilc.divergence`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, Protocol

import control
import numpy as np
import numpy.typing as npt
import scipy.optimize
import scipy.signal

from graspilc import lti
from graspilc.errors import ConvergenceError, DataError, DesignError
from graspilc.youla import UNIT_CIRCLE_MARGIN

__all__ = [
    "LawName",
    "MAX_LIFTED_SAMPLES",
    "lowpass",
    "zero_phase",
    "Law",
    "LearningLaw",
    "PTypeLaw",
    "NormOptimalLaw",
    "NoLearning",
    "make_law",
    "RINGING_RADIUS",
    "zero_phase_inverse",
    "project",
    "GraspLimits",
    "ConstrainedLaw",
]

Array = npt.NDArray[np.float64]
Complex = npt.NDArray[np.complex128]
LawName = Literal["paper", "p-type", "norm-optimal", "none"]
MAX_LIFTED_SAMPLES = 4000
"""Largest trial for which the lifted N x N analysis is attempted."""


# --------------------------------------------------------------------------- filters


def lowpass(cutoff_hz: float, order: int, dt: float) -> control.TransferFunction:
    """Butterworth low-pass robustness filter D.

    Parameters
    ----------
    cutoff_hz : float
        -3 dB frequency of one pass (Hz); below the Nyquist frequency ``1/(2 dt)``.
        Applied zero phase (forward and backward), D is -6 dB there.
    order : int
        Filter order (>= 1).
    dt : float
        Sample period (s).
    """
    nyquist = 0.5 / dt
    if order < 1:
        raise DesignError(f"expected a low-pass order of 1 or more, found {order}")
    if not 0.0 < cutoff_hz < nyquist:
        raise DesignError(
            f"expected a cutoff between 0 and the Nyquist frequency {nyquist:.4g} Hz, "
            f"found {cutoff_hz} Hz; lower --cutoff-hz or use no filter"
        )
    b, a = scipy.signal.butter(order, cutoff_hz, btype="low", fs=1.0 / dt)
    return lti.make_tf(b, a, dt)


def _z_coefficients(G: control.TransferFunction) -> tuple[Array, Array]:
    """Coefficients of a proper G in powers of z^-1 (scipy's convention)."""
    num, den, _ = lti.parts(G)
    return np.pad(num, (den.size - num.size, 0)), den


def zero_phase(D: control.TransferFunction, x: npt.ArrayLike) -> Array:
    """Apply D forward then backward along the last axis (magnitude |D|², no phase).

    End policy: each pass starts in steady state for the value at its starting end
    (``scipy.signal.lfilter_zi`` times that sample), as if the signal were constant
    beyond the trial; there is no padding, and a constant passes unchanged when
    ``D(1) = 1``.

    Parameters
    ----------
    D : control.TransferFunction
        Proper, stable discrete filter.
    x : array_like, shape (..., N)
        Signal(s), one trial per row.
    """
    b, a = _z_coefficients(D)
    xs = np.asarray(x, dtype=float)
    if xs.shape[-1] == 0 or a.size == 1:
        return (b[0] / a[0]) ** 2 * xs
    zi = scipy.signal.lfilter_zi(b, a)
    fwd, _ = scipy.signal.lfilter(b, a, xs, axis=-1, zi=zi * xs[..., :1])
    rev = fwd[..., ::-1]
    bwd, _ = scipy.signal.lfilter(b, a, rev, axis=-1, zi=zi * rev[..., :1])
    return np.asarray(bwd[..., ::-1], dtype=float)


RINGING_RADIUS = 0.5
"""Zeros of T with a negative real part beyond this radius are not inverted by
:func:`zero_phase_inverse`: their inverse is a mode that alternates sign every sample."""


def zero_phase_inverse(T: control.TransferFunction) -> control.TransferFunction:
    """Learning filter ``1/T`` with the zeros it cannot invert smoothly replaced (ZPETC).

    T's zeros outside the unit circle (a non-minimum-phase plant: ``1/T`` grows) and those
    with a negative real part beyond :data:`RINGING_RADIUS` (the sampling zero near -1 of
    a zero-order hold: ``1/T`` rings at the Nyquist frequency, its sign flipping every
    sample) are replaced by their zero-phase counterparts, Tomizuka's zero-phase-error
    tracking: for each such zero z_i, ``1/(z - z_i)`` becomes ``(1/z - z_i)/(1 - z_i)²``.
    Then ``L T = Π |e^{jω} - z_i|² / (1 - z_i)²``: real and positive on the unit circle,
    1 at DC, small where the plant cannot follow, so ``1 - γ L T`` never turns the phase
    and the feedforward has no ringing mode. It looks one sample further ahead per
    replaced zero. Equal to ``1/T`` when no zero is replaced.

    Parameters
    ----------
    T : control.TransferFunction
        Designed closed loop (stable, strictly proper).

    Returns
    -------
    control.TransferFunction
        Improper L, applied non-causally by :class:`LearningLaw`.
    """
    num, den, dt = lti.parts(T)
    num = np.trim_zeros(num, "f")
    zeros = np.roots(num)
    bad = (np.abs(zeros) >= 1.0) | ((zeros.real < 0) & (np.abs(zeros) > RINGING_RADIUS))
    kept, replaced = zeros[~bad], zeros[bad]
    flipped = np.array([1.0], dtype=complex)  # Π (1 - z_i z), descending powers of z
    for zi in replaced:
        flipped = np.polymul(flipped, np.array([-zi, 1.0]))
    scale = float(np.real(np.prod((1.0 - replaced) ** 2))) if replaced.size else 1.0
    # (1/z - z_i) = z^-1 (1 - z_i z): each replaced zero's z^-1 goes to the denominator
    shift = np.r_[1.0, np.zeros(replaced.size)]
    out_num = np.real(np.polymul(den, flipped))
    out_den = num[0] * scale * np.real(np.polymul(np.poly(kept), shift))
    return lti.make_tf(out_num, out_den, dt)


def project(target: Array, A: Array, b: Array) -> Array:
    """The point of ``{x : A x <= b}`` nearest to ``target`` (Euclidean).

    A least-distance program, solved exactly by Lawson and Hanson's reduction to
    non-negative least squares (``scipy.optimize.nnls``; *Solving Least Squares
    Problems*, ch. 23): with ``x = target + z`` it is ``min |z|`` subject to
    ``A z <= h``, ``h = b - A target``.

    Raises
    ------
    ConvergenceError
        The set is empty.
    """
    h = b - A @ target
    if np.all(h >= 0.0):
        return target.copy()
    n = target.size
    E = np.vstack([-A.T, -h[None, :]])
    f = np.zeros(n + 1)
    f[n] = 1.0
    w, _ = scipy.optimize.nnls(E, f, maxiter=50 * E.shape[1])
    res = E @ w - f
    if abs(res[n]) < 1e-12:
        raise ConvergenceError(
            "the constraints on the next feedforward cannot all be met; widen the limits"
        )
    return np.asarray(target - res[:n] / res[n], dtype=float)


def _pair(feedforward: npt.ArrayLike, error: npt.ArrayLike) -> tuple[Array, Array]:
    uf = np.asarray(feedforward, dtype=float)
    e = np.asarray(error, dtype=float)
    if uf.shape != e.shape or uf.ndim not in (1, 2) or uf.shape[-1] == 0:
        raise DataError(
            f"expected feedforward and error of one shape (N,) or (trials, N), found "
            f"{uf.shape} and {e.shape}; pass the arrays of the same trial(s)"
        )
    return uf, e


def _hold_tail(v: Array, d: int) -> Array:
    n = v.shape[-1]
    if 0 < d < n:
        v[..., n - d :] = v[..., n - d - 1 : n - d]
    return v


class Law(Protocol):
    """What every learning law offers."""

    def update(self, feedforward: npt.ArrayLike, error: npt.ArrayLike, iteration: int = 0) -> Array:
        """Next feedforward (N) from trial ``iteration``'s feedforward and error ``r - y``."""
        ...

    def frequency_map(self, true_loop: control.TransferFunction, omega_rad_s: Array) -> Complex:
        """Long-trial frequency response of the iteration map on the feedforward."""
        ...


# --------------------------------------------------------------------------- laws


class LearningLaw:
    """The paper's law ``uf_j = D (uf_{j-1} + γ L e_{j-1})`` (see the module notes).

    Parameters
    ----------
    L : control.TransferFunction
        Learning filter, usually the improper ``1/T`` of :func:`graspilc.youla.design`.
    D : control.TransferFunction, optional
        Proper, stable low-pass robustness filter (e.g. :func:`lowpass`); None for D = 1.
    gain : float
        Learning gain γ (> 0).
    zero_phase : bool
        Apply D forward and backward (the default) or causally once.
    decay_from : int, optional
        First update whose gain decreases: the update after trial j uses ``γ`` for
        ``j < decay_from`` and ``γ / (j - decay_from + 2)`` from then on, so the later
        updates average the trials' non-repeating error (sensor noise, grasp-to-grasp
        variation) instead of re-learning each trial's own; None for a constant γ.

    Raises
    ------
    DesignError
        L is unstable (a non-minimum-phase plant), D is improper or unstable, the
        sample periods differ, or the gain is not positive.
    """

    def __init__(
        self,
        L: control.TransferFunction,
        D: control.TransferFunction | None = None,
        gain: float = 1.0,
        zero_phase: bool = True,
        decay_from: int | None = None,
    ):
        num, den, dt = lti.parts(L)
        if not dt or dt is True or dt <= 0:
            raise DesignError(f"expected a discrete L with a sample period, found dt={dt}")
        bad = lti.outside_unit_circle(den, UNIT_CIRCLE_MARGIN)
        if bad.size:
            raise DesignError(
                f"L has poles on or outside the unit circle at z = {np.round(bad, 4).tolist()} "
                "(zeros of T: a non-minimum-phase plant), so L e grows without bound; use "
                "NormOptimalLaw (--law norm-optimal), which handles such plants"
            )
        if D is not None:
            dn, dd, ddt = lti.parts(D)
            if not math.isclose(ddt, dt, rel_tol=1e-12):
                raise DesignError(f"expected D at the period of L ({dt} s), found {ddt} s")
            if dn.size > dd.size:
                raise DesignError(
                    "expected a proper D (a filter that can run), found an improper one"
                )
            if lti.outside_unit_circle(dd, UNIT_CIRCLE_MARGIN).size:
                raise DesignError("expected a stable D, found poles on or outside the unit circle")
        if not np.isfinite(gain) or gain <= 0:
            raise DesignError(f"expected a learning gain > 0, found {gain}")
        if decay_from is not None and decay_from < 0:
            raise DesignError(f"expected decay_from >= 0 (an update index), found {decay_from}")
        self.decay_from = decay_from
        self.L = L
        self.D = D
        self.gain = float(gain)
        self.zero_phase = bool(zero_phase)
        self.advance = max(0, -lti.relative_degree(L))
        self.dt = float(dt)

    def apply_d(self, x: npt.ArrayLike) -> Array:
        """D as the law applies it (zero phase or causal; identity when D is None)."""
        if self.D is None:
            return np.array(x, dtype=float)
        return zero_phase(self.D, x) if self.zero_phase else lti.apply(self.D, x)

    def gain_at(self, iteration: int) -> float:
        """γ of the update after trial ``iteration`` (see ``decay_from``)."""
        m = self.decay_from
        if m is None or iteration < m:
            return self.gain
        return self.gain / (iteration - m + 2)

    def update(self, feedforward: npt.ArrayLike, error: npt.ArrayLike, iteration: int = 0) -> Array:
        """Next feedforward ``D (uf + γ_j L e)`` with the edge policies of the module notes.

        Parameters
        ----------
        feedforward : array_like, shape (N,) or (trials, N)
            Learning signal of the last trial (N).
        error : array_like, same shape
            Its error ``r - y`` (N).
        iteration : int
            Index j of that trial (the gain schedule's position).
        """
        uf, e = _pair(feedforward, error)
        d = self.advance
        if d >= uf.shape[-1]:
            raise DataError(
                f"expected a trial longer than the {d} unreachable samples, found {uf.shape[-1]}"
            )
        e = e.copy()
        e[..., :d] = 0.0
        v = _hold_tail(uf + self.gain_at(iteration) * lti.apply(self.L, e), d)
        return self.apply_d(v)

    def frequency_map(self, true_loop: control.TransferFunction, omega_rad_s: Array) -> Complex:
        """``D_eff (1 - γ L T)`` on the unit circle, ``D_eff = |D|²`` when zero phase."""
        m = 1.0 - self.gain * lti.freq_response(self.L, omega_rad_s) * lti.freq_response(
            true_loop, omega_rad_s
        )
        if self.D is not None:
            dz = lti.freq_response(self.D, omega_rad_s)
            m = m * (np.abs(dz) ** 2 if self.zero_phase else dz)
        return np.asarray(m, dtype=complex)


class PTypeLaw:
    """Arimoto's P-type law ``uf[k] += k_p e[k + delay]``; the last ``delay`` samples held.

    Parameters
    ----------
    gain : float
        Learning gain k_p (> 0).
    delay : int
        Samples from feedforward to force (the relative degree of T), >= 0.
    """

    def __init__(self, gain: float, delay: int):
        if not np.isfinite(gain) or gain <= 0:
            raise DesignError(f"expected a P-type gain > 0, found {gain}")
        if delay < 0:
            raise DesignError(f"expected a delay of 0 or more samples, found {delay}")
        self.gain = float(gain)
        self.delay = int(delay)

    def update(self, feedforward: npt.ArrayLike, error: npt.ArrayLike, iteration: int = 0) -> Array:
        """Next feedforward (N); the last ``delay`` samples copy the last reachable one."""
        uf, e = _pair(feedforward, error)
        n, d = uf.shape[-1], self.delay
        if d >= n:
            raise DataError(f"expected a trial longer than the delay {d}, found {n} samples")
        v = uf.copy()
        v[..., : n - d] += self.gain * e[..., d:]
        return _hold_tail(v, d)

    def frequency_map(self, true_loop: control.TransferFunction, omega_rad_s: Array) -> Complex:
        """``1 - k_p z^delay T(z)`` on the unit circle."""
        z = np.exp(1j * np.asarray(omega_rad_s) * float(true_loop.dt))
        return 1.0 - self.gain * z**self.delay * lti.freq_response(true_loop, omega_rad_s)


class NormOptimalLaw:
    """Norm-optimal ILC in Norrlöf's form, lifted over one trial.

    ``u ← ((ρ+λ)I + TᵀT)⁻¹ (λI + TᵀT) (u + (λI + TᵀT)⁻¹ Tᵀ e)`` with T the lifted
    matrix of ``model`` (the closed loop from uf to y), ρ the input weight and λ the
    step weight. The step minimizes ``|e_next|² + λ|Δu|² + ρ|u|²`` for the model, so
    from u = 0 on the model the error norm never increases, for any stable T,
    non-minimum-phase included.

    Parameters
    ----------
    model : control.TransferFunction
        Closed loop from feedforward to force (stable, proper).
    n_samples : int
        Trial length N.
    input_weight : float
        ρ >= 0; > 0 trades converged error for smaller feedforward (and robustness).
    step_weight : float
        λ > 0; larger is slower and more cautious.
    """

    def __init__(
        self,
        model: control.TransferFunction,
        n_samples: int,
        input_weight: float = 0.0,
        step_weight: float = 1e-3,
    ):
        if not 1 <= n_samples <= MAX_LIFTED_SAMPLES:
            raise ConvergenceError(
                f"expected 1..{MAX_LIFTED_SAMPLES} samples for the lifted norm-optimal law, "
                f"found {n_samples}; shorten the trial"
            )
        if input_weight < 0 or step_weight <= 0:
            raise DesignError(
                f"expected input_weight >= 0 and step_weight > 0, found {input_weight} and "
                f"{step_weight}"
            )
        self.model = model
        self.n_samples = int(n_samples)
        self.input_weight = float(input_weight)
        self.step_weight = float(step_weight)
        Tm = lti.lifted(model, n_samples)
        S = Tm.T @ Tm
        eye = np.eye(n_samples)
        outer = (self.input_weight + self.step_weight) * eye + S
        self.Q = np.linalg.solve(outer, self.step_weight * eye + S)
        self.K = np.linalg.solve(outer, Tm.T)  # Q (λI + TᵀT)⁻¹ Tᵀ

    def update(self, feedforward: npt.ArrayLike, error: npt.ArrayLike, iteration: int = 0) -> Array:
        """Next feedforward (N) from the last one and its error (N)."""
        uf, e = _pair(feedforward, error)
        if uf.shape[-1] != self.n_samples:
            raise DataError(
                f"expected trials of {self.n_samples} samples (the law's lifted size), found "
                f"{uf.shape[-1]}; build the law for this trial length"
            )
        return np.asarray(uf @ self.Q.T + e @ self.K.T, dtype=float)

    def frequency_map(self, true_loop: control.TransferFunction, omega_rad_s: Array) -> Complex:
        """Long-trial limit ``(λ + |T̂|² - conj(T̂) T) / (ρ + λ + |T̂|²)``."""
        th = lti.freq_response(self.model, omega_rad_s)
        tt = lti.freq_response(true_loop, omega_rad_s)
        lam, rho = self.step_weight, self.input_weight
        mag2 = np.abs(th) ** 2
        return np.asarray((lam + mag2 - np.conj(th) * tt) / (rho + lam + mag2))


class NoLearning:
    """Feedback alone: the feedforward never changes."""

    def update(self, feedforward: npt.ArrayLike, error: npt.ArrayLike, iteration: int = 0) -> Array:
        """The same feedforward (N), copied."""
        uf, _ = _pair(feedforward, error)
        return uf.copy()

    def frequency_map(self, true_loop: control.TransferFunction, omega_rad_s: Array) -> Complex:
        """1 at every frequency."""
        return np.ones(np.shape(omega_rad_s), dtype=complex)


# --------------------------------------------------------------------------- laws by name


def make_law(
    kind: LawName,
    L: control.TransferFunction,
    T: control.TransferFunction,
    n_samples: int,
    *,
    gain: float = 1.0,
    D: control.TransferFunction | None = None,
    input_weight: float = 0.0,
    step_weight: float = 1e-3,
) -> Law:
    """Build a law by name from a design's L and T.

    Parameters
    ----------
    kind : {"paper", "p-type", "norm-optimal", "none"}
        The paper's ``D (uf + γ L e)``, P-type (gain γ, delay = relative degree of T),
        norm-optimal on the model T, or no learning.
    """
    if kind == "paper":
        return LearningLaw(L, D, gain)
    if kind == "p-type":
        return PTypeLaw(gain, lti.relative_degree(T))
    if kind == "norm-optimal":
        return NormOptimalLaw(T, n_samples, input_weight, step_weight)
    if kind == "none":
        return NoLearning()
    raise DataError(f"expected a law among paper, p-type, norm-optimal, none, found {kind!r}")


# --------------------------------------------------------------------------- constraints


@dataclass(frozen=True)
class GraspLimits:
    """What a grasp's servo command and force must respect, for constrained learning.

    Attributes
    ----------
    command_min_deg, command_max_deg : float
        Servo command relative to contact (degrees): 0 is the contact position (a cable
        finger cannot push), the maximum is the end of the servo's range.
    slew_deg : float
        Largest change of the command from one sample to the next (degrees).
    force_max_n : float
        Largest force the learned feedforward may ask for (N), below the board's reflex.
    """

    command_min_deg: float
    command_max_deg: float
    slew_deg: float
    force_max_n: float

    def __post_init__(self) -> None:
        if not self.command_min_deg < self.command_max_deg or not self.slew_deg > 0:
            raise DesignError(
                f"expected command_min_deg < command_max_deg and slew_deg > 0, found "
                f"{self.command_min_deg}, {self.command_max_deg}, {self.slew_deg}"
            )
        if not self.force_max_n > 0:
            raise DesignError(f"expected force_max_n > 0, found {self.force_max_n}")


LIMIT_NAMES = ("force limit", "end of the servo range", "contact position", "slew limit")
"""The bounds of :class:`GraspLimits`, in the order :attr:`ConstrainedLaw.met` counts them."""


class ConstrainedLaw:
    """A law whose every update is projected onto what the hand can do.

    After a trial the measured force is ``y = r - e`` and the command the controller
    computed is ``u = C (r + uf - y)`` (C starts every grasp at rest). The model predicts
    the next trial from this one: ``y' = y + T δ`` and ``u' = u + C S δ`` for a change δ of
    the feedforward. The inner law's change δ* is replaced by the δ nearest to it
    (:func:`project`) for which ``y' <= force_max``, ``command_min <= u' <= command_max``
    and ``|u'[k+1] - u'[k]| <= slew``. A bound the measured trial already breaks may not be
    broken further (δ = 0 is always allowed), so the problem is never infeasible, and a
    feedforward pressing against a limit stops growing there: nothing winds up.

    Parameters
    ----------
    law : Law
        The unconstrained learning law.
    T, C : control.TransferFunction
        Designed closed loop (feedforward to force) and feedback controller.
    CS : control.TransferFunction
        The loop's ``C/(1 + P C)`` (feedforward to servo command).
    reference : array_like, shape (N,)
        Force reference of the trials (N).
    limits : GraspLimits
        The bounds.
    """

    def __init__(
        self,
        law: Law,
        T: control.TransferFunction,
        C: control.TransferFunction,
        CS: control.TransferFunction,
        reference: npt.ArrayLike,
        limits: GraspLimits,
    ):
        self.law = law
        self.limits = limits
        self.reference = np.asarray(reference, dtype=float)
        n = self.reference.size
        if not 2 <= n <= MAX_LIFTED_SAMPLES:
            raise ConvergenceError(
                f"expected 2..{MAX_LIFTED_SAMPLES} samples for constrained learning, found {n}"
            )
        self.Cm = lti.lifted(C, n)
        Um = lti.lifted(CS, n)
        dU = np.diff(Um, axis=0)
        self._A = np.vstack([lti.lifted(T, n), Um, -Um, dU, -dU])
        self.met = dict.fromkeys(LIMIT_NAMES, 0)
        """How many updates met each bound (for warnings)."""

    def gain_at(self, iteration: int) -> float:
        """The inner law's gain of the update after trial ``iteration``."""
        gain_at = getattr(self.law, "gain_at", None)
        return 1.0 if gain_at is None else float(gain_at(iteration))

    def update(self, feedforward: npt.ArrayLike, error: npt.ArrayLike, iteration: int = 0) -> Array:
        """The inner law's next feedforward (N), projected onto the limits."""
        uf, e = _pair(feedforward, error)
        if uf.shape[-1] != self.reference.size:
            raise DataError(
                f"expected trials of {self.reference.size} samples (the reference's), found "
                f"{uf.shape[-1]}"
            )
        target = self.law.update(uf, e, iteration)
        if uf.ndim == 2:
            return np.array([self._one(u, t, x) for u, t, x in zip(uf, target, e, strict=True)])
        return self._one(uf, target, e)

    def _one(self, uf: Array, target: Array, e: Array) -> Array:
        lim, r = self.limits, self.reference
        y = r - e
        u = self.Cm @ (r + uf - y)
        du = np.diff(u)
        now = np.concatenate([y, u, -u, du, -du])
        n, m = y.size, du.size
        bound = np.concatenate(
            [
                np.full(n, lim.force_max_n),
                np.full(n, lim.command_max_deg),
                np.full(n, -lim.command_min_deg),
                np.full(2 * m, lim.slew_deg),
            ]
        )
        room = np.maximum(bound - now, 0.0)  # a bound already broken: no further
        delta = project(target - uf, self._A, room)
        hit = self._A @ delta > room - 1e-9 * (1.0 + np.abs(room))
        spans = (hit[:n], hit[n : 2 * n], hit[2 * n : 3 * n], hit[3 * n :])
        for name, h in zip(LIMIT_NAMES, spans, strict=True):
            self.met[name] += int(np.any(h))
        return uf + delta

    def frequency_map(self, true_loop: control.TransferFunction, omega_rad_s: Array) -> Complex:
        """The inner law's map: inside the limits the projection changes nothing."""
        return self.law.frequency_map(true_loop, omega_rad_s)
