"""Identification of the finger's servo-to-force dynamics: ARX models by (recursive) least squares.

The model is ARX(na, nb, nk) from servo position u (degrees, relative to contact) to
fingertip force y (N)::

    y[k] + a1 y[k-1] + ... + a_na y[k-na] = b1 u[k-nk] + ... + b_nb u[k-nk-nb+1]

so that ``P(z) = z^-nk (b1 + b2 z^-1 + ...) / (1 + a1 z^-1 + ...)``; ARX(2, 2, 1) is the
paper's ``(b1 z + b2)/(z² + a1 z + a2)``. The parameter vector is
``theta = [a1 .. a_na, b1 .. b_nb]``.

Two estimators. :func:`fit_arx` is the paper's: least squares (recursive or batch) on the
one-step prediction. It is biased when the noise is on the measured force rather than in
the equation, and when the force has an offset (the servo signal is taken relative to
where the force passed the contact threshold, not to where force would be zero): on the
paper's plant with a 1.5 N offset and 0.15 N of sensor noise its DC gain comes out
10-20 % high and its poles slower. :func:`fit_oe` is the output-error fit (MATLAB's
``oe``): it minimizes the error of the *simulated* response, with the offset and the
initial state as parameters of their own, which is the maximum-likelihood fit for white
noise on the force reading and unbiased under an offset. The campaign designs from it.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import control
import numpy as np
import numpy.typing as npt
import scipy.optimize
import scipy.signal

from graspilc.errors import DataError, IdentificationError
from graspilc.lti import make_tf
from graspilc.objects import SAMPLE_PERIOD_S
from graspilc.readfile import read_text

__all__ = [
    "FitMode",
    "TIME_COLUMNS",
    "INDEX_COLUMNS",
    "SERVO_COLUMNS",
    "FORCE_COLUMNS",
    "ArxModel",
    "regressors",
    "RecursiveLeastSquares",
    "fit_arx",
    "fit_oe",
    "first_order",
    "validation_fit_percent",
    "estimated_offset",
    "CANCEL_DISTANCE",
    "SLOW_POLE_FRACTION",
    "model_problems",
    "format_root",
    "fit_oe_delay",
    "DELAY_SETTLE_SAMPLES",
    "DELAY_LEAD_FRACTION",
    "delay_fit_percent",
    "fit_arx_delay",
    "trim_to_contact",
    "GraspLog",
    "load_csv",
]

Array = npt.NDArray[np.float64]
FitMode = Literal["simulation", "one_step"]

TIME_COLUMNS = ("time_s", "time", "t")
INDEX_COLUMNS = ("sample", "index", "k")
SERVO_COLUMNS = ("servo_deg", "servo", "position_deg", "position", "u")
FORCE_COLUMNS = ("force_n", "force", "y")
LOG_LIMIT_BYTES = 64 << 20
"""Largest log read (bytes): about two million rows, hours at the board's period."""
PERIOD_RANGE_S = (1e-4, 10.0)
"""Sample periods a log may have (s): 10 kHz to one sample in 10 s."""


@dataclass(frozen=True)
class ArxModel:
    """An identified ARX model.

    Attributes
    ----------
    na, nb, nk : int
        Orders of the output and input polynomials and the input delay (samples).
    dt : float
        Sample period (s).
    theta : ndarray
        ``[a1 .. a_na, b1 .. b_nb]``.
    method : str
        ``"rls"``, ``"batch"`` or ``"oe"``.
    history : ndarray, shape (n_updates, na + nb)
        Parameter vector after each RLS update (one row for batch least squares).
    offset_n : float
        Constant force on the output, ``y = P u + offset_n`` (N); 0 for plain ARX.
    covariance : ndarray, shape (na + nb, na + nb)
        Covariance of ``theta`` (empty when the estimator gives none).
    """

    na: int
    nb: int
    nk: int
    dt: float
    theta: Array
    method: str = "batch"
    history: Array = field(default_factory=lambda: np.zeros((0, 0)))
    offset_n: float = 0.0
    covariance: Array = field(default_factory=lambda: np.zeros((0, 0)))

    @property
    def dc_gain(self) -> float:
        """Steady-state force per degree, ``P(1)`` (N/deg)."""
        return float(self.num.sum() / self.den.sum())

    @property
    def lag(self) -> int:
        """Samples of history one prediction needs."""
        return max(self.na, self.nk + self.nb - 1)

    @property
    def den(self) -> Array:
        """Denominator in descending powers of z (monic)."""
        return np.concatenate([[1.0], self.theta[: self.na], np.zeros(self.lag - self.na)])

    @property
    def num(self) -> Array:
        """Numerator in descending powers of z, leading zeros removed."""
        b = np.concatenate([np.zeros(self.nk), self.theta[self.na :]])
        b = np.concatenate([b, np.zeros(self.lag + 1 - b.size)])
        nz = np.flatnonzero(b)
        return b[nz[0] :] if nz.size else np.zeros(1)

    @property
    def tf(self) -> control.TransferFunction:
        """The model as a discrete ``control.TransferFunction`` with period ``dt``."""
        return make_tf(self.num, self.den, self.dt)

    def simulate(self, u: npt.ArrayLike, y: npt.ArrayLike) -> Array:
        """Free-run output from the input, started from the first ``lag`` measured outputs,
        plus the offset."""
        return _run(self, _as_signal(u, "u"), _as_signal(y, "y"), free=True)

    def predict(self, u: npt.ArrayLike, y: npt.ArrayLike) -> Array:
        """One-step-ahead prediction from measured past outputs and inputs."""
        return _run(self, _as_signal(u, "u"), _as_signal(y, "y"), free=False)

    def fit_percent(
        self, u: npt.ArrayLike, y: npt.ArrayLike, mode: FitMode = "simulation"
    ) -> float:
        """Fit % = 100 (1 - ||y - ŷ|| / ||y - mean(y)||) after the first ``lag`` samples.

        Parameters
        ----------
        u, y : array_like
            Servo position (degrees) and force (N) of a log, as used for fitting.
        mode : {"simulation", "one_step"}
            Free run from the input, or one-step-ahead prediction.
        """
        if mode not in ("simulation", "one_step"):
            raise DataError(f"expected fit mode 'simulation' or 'one_step', found {mode!r}")
        ys = _as_signal(y, "y")
        yhat = self.simulate(u, ys) if mode == "simulation" else self.predict(u, ys)
        k = self.lag
        spread = np.linalg.norm(ys[k:] - ys[k:].mean())
        if spread == 0:
            raise DataError("the measured force is constant; fit % is undefined")
        return float(100.0 * (1.0 - np.linalg.norm(ys[k:] - yhat[k:]) / spread))


