"""Command line of graspilc: parse, call one library function, print.

Errors that graspilc raises on purpose exit with status 2 and their message on stderr.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import typer
from rich.console import Console
from rich.markup import escape

from graspilc.errors import GraspilcError

__all__ = ["app"]

app = typer.Typer(
    no_args_is_help=True,
    add_completion=False,
    help=__doc__,
    context_settings={"help_option_names": ["-h", "--help"]},
)
console = Console()
err_console = Console(stderr=True)


def _show_version(value: bool) -> None:
    if value:
        from graspilc import __version__

        sys.stdout.write(f"graspilc {__version__}\n")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(
        False, "--version", callback=_show_version, is_eager=True, help="Print the version."
    ),
) -> None:
    """Command line of graspilc: parse, call one library function, print."""


def _flags_show_no_type() -> None:
    """A flag takes no value: show no ``<bool>`` type beside it in ``--help``.

    Newer Typer versions label every option with its type, flags included; this keeps
    the label for options that take a value and drops it for flags.
    """
    option = typer.core.TyperOption
    shown = getattr(option, "display_type_rich", None)
    if shown is None:
        return

    def display(self: Any, ctx: Any) -> str | None:
        return None if self.is_flag else shown(self, ctx)

    option.display_type_rich = display  # type: ignore[method-assign]


_flags_show_no_type()

F = TypeVar("F", bound=Callable[..., Any])


def fail(message: str) -> None:
    """Print an error on stderr and exit with status 2."""
    err_console.print(f"[bold red]error:[/] {escape(message)}", highlight=False, soft_wrap=True)
    raise typer.Exit(2)


def _strict(value: Any) -> Any:
    """NaN and infinities (e.g. the stats of an iteration where every run failed) -> None."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _strict(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_strict(v) for v in value]
    return value


def print_json(data: Any) -> None:
    """Print data as strict JSON on stdout (plain, for scripts; no NaN or Infinity)."""
    sys.stdout.write(json.dumps(_strict(data), indent=2, allow_nan=False) + "\n")


def run_or_fail(fn: Callable[[], Any]) -> Any:
    """Call fn; turn a graspilc error into exit status 2 with its message."""
    try:
        return fn()
    except GraspilcError as exc:
        fail(str(exc))


def floats(text: str, name: str) -> list[float]:
    """Parse a comma-separated list of numbers given for option ``name``."""
    try:
        return [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        fail(f"{name}: expected comma-separated numbers such as 0.79,0.62, found {text!r}")
    return []


def check_range(name: str, value: float, low: float, high: float, unit: str = "") -> None:
    """Exit 2 unless ``low <= value <= high`` (and finite), naming the option."""
    if not (math.isfinite(value) and low <= value <= high):
        fail(f"{name}: expected {low:g} to {high:g}{unit}, found {value:g}; give a value in range")


hand_app = typer.Typer(no_args_is_help=True, help="Talk to a real hand over a serial port.")
app.add_typer(hand_app, name="hand")
runs_app = typer.Typer(no_args_is_help=True, help="Inspect and export stored campaigns.")
app.add_typer(runs_app, name="runs")

# --- commands below; each one parses, calls one library function, prints ---

PLANT_NUM = "0.7902,0.6208"
PLANT_DEN = "1,-0.9748,0.3442"


@app.command()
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


def names(values: list[str] | None) -> list[str] | None:
    """Names given repeated or comma-separated (``--object spool,ball``), in order."""
    if not values:
        return None
    return [v.strip() for text in values for v in text.split(",") if v.strip()] or None


WORKERS_HELP = (
    "Worker processes the grasps run in (default: one per core; 1: this process; "
    "the serial backend: 1). The store ends the same for any number."
)
SCHEDULER_HELP = (
    "Run the grasps on the Dask cluster whose scheduler is at this address "
    "(tcp://HOST:8786; needs graspilc[cluster] here and on the workers)."
)


def check_pool_options(workers: int | None, scheduler: str | None) -> None:
    """Refuse --workers below 1, or --workers with --scheduler, before anything opens."""
    if workers is not None and workers < 1:
        fail(f"--workers: expected 1 or more worker processes, found {workers}")
    if workers is not None and scheduler is not None:
        fail(
            f"give --workers or --scheduler, not both (found --workers {workers} and "
            f"--scheduler {scheduler}): a cluster's workers are started with `dask worker`"
        )


def grasp_progress(disable: bool) -> tuple[Any, Callable[[str, int, int, int, int], None]]:
    """One progress bar over every grasp of a command, and the callback that moves it."""
    from rich.progress import (
        BarColumn,
        Progress,
        TaskID,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    progress = Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total} grasps"),
        TimeElapsedColumn(),
        TextColumn("ETA"),
        TimeRemainingColumn(),
        console=err_console,
        disable=disable,
    )
    tasks: list[TaskID] = []

    def tick(obj: str, run_index: int, iteration: int, done: int, total: int) -> None:
        if not tasks:  # the bar appears with the first grasp, never before a refusal
            tasks.append(progress.add_task("", total=total))
        progress.update(
            tasks[0],
            completed=done,
            total=total,
            description=f"{obj} run {run_index} iteration {iteration}",
        )

    return progress, tick


def pool_for(backend: str, workers: int | None, scheduler: str | None) -> Any:
    """Where the grasps run: a real hand (serial) is driven from this process by default."""
    from graspilc.parallel import open_pool

    if backend == "serial" and workers is None and scheduler is None:
        workers = 1
    return open_pool(workers, scheduler)


OBJECT_NAMES = "spool, ball, dowel"
FINGER_NAMES = "thumb, index, middle, ring, little"


