"""Shared fixtures: the published plant and design."""

from __future__ import annotations

import os
from collections.abc import Iterator

# One BLAS thread: the lifted analyses multiply many small (N x N) matrices, which a
# multi-threaded BLAS slows down several-fold on a shared 2-core machine.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import control  # noqa: E402
import pytest

from graspilc.lti import make_tf
from graspilc.youla import Design, design, target_from_poles

DT = 0.0568


@pytest.fixture(autouse=True)
def _outside_the_repository(
    tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch
) -> Iterator[None]:
    """Each test runs in a folder of its own (a store or MuJoCo's MUJOCO_LOG.TXT written to
    the current folder never lands in the repository) and leaves the environment as it
    found it (a command that sets MUJOCO_GL in-process must not change later tests)."""
    monkeypatch.chdir(tmp_path_factory.mktemp("cwd"))
    saved = dict(os.environ)
    yield
    os.environ.clear()
    os.environ.update(saved)


@pytest.fixture(scope="session")
def paper_plant() -> control.TransferFunction:
    return make_tf([0.7902, 0.6208], [1, -0.9748, 0.3442], DT)


@pytest.fixture(scope="session")
def paper_design(paper_plant: control.TransferFunction) -> Design:
    return design(paper_plant, target_from_poles([-3, -3], DT, delay=1))
