"""The figures of a campaign's design: identification fit, Bode plots, loop shapes, convergence.

Each takes one object and finger's :class:`~graspilc.report.data.Pair`, the
:class:`~graspilc.report.data.Report` (its notes of what is left out) and a
:data:`~graspilc.report.plotting.Sidecar` it records the drawn arrays in, and returns the figure
and its caption:

:func:`fit_figure`
    Identification: measured force and the identified ARX model's simulated force over
    the identification log, with the fit in percent; the servo command below.
:func:`bode_figure`
    Magnitude (dB) and phase (degrees) of the plant P and the controller C up to the
    Nyquist frequency (Hz).
:func:`loop_figure`
    Sensitivity S, complementary sensitivity T and loop gain P·C of the design (dB), the
    loop's phase below, with the gain and phase margins marked at their crossovers.
:func:`convergence_figure`
    The convergence bound of the campaign's learning law, analysed with the identified
    plant, its gain off by :data:`PLANT_GAINS`, closed by the designed C as the true loop
    (or the design's T without a model; :func:`graspilc.convergence.analyze`).
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
import numpy.typing as npt
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from graspilc import convergence, youla
from graspilc.config import make_config
from graspilc.errors import DataError
from graspilc.lti import freq_response, make_tf
from graspilc.report.data import Pair, Report, campaign_law
from graspilc.report.plotting import Sidecar, new_figure, plot_line
from graspilc.sysid import ArxModel

__all__ = [
    "PLANT_GAINS",
    "frequencies_hz",
    "fit_figure",
    "bode_figure",
    "loop_figure",
    "convergence_figure",
]

Array = npt.NDArray[np.float64]

PLANT_GAINS = (0.7, 1.0, 1.3)
"""True-plant gains the convergence figure analyses the law at (x the identified one)."""


def fit_figure(p: Pair, report: Report, data: Sidecar) -> tuple[Figure, str]:
    """Measured force and the identified ARX model's free-run simulation; servo below."""
    model = p.model
    assert model is not None
    theta = model.theta
    if theta.size != 4:
        raise DataError(
            f"{p.label}: expected an ARX(2, 2, nk) model with 4 parameters, found "
            f"{theta.size}; the fit figure draws ARX(2, 2, nk) models only"
        )
    nk = (model.den.size - 1) - (model.num.size - 1)  # the identified input delay
    arx = ArxModel(na=2, nb=2, nk=nk, dt=model.dt, theta=theta)
    if model.y.size <= arx.lag:
        raise DataError(
            f"{p.label}: expected an identification log of more than {arx.lag} samples, "
            f"found {model.y.size}"
        )
    simulated = arx.simulate(model.u, model.y)
    t = model.dt * np.arange(model.y.size)
    fits = ", ".join(f"{k.replace('_', '-')} {v:.1f} %" for k, v in model.fit.items())
    fig, (ax, ax_u) = new_figure(2, 4.6)
    plot_line(ax, data, "measured_force_n", t, model.y, color="0.25", label="measured force")
    plot_line(
        ax,
        data,
        "simulated_force_n",
        t,
        simulated,
        color="C3",
        linestyle="--",
        label="model, simulated"
        + (f" (fit {model.fit['simulation']:.1f} %)" if "simulation" in model.fit else ""),
    )
    ax.set_ylabel("force (N)")
    ax.set_title(f"{p.label}: identification fit, ARX(2, 2, 1)")
    ax.legend(loc="best")
    ax_u.step(t, model.u, where="post", color="C0")
    data["servo_deg"] = {"x": t, "y": model.u}
    ax_u.set_ylabel("servo (deg)")
    ax_u.set_xlabel("time from contact (s)")
    return fig, f"Measured force and the model's free-run simulation ({fits})."


def frequencies_hz(dt: float) -> Array:
    """Log-spaced grid from 0.01 Hz to the Nyquist frequency (Hz)."""
    return np.logspace(-2, np.log10(0.5 / dt), 600)


