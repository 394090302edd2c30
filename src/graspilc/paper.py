"""Rebuild the published design from its published plant and compare, part by part.

The published numbers graspilc carries are the paper's printed P, Gc, Q, C and L,
exactly as printed. Q, C and L are computed exactly from P and the target
(:mod:`graspilc.youla`) and compared with the print coefficient by coefficient; for each
part the comparison states what was measured (the printed C's closed loop, the printed
Q's poles, the printed L against the loop the printed C closes and how learning with it
converges), and every disagreement gets a one-line explanation derived from the
computation, never by tuning the computation toward the printed numbers.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from graspilc.lti import dc_gain, freq_response, make_tf, nyquist_grid, parts, relative_degree
from graspilc.objects import SAMPLE_PERIOD_S
from graspilc.youla import Design, design, reduce_controller, target_from_poles

__all__ = [
    "PAPER_PLANT_NUM",
    "PAPER_PLANT_DEN",
    "PAPER_GC_NUM",
    "PAPER_GC_DEN",
    "PAPER_Q_NUM",
    "PAPER_Q_DEN",
    "PAPER_C_NUM",
    "PAPER_C_DEN",
    "PAPER_L_NUM",
    "PAPER_L_DEN",
    "PAPER_POLES_S",
    "PAPER_TYPO_DEN_S",
    "PAPER_REFERENCE_N",
    "SETTLE_FRACTION",
    "matches_printed",
    "tf_text",
    "PrintedLearning",
    "printed_learning",
    "Row",
    "paper_design",
    "reproduce",
]

PAPER_PLANT_NUM = ("0.7902", "0.6208")
PAPER_PLANT_DEN = ("1", "-0.9748", "0.3442")
PAPER_GC_NUM = ("0.013", "0.0116")
PAPER_GC_DEN = ("1", "-1.687", "0.711", "0")
PAPER_Q_NUM = ("0.013", "-0.0012", "-0.0069", "0.004", "0")
PAPER_Q_DEN = ("0.784", "-0.737", "0.430", "0.416", "0")
PAPER_C_NUM = ("0.017", "-0.0159", "0.0053")
PAPER_C_DEN = ("1", "-1.676", "0.676")
PAPER_L_NUM = ("14.98", "-39.84", "40.18", "-18.65", "3.413", "0.0467")
PAPER_L_DEN = ("1", "-0.1865", "-0.3842", "0.2336", "0")
PAPER_POLES_S = (-3.0, -3.0)
PAPER_TYPO_DEN_S = (1.0, 3.0, 9.0)
PAPER_REFERENCE_N = 10.0
"""The spool's target force (N)."""
SETTLE_FRACTION = 0.05
"""Learning has settled once the error norm is within this fraction of the way from
iteration 0 to its converged value."""


def _decimals(text: str) -> int:
    return len(text.split(".")[1]) if "." in text else 0


def matches_printed(computed: np.ndarray, printed: tuple[str, ...]) -> bool:
    """True when every computed coefficient rounds to the printed one at its precision."""
    if len(computed) != len(printed):
        return False
    return all(
        round(float(c), _decimals(p)) == float(p) for c, p in zip(computed, printed, strict=True)
    )


def _poly_text(coeffs: np.ndarray, digits: int = 4) -> str:
    n = len(coeffs) - 1
    terms = []
    for i, c in enumerate(coeffs):
        power = n - i
        if abs(c) < 10 ** -(digits + 2) and len(coeffs) > 1:
            continue
        z = "" if power == 0 else ("z" if power == 1 else f"z^{power}")
        mag = f"{abs(c):.{digits}g}"
        body = z if (mag == "1" and z) else (f"{mag} {z}".strip())
        terms.append(("- " if c < 0 else "+ ") + body)
    text = " ".join(terms) or "0"
    return text[2:] if text.startswith("+ ") else "-" + text[1:] if text.startswith("- ") else text


def tf_text(num: np.ndarray, den: np.ndarray, digits: int = 4) -> str:
    """``(num)/(den)`` in descending powers of z."""
    return f"({_poly_text(num, digits)})/({_poly_text(den, digits)})"


def _coeffs(printed: tuple[str, ...]) -> np.ndarray:
    return np.array([float(v) for v in printed])


def _printed_tf(num: tuple[str, ...], den: tuple[str, ...]) -> Any:
    return make_tf(_coeffs(num), _coeffs(den), SAMPLE_PERIOD_S)


def _coefficient_text(computed: np.ndarray, printed: tuple[str, ...]) -> str:
    """Printed vs computed coefficient by coefficient (descending z, aligned at z^0)."""
    n = max(len(computed), len(printed))
    c = np.pad(np.asarray(computed, dtype=float), (n - len(computed), 0))
    p = np.pad(_coeffs(printed), (n - len(printed), 0))
    return ", ".join(f"z^{n - 1 - i}: {p[i]:.4g} vs {c[i]:.4g}" for i in range(n))