@app.command()
def run(
    backend: str | None = typer.Option(None, help="mujoco (default), lti or serial."),
    object_: list[str] | None = typer.Option(
        None,
        "--object",
        help=f"Object to grasp: {OBJECT_NAMES}; repeat or comma-separate for several "
        "(default: all three).",
    ),
    fingers: list[str] | None = typer.Option(
        None,
        help=f"Fingers to control: {FINGER_NAMES}; repeat or comma-separate for several "
        "(default: thumb).",
    ),
    runs: int | None = typer.Option(None, help="Independent learning runs per object (10)."),
    iterations: int | None = typer.Option(None, help="Last iteration K: grasps 0..K (6)."),
    law: str | None = typer.Option(None, help="paper (default), p-type, norm-optimal or none."),
    gain: float | None = typer.Option(
        None, help="Learning gain: γ of the paper's law (1.0), k of p-type (0.5)."
    ),
    cutoff_hz: float | None = typer.Option(
        None, help="Cutoff of the zero-phase D (Hz; default: designed from the identified model)."
    ),
    no_filter: bool = typer.Option(False, "--no-filter", help="Learn without D."),
    decay_from: int | None = typer.Option(
        None, help="First update whose gain decays (γ/2, γ/3, ...; default: designed)."
    ),
    constant_gain: bool = typer.Option(False, "--constant-gain", help="Never decay γ."),
    reference_n: float | None = typer.Option(None, help="Force reference (N; default per object)."),
    noise_n: float | None = typer.Option(None, help="Sensor noise (N; default: the backend's)."),
    converge_tol: float | None = typer.Option(
        None, help="Stop a run when the error norm improves by less than this fraction."
    ),
    seed: int | None = typer.Option(None, help="Seed of every random draw (0)."),
    port: str | None = typer.Option(
        None, help="Serial port of the real hand or emulator (--backend serial; or --resume)."
    ),
    config: str | None = typer.Option(None, help="TOML file whose fields mirror these options."),
    store: str | None = typer.Option(None, "--store", help="Experiment store (graspilc.sqlite)."),
    resume_id: int | None = typer.Option(None, "--resume", help="Continue a stored campaign."),
    workers: int | None = typer.Option(None, "--workers", help=WORKERS_HELP),
    scheduler: str | None = typer.Option(None, "--scheduler", help=SCHEDULER_HELP),
    as_json: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
    live: bool = typer.Option(
        False, "--live", help="Show each grasp's force against its reference as it happens."
    ),
) -> None:
    """Run a learning campaign: identify, design, and learn over grasps, for each object."""
    from rich.table import Table

    from graspilc import campaign
    from graspilc.config import load_config, make_config
    from graspilc.store import DEFAULT_STORE_PATH, Store

    given = {
        "backend": backend,
        "objects": names(object_),
        "fingers": names(fingers),
        "runs": runs,
        "iterations": iterations,
        "law": law,
        "gain": gain,
        "cutoff_hz": cutoff_hz,
        "decay_from": decay_from,
        "reference_n": reference_n,
        "noise_n": noise_n,
        "converge_tol": converge_tol,
        "seed": seed,
        "port": port,
    }
    overrides: dict[str, Any] = {k: v for k, v in given.items() if v is not None}
    check_pool_options(workers, scheduler)
    if no_filter:
        if cutoff_hz is not None:
            fail("give --cutoff-hz or --no-filter, not both")
        overrides["cutoff_hz"] = None
    if constant_gain:
        if decay_from is not None:
            fail("give --decay-from or --constant-gain, not both")
        overrides["decay_from"] = None
    progress, tick = grasp_progress(as_json)
    display: Any = progress
    if live and not as_json:
        if scheduler is not None or (workers or 1) > 1:
            fail(
                "--live draws the grasps this process runs: give --workers 1 (or no "
                f"--workers) with --live, found --workers {workers}"
                + (f" --scheduler {scheduler}" if scheduler else "")
            )
        workers = 1
        from graspilc.live import live_display

        display = live_display(progress, err_console)
    path = store or DEFAULT_STORE_PATH
    started: list[int] = [] if resume_id is None else [resume_id]

    def job() -> dict[str, Any]:
        if resume_id is not None:
            if set(overrides) - {"iterations", "port"} or config:
                fail(
                    "--resume continues a campaign with its stored configuration; "
                    "give no other campaign option (only --iterations, to learn on, "
                    "and --port, for a serial campaign on another port)"
                )
            with (
                Store(path, create=False) as db,
                pool_for(db.campaign(resume_id).config["backend"], workers, scheduler) as pool,
                display,
            ):
                campaign.resume(
                    db,
                    resume_id,
                    tick,
                    overrides.get("iterations"),
                    port=overrides.get("port"),
                    pool=pool,
                )
                return campaign.summary(db, resume_id)
        learning_gain = overrides.pop("gain", None)
        cfg = load_config(config, overrides) if config else make_config(overrides)
        if learning_gain is not None:  # --gain is the gain of whichever law is chosen
            key = "ptype_gain" if cfg.law == "p-type" else "gain"
            cfg = make_config(cfg.model_dump() | {key: learning_gain}, "--gain")
        campaign.check(cfg)  # before the store is opened: a refusal writes nothing
        with pool_for(cfg.backend, workers, scheduler) as pool, Store(path) as db, display:
            cid = campaign.start(cfg, db, tick, pool=pool, created=started.append)
            return campaign.summary(db, cid)

    def job_naming_the_campaign() -> dict[str, Any]:
        from graspilc.errors import HandError, StoreError

        try:
            return job()
        except (HandError, StoreError) as exc:  # resumable: say which campaign to resume
            if resume_id is not None or not started:
                raise
            raise type(exc)(
                f"{exc}\ncampaign {started[0]} keeps every grasp stored so far; "
                f"`graspilc run --resume {started[0]} --store {path}` continues it"
            ) from None

    try:
        out = run_or_fail(job_naming_the_campaign)
    except KeyboardInterrupt:
        cid_text = str(started[0]) if started else "ID"
        err_console.print(
            f"interrupted: the hand was released; continue with "
            f"`graspilc run --resume {cid_text} --store {path}`"
            + ("" if started else f" (`graspilc runs list --store {path}` shows the id)"),
            highlight=False,
            soft_wrap=True,
        )
        raise typer.Exit(130) from None
    for name, obj in out["objects"].items():
        for finger, why in obj["refused"].items():
            err_console.print(
                f"[yellow]warning:[/] {finger} refused on the {name}: {escape(why)}",
                highlight=False,
                soft_wrap=True,
            )
        for finger, entry in obj["fingers"].items():
            fit = entry.get("fit_percent")
            if fit is not None and fit < campaign.WARN_FIT_PERCENT:
                err_console.print(
                    f"[yellow]warning:[/] {name}, {finger}: the identified model explains "
                    f"its grasp only {fit:.0f} % (< {campaign.WARN_FIT_PERCENT:.0f} %); the "
                    "design may be far from the finger: check the identification grasp "
                    f"(`graspilc report {out['campaign']}`)",
                    highlight=False,
                    soft_wrap=True,
                )
            for w in entry.get("warnings", []):
                err_console.print(
                    f"[yellow]warning:[/] {name}, {finger}: {escape(w)}",
                    highlight=False,
                    soft_wrap=True,
                )
    if as_json:
        print_json(out)
        return
    table = Table(
        "object",
        "iteration",
        "runs",
        "mean ||e|| (N)",
        "min",
        "max",
        "vs iteration 0",
        title=f"campaign {out['campaign']}: error norm per iteration",
    )
    for name, obj in out["objects"].items():
        its = obj["iterations"]
        base = its[0]["error_norm_mean"] if its else float("nan")
        for it in its:
            table.add_row(
                name,
                str(it["index"]),
                str(it["runs"]),
                f"{it['error_norm_mean']:.3f}",
                f"{it['error_norm_min']:.3f}",
                f"{it['error_norm_max']:.3f}",
                percent_change(it["error_norm_mean"], base),
            )
    console.print(table)
    for name, obj in out["objects"].items():
        for finger, entry in obj["fingers"].items():
            if entry.get("learning") is not None:
                console.print(f"{name}, {finger}:", end=" ", highlight=False)
                _print_learning(entry["learning"])
    console.print(
        f"stored in {path}; figures: graspilc report {out['campaign']}"
        + ("" if store is None else f" --store {store}"),
        highlight=False,
    )


