"""Iterative learning: learning laws, their convergence analysis, a divergence guard.

Every law maps the feedforward and the error of one trial to the next feedforward,
``law.update(feedforward, error) -> feedforward``, on arrays shaped ``(N,)`` or
``(trials, N)`` (row by row, for Monte Carlo studies). The learning signal enters at
the controller input, so with the true closed loop T: ``y = T (r + uf)`` and
``e = r - y = (I - T) r - T uf`` (see :mod:`graspilc.loop`).

The paper's law, :class:`LearningLaw`: ``uf_j = D (uf_{j-1} + γ_j L e_{j-1})`` with
``L = 1/T`` improper by d samples (γ_j constant, or decaying from some update on;
:mod:`graspilc.tuning` chooses D and the schedule from the model; d = relative degree
of T). What the code applies, in this order (and what :func:`analyze` lifts, so edge
effects are part of every check):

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
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol

import control
import numpy as np
import numpy.typing as npt
import scipy.signal

from graspilc import lti
from graspilc.errors import ConvergenceError, DataError, DesignError
from graspilc.youla import UNIT_CIRCLE_MARGIN, closed_loop_maps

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
    "closed_loop",
    "ConvergenceAnalysis",
    "analyze",
    "Prediction",
    "predict",
    "DivergenceGuard",
    "make_law",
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


def _gain_plant(P: control.TransferFunction, g: float) -> control.TransferFunction:
    num, den, dt = lti.parts(P)
    return lti.make_tf(g * num, den, dt)


def closed_loop(
    P: control.TransferFunction, C: control.TransferFunction, plant_gain: float = 1.0
) -> control.TransferFunction:
    """True closed loop ``g P C / (1 + g P C)`` from reference (and feedforward) to force."""
    pn, pd, dt = lti.parts(P)
    num, den = closed_loop_maps(lti.make_tf(plant_gain * pn, pd, dt), C)["T"]
    return lti.make_tf(num, den, dt)


# --------------------------------------------------------------------------- analysis


@dataclass(frozen=True)
class ConvergenceAnalysis:
    """Lifted and frequency-domain convergence of a law on a true closed loop.

    The iteration is affine: ``uf_{j+1} = M uf_j + G e0`` with ``e0 = (I - T) r``,
    ``M = A - G T`` (A: feedforward part, G: error part of ``law.update``), all three
    built by pushing unit impulses through ``law.update`` itself.

    Attributes
    ----------
    M, A, G, T : ndarray, shape (N, N)
        Iteration map, its feedforward and error parts, and the true loop, lifted.
    spectral_radius : float
        ρ(M): the iteration converges (asymptotically) iff < 1.
    max_singular_value : float
        σ̄(M): the feedforward converges monotonically in 2-norm if < 1.
    frequency_bound : float
        ``sup_ω |M(e^{jω})|`` of the long-trial map (``|D|²`` for a zero-phase D): the
        contraction of the error over the first iterations of a trial that is long
        compared with the loop's response.
    omega_rad_s, frequency_map : ndarray
        Frequency grid (rad/s) and ``M(e^{jω})``.
    noise_amplification : float
        Expected converged error norm under measurement noise on the force reading
        (reaching e through ``I - T``), over ``σ √N``; nan when the law diverges.
    noise_amplification_white : float
        The same for white noise of std σ added directly to e (√2 for γ = 1, D = 1).
    """

    M: Array
    A: Array
    G: Array
    T: Array
    spectral_radius: float
    max_singular_value: float
    frequency_bound: float
    omega_rad_s: Array
    frequency_map: Complex
    noise_amplification: float
    noise_amplification_white: float
    dt: float
    _noise_cov: dict[str, Array] = field(default_factory=dict, repr=False, compare=False)

    @property
    def n_samples(self) -> int:
        """Trial length N."""
        return int(self.M.shape[0])

    @property
    def converges(self) -> bool:
        """ρ(M) < 1."""
        return self.spectral_radius < 1.0

    def _reference(self, reference: npt.ArrayLike) -> Array:
        r = np.asarray(reference, dtype=float)
        if r.shape != (self.n_samples,):
            raise DataError(f"expected a reference of {self.n_samples} samples, found {r.shape}")
        return r

    def converged_feedforward(self, reference: npt.ArrayLike) -> Array:
        """Limit of the feedforward from uf = 0: ``uf* = Σ_k M^k G (I - T) r`` (N).

        Equal to ``(I - M)⁻¹ G (I - T) r`` when ρ(M) < 1; the series also converges when
        M keeps neutral modes that the error never excites (the feedforward samples of a
        norm-optimal law that cannot reach the force, or a law that never learns).

        Raises
        ------
        ConvergenceError
            The series diverges: the iteration has no converged error.
        """
        r = self._reference(reference)
        return _geometric(self.M, self.G @ (r - self.T @ r), "the feedforward")

    def converged_error(self, reference: npt.ArrayLike) -> Array:
        """Predicted converged error ``e* = (I - T) r - T uf*`` (N), without noise."""
        r = self._reference(reference)
        return r - self.T @ (r + self.converged_feedforward(r))

    def predicted_errors(
        self,
        reference: npt.ArrayLike,
        iterations: int,
        initial_error: npt.ArrayLike | None = None,
    ) -> Array:
        """Noise-free errors of trials 0..iterations from uf = 0, shape (iterations + 1, N).

        Parameters
        ----------
        reference : array_like, shape (N,)
            Force reference (N).
        iterations : int
            Learning updates.
        initial_error : array_like, shape (N,), optional
            Error of the first trial (N), e.g. measured on a hand whose start (contact,
            initial force) differs from rest; default ``(I - T) r``. Later errors are
            ``e0 - T uf_j``.
        """
        r = self._reference(reference)
        e0 = r - self.T @ r if initial_error is None else self._reference(initial_error)
        uf = np.zeros_like(r)
        out = np.empty((iterations + 1, r.size))
        for j in range(iterations + 1):
            out[j] = e0 - self.T @ uf
            uf = self.M @ uf + self.G @ e0
        return out

    def converged_error_norm(self, reference: npt.ArrayLike, noise_std_n: float = 0.0) -> float:
        """Expected RMS of the converged error norm (N) with measurement noise σ (N)."""
        e = self.converged_error(reference)
        extra = self._noise_cov.get("loop_trace", np.array(np.nan))
        return float(np.sqrt(e @ e + noise_std_n**2 * float(extra)))

    def as_dict(self) -> dict[str, float]:
        """The scalar results, JSON-ready."""
        return {
            "spectral_radius": self.spectral_radius,
            "max_singular_value": self.max_singular_value,
            "frequency_bound": self.frequency_bound,
            "noise_amplification": self.noise_amplification,
            "noise_amplification_white": self.noise_amplification_white,
        }

    def plot(self, ax: Any = None) -> tuple[Any, Any]:
        """Plot ``|M(e^{jω})|`` against frequency (Hz) with the bound 1.

        Uses ``matplotlib.figure.Figure`` directly (no pyplot, no GUI backend).

        Returns
        -------
        fig, ax : matplotlib Figure and Axes
        """
        from matplotlib.figure import Figure

        if ax is None:
            fig = Figure(figsize=(6.0, 3.5))
            ax = fig.add_subplot()
        else:
            fig = ax.figure
        f_hz = self.omega_rad_s / (2 * np.pi)
        ax.plot(f_hz, np.abs(self.frequency_map), label="|M(e^jω)|")
        ax.axhline(1.0, color="k", lw=0.8, ls="--", label="monotone bound")
        ax.axhline(self.spectral_radius, color="C2", lw=0.8, ls=":", label="ρ(M) lifted")
        ax.set_xlabel("frequency (Hz)")
        ax.set_ylabel("contraction per iteration")
        ax.set_title(f"sup |M| = {self.frequency_bound:.3g}, σ̄(M) = {self.max_singular_value:.3g}")
        ax.legend(loc="best")
        return fig, ax


def _lift_law(law: Law, Tl: Array) -> tuple[Array, Array, Array]:
    n = Tl.shape[0]
    eye = np.eye(n)
    # Row k of each batch is the response to the unit impulse at sample k.
    M = law.update(eye, -Tl.T).T
    A = law.update(eye, np.zeros((n, n))).T
    G = law.update(np.zeros((n, n)), eye).T
    scale = max(1.0, float(np.max(np.abs(M))))
    if not np.allclose(M, A - G @ Tl, rtol=0, atol=1e-9 * scale) or np.any(
        law.update(np.zeros(n), np.zeros(n))
    ):
        raise ConvergenceError(
            "the learning law is not linear in (feedforward, error), so it has no lifted "
            "iteration matrix; analyze a linear law"
        )
    return M, A, G


def _geometric(M: Array, v: Array, what: str, doublings: int = 64) -> Array:
    """``Σ_k M^k v`` by repeated squaring; raises when the series does not converge."""
    x, Mp = v.astype(float).copy(), M.copy()
    limit = 1e100 * max(float(np.max(np.abs(x), initial=0.0)), 1.0)
    for _ in range(doublings):
        with np.errstate(over="ignore", invalid="ignore"):
            inc = Mp @ x
        x = x + inc
        size = float(np.max(np.abs(x), initial=0.0))
        if not np.isfinite(size) or size > limit:
            break
        if float(np.max(np.abs(inc), initial=0.0)) <= 1e-13 * max(size, 1e-300):
            return x
        with np.errstate(over="ignore", invalid="ignore"):
            Mp = Mp @ Mp
    raise ConvergenceError(
        f"{what} does not converge under this learning law (the iteration map has an "
        "excited mode with |eigenvalue| >= 1); lower the gain, add or lower the cutoff of D, "
        "or check the plant error"
    )


def _noise_trace(M: Array, G: Array, Tl: Array, W: Array, doublings: int = 64) -> float:
    """Trace of the converged error covariance for unit white noise n entering e as ``-W n``.

    ``X = Σ_k M^k B Bᵀ (M^k)ᵀ`` with ``B = G W`` (the discrete Lyapunov equation
    ``X = M X Mᵀ + B Bᵀ``) by Smith's doubling, which also converges when M has neutral
    modes that B does not excite; nan when X diverges.
    """
    B = G @ W
    X = B @ B.T
    Mp = M.copy()
    for _ in range(doublings):
        with np.errstate(over="ignore", invalid="ignore"):
            inc = Mp @ X @ Mp.T
            X = X + inc
        if not np.all(np.isfinite(X)) or np.abs(X).max() > 1e200:
            return float("nan")
        if np.abs(inc).max() <= 1e-13 * max(np.abs(X).max(), 1e-300):
            break
        with np.errstate(over="ignore", invalid="ignore"):
            Mp = Mp @ Mp
    else:
        return float("nan")
    return float(np.trace(Tl @ X @ Tl.T) + np.sum(W * W))


def analyze(
    law: Law, true_loop: control.TransferFunction, n_samples: int, n_frequencies: int = 2000
) -> ConvergenceAnalysis:
    """Convergence of ``law`` on the true closed loop over trials of N samples.

    Parameters
    ----------
    law : Law
        A linear learning law (all of this module's are).
    true_loop : control.TransferFunction
        Closed loop from reference and feedforward to force, of the real (or simulated)
        plant: ``closed_loop(P_true, C)``.
    n_samples : int
        Trial length N.
    n_frequencies : int
        Points of the frequency grid up to Nyquist.
    """
    if not 1 <= n_samples <= MAX_LIFTED_SAMPLES:
        raise ConvergenceError(
            f"expected 1..{MAX_LIFTED_SAMPLES} samples for the lifted analysis, found {n_samples}"
        )
    Tl = lti.lifted(true_loop, n_samples)
    M, A, G = _lift_law(law, Tl)
    eye = np.eye(n_samples)
    loop_trace = _noise_trace(M, G, Tl, eye - Tl)
    white_trace = _noise_trace(M, G, Tl, eye)
    dt = float(true_loop.dt)
    omega = lti.nyquist_grid(dt, n_frequencies)
    fmap = law.frequency_map(true_loop, omega)
    return ConvergenceAnalysis(
        M=M,
        A=A,
        G=G,
        T=Tl,
        spectral_radius=float(np.max(np.abs(np.linalg.eigvals(M)))),
        max_singular_value=float(np.linalg.norm(M, 2)),
        frequency_bound=float(np.max(np.abs(fmap))),
        omega_rad_s=omega,
        frequency_map=fmap,
        noise_amplification=math.sqrt(loop_trace / n_samples),
        noise_amplification_white=math.sqrt(white_trace / n_samples),
        dt=dt,
        _noise_cov={"loop_trace": np.array(loop_trace), "white_trace": np.array(white_trace)},
    )


@dataclass(frozen=True)
class Prediction:
    """Expected error norms of a learning run, the gain schedule and noise included.

    Attributes
    ----------
    error_norms : ndarray, shape (iterations + 1,)
        RMS error norm ``sqrt(E |e_j|²)`` of trials 0..iterations from uf = 0 (N).
    noise_free_norms : ndarray, shape (iterations + 1,)
        The same without noise: ``|E e_j|`` (N).
    noise_std_n : float
        Noise on the force reading the prediction assumes (N).
    """

    error_norms: Array
    noise_free_norms: Array
    noise_std_n: float

    def converged_n(self, first: int) -> float:
        """Mean predicted error norm of iterations ``first``..last (N)."""
        return float(np.mean(self.error_norms[min(first, self.error_norms.size - 1) :]))


def predict(
    law: Law,
    true_loop: control.TransferFunction | Sequence[control.TransferFunction],
    reference: npt.ArrayLike,
    iterations: int,
    noise_std_n: float = 0.0,
    initial_error: npt.ArrayLike | None = None,
    input_noise: tuple[Sequence[control.TransferFunction], float] | None = None,
) -> Prediction | list[Prediction]:
    """Expected error norm per iteration of ``law`` on the true loop, with noise.

    Each update is lifted from ``law.update(..., iteration=j)`` itself (so a decaying gain
    and every edge policy are included): ``uf_{j+1} = A_j uf_j + G_j e_j`` with
    ``e_j = e0 - T uf_j - (I - T) n_j`` for white noise n of std σ on the force reading.
    The mean and the covariance of uf are propagated exactly; the RMS norm is
    ``sqrt(|e0 - T E uf_j|² + tr(T X_j Tᵀ) + σ² |I - T|_F²)``.

    Parameters
    ----------
    law : Law
        A linear learning law.
    true_loop : control.TransferFunction or sequence of them
        Closed loop of the (true or assumed) plant with C; a sequence predicts on each
        (the law's lifted updates are shared) and returns a list.
    reference : array_like, shape (N,)
        Force reference (N).
    iterations : int
        Learning updates.
    noise_std_n : float
        Sensor noise std σ (N).
    initial_error : array_like, optional
        Noise-free error of trial 0 (N); default ``(I - T) r``.
    input_noise : (sequence of control.TransferFunction, float), optional
        White noise on the servo command (e.g. its quantization, std ``Δ/√12``, degrees),
        reaching the error through ``-P S``: one ``P S`` map per loop, and its std.
    """
    r = np.asarray(reference, dtype=float)
    n = r.size
    if not 1 <= n <= MAX_LIFTED_SAMPLES:
        raise ConvergenceError(
            f"expected 1..{MAX_LIFTED_SAMPLES} samples for the lifted prediction, found {n}"
        )
    q_maps, q_std = input_noise if input_noise is not None else ([], 0.0)
    loops = [true_loop] if isinstance(true_loop, control.TransferFunction) else list(true_loop)
    eye = np.eye(n)
    lifts: dict[Any, tuple[Array, Array]] = {}
    updates = []
    for j in range(iterations):  # A_j, G_j; a LearningLaw's depend on j only through γ_j
        key = law.gain_at(j) if isinstance(law, LearningLaw) else j
        if key not in lifts:
            lifts[key] = (
                law.update(eye, np.zeros((n, n)), j).T,
                law.update(np.zeros((n, n)), eye, j).T,
            )
        updates.append(lifts[key])
    out = []
    for i, loop in enumerate(loops):
        Tl = lti.lifted(loop, n)
        W = eye - Tl
        V = lti.lifted(q_maps[i], n) if q_std > 0 else np.zeros((n, n))
        e0 = r - Tl @ r if initial_error is None else np.asarray(initial_error, dtype=float)
        mean = np.zeros(n)
        X = np.zeros((n, n))
        var_w = noise_std_n**2 * float(np.sum(W * W)) + q_std**2 * float(np.sum(V * V))
        noisy = noise_std_n > 0 or q_std > 0
        rms = np.empty(iterations + 1)
        free = np.empty(iterations + 1)
        for j in range(iterations + 1):
            em = e0 - Tl @ mean
            free[j] = float(np.linalg.norm(em))
            spread = float(np.sum((Tl @ X) * Tl)) if noisy else 0.0
            rms[j] = math.sqrt(max(em @ em + spread + var_w, 0.0))
            if j == iterations:
                break
            A, G = updates[j]
            M = A - G @ Tl
            mean = M @ mean + G @ e0
            if noisy:
                B, Bq = G @ W, G @ V
                X = M @ X @ M.T + noise_std_n**2 * (B @ B.T) + q_std**2 * (Bq @ Bq.T)
        out.append(Prediction(rms, free, float(noise_std_n)))
    return out[0] if isinstance(true_loop, control.TransferFunction) else out


# --------------------------------------------------------------------------- guard


class DivergenceGuard:
    """Stop learning when the error norm keeps growing; keep the best feedforward.

    Call :meth:`observe` after every trial with its error norm and the feedforward
    that produced it. When the norm has grown by more than ``growth`` (a fraction)
    over the previous trial ``patience`` times in a row, the guard trips: learning
    should stop and :attr:`best_feedforward` (lowest error norm seen) be used.

    Parameters
    ----------
    growth : float
        Relative growth that counts as an increase (0.05 = 5 %).
    patience : int
        Consecutive increases that trip the guard.
    """

    def __init__(self, growth: float = 0.05, patience: int = 2):
        if growth < 0 or patience < 1:
            raise DataError(f"expected growth >= 0 and patience >= 1, found {growth}, {patience}")
        self.growth = float(growth)
        self.patience = int(patience)
        self.streak = 0
        self.iterations = 0
        self.last_norm: float | None = None
        self.best_norm: float | None = None
        self.best_iteration: int | None = None
        self.best_feedforward: Array | None = None
        self.tripped = False
        self.reason = ""

    def observe(self, error_norm: float, feedforward: npt.ArrayLike) -> bool:
        """Record one trial; True to keep learning, False once the guard has tripped.

        Parameters
        ----------
        error_norm : float
            2-norm of the trial's error ``r - y`` (N).
        feedforward : array_like
            The feedforward that produced that error (N).
        """
        if self.tripped:
            return False
        j = self.iterations
        self.iterations += 1
        norm = float(error_norm)
        if self.best_norm is None or norm < self.best_norm:
            self.best_norm, self.best_iteration = norm, j
            self.best_feedforward = np.array(feedforward, dtype=float)
        if self.last_norm is not None and norm > (1.0 + self.growth) * self.last_norm:
            self.streak += 1
        else:
            self.streak = 0
        self.last_norm = norm
        if self.streak >= self.patience:
            self.tripped = True
            self.reason = (
                f"the error norm grew by more than {100 * self.growth:g}% for {self.patience} "
                f"consecutive iterations (to {norm:.4g} N at iteration {j}); learning stopped, "
                f"keeping the feedforward of iteration {self.best_iteration} "
                f"(error norm {self.best_norm:.4g} N)"
            )
        return not self.tripped

    def to_dict(self, include_feedforward: bool = True) -> dict[str, Any]:
        """JSON-ready state (the best feedforward as a list unless excluded)."""
        out: dict[str, Any] = {
            "growth": self.growth,
            "patience": self.patience,
            "streak": self.streak,
            "iterations": self.iterations,
            "last_norm": self.last_norm,
            "best_norm": self.best_norm,
            "best_iteration": self.best_iteration,
            "tripped": self.tripped,
            "reason": self.reason,
        }
        if include_feedforward and self.best_feedforward is not None:
            out["best_feedforward"] = self.best_feedforward.tolist()
        return out

    @classmethod
    def from_dict(cls, state: dict[str, Any]) -> DivergenceGuard:
        """Restore a guard saved by :meth:`to_dict`."""
        try:
            g = cls(float(state["growth"]), int(state["patience"]))
            g.streak = int(state["streak"])
            g.iterations = int(state["iterations"])
            g.last_norm = None if state["last_norm"] is None else float(state["last_norm"])
            g.best_norm = None if state["best_norm"] is None else float(state["best_norm"])
            best = state["best_iteration"]
            g.best_iteration = None if best is None else int(best)
            g.tripped = bool(state["tripped"])
            g.reason = str(state["reason"])
        except (KeyError, TypeError, ValueError) as exc:
            raise DataError(
                f"expected a divergence-guard state as written by to_dict, found {state!r} ({exc})"
            ) from exc
        ff = state.get("best_feedforward")
        g.best_feedforward = None if ff is None else np.asarray(ff, dtype=float)
        return g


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


