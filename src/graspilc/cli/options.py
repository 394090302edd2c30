"""How commands read their options: lists, ranges, typed options and the store.

The help texts of the options several commands share (``--store``, a campaign ID) live
here too, so that every command names them the same way.
"""

from __future__ import annotations

import contextlib
import math
import re
import sys
import typing
from typing import Any

import typer

from graspilc.cli.output import fail, run_or_fail, usable_streams

__all__ = [
    "ID_HELP",
    "STORE_HELP",
    "COUNT_BOUNDS",
    "VALUE_BOUNDS",
    "BoundedCommand",
    "bounded",
    "check_range",
    "floats",
    "given",
    "names",
    "open_store",
]

STORE_HELP = "Experiment store file (default: graspilc.sqlite in the current folder)."
ID_HELP = "Campaign id, as shown by `graspilc runs list`."


MAX_LIST = 20
"""Most numbers a list option takes (poles, coefficients, weights): a 20th-order plant
or target is already beyond what the design maths resolves in double precision."""

LIST_MAGNITUDE = 1e6
"""Largest magnitude of a number in a list option (poles in rad/s, coefficients, N)."""


def floats(text: str, name: str) -> list[float]:
    """Parse a comma-separated list of numbers given for option ``name``.

    At most :data:`MAX_LIST` numbers, each finite, in ASCII digits and of magnitude at
    most :data:`LIST_MAGNITUDE`; anything else exits 2 naming the option.
    """
    items = [v.strip() for v in text.split(",") if v.strip()]
    bad = [v for v in items if not _FLOAT.fullmatch(v)]
    if bad:
        fail(f"{name}: expected comma-separated numbers such as 0.79,0.62, found {text!r}")
    if len(items) > MAX_LIST:
        fail(f"{name}: expected at most {MAX_LIST} numbers, found {len(items)}")
    values = [float(v) for v in items]
    for v in values:
        if not (math.isfinite(v) and abs(v) <= LIST_MAGNITUDE):
            fail(
                f"{name}: expected finite numbers from {-LIST_MAGNITUDE:g} to "
                f"{LIST_MAGNITUDE:g}, found {v:g} in {text!r}"
            )
    return values


def _shown(number: float) -> str:
    """An integer exactly, a float as ``%g`` (inf and nan as such)."""
    return str(number) if isinstance(number, int) else f"{number:g}"


def check_range(name: str, value: float, low: float, high: float, unit: str = "") -> None:
    """Exit 2 unless ``low <= value <= high`` (and finite), naming the option."""
    if not (math.isfinite(value) and low <= value <= high):
        fail(
            f"{name}: expected {_shown(low)} to {_shown(high)}{unit}, found {_shown(value)}; "
            "give a value in range"
        )


def names(values: list[str] | None, option: str = "--object") -> list[str] | None:
    """Names given repeated or comma-separated (``--object spool,ball``), in order.

    None if the option was not given; given with no name in it (``--object ''``,
    ``--object ,,``) it is refused, never taken for "the default".
    """
    if not values:
        return None
    found = [v.strip() for text in values for v in text.split(",") if v.strip()]
    if not found:
        fail(f"{option}: expected one or more names, found {', '.join(map(repr, values))}")
    return found


def given(ctx: typer.Context, *names: str) -> list[str]:
    """The options among ``names`` that were typed on the command line, as ``--name``."""
    typed = [n for n in names if getattr(ctx.get_parameter_source(n), "name", "") == "COMMANDLINE"]
    options = {p.name: p.opts[0] for p in ctx.command.params}
    return [options.get(n, n) for n in typed]


def open_store(path: str | None) -> Any:
    """Open an existing store for reading, or exit 2 with the reason."""
    from graspilc.store import DEFAULT_STORE_PATH, Store

    return run_or_fail(lambda: Store(path or DEFAULT_STORE_PATH, readonly=True))


# --- bounds on every number a user can type ------------------------------------------