def _as_signal(x: npt.ArrayLike, name: str) -> Array:
    a = np.asarray(x, dtype=float)
    if a.ndim != 1:
        raise DataError(f"expected {name} as a 1-D array of samples, found shape {a.shape}")
    if not np.all(np.isfinite(a)):
        bad = int(np.flatnonzero(~np.isfinite(a))[0])
        raise DataError(f"{name} has a NaN or infinite value at sample {bad}; clean the log first")
    return a


def _run(model: ArxModel, u: Array, y: Array, free: bool) -> Array:
    if u.size != y.size:
        raise DataError(f"expected u and y of equal length, found {u.size} and {y.size}")
    a, b = model.theta[: model.na], model.theta[model.na :]
    # A y = B u + A(1) c for y = B/A u + c: the offset enters the recursion as a constant
    const = model.offset_n * (1.0 + a.sum())
    out = y.astype(float).copy()
    src = out if free else y
    for k in range(model.lag, y.size):
        past_y = src[k - model.na : k][::-1] if model.na else np.zeros(0)
        lo = k - model.nk - model.nb + 1
        past_u = u[lo : k - model.nk + 1][::-1]
        out[k] = -a @ past_y + b @ past_u + const
    return out


def regressors(u: Array, y: Array, na: int, nb: int, nk: int) -> tuple[Array, Array]:
    """Regressor matrix Φ (rows ``[-y[k-1..k-na], u[k-nk..k-nk-nb+1]]``) and targets y[k]."""
    lag = max(na, nk + nb - 1)
    rows = []
    for k in range(lag, y.size):
        rows.append(np.concatenate([-y[k - na : k][::-1], u[k - nk - nb + 1 : k - nk + 1][::-1]]))
    return np.asarray(rows, dtype=float).reshape(-1, na + nb), y[lag:]


class RecursiveLeastSquares:
    """Recursive least squares with exponential forgetting.

    Parameters
    ----------
    n_params : int
        Length of the parameter vector.
    forgetting : float
        Forgetting factor λ in (0, 1]; 1 weighs all samples equally.
    initial_covariance : float
        The covariance starts as ``initial_covariance · I`` (large = little prior trust).
    """

    def __init__(self, n_params: int, forgetting: float = 1.0, initial_covariance: float = 1e4):
        if not 0.0 < forgetting <= 1.0:
            raise DataError(f"expected a forgetting factor in (0, 1], found {forgetting}")
        if initial_covariance <= 0:
            raise DataError(f"expected a positive initial covariance, found {initial_covariance}")
        self.forgetting = forgetting
        self.theta = np.zeros(n_params)
        self.covariance = initial_covariance * np.eye(n_params)

    def update(self, phi: Array, target: float) -> Array:
        """Take one regressor row and its measured output; return the new parameters."""
        p_phi = self.covariance @ phi
        gain = p_phi / (self.forgetting + phi @ p_phi)
        self.theta = self.theta + gain * (target - phi @ self.theta)
        cov = (self.covariance - np.outer(gain, p_phi)) / self.forgetting
        # Keep the covariance exactly symmetric: round-off asymmetry grows under
        # forgetting until the estimate diverges.
        self.covariance = 0.5 * (cov + cov.T)
        return self.theta


