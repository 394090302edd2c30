"""Youla-parameterized design of the feedback controller and the learning filter.

One choice, the target closed loop T (the paper's Gc), fixes everything:

- Youla parameter ``Q = T (1 + P Co) / P - Co`` around a baseline controller Co,
- feedback controller ``C = (Co + Q) / (1 - P Q)``,
- learning filter ``L = (1 + P Co) / (P (Co + Q)) = 1 / T``,
- and the closed loop ``P C / (1 + P C) = T``.

Everything is built from polynomials (descending powers of z). With P = Pn/Pd,
T = Tn/Td, Co = cn/cd:

    Q = (Tn (Pd cd + Pn cn) - Td Pn cn) / (Td Pn cd)
    C = Tn Pd / (Pn (Td - Tn))          (independent of Co, as it must be)
    L = Td / Tn

so no spurious pole-zero pair is ever created; the only cancellations are the exact
ones the algebra implies (for instance between a plant pole and ``Td - Tn``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import control
import numpy as np
import numpy.typing as npt

from graspilc.errors import DesignError
from graspilc.lti import (
    balanced_truncation,
    cancel,
    freq_response,
    make_tf,
    nyquist_grid,
    outside_unit_circle,
    parts,
    poly_add,
    relative_degree,
    roots,
    zoh,
)

__all__ = [
    "UNIT_CIRCLE_MARGIN",
    "target_from_poles",
    "Margins",
    "Design",
    "tf_dict",
    "closed_loop_maps",
    "internal_stability",
    "margins",
    "keep_zeros",
    "design",
    "ReducedController",
    "reduce_controller",
]

Array = npt.NDArray[np.float64]
UNIT_CIRCLE_MARGIN = 1e-9
"""A pole with |z| >= 1 - margin counts as unstable (marginal poles included)."""


MAX_DELAY = 20
"""Most samples of extra delay a target may have (1.1 s at the hand's 0.0568 s)."""


def target_from_poles(
    poles_s: npt.ArrayLike, dt: float, delay: int = 1
) -> control.TransferFunction:
    """Target closed loop: ZOH of the unity-DC-gain system with these poles, times z^-delay.

    Parameters
    ----------
    poles_s : sequence of complex
        Continuous-time poles (rad/s); the paper uses -3, -3, i.e. ``9/(s+3)²``.
    dt : float
        Sample period (s).
    delay : int
        Extra samples of delay (>= 0); one makes the paper's C strictly proper.
    """
    if isinstance(delay, bool) or not 0 <= delay <= MAX_DELAY:
        raise DesignError(
            f"expected a delay of 0 to {MAX_DELAY} samples, found {delay}; a longer delay "
            f"puts a root of multiplicity > {MAX_DELAY} at z = 0, which no root finder "
            f"resolves (the design's stability checks would be wrong); give --delay {MAX_DELAY} "
            "or less"
        )
    p = np.atleast_1d(np.asarray(poles_s, dtype=complex))
    if p.size == 0 or not np.all(np.isfinite(p)) or np.any(p.real >= 0):
        raise DesignError(
            f"expected one or more finite continuous poles in the left half plane (rad/s), "
            f"found {(p.real if not np.any(p.imag) else p).tolist()}; give e.g. --poles=-3,-3"
        )
    num, den, _ = parts(zoh(poles_s, dt))
    return make_tf(num, np.concatenate([den, np.zeros(delay)]), dt)


@dataclass(frozen=True)
class Margins:
    """Stability margins of the loop P·C."""

    gain_margin: float
    phase_margin_deg: float
    gain_crossover_rad_s: float
    phase_crossover_rad_s: float


@dataclass(frozen=True)
class Design:
    """A complete Youla design. L is improper (relative degree ``-relative_degree(T)``)."""

    P: control.TransferFunction
    Co: control.TransferFunction
    T: control.TransferFunction
    Q: control.TransferFunction
    C: control.TransferFunction
    L: control.TransferFunction
    margins: Margins
    internal_stability: dict[str, float]
    integral_action: bool
    kept_zeros: tuple[complex, ...] = ()
    """Plant zeros on or outside the unit circle that T keeps (``design(invert=False)``);
    then L = 1/T is unstable and only laws that need no inverse (norm-optimal, P-type) run."""

    @property
    def dt(self) -> float:
        """Sample period (s)."""
        return float(self.P.dt)

    @property
    def internally_stable(self) -> bool:
        """All four closed-loop maps have their poles strictly inside the unit circle."""
        return all(r < 1.0 - UNIT_CIRCLE_MARGIN for r in self.internal_stability.values())

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready description: coefficients (descending powers of z) and checks."""
        out: dict[str, Any] = {"dt": self.dt}
        for name in ("P", "Co", "T", "Q", "C", "L"):
            out[name] = tf_dict(getattr(self, name))
        out["checks"] = {
            "internally_stable": self.internally_stable,
            "integral_action": self.integral_action,
            "gain_margin": self.margins.gain_margin,
            "phase_margin_deg": self.margins.phase_margin_deg,
            "gain_crossover_rad_s": self.margins.gain_crossover_rad_s,
            "closed_loop_max_pole_magnitude": self.internal_stability,
        }
        return out


def tf_dict(G: control.TransferFunction) -> dict[str, Any]:
    """Numerator, denominator, poles and zeros of G, JSON-ready."""
    num, den, _ = parts(G)

    def cx(r: npt.NDArray[np.complex128]) -> list[Any]:
        return [float(v.real) if abs(v.imag) < 1e-12 else [float(v.real), float(v.imag)] for v in r]

    return {
        "num": num.tolist(),
        "den": den.tolist(),
        "poles": cx(roots(den)),
        "zeros": cx(roots(num)),
    }


def _fmt(r: npt.NDArray[np.complex128]) -> str:
    return ", ".join(f"{v:.4g}" if abs(v.imag) > 1e-12 else f"{v.real:.4g}" for v in r)


def closed_loop_maps(
    P: control.TransferFunction, C: control.TransferFunction
) -> dict[str, tuple[Array, Array]]:
    """The four maps of the loop (u = C (r - y), y = P u) as reduced polynomial pairs.

    T = PC/(1+PC), S = 1/(1+PC), PS = P/(1+PC), CS = C/(1+PC), each with the
    characteristic polynomial ``Pd Cd + Pn Cn`` as denominator before cancelling
    the exact common factors of that map alone.
    """
    pn, pd, _ = parts(P)
    cn, cd, _ = parts(C)
    pn, pd = cancel(pn, pd)
    cn, cd = cancel(cn, cd)
    char = poly_add(np.polymul(pd, cd), np.polymul(pn, cn))
    maps = {
        "T": np.polymul(pn, cn),
        "S": np.polymul(pd, cd),
        "PS": np.polymul(pn, cd),
        "CS": np.polymul(cn, pd),
    }
    return {k: cancel(v, char) for k, v in maps.items()}


def internal_stability(
    P: control.TransferFunction, C: control.TransferFunction
) -> dict[str, float]:
    """Largest pole magnitude of each of the four closed-loop maps (stable iff all < 1)."""
    out = {}
    for name, (_, den) in closed_loop_maps(P, C).items():
        r = roots(den)
        out[name] = float(np.max(np.abs(r))) if r.size else 0.0
    return out


MARGIN_GRID = 20001
"""Frequencies of the grid on which the margins' crossovers are bracketed."""


def _crossings(f: Any, w: Array) -> list[float]:
    """Frequencies where the real function ``f`` of ω changes sign, refined by bisection."""
    from scipy.optimize import brentq

    v = f(w)
    out = []
    for k in np.flatnonzero(np.sign(v[:-1]) * np.sign(v[1:]) < 0):
        out.append(float(brentq(f, w[k], w[k + 1], xtol=1e-12)))
    out += [float(x) for x in w[v == 0]]
    return out


def margins(P: control.TransferFunction, C: control.TransferFunction) -> Margins:
    """Gain margin (absolute), phase margin (degrees) and crossovers (rad/s) of P·C.

    Crossovers are bracketed on a dense grid from 0 to the Nyquist frequency π/dt and
    refined by bisection; the Nyquist frequency itself counts as a phase crossover when
    the loop is negative real there (python-control misses that one). The gain margin
    is the smallest ``1/|PC|`` over phase crossovers (inf: none), the phase margin the
    smallest ``180° + ∠PC`` over gain crossovers (inf: none).
    """
    pn, pd, dt = parts(P)
    cn, cd, _ = parts(C)
    num, den = np.polymul(pn, cn), np.polymul(pd, cd)

    def loop(w: npt.ArrayLike) -> npt.NDArray[np.complex128]:
        z = np.exp(1j * np.asarray(w, dtype=float) * dt)
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.asarray(np.polyval(num, z) / np.polyval(den, z), dtype=np.complex128)

    nyquist = np.pi / dt
    w = np.linspace(0.0, nyquist, MARGIN_GRID)[1:]  # z = 1 is the integrator's pole
    phase_cross = [x for x in _crossings(lambda x: loop(x).imag, w[:-1]) if loop(x).real < 0]
    if np.isfinite(loop(nyquist)) and loop(nyquist).real < 0:
        phase_cross.append(nyquist)
    gain_cross = _crossings(lambda x: np.abs(loop(x)) - 1.0, w)
    gm, wpc = float("inf"), float("nan")
    for x in phase_cross:
        g = 1.0 / float(np.abs(loop(x)))
        if g < gm:
            gm, wpc = g, x
    pm, wgc = float("inf"), float("nan")
    for x in gain_cross:
        m = float(np.degrees(np.angle(loop(x)))) + 180.0
        m = (m + 180.0) % 360.0 - 180.0
        if abs(m) < abs(pm):
            pm, wgc = m, x
    return Margins(gm, pm, wgc, wpc)


def _check_periods(**systems: control.TransferFunction | None) -> float:
    # python-control marks "discrete, period unspecified" with dt=True and continuous
    # time with dt=0 or None: check before converting, float(True) would be 1 s.
    given = {k: v.dt for k, v in systems.items() if v is not None}
    bad = {k: d for k, d in given.items() if isinstance(d, bool) or d is None or not d > 0}
    if bad:
        raise DesignError(
            f"expected discrete systems with a sample period in seconds, found dt {bad}; "
            "give the sample period (--dt 0.0568, or control.tf(num, den, 0.0568))"
        )
    periods = {k: float(d) for k, d in given.items()}
    if len(set(periods.values())) > 1:
        raise DesignError(
            f"expected one sample period for every system, found {periods}; "
            "discretize all of them at the same period"
        )
    return next(iter(periods.values()))


def keep_zeros(tn: Array, td: Array, zeros: npt.NDArray[np.complex128]) -> tuple[Array, Array]:
    """A target that keeps these plant zeros: ``T (z - z_i)/((1 - z_i) z)`` for each.

    Same DC gain and relative degree; Q = T/P then cancels the zeros instead of
    inverting them, so the loop is internally stable for a non-minimum-phase plant.
    """
    factor = np.real(np.poly(zeros))
    dc = float(np.polyval(factor, 1.0))
    if abs(dc) < 1e-9:
        raise DesignError(
            f"the plant has a zero at z = 1 ({_fmt(zeros)}): it has no static gain, so no "
            "loop can hold a force with it; identify the finger again"
        )
    num = np.asarray(np.polymul(tn, factor) / dc, dtype=float)
    return num, np.concatenate([td, np.zeros(zeros.size)])


def design(
    P: control.TransferFunction,
    T: control.TransferFunction,
    Co: control.TransferFunction | None = None,
    *,
    invert: bool = True,
) -> Design:
    """Design Q, C and L from plant P and target closed loop T, around baseline Co.

    Parameters
    ----------
    P : control.TransferFunction
        Identified discrete plant, servo position (degrees) to force (N).
    T : control.TransferFunction
        Target closed loop from reference (N) to force (N); same sample period.
    Co : control.TransferFunction, optional
        Baseline stabilizing controller; 0 (the default) only for a stable plant.
    invert : bool
        The paper's learning filter L = 1/T is needed (its law). False for the laws that
        use T only as a model (norm-optimal, P-type, none): plant zeros on or outside the
        unit circle are then kept in T (:func:`keep_zeros`) instead of refused, and so
        are T's own, and L is left unstable (``Design.kept_zeros`` says so).

    Raises
    ------
    DesignError
        Mismatched sample periods; an unstable plant without a stabilizing Co; a plant
        zero on or outside the unit circle (L = 1/T would be unstable); a target whose
        relative degree is below the plant's (Q improper); an unstable Q; a loop that is
        not internally stable.
    """
    dt = _check_periods(P=P, T=T, Co=Co)
    for name, G, hint in (("plant P", P, "--plant-num"), ("target T", T, "--target-num")):
        g_num, g_den, _ = parts(G)
        if not np.any(g_num):
            raise DesignError(
                f"the {name} is zero (numerator {g_num.tolist()}): no force would follow; "
                f"give its numerator coefficients ({hint}), descending powers of z"
            )
        if g_num.size > g_den.size:
            raise DesignError(
                f"the {name} is improper: numerator degree {g_num.size - 1} above denominator "
                f"degree {g_den.size - 1} (it would answer before it is driven); give a "
                "denominator of at least the numerator's degree, descending powers of z"
            )
    pn, pd = cancel(*parts(P)[:2])
    tn, td = cancel(*parts(T)[:2])
    P = make_tf(pn, pd, dt)
    T = make_tf(tn, td, dt)
    if Co is None:
        Co = make_tf([0.0], [1.0], dt)
    cn, cd = parts(Co)[:2]

    bad_t = outside_unit_circle(td, UNIT_CIRCLE_MARGIN)
    if bad_t.size:
        raise DesignError(
            f"the target closed loop has poles on or outside the unit circle at z = {_fmt(bad_t)}; "
            "choose continuous poles in the left half plane (e.g. --poles=-3,-3)"
        )
    bad_tz = outside_unit_circle(tn, UNIT_CIRCLE_MARGIN)
    if bad_tz.size and invert:
        raise DesignError(
            f"the target closed loop has a zero on or outside the unit circle at z = "
            f"{_fmt(bad_tz)} (a sampling zero of its discretization): L = 1/T would be "
            "unstable; choose fewer target poles (two for this plant) or use the norm-optimal "
            "learning law (--law norm-optimal)"
        )
    nmp = outside_unit_circle(pn, UNIT_CIRCLE_MARGIN)
    if nmp.size and not invert:
        tn, td = keep_zeros(tn, td, nmp)
        T = make_tf(tn, td, dt)
    elif nmp.size:
        raise DesignError(
            f"the plant has a zero on or outside the unit circle at z = {_fmt(nmp)}: "
            "L = 1/T would need T to keep that zero and then L is unstable; "
            "use the norm-optimal learning law (--law norm-optimal), which handles "
            "non-minimum-phase plants"
        )
    unstable_p = outside_unit_circle(pd, UNIT_CIRCLE_MARGIN)
    base_char = poly_add(np.polymul(pd, cd), np.polymul(pn, cn))
    bad_base = outside_unit_circle(base_char, UNIT_CIRCLE_MARGIN)
    if unstable_p.size and not np.any(cn):
        raise DesignError(
            f"the plant is unstable (pole at z = {_fmt(unstable_p)}) and Co = 0; "
            "give a baseline controller Co that stabilizes it (--baseline-num/--baseline-den)"
        )
    if bad_base.size:
        raise DesignError(
            f"the baseline controller Co does not stabilize the plant: closed-loop poles at "
            f"z = {_fmt(bad_base)}; choose a stabilizing Co"
        )
    rel_p, rel_t = relative_degree(P), relative_degree(T)
    if rel_t < rel_p:
        raise DesignError(
            f"the target's relative degree {rel_t} is below the plant's {rel_p}: Q = T/P "
            f"would be improper; add at least {rel_p - rel_t} more sample(s) of delay to "
            "the target (--delay)"
        )

    q_num = poly_add(
        np.polymul(tn, poly_add(np.polymul(pd, cd), np.polymul(pn, cn))),
        -np.polymul(np.polymul(td, pn), cn),
    )
    q_num, q_den = cancel(q_num, np.polymul(np.polymul(td, pn), cd))
    bad_q = outside_unit_circle(q_den, UNIT_CIRCLE_MARGIN)
    if bad_q.size:
        raise DesignError(
            f"the Youla parameter Q is unstable (pole at z = {_fmt(bad_q)}); "
            "the loop it builds would not be internally stable; check Co and the target"
        )
    c_num, c_den = cancel(
        np.polymul(tn, pd), np.polymul(pn, poly_add(td, -np.pad(tn, (td.size - tn.size, 0))))
    )
    C = make_tf(c_num, c_den, dt)
    stab = internal_stability(P, C)
    unstable_maps = {k: v for k, v in stab.items() if v >= 1.0 - UNIT_CIRCLE_MARGIN}
    if unstable_maps:
        raise DesignError(
            "the loop is not internally stable: largest pole magnitudes "
            + ", ".join(f"{k}: {v:.4g}" for k, v in unstable_maps.items())
            + (
                "; with an unstable plant the target must keep the plant's unstable poles "
                "as zeros of 1 - T, choose another target or Co"
                if unstable_p.size
                else "; choose another target (other --poles, less --delay) or Co"
            )
        )
    integral = bool(np.any(np.abs(roots(c_den) - 1.0) < 1e-6))
    return Design(
        P=P,
        Co=Co,
        T=T,
        Q=make_tf(q_num, q_den, dt),
        C=C,
        L=make_tf(td, tn, dt),
        margins=margins(P, C),
        internal_stability=stab,
        integral_action=integral,
        kept_zeros=tuple(complex(z) for z in nmp) if not invert else (),
    )


@dataclass(frozen=True)
class ReducedController:
    """A reduced-order C and what the reduction does to the closed loop."""

    C: control.TransferFunction
    hankel_singular_values: Array
    closed_loop_max_deviation: float
    """max over frequency of |T_reduced - T| (absolute, the target has unity DC gain)."""
    internally_stable: bool


def reduce_controller(d: Design, order: int) -> ReducedController:
    """Reduce C by balanced truncation, keeping its integrator exactly.

    C is split as ``r/(z - 1) + Cs`` when it has integral action; Cs (stable) is
    truncated to ``order - 1`` states and the integrator added back, so the reduced
    controller still removes steady-state error. The Hankel singular values returned
    are then those of Cs (the integrator has none: it is kept whole).
    """
    cn, cd, dt = parts(d.C)
    n_states = cd.size - 1
    if not 1 <= order <= n_states:
        raise DesignError(
            f"expected a reduced order in 1..{n_states} (C has {n_states} states), found {order}"
        )
    if d.integral_action:
        cd1 = np.polydiv(cd, [1.0, -1.0])[0]  # exact: z = 1 is a root of cd
        r = np.polyval(cn, 1.0) / np.polyval(cd1, 1.0)
        cs_num = np.polydiv(poly_add(cn, -r * cd1), [1.0, -1.0])[0]
        stable_part, hsv = (
            balanced_truncation(make_tf(cs_num, cd1, dt), order - 1)
            if order > 1
            else (make_tf([0.0], [1.0], dt), np.zeros(0))
        )
        sn, sd, _ = parts(stable_part)
        red = make_tf(
            poly_add(np.polymul(sn, [1.0, -1.0]), r * sd), np.polymul(sd, [1.0, -1.0]), dt
        )
    else:
        red, hsv = balanced_truncation(d.C, order)
    pn, pd, _ = parts(d.P)
    rn, rd, _ = parts(red)
    t_red = make_tf(np.polymul(pn, rn), poly_add(np.polymul(pd, rd), np.polymul(pn, rn)), dt)
    w = nyquist_grid(dt)
    dev = float(np.max(np.abs(freq_response(t_red, w) - freq_response(d.T, w))))
    stable = all(v < 1.0 - UNIT_CIRCLE_MARGIN for v in internal_stability(d.P, red).values())
    return ReducedController(red, hsv, dev, stable)
