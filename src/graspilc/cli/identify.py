"""``graspilc identify``: an ARX model of servo to force, from a log or a simulation."""

from __future__ import annotations

from typing import Any

import typer

from graspilc.cli.options import given
from graspilc.cli.output import console, err_console, fail, print_json, run_or_fail

__all__ = ["identify", "identify_warnings"]


def identify(
    ctx: typer.Context,
    file: str | None = typer.Argument(None, help="CSV log: time or sample, servo, force."),
    na: int = typer.Option(2, help="Denominator order."),
    nb: int = typer.Option(2, help="Numerator order."),
    nk: int = typer.Option(1, help="Input delay (samples)."),
    method: str = typer.Option(
        "oe", help="oe (output error with an offset: unbiased by sensor noise), rls or batch."
    ),
    forgetting: float = typer.Option(1.0, help="RLS forgetting factor in (0, 1]."),
    contact_threshold: float = typer.Option(0.2, help="Contact threshold (N)."),
    dt: float | None = typer.Option(None, help="Sample period (s) for logs with a sample index."),
    backend: str | None = typer.Option(
        None, help="mujoco: run the identification grasp in simulation instead of a log."
    ),
    object_name: str = typer.Option("spool", "--object", help="Object, with --backend."),
    finger: str = typer.Option("thumb", help="Finger, with --backend."),
    seed: int = typer.Option(0, help="Seed of the simulated grasp, with --backend."),
    servo: str = typer.Option("ideal", help="Servo model, with --backend: ideal or analog."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON for scripts."),
) -> None:
    """Identify an ARX model of servo position to force from a grasp log or a simulation."""
    from graspilc import sysid

    if backend is not None:
        if file is not None or backend != "mujoco":
            fail("--backend mujoco identifies in simulation; give either it or a CSV log")
        log_only = given(ctx, "na", "nb", "nk", "method", "forgetting", "contact_threshold", "dt")
        if log_only:
            fail(
                f"{', '.join(log_only)}: options for a CSV log, found with --backend mujoco "
                "(which identifies ARX(2, 2, nk) by output error, as a campaign does); leave "
                "them out"
            )
        _identify_in_simulation(object_name, finger, seed, servo, as_json)
        return
    simulation_only = given(ctx, "object_name", "finger", "seed", "servo")
    if simulation_only:
        fail(
            f"{', '.join(simulation_only)}: options of --backend mujoco, found with a CSV log; "
            "leave them out, or add --backend mujoco instead of the log"
        )

    def job() -> dict[str, Any]:
        if file is None:
            fail("give a CSV log to identify from, or --backend mujoco")
        assert file is not None
        log = sysid.load_csv(file, dt=dt)
        u, y, k0 = sysid.trim_to_contact(log.servo_deg, log.force_n, contact_threshold)
        if method == "oe":
            model = sysid.fit_oe(u, y, na, nb, nk, log.dt)
        else:
            model = sysid.fit_arx(
                u,
                y,
                na,
                nb,
                nk,
                log.dt,
                method=method,  # type: ignore[arg-type]
                forgetting=forgetting,
            )
        return {
            "dt": log.dt,
            "num": model.num.tolist(),
            "den": model.den.tolist(),
            "theta": model.theta.tolist(),
            "contact_sample": k0,
            "samples": int(y.size),
            "fit_percent": {
                "simulation": model.fit_percent(u, y, "simulation"),
                "one_step": model.fit_percent(u, y, "one_step"),
            },
            "fit_data": "the log",
            "dt_assumed": log.dt_assumed,
            "offset_n": model.offset_n,
            "problems": sysid.model_problems(model, y.size * log.dt),
        }

    out = run_or_fail(job)
    identify_warnings(out)
    if as_json:
        print_json(out)
        return
    import numpy as np

    from graspilc.paper import tf_text

    console.print(
        f"P(z) = {tf_text(np.array(out['num']), np.array(out['den']))}, "
        f"dt = {out['dt']:.4g} s, from contact at sample {out['contact_sample']} "
        f"({out['samples']} samples)",
        highlight=False,
    )
    fp = out["fit_percent"]
    console.print(f"fit: simulation {fp['simulation']:.1f} %, one-step {fp['one_step']:.1f} %")


def _identify_in_simulation(
    object_name: str, finger: str, seed: int, servo: str, as_json: bool
) -> None:
    """The paper's identification grasp on the MuJoCo hand, compared with the paper."""
    from graspilc.calibrate import calibrate

    cal = run_or_fail(lambda: calibrate(object_name, finger, seed, servo=servo))
    out: dict[str, Any] = {
        "dt": cal.model.dt,
        "num": cal.model.num.tolist(),
        "den": cal.model.den.tolist(),
        "theta": cal.model.theta.tolist(),
        "dc_gain_n_per_deg": cal.dc_gain_n_per_deg,
        "time_constant_s": cal.time_constant_s,
        "fit_percent": {"simulation": cal.fit_percent, "one_step": None},
        "fit_data": "a fresh grasp (seed + 1), not the identification grasp",
        "problems": cal.problems,
        "servo": servo,
        "paper": {
            "dc_gain_n_per_deg": cal.paper_dc_gain_n_per_deg,
            "time_constant_s": cal.paper_time_constant_s,
        },
    }
    identify_warnings(out)
    if as_json:
        print_json(out)
        return
    from graspilc.paper import tf_text

    ratio_g = cal.dc_gain_n_per_deg / cal.paper_dc_gain_n_per_deg
    ratio_t = cal.time_constant_s / cal.paper_time_constant_s
    console.print(
        f"P(z) = {tf_text(cal.model.num, cal.model.den)}, dt = {cal.model.dt} s "
        f"({finger} on the {object_name}, MuJoCo, {servo} servo)",
        highlight=False,
    )
    console.print(
        f"DC gain {cal.dc_gain_n_per_deg:.3f} N/deg (paper "
        f"{cal.paper_dc_gain_n_per_deg:.3f}, ratio {ratio_g:.2f}); time constant "
        f"{cal.time_constant_s:.3f} s (paper {cal.paper_time_constant_s:.3f}, ratio "
        f"{ratio_t:.2f}); simulation fit on a fresh grasp {cal.fit_percent:.1f} %",
        highlight=False,
    )


def identify_warnings(out: dict[str, Any]) -> None:
    """Warn on stderr about an assumed period and a model that explains its data poorly."""
    from graspilc.planning import WARN_FIT_PERCENT

    if out.get("dt_assumed"):
        err_console.print(
            f"[yellow]warning:[/] the log has a sample index and no time column: dt = "
            f"{out['dt']} s assumed (the hand's period); give --dt if it was sampled otherwise",
            highlight=False,
            soft_wrap=True,
        )
    for problem in out.get("problems", []):
        err_console.print(
            f"[yellow]warning:[/] the model is not one to design with: {problem}",
            highlight=False,
            soft_wrap=True,
        )
    fit = out["fit_percent"]["simulation"]
    if fit is not None and fit < WARN_FIT_PERCENT:
        err_console.print(
            f"[yellow]warning:[/] the model explains {out['fit_data']} only {fit:.0f} % "
            f"(simulation fit < {WARN_FIT_PERCENT:.0f} %): the force did not follow the servo "
            "well; check the log, or try other orders (--na, --nb, --nk)",
            highlight=False,
            soft_wrap=True,
        )