def fit_arx(
    u: npt.ArrayLike,
    y: npt.ArrayLike,
    na: int = 2,
    nb: int = 2,
    nk: int = 1,
    dt: float = SAMPLE_PERIOD_S,
    method: Literal["rls", "batch"] = "rls",
    forgetting: float = 1.0,
    initial_covariance: float = 1e4,
) -> ArxModel:
    """Identify an ARX(na, nb, nk) model from servo position u to force y.

    Parameters
    ----------
    u : array_like
        Servo position per sample (degrees, relative to contact).
    y : array_like
        Fingertip force per sample (N).
    na, nb, nk : int
        Model orders and input delay (samples); nk >= 1 keeps the model strictly proper.
    dt : float
        Sample period (s).
    method : {"rls", "batch"}
        Recursive least squares (keeps the parameter history) or batch least squares.
    forgetting, initial_covariance : float
        RLS forgetting factor and initial covariance scale.

    Returns
    -------
    ArxModel
    """
    us, ys = _as_signal(u, "u"), _as_signal(y, "y")
    if us.size != ys.size:
        raise DataError(f"expected u and y of equal length, found {us.size} and {ys.size}")
    if na < 0 or nb < 1 or nk < 0:
        raise IdentificationError(f"expected na >= 0, nb >= 1, nk >= 0, found {na}, {nb}, {nk}")
    if not dt > 0:
        raise DataError(f"expected a positive sample period in seconds, found {dt}")
    lag = max(na, nk + nb - 1)
    needed = lag + 2 * (na + nb)
    if ys.size < needed:
        raise IdentificationError(
            f"ARX({na},{nb},{nk}) needs at least {needed} samples "
            f"({na + nb} parameters, {lag} of history), found {ys.size}; record a longer log"
        )
    if np.ptp(us) == 0:
        raise IdentificationError(
            "the servo position is constant: the input does not excite the plant; "
            "record a log with a step or a varying position command"
        )
    phi, target = regressors(us, ys, na, nb, nk)
    if method == "batch":
        theta = np.asarray(np.linalg.lstsq(phi, target, rcond=None)[0], dtype=float)
        return ArxModel(na, nb, nk, dt, theta, "batch", theta[None, :])
    if method != "rls":
        raise IdentificationError(f"expected method 'rls' or 'batch', found {method!r}")
    rls = RecursiveLeastSquares(na + nb, forgetting, initial_covariance)
    history = np.array([rls.update(row, t).copy() for row, t in zip(phi, target, strict=True)])
    return ArxModel(na, nb, nk, dt, rls.theta.copy(), "rls", history)


OE_STARTS = (0.3, 0.6, 0.85)
"""Double real poles the output-error search starts from, besides the ARX estimate: the
simulated error is not convex in the poles, so one start can end in a local minimum."""


def _step_up(k: Array) -> Array:
    """Monic polynomial ``[1, a1 .. a_n]`` from reflection coefficients (all |k| < 1 is
    exactly the stable set, so a search over ``k = tanh(p)`` never leaves it)."""
    a = np.ones(1)
    for ki in k:
        a = np.append(a, 0.0)
        a = a + ki * a[::-1]
    return a


def _step_down(a: Array) -> Array:
    """Reflection coefficients of a monic polynomial (inverse of :func:`_step_up`)."""
    a = np.asarray(a, dtype=float).copy()
    k = np.zeros(a.size - 1)
    for m in range(a.size - 1, 0, -1):
        k[m - 1] = a[m]
        if abs(k[m - 1]) >= 1.0:
            raise IdentificationError("step-down of a polynomial with a root on or outside |z| = 1")
        a = (a[:m] - k[m - 1] * a[m:0:-1]) / (1.0 - k[m - 1] ** 2)
    return k


def _stable(den: Array, radius: float = 0.98) -> Array:
    """``den`` with every root outside ``radius`` moved inside it (reflected, then capped)."""
    roots = np.roots(den) if den.size > 1 else np.zeros(0)
    big = np.abs(roots) > radius
    roots[big] = roots[big] / np.abs(roots[big]) ** 2
    roots = np.where(np.abs(roots) > radius, roots / np.abs(roots) * radius, roots)
    return np.real(np.poly(roots)) if roots.size else np.ones(1)


def _oe_columns(u: Array, den: Array, nb: int, nk: int, lag: int) -> Array:
    """Columns of the simulated response, linear in ``(b, initial state, offset)`` for
    a fixed denominator: ``ŷ = [X | H | 1] β``.

    ``X[:, j]`` is the response to ``b_{j+1}`` alone, ``H[:, i]`` the free response from
    the i-th of the first ``lag`` samples (they are free parameters: the log starts
    mid-motion, with a state the approach left), and the last column the offset.
    """
    n = u.size
    inputs = np.zeros((n, nb + lag + 1))
    for j in range(nb):
        inputs[lag:, j] = u[lag - nk - j : n - nk - j]
    for i in range(lag):
        inputs[:lag, nb + i] = np.convolve(den, np.eye(lag)[i])[:lag]
    # one filter call for every column (the same arithmetic column by column); the offset
    # column stays ones
    inputs[:, :-1] = scipy.signal.lfilter([1.0], den, inputs[:, :-1], axis=0)
    inputs[:, -1] = 1.0
    return inputs


ZERO_TEST = 6.63
"""Chi-square(1) at 1 %: how much better (``N log`` of the SSE ratio) the free fit's zero
outside ``max_zero`` must explain the log before :func:`fit_oe` keeps it there."""


def _oe_solve(
    u: Array, y: Array, den: Array, nb: int, nk: int, lag: int, max_zero: float | None = None
) -> tuple[Array, Array, Array]:
    """The linear parameters' least squares for one denominator: ``(beta, yhat, basis)``,
    ``basis`` the columns ``yhat`` is the projection of ``y`` on (two tied into one on
    the zero's boundary)."""
    cols = _oe_columns(u, den, nb, nk, lag)
    beta = np.asarray(np.linalg.lstsq(cols, y, rcond=None)[0], dtype=float)
    basis = cols
    if max_zero is not None and nb == 2 and abs(beta[1]) > max_zero * abs(beta[0]):
        # The zero -b2/b1 lies beyond max_zero: the best fit with it inside is on the
        # boundary, b2 = ±max_zero b1 (a convex problem in b for this denominator).
        best = None
        for ratio in (max_zero, -max_zero):
            tied = np.column_stack([cols[:, 0] + ratio * cols[:, 1], cols[:, 2:]])
            x = np.asarray(np.linalg.lstsq(tied, y, rcond=None)[0], dtype=float)
            r = y - tied @ x
            if best is None or r @ r < best[0]:
                best = (float(r @ r), np.concatenate([[x[0], ratio * x[0]], x[1:]]), tied)
        assert best is not None
        beta, basis = best[1], best[2]
    return beta, np.asarray(cols @ beta, dtype=float), basis


