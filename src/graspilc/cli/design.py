"""Commands on a plant model: ``reproduce``, ``design`` and ``simulate``.

The published design rebuilt from its plant, a design from any plant and target, and a
learning study on the model-based hand against its analysis.
"""

from __future__ import annotations

import math
from typing import Any

import typer
from rich.markup import escape

from graspilc.cli.options import check_range, floats
from graspilc.cli.output import console, err_console, fail, print_json, run_or_fail

__all__ = [
    "design",
    "law_prediction",
    "print_learning",
    "print_prediction",
    "reproduce",
    "simulate",
]

PLANT_NUM = "0.7902,0.6208"
PLANT_DEN = "1,-0.9748,0.3442"
LAWS = ("paper", "p-type", "norm-optimal", "none")
LAW_HELP = "Learning law: paper, p-type, norm-optimal, none."
INVERSE_HELP = "Learning filter of the paper's law: auto (designed), exact (1/T) or zero-phase."
EFFORT_HELP = (
    "Trade-off of error against effort: the smoothest feedforward whose predicted converged "
    "error is within this multiple of the smallest (1: the error alone)."
)
PTYPE_GAIN = 0.5
"""The P-type gain k of every command (campaigns and simulate): at 1.0 it ends above
iteration 0 on lightly damped plants."""
EFFORT_PRICE = 1.1
"""The default trade-off (:data:`graspilc.tuning.EFFORT_PRICE`)."""
INVERSES = ("exact", "zero-phase")


def check_choice(option: str, value: str, allowed: tuple[str, ...]) -> None:
    """Exit 2 unless ``value`` is one of ``allowed``."""
    if value not in allowed:
        fail(f"{option}: expected one of {', '.join(allowed)}, found {value!r}")


def law_prediction(
    d: Any,
    law: str,
    reference: Any,
    noise_n: float,
    gain_error: float,
    iterations: int,
    gain: float,
    step_weight: float,
    input_weight: float,
) -> dict[str, Any]:
    """A law other than the paper's on the design's T: its predicted error and roughness on
    the nominal plant and at the gain extremes (N, N, × iteration 0)."""
    from graspilc import ilc, tuning
    from graspilc.convergence import closed_loop, predict, scaled_plant

    the_law = ilc.make_law(
        law,  # type: ignore[arg-type]
        d.L,
        d.T,
        len(reference),
        gain=gain,
        input_weight=input_weight,
        step_weight=step_weight,
    )
    rows = []
    for g in (1.0, 1.0 - gain_error, 1.0 + gain_error):
        p = predict(
            the_law,
            closed_loop(d.P, d.C, g),
            reference,
            iterations,
            noise_n,
            command_maps=[tuning.command_map(scaled_plant(d.P, g), d.C)],
        )
        assert not isinstance(p, list)
        ruf, ru = p.converged_roughness(min(3, iterations))
        rows.append(
            {
                "plant_gain": g,
                "predicted_initial_n": float(p.error_norms[0]),
                "predicted_converged_n": p.converged_n(min(3, iterations)),
                "predicted_feedforward_roughness_n": ruf,
                "predicted_command_roughness_ratio": ru / float(p.command_roughness[0]),
            }
        )
    return {"law": law, "kept_zeros": [str(z) for z in d.kept_zeros], "plants": rows}


def print_prediction(prediction: dict[str, Any]) -> None:
    """One line per plant gain: a non-paper law's predicted error and roughness."""
    for row in prediction["plants"]:
        console.print(
            f"{prediction['law']} at plant gain {row['plant_gain']:.2g}: predicted converged "
            f"error {row['predicted_converged_n']:.3g} N (from {row['predicted_initial_n']:.3g}"
            f" N), feedforward roughness {row['predicted_feedforward_roughness_n']:.3g} N, "
            f"servo command roughness {row['predicted_command_roughness_ratio']:.2f} × "
            "iteration 0's",
            highlight=False,
        )


