"""Progress of a stored campaign: where its tasks write, what the display counts.

A campaign's tasks put what they did into a :class:`Sink`: the store itself
(:class:`StoreSink`, which also tells the progress display through a :class:`Tally`),
or a :class:`Recorder` that a worker process fills and the store's process replays in
serial order, so the store ends the same for any number of workers. A :class:`Job` is
a stored campaign to run or continue; :func:`record_end` stores how it ended.
"""

from __future__ import annotations

from collections.abc import Callable
from contextlib import suppress
from dataclasses import dataclass
from typing import Any, Protocol

from graspilc.config import CampaignConfig
from graspilc.errors import HandError, PoolError, StoreError
from graspilc.hands.base import Hand
from graspilc.store import Store
from graspilc.store.records import DesignRecord, Iteration, ModelRecord

__all__ = [
    "Progress",
    "HandFactory",
    "Tally",
    "Sink",
    "StoreSink",
    "Recorder",
    "Job",
    "record_end",
]


Progress = Callable[[str, int, int, int, int], None]
"""Told after every grasp: object, run, iteration, grasps done, grasps in all."""
HandFactory = Callable[[CampaignConfig, str], Hand]
"""Makes the hand a campaign drives for one object: ``(config, object name) -> Hand``."""


class Tally:
    """Grasps done (or skipped on a resume) out of the campaign's total, for the display."""

    def __init__(self, callback: Progress | None, total: int):
        self.callback, self.total, self.done = callback, total, 0

    def skip(self, n: int) -> None:
        """Count ``n`` grasps that were stored before, or will never be done."""
        self.done += n

    def grasp(self, obj: str, run: int, iteration: int) -> None:
        """Count one stored grasp and tell the display."""
        self.done += 1
        if self.callback is not None:
            self.callback(obj, run, iteration, self.done, self.total)


class Sink(Protocol):
    """Where a campaign's tasks put what they did, in the order they did it."""

    def save_models(
        self, obj: str, models: dict[str, ModelRecord], refused: dict[str, str], runs: int
    ) -> None: ...

    def save_design(self, obj: str, finger: str, design: DesignRecord) -> None: ...

    def grasp(self, records: list[Iteration], guards: list[dict[str, Any]]) -> None: ...

    def skip(self, n: int) -> None: ...

    def stop(self, obj: str, run: int, reasons: dict[str, str]) -> None: ...


class StoreSink:
    """Writes into the store and counts grasps for the progress display."""

    def __init__(self, store: Store, cid: int, tally: Tally, label: str = "") -> None:
        self.store, self.cid, self.tally, self.label, self.done = store, cid, tally, label, 0

    def save_models(
        self, obj: str, models: dict[str, ModelRecord], refused: dict[str, str], runs: int
    ) -> None:
        self.store.save_models(self.cid, obj, models, refused, runs)

    def save_design(self, obj: str, finger: str, design: DesignRecord) -> None:
        self.store.save_design(self.cid, obj, finger, design)

    def grasp(self, records: list[Iteration], guards: list[dict[str, Any]]) -> None:
        self.store.save_iterations(self.cid, records, guards)
        self.done += 1
        first = records[0]
        self.tally.grasp(self.label + first.object, first.run, first.iteration)

    def skip(self, n: int) -> None:
        self.done += n
        self.tally.skip(n)

    def stop(self, obj: str, run: int, reasons: dict[str, str]) -> None:
        for finger, why in reasons.items():
            self.store.stop_run(self.cid, obj, finger, run, why)


class Recorder:
    """Keeps a task's writes, to be replayed into a StoreSink by the store's process."""

    def __init__(self) -> None:
        self.events: list[tuple[str, tuple[Any, ...]]] = []

    def save_models(
        self, obj: str, models: dict[str, ModelRecord], refused: dict[str, str], runs: int
    ) -> None:
        self.events.append(("save_models", (obj, models, refused, runs)))

    def save_design(self, obj: str, finger: str, design: DesignRecord) -> None:
        self.events.append(("save_design", (obj, finger, design)))

    def grasp(self, records: list[Iteration], guards: list[dict[str, Any]]) -> None:
        self.events.append(("grasp", (records, guards)))

    def skip(self, n: int) -> None:
        self.events.append(("skip", (n,)))

    def stop(self, obj: str, run: int, reasons: dict[str, str]) -> None:
        self.events.append(("stop", (obj, run, reasons)))

    def replay(self, sink: Sink) -> None:
        """Make the same calls on ``sink``, in the same order."""
        for name, args in self.events:
            getattr(sink, name)(*args)


@dataclass(frozen=True)
class Job:
    """A stored campaign to run (or continue); ``label`` prefixes its progress lines."""

    cid: int
    config: CampaignConfig
    label: str = ""

    @property
    def grasps(self) -> int:
        """Grasps of the whole campaign (done, skipped or to do)."""
        c = self.config
        return len(c.objects) * c.runs * (c.iterations + 1)


def record_end(store: Store, job: Job, exc: BaseException) -> str:
    """Record how a campaign ended on ``exc``; returns the message.

    Ctrl+C, a lost hand, lost workers (a Dask cluster that died) and a store that
    cannot be written (a full disk) interrupt it: it resumes where it stopped. If even
    the status cannot be written, it stays.
    """
    lost = isinstance(exc, KeyboardInterrupt | HandError | PoolError | StoreError)
    with suppress(StoreError):  # the store refuses writes (a full disk): the grasps are intact
        store.set_status(job.cid, "interrupted" if lost else "failed")
    return str(exc) or type(exc).__name__