def _oe_sensitivity(y0: Array, den: Array, lag: int) -> Array:
    """``d yhat / d a_i`` (i = 1 .. na) with the linear parameters held: the simulated
    output without offset, delayed i samples and filtered by -1/A, from sample ``lag`` on
    (the first ``lag`` samples are parameters of their own)."""
    na, n = den.size - 1, y0.size
    w = np.zeros((n, na))
    for i in range(1, na + 1):
        w[lag:, i - 1] = -y0[lag - i : n - i]
    return np.asarray(scipy.signal.lfilter([1.0], den, w, axis=0), dtype=float)


def _step_up_jacobian(k: Array) -> Array:
    """``d [a1 .. a_n] / d k`` of :func:`_step_up`: ``[1 + k2, k1; 0, 1]`` for two
    coefficients (``a = [1, k1 (1 + k2), k2]``); beyond, a central difference, exact at any
    width because the polynomial is affine in each ``k_m`` alone."""
    if k.size == 1:
        return np.ones((1, 1))
    if k.size == 2:
        return np.array([[1.0 + k[1], k[0]], [0.0, 1.0]])
    cols = []
    for m in range(k.size):
        e = np.zeros(k.size)
        e[m] = 0.5
        cols.append(_step_up(k + e)[1:] - _step_up(k - e)[1:])
    return np.column_stack(cols)


def fit_oe(
    u: npt.ArrayLike,
    y: npt.ArrayLike,
    na: int = 2,
    nb: int = 2,
    nk: int = 1,
    dt: float = SAMPLE_PERIOD_S,
    max_zero: float | None = None,
    start: npt.ArrayLike | None = None,
) -> ArxModel:
    """Output-error fit of ``y = z^-nk B/A u + offset``: least squares on the simulated
    response, not the one-step prediction.

    The parameters are the stable denominator (searched over its reflection coefficients,
    so every model tried is stable), the numerator, the offset and the first ``lag``
    samples of the simulated state; for a given denominator the rest enter linearly and
    are solved exactly (separable least squares), so the search is over ``na`` numbers
    only, started from the ARX-with-offset estimate and from :data:`OE_STARTS`.

    Parameters
    ----------
    u : array_like
        Servo position per sample (degrees, relative to contact).
    y : array_like
        Fingertip force per sample (N).
    na, nb, nk : int
        Model orders and input delay (samples, >= 1).
    dt : float
        Sample period (s).
    max_zero : float, optional
        With ``nb = 2``: keep the numerator's zero within this radius unless the data
        show it outside (:data:`ZERO_TEST`). A design that inverts the plant needs it
        inside the unit circle, and a zero near -1 is what the data show least, so noise
        puts it outside; a plant whose zero is really there keeps it.
    start : array_like, optional
        A stable denominator ``[1, a1 .. a_na]`` to search from alone (a model of the same
        plant, known to be near), instead of the ARX estimate and :data:`OE_STARTS`.

    Returns
    -------
    ArxModel
        ``method="oe"``, with ``offset_n`` and the covariance of ``theta`` (from the
        residual's variance and the Jacobian of the simulated response).
    """
    us, ys = _as_signal(u, "u"), _as_signal(y, "y")
    arx = fit_arx(us, ys, na, nb, nk, dt, method="batch")  # checks the log and the orders
    if nk < 1 or na < 1:
        raise IdentificationError(f"expected na >= 1 and nk >= 1 for an OE fit, found {na}, {nk}")
    lag = arx.lag
    if start is not None:
        starts = [_stable(np.asarray(start, dtype=float))]
        if starts[0].size != na + 1:
            raise IdentificationError(
                f"expected a start denominator of {na + 1} coefficients, found {starts[0].size}"
            )
    else:
        phi, target = regressors(us, ys, na, nb, nk)
        cols = np.column_stack([phi, np.ones(target.size)])
        with_offset = np.linalg.lstsq(cols, target, rcond=None)
        starts = [_stable(np.concatenate([[1.0], with_offset[0][:na]]))]
        starts += [np.real(np.poly(np.full(na, p))) for p in OE_STARTS]

    def search(bound: float | None) -> scipy.optimize.OptimizeResult:
        last: dict[str, Any] = {}

        def solved(p: Array) -> dict[str, Any]:
            if "p" not in last or not np.array_equal(last["p"], p):
                den = _step_up(np.tanh(p))
                beta, yhat, basis = _oe_solve(us, ys, den, nb, nk, lag, bound)
                last.update(p=p.copy(), den=den, offset=beta[-1], yhat=yhat, basis=basis)
            return last

        def residual(p: Array) -> Array:
            return ys - solved(p)["yhat"]

        def jacobian(p: Array) -> Array:
            # Variable projection (Kaufman): the residual's derivative is the output's
            # sensitivity to the poles with the part the linear parameters follow
            # projected out.
            s = solved(p)
            sens = _oe_sensitivity(s["yhat"] - s["offset"], s["den"], lag)
            q = np.linalg.qr(s["basis"])[0]
            sens -= q @ (q.T @ sens)
            k = np.tanh(p)
            return np.asarray(-sens @ (_step_up_jacobian(k) * (1.0 - k**2)), dtype=float)

        best: scipy.optimize.OptimizeResult | None = None
        for den0 in starts:
            p0 = np.arctanh(np.clip(_step_down(den0), -0.999, 0.999))
            r = scipy.optimize.least_squares(
                residual, p0, jac=jacobian, method="lm", xtol=1e-10, ftol=1e-12
            )
            if best is None or r.cost < best.cost:
                best = r
        assert best is not None
        return best

    best, bound = search(None), None
    b = _oe_solve(us, ys, _step_up(np.tanh(best.x)), nb, nk, lag)[0]
    if max_zero is not None and nb == 2 and abs(b[1]) > max_zero * abs(b[0]):
        # The free fit's zero lies beyond max_zero. Keep it inside unless the data show it
        # there: a likelihood-ratio test of the one constrained coefficient at 1 %
        # (N log(SSE_inside / SSE_free) against chi-square(1)'s 6.63).
        inside = search(max_zero)
        if ys.size * np.log(max(inside.cost, 1e-300) / max(best.cost, 1e-300)) < ZERO_TEST:
            best, bound = inside, max_zero
    den = _step_up(np.tanh(best.x))
    beta, yhat = _oe_solve(us, ys, den, nb, nk, lag, bound)[:2]
    theta = np.concatenate([den[1:], beta[:nb]])
    offset = float(beta[-1])
    # Jacobian of the simulated response in (a, b, initial state, offset)
    sens = _oe_sensitivity(yhat - offset, den, lag)
    jac = np.column_stack([sens, _oe_columns(us, den, nb, nk, lag)])
    resid = ys - yhat
    dof = max(ys.size - jac.shape[1], 1)
    cov = float(resid @ resid) / dof * np.linalg.pinv(jac.T @ jac)
    return ArxModel(na, nb, nk, dt, theta, "oe", theta[None, :], offset, cov[: na + nb, : na + nb])