def _frequency_axes(
    ax_m: Axes,
    ax_p: Axes,
    title: str,
    legend_loc: Literal["best", "lower left"],
    f_low_hz: float,
    f_high_hz: float,
) -> None:
    """Log frequency axes from ``f_low_hz`` to ``f_high_hz``: magnitude (dB) with the title
    and legend above, phase (deg) below."""
    for ax in (ax_m, ax_p):
        ax.set_xscale("log")
    ax_m.set_ylabel("magnitude (dB)")
    ax_m.set_title(title)
    ax_m.legend(loc=legend_loc)
    ax_p.set_ylabel("phase (deg)")
    ax_p.set_xlabel("frequency (Hz)")
    ax_p.set_xlim(f_low_hz, f_high_hz)


def bode_figure(p: Pair, report: Report, data: Sidecar) -> tuple[Figure, str]:
    """Magnitude (dB) and phase (deg) of P and C up to the Nyquist frequency (Hz)."""
    dt = (p.model or p.design).dt  # type: ignore[union-attr]
    nyquist_hz = 0.5 / dt
    f_hz = frequencies_hz(dt)
    systems = []
    if p.model is not None:
        systems.append(("P", "P, plant (N/deg)", make_tf(p.model.num, p.model.den, p.model.dt)))
    if p.design is not None:
        systems.append(("C", "C, controller (deg/N)", make_tf(*p.design.C, p.design.dt)))
    fig, (ax_m, ax_p) = new_figure(2, 5.0)
    for (name, label, G), color in zip(systems, ("C0", "C3"), strict=False):
        g = freq_response(G, 2 * np.pi * f_hz)
        plot_line(
            ax_m,
            data,
            f"{name}_magnitude_db",
            f_hz,
            20 * np.log10(np.abs(g)),
            color=color,
            label=label,
        )
        plot_line(
            ax_p,
            data,
            f"{name}_phase_deg",
            f_hz,
            np.degrees(np.unwrap(np.angle(g))),
            color=color,
            label=label,
        )
    title = f"{p.label}: Bode plot (Nyquist frequency {nyquist_hz:.2f} Hz)"
    _frequency_axes(ax_m, ax_p, title, "best", f_hz[0], nyquist_hz)
    shown = " and ".join(name for name, _, _ in systems)
    return fig, f"Frequency response of {shown} up to the Nyquist frequency {nyquist_hz:.2f} Hz."