def percent_change(value: float, base: float) -> str:
    """``value`` against ``base`` in whole percent: "-80 %", "+3 %", "0 %" (never "-0 %")."""
    if not (math.isfinite(value) and math.isfinite(base)) or base == 0:
        return "-"
    change = round(100.0 * (value / base - 1))
    return "0 %" if change == 0 else f"{change:+d} %"


@app.command()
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
    as_json: bool = typer.Option(False, "--json", help="Print JSON for scripts."),
) -> None:
    """Design Q, C and L from a plant and a target closed loop, and the learning filter.

    D (a cutoff or none) and the gain schedule are chosen from the model, a stated gain
    error and the noise: the candidate with the smallest predicted converged error among
    those that converge monotonically on every plant of the uncertainty set and end below
    the initial error (the table lists them all).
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
        d = build(P, T, Co)
        out = d.as_dict()
        from graspilc import tuning
        from graspilc.loop import force_reference

        if no_filter and cutoff_hz is not None:
            fail("give --cutoff-hz or --no-filter, not both")
        if constant_gain and decay_from is not None:
            fail("give --decay-from or --constant-gain, not both")
        ld = tuning.design_learning(
            d.P,
            d.C,
            d.L,
            force_reference(reference_n, samples, dt, rise_s),
            noise_std_n=noise_n,
            uncertainty=tuning.stated_uncertainty(gain_error),
            iterations=iterations,
            gain=gain,
            cutoff_hz=None if no_filter else ("auto" if cutoff_hz is None else cutoff_hz),
            decay_from=None if constant_gain else ("auto" if decay_from is None else decay_from),
            converged_from=min(3, iterations),
        )
        out["learning"] = ld.as_dict()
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
    if learning["candidates"]:
        table = Table(
            "D",
            "γ",
            "margin",
            "predicted converged (N)",
            "bias (N)",
            "noise × σ√N",
            "acceptable",
            title="learning filter candidates (worst plant of the uncertainty set)",
        )
        for cand in learning["candidates"]:
            table.add_row(
                "none" if cand["cutoff_hz"] is None else f"{cand['cutoff_hz']:g} Hz",
                "constant" if cand["decay_from"] is None else f"decays from {cand['decay_from']}",
                f"{cand['margin']:.3f}",
                f"{cand['predicted_converged_n']:.3f}",
                f"{cand['predicted_bias_n']:.3f}",
                f"{cand['noise_amplification']:.2f}",
                "yes" if cand["acceptable"] else "[red]no[/]",
            )
        console.print(table)
    _print_learning(learning)


def _identify_in_simulation(object_name: str, finger: str, seed: int, as_json: bool) -> None:
    """The paper's identification grasp on the MuJoCo hand, compared with the paper."""
    from graspilc.calibrate import calibrate

    cal = run_or_fail(lambda: calibrate(object_name, finger, seed))
    out: dict[str, Any] = {
        "dt": cal.model.dt,
        "num": cal.model.num.tolist(),
        "den": cal.model.den.tolist(),
        "theta": cal.model.theta.tolist(),
        "dc_gain_n_per_deg": cal.dc_gain_n_per_deg,
        "time_constant_s": cal.time_constant_s,
        "fit_percent": {"simulation": cal.fit_percent, "one_step": None},
        "fit_data": "a fresh grasp (seed + 1), not the identification grasp",
        "paper": {
            "dc_gain_n_per_deg": cal.paper_dc_gain_n_per_deg,
            "time_constant_s": cal.paper_time_constant_s,
        },
    }
    _identify_warnings(out)
    if as_json:
        print_json(out)
        return
    from graspilc.paper import tf_text

    ratio_g = cal.dc_gain_n_per_deg / cal.paper_dc_gain_n_per_deg
    ratio_t = cal.time_constant_s / cal.paper_time_constant_s
    console.print(
        f"P(z) = {tf_text(cal.model.num, cal.model.den)}, dt = {cal.model.dt} s "
        f"({finger} on the {object_name}, MuJoCo)",
        highlight=False,
    )
    console.print(
        f"DC gain {cal.dc_gain_n_per_deg:.3f} N/deg (paper "
        f"{cal.paper_dc_gain_n_per_deg:.3f}, ratio {ratio_g:.2f}); time constant "
        f"{cal.time_constant_s:.3f} s (paper {cal.paper_time_constant_s:.3f}, ratio "
        f"{ratio_t:.2f}); simulation fit on a fresh grasp {cal.fit_percent:.1f} %",
        highlight=False,
    )


def given(ctx: typer.Context, *names: str) -> list[str]:
    """The options among ``names`` that were typed on the command line, as ``--name``."""
    typed = [n for n in names if getattr(ctx.get_parameter_source(n), "name", "") == "COMMANDLINE"]
    options = {p.name: p.opts[0] for p in ctx.command.params}
    return [options.get(n, n) for n in typed]