def _free_response(model: ArxModel, u: Array, y: Array) -> tuple[Array, float]:
    """Simulated response with the model's dynamics and the log's own offset and initial
    state (least squares); also returns that offset (N)."""
    if u.size != y.size:
        raise DataError(f"expected u and y of equal length, found {u.size} and {y.size}")
    lag, nb = model.lag, model.nb
    if y.size <= 2 * lag + 2:
        raise IdentificationError(f"a log needs more than {2 * lag + 2} samples, found {y.size}")
    cols = _oe_columns(u, model.den[: model.na + 1], nb, model.nk, lag)
    forced = cols[:, :nb] @ model.theta[model.na :]
    free = cols[:, nb:]
    beta = np.linalg.lstsq(free, y - forced, rcond=None)[0]
    return forced + free @ beta, float(beta[-1])


def estimated_offset(model: ArxModel, u: npt.ArrayLike, y: npt.ArrayLike) -> float:
    """The force offset of a log under a model's dynamics (N), ``y = P u + offset``.

    The least-squares offset with the log's own initial state; for the log an output-error
    model was fitted on it is that model's ``offset_n``.
    """
    return _free_response(model, _as_signal(u, "u"), _as_signal(y, "y"))[1]


def validation_fit_percent(model: ArxModel, u: npt.ArrayLike, y: npt.ArrayLike) -> float:
    """Simulation fit (%) of a model on a log it was not fitted on.

    The dynamics (``theta``) are the model's; the offset and the initial state are the
    log's own (each grasp finds its contact a little differently and starts mid-motion),
    fitted by least squares, three numbers for ARX(2, 2, 1). Scored after the first
    ``lag`` samples, as :meth:`ArxModel.fit_percent`.
    """
    us, ys = _as_signal(u, "u"), _as_signal(y, "y")
    yhat, _ = _free_response(model, us, ys)
    lag = model.lag
    spread = np.linalg.norm(ys[lag:] - ys[lag:].mean())
    if spread == 0:
        raise DataError("the measured force is constant; fit % is undefined")
    return float(100.0 * (1.0 - np.linalg.norm(ys[lag:] - yhat[lag:]) / spread))


CANCEL_DISTANCE = 0.1
"""A pole and a zero of a second-order model closer than this nearly cancel: the data see
only the small residue of that mode, so its pole is not supported (the model is refitted
at first order)."""
SLOW_POLE_FRACTION = 1.0 / 3.0
"""A pole whose time constant is longer than this fraction of the log is not supported:
the log never shows that mode settle."""


