"""``graspilc study``: a tolerance study, the campaign on many builds of the hand."""

from __future__ import annotations

from typing import Any

import typer
from rich.markup import escape

from graspilc.cli.output import console, err_console, print_json, run_or_fail
from graspilc.cli.pool import (
    SCHEDULER_HELP,
    WORKERS_HELP,
    check_pool_options,
    grasp_progress,
    pool_for,
    start_pool_early,
)

__all__ = ["print_study", "study"]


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
    check_pool_options(workers, scheduler)  # first: a wrong address fails in seconds
    start_pool_early("mujoco", workers, scheduler)
    from graspilc.store import DEFAULT_STORE_PATH, Store
    from graspilc.tolerance import load_spec, prepare, run_study, study_result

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
            f"`graspilc run --resume ID --store {path}` (`graspilc runs list --store {path}` "
            "shows them)",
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
        f"stored in {path}; figures: graspilc report {out['study']} --study --store {path}",
        highlight=False,
    )
