"""Convergence of a learning law on a true closed loop: lifted, in frequency, predicted.

Every learning law of :mod:`graspilc.ilc` is linear in (feedforward, error), so one update
is ``uf_{j+1} = A uf_j + G e_j`` and, on a true loop T, ``e_j = e0 - T uf_j``: the
iteration map is ``M = A - G T`` (design.md §3). :func:`analyze` builds A, G and M by
pushing unit impulses through ``law.update`` itself, so every edge policy the code
applies is part of the analysis: ρ(M) (convergence), σ̄(M) (monotone convergence), the
long-trial bound ``sup_ω |M(e^{jω})|`` and the converged error under sensor noise.
:func:`predict` propagates the mean and covariance of the feedforward through the
updates one by one (a decaying gain included) to the expected error norm of each
iteration. :func:`closed_loop` builds the true loop ``g P C / (1 + g P C)`` they take.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import control
import numpy as np
import numpy.typing as npt

from graspilc import lti
from graspilc.errors import ConvergenceError, DataError
from graspilc.ilc import MAX_LIFTED_SAMPLES, Law, LearningLaw
from graspilc.youla import closed_loop_maps

__all__ = [
    "scaled_plant",
    "closed_loop",
    "ConvergenceAnalysis",
    "analyze",
    "Prediction",
    "predict",
]

Array = npt.NDArray[np.float64]
Complex = npt.NDArray[np.complex128]


def scaled_plant(P: control.TransferFunction, gain: float) -> control.TransferFunction:
    """The plant ``gain · P``: a plant whose gain differs from the model's by ``gain``.

    Parameters
    ----------
    P : control.TransferFunction
        Discrete plant from servo position (degrees) to force (N).
    gain : float
        Factor on its numerator (1.0: P itself).
    """
    num, den, dt = lti.parts(P)
    return lti.make_tf(gain * num, den, dt)


def closed_loop(
    P: control.TransferFunction, C: control.TransferFunction, plant_gain: float = 1.0
) -> control.TransferFunction:
    """True closed loop ``g P C / (1 + g P C)`` from reference (and feedforward) to force."""
    num, den = closed_loop_maps(scaled_plant(P, plant_gain), C)["T"]
    return lti.make_tf(num, den, float(P.dt))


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
    feedforward_roughness : ndarray, shape (iterations + 1,)
        Expected RMS sample-to-sample change of the feedforward of trials 0..iterations,
        ``sqrt(E |Δuf_j|² / (N - 1))`` (N): what the learning adds to the servo's work.
    command_roughness : ndarray, shape (iterations + 1,)
        The same for the servo command ``u = C S (r + uf - n)`` (degrees), the noise of
        the trial itself included; nan without the loop's ``C S`` map.
    """

    error_norms: Array
    noise_free_norms: Array
    noise_std_n: float
    feedforward_roughness: Array = field(default_factory=lambda: np.zeros(0))
    command_roughness: Array = field(default_factory=lambda: np.zeros(0))

    def converged_n(self, first: int) -> float:
        """Mean predicted error norm of iterations ``first``..last (N)."""
        return float(np.mean(self.error_norms[min(first, self.error_norms.size - 1) :]))

    def converged_roughness(self, first: int) -> tuple[float, float]:
        """Mean feedforward (N) and command (degrees) roughness of iterations ``first``..last."""
        k = min(first, self.error_norms.size - 1)
        return (
            float(np.mean(self.feedforward_roughness[k:])),
            float(np.mean(self.command_roughness[k:])),
        )


