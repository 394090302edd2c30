"""How every command speaks: its consoles, its errors, its JSON.

A graspilc error becomes exit status 2 with its message on stderr, never a traceback;
JSON for scripts is strict (no NaN or Infinity).
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Callable
from typing import Any

import typer
from rich.console import Console
from rich.markup import escape

from graspilc.errors import GraspilcError

__all__ = ["console", "err_console", "fail", "print_json", "run_or_fail", "safe", "usable_streams"]

console = Console()

err_console = Console(stderr=True)


def safe(value: Any) -> str:
    """A stored or typed string as rich prints it literally: no markup, no escape sequence.

    Control characters (an ESC that would move the cursor or recolour the terminal,
    a carriage return that would hide text) are shown as Python escapes (``\\x1b``) and
    rich's ``[...]`` markup is escaped, so a store's strings print as they are.
    """
    text = "".join(
        c if c.isprintable() else c.encode("unicode_escape").decode("ascii") for c in str(value)
    )
    return escape(text)


def usable_streams() -> None:
    """Make stdout and stderr writable whatever the caller gave: closed, or not UTF-8.

    A closed stream (``graspilc ... >&-``) writes nowhere instead of raising; one whose
    encoding cannot write a character (``γ`` to ASCII) shows it escaped.
    """
    import os

    for name in ("stdout", "stderr"):
        stream = getattr(sys, name)
        if stream is None or getattr(stream, "closed", False):
            setattr(sys, name, open(os.devnull, "w", encoding="utf-8"))  # noqa: SIM115
        elif (getattr(stream, "encoding", "") or "").lower().replace("-", "") != "utf8":
            reconfigure = getattr(stream, "reconfigure", None)
            if reconfigure is not None:
                reconfigure(errors="backslashreplace")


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
