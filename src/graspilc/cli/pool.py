"""Where a command's grasps run, and the progress bar over them.

``--workers`` and ``--scheduler`` (a local pool of processes or a Dask cluster), as
``graspilc run`` and ``graspilc study`` take them, and one bar over every grasp.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from graspilc.cli.options import raise_if_interrupted
from graspilc.cli.output import err_console, fail

__all__ = [
    "SCHEDULER_HELP",
    "WORKERS_HELP",
    "check_pool_options",
    "grasp_progress",
    "pool_for",
    "start_pool_early",
]

WORKERS_HELP = (
    "Worker processes the grasps run in (default: one per core; 1: this process; "
    "the serial backend: 1). The store ends the same for any number."
)

SCHEDULER_HELP = (
    "Run the grasps on the Dask cluster whose scheduler is at this address "
    "(tcp://HOST:8786; needs graspilc[cluster] here and on the workers)."
)


def check_pool_options(workers: int | None, scheduler: str | None) -> None:
    """Refuse --workers below 1, or --workers with --scheduler, before anything opens."""
    if workers is not None and workers < 1:
        fail(f"--workers: expected 1 or more worker processes, found {workers}")
    if workers is not None and scheduler is not None:
        fail(
            f"give --workers or --scheduler, not both (found --workers {workers} and "
            f"--scheduler {scheduler}): a cluster's workers are started with `dask worker`"
        )
    if scheduler is not None:
        probe_scheduler(scheduler)


PROBE_TIMEOUT_S = 3.0
"""How long --scheduler's address may take to accept a connection and greet (s)."""


def probe_scheduler(address: str, timeout_s: float = PROBE_TIMEOUT_S) -> None:
    """Exit 2 within ``timeout_s`` unless a Dask scheduler seems to listen at ``address``.

    Dask's client waits without a limit on a server that accepts but never answers (an
    HTTP server) and retries a closed port for its whole timeout. A scheduler writes its
    handshake as soon as it accepts a connection (``distributed.comm.core.Listener``), so
    a TCP address that stays silent is not one; ``tls://`` waits for the client's hello,
    so only its connection is checked.
    """
    import socket
    from urllib.parse import urlsplit

    scheme, _, rest = address.rpartition("://")
    if scheme not in ("", "tcp", "tls"):
        return  # another transport (ucx, inproc): Dask's own checks
    parts = urlsplit(f"//{rest}")
    try:
        host, port = parts.hostname or "localhost", parts.port or 8786
    except ValueError:
        fail(f"--scheduler: expected tcp://HOST:PORT, found {address!r}")
    try:
        conn = socket.create_connection((host, port), timeout=timeout_s)
    except OSError as exc:
        fail(
            f"--scheduler: cannot reach a Dask scheduler at {address!r} within {timeout_s:g} s "
            f"({exc.strerror or exc}); start one with `dask scheduler`, workers with `dask "
            "worker ADDRESS`, and pass the address it prints (tcp://HOST:8786)"
        )
    with conn:
        if scheme == "tls":
            return
        conn.settimeout(timeout_s)
        try:
            greeted = conn.recv(1, socket.MSG_PEEK)
        except OSError:
            greeted = b""
    if not greeted:
        fail(
            f"--scheduler: {address!r} accepted a connection but sent no Dask handshake within "
            f"{timeout_s:g} s: it is not a Dask scheduler (a web server?); pass the address "
            "`dask scheduler` prints (tcp://HOST:8786)"
        )


def grasp_progress(disable: bool) -> tuple[Any, Callable[[str, int, int, int, int], None]]:
    """One progress bar over every grasp of a command, and the callback that moves it."""
    from rich.progress import (
        BarColumn,
        Progress,
        TaskID,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    progress = Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total} grasps"),
        TimeElapsedColumn(),
        TextColumn("ETA"),
        TimeRemainingColumn(),
        console=err_console,
        disable=disable,
    )
    tasks: list[TaskID] = []

    def tick(obj: str, run_index: int, iteration: int, done: int, total: int) -> None:
        raise_if_interrupted()  # a Ctrl+C Python dropped in a finalizer stops here
        if not tasks:  # the bar appears with the first grasp, never before a refusal
            tasks.append(progress.add_task("", total=total))
        progress.update(
            tasks[0],
            completed=done,
            total=total,
            description=f"{obj} run {run_index} iteration {iteration}",
        )

    return progress, tick


def start_pool_early(backend: str | None, workers: int | None, scheduler: str | None) -> None:
    """Start the local workers' forkserver before this process's own imports, where the
    work will go to local workers (:func:`graspilc.parallel.start_workers_early`)."""
    if scheduler is not None or backend == "serial":
        return
    from graspilc.parallel import available_cores, start_workers_early

    if (available_cores() if workers is None else workers) > 1:
        start_workers_early()


def pool_for(backend: str, workers: int | None, scheduler: str | None) -> Any:
    """Where the grasps run: a real hand (serial) is driven from this process by default."""
    from graspilc.parallel import open_pool

    if backend == "serial" and workers is None and scheduler is None:
        workers = 1
    return open_pool(workers, scheduler)