def predict(
    law: Law,
    true_loop: control.TransferFunction | Sequence[control.TransferFunction],
    reference: npt.ArrayLike,
    iterations: int,
    noise_std_n: float = 0.0,
    initial_error: npt.ArrayLike | None = None,
    input_noise: tuple[Sequence[control.TransferFunction], float] | None = None,
    command_maps: Sequence[control.TransferFunction] | None = None,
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
    command_maps : sequence of control.TransferFunction, optional
        One ``C S`` map per loop (from ``r + uf - n`` to the servo command), for the
        predicted command roughness; without it that is nan.
    """
    r = np.asarray(reference, dtype=float)
    n = r.size
    if not 1 <= n <= MAX_LIFTED_SAMPLES:
        raise ConvergenceError(
            f"expected 1..{MAX_LIFTED_SAMPLES} samples for the lifted prediction, found {n}"
        )
    q_maps, q_std = input_noise if input_noise is not None else ([], 0.0)
    loops = [true_loop] if isinstance(true_loop, control.TransferFunction) else list(true_loop)
    eye, zeros = np.eye(n), np.zeros((n, n))
    updates = _lifted_updates(law, iterations, n)
    # E |A x|² = |A E x|² + <X, AᵀA> (X: covariance of x): each iteration needs X alone
    Dl = np.diff(eye, axis=0)  # first differences, (N - 1) x N
    gram_d = Dl.T @ Dl
    noisy = noise_std_n > 0 or q_std > 0
    out = []
    for i, loop in enumerate(loops):
        loop_key = ("loop", _coefficients(loop), n)
        Tl, gram_t = _LIFTED.get(loop_key, _lifted_gram, loop, n)
        W = eye - Tl
        V = None
        if q_std > 0:
            qm = q_maps[i]
            V = _LIFTED.get(("input", _coefficients(qm), n), lti.lifted, qm, n)
        e0 = r - Tl @ r if initial_error is None else np.asarray(initial_error, dtype=float)
        mean = np.zeros(n)
        X = np.zeros((n, n))
        var_w = noise_std_n**2 * float(np.sum(W * W))
        if V is not None:
            var_w += q_std**2 * float(np.sum(V * V))
        rms = np.empty(iterations + 1)
        free = np.empty(iterations + 1)
        rough_f = np.empty(iterations + 1)
        rough_u = np.full(iterations + 1, np.nan)
        DU: Array | None = None
        gram_u = zeros
        if command_maps is not None:
            cs = command_maps[i]
            DU, gram_u = _LIFTED.get(("command", _coefficients(cs), n), _lifted_gram, cs, n, Dl)
        trial = noise_std_n**2 * float(np.sum(DU * DU)) if DU is not None else 0.0

        # where the updates so far are kept, so is the state they lead to (_STATES)
        state: tuple[Any, ...] | None = (
            "start",
            loop_key,
            e0.tobytes(),
            noise_std_n,
            q_std,
            None if V is None else _coefficients(q_maps[i]),
        )
        lifted_loop = _LiftedLoop(Tl, W, e0, noise_std_n, V, q_std)
        for j in range(iterations + 1):
            em = e0 - Tl @ mean
            free[j] = float(np.linalg.norm(em))
            spread = float(np.vdot(X, gram_t)) if noisy else 0.0
            rms[j] = math.sqrt(max(em @ em + spread + var_w, 0.0))
            rough_f[j] = _rms_of(np.diff(mean), X, gram_d, n)
            if DU is not None:
                rough_u[j] = math.sqrt(
                    _rms_of(DU @ (r + mean), X, gram_u, n) ** 2 + trial / (n - 1)
                )
            if j == iterations:
                break
            update = updates[j]
            if state is None or update.key is None:
                state = None
                mean, X = _advance(update, loop_key, lifted_loop, mean, X, j == 0)
            else:
                state = (state, update.key, update.gain)
                step = (update, loop_key, lifted_loop, mean, X, j == 0)
                mean, X = _STATES.get(state, _advance, *step)
        out.append(Prediction(rms, free, float(noise_std_n), rough_f, rough_u))
    return out[0] if isinstance(true_loop, control.TransferFunction) else out


@dataclass(frozen=True)
class _LiftedLoop:
    """One loop's lifted T, ``W = I - T``, start error e0 and the noise that enters."""

    T: Array
    W: Array
    e0: Array
    std_n: float
    """Sensor noise σ (N)."""
    input_map: Array | None
    input_std: float


def _advance(
    update: _Update,
    loop_key: tuple[Any, ...],
    loop: _LiftedLoop,
    mean: Array,
    X: Array,
    first: bool,
) -> tuple[Array, Array]:
    """The feedforward's mean and covariance after one more update."""
    M, BB = _kept_step(update, loop_key, loop.T, loop.W)
    G = update.error_map
    mean = M @ mean + G @ loop.e0
    if loop.std_n > 0 or loop.input_std > 0:  # X_0 = 0: X_1 is the noise alone
        X = loop.std_n**2 * BB if first else M @ X @ M.T + loop.std_n**2 * BB
        if loop.input_map is not None:
            Bq = G @ loop.input_map
            X = X + loop.input_std**2 * (Bq @ Bq.T)
    return mean, X


@dataclass(frozen=True)
class _Update:
    """One lifted update ``uf' = A uf + G e``; a LearningLaw's is ``G = gain G0`` with G0
    (and so A - G T and the noise's ``B Bᵀ`` up to the gain) shared by all its gains."""

    A: Array
    G0: Array
    gain: float
    key: tuple[Any, ...] | None
    """Where A and G0 are kept (None: a law whose updates are not kept)."""

    @property
    def error_map(self) -> Array:
        """G, the update's map from the error."""
        return self.G0 if self.gain == 1.0 else self.gain * self.G0


def _lifted_updates(law: Law, iterations: int, n: int) -> list[_Update]:
    """The updates 0..iterations-1, lifted from ``law.update`` itself.

    A LearningLaw's, ``D (uf + γ_j L e)``, depend on j only through γ_j, linearly: its A
    and its G at unit gain are lifted once and kept under the key (L, D, N) for every gain
    and the next law with the same filters (a learning design predicts three gain
    schedules of every D). Other laws are lifted update by update, not kept.
    """
    eye, zeros = np.eye(n), np.zeros((n, n))
    if type(law) is not LearningLaw:  # a subclass may update differently
        return [
            _Update(law.update(eye, zeros, j).T, law.update(zeros, eye, j).T, 1.0, None)
            for j in range(iterations)
        ]
    filters = (_coefficients(law.L), None if law.D is None else _coefficients(law.D))
    key: tuple[Any, ...] = ("learning law", *filters, law.zero_phase, n)

    def lift(feedforward: Array, error: Array) -> Array:
        return LearningLaw(law.L, law.D, 1.0, law.zero_phase).update(feedforward, error).T

    A = _LIFTED.get((*key, "A"), lift, eye, zeros)
    G0 = _LIFTED.get((*key, "G"), lift, zeros, eye)
    return [_Update(A, G0, law.gain_at(j), key) for j in range(iterations)]


def _kept_step(
    update: _Update, loop_key: tuple[Any, ...], Tl: Array, W: Array
) -> tuple[Array, Array]:
    """``M = A - G T`` and ``B Bᵀ`` (``B = G W``: how the noise enters) of one update; for a
    kept update ``G0 T`` and ``B0 B0ᵀ`` are kept per loop and scaled by its gain."""

    def unit() -> tuple[Array, Array]:
        B0 = update.G0 @ W
        return update.G0 @ Tl, B0 @ B0.T

    GT, BB = unit() if update.key is None else _LIFTED.get((update.key, loop_key), unit)
    g = update.gain
    return update.A - g * GT, g * g * BB


def _coefficients(G: control.TransferFunction) -> tuple[bytes, bytes, float]:
    num, den, dt = lti.parts(G)
    return num.tobytes(), den.tobytes(), dt


def _lifted_gram(
    G: control.TransferFunction, n: int, rows: Array | None = None
) -> tuple[Array, Array]:
    """G lifted over n samples (times ``rows`` from the left) and its Gram matrix ``AᵀA``."""
    A = lti.lifted(G, n) if rows is None else rows @ lti.lifted(G, n)
    return A, A.T @ A


class _Kept:
    """Arrays computed once per key and kept read-only; the least recently used are
    forgotten past a byte budget. Thread-safe (designs may run in threads)."""

    def __init__(self, budget_bytes: int) -> None:
        self.budget_bytes = budget_bytes
        self._arrays: dict[tuple[Any, ...], tuple[Array, ...]] = {}
        self._bytes = 0
        self._lock = threading.Lock()

    def get(self, key: tuple[Any, ...], compute: Callable[..., Any], *args: Any) -> Any:
        """``compute(*args)`` (an array or a tuple of arrays), once per key."""
        with self._lock:
            kept = self._arrays.pop(key, None)
            if kept is not None:  # the most recently used last: forgotten last
                self._arrays[key] = kept
        if kept is not None:
            return kept if len(kept) > 1 else kept[0]
        value = compute(*args)
        arrays = value if isinstance(value, tuple) else (value,)
        for a in arrays:
            a.flags.writeable = False
        size = sum(a.nbytes for a in arrays)
        with self._lock:
            if key not in self._arrays and size <= self.budget_bytes:
                while self._arrays and self._bytes + size > self.budget_bytes:
                    self._bytes -= sum(a.nbytes for a in self._arrays.pop(next(iter(self._arrays))))
                self._arrays[key] = arrays
                self._bytes += size
        return value

    def clear(self) -> None:
        """Forget everything (a benchmark's cold start)."""
        with self._lock:
            self._arrays.clear()
            self._bytes = 0


_LIFTED = _Kept(16 * 2**20)
"""What a prediction lifts: it depends only on coefficients, trial length and gain (the
key), and a learning design predicts many laws on the same few loops."""
_STATES = _Kept(4 * 2**20)
"""The feedforward's mean and covariance after each update, keyed by the loop, the start,
the noise and the updates so far: the gain schedules of one D share their first updates
(a design predicts them one after the other)."""


def _rms_of(mean_of_ax: Array, X: Array, gram: Array, n: int) -> float:
    """``sqrt(E |A x|² / (N - 1))`` from ``A E x``, the covariance X of x and ``AᵀA``."""
    total = float(mean_of_ax @ mean_of_ax) + float(np.vdot(X, gram))
    return math.sqrt(max(total, 0.0) / max(n - 1, 1))
