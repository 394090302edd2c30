"""``graspilc runs``: list, show, delete and export the campaigns of a store."""

from __future__ import annotations

import json

import typer

from graspilc.cli.options import ID_HELP, STORE_HELP, open_store
from graspilc.cli.output import console, fail, print_json, run_or_fail, safe

__all__ = ["campaign_state", "runs_delete", "runs_export", "runs_list", "runs_show"]


def runs_list(
    store: str | None = typer.Option(None, "--store", help=STORE_HELP),
    as_json: bool = typer.Option(False, "--json", help="Print JSON for scripts."),
) -> None:
    """List stored campaigns, newest first."""
    from rich.table import Table

    with open_store(store) as db:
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
            safe(campaign_state(row["status"], row["process"])),
            safe(row["created"]),
            safe(", ".join(map(str, row["objects"]))),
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


def runs_show(
    campaign_id: int = typer.Argument(..., metavar="ID", help=ID_HELP),
    store: str | None = typer.Option(None, "--store", help=STORE_HELP),
    as_json: bool = typer.Option(False, "--json", help="Print JSON for scripts."),
) -> None:
    """Show a campaign: configuration, error norm per iteration, runs' stop reasons."""
    from dataclasses import asdict

    from rich.table import Table

    with open_store(store) as db:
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
        f"campaign {campaign.id}: {safe(campaign_state(campaign.status, process))}, created "
        f"{safe(campaign.created)} UTC, seed {campaign.seed}, graspilc {safe(campaign.version)}",
        highlight=False,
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
            safe(s.object),
            safe(s.finger),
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
        stops.add_row(
            safe(r.object),
            safe(r.finger),
            str(r.run),
            str(r.iterations),
            safe(r.stop_reason or "-"),
        )
    console.print(stops)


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
        if not yes and not _confirmed(f"delete {safe(what)} from {safe(path)}?"):
            fail(f"not deleted: {what} is kept; give --yes to delete without asking")
        run_or_fail(lambda: db.delete_campaign(campaign_id))
    console.print(f"deleted {safe(what)} from {safe(path)}", highlight=False, soft_wrap=True)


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
    with open_store(store) as db:
        path = run_or_fail(lambda: export(db, campaign_id, out or default, format, what))
    console.print(f"wrote {safe(path)}", highlight=False, soft_wrap=True)


def _confirmed(question: str) -> bool:
    """The user's yes or no; no answer (stdin at its end or closed) is a no."""
    try:
        return bool(typer.confirm(question))
    except typer.Abort as exc:
        if isinstance(exc.__context__, KeyboardInterrupt):
            raise KeyboardInterrupt from None
        return False