def model_problems(model: ArxModel, duration_s: float) -> list[str]:
    """What is wrong with an identified model, in plain words (empty: nothing).

    Checks, by name: *unstable* (a pole on or outside the unit circle: a held servo would
    give a force growing without bound); *sign* (the DC gain is not positive: the force
    does not rise as the servo closes; or the first input coefficient has the other sign
    than the DC gain, a *sign-inconsistent delay*: the model answers a step first the wrong
    way, which a force on a closing finger does not); *unsupported* (a pole slower than
    :data:`SLOW_POLE_FRACTION` of the log, or a pole and a zero within
    :data:`CANCEL_DISTANCE` of each other: the data cannot support that mode).

    Parameters
    ----------
    model : ArxModel
        The model.
    duration_s : float
        Length of the log it was fitted on (s).
    """
    problems = []
    num, den = model.num, model.den
    common = min(_trailing_zeros(num), _trailing_zeros(den))  # z/z of a first-order model
    num, den = num[: num.size - common], den[: den.size - common]
    poles = np.roots(den) if den.size > 1 else np.zeros(0)
    zeros = np.roots(num) if num.size > 1 else np.zeros(0)
    delay = np.abs(poles) == 0.0  # z^-nk: poles at the origin are the delay, not a mode
    poles = poles[~delay]
    if poles.size and np.max(np.abs(poles)) >= 1.0:
        worst = poles[np.argmax(np.abs(poles))]
        return [
            f"unstable: a pole at {format_root(worst)} (|z| = {abs(worst):.3f} >= 1) says a held "
            "servo gives a force that grows without bound; the log does not determine the "
            "dynamics"
        ]
    gain = model.dc_gain
    if not gain > 0:
        problems.append(
            f"sign: the DC gain is {gain:.3g} N/deg, not positive: the force does not rise as "
            "the servo closes (a finger slipping off, or servo and sensor of different fingers)"
        )
    b1 = model.theta[model.na]
    if gain > 0 and b1 < 0:
        problems.append(
            f"sign-inconsistent delay: with {model.nk} sample(s) of delay the first input "
            f"coefficient is {b1:.3g}, against a DC gain of {gain:.3g} N/deg: the model answers "
            "a step first the wrong way, the plant answers later"
        )
    tau = [-model.dt / np.log(abs(p)) for p in poles if 0 < abs(p) < 1]
    if tau and max(tau) > SLOW_POLE_FRACTION * duration_s:
        problems.append(
            f"unsupported: a time constant of {max(tau):.2f} s, longer than a third of the "
            f"{duration_s:.1f} s log, which never shows that mode settle"
        )
    for z in zeros:
        near = poles[np.abs(poles - z) < CANCEL_DISTANCE] if poles.size else poles
        if near.size:
            problems.append(
                f"unsupported: the pole at {format_root(near[0])} and the zero at "
                f"{format_root(z)} nearly cancel; the data see only the small residue of that "
                "mode"
            )
            break
    return problems


def _trailing_zeros(c: Array) -> int:
    nz = np.flatnonzero(c)
    return int(c.size - 1 - nz[-1]) if nz.size else 0


def format_root(r: complex) -> str:
    """A root as text: ``-0.786`` or ``0.511+0.341j``."""
    r = complex(r)
    return f"{r.real:.3f}" if abs(r.imag) < 1e-9 else f"{r.real:.3f}{r.imag:+.3f}j"


def first_order(
    model: ArxModel, u: npt.ArrayLike, y: npt.ArrayLike, start: npt.ArrayLike | None = None
) -> ArxModel:
    """First-order output-error fit of a log, written as ``model``'s (na, nb) structure
    (``a2 = b2 = 0``; so is the covariance); ``start`` as :func:`fit_oe`."""
    first = fit_oe(u, y, 1, 1, model.nk, model.dt, start=start)
    theta = np.zeros(model.na + model.nb)
    theta[0], theta[model.na] = first.theta
    cov = np.zeros((theta.size, theta.size))
    keep = [0, model.na]
    cov[np.ix_(keep, keep)] = first.covariance
    return ArxModel(
        model.na, model.nb, model.nk, model.dt, theta, "oe", theta[None, :], first.offset_n, cov
    )


def fit_oe_delay(
    u: npt.ArrayLike,
    y: npt.ArrayLike,
    na: int = 2,
    nb: int = 2,
    delays: range = range(1, 4),
    dt: float = SAMPLE_PERIOD_S,
    max_zero: float | None = None,
) -> tuple[ArxModel, dict[int, float], dict[int, list[str]]]:
    """Output-error model with the input delay chosen by its simulation fit.

    Every delay is fitted by :func:`fit_oe`; a model whose pole and zero nearly cancel
    or whose slow pole the log cannot show (*unsupported*, :func:`model_problems`) is
    refitted at first order, which is what such data support. A delay whose model is
    sign-inconsistent, unstable or unsupported even so is passed over; among the rest the
    best simulation fit (from sample ``max lag``, the same for every delay) wins, a
    shorter delay on a tie. ``max_zero`` bounds the zero as in :func:`fit_oe`.

    Returns
    -------
    model : ArxModel
        The chosen model (``model.nk`` its delay).
    fits : dict of int to float
        Simulation fit (%) of every delay tried, on the log.
    problems : dict of int to list of str
        What :func:`model_problems` found with each delay's model (empty: none).

    Raises
    ------
    IdentificationError
        Every delay's model has a problem; the message lists them.
    """
    if not delays or min(delays) < 1:
        raise IdentificationError(f"expected delays of 1 sample or more, found {list(delays)}")
    us, ys = _as_signal(u, "u"), _as_signal(y, "y")
    duration = us.size * dt
    models: dict[int, ArxModel] = {}
    problems: dict[int, list[str]] = {}
    for nk in delays:
        m = fit_oe(us, ys, na, nb, nk, dt, max_zero)
        found = model_problems(m, duration)
        if na >= 2 and any(p.startswith("unsupported") for p in found):
            m = first_order(m, us, ys)
            found = model_problems(m, duration)
        models[nk], problems[nk] = m, found
    start = max(m.lag for m in models.values())
    fits = {nk: _fit_from(m, us, ys, start) for nk, m in models.items()}
    good = {nk: f for nk, f in fits.items() if not problems[nk] and math.isfinite(f)}
    if not good:
        listed = "; ".join(f"delay {nk}: {', '.join(problems[nk])}" for nk in models)
        raise IdentificationError(f"no input delay gives a model the data support ({listed})")
    return models[max(good, key=lambda nk: (good[nk], -nk))], fits, problems