@dataclass(frozen=True)
class PrintedLearning:
    """Learning with the printed L on the loop the printed C closes (noise free).

    Attributes
    ----------
    error_norms : ndarray
        Predicted error norm of iterations 0.. (N), from zero feedforward.
    converged_n : float
        Converged error norm (N).
    settle_iterations : int
        Iterations until the error norm is within :data:`SETTLE_FRACTION` of the way
        from iteration 0 to the converged value.
    spectral_radius : float
        ρ of the lifted iteration map.
    gain_vs_inverse : float
        The printed L over ``1/T_printed`` at DC (the learning gain it amounts to).
    gain_range : tuple of float
        Smallest and largest ``|L_printed · T_printed|`` on the frequency grid.
    phase_deg : float
        Largest ``|arg(L_printed · T_printed)|`` (degrees).
    scaled_first_ratio : float
        Iteration 1 over iteration 0 with the printed L divided by ``gain_vs_inverse``.
    """

    error_norms: np.ndarray
    converged_n: float
    settle_iterations: int
    spectral_radius: float
    gain_vs_inverse: float
    gain_range: tuple[float, float]
    phase_deg: float
    scaled_first_ratio: float


def printed_learning(iterations: int = 40) -> PrintedLearning:
    """Learn with the printed L and C on the printed plant (the campaign's reference).

    The law is the paper's ``uf_j = uf_{j-1} + L e_{j-1}`` (γ = 1, no D), analysed by
    :func:`graspilc.convergence.analyze` on the lifted loop, so it is what the code would do.
    """
    from graspilc.convergence import analyze, closed_loop
    from graspilc.ilc import LearningLaw
    from graspilc.objects import force_reference

    P = _printed_tf(PAPER_PLANT_NUM, PAPER_PLANT_DEN)
    C = _printed_tf(PAPER_C_NUM, PAPER_C_DEN)
    L = _printed_tf(PAPER_L_NUM, PAPER_L_DEN)
    T = closed_loop(P, C)
    dt = SAMPLE_PERIOD_S
    r = force_reference(PAPER_REFERENCE_N, 90, dt)
    a = analyze(LearningLaw(L), T, r.size)
    norms = np.linalg.norm(a.predicted_errors(r, iterations), axis=1)
    conv = float(np.linalg.norm(a.converged_error(r)))
    within = np.flatnonzero(norms - conv <= SETTLE_FRACTION * (norms[0] - conv))
    w = nyquist_grid(dt)
    lt = freq_response(L, w) * freq_response(T, w)
    g = float(np.real(dc_gain(L) * dc_gain(T)))
    scaled = analyze(LearningLaw(L, gain=1.0 / g), T, r.size)
    first = np.linalg.norm(scaled.predicted_errors(r, 1), axis=1)
    return PrintedLearning(
        norms,
        conv,
        int(within[0]) if within.size else -1,
        a.spectral_radius,
        g,
        (float(np.abs(lt).min()), float(np.abs(lt).max())),
        float(np.degrees(np.abs(np.angle(lt))).max()),
        float(first[1] / first[0]),
    )


