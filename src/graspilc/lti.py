"""Polynomial transfer-function helpers for discrete SISO systems.

python-control's algebra never cancels common poles and zeros and cannot simulate
improper systems, so graspilc builds every design from numerator and denominator
polynomials (descending powers of z) and uses python-control only for proper systems,
margins, discretization and plots. These helpers are the bridge: build a
``control.TransferFunction`` from polynomials, take it apart, cancel exact common
factors, apply any (also improper) transfer function to a finite array, and build the
lifted matrix of an operator from its action on unit impulses.
"""

from __future__ import annotations

import control
import numpy as np
import numpy.typing as npt
import scipy.linalg
import scipy.signal

from graspilc.errors import DataError, DesignError

__all__ = [
    "trim",
    "poly_add",
    "make_tf",
    "parts",
    "relative_degree",
    "roots",
    "outside_unit_circle",
    "cancel",
    "freq_response",
    "nyquist_grid",
    "apply",
    "lifted",
    "dc_gain",
    "balanced_truncation",
    "zoh",
    "DiscreteFilter",
]

Array = npt.NDArray[np.float64]
Poly = npt.ArrayLike


def trim(poly: Poly, tol: float = 0.0) -> Array:
    """Drop leading coefficients whose magnitude is at most ``tol`` (keep at least one)."""
    p = np.atleast_1d(np.asarray(poly, dtype=float))
    if p.size and abs(p[0]) > tol:  # the usual case, without a search
        return p
    nz = np.flatnonzero(np.abs(p) > tol)
    return p[nz[0] :] if nz.size else np.zeros(1)


def poly_add(a: Poly, b: Poly) -> Array:
    """Sum of two polynomials in descending powers (aligned at the constant term)."""
    a, b = np.atleast_1d(np.asarray(a, float)), np.atleast_1d(np.asarray(b, float))
    n = max(a.size, b.size)
    return np.pad(a, (n - a.size, 0)) + np.pad(b, (n - b.size, 0))


def make_tf(num: Poly, den: Poly, dt: float) -> control.TransferFunction:
    """A discrete transfer function with a monic denominator and no leading zeros.

    Parameters
    ----------
    num, den : array_like
        Coefficients in descending powers of z.
    dt : float
        Sample period (s).
    """
    raw = {
        "numerator": np.atleast_1d(np.asarray(num, float)),
        "denominator": np.atleast_1d(np.asarray(den, float)),
    }
    for name, p in raw.items():
        if p.ndim != 1 or p.size == 0:
            raise DesignError(
                f"expected the {name} as a list of coefficients in descending powers of z, "
                f"found {p.tolist()}; give at least one number"
            )
        if not np.all(np.isfinite(p)):
            raise DesignError(
                f"expected finite coefficients, found the {name} {p.tolist()}; "
                "give ordinary numbers (no nan or inf)"
            )
    if isinstance(dt, bool) or not (isinstance(dt, int | float) and np.isfinite(dt) and dt > 0):
        raise DesignError(
            f"expected a sample period dt > 0 s (finite), found {dt!r}; give the period the "
            "samples were taken at, e.g. 0.0568"
        )
    n, d = trim(raw["numerator"]), trim(raw["denominator"])
    if not np.any(d):
        raise DesignError("expected a non-zero denominator polynomial, found all zeros")
    return control.TransferFunction(n / d[0], d / d[0], dt)


def parts(G: control.TransferFunction) -> tuple[Array, Array, float]:
    """Numerator, denominator (descending powers of z) and sample period of SISO ``G``."""
    if G.ninputs != 1 or G.noutputs != 1:
        raise DataError(f"expected a SISO transfer function, found {G.noutputs}x{G.ninputs}")
    num, den = control.tfdata(G)
    return trim(num[0][0]), trim(den[0][0]), float(G.dt)


def relative_degree(G: control.TransferFunction) -> int:
    """deg(den) - deg(num): samples of delay; negative for an improper system."""
    num, den, _ = parts(G)
    return (den.size - 1) - (num.size - 1)


def roots(poly: Poly) -> npt.NDArray[np.complex128]:
    """Roots of a polynomial in descending powers (empty for a constant)."""
    return np.roots(trim(poly)).astype(complex)


def outside_unit_circle(poly: Poly, margin: float = 1e-9) -> npt.NDArray[np.complex128]:
    """Roots with magnitude at least ``1 - margin``: unstable or marginal in discrete time."""
    r = roots(poly)
    return r[np.abs(r) >= 1.0 - margin]