@app.command()
def identify(
    ctx: typer.Context,
    file: str | None = typer.Argument(None, help="CSV log: time or sample, servo, force."),
    na: int = typer.Option(2, help="Denominator order."),
    nb: int = typer.Option(2, help="Numerator order."),
    nk: int = typer.Option(1, help="Input delay (samples)."),
    method: str = typer.Option("rls", help="rls or batch."),
    forgetting: float = typer.Option(1.0, help="RLS forgetting factor in (0, 1]."),
    contact_threshold: float = typer.Option(0.2, help="Contact threshold (N)."),
    dt: float | None = typer.Option(None, help="Sample period (s) for logs with a sample index."),
    backend: str | None = typer.Option(
        None, help="mujoco: run the identification grasp in simulation instead of a log."
    ),
    object_name: str = typer.Option("spool", "--object", help="Object, with --backend."),
    finger: str = typer.Option("thumb", help="Finger, with --backend."),
    seed: int = typer.Option(0, help="Seed of the simulated grasp, with --backend."),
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
                "(which identifies ARX(2, 2, 1) by RLS, the campaign's model); leave them out"
            )
        _identify_in_simulation(object_name, finger, seed, as_json)
        return
    simulation_only = given(ctx, "object_name", "finger", "seed")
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
        }

    out = run_or_fail(job)
    _identify_warnings(out)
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