INT64_MAX = 2**63 - 1
"""Largest integer SQLite and NumPy hold: no typed integer may exceed it."""

COUNT_BOUNDS: dict[str, tuple[int, int]] = {
    "campaign_id": (1, INT64_MAX),
    "resume_id": (1, INT64_MAX),
    "seed": (0, INT64_MAX),
    "run": (0, 999),
    "entry": (0, 100_000),
    "iteration": (0, 1000),
    "grasps": (2, 1000),
    "workers": (1, 256),
    "every": (1, 1000),
    "width": (16, 1920),
    "height": (16, 1920),
    "na": (0, 20),
    "nb": (1, 20),
    "nk": (0, 20),
    "reduce": (1, 20),
    "order": (1, 8),
    "design.iterations": (0, 30),
    "design.samples": (10, 2000),
    "design.decay_from": (0, 1000),
    "study.samples": (1, 10_000),
    "calibrate.samples": (1, 1000),
}
"""Range of integer options and arguments, by parameter name (``command.name`` where
commands mean different things by one name): a typed count beyond it is refused (exit 2,
naming the option) before any work. Every other integer is held to the 64-bit range
here and to its own range by its command."""

VALUE_BOUNDS: dict[str, tuple[float, float, str]] = {
    "dt": (1e-4, 10.0, " s"),
    "noise_n": (0.0, 19.62, " N"),
    "reference_n": (0.0, 19.62, " N"),
    "contact_threshold": (1e-3, 19.62, " N"),
    "rise_s": (0.0, 60.0, " s"),
    "gain": (1e-6, 10.0, ""),
    "gain_error": (0.0, 10.0, ""),
    "cutoff_hz": (1e-6, 1e4, " Hz"),
    "converge_tol": (0.0, 1.0, ""),
    "forgetting": (0.5, 1.0, ""),
    "fsr_exponent": (0.2, 5.0, ""),
    "fsr_ohm": (1.0, 1e8, " ohm"),
    "speed": (0.0, 1000.0, ""),
    "step_weight": (1e-12, 1e6, ""),
    "input_weight": (0.0, 1e6, ""),
    "plant_error": (0.0, 0.99, ""),
    "plant_gain": (1e-3, 1e3, ""),
    "servo_resolution": (0.0, 10.0, " degrees"),
}
"""Range of float options, by parameter name, in the option's unit; every float, named
here or not, must be finite."""

CHECKED_BY_CONFIG: dict[str, frozenset[str]] = {
    "run": frozenset(
        (
            "runs",
            "iterations",
            "gain",
            "cutoff_hz",
            "decay_from",
            "reference_n",
            "noise_n",
            "converge_tol",
            "seed",
        )
    ),
}
"""Options a command hands to its validated campaign configuration
(:class:`graspilc.config.CampaignConfig`), which names the field and its range: here
they are held to ASCII digits only."""


_INT = re.compile(r"[+-]?[0-9]+")
_FLOAT = re.compile(r"[+-]?(([0-9]+\.?[0-9]*|\.[0-9]+)([eE][+-]?[0-9]+)?|nan|inf|infinity)", re.I)


def _number_kind(annotation: Any) -> type | None:
    """int or float if a parameter takes one (``int``, ``int | None``), else None."""
    kinds = set(typing.get_args(annotation)) - {type(None)} or {annotation}
    return next((k for k in (int, float) if kinds == {k}), None)