@dataclass(frozen=True)
class Row:
    """One part of the comparison."""

    part: str
    paper: str
    computed: str
    agrees: bool | None  # None: nothing printed to compare coefficient by coefficient
    explanation: str

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready row."""
        return {
            "part": self.part,
            "paper": self.paper,
            "computed": self.computed,
            "agrees": self.agrees,
            "explanation": self.explanation,
        }


def paper_design() -> Design:
    """The design computed from the published plant and target poles (delay 1)."""
    P = make_tf(
        [float(v) for v in PAPER_PLANT_NUM], [float(v) for v in PAPER_PLANT_DEN], SAMPLE_PERIOD_S
    )
    return design(P, target_from_poles(PAPER_POLES_S, SAMPLE_PERIOD_S, delay=1))


def reproduce() -> tuple[Design, list[Row]]:
    """Compute the published design and compare it with the printed parts.

    Returns
    -------
    design : Design
        The exact design.
    rows : list of Row
        P, Gc (and the printed continuous target), Q, C and L, with what was measured.
    """
    d = paper_design()
    dt = d.dt
    w = nyquist_grid(dt)
    rows: list[Row] = []

    pn, pd, _ = parts(d.P)
    tau = -dt / np.log(np.max(np.abs(np.roots(pd))))
    rows.append(
        Row(
            "P",
            tf_text(np.array(PAPER_PLANT_NUM, float), np.array(PAPER_PLANT_DEN, float)),
            tf_text(pn, pd),
            True,
            f"input of the design; DC gain {dc_gain(d.P):.3f} N/deg, dominant time constant "
            f"{tau:.3f} s, zero at z = {np.roots(pn)[0]:.4f} (inside the unit circle)",
        )
    )

    tn, td, _ = parts(d.T)
    ok = matches_printed(tn, PAPER_GC_NUM) and matches_printed(td, PAPER_GC_DEN)
    rows.append(
        Row(
            "Gc",
            tf_text(np.array(PAPER_GC_NUM, float), np.array(PAPER_GC_DEN, float)),
            tf_text(tn, td, 5),
            ok,
            "ZOH of 9/(s+3)^2 at Ts = 0.0568 s times z^-1; "
            + ("every coefficient rounds to the printed one" if ok else "differs from the print"),
        )
    )

    typo = target_from_poles(np.roots(PAPER_TYPO_DEN_S), dt, delay=1)
    yn, yd, _ = parts(typo)
    rows.append(
        Row(
            "Gc from 9/(s^2+3s+9)",
            "printed as the continuous target",
            tf_text(yn, yd, 4),
            matches_printed(yn, PAPER_GC_NUM) and matches_printed(yd, PAPER_GC_DEN),
            "its ZOH does not give the printed Gc (poles at s = -1.5 ± 2.6j), so the printed "
            "continuous form is a typo for 9/(s+3)^2",
        )
    )

    qn, qd, _ = parts(d.Q)
    q_poles = np.roots(qd)
    printed_q_radii = sorted(set(np.round(np.abs(np.roots(_coeffs(PAPER_Q_DEN))), 3)))[::-1]
    rows.append(
        Row(
            "Q",
            tf_text(_coeffs(PAPER_Q_NUM), _coeffs(PAPER_Q_DEN)),
            tf_text(qn, qd, 4),
            matches_printed(qn, PAPER_Q_NUM) and matches_printed(qd, PAPER_Q_DEN),
            f"exact Q = Gc/P: degree {qn.size - 1} over {qd.size - 1}, all poles inside the "
            f"unit circle (largest |z| = {np.max(np.abs(q_poles)):.4f}). The printed Q is "
            f"unstable as printed (poles at |z| = "
            f"{', '.join(f'{v:.3f}' for v in printed_q_radii)}"
            f"): a sign slip. Numerator, printed vs exact: "
            f"{_coefficient_text(qn, PAPER_Q_NUM[:-1])}",
        )
    )

    cn, cd, _ = parts(d.C)
    c_poles = np.roots(cd)
    red = reduce_controller(d, 2)
    rn, rd, _ = parts(red.C)
    near_zero = c_poles[np.argmin(np.abs(c_poles - np.roots(pn)[0]))]
    pc_num = np.polymul(_coeffs(PAPER_PLANT_NUM), _coeffs(PAPER_C_NUM))
    pc_den = np.polymul(_coeffs(PAPER_PLANT_DEN), _coeffs(PAPER_C_DEN))
    printed_loop_poles = np.roots(np.polyadd(pc_den, pc_num))
    rows.append(
        Row(
            "C",
            tf_text(_coeffs(PAPER_C_NUM), _coeffs(PAPER_C_DEN)),
            tf_text(cn, cd, 4),
            matches_printed(cn, PAPER_C_NUM) and matches_printed(cd, PAPER_C_DEN),
            f"exact C is order {cd.size - 1} with a pole at z = 1 (integral action) and at "
            f"z = {near_zero.real:.4f} (the plant's zero); the printed C is order "
            f"{len(PAPER_C_DEN) - 1} (poles z = "
            f"{', '.join(f'{v:.3f}' for v in np.sort(np.roots(_coeffs(PAPER_C_DEN)).real)[::-1])}"
            f"), a reduced C, and it stabilizes the printed P: largest closed-loop pole "
            f"|z| = {np.max(np.abs(printed_loop_poles)):.3f} (exact design "
            f"{np.max(np.abs(np.roots(parts(d.T)[1]))):.3f}). Balanced truncation of the exact C "
            f"to order 2: {tf_text(rn, rd, 4)}, moving |T| by at most "
            f"{red.closed_loop_max_deviation:.3g}",
        )
    )

    ln, ld, _ = parts(d.L)
    lt_err = float(np.max(np.abs(freq_response(d.L, w) * freq_response(d.T, w) - 1.0)))
    pl = printed_learning()
    rows.append(
        Row(
            "L",
            tf_text(_coeffs(PAPER_L_NUM), _coeffs(PAPER_L_DEN)),
            tf_text(ln, ld, 4),
            matches_printed(ln, PAPER_L_NUM) and matches_printed(ld, PAPER_L_DEN),
            f"exact L = 1/Gc is improper by {-relative_degree(d.L)} samples (max |L·Gc - 1| = "
            f"{lt_err:.1e}). The printed L is {pl.gain_vs_inverse:.3f} × 1/T_printed at DC "
            f"(|L·T_printed| {pl.gain_range[0]:.3f}-{pl.gain_range[1]:.3f}, phase within "
            f"{pl.phase_deg:.1f} deg; T_printed = the loop the printed C closes): learning with "
            f"it (γ = 1, no D, 10 N reference) falls by ρ = {pl.spectral_radius:.2f} per "
            f"iteration, iteration 1 at {100 * pl.error_norms[1] / pl.error_norms[0]:.0f} % of "
            f"iteration 0, and takes {pl.settle_iterations} iterations to settle "
            f"(within {100 * SETTLE_FRACTION:.0f} % of its converged {pl.converged_n:.2f} N), "
            f"at odds with the paper's large first drop; divided by {pl.gain_vs_inverse:.3f} "
            f"iteration 1 is at {100 * pl.scaled_first_ratio:.1f} %: most likely a misprint by "
            f"about {1 / pl.gain_vs_inverse:.1f}x",
        )
    )
    return d, rows
