"""Campaigns on a pool: each identification and each learning run a task of its own.

A task runs on a hand of its own in a worker process and records its writes
(:class:`~graspilc.progress.Recorder`); the :class:`Scheduler` in the store's process
submits the tasks of several campaigns ahead and replays what they did in the order a
serial campaign writes, so the store ends identical for any number of workers (a kill
loses at most the runs in flight; a resume redoes them with the same numbers).
"""

from __future__ import annotations

from collections.abc import Sequence
from concurrent.futures import FIRST_COMPLETED, BrokenExecutor, CancelledError, Future, wait
from dataclasses import dataclass

from graspilc.config import CampaignConfig
from graspilc.errors import GraspilcError, PoolError
from graspilc.learning_run import learn, run_states
from graspilc.parallel import Pool
from graspilc.planning import ObjectPlan, StoredInputs, nothing_learns, plan_object, stored_inputs
from graspilc.progress import HandFactory, Job, Recorder, StoreSink, Tally, record_end
from graspilc.store import Store
from graspilc.store.records import RunState

__all__ = ["TaskResult", "plan_task", "run_task", "Scheduler"]


@dataclass
class TaskResult:
    """What a task on a pool did: its writes, its value, and the error that ended it."""

    events: Recorder
    plan: ObjectPlan | None = None
    error: Exception | None = None


def plan_task(
    config: CampaignConfig, obj: str, stored: StoredInputs, hand_factory: HandFactory
) -> TaskResult:
    """A pool's task: :func:`graspilc.planning.plan_object` on a hand of its own, recorded."""
    events = Recorder()
    try:
        with hand_factory(config, obj) as hand:
            return TaskResult(events, plan_object(hand, config, obj, *stored, events))
    except Exception as exc:  # replayed and raised in order by the store's process
        return TaskResult(events, None, exc)


def run_task(
    config: CampaignConfig,
    plan: ObjectPlan,
    run: int,
    states: Sequence[RunState | None],
    hand_factory: HandFactory,
) -> TaskResult:
    """A pool's task: :func:`graspilc.learning_run.learn` on a hand of its own, recorded."""
    events = Recorder()
    try:
        with hand_factory(config, plan.name) as hand:
            learn(hand, config, plan, run, states, events)
        return TaskResult(events)
    except Exception as exc:
        return TaskResult(events, None, exc)


@dataclass(eq=False)
class _Step:
    """One task of a campaign on a pool: an object's plan (run None) or a learning run."""

    job: Job
    obj_index: int
    run: int | None
    future: Future[TaskResult] | None = None

    @property
    def obj(self) -> str:
        return self.job.config.objects[self.obj_index]

    @property
    def key(self) -> tuple[int, int]:
        return self.job.cid, self.obj_index