def loop_figure(p: Pair, report: Report, data: Sidecar) -> tuple[Figure, str]:
    """S, T and loop gain P·C (dB), the loop's phase, the margins at their crossovers."""
    assert p.model is not None and p.design is not None
    dt = p.design.dt
    P = make_tf(p.model.num, p.model.den, p.model.dt)
    C = make_tf(*p.design.C, dt)
    f_hz = frequencies_hz(dt)
    w = 2 * np.pi * f_hz
    loop = freq_response(P, w) * freq_response(C, w)
    S, T = 1.0 / (1.0 + loop), loop / (1.0 + loop)
    m = youla.margins(P, C)
    fig, (ax_m, ax_p) = new_figure(2, 5.4)
    db = lambda g: 20 * np.log10(np.abs(g))  # noqa: E731
    plot_line(ax_m, data, "loop_gain_db", f_hz, db(loop), color="C0", label="loop gain P·C")
    plot_line(ax_m, data, "S_db", f_hz, db(S), color="C3", label="S = 1/(1 + PC)")
    plot_line(ax_m, data, "T_db", f_hz, db(T), color="C2", label="T = PC/(1 + PC)")
    ax_m.axhline(0.0, color="0.4", lw=0.8)
    phase = np.degrees(np.unwrap(np.angle(loop)))
    plot_line(ax_p, data, "loop_phase_deg", f_hz, phase, color="C0", label="phase of P·C")
    # Unwrapping may put the phase crossover at -180 - 360 k: mark the branch drawn.
    branch = -180.0 + 360.0 * np.round((np.interp(m.gain_crossover_rad_s, w, phase) + 180) / 360)
    ax_p.axhline(branch, color="0.4", lw=0.8, ls="--")
    ms = float(np.max(np.abs(S)))
    marks: dict[str, float] = {"peak_sensitivity": ms, "peak_sensitivity_db": 20 * math.log10(ms)}
    notes = [f"peak |S| = {ms:.3g} ({20 * math.log10(ms):.1f} dB)"]
    if math.isfinite(m.gain_crossover_rad_s) and m.gain_crossover_rad_s > 0:
        fc = m.gain_crossover_rad_s / (2 * np.pi)
        phase_c = float(np.interp(fc, f_hz, phase))
        ax_m.plot([fc], [0.0], "o", color="k")
        ax_p.vlines(fc, branch, phase_c, color="k", lw=2.0)
        ax_p.annotate(
            f"phase margin {m.phase_margin_deg:.1f}°",
            (fc, phase_c),
            textcoords="offset points",
            xytext=(6, 6),
        )
        marks |= {"gain_crossover_hz": fc, "phase_margin_deg": m.phase_margin_deg}
        notes.append(f"phase margin {m.phase_margin_deg:.1f}° at {fc:.3g} Hz")
    if math.isfinite(m.gain_margin) and math.isfinite(m.phase_crossover_rad_s):
        fp = m.phase_crossover_rad_s / (2 * np.pi)
        gain_p = float(np.interp(fp, f_hz, db(loop)))
        ax_m.vlines(fp, gain_p, 0.0, color="k", lw=2.0)
        ax_m.annotate(
            f"gain margin {20 * math.log10(m.gain_margin):.1f} dB",
            (fp, gain_p),
            textcoords="offset points",
            xytext=(-120, -12),
        )
        marks |= {"phase_crossover_hz": fp, "gain_margin_db": 20 * math.log10(m.gain_margin)}
        notes.append(f"gain margin {20 * math.log10(m.gain_margin):.1f} dB at {fp:.3g} Hz")
    else:
        notes.append("gain margin infinite (the phase of P·C never crosses -180°)")
    data["margins"] = marks
    title = f"{p.label}: loop shapes of the design"
    _frequency_axes(ax_m, ax_p, title, "lower left", f_hz[0], f_hz[-1])
    return fig, (
        "Sensitivity S, complementary sensitivity T and loop gain P·C of the identified "
        "plant with the designed C; " + "; ".join(notes) + "."
    )


def convergence_figure(p: Pair, report: Report, data: Sidecar) -> tuple[Figure, str]:
    """|M(e^jω)| of the campaign's law on the identified plant at each plant gain."""
    assert p.design is not None
    config = make_config(report.info.config, f"campaign {report.info.id}")
    law, described = campaign_law(config, p.design)
    C = make_tf(*p.design.C, p.design.dt)
    fig, (ax,) = new_figure()
    lines = []
    for g in PLANT_GAINS if p.model is not None else (1.0,):
        # The true loop: the identified plant with its gain off by g (or the design's T).
        true_loop = (
            convergence.closed_loop(make_tf(p.model.num, p.model.den, p.model.dt), C, g)
            if p.model is not None
            else make_tf(*p.design.T, p.design.dt)
        )
        a = convergence.analyze(law, true_loop, config.samples)
        plot_line(
            ax,
            data,
            f"plant_gain_{g:g}",
            a.omega_rad_s / (2 * np.pi),
            np.abs(a.frequency_map),
            label=f"plant gain x{g:g}: sup |M| = {a.frequency_bound:.3g}",
        )
        verdict = "converges" if a.converges else "does not converge"
        lines.append(
            f"x{g:g}: ρ(M) = {a.spectral_radius:.4g} ({verdict}), σ̄(M) = "
            f"{a.max_singular_value:.4g}, sup |M(e^jω)| = {a.frequency_bound:.4g}"
        )
    ax.axhline(1.0, color="k", lw=0.8, ls="--", label="monotone bound")
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("|M(e^jω)|, contraction per iteration")
    ax.set_title(f"{p.label}: convergence of the learning law")
    ax.set_ylim(bottom=0.0)
    ax.legend(loc="best")
    return fig, (
        f"Iteration map M of the {described} over N = {config.samples} samples, with the "
        "identified plant as the true plant and its gain off by the factors shown (the "
        "nominal map of L = 1/T is zero). " + "; ".join(lines) + ". ρ and σ̄ are of the "
        "lifted map, edge effects included; |M| uses |D|² for a zero-phase D."
    )
