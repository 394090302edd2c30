"""Where a campaign's grasps run: in this process, in worker processes, or on a Dask cluster.

The identification of an object and each learning run are independent given their seeds
(every grasp resets the hand and reseeds its randomness), so they can run anywhere; the
process that owns the store receives what they did and writes it in the order a serial
campaign writes (:mod:`graspilc.campaign`). A local pool and a cluster are both a
:class:`concurrent.futures.Executor` (Dask's ``Client.get_executor()`` is one), so they
share one code path; :func:`open_pool` makes either.

On a cluster, every worker needs the same graspilc and MuJoCo as this process (checked
before the first task): MuJoCo's results are bit-identical only for the same build.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import select
import signal
import sys
import threading
import time
from collections.abc import Iterator
from concurrent.futures import Executor, ProcessPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass
from importlib import metadata

from graspilc.errors import ConfigError

__all__ = [
    "CONNECT_TIMEOUT_S",
    "Pool",
    "available_cores",
    "versions",
    "open_pool",
    "start_workers_early",
]

ONE_THREAD = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
"""Environment of a local worker: one thread of BLAS and OpenMP (as Dask's workers get)."""
CONNECT_TIMEOUT_S = 10.0
"""How long to wait for a Dask scheduler to answer (s)."""


@dataclass(frozen=True)
class Pool:
    """An executor and how many tasks it runs at once.

    Attributes
    ----------
    executor : concurrent.futures.Executor
        Local worker processes or a Dask cluster's executor.
    slots : int
        Tasks it runs at the same time (processes, or the cluster's worker threads).
    where : str
        What it is, for the user.
    """

    executor: Executor
    slots: int
    where: str


def available_cores() -> int:
    """Cores this process may run on (its CPU affinity where the OS reports it)."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def versions() -> dict[str, str]:
    """graspilc and MuJoCo versions of this process (compared with a cluster's workers)."""
    import mujoco

    return {"graspilc": metadata.version("graspilc"), "mujoco": mujoco.__version__}


PR_SET_PDEATHSIG = 1
"""Linux's prctl option: the signal a process gets when its parent ends."""
PARENT_POLL_S = 0.2
"""How often a worker process checks that the campaign's process is still alive (s)."""


def _init_worker(campaign_pid: int) -> None:
    # Ctrl+C is the parent's to handle: it stops submitting, keeps what is stored, and
    # lets the workers finish the task in hand.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # A worker holds the task queue's write end (and the forkserver's alive pipe) itself,
    # so it never reads EOF when the campaign's process is killed (SIGKILL, OOM) and would
    # wait forever, keeping its forkserver alive too. Watch the campaign's process itself:
    # a worker's parent may be the forkserver, which outlives it.
    threading.Thread(target=_exit_with, args=(campaign_pid,), daemon=True).start()
    # And where Linux offers it, die with the parent: the forkserver leaves the moment
    # the campaign does, and the kernel then stops a worker even in a long C call that
    # holds the GIL (the watching thread waited up to 0.8 s for one).
    _die_with_parent()


def _die_with_parent() -> None:
    if not sys.platform.startswith("linux"):
        return
    import ctypes

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    except (OSError, AttributeError):  # no prctl here: the watching thread is enough
        return


def _exit_with(campaign_pid: int) -> None:
    """Leave the moment the campaign's process ends.

    A pidfd (Linux) turns readable when the process exits, before its parent reaps it:
    a killed campaign whose parent waits for the output pipes the workers hold (a
    ``subprocess.run`` capturing them) is a zombie that ``kill(pid, 0)`` still finds,
    and polling it would wait for each other forever. Elsewhere: polling.
    """
    try:
        pidfd = os.pidfd_open(campaign_pid)
    except ProcessLookupError:
        os._exit(1)
    except (AttributeError, OSError):  # no pidfd here: poll the process instead
        pidfd = None
    if pidfd is not None:
        select.select([pidfd], [], [])
        os._exit(1)
    while True:
        try:
            os.kill(campaign_pid, 0)
        except ProcessLookupError:
            os._exit(1)
        except PermissionError:  # alive, another user's: cannot be ours, so ours is gone
            os._exit(1)
        time.sleep(PARENT_POLL_S)


PRELOAD = ["graspilc.campaign"]
"""What the forkserver imports once for every local worker it forks."""


def _has_forkserver() -> bool:
    return "forkserver" in multiprocessing.get_all_start_methods()


@contextmanager
def _one_thread() -> Iterator[None]:
    """:data:`ONE_THREAD` in this process's environment, for the processes started here."""
    saved = {k: os.environ.get(k) for k in ONE_THREAD}
    os.environ.update(ONE_THREAD)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def start_workers_early() -> None:
    """Start the forkserver that local workers are forked from, now and in the background.

    Its import of graspilc (about 2 s: python-control, SciPy, MuJoCo) then runs on
    another core beside this process's own, instead of after it when :func:`open_pool`
    asks for workers; a campaign on one core or a cluster never uses it (it ends with
    this process). Without a forkserver (not on Linux), nothing.
    """
    if not _has_forkserver():
        return
    from multiprocessing import forkserver

    multiprocessing.set_forkserver_preload(PRELOAD)
    with _one_thread():  # the workers inherit the forkserver's environment
        forkserver.ensure_running()


@contextmanager
def open_pool(workers: int | None = None, scheduler: str | None = None) -> Iterator[Pool | None]:
    """Worker processes, a Dask cluster, or None for this process alone.

    Parameters
    ----------
    workers : int, optional
        Local worker processes; 1 runs everything in this process (None: one per core).
    scheduler : str, optional
        Address of a running Dask scheduler (``tcp://host:8786``); excludes ``workers``.

    Yields
    ------
    Pool or None
        None when the work runs in this process.

    Raises
    ------
    ConfigError
        Both or bad values given, Dask missing, the scheduler unreachable or without
        workers, or workers with another graspilc or MuJoCo.
    """
    if scheduler is not None:
        if workers is not None:
            raise ConfigError(
                f"expected either --workers or --scheduler, found both ({workers} and "
                f"{scheduler!r}): a cluster's workers are started with `dask worker`"
            )
        with _cluster(scheduler) as pool:
            yield pool
        return
    n = available_cores() if workers is None else workers
    if n < 1:
        raise ConfigError(f"expected --workers >= 1, found {n}; give 1 to run in this process")
    if n == 1:
        yield None
        return
    # A worker is one core: a multi-threaded BLAS in each (numpy's default) spins its
    # threads against the other workers' and made two workers no faster than one. The
    # variables reach the workers at their start (a forkserver that has imported graspilc
    # once, where there is one; spawn elsewhere); this process keeps its own.
    method = "forkserver" if _has_forkserver() else "spawn"
    context = multiprocessing.get_context(method)
    if method == "forkserver":
        multiprocessing.set_forkserver_preload(PRELOAD)
    with _one_thread():
        executor = ProcessPoolExecutor(
            n, mp_context=context, initializer=_init_worker, initargs=(os.getpid(),)
        )
        # Start every worker now, before the caller starts threads (a progress display).
        for f in [executor.submit(os.getpid) for _ in range(n)]:
            f.result()
    try:
        yield Pool(executor, n, f"{n} worker processes")
    finally:
        executor.shutdown(wait=True, cancel_futures=True)


@contextmanager
def _cluster(address: str) -> Iterator[Pool]:
    try:
        from distributed import Client
    except ImportError:
        raise ConfigError(
            "--scheduler needs Dask, which is not installed: pip install 'graspilc[cluster]' "
            "here and on every worker machine"
        ) from None
    # A lost scheduler is the campaign's error to report (interrupted, with the resume
    # line); the client's tracebacks of its reconnection attempts are not the user's.
    # Every distributed logger is silenced, not only the parent: Dask's configuration
    # gives some of them (distributed.client) a level of their own.
    loggers = [
        logging.getLogger(name)
        for name in list(logging.root.manager.loggerDict)
        if name == "distributed" or name.startswith("distributed.")
    ]
    was_disabled = [logger.disabled for logger in loggers]
    for logger in loggers:
        logger.disabled = True
    try:
        client = Client(address, timeout=CONNECT_TIMEOUT_S)
    except (OSError, TimeoutError, ValueError) as exc:
        _restore(loggers, was_disabled)
        raise ConfigError(
            f"cannot reach a Dask scheduler at {address!r} ({exc}); start one with "
            "`dask scheduler`, workers with `dask worker ADDRESS`, and pass the address "
            "the scheduler prints (tcp://HOST:8786)"
        ) from None
    try:
        ours = versions()
        try:
            theirs = client.run(versions)
        except Exception as exc:  # a worker that cannot unpickle graspilc's function
            raise ConfigError(
                f"the Dask workers at {address} cannot run graspilc ({exc}); install "
                f"graspilc {ours['graspilc']} on every worker machine"
            ) from None
        if not theirs:
            raise ConfigError(
                f"the Dask scheduler at {address} has no workers; start some with "
                f"`dask worker {address}`"
            )
        odd = {w: v for w, v in theirs.items() if v != ours}
        if odd:
            raise ConfigError(
                f"expected every Dask worker to run {ours} (this process), found {odd}; "
                "install the same graspilc and MuJoCo there (MuJoCo's numbers are the same "
                "only for the same build)"
            )
        slots = sum(client.nthreads().values())
        executor = client.get_executor(pure=False)
        try:
            yield Pool(executor, slots, f"Dask cluster at {address}: {len(theirs)} workers")
        finally:
            executor.shutdown(wait=False)
    finally:
        client.close()
        _restore(loggers, was_disabled)


def _restore(loggers: list[logging.Logger], disabled: list[bool]) -> None:
    for logger, was in zip(loggers, disabled, strict=True):
        logger.disabled = was