def _fit_from(model: ArxModel, u: Array, y: Array, start: int) -> float:
    """Simulation fit (%) from sample ``start``: the model's offset, its own initial state."""
    cols = _oe_columns(u, model.den[: model.na + 1], model.nb, model.nk, model.lag)
    nb = model.nb
    forced = cols[:, :nb] @ model.theta[model.na :]
    beta = np.linalg.lstsq(cols[:, nb:-1], y - forced - model.offset_n, rcond=None)[0]
    yhat = forced + cols[:, nb:-1] @ beta + model.offset_n
    spread = np.linalg.norm(y[start:] - y[start:].mean())
    if spread == 0:
        raise DataError("the measured force is constant; fit % is undefined")
    return float(100.0 * (1.0 - np.linalg.norm(y[start:] - yhat[start:]) / spread))


DELAY_SETTLE_SAMPLES = 12
"""Delays are scored up to this many samples after the input last moved: a long flat tail,
which every delay fits alike, would drown the difference between them."""


DELAY_LEAD_FRACTION = 0.15
"""A delay whose first input coefficient is below this fraction of their sum in magnitude is
too short: the model spends that coefficient on a sample the plant does not answer."""


def delay_fit_percent(
    u: npt.ArrayLike, y: npt.ArrayLike, na: int, nb: int, nk: int, start: int
) -> tuple[float, float]:
    """Simulation fit (%) of ARX(na, nb, nk) plus a constant, by batch least squares.

    The constant absorbs a force offset the plain model cannot (a contact position found a
    little late shifts the whole staircase), which would otherwise bias the comparison of
    delays. Scored from sample ``start`` on, the same for every delay compared. Also
    returns ``|b1| / sum |b|``, the weight of the first input coefficient.
    """
    us, ys = _as_signal(u, "u"), _as_signal(y, "y")
    phi, target = regressors(us, ys, na, nb, nk)
    phi = np.column_stack([phi, np.ones(target.size)])
    theta = np.linalg.lstsq(phi, target, rcond=None)[0]
    out = ys.copy()
    for k in range(max(na, nk + nb - 1), ys.size):
        past_u = us[k - nk - nb + 1 : k - nk + 1][::-1]
        out[k] = np.concatenate([-out[k - na : k][::-1], past_u, [1.0]]) @ theta
    spread = np.linalg.norm(ys[start:] - ys[start:].mean())
    if spread == 0:
        raise DataError("the measured force is constant; fit % is undefined")
    b = np.abs(theta[na : na + nb])
    lead = float(b[0] / b.sum()) if b.sum() > 0 else 0.0
    return float(100.0 * (1.0 - np.linalg.norm(ys[start:] - out[start:]) / spread)), lead


def fit_arx_delay(
    u: npt.ArrayLike,
    y: npt.ArrayLike,
    na: int = 2,
    nb: int = 2,
    delays: range = range(1, 4),
    dt: float = SAMPLE_PERIOD_S,
    method: Literal["rls", "batch"] = "rls",
) -> tuple[ArxModel, dict[int, float]]:
    """ARX(na, nb, nk) with the input delay nk chosen by simulation fit.

    A model fitted with too short a delay explains a delayed plant by a zero near or
    outside the unit circle and free-runs badly; one with too long a delay misses the
    first samples of the response. Each delay is scored by :func:`delay_fit_percent`
    (with a constant, on a common window that ends :data:`DELAY_SETTLE_SAMPLES` after the
    input last moved); a delay whose first input coefficient carries less than
    :data:`DELAY_LEAD_FRACTION` of the input's weight is too short and passed over (as
    long as a longer one is not); the best of the rest is fitted on the whole log as
    :func:`fit_arx` does.

    Parameters
    ----------
    u, y : array_like
        Servo position (degrees, relative to contact) and force (N).
    na, nb : int
        Model orders.
    delays : range
        Input delays to try (samples, >= 1 for a strictly proper model).
    dt : float
        Sample period (s).
    method : {"rls", "batch"}
        As for :func:`fit_arx`.

    Returns
    -------
    model : ArxModel
        The model with the chosen delay (``model.nk``).
    fits : dict of int to float
        Score (%) of every delay tried.
    """
    if not delays or min(delays) < 1:
        raise IdentificationError(f"expected delays of 1 sample or more, found {list(delays)}")
    models = {nk: fit_arx(u, y, na, nb, nk, dt, method) for nk in delays}  # checks the log
    start = max(m.lag for m in models.values())
    us, ys = _as_signal(u, "u"), _as_signal(y, "y")
    moves = np.flatnonzero(np.diff(us))
    end = max(moves[-1] + 1 + DELAY_SETTLE_SAMPLES, start + 4 * (na + nb + 1)) if moves.size else 0
    us, ys = (us[:end], ys[:end]) if 0 < end < us.size else (us, ys)
    scores = {nk: delay_fit_percent(us, ys, na, nb, nk, start) for nk in delays}
    fits = {nk: fit for nk, (fit, _) in scores.items()}
    finite = {nk: f for nk, f in fits.items() if math.isfinite(f)}
    if not finite:
        raise IdentificationError(
            f"no input delay in {list(delays)} gives a model whose simulation stays finite; "
            "check the log (the force must follow the servo)"
        )
    answered = {nk: f for nk, f in finite.items() if scores[nk][1] >= DELAY_LEAD_FRACTION}
    pool = answered or finite
    return models[max(pool, key=lambda nk: (pool[nk], -nk))], fits


