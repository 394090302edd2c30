"""Command line of graspilc: parse, call one library function, print.

Errors that graspilc raises on purpose exit with status 2 and their message on stderr.
"""

from __future__ import annotations

import os
import sys
from typing import Any

from graspilc.parallel import ONE_THREAD

# One BLAS thread in the command line's process, set before NumPy loads (it reads them
# once): graspilc multiplies small matrices, which a multi-threaded BLAS slows down on a
# busy machine, and the worker processes use one thread, so a campaign's numbers are
# the same bit for bit whether it runs here or on workers.
for _name, _value in ONE_THREAD.items():
    os.environ.setdefault(_name, _value)

import typer  # noqa: E402

from graspilc.cli import campaigns, design, figures, hand, identify, library, runs, study  # noqa: E402
from graspilc.cli.options import BoundedCommand  # noqa: E402

__all__ = ["app"]

app = typer.Typer(
    no_args_is_help=True,
    add_completion=False,
    help=__doc__,
    # --help is False, not None, where it was not given (here and on the groups): Typer
    # checks an absent flag with a pydantic adapter, 80 ms to import, so a subcommand's
    # --help would load pydantic; a command that parses a value still does
    context_settings={
        "help_option_names": ["-h", "--help"],
        "default_map": {"help": False, "hand": {"help": False}, "runs": {"help": False}},
    },
)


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

hand_app = typer.Typer(no_args_is_help=True, help="Talk to a real hand over a serial port.")
app.add_typer(hand_app, name="hand")
runs_app = typer.Typer(no_args_is_help=True, help="Inspect and export stored campaigns.")
app.add_typer(runs_app, name="runs")
library_app = typer.Typer(
    no_args_is_help=True, help="The best learned feedforward per object, finger and force."
)
app.add_typer(library_app, name="library")

# The command tree, in the order `graspilc --help` lists it; each command's module says
# what it does (design: a plant model; campaigns: grasps; runs: the store; figures:
# pictures and pages; hand: the real hand and its emulators; study: tolerance studies).
app.command(cls=BoundedCommand)(design.reproduce)
app.command(cls=BoundedCommand)(campaigns.run)
app.command(cls=BoundedCommand)(design.design)
app.command(cls=BoundedCommand)(identify.identify)
runs_app.command("list", cls=BoundedCommand)(runs.runs_list)
runs_app.command("show", cls=BoundedCommand)(runs.runs_show)
runs_app.command("delete", cls=BoundedCommand)(runs.runs_delete)
runs_app.command("export", cls=BoundedCommand)(runs.runs_export)
library_app.command("list", cls=BoundedCommand)(library.library_list)
library_app.command("show", cls=BoundedCommand)(library.library_show)
library_app.command("export", cls=BoundedCommand)(library.library_export)
app.command(cls=BoundedCommand)(figures.view)
app.command(cls=BoundedCommand)(figures.report)
app.command("compare", cls=BoundedCommand)(figures.compare_campaigns)
app.command(cls=BoundedCommand)(hand.ports)
hand_app.command("check", cls=BoundedCommand)(hand.hand_check)
hand_app.command("calibrate", cls=BoundedCommand)(hand.hand_calibrate)
hand_app.command("deadband", cls=BoundedCommand)(hand.hand_deadband)
app.command(cls=BoundedCommand)(hand.emulate)
app.command(cls=BoundedCommand)(design.simulate)
app.command(cls=BoundedCommand)(campaigns.floor)
app.command(cls=BoundedCommand)(study.study)