def cancel(num: Poly, den: Poly, tol: float = 1e-6) -> tuple[Array, Array]:
    """Remove common roots of ``num`` and ``den`` that agree within ``tol`` (relative).

    Only roots present in both polynomials are removed, each once per match. A root
    of multiplicity m comes out of :func:`numpy.roots` spread by about eps^(1/m), so the
    tolerance widens to that for clustered roots; the reduced fraction must then still
    equal the original on a circle of test points (relative error below ``tol``), or
    the cluster's cancellation is refused. The gain (leading-coefficient ratio) is kept.

    Returns
    -------
    num, den : ndarray
        The reduced polynomials, descending powers, ``den`` monic.
    """
    n, d = trim(num), trim(den)
    gain = n[0] / d[0]
    zr, pr = roots(n), roots(d)

    def reduce(widen: bool) -> tuple[Array, Array]:
        poles, kept_z = list(pr), []
        for z in zr:
            scale = max(1.0, abs(z))
            m = int(np.sum(np.abs(zr - z) <= 1e-3 * scale)) if widen else 1
            limit = max(tol, 100.0 * np.finfo(float).eps ** (1.0 / m)) * scale
            dist = [abs(z - p) for p in poles]
            if dist and min(dist) <= limit:
                poles.pop(int(np.argmin(dist)))
            else:
                kept_z.append(z)
        new_n = gain * np.poly(kept_z) if kept_z else np.array([gain])
        new_d = np.poly(poles) if poles else np.array([1.0])
        return np.real(np.atleast_1d(new_n)).astype(float), np.real(new_d).astype(float)

    rn, rd = reduce(widen=True)
    probe = 1.5 * max(1.0, *np.abs(zr), *np.abs(pr)) * np.exp(1j * np.linspace(0.3, 2.9, 7))
    before = np.polyval(n, probe) / np.polyval(d, probe)
    after = np.polyval(rn, probe) / np.polyval(rd, probe)
    if np.max(np.abs(after - before) / np.abs(before)) > tol:
        rn, rd = reduce(widen=False)
    return rn, rd


def freq_response(
    G: control.TransferFunction, omega_rad_s: npt.ArrayLike
) -> npt.NDArray[np.complex128]:
    """G(e^{jωT}) at angular frequencies ω (rad/s); works for improper G too."""
    num, den, dt = parts(G)
    z = np.exp(1j * np.asarray(omega_rad_s, dtype=float) * dt)
    return np.asarray(np.polyval(num, z) / np.polyval(den, z), dtype=np.complex128)


def nyquist_grid(dt: float, n: int = 2000) -> Array:
    """Angular frequencies (rad/s) from near zero to the Nyquist frequency π/dt."""
    return np.linspace(1e-4, np.pi / dt, n)


def apply(G: control.TransferFunction, x: npt.ArrayLike) -> Array:
    """Apply G to a finite signal along its last axis, non-causally when G is improper.

    G = z^{m-n} B(z^-1)/A(z^-1) with B, A the coefficient lists of numerator (degree m)
    and denominator (degree n). The proper part B/A runs forward from zero initial
    conditions; a relative degree r = n - m > 0 delays by r samples, and an improper G
    (r < 0) advances by d = -r samples.

    End policy for an improper G: the signal is held at its last value for d samples
    past the end of the trial, so the last d outputs are those of a signal that stays
    constant after the trial (no jump is invented where nothing was measured).

    Parameters
    ----------
    G : control.TransferFunction
        Discrete SISO system.
    x : array_like, shape (..., N)
        Signal(s), one trial per row.

    Returns
    -------
    ndarray, shape (..., N)
    """
    num, den, _ = parts(G)
    xs = np.asarray(x, dtype=float)
    shift = (num.size - 1) - (den.size - 1)  # m - n: > 0 means improper (an advance)
    n = xs.shape[-1]
    if shift > 0:
        pad = [(0, 0)] * (xs.ndim - 1) + [(0, shift)]
        ext = np.pad(xs, pad, mode="edge") if n else xs
        return scipy.signal.lfilter(num, den, ext, axis=-1)[..., shift:]
    y = scipy.signal.lfilter(num, den, xs, axis=-1)
    if shift < 0:  # a delay: prepend zeros, keep the first N samples
        y = np.concatenate([np.zeros(xs.shape[:-1] + (-shift,)), y], axis=-1)[..., :n]
    return np.asarray(y, dtype=float)


def lifted(G: control.TransferFunction, n_samples: int) -> Array:
    """Lifted (Toeplitz) matrix of G over N samples, end policy of :func:`apply` included.

    Column k is G's response to a unit impulse at sample k: all N impulses filtered in
    one call, as the rows of the identity.
    """
    return np.ascontiguousarray(apply(G, np.eye(n_samples)).T)


def dc_gain(G: control.TransferFunction) -> float:
    """G(1) for a discrete system (inf when it has a pole at z = 1)."""
    num, den, _ = parts(G)
    d = np.polyval(den, 1.0)
    return float(np.polyval(num, 1.0) / d) if d != 0 else float("inf")