class Scheduler:
    """Submits the tasks of several campaigns and consumes them in serial order.

    A plan needs nothing and is submitted early; a run is submitted once its object's plan
    is known. Beyond the task at the head of the serial order, at most ``window`` tasks are
    submitted and not yet consumed: that bounds what waits in memory for a slow head.
    """

    def __init__(
        self,
        store: Store,
        jobs: Sequence[Job],
        tally: Tally,
        hand_factory: HandFactory,
        pool: Pool,
        keep_going: bool,
    ) -> None:
        self.store, self.pool = store, pool
        self.hand_factory, self.keep_going = hand_factory, keep_going
        self.jobs = list(jobs)
        self.steps = [
            _Step(job, oi, run)
            for job in jobs
            for oi in range(len(job.config.objects))
            for run in (None, *range(job.config.runs))
        ]
        self.waiting = list(self.steps)  # not submitted yet, in serial order
        self.outstanding: set[Future[TaskResult]] = set()
        self.plans: dict[tuple[int, int], ObjectPlan | None] = {}  # None: the plan failed
        self.plan_futures: dict[tuple[int, int], Future[TaskResult]] = {}  # not known yet
        self.sinks = {job.cid: StoreSink(store, job.cid, tally, job.label) for job in jobs}
        self.failed: dict[int, str] = {}
        self.window = 4 * pool.slots

    def run(self) -> dict[int, str]:
        """Run every job; returns the failed ones' messages (with ``keep_going``)."""
        for job in self.jobs:
            self.store.set_status(job.cid, "running")
        try:
            for i, step in enumerate(self.steps):
                job = step.job
                if job.cid in self.failed:
                    continue
                if step.run is None or self._learns(step):
                    self._consume(step)
                last = i + 1 == len(self.steps) or self.steps[i + 1].job is not job
                if last and job.cid not in self.failed:
                    error = nothing_learns(
                        [self._plan(job, k) for k in range(len(job.config.objects))]
                    )
                    if error is not None:
                        self._failed(step, error)
                    else:
                        self.store.set_status(job.cid, "finished")
        except BaseException as exc:
            for f in self.outstanding:
                f.cancel()
            for job in self.jobs:
                if self.store.campaign(job.cid).status == "running":
                    record_end(self.store, job, exc)
            raise
        return self.failed

    def _consume(self, step: _Step) -> None:
        """Wait for the head step (submitting what becomes ready), then store what it did."""
        self._submit()
        assert step.future is not None  # the head's input is always known
        while not step.future.done():
            wait({step.future, *self.plan_futures.values()}, return_when=FIRST_COMPLETED)
            self._submit()
        result = self._result(step.future)
        self.outstanding.discard(step.future)
        step.future = None  # let the result go once it is stored
        if step.run is None:
            self.plans[step.key] = result.plan
            self.plan_futures.pop(step.key, None)
        sink = self.sinks[step.job.cid]
        result.events.replay(sink)
        if result.error is not None:
            self._failed(step, result.error)
        elif step.run is None and result.plan is not None and not result.plan.plans:
            sink.skip(step.job.config.runs * (step.job.config.iterations + 1))

    def _result(self, future: Future[TaskResult]) -> TaskResult:
        """A task's result; a pool that lost it is a :class:`PoolError` (resumable).

        The tasks this scheduler cancels are never asked for their result, so a
        cancelled task here is the pool's doing: its processes or its cluster are gone.
        A task that did not pickle raises as it is.
        """
        try:
            return future.result()
        except (CancelledError, BrokenExecutor) as exc:
            raise PoolError(
                f"the workers on {self.pool.where} went away mid-campaign "
                f"({type(exc).__name__}: {str(exc) or 'its task was cancelled'}); every grasp "
                "stored so "
                "far is kept: start the workers (or the cluster) again and resume"
            ) from None

    def _plan(self, job: Job, obj_index: int) -> ObjectPlan:
        plan = self.plans[job.cid, obj_index]
        assert plan is not None  # a failed plan fails its campaign before this is asked
        return plan

    def _learns(self, step: _Step) -> bool:
        """Whether a run step has fingers to learn with (its plan is known by now)."""
        return bool(self._plan(step.job, step.obj_index).plans)

    def _failed(self, step: _Step, error: Exception) -> None:
        """A campaign ended on ``error``: raise it, or record it and drop its tasks."""
        job, sink = step.job, self.sinks[step.job.cid]
        message = record_end(self.store, job, error)
        if not (self.keep_going and isinstance(error, GraspilcError)):
            raise error
        self.failed[job.cid] = message
        sink.tally.skip(job.grasps - sink.done)
        for s in self.steps:
            if s.job is job and s.future is not None:
                s.future.cancel()
                self.outstanding.discard(s.future)
                s.future = None

    def _submit(self) -> None:
        """Submit, in serial order, the waiting steps whose input is known."""
        for key, f in list(self.plan_futures.items()):  # plans done: their runs can go
            if f.done():
                self.plans[key] = self._result(f).plan
                del self.plan_futures[key]
        keep: list[_Step] = []
        for i, step in enumerate(self.waiting):
            if len(self.outstanding) >= self.window and i > 0:
                keep += self.waiting[i:]
                break
            if step.job.cid in self.failed:
                continue
            if step.run is None:
                step.future = self.plan_futures[step.key] = self._task(step)
            elif step.key not in self.plans:
                keep.append(step)  # its object's plan is not known yet
                continue
            elif self.plans[step.key] is None or not self._learns(step):
                continue  # its object's plan failed or refused every finger: it never runs
            else:
                step.future = self._task(step)
            self.outstanding.add(step.future)
        self.waiting = keep

    def _task(self, step: _Step) -> Future[TaskResult]:
        job, submit = step.job, self.pool.executor.submit
        if step.run is None:
            stored = stored_inputs(self.store, job, step.obj)
            return submit(plan_task, job.config, step.obj, stored, self.hand_factory)
        plan = self._plan(job, step.obj_index)
        states = run_states(self.store, job, plan, step.run)
        return submit(run_task, job.config, plan, step.run, states, self.hand_factory)
