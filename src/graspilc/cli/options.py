"""How commands read their options: lists, ranges, typed options and the store.

The help texts of the options several commands share (``--store``, a campaign ID) live
here too, so that every command names them the same way.
"""

from __future__ import annotations

import math
from typing import Any

import typer

from graspilc.cli.output import fail, run_or_fail

__all__ = ["ID_HELP", "STORE_HELP", "check_range", "floats", "given", "names", "open_store"]

STORE_HELP = "Experiment store file (default: graspilc.sqlite in the current folder)."
ID_HELP = "Campaign id, as shown by `graspilc runs list`."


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


def names(values: list[str] | None) -> list[str] | None:
    """Names given repeated or comma-separated (``--object spool,ball``), in order."""
    if not values:
        return None
    return [v.strip() for text in values for v in text.split(",") if v.strip()] or None


def given(ctx: typer.Context, *names: str) -> list[str]:
    """The options among ``names`` that were typed on the command line, as ``--name``."""
    typed = [n for n in names if getattr(ctx.get_parameter_source(n), "name", "") == "COMMANDLINE"]
    options = {p.name: p.opts[0] for p in ctx.command.params}
    return [options.get(n, n) for n in typed]


def open_store(path: str | None) -> Any:
    """Open an existing store for reading, or exit 2 with the reason."""
    from graspilc.store import DEFAULT_STORE_PATH, Store

    return run_or_fail(lambda: Store(path or DEFAULT_STORE_PATH, readonly=True))
