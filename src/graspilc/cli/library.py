"""``graspilc library``: the best learned feedforward a store holds, per object, finger, force."""

from __future__ import annotations

import json
from typing import Any

import typer

from graspilc.cli.options import STORE_HELP, open_store
from graspilc.cli.output import console, fail, print_json, run_or_fail, safe

__all__ = ["library_export", "library_list", "library_show"]

ENTRY_HELP = "Entry number, as `graspilc library list` shows it."


def _entries(store: str | None) -> list[Any]:
    """The library of a store opened read-only (exit 2 with the reason otherwise)."""
    from graspilc.library import entries

    with open_store(store) as db:
        return list(run_or_fail(lambda: entries(db)))


def _row(i: int, e: Any) -> dict[str, Any]:
    from graspilc.library import held_force

    return {
        "entry": i,
        "backend": e.backend,
        "object": e.object,
        "finger": e.finger,
        "force_n": held_force(e),
        "samples": len(e.feedforward),
        "error_norm_n": e.error_norm,
        "source": e.source,
    }


def library_list(
    store: str | None = typer.Option(None, "--store", help=STORE_HELP),
    as_json: bool = typer.Option(False, "--json", help="Print JSON for scripts."),
) -> None:
    """List the library: for each backend, object, finger and force, the stored grasp with
    the smallest error norm (its feedforward is what --warm-start begins from)."""
    from rich.table import Table

    rows = [_row(i, e) for i, e in enumerate(_entries(store))]
    if as_json:
        print_json(rows)
        return
    if not rows:
        console.print("the library is empty: no stored grasp learned a feedforward yet")
        return
    table = Table("entry", "backend", "object", "finger", "force (N)", "||e|| (N)", "from")
    for r in rows:
        table.add_row(
            str(r["entry"]),
            r["backend"],
            safe(r["object"]),
            r["finger"],
            f"{r['force_n']:.2f}",
            f"{r['error_norm_n']:.3f}",
            safe(r["source"]),
        )
    console.print(table)


def library_show(
    entry: int = typer.Argument(..., metavar="ENTRY", help=ENTRY_HELP),
    store: str | None = typer.Option(None, "--store", help=STORE_HELP),
) -> None:
    """Show one entry whole, as JSON: its feedforward, reference, model and provenance."""
    found = _entries(store)
    if not 0 <= entry < len(found):
        fail(
            f"expected an entry of 0..{len(found) - 1} (`graspilc library list`), found {entry}"
            if found
            else f"the library is empty, found entry {entry}: run a campaign first"
        )
    print_json(found[entry].model_dump())


def library_export(
    out: str = typer.Argument(..., metavar="FILE", help="JSON file to write (not replaced)."),
    store: str | None = typer.Option(None, "--store", help=STORE_HELP),
) -> None:
    """Write every entry to a JSON file (a list of what `library show` prints)."""
    from pathlib import Path

    from graspilc.atomicfile import written_atomically

    found = _entries(store)
    text = json.dumps([e.model_dump() for e in found], indent=1)

    def write() -> Path:
        with written_atomically(Path(out), "library export", keep=True) as staged:
            staged.write_text(text + "\n")
        return Path(out)

    path = run_or_fail(write)
    console.print(f"wrote {len(found)} entries to {safe(str(path))}", highlight=False)