def balanced_truncation(
    G: control.TransferFunction, order: int
) -> tuple[control.TransferFunction, Array]:
    """Reduce a stable discrete system by square-root balanced truncation.

    Parameters
    ----------
    G : control.TransferFunction
        Stable discrete system.
    order : int
        States kept.

    Returns
    -------
    reduced : control.TransferFunction
    hankel_singular_values : ndarray
        All of G's Hankel singular values (descending); the discarded ones bound the
        H-infinity error by twice their sum.
    """
    num, den, dt = parts(G)
    unstable = outside_unit_circle(den)
    if unstable.size:
        raise DesignError(
            f"balanced truncation needs a stable system, found poles {np.round(unstable, 4)}; "
            "split off the unstable part first"
        )
    A, B, C, D = scipy.signal.tf2ss(num, den)
    n = A.shape[0]
    if not 0 < order <= n:
        raise DesignError(f"expected a reduced order in 1..{n}, found {order}")
    Wc = scipy.linalg.solve_discrete_lyapunov(A, B @ B.T)
    Wo = scipy.linalg.solve_discrete_lyapunov(A.T, C.T @ C)
    Lc = np.linalg.cholesky(Wc + 1e-14 * np.eye(n))
    Lo = np.linalg.cholesky(Wo + 1e-14 * np.eye(n))
    U, s, Vt = np.linalg.svd(Lo.T @ Lc)
    S = np.diag(s[:order] ** -0.5)
    Tl = S @ U[:, :order].T @ Lo.T  # left projection
    Tr = Lc @ Vt[:order].T @ S  # right projection
    Ar, Br, Cr = Tl @ A @ Tr, Tl @ B, C @ Tr
    rnum, rden = scipy.signal.ss2tf(Ar, Br, Cr, D)
    return make_tf(rnum[0], rden, dt), s


def zoh(poles_s: npt.ArrayLike, dt: float) -> control.TransferFunction:
    """ZOH discretization of the unity-DC-gain continuous system with the given poles.

    Parameters
    ----------
    poles_s : sequence of complex
        Continuous-time poles (rad/s), all in the open left half plane.
    dt : float
        Sample period (s).
    """
    p = np.asarray(poles_s, dtype=complex)
    if p.size == 0 or np.any(p.real >= 0):
        raise DesignError(
            f"expected continuous target poles in the open left half plane, found {p}; "
            "use poles such as -3,-3 (rad/s)"
        )
    den = np.real_if_close(np.poly(p)).real
    sys_c = control.TransferFunction([den[-1]], den)  # unity DC gain
    sys_d = control.sample_system(sys_c, dt, method="zoh")
    n, d, _ = parts(sys_d)
    return make_tf(n, d, dt)


class DiscreteFilter:
    """A causal discrete transfer function stepped one sample at a time.

    Transposed direct form II, vectorized over independent channels (fingers or
    Monte Carlo trials): ``step`` takes and returns arrays of shape ``(channels,)``.

    Parameters
    ----------
    G : control.TransferFunction
        Proper discrete SISO system (descending powers of z).
    n_channels : int
        Independent channels filtered in parallel.
    """

    def __init__(self, G: control.TransferFunction, n_channels: int = 1):
        num, den, _ = parts(G)
        if num.size > den.size:
            raise DataError(
                f"expected a proper system to step in time, found numerator degree "
                f"{num.size - 1} above denominator degree {den.size - 1}"
            )
        n = den.size
        self.b = np.pad(num, (n - num.size, 0)) / den[0]
        self.a = den / den[0]
        self.state = np.zeros((n_channels, n - 1))

    def reset(self) -> None:
        """Zero the state (no stored past inputs or outputs)."""
        self.state[:] = 0.0

    def step(
        self, x: npt.ArrayLike, lower: npt.ArrayLike = -np.inf, upper: npt.ArrayLike = np.inf
    ) -> Array:
        """Filter one sample per channel and return the outputs, clipped to the bounds.

        With bounds the filter remembers the clipped output as its past output (the
        controller's pole at z = 1 integrates what was applied, not what was asked for),
        so an output held at a bound does not wind up and leaves it as soon as the input
        asks for less.
        """
        xs = np.asarray(x, dtype=float)
        s = self.state
        if s.shape[1] == 0:
            return np.clip(self.b[0] * xs, lower, upper)
        y = np.clip(self.b[0] * xs + s[:, 0], lower, upper)
        s[:, :-1] = s[:, 1:] + np.outer(xs, self.b[1:-1]) - np.outer(y, self.a[1:-1])
        s[:, -1] = self.b[-1] * xs - self.a[-1] * y
        return y