def bounded(param: Any, kind: type) -> Any:
    """``process_value`` of a number parameter, held to ASCII digits and its range.

    An integer must lie in :data:`COUNT_BOUNDS` (or the 64-bit range), a float in
    :data:`VALUE_BOUNDS` and be finite; both refuse Unicode digits (``١``) that Python's
    ``int`` would take. A refusal exits 2 naming the option (:func:`check_range`).
    """
    process = param.process_value
    shown = param.opts[0] if param.opts and param.opts[0].startswith("-") else (
        param.metavar or param.name.upper())  # fmt: skip

    def process_value(ctx: Any, value: Any) -> Any:
        for text in value if isinstance(value, list | tuple) else [value]:
            if isinstance(text, str) and not (_INT if kind is int else _FLOAT).fullmatch(text):
                what = "an integer" if kind is int else "a finite number"
                fail(f"{shown}: expected {what} in ASCII digits, found {text!r}")
        out = process(ctx, value)
        if param.name in CHECKED_BY_CONFIG.get(ctx.command.name, ()):
            return out
        table: dict[str, Any] = COUNT_BOUNDS if kind is int else VALUE_BOUNDS
        wide = (-INT64_MAX - 1, INT64_MAX, "") if kind is int else (-math.inf, math.inf, "")
        low, high, *unit = table.get(
            f"{ctx.command.name}.{param.name}", table.get(param.name, wide)
        )
        for number in out if isinstance(out, list | tuple) else [out]:
            if number is not None:
                check_range(shown, number, low, high, "".join(unit))
        return out

    return process_value


class BoundedCommand(typer.core.TyperCommand):
    """A command whose numbers are bounded and whose Ctrl+C is clean.

    Every integer parameter is held to :data:`COUNT_BOUNDS` (or the 64-bit range) and
    every float to finite values, both in ASCII digits (:func:`bounded`); an interrupt
    ends the command with a message and exit status 130, a closed pipe on stdout
    (``graspilc runs list | head -1``) quietly.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        for p in self.params:
            descriptor = getattr(p, "type_descriptor", None)
            kind = _number_kind(getattr(descriptor, "annotation", None))
            if kind is not None and p.name:
                p.process_value = bounded(p, kind)  # type: ignore[method-assign]

    def invoke(self, ctx: Any) -> Any:
        usable_streams()
        try:
            with _terminate_as_interrupt():
                return super().invoke(ctx)
        except KeyboardInterrupt:
            sys.stderr.write(
                f"interrupted: {ctx.command_path} stopped; no file was left half-written\n"
            )
            raise typer.Exit(130) from None
        except BrokenPipeError:
            _quiet_stdout()
            raise typer.Exit(141) from None


@contextlib.contextmanager
def _terminate_as_interrupt() -> Any:
    """SIGTERM and SIGHUP end a command as Ctrl+C does: every ``finally`` runs.

    So a campaign stopped by ``kill`` or a closed terminal releases its lock and closes
    its store (no lock file, WAL or shared-memory file left) and says how to resume.
    Signals whose handler someone else set are left alone.
    """
    import signal
    import threading

    def interrupt(signum: int, frame: Any) -> None:
        _interrupts.append(signum)
        raise KeyboardInterrupt

    taken = {}
    if threading.current_thread() is threading.main_thread():
        for sig, default in (
            (signal.SIGTERM, signal.SIG_DFL),
            (signal.SIGHUP, signal.SIG_DFL),
            (signal.SIGINT, signal.default_int_handler),
        ):
            if signal.getsignal(sig) == default:
                taken[sig] = signal.signal(sig, interrupt)
    try:
        yield
    finally:
        for sig, old in taken.items():
            signal.signal(sig, old)
        _interrupts.clear()


_interrupts: list[int] = []
"""Signals received while a command ran: an interrupt raised inside a finalizer (a
``__del__`` of the worker pool's pipes) is dropped by Python, and this remembers it."""


def raise_if_interrupted() -> None:
    """Raise KeyboardInterrupt if a signal came that no ``except`` has seen yet.

    Called where a long command can stop cleanly (after each stored grasp): an
    interrupt Python dropped in a finalizer still stops the command there.
    """
    if _interrupts:
        raise KeyboardInterrupt


def _quiet_stdout() -> None:
    """After a closed pipe: send the rest of stdout nowhere, so the exit writes nothing."""
    import os

    with contextlib.suppress(OSError):
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