def trim_to_contact(
    u: npt.ArrayLike, y: npt.ArrayLike, threshold_n: float = 0.2
) -> tuple[Array, Array, int]:
    """Keep the contact phase: from the first sample whose force exceeds the threshold.

    Parameters
    ----------
    u, y : array_like
        Servo position (degrees) and force (N) of the whole grasp.
    threshold_n : float
        Contact threshold (N).

    Returns
    -------
    u_rel : ndarray
        Servo position relative to the position at contact (degrees).
    y : ndarray
        Force from contact on (N).
    contact_index : int
        Index of the contact sample in the original log.
    """
    us, ys = _as_signal(u, "u"), _as_signal(y, "y")
    above = np.flatnonzero(ys > threshold_n)
    if above.size == 0:
        raise DataError(
            f"no sample has a force above the contact threshold {threshold_n} N "
            f"(largest force {ys.max() if ys.size else float('nan'):.3g} N); "
            "lower --contact-threshold or check the sensor"
        )
    k = int(above[0])
    return us[k:] - us[k], ys[k:], k


@dataclass(frozen=True)
class GraspLog:
    """A loaded grasp log: servo position (degrees), force (N), and its sample period (s)."""

    servo_deg: Array
    force_n: Array
    dt: float
    dt_assumed: bool = False
    """True when the log has a sample index and no ``dt`` was given (the hand's period)."""


def load_csv(path: str | Path, dt: float | None = None) -> GraspLog:
    """Load a grasp log from CSV.

    The header names a time column (``time_s``, ``time``, ``t``; seconds) or a
    sample-index column (``sample``, ``index``, ``k``; then ``dt`` gives the period,
    default 0.0568 s), a servo column (``servo_deg``, ``servo``, ``position_deg``,
    ``position``, ``u``) and a force column (``force_n``, ``force``, ``y``).

    Raises
    ------
    DataError
        Missing columns (the ones found are listed), a non-numeric cell (its line),
        NaN or infinite values, or non-uniform sampling (more than 5 % jitter).
    """
    p = Path(path)
    if dt is not None and not (math.isfinite(dt) and dt > 0):
        raise DataError(
            f"expected a positive sample period in seconds (finite), found dt = {dt}; "
            "give the period the log was sampled at, e.g. --dt 0.0568"
        )
    text = read_text(p, "the log", LOG_LIMIT_BYTES, encoding="utf-8-sig")  # regular, bounded
    reader = csv.reader(text.splitlines())
    header = [h.strip().lower() for h in next(reader, [])]

    def pick(names: tuple[str, ...]) -> int | None:
        return next((header.index(n) for n in names if n in header), None)

    i_time, i_index = pick(TIME_COLUMNS), pick(INDEX_COLUMNS)
    i_u, i_y = pick(SERVO_COLUMNS), pick(FORCE_COLUMNS)
    missing = []
    if i_time is None and i_index is None:
        missing.append(
            f"a time column ({', '.join(TIME_COLUMNS)}) or an index column "
            f"({', '.join(INDEX_COLUMNS)})"
        )
    if i_u is None:
        missing.append(f"a servo column ({', '.join(SERVO_COLUMNS)})")
    if i_y is None:
        missing.append(f"a force column ({', '.join(FORCE_COLUMNS)})")
    if missing:
        raise DataError(
            f"{p}: expected {'; '.join(missing)}; found columns {header or 'none'}; "
            "rename the header"
        )
    i_t = i_time if i_time is not None else i_index
    assert i_t is not None and i_u is not None and i_y is not None
    rows: list[tuple[float, float, float]] = []
    lines: list[int] = []  # file line of each sample, for messages
    for line_no, row in enumerate(reader, start=2):
        if not row or all(not c.strip() for c in row):
            continue
        try:
            vals = tuple(float(row[i]) for i in (i_t, i_u, i_y))
        except (ValueError, IndexError):
            raise DataError(
                f"{p}, line {line_no}: expected three numbers in columns "
                f"{header[i_t]}, {header[i_u]}, {header[i_y]}, found {row}; fix or delete the line"
            ) from None
        if not all(math.isfinite(v) for v in vals):
            raise DataError(f"{p}, line {line_no}: NaN or infinite value {row}; clean the log")
        rows.append(vals)  # type: ignore[arg-type]
        lines.append(line_no)
    if len(rows) < 2:
        raise DataError(f"{p}: expected at least 2 samples, found {len(rows)}")
    data = np.array(rows)
    steps = np.diff(data[:, 0])
    if i_time is not None:
        period = float(np.median(steps))
        if period <= 0 or np.max(np.abs(steps - period)) > 0.05 * period:
            worst = int(np.argmax(np.abs(steps - period)))
            raise DataError(
                f"{p}: expected uniform sampling, found steps from {steps.min():.4g} s to "
                f"{steps.max():.4g} s (median {period:.4g} s; worst between lines "
                f"{lines[worst]} and {lines[worst + 1]}); resample the log or drop the gap"
            )
        if dt is not None and abs(dt - period) > 0.05 * period:
            raise DataError(
                f"{p}: the time column gives a period of {period:.4g} s, but dt = {dt} s was "
                "given; leave dt out for a log with time stamps"
            )
    else:
        if np.any(steps != 1):
            raise DataError(f"{p}: expected consecutive sample indices, found a gap or repeat")
        period = SAMPLE_PERIOD_S if dt is None else dt
    if not PERIOD_RANGE_S[0] <= period <= PERIOD_RANGE_S[1]:
        raise DataError(
            f"{p}: expected a sample period of {PERIOD_RANGE_S[0]:g} to {PERIOD_RANGE_S[1]:g} s, "
            f"found {period:.4g} s; check the time column's unit (seconds)"
        )
    assumed = i_time is None and dt is None
    return GraspLog(servo_deg=data[:, 1], force_n=data[:, 2], dt=period, dt_assumed=assumed)
