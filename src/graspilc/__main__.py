"""``python -m graspilc``: the same command line as ``graspilc``."""

from graspilc.cli import app

__all__: list[str] = []

app(prog_name="graspilc")