def _identify_warnings(out: dict[str, Any]) -> None:
    """Warn on stderr about an assumed period and a model that explains its data poorly."""
    from graspilc.campaign import WARN_FIT_PERCENT

    if out.get("dt_assumed"):
        err_console.print(
            f"[yellow]warning:[/] the log has a sample index and no time column: dt = "
            f"{out['dt']} s assumed (the hand's period); give --dt if it was sampled otherwise",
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


# --- graspilc runs: list | show | export (graspilc.store) ---

STORE_HELP = "Experiment store file (default: graspilc.sqlite in the current folder)."
ID_HELP = "Campaign id, as shown by `graspilc runs list`."


def _open_store(path: str | None) -> Any:
    """Open an existing store for reading, or exit 2 with the reason."""
    from graspilc.store import DEFAULT_STORE_PATH, Store

    return run_or_fail(lambda: Store(path or DEFAULT_STORE_PATH, readonly=True))


@runs_app.command("list")
def runs_list(
    store: str | None = typer.Option(None, "--store", help=STORE_HELP),
    as_json: bool = typer.Option(False, "--json", help="Print JSON for scripts."),
) -> None:
    """List stored campaigns, newest first."""
    from rich.table import Table

    with _open_store(store) as db:
        campaigns, holders = run_or_fail(
            lambda: (cs := db.campaigns(), {c.id: db.holder(c.id) for c in cs})
        )
    rows = [
        {
            "id": c.id,
            "status": c.status,
            "process": holders[c.id],
            "created": c.created,
            "objects": list(c.objects),
            "iterations_done": c.iterations_done,
            "grasps_done": c.grasps_done,
            "grasps_planned": c.grasps_planned,
        }
        for c in campaigns
    ]
    if as_json:
        print_json(rows)
        return
    table = Table("id", "status", "created (UTC)", "objects", "grasps stored")
    for row in rows:
        table.add_row(
            str(row["id"]),
            campaign_state(row["status"], row["process"]),
            row["created"],
            ", ".join(row["objects"]),
            f"{row['grasps_done']}/{row['grasps_planned']}",
        )
    console.print(table)


def campaign_state(status: str, process: str | None) -> str:
    """A campaign's status as a user reads it: a ``running`` one is live or was killed."""
    if status != "running":
        return status
    if process is None:
        return "killed while running (resume it: graspilc run --resume ID)"
    return f"running ({process})"


@runs_app.command("show")
def runs_show(
    campaign_id: int = typer.Argument(..., metavar="ID", help=ID_HELP),
    store: str | None = typer.Option(None, "--store", help=STORE_HELP),
    as_json: bool = typer.Option(False, "--json", help="Print JSON for scripts."),
) -> None:
    """Show a campaign: configuration, error norm per iteration, runs' stop reasons."""
    from dataclasses import asdict

    from rich.table import Table

    with _open_store(store) as db:
        campaign, stats, runs, process = run_or_fail(
            lambda: (
                db.campaign(campaign_id),
                db.iteration_stats(campaign_id),
                db.runs(campaign_id),
                db.holder(campaign_id),
            )
        )
    data = {
        "id": campaign.id,
        "status": campaign.status,
        "process": process,
        "created": campaign.created,
        "seed": campaign.seed,
        "version": campaign.version,
        "config": campaign.config,
        "error_norm": [asdict(s) for s in stats],
        "runs": [asdict(r) for r in runs],
    }
    if as_json:
        print_json(data)
        return
    console.print(
        f"campaign {campaign.id}: {campaign_state(campaign.status, process)}, created "
        f"{campaign.created} UTC, "
        f"seed {campaign.seed}, graspilc {campaign.version}"
    )
    console.print_json(json.dumps(campaign.config))
    norms = Table(
        "object",
        "finger",
        "iteration",
        "runs ok",
        "failed",
        "mean (N)",
        "min (N)",
        "max (N)",
        title="error norm ||e||_2 over runs",
    )
    for s in stats:
        norms.add_row(
            s.object,
            s.finger,
            str(s.iteration),
            str(s.runs),
            str(s.failed),
            f"{s.mean:.4g}",
            f"{s.min:.4g}",
            f"{s.max:.4g}",
        )
    console.print(norms)
    stops = Table("object", "finger", "run", "iterations", "stop reason", title="runs")
    for r in runs:
        stops.add_row(r.object, r.finger, str(r.run), str(r.iterations), r.stop_reason or "-")
    console.print(stops)


@runs_app.command("delete")
def runs_delete(
    campaign_id: int = typer.Argument(..., metavar="ID", help=ID_HELP),
    store: str | None = typer.Option(None, "--store", help=STORE_HELP),
    yes: bool = typer.Option(False, "--yes", "-y", help="Delete without asking."),
) -> None:
    """Delete a campaign and everything stored with it (models, designs, grasps)."""
    from graspilc.store import DEFAULT_STORE_PATH, Store

    path = store or DEFAULT_STORE_PATH
    with run_or_fail(lambda: Store(path, create=False)) as db:
        info = run_or_fail(lambda: db.campaign(campaign_id))
        what = (
            f"campaign {campaign_id} ({info.status}, created {info.created} UTC, "
            f"{info.grasps_done} grasps of {', '.join(info.objects) or 'no object'})"
        )
        if not yes and not typer.confirm(f"delete {what} from {path}?"):
            fail(f"not deleted: {what} is kept; give --yes to delete without asking")
        run_or_fail(lambda: db.delete_campaign(campaign_id))
    console.print(f"deleted {what} from {path}", highlight=False, soft_wrap=True)


@runs_app.command("export")
def runs_export(
    campaign_id: int = typer.Argument(..., metavar="ID", help=ID_HELP),
    format: str = typer.Option(
        "csv", "--format", help="csv, parquet (needs pyarrow) or mat (MATLAB, everything)."
    ),
    what: str = typer.Option(
        "iterations", "--what", help="iterations (one row per sample), models or designs."
    ),
    out: str | None = typer.Option(
        None,
        "--out",
        help="Output file (default: campaign-ID[-WHAT].FORMAT in the current folder).",
    ),
    store: str | None = typer.Option(None, "--store", help=STORE_HELP),
) -> None:
    """Export a campaign: samples in long form, models, designs, or all as a .mat file."""
    from graspilc.export import export

    suffix = "" if what == "iterations" or format == "mat" else f"-{what}"
    default = f"campaign-{campaign_id}{suffix}.{format}"
    with _open_store(store) as db:
        path = run_or_fail(lambda: export(db, campaign_id, out or default, format, what))
    console.print(f"wrote {path}", highlight=False)


@app.command()
def view(
    out: str = typer.Option("grasp_frames", help="Folder for the PNG frames."),
    object_name: str = typer.Option("spool", "--object", help="spool, ball or dowel."),
    frames: int = typer.Option(12, help="Number of frames."),
    film: str | None = typer.Option(
        None, "--film", help="Film a controlled grasp instead: FILE.gif (or .mp4 with ffmpeg)."
    ),
    campaign_id: int | None = typer.Option(
        None, "--campaign", help="--film: replay this stored MuJoCo campaign's grasp."
    ),
    store: str | None = typer.Option(None, "--store", help="--film: store of --campaign."),
    run: int = typer.Option(0, "--run", help="--film: learning run of the grasp."),
    iteration: int | None = typer.Option(
        None, "--iteration", help="--film: iteration of the grasp (default: the last)."
    ),
    finger: str | None = typer.Option(None, "--finger", help="--film: finger to look at."),
    camera: str = typer.Option("finger", "--camera", help="--film: finger (close-up) or hand."),
    width: int = typer.Option(480, "--width", help="--film: image width (pixels)."),
    height: int = typer.Option(360, "--height", help="--film: image height (pixels)."),
    every: int = typer.Option(2, "--every", help="--film: film every N-th control period."),
) -> None:
    """Render a five-finger grasp of the MuJoCo hand to PNG frames (offscreen).

    With --film: replay a stored grasp (of --campaign, or of a short campaign run for it
    into a temporary store) and write an animated GIF of the controlled finger on the
    object with the stored force and reference drawn beside it.
    """
    import os
    from pathlib import Path

    os.environ.setdefault("MUJOCO_GL", "egl")
    if film is not None:
        _film(
            film,
            campaign_id,
            store,
            object_name,
            run,
            iteration,
            finger,
            camera,
            (width, height),
            every,
        )
        return
    if not 1 <= frames <= 1000:
        fail(f"--frames: expected 1 to 1000 frames, found {frames}")
    if Path(out).exists() and not Path(out).is_dir():
        fail(f"--out: expected a folder for the frames, found the file {out}; give a folder")

    def job() -> list[Any]:
        from graspilc.hands.mujoco import render_grasp

        return render_grasp(out, object_name, n_frames=frames)

    files = run_or_fail(job)
    console.print(f"wrote {len(files)} frames to {out}/ (last: {files[-1].name})")


def _film(
    path: str,
    campaign_id: int | None,
    store: str | None,
    object_name: str,
    run: int,
    iteration: int | None,
    finger: str | None,
    camera: str,
    size: tuple[int, int],
    every: int,
) -> None:
    """`graspilc view --film`: film a stored grasp (running a short campaign if none given)."""
    import tempfile

    from graspilc.view import film_grasp

    def job() -> Any:
        if campaign_id is not None:
            with _open_store(store) as db:
                return film_grasp(
                    db, campaign_id, path, object_name, run, iteration, finger, camera, *size, every
                )
        from graspilc import campaign
        from graspilc.config import make_config
        from graspilc.store import Store

        cfg = make_config(
            {
                "backend": "mujoco",
                "objects": [object_name],
                "runs": 1,
                "iterations": 2 if iteration is None else iteration,
                "fingers": [finger or "thumb"],
            }
        )
        err_console.print(
            f"running a short campaign ({object_name}, 1 run, iterations "
            f"0..{cfg.iterations}) to film its last grasp ..."
        )
        with tempfile.TemporaryDirectory() as tmp, Store(Path(tmp) / "view.sqlite") as db:
            cid = campaign.start(cfg, db)
            return film_grasp(db, cid, path, object_name, 0, None, finger, camera, *size, every)

    result = run_or_fail(job)
    console.print(
        f"wrote {result.path} ({result.frames} frames) and {result.sidecar}; replayed force "
        f"within {result.replay_max_deviation_n:.3g} N of the stored grasp",
        highlight=False,
        soft_wrap=True,
    )


# --- graspilc report (graspilc.report) ---


@app.command()
def report(
    campaign_id: int = typer.Argument(..., metavar="ID", help=ID_HELP),
    store: str | None = typer.Option(None, "--store", help=STORE_HELP),
    out: str | None = typer.Option(
        None, "--out", help="Output folder (default: report-ID in the current folder)."
    ),
    study: bool = typer.Option(
        False, "--study", help="ID is a study (`graspilc study`): its figures, in study-ID."
    ),
) -> None:
    """Write a campaign's figures (PNG, SVG) and a self-contained HTML page into a folder."""
    from graspilc.report import write_report

    if study:
        from graspilc.studyreport import write_study_report

        with _open_store(store) as db:
            page = run_or_fail(
                lambda: write_study_report(db, campaign_id, out or f"study-{campaign_id}")
            )
        console.print(f"wrote {page}", highlight=False, soft_wrap=True)
        return
    with _open_store(store) as db:
        page = run_or_fail(lambda: write_report(db, campaign_id, out or f"report-{campaign_id}"))
    console.print(f"wrote {page}", highlight=False, soft_wrap=True)


@app.command("compare")
def compare_campaigns(
    campaigns: list[str] = typer.Argument(
        ..., metavar="ID|PATH:ID ...", help="Campaigns: ID (in --store) or PATH:ID."
    ),
    store: list[str] | None = typer.Option(
        None,
        "--store",
        help="Store of the plain IDs: one for all, or one per ID in order (repeat --store).",
    ),
    out: str | None = typer.Option(
        None, "--out", help="Output folder (default: compare-ID-ID... in the current folder)."
    ),
    as_json: bool = typer.Option(False, "--json", help="Print the numbers as JSON, no figures."),
) -> None:
    """Compare campaigns on shared axes: error norm per iteration, converged error, settings."""
    from functools import partial

    from graspilc.compare import compare, parse_ref, write_comparison

    stores = store or []
    plain = [c for c in campaigns if ":" not in c]
    if len(stores) > 1 and len(stores) != len(plain):
        fail(
            f"--store: expected one store for every plain ID or one per ID, found "
            f"{len(stores)} stores for {len(plain)} IDs; or name each campaign as PATH:ID"
        )
    given = iter(stores)

    def store_of(text: str) -> str | None:
        if ":" in text:
            return None  # PATH:ID names its own store
        return next(given) if len(stores) > 1 else (stores[0] if stores else None)

    refs = [run_or_fail(partial(parse_ref, c, store_of(c))) for c in campaigns]
    result = run_or_fail(lambda: compare(refs))
    if as_json:
        print_json(result.as_dict())
        return
    folder = out or "compare-" + "-".join(str(r.id) for r in refs)
    page = run_or_fail(lambda: write_comparison(result, folder))
    console.print(f"wrote {page}", highlight=False, soft_wrap=True)


@app.command()
def ports(as_json: bool = typer.Option(False, "--json", help="Print JSON.")) -> None:
    """List the serial ports of this machine (the hand's board is usually /dev/ttyACM0)."""
    from graspilc.hands.serial import list_ports

    found = list_ports()
    if as_json:
        print_json(found)
    elif not found:
        console.print("no serial ports found; is the board plugged in?")
    for info in [] if as_json else found:
        console.print(f"{info['device']}  {escape(info['description'])}", highlight=False)


@hand_app.command("check")
def hand_check(
    port: str = typer.Option(..., "--port", help="Serial port or pyserial URL of the board."),
) -> None:
    """Handshake with the board and read the five fingertip forces once."""
    from graspilc.hands.base import FINGERS
    from graspilc.hands.calibration import default_calibration
    from graspilc.hands.serial import check_hand

    calibration = run_or_fail(default_calibration)
    result = run_or_fail(lambda: check_hand(port, calibration=calibration))
    console.print(
        f"{result['port']}: protocol {result['protocol']}, firmware {result['firmware']}",
        highlight=False,
    )
    console.print(" ".join(FINGERS) + " (N)", highlight=False)
    console.print(" ".join(f"{f:.3f}" for f in result["force_n"]), highlight=False)
    if result["faults"]:
        console.print(f"faults: {', '.join(result['faults'])}", highlight=False)


@hand_app.command("calibrate")
def hand_calibrate(
    port: str = typer.Option(..., "--port", help="Serial port or pyserial URL of the board."),
    weights: str = typer.Option(
        "0,0.98,1.96,4.9,9.81,14.7",
        "--weights",
        help="Forces of the known weights (N; 100 g = 0.98 N), 0 for an unloaded pad.",
    ),
    fingers: str = typer.Option(
        "thumb,index,middle,ring,little", "--fingers", help="Comma-separated fingers."
    ),
    samples: int = typer.Option(20, "--samples", min=1, help="Readings averaged per weight."),
    out: str | None = typer.Option(
        None, "--out", help="Calibration file (default: graspilc-calibration.json here)."
    ),
    as_json: bool = typer.Option(False, "--json", help="Print the calibration as JSON."),
) -> None:
    """Known weights on each fingertip: record raw counts, fit a force curve per finger.

    The curve is F = a G^b in the FSR's conductance G (the datasheet's log-log line;
    b = 1 is conductance proportional to force). The file it writes is used by the serial
    backend (`graspilc run --backend serial`, `graspilc hand check`) from then on.
    """
    from rich.table import Table

    from graspilc.hands.calibration import DEFAULT_CALIBRATION_PATH, calibrate
    from graspilc.hands.serial import SerialHand

    forces = floats(weights, "--weights")
    names = [f.strip() for f in fingers.split(",") if f.strip()]

    def place(finger: str, force_n: float) -> None:
        what = "nothing" if force_n == 0 else f"{force_n:g} N ({force_n / 9.80665 * 1e3:.0f} g)"
        err_console.print(f"put {what} on the {finger}'s pad alone, then press Enter", end="")
        sys.stdin.readline()

    def job() -> Any:
        with SerialHand(port) as hand:
            cal = calibrate(hand, place, forces, names, samples, source=port)
        return cal, cal.save(out or DEFAULT_CALIBRATION_PATH)

    cal, path = run_or_fail(job)
    if as_json:
        print_json(cal.as_dict() | {"path": str(path)})
        return
    for name, curve in cal.curves.items():
        table = Table(
            "weight (N)",
            "counts (mean ± std)",
            "calibrated (N)",
            "residual (N)",
            "datasheet (N)",
            title=f"{name}: F = {curve.a_n:.4g} G^{curve.b:.4f} (G in µS)",
        )
        for pt in curve.points:
            table.add_row(
                f"{pt.force_n:g}",
                f"{pt.counts_mean:.1f} ± {pt.counts_std:.1f}",
                f"{pt.fitted_n:.3f}",
                f"{pt.residual_n:+.3f}",
                f"{pt.datasheet_n:.3f}",
            )
        console.print(table)
        console.print(
            f"RMS residual {curve.rms_residual_n:.3f} N (best line F = a G: "
            f"{curve.linear_rms_n:.3f} N)",
            highlight=False,
        )
    console.print(f"wrote {path}; the serial backend uses it from now on", highlight=False)


@app.command()
def emulate(
    firmware: bool = typer.Option(
        False,
        "--firmware",
        help="Run the real AVR firmware on simavr's ATmega328P (ELF given after it, or built "
        "with make -C firmware).",
    ),
    elf: str | None = typer.Argument(None, help="Firmware ELF for --firmware.", show_default=False),
    backend: str = typer.Option(
        "lti", "--backend", help="Backend behind the board: lti, mujoco, bench (weights)."
    ),
    object_name: str = typer.Option("spool", "--object", help="Object in the hand."),
    seed: int = typer.Option(0, "--seed", help="Seed of the backend."),
    fsr_exponent: float = typer.Option(
        1.0, "--fsr-exponent", help="FSR conductance ~ force^this (1: the datasheet's)."
    ),
    fsr_ohm: float = typer.Option(
        2000.0, "--fsr-ohm", help="FSR resistance at full scale (ohm; datasheet 2000)."
    ),
    weights: str = typer.Option(
        "0,0.98,1.96,4.9,9.81,14.7", "--weights", help="bench: the weights, as calibrate asks."
    ),
    fingers: str = typer.Option(
        "thumb,index,middle,ring,little", "--fingers", help="bench: fingers, as calibrate asks."
    ),
    speed: float = typer.Option(
        1.0, "--speed", help="--firmware: chip clock against real time (0: as fast as possible)."
    ),
    as_json: bool = typer.Option(
        False, "--json", help="First stdout line: one JSON object with the port."
    ),
) -> None:
    """Emulate the hand's board on a pseudo-terminal until Ctrl+C or SIGTERM.

    Without --firmware the board is graspilc's Python twin of the firmware, stepped in
    lockstep with the host's commands; with --firmware it is the AVR build itself on an
    emulated chip, its servo pulses driving the backend and the backend's forces its ADC.
    --backend bench is the calibration bench: an open hand whose pads carry the weights in
    the order `graspilc hand calibrate` asks for them; with --fsr-exponent/--fsr-ohm its
    sensors are off the datasheet's curve, as a real part is.
    """
    import signal
    import time

    if backend not in ("lti", "mujoco", "bench"):
        fail(f"--backend: expected lti, mujoco or bench, found {backend!r}")
    if elf is not None and not firmware:
        fail(f"expected --firmware before the ELF {elf!r}, found it alone; add --firmware")
    from graspilc.campaign import make_hand
    from graspilc.config import make_config
    from graspilc.hands.base import Hand
    from graspilc.hands.calibration import WeightBench
    from graspilc.hands.emulator import Emulator
    from graspilc.hands.fsr import FsrSpec
    from graspilc.hands.simavr import FirmwareEmulator

    spec = run_or_fail(
        lambda: FsrSpec(resistance_at_full_scale_ohm=fsr_ohm, conductance_exponent=fsr_exponent)
    )
    hand: Hand
    if backend == "bench":
        names = [f.strip() for f in fingers.split(",") if f.strip()]
        hand = WeightBench(floats(weights, "--weights"), names, seed=seed)
    else:
        config = run_or_fail(
            lambda: make_config({"backend": backend, "objects": [object_name], "seed": seed})
        )
        hand = run_or_fail(lambda: make_hand(config, object_name))

    def stop(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, stop)
    running: Callable[[], bool]
    close: Callable[[], None]
    if firmware:
        chip = run_or_fail(lambda: FirmwareEmulator(hand, elf, speed=speed, spec=spec, seed=seed))
        running, close = (lambda: chip.chip.running), chip.close
        info: dict[str, Any] = {"port": chip.port, "board": "firmware", "elf": str(chip.chip.elf)}
    else:
        twin = Emulator(hand, spec=spec).start()
        running, close = (lambda: not twin.join(0.0)), twin.stop
        info = {"port": twin.path, "board": "python"}
    info |= {"backend": backend, "object": object_name, "seed": seed}
    if as_json:
        sys.stdout.write(json.dumps(info) + "\n")
    else:
        console.print(f"emulating the hand ({info['board']} board, {backend}, {object_name}) on",
                      highlight=False)  # fmt: skip
        sys.stdout.write(info["port"] + "\n")
    sys.stdout.flush()
    try:
        while running():
            time.sleep(0.2)
    except KeyboardInterrupt:
        pass
    finally:
        run_or_fail(close)
    if not as_json:
        console.print("stopped")


# --- graspilc simulate (graspilc.studies.study on the model-based hand) ---


@app.command()
def simulate(
    plant_num: str = typer.Option("0.7902,0.6208", help="Plant numerator, descending powers of z."),
    plant_den: str = typer.Option("1,-0.9748,0.3442", help="Plant denominator, descending z."),
    dt: float = typer.Option(0.0568, help="Sample period (s)."),
    poles: str = typer.Option("-3,-3", help="Continuous target poles (rad/s), e.g. --poles=-3,-3."),
    delay: int = typer.Option(1, help="Extra samples of delay in the target."),
    law: str = typer.Option("paper", help="Learning law: paper, p-type, norm-optimal, none."),
    gain: float = typer.Option(1.0, help="Learning gain γ (the P-type gain for p-type)."),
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
    guard: bool = typer.Option(False, "--guard", help="Stop runs whose error keeps growing."),
    seed: int = typer.Option(0, help="Seed of gains and noise."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON for scripts."),
) -> None:
    """Learning study on the model-based hand: error norm per iteration vs the analysis."""
    from graspilc.studies import study

    laws = ("paper", "p-type", "norm-optimal", "none")
    if law not in laws:
        fail(f"--law: expected one of {', '.join(laws)}, found {law!r}")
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
            input_weight=input_weight,
            step_weight=step_weight,
            servo_resolution_deg=servo_resolution,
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
        _print_learning(out["learning"])
    for w in out["warnings"]:
        err_console.print(f"[bold yellow]warning:[/] {escape(w)}", highlight=False)


def _print_learning(learning: dict[str, Any]) -> None:
    """One line: the learning design's choice, its prediction and margin."""
    c = learning["choice"]
    how = "as given" if learning["forced"] else "designed from the model"
    console.print(
        f"learning: {c['describe']} ({how}; {learning['uncertainty']['source']}, noise "
        f"{learning['noise_std_n']:.3g} N): predicted converged error "
        f"{c['predicted_converged_n']:.3g} N (iterations {learning['converged_from']}-, "
        f"from {c['predicted_initial_n']:.3g} N), bias {c['predicted_bias_n']:.3g} N, noise "
        f"amplification {c['noise_amplification']:.3g} × σ√N, robustness margin {c['margin']:.3g}",
        highlight=False,
    )
    if learning.get("warning"):
        err_console.print(f"[bold yellow]warning:[/] {escape(learning['warning'])}")


# --- graspilc floor (graspilc.floor: replay a learned feedforward) ---


@app.command()
def floor(
    campaign_id: int = typer.Argument(..., help="Stored campaign whose learning to judge."),
    object_: list[str] | None = typer.Option(
        None, "--object", help="Object (repeat for several; default: every object)."
    ),
    grasps: int = typer.Option(10, help="Replays K of the learned feedforward (>= 2)."),
    run: int = typer.Option(0, help="Learning run whose last feedforward is replayed."),
    store: str | None = typer.Option(None, "--store", help="Experiment store (graspilc.sqlite)."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON for scripts."),
) -> None:
    """Measure the achievable floor: replay a learned feedforward K times on the hand.

    Reports per object and finger the grasp-to-grasp part F, the repeatable error |ē|,
    the unreachable start, the floor sqrt(start² + F²) and the campaign's converged
    error (mean of iterations 3-6) as a multiple of it.
    """
    from rich.progress import Progress
    from rich.table import Table

    from graspilc.floor import campaign_floor
    from graspilc.store import DEFAULT_STORE_PATH, Store

    def job() -> list[dict[str, Any]]:
        with Store(store or DEFAULT_STORE_PATH) as db:
            names = object_ or db.campaign(campaign_id).config["objects"]
            out = []
            with Progress(console=err_console, disable=as_json) as bar:
                for name in names:
                    task = bar.add_task(f"{name}: replays", total=grasps)

                    def tick(k: int, t: Any = task) -> None:
                        bar.update(t, completed=k)

                    out.append(campaign_floor(db, campaign_id, name, grasps, run, progress=tick))
            return out

    out = run_or_fail(job)
    if as_json:
        print_json({"campaign": campaign_id, "objects": out})
        return
    table = Table(
        "object",
        "finger",
        "replays",
        "F (N)",
        "|ē| (N)",
        "start (N)",
        "floor (N)",
        "converged (N)",
        "× floor",
        title=f"campaign {campaign_id}: achievable floor from {grasps} replays of run {run}",
    )
    for o in out:
        for f, v in o["fingers"].items():
            table.add_row(
                o["object"],
                f,
                f"{v['grasps']} ({v['failed']} failed)" if v["failed"] else str(v["grasps"]),
                f"{v['grasp_to_grasp_n']:.3f}",
                f"{v['mean_error_norm_n']:.3f}",
                f"{v['unreachable_n']:.3f}",
                f"{v['floor_n']:.3f}",
                f"{v['converged_error_n']:.3f}",
                f"{v['converged_over_floor']:.2f}",
            )
    console.print(table)


# --- graspilc study (graspilc.tolerance) ---


@app.command()
def study(
    spec: str = typer.Argument(
        ..., metavar="SPEC.toml", help="Study file (examples/tolerance.toml)."
    ),
    samples: int | None = typer.Option(
        None, "--samples", help="Draws of the [hand] ranges (default: the file's samples)."
    ),
    workers: int | None = typer.Option(None, "--workers", help=WORKERS_HELP),
    scheduler: str | None = typer.Option(None, "--scheduler", help=SCHEDULER_HELP),
    store: str | None = typer.Option(None, "--store", help="Experiment store (graspilc.sqlite)."),
    as_json: bool = typer.Option(False, "--json", help="Print every sample and the analysis."),
) -> None:
    """Tolerance study: the campaign on many builds of the hand; spread, and what moves it."""
    from graspilc.store import DEFAULT_STORE_PATH, Store
    from graspilc.tolerance import load_spec, prepare, run_study, study_result

    check_pool_options(workers, scheduler)
    progress, tick = grasp_progress(as_json)
    path = store or DEFAULT_STORE_PATH

    def job() -> dict[str, Any]:
        s = load_spec(spec)
        prepare(s, samples)  # every sample checked before the store is opened
        with pool_for("mujoco", workers, scheduler) as pool, Store(path) as db, progress:
            sid = run_study(s, db, samples, tick, pool)
            return study_result(db, sid)

    try:
        out = run_or_fail(job)
    except KeyboardInterrupt:
        err_console.print(
            "interrupted: every sample is a campaign; continue one with "
            f"`graspilc run --resume ID --store {path}` (`graspilc runs list` shows them)",
            highlight=False,
            soft_wrap=True,
        )
        raise typer.Exit(130) from None
    if as_json:
        print_json(out)
        return
    print_study(out, path)


def print_study(out: dict[str, Any], path: Any) -> None:
    """The samples, the spread of their outcomes and what moves them, as tables."""
    from rich.table import Table

    varied = out["varied"]
    objects = list(out["spread"])
    samples = Table(
        "sample",
        "campaign",
        "parameters",
        *(f"{o}: converged (N), reduction" for o in objects),
        title=f"study {out['study']} ({out['name']}): {len(out['samples'])} samples",
    )
    for s in out["samples"]:
        cells = []
        for o in objects:
            oc = s["outcomes"].get(o, {})
            conv, red = oc.get("converged_error_n"), oc.get("reduction")
            cells.append("-" if conv is None or red is None else f"{conv:.3f}, {100 * red:.0f} %")
        samples.add_row(
            str(s["sample"]),
            str(s["campaign"]) + ("" if s["status"] == "finished" else f" ({s['status']})"),
            "\n".join(f"{k} = {s['parameters'][k]:.4g}" for k in varied),
            *cells,
        )
    console.print(samples)
    spread = Table("object", "outcome", "samples", "min", "median", "max", "std", "moves it most")
    for o in objects:
        for what, unit in (("converged_error_n", 1.0), ("reduction", 100.0)):
            sp, sens = out["spread"][o][what], out["sensitivity"][o][what]
            most = sens["moves_most"]
            rho = sens["parameters"][most]["spearman"] if most else None
            p_value = sens["parameters"][most]["p_value"] if most else None
            spread.add_row(
                o,
                "converged error (N)" if unit == 1.0 else "reduction (%)",
                str(sp["samples"]),
                *(
                    "-" if sp[k] is None else f"{unit * sp[k]:.3g}"
                    for k in ("min", "median", "max", "std")
                ),
                "-" if most is None else f"{most} (Spearman ρ {rho:+.2f}, p {p_value:.2g})",
            )
    console.print(spread)
    for s in out["samples"]:
        if s["note"]:
            err_console.print(
                f"[yellow]sample {s['sample']} failed:[/] {escape(s['note'])}",
                highlight=False,
                soft_wrap=True,
            )
    console.print(
        f"stored in {path}; figures: graspilc report {out['study']} --study",
        highlight=False,
    )


def main() -> None:  # pragma: no cover - console entry point
    app()