def reproduce(
    as_json: bool = typer.Option(False, "--json", help="Print JSON for scripts."),
) -> None:
    """Rebuild the published design from its published plant; compare part by part."""
    from rich.table import Table

    from graspilc.paper import reproduce as rebuild

    d, rows = run_or_fail(rebuild)
    if as_json:
        print_json({"design": d.as_dict(), "comparison": [r.as_dict() for r in rows]})
        return
    table = Table(
        "part",
        "paper",
        "computed",
        "agrees",
        "what was measured",
        title="published design vs computed (Ts = 0.0568 s)",
        show_lines=True,
    )
    mark = {True: "[green]yes[/]", False: "[red]no[/]", None: "-"}
    for r in rows:
        table.add_row(r.part, r.paper, r.computed, mark[r.agrees], r.explanation)
    console.print(table)
    m = d.margins
    console.print(
        f"gain margin {m.gain_margin:.3g} ({20 * math.log10(m.gain_margin):.1f} dB), phase "
        f"margin {m.phase_margin_deg:.1f} deg at {m.gain_crossover_rad_s:.3g} rad/s, internally "
        f"stable: {d.internally_stable}, integral action: {d.integral_action}"
    )


def design(
    plant_num: str = typer.Option(PLANT_NUM, help="Plant numerator, descending powers of z."),
    plant_den: str = typer.Option(PLANT_DEN, help="Plant denominator, descending powers of z."),
    dt: float = typer.Option(0.0568, help="Sample period (s)."),
    poles: str = typer.Option("-3,-3", help="Continuous target poles (rad/s), e.g. --poles=-3,-3."),
    delay: int = typer.Option(1, help="Extra samples of delay in the target."),
    baseline_num: str | None = typer.Option(None, help="Baseline controller Co numerator."),
    baseline_den: str | None = typer.Option(None, help="Baseline controller Co denominator."),
    target_num: str | None = typer.Option(None, help="Target T numerator (overrides --poles)."),
    target_den: str | None = typer.Option(None, help="Target T denominator (overrides --poles)."),
    reduce: int | None = typer.Option(None, help="Also reduce C to this order (balanced trunc.)."),
    noise_n: float = typer.Option(
        0.05, "--noise-n", help="Sensor noise std the D design assumes (N)."
    ),
    gain_error: float = typer.Option(0.3, help="Relative plant gain error the D design assumes."),
    reference_n: float = typer.Option(10.0, "--reference-n", help="Force reference (N)."),
    samples: int = typer.Option(90, help="Samples per trial N."),
    rise_s: float = typer.Option(0.5, help="Rise time of the force reference (s)."),
    iterations: int = typer.Option(6, help="Last iteration K the learning design judges (3..K)."),
    gain: float = typer.Option(1.0, help="Learning gain γ of the first updates."),
    cutoff_hz: float | None = typer.Option(None, help="Force D's cutoff (Hz; default: designed)."),
    no_filter: bool = typer.Option(False, "--no-filter", help="Force no D."),
    decay_from: int | None = typer.Option(None, help="Force the first decaying update."),
    constant_gain: bool = typer.Option(False, "--constant-gain", help="Force a constant γ."),
    law: str = typer.Option("paper", help=LAW_HELP),
    inverse: str = typer.Option("auto", help=INVERSE_HELP),
    effort_price: float = typer.Option(EFFORT_PRICE, help=EFFORT_HELP),
    step_weight: float = typer.Option(1e-3, help="Norm-optimal step weight λ."),
    input_weight: float = typer.Option(0.0, help="Norm-optimal input weight ρ."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON for scripts."),
) -> None:
    """Design Q, C and L from a plant and a target closed loop, and the learning filter.

    For the paper's law, the learning filter (1/T or its zero-phase inverse), D (a cutoff
    or none) and the gain schedule are chosen from the model, a stated gain error and
    the noise: among the candidates that converge monotonically on every plant of the
    uncertainty set and end below the initial error, the smoothest feedforward whose
    predicted converged error is within --effort-price of the smallest (the table lists
    them all, with the predicted roughness of the feedforward and the servo command).
    The other laws use T as a model only: a plant zero outside the unit circle is kept
    in T (norm-optimal handles it), and their prediction is printed.
    """
    from graspilc.lti import make_tf
    from graspilc.youla import design as build
    from graspilc.youla import reduce_controller, target_from_poles, tf_dict

    def job() -> dict[str, Any]:
        P = make_tf(floats(plant_num, "--plant-num"), floats(plant_den, "--plant-den"), dt)
        if (target_num is None) != (target_den is None):
            fail("give both --target-num and --target-den, or neither")
        if target_num is not None and target_den is not None:
            T = make_tf(floats(target_num, "--target-num"), floats(target_den, "--target-den"), dt)
        else:
            T = target_from_poles(floats(poles, "--poles"), dt, delay)
        if (baseline_num is None) != (baseline_den is None):
            fail("give both --baseline-num and --baseline-den, or neither")
        Co = None
        if baseline_num is not None and baseline_den is not None:
            Co = make_tf(
                floats(baseline_num, "--baseline-num"), floats(baseline_den, "--baseline-den"), dt
            )
        check_choice("--law", law, LAWS)
        check_choice("--inverse", inverse, ("auto", *INVERSES))
        # only 1/T itself needs the plant invertible: the zero-phase inverse takes a kept zero
        d = build(P, T, Co, invert=law == "paper" and inverse == "exact")
        out = d.as_dict()
        from graspilc import tuning
        from graspilc.loop import force_reference

        if no_filter and cutoff_hz is not None:
            fail("give --cutoff-hz or --no-filter, not both")
        if constant_gain and decay_from is not None:
            fail("give --decay-from or --constant-gain, not both")
        r = force_reference(reference_n, samples, dt, rise_s)
        if law != "paper":
            out["learning"] = None
            out["prediction"] = law_prediction(
                d, law, r, noise_n, gain_error, iterations, gain, step_weight, input_weight
            )
            return out
        ld = tuning.design_learning(
            d.P,
            d.C,
            d.L,
            r,
            noise_std_n=noise_n,
            uncertainty=tuning.stated_uncertainty(gain_error),
            iterations=iterations,
            gain=gain,
            cutoff_hz=None if no_filter else ("auto" if cutoff_hz is None else cutoff_hz),
            decay_from=None if constant_gain else ("auto" if decay_from is None else decay_from),
            converged_from=min(3, iterations),
            inverse=inverse,
            effort_price=effort_price,
        )
        out["learning"] = ld.as_dict()
        from graspilc.studies import model_hand_check

        out["model_hand"] = model_hand_check(
            d, ld.law(d.L), r, gain_error, iterations, noise_n, converged_from=min(3, iterations)
        )
        if reduce is not None:
            red = reduce_controller(d, reduce)
            out["C_reduced"] = tf_dict(red.C) | {
                "closed_loop_max_deviation": red.closed_loop_max_deviation,
                "internally_stable": red.internally_stable,
                "hankel_singular_values": red.hankel_singular_values.tolist(),
            }
        return out

    out = run_or_fail(job)
    if as_json:
        print_json(out)
        return
    import numpy as np

    from graspilc.paper import tf_text

    for name in ("P", "T", "Q", "C", "L") + (("C_reduced",) if reduce is not None else ()):
        text = tf_text(np.array(out[name]["num"]), np.array(out[name]["den"]))
        console.print(f"[bold]{name}[/] = {text}", highlight=False)
    c = out["checks"]
    console.print(
        f"internally stable: {c['internally_stable']}, integral action: "
        f"{c['integral_action']}, gain margin {c['gain_margin']:.3g}, "
        f"phase margin {c['phase_margin_deg']:.1f} deg",
        highlight=False,
    )
    from rich.table import Table

    learning = out["learning"]
    if learning is None:
        print_prediction(out["prediction"])
        return
    if learning["candidates"]:
        table = Table(
            "L",
            "D",
            "γ",
            "margin",
            "predicted converged (N)",
            "bias (N)",
            "noise × σ√N",
            "Δuf RMS (N)",
            "Δu × it. 0",
            "acceptable",
            title="learning filter candidates (worst plant of the uncertainty set; "
            "roughness: RMS sample-to-sample change, nominal plant)",
        )
        for cand in learning["candidates"]:
            table.add_row(
                "1/T" if cand["inverse"] == "exact" else "zero-phase",
                "none" if cand["cutoff_hz"] is None else f"{cand['cutoff_hz']:g} Hz",
                "constant" if cand["decay_from"] is None else f"decays from {cand['decay_from']}",
                f"{cand['margin']:.3f}",
                f"{cand['predicted_converged_n']:.3f}",
                f"{cand['predicted_bias_n']:.3f}",
                f"{cand['noise_amplification']:.2f}",
                f"{cand['predicted_feedforward_roughness_n']:.3g}",
                f"{cand['predicted_command_roughness_ratio']:.2f}",
                "yes" if cand["acceptable"] else "[red]no[/]",
            )
        console.print(table)
    print_learning(learning)
    check = out["model_hand"]
    rows = check["plants"]
    console.print(
        f"on the model-based hand (servo steps, limits, reflex, contact detection; "
        f"{check['runs']} runs per gain): converged "
        + " / ".join(f"{x['simulated_converged_n']:.3g}" for x in rows)
        + " N at plant gain "
        + " / ".join(f"{x['plant_gain']:.2g}" for x in rows)
        + ", linear prediction "
        + " / ".join(f"{x['predicted_converged_n']:.3g}" for x in rows)
        + " N",
        highlight=False,
    )
    if check["warning"]:
        err_console.print(f"[bold yellow]warning:[/] {escape(check['warning'])}")


def simulate(
    plant_num: str = typer.Option("0.7902,0.6208", help="Plant numerator, descending powers of z."),
    plant_den: str = typer.Option("1,-0.9748,0.3442", help="Plant denominator, descending z."),
    dt: float = typer.Option(0.0568, help="Sample period (s)."),
    poles: str = typer.Option("-3,-3", help="Continuous target poles (rad/s), e.g. --poles=-3,-3."),
    delay: int = typer.Option(1, help="Extra samples of delay in the target."),
    law: str = typer.Option("paper", help=LAW_HELP),
    gain: float | None = typer.Option(
        None, help=f"Learning gain: γ of the paper's law (1.0), k of p-type ({PTYPE_GAIN})."
    ),
    inverse: str = typer.Option("auto", help=INVERSE_HELP),
    effort_price: float = typer.Option(EFFORT_PRICE, help=EFFORT_HELP),
    cutoff_hz: float | None = typer.Option(
        None, help="Cutoff of the zero-phase Butterworth D (Hz; default: designed from the model)."
    ),
    no_filter: bool = typer.Option(False, "--no-filter", help="Learn without D."),
    decay_from: int | None = typer.Option(
        None, help="First update whose gain decays (γ/2, γ/3, ...; default: designed)."
    ),
    constant_gain: bool = typer.Option(False, "--constant-gain", help="Never decay γ."),
    gain_error: float | None = typer.Option(
        None, help="Relative plant gain error the design assumes (default: max(0.3, plant error))."
    ),
    order: int = typer.Option(2, help="Order of D."),
    step_weight: float = typer.Option(1e-3, help="Norm-optimal step weight λ."),
    input_weight: float = typer.Option(0.0, help="Norm-optimal input weight ρ."),
    noise_n: float = typer.Option(0.05, "--noise-n", help="Sensor noise std (N)."),
    plant_error: float = typer.Option(
        0.0,
        help="Gain spread across runs: each run's plant is multiplied by "
        "--plant-gain × (1 + U(-e, e)); 0.3 = ±30%.",
    ),
    plant_gain: float = typer.Option(1.0, help="Fixed plant gain multiplier of every run."),
    servo_resolution: float = typer.Option(
        0.1, help="Servo step (degrees; 0.1 is what the firmware commands, 0 for none)."
    ),
    rise_s: float = typer.Option(0.5, help="Rise time of the force reference (s); 0: a step."),
    runs: int = typer.Option(10, help="Learning runs (Monte Carlo)."),
    iterations: int = typer.Option(10, help="Learning updates per run (trials = iterations + 1)."),
    samples: int = typer.Option(90, help="Samples per trial N."),
    reference_n: float = typer.Option(10.0, "--reference-n", help="Force reference (N)."),
    guard: bool = typer.Option(
        True,
        "--guard/--no-guard",
        help="Divergence guard, as in campaigns: stop runs whose error keeps growing, and "
        "halve the step after the force reflex tripped.",
    ),
    constrained: bool = typer.Option(
        True,
        "--constrained/--unconstrained",
        help="Project every update onto the hand's limits, as in campaigns.",
    ),
    seed: int = typer.Option(0, help="Seed of gains and noise."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON for scripts."),
) -> None:
    """Learning study on the model-based hand: error norm per iteration vs the analysis."""
    from graspilc.studies import study

    check_choice("--law", law, LAWS)
    check_choice("--inverse", inverse, ("auto", *INVERSES))
    if gain is None:
        gain = PTYPE_GAIN if law == "p-type" else 1.0
    check_range("--runs", runs, 1, 10000)
    check_range("--iterations", iterations, 0, 1000)
    check_range("--samples", samples, 10, 2000)
    check_range("--rise-s", rise_s, 0, 60, " s")
    check_range("--reference-n", reference_n, 0, 19.62, " N")
    check_range("--plant-gain", plant_gain, 1e-3, 1e3)
    check_range("--seed", seed, 0, 2**63 - 1)
    result = run_or_fail(
        lambda: study(
            plant_num=floats(plant_num, "--plant-num"),
            plant_den=floats(plant_den, "--plant-den"),
            dt=dt,
            poles_s=floats(poles, "--poles"),
            delay=delay,
            law=law,  # type: ignore[arg-type]
            gain=gain,
            cutoff_hz=None if no_filter else ("auto" if cutoff_hz is None else cutoff_hz),
            decay_from=None if constant_gain else ("auto" if decay_from is None else decay_from),
            gain_error=gain_error,
            order=order,
            rise_s=rise_s,
            n_samples=samples,
            reference_n=reference_n,
            runs=runs,
            iterations=iterations,
            seed=seed,
            noise_std_n=noise_n,
            plant_error=plant_error,
            plant_gain=plant_gain,
            use_guard=guard,
            constrained=constrained,
            input_weight=input_weight,
            step_weight=step_weight,
            servo_resolution_deg=servo_resolution,
            inverse=inverse,
            effort_price=effort_price,
        )
    )
    out = result.as_dict()
    if as_json:
        print_json(out)
        return
    from rich.table import Table

    table = Table(
        "iteration",
        "mean ||e|| (N)",
        "std",
        "measured ratio",
        "predicted ||e|| (N)",
        "predicted ratio",
        "faulted runs",
        title=f"{law} law, {runs} runs, N = {samples}, ||e|| = 2-norm of r - y",
    )
    prev_m = prev_p = None
    for it in out["iterations"]:
        m, p = it["error_norm_mean"], it["predicted_error_norm"]
        ratio = "" if prev_m is None else f"{m / prev_m:.3f}"
        pratio = "" if not prev_p else f"{p / prev_p:.3f}"
        table.add_row(
            str(it["index"]),
            f"{m:.3f}",
            f"{it['error_norm_std']:.3f}",
            ratio,
            f"{p:.3f}",
            pratio,
            str(it["faulted_runs"]),
        )
        prev_m, prev_p = m, p
    console.print(table)
    a = out["analysis"]
    pred = out["iterations"][-1]["predicted_error_norm"]
    console.print(
        f"analysis at plant gain {plant_gain:g}: predicted converged error {pred:.3g} N "
        f"(noise {noise_n:g} N included), noise amplification {a['noise_amplification']:.3g} "
        f"× σ√N; spectral radius {a['spectral_radius']:.3g} (says only whether it converges, "
        f"not where), max singular value {a['max_singular_value']:.3g}, frequency bound "
        f"{a['frequency_bound']:.3g}; guard stopped {out['guard_tripped_runs']} run(s)",
        highlight=False,
    )
    if out["learning"] is not None:
        print_learning(out["learning"])
    for w in out["warnings"]:
        err_console.print(f"[bold yellow]warning:[/] {escape(w)}", highlight=False)


def print_learning(learning: dict[str, Any]) -> None:
    """One line: the learning design's choice, its prediction and margin."""
    c = learning["choice"]
    how = "as given" if learning["forced"] else "designed from the model"
    console.print(
        f"learning: {c['describe']} ({how}; {learning['uncertainty']['source']}, noise "
        f"{learning['noise_std_n']:.3g} N): predicted converged error "
        f"{c['predicted_converged_n']:.3g} N (iterations {learning['converged_from']}-, "
        f"from {c['predicted_initial_n']:.3g} N), bias {c['predicted_bias_n']:.3g} N, noise "
        f"amplification {c['noise_amplification']:.3g} × σ√N, robustness margin {c['margin']:.3g}; "
        f"feedforward roughness {c.get('predicted_feedforward_roughness_n', math.nan):.3g} N, "
        f"servo command roughness {c.get('predicted_command_roughness_ratio', math.nan):.2f} × "
        "iteration 0's",
        highlight=False,
    )
    alone = learning.get("error_alone")
    if alone:
        console.print(
            f"  on the error alone: {alone['describe']}, predicted "
            f"{alone['predicted_converged_n']:.3g} N with feedforward roughness "
            f"{alone['predicted_feedforward_roughness_n']:.3g} N, servo command "
            f"{alone['predicted_command_roughness_ratio']:.2f} × (trade-off: within "
            f"{learning['effort_price']:g} × its error, the smoothest; --effort-price 1 "
            "chooses on the error alone)",
            highlight=False,
        )
    if learning.get("warning"):
        err_console.print(f"[bold yellow]warning:[/] {escape(learning['warning'])}")
