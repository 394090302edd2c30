"""Start-up: the command line imports nothing heavy before a command needs it.

Each case runs a fresh interpreter that calls the real command line (``graspilc.cli.app``)
and then lists the packages in ``sys.modules``: a module count, not a wall time, so the
check holds on a loaded machine.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

HEAVY = ("numpy", "scipy", "control", "mujoco", "matplotlib", "serial", "dask", "sqlite3")
"""Packages that cost tens to hundreds of milliseconds to import (python-control, SciPy and
matplotlib most), none of which printing a version or a help page needs."""

_PROBE = """
import json, sys
{code}
print(json.dumps(sorted(sys.modules)), file=sys.stderr)
"""

_CLI = """
from graspilc.cli import app
try:
    app({args!r}, prog_name="graspilc")
except SystemExit as stop:
    assert stop.code in (0, None), stop.code
"""


def _imported(code: str) -> tuple[str, set[str]]:
    """Run ``code`` in a fresh interpreter: its stdout and the packages it loaded.

    Every module counts under its top-level package (``numpy.linalg`` as ``numpy``), and
    under its full name too.
    """
    done = subprocess.run(
        [sys.executable, "-c", _PROBE.format(code=code)],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    modules = json.loads(done.stderr.strip().splitlines()[-1])
    return done.stdout, {m.split(".")[0] for m in modules} | set(modules)


@pytest.mark.parametrize(
    ("args", "shown"),
    [
        (["--version"], "graspilc "),
        (["run", "--help"], "--workers"),
        (["design", "--help"], "--plant-num"),
    ],
)
def test_version_and_help_import_nothing_heavy(args: list[str], shown: str) -> None:
    out, packages = _imported(_CLI.format(args=args))
    assert shown in out
    assert "graspilc" in packages and "typer" in packages  # the probe saw the real CLI
    assert sorted(packages & set(HEAVY)) == []


@pytest.mark.parametrize(
    "args", [["--version"], ["run", "--help"], ["runs", "list", "--help"], ["hand", "--help"]]
)
def test_version_and_help_import_no_pydantic(args: list[str]) -> None:
    # Typer checks an option's value with a pydantic adapter (80 ms to import); a flag
    # that is False rather than absent (None) it does not check
    out, packages = _imported(_CLI.format(args=args))
    assert out.strip()
    assert "typer" in packages and "pydantic" not in packages


def test_import_graspilc_is_cheap() -> None:
    # The package's names and its version resolve on first use.
    _, packages = _imported("import graspilc")
    assert sorted(packages & {*HEAVY, "typer", "rich", "pydantic"}) == []
    assert "importlib.metadata" not in packages
    out, packages = _imported("import graspilc; print(graspilc.__version__)")
    assert "importlib.metadata" in packages
    assert out.strip() and out.strip() != "0+unknown"
