"""Commands that run grasp campaigns: ``run`` and ``floor``.

``run`` identifies, designs and learns over grasps for each object (or resumes a stored
campaign); ``floor`` replays a learned feedforward to measure the achievable floor.
"""

from __future__ import annotations

import math
from typing import Any

import typer
from rich.markup import escape

from graspilc.cli.design import EFFORT_HELP, INVERSE_HELP, print_learning
from graspilc.cli.options import floats, names
from graspilc.cli.output import console, err_console, fail, print_json, run_or_fail
from graspilc.cli.pool import (
    SCHEDULER_HELP,
    WORKERS_HELP,
    check_pool_options,
    grasp_progress,
    pool_for,
    start_pool_early,
)

__all__ = ["floor", "percent_change", "run"]

OBJECT_NAMES = "spool, ball, dowel"
FINGER_NAMES = "thumb, index, middle, ring, little"


def with_warm_start(cfg: Any, source: str, store_path: Any, carry: str | None = None) -> Any:
    """The configuration with the warm start's entries (read from a store read-only)."""
    from pathlib import Path

    from graspilc.config import make_config
    from graspilc.library import warm_start
    from graspilc.store import Store

    if source != "library" and not source.isdigit():
        fail(f"--warm-start takes a campaign ID or 'library', found {source!r}")
    if not Path(store_path).is_file():
        fail(f"--warm-start reads {store_path}, which is no store file: give --warm-store")
    with Store(store_path, readonly=True) as ro:
        ws = warm_start(ro, cfg, None if source == "library" else int(source))
    changes = {"warm_start": ws.model_dump()} | ({"warm_carry": carry} if carry else {})
    return make_config(cfg.model_dump() | changes, "--warm-start")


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
    inverse: str | None = typer.Option(None, help=INVERSE_HELP),
    effort_price: float | None = typer.Option(None, help=EFFORT_HELP + " (1.1)"),
    no_constraints: bool = typer.Option(
        False, "--no-constraints", help="Learn without projecting onto the hand's limits."
    ),
    no_reidentify: bool = typer.Option(
        False,
        "--no-reidentify",
        help="Keep the identified model: never refit it to the learning grasps nor "
        "redesign the learning filter between iterations.",
    ),
    plant_num: str | None = typer.Option(
        None, help="lti backend: your plant's numerator, descending powers of z."
    ),
    plant_den: str | None = typer.Option(
        None, help="lti backend: your plant's denominator, descending powers of z."
    ),
    dt: float | None = typer.Option(None, help="lti backend: your plant's sample period (s)."),
    plant_delay: int | None = typer.Option(
        None, help="lti backend: samples of input delay added to your plant (0)."
    ),
    port: str | None = typer.Option(
        None, help="Serial port of the real hand or emulator (--backend serial; or --resume)."
    ),
    config: str | None = typer.Option(None, help="TOML file whose fields mirror these options."),
    store: str | None = typer.Option(None, "--store", help="Experiment store (graspilc.sqlite)."),
    resume_id: int | None = typer.Option(None, "--resume", help="Continue a stored campaign."),
    warm_start: str | None = typer.Option(
        None,
        "--warm-start",
        help="Start every run from learned feedforward: a campaign ID, or 'library' (the "
        "best of every campaign in --warm-store); carried to this force and object.",
    ),
    warm_store: str | None = typer.Option(
        None, "--warm-store", help="Store --warm-start reads (default: --store)."
    ),
    warm_carry: str | None = typer.Option(
        None,
        "--warm-carry",
        help="How a warm start reaches another force: scaled (default) or through-model.",
    ),
    workers: int | None = typer.Option(None, "--workers", help=WORKERS_HELP),
    scheduler: str | None = typer.Option(None, "--scheduler", help=SCHEDULER_HELP),
    as_json: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
    live: bool = typer.Option(
        False, "--live", help="Show each grasp's force against its reference as it happens."
    ),
) -> None:
    """Run a learning campaign: identify, design, and learn over grasps, for each object."""
    check_pool_options(workers, scheduler)  # first: a wrong address fails in seconds
    if resume_id is None and not live:  # a resume's backend is in its store
        start_pool_early(backend, workers, scheduler)
    from rich.table import Table

    from graspilc import campaign
    from graspilc.config import load_config, make_config
    from graspilc.planning import WARN_FIT_PERCENT
    from graspilc.store import DEFAULT_STORE_PATH, Store

    given = {
        "backend": backend,
        "objects": names(object_, "--object"),
        "fingers": names(fingers, "--fingers"),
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
        "inverse": inverse,
        "effort_price": effort_price,
        "plant_num": None if plant_num is None else floats(plant_num, "--plant-num"),
        "plant_den": None if plant_den is None else floats(plant_den, "--plant-den"),
        "plant_dt": dt,
        "plant_delay": plant_delay,
        "warm_carry": warm_carry,
    }
    overrides: dict[str, Any] = {k: v for k, v in given.items() if v is not None}
    if no_constraints:
        overrides["constrained"] = False
    if no_reidentify:
        overrides["reidentify"] = False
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
    serial_port: list[str] = []  # a serial campaign resumes on a port: the hint names it

    def resume_line(cid: int | str) -> str:
        port_option = f" --port {serial_port[0]}" if serial_port else ""
        return f"`graspilc run --resume {cid} --store {path}{port_option}`"

    def job() -> dict[str, Any]:
        if resume_id is not None:
            if set(overrides) - {"iterations", "port"} or config or warm_start or warm_store:
                fail(
                    "--resume continues a campaign with its stored configuration; "
                    "give no other campaign option (only --iterations, to learn on, "
                    "and --port, for a serial campaign on another port)"
                )
            with Store(path, readonly=True) as ro:  # a refusal leaves the file as it was
                cfg, _ = campaign.resumed_config(ro, resume_id, overrides.get("iterations"),
                                                 overrides.get("port"))  # fmt: skip
                who = ro.holder(resume_id)
            if cfg.backend == "serial":
                serial_port.append(str(cfg.port))
            if who is not None:
                fail(
                    f"campaign {resume_id} is running in another process ({who}); wait for "
                    "it to finish, or stop it (Ctrl+C there) and resume it here"
                )
            with (
                Store(path, create=False) as db,
                pool_for(cfg.backend, workers, scheduler) as pool,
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
        carry = overrides.pop("warm_carry", None)  # it needs the warm start, added below
        cfg = load_config(config, overrides) if config else make_config(overrides)
        if learning_gain is not None:  # --gain is the gain of whichever law is chosen
            key = "ptype_gain" if cfg.law == "p-type" else "gain"
            cfg = make_config(cfg.model_dump() | {key: learning_gain}, "--gain")
        if warm_start is None and (warm_store is not None or carry is not None):
            fail("--warm-store and --warm-carry go with --warm-start: give --warm-start too")
        if warm_start is not None:
            cfg = with_warm_start(cfg, warm_start, warm_store or path, carry)
        campaign.check(cfg)  # before the store is opened: a refusal writes nothing
        if cfg.backend == "serial":
            serial_port.append(str(cfg.port))
        with pool_for(cfg.backend, workers, scheduler) as pool, Store(path) as db, display:
            cid = campaign.start(cfg, db, tick, pool=pool, created=started.append)
            return campaign.summary(db, cid)

    def job_naming_the_campaign() -> dict[str, Any]:
        from graspilc.errors import HandError, PoolError, StoreError

        try:
            return job()
        except (HandError, PoolError, StoreError) as exc:  # resumable: say which to resume
            if not started:
                raise
            raise type(exc)(
                f"{exc}\ncampaign {started[0]} keeps every grasp stored so far; "
                f"{resume_line(started[0])} continues it"
            ) from None

    try:
        out = run_or_fail(job_naming_the_campaign)
    except KeyboardInterrupt:
        cid_text = str(started[0]) if started else "ID"
        err_console.print(
            f"interrupted: the hand was released; continue with {resume_line(cid_text)}"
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
            if fit is not None and fit < WARN_FIT_PERCENT:
                err_console.print(
                    f"[yellow]warning:[/] {name}, {finger}: the identified model explains "
                    f"its grasp only {fit:.0f} % (< {WARN_FIT_PERCENT:.0f} %); the "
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
            warm = entry.get("warm_start")
            if warm and warm["used"]:
                lo, hi = warm["force_n"]
                predicted = warm["predicted_first_error_n"]
                err_console.print(
                    f"{name}, {finger}: warm start from {escape(warm['object'])} at {lo:g} N "
                    f"({escape(warm['source'])}), carried to {hi:g} N "
                    f"({escape(warm.get('carry', 'scaled'))}); the model predicted "
                    f"a first grasp of {predicted['warm']:.3g} N against {predicted['cold']:.3g} "
                    "N from zero",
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
            if entry.get("converged_n") is not None:
                lo, hi = entry["converged_iterations"]
                console.print(
                    f"{name}, {finger}: converged error {entry['converged_n']:.3f} N "
                    f"(mean of iterations {lo}-{hi})",
                    highlight=False,
                )
            model_path = entry.get("model_path")
            if model_path and model_path["ratios"]:
                console.print(
                    f"{name}, {finger}: {describe_model_path(model_path)}", highlight=False
                )
            if entry.get("learning") is not None:
                console.print(f"{name}, {finger}:", end=" ", highlight=False)
                print_learning(entry["learning"])
    console.print(
        f"stored in {path}; figures: graspilc report {out['campaign']}"
        + ("" if store is None else f" --store {store}"),
        highlight=False,
    )


def describe_model_path(path: dict[str, Any]) -> str:
    """One line on the model the runs learned from their grasps (campaign.model_path)."""
    j, lo, mid, hi = path["ratios"][-1]
    first: dict[int, int] = {}
    for run, after in path["redesigned"]:
        first.setdefault(run, after)
    when = sorted(first.values())
    text = (
        f"the learning grasps' model has {mid:.2f} x the identified gain at T's bandwidth "
        f"after iteration {j} (runs {lo:.2f}-{hi:.2f})"
    )
    if not first:
        return text + "; within the design's uncertainty, the learning filter kept"
    return text + (
        f"; the learning filter was redesigned for it in {len(first)} of {path['runs']} "
        f"runs, first after iteration {when[0]}" + ("" if when[0] == when[-1] else f"-{when[-1]}")
    )


def percent_change(value: float, base: float) -> str:
    """``value`` against ``base`` in whole percent: "-80 %", "+3 %", "0 %" (never "-0 %")."""
    if not (math.isfinite(value) and math.isfinite(base)) or base == 0:
        return "-"
    change = round(100.0 * (value / base - 1))
    return "0 %" if change == 0 else f"{change:+d} %"


def floor(
    campaign_id: int = typer.Argument(..., help="Stored campaign whose learning to judge."),
    object_: list[str] | None = typer.Option(
        None, "--object", help="Object (repeat for several; default: every object)."
    ),
    grasps: int = typer.Option(40, help="Replays K of the learned feedforward (>= 2)."),
    run: int = typer.Option(0, help="Learning run whose last feedforward is replayed."),
    store: str | None = typer.Option(None, "--store", help="Experiment store (graspilc.sqlite)."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON for scripts."),
) -> None:
    """Measure the achievable floor: replay a learned feedforward K times on the hand.

    Reports per object and finger the grasp-to-grasp part F, the repeatable error |ē|,
    the unreachable start, the floor sqrt(start² + F²) and the campaign's converged
    error (mean of the last four iterations, 3-6 by default) as a multiple of it.
    """
    from rich.progress import Progress
    from rich.table import Table

    from graspilc.floor import campaign_floor
    from graspilc.store import DEFAULT_STORE_PATH, Store

    def job() -> list[dict[str, Any]]:
        with Store(store or DEFAULT_STORE_PATH, readonly=True) as db:  # a floor only reads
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
        "converged (N), iterations",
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
                f"{v['converged_error_n']:.3f}"
                + (f", {w[0]}-{w[1]}" if (w := v["converged_iterations"]) else ""),
                f"{v['converged_over_floor']:.2f}",
            )
    console.print(table)
