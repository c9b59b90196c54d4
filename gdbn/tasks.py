"""The task runner of the toolkit's batch jobs: results in order, surviving dying workers.

This module owns :func:`run_tasks`: it submits tasks to any
:class:`concurrent.futures.Executor`, returns their results in task-id order,
shows a progress bar on a terminal, and, when a worker process dies, rebuilds
the pool (from a factory) and resubmits the unfinished tasks, quarantining
the suspects so a death is charged to the task that caused it, counting and
reporting every retry. Where tasks run (process pools, Dask) is
:mod:`gdbn.executors`'s business; both names import from there too.
"""

from __future__ import annotations

import os
import sys
import time
from collections import deque
from collections.abc import Callable, Iterable
from concurrent.futures import FIRST_COMPLETED, BrokenExecutor, Executor, Future, wait
from dataclasses import dataclass, field
from typing import Any

from gdbn._checks import check_scalar

__all__ = ["TaskFailed", "TaskReport", "run_tasks"]


class TaskFailed(RuntimeError):
    """A task could not be completed because its worker process kept dying.

    Raised by :func:`run_tasks` once a task's worker has died ``retries + 1``
    times while that task ran alone on the executor. Ordinary exceptions raised
    by a task are not wrapped: they propagate unchanged with a note naming the
    task.

    Attributes
    ----------
    task_id : int
        Position of the failing task in the submitted sequence.
    attempts : int
        Worker deaths charged to the task (deaths while it ran alone, or
        Dask ``KilledWorker`` reports).
    """

    def __init__(self, message: str, task_id: int, attempts: int):
        super().__init__(message)
        self.task_id = task_id
        self.attempts = attempts



@dataclass
class TaskReport:
    """What :func:`run_tasks` did.

    Attributes
    ----------
    results : list
        One result per task, in task-id order.
    retried : int
        Number of task resubmissions after a worker process died.
    worker_deaths : int
        Number of times a worker process died (a pool broke or Dask reported
        a killed worker).
    retried_tasks : list of int
        Ids of the tasks that were resubmitted, in order, with repeats.
    seconds : float
        Wall-clock time of the whole run.
    """

    results: list[Any]
    retried: int = 0
    worker_deaths: int = 0
    retried_tasks: list[int] = field(default_factory=list)
    seconds: float = 0.0


def _shutdown(executor: Executor, cancel: bool) -> None:
    try:
        executor.shutdown(wait=True, cancel_futures=cancel)
    except TypeError:  # Dask's ClientExecutor.shutdown has no cancel_futures
        executor.shutdown(wait=True)


def _is_worker_death(exc: BaseException) -> bool:
    # A process pool reports BrokenProcessPool for every future it held; Dask
    # reports KilledWorker for the task whose worker died too often. Checked by
    # name so the core does not import distributed.
    return isinstance(exc, BrokenExecutor) or type(exc).__name__ == "KilledWorker"


class _Progress:
    def __init__(self, total: int, desc: str, progress: bool | None, unit: str = "task"):
        if progress is None:
            progress = bool(getattr(sys.stderr, "isatty", lambda: False)())
        self.bar = None
        if progress and total:
            from tqdm.auto import tqdm

            self.bar = tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, leave=True)

    def update(self, retried: int) -> None:
        if self.bar is not None:
            if retried:
                self.bar.set_postfix(retried=retried, refresh=False)
            self.bar.update(1)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def run_tasks(
    executor_factory: Executor | Callable[[], Executor],
    fn: Callable[[Any], Any],
    tasks: Iterable[Any],
    *,
    desc: str = "tasks",
    unit: str = "task",
    progress: bool | None = None,
    retries: int = 2,
    max_in_flight: int | None = None,
    on_result: Callable[[int, Any], None] | None = None,
) -> TaskReport:
    """Run ``fn(task)`` for every task on an executor; results in task-id order.

    Parameters
    ----------
    executor_factory : Executor or callable returning an Executor
        Where to run. With a factory (e.g. :class:`ExecutorFactory`), a process
        pool broken by a dying worker is replaced by a new one and the job
        goes on; the factory's executors are shut down at the end. With an
        executor instance (owned by the caller), a broken pool cannot be
        replaced and :class:`TaskFailed` is raised.
    fn : callable
        A picklable module-level function of one argument. It should return a
        path or a small summary, never a large array.
    tasks : iterable
        Task arguments; task id ``i`` is the position in this sequence.
    desc : str
        Label of the progress bar.
    unit : str
        What one task is, for the progress bar ("shard", "mission", ...).
    progress : bool or None
        Show a tqdm bar; None shows it only when stderr is a terminal.
    retries : int
        Extra attempts granted to a task whose worker dies while it runs.
    max_in_flight : int or None
        Bound on submitted but unfinished tasks (default: twice the workers).
        It bounds the work lost, and re-run, when a pool breaks.
    on_result : callable (task_id, result) or None
        Called in the caller's process as each task completes (in completion
        order), e.g. to record progress.

    Returns
    -------
    TaskReport

    Raises
    ------
    TaskFailed
        If a task's worker died ``retries + 1`` times while the task ran
        alone, or a caller-owned executor broke.
    Exception
        Whatever a task raised, unchanged, with a note naming the task.

    Notes
    -----
    A process pool that breaks fails *every* future it held, so the runner
    cannot tell which task killed the worker. It therefore reruns the tasks
    that were in flight one at a time ("quarantine"); a worker death while a
    task runs alone is charged to that task. A transient death (an OOM kill, a
    node lost) costs one resubmission per task in flight and is reported in
    :attr:`TaskReport.retried`; a task that always kills its worker fails
    after ``retries + 1`` lone attempts. Dask names the task whose worker died
    (``KilledWorker``, after its own ``allowed-failures`` retries), so that
    task is charged directly.
    """
    t0 = time.perf_counter()
    owned, max_in_flight = _check_run_args(executor_factory, retries, max_in_flight)
    task_list = list(tasks)
    run = _TaskRun(executor_factory, owned, fn, task_list, desc, retries, on_result)
    run.bar = _Progress(len(task_list), desc, progress, unit)
    try:
        return run.run(max_in_flight)
    finally:
        run.close()
        run.report.seconds = time.perf_counter() - t0


def _check_run_args(
    executor_factory: Any, retries: Any, max_in_flight: Any
) -> tuple[bool, int]:
    """Check :func:`run_tasks`'s arguments; return (factory owned, max_in_flight)."""
    check_scalar(retries, "retries", int, low=0)
    owned = not isinstance(executor_factory, Executor)
    if owned and not callable(executor_factory):
        raise TypeError(
            "executor_factory must be a concurrent.futures.Executor or a callable returning one; "
            f"got {type(executor_factory).__name__}"
        )
    if max_in_flight is None:
        workers = getattr(executor_factory, "max_workers", None) or getattr(
            executor_factory, "_max_workers", None
        )
        max_in_flight = 2 * int(workers) if workers else 2 * (os.cpu_count() or 1)
    check_scalar(max_in_flight, "max_in_flight", int, low=1)
    return owned, max_in_flight


class _TaskRun:
    """The state of one :func:`run_tasks` call: queues, futures in flight, lone deaths.

    Tasks wait in ``queue``; after a broken pool the suspects wait in
    ``quarantine`` and run one at a time (``isolated``), so a death is charged
    to the task that caused it (``lone_deaths``).
    """

    def __init__(
        self,
        factory: Executor | Callable[[], Executor],
        owned: bool,
        fn: Callable[[Any], Any],
        tasks: list[Any],
        desc: str,
        retries: int,
        on_result: Callable[[int, Any], None] | None,
    ):
        self.factory, self.owned, self.fn, self.tasks = factory, owned, fn, tasks
        self.n, self.desc, self.retries, self.on_result = len(tasks), desc, retries, on_result
        self.report = TaskReport(results=[None] * self.n)
        self.done_ids: set[int] = set()
        self.queue: deque[int] = deque(range(self.n))
        self.quarantine: deque[int] = deque()
        self.lone_deaths = [0] * self.n
        self.bar: _Progress | None = None
        self.executor: Executor | None = None
        self.in_flight: dict[Future, int] = {}
        self.isolated = False  # whether the single task in flight runs alone (quarantine)

    def submit(self, tid: int) -> None:
        """Submit task ``tid`` to the current executor."""
        self.in_flight[self.executor.submit(self.fn, self.tasks[tid])] = tid

    def finish(self, tid: int, result: Any) -> None:
        """Record task ``tid``'s result."""
        self.report.results[tid] = result
        self.done_ids.add(tid)
        if self.on_result is not None:
            self.on_result(tid, result)
        self.bar.update(self.report.retried)

    def resubmit_later(self, tid: int, alone: bool) -> None:
        """Queue task ``tid`` again, in quarantine when a pool broke under it."""
        (self.quarantine if alone else self.queue).appendleft(tid)
        self.report.retried += 1
        self.report.retried_tasks.append(tid)

    def run(self, max_in_flight: int) -> TaskReport:
        """Run every task; rebuild a broken pool (owned factory) and go on."""
        self.executor = self.factory() if self.owned else self.factory
        while len(self.done_ids) < self.n:
            if not self.in_flight:
                # After a broken pool, suspects run one at a time, so the next
                # death is charged to the task that caused it.
                self.isolated = bool(self.quarantine)
                if self.isolated:
                    self.submit(self.quarantine.pop())
            if not self.isolated:
                while self.queue and len(self.in_flight) < max_in_flight:
                    self.submit(self.queue.popleft())
            finished, _ = wait(list(self.in_flight), return_when=FIRST_COMPLETED)
            broken = False
            for future in sorted(finished, key=self.in_flight.__getitem__):
                tid = self.in_flight.pop(future)
                exc = future.exception()
                if exc is None:
                    self.finish(tid, future.result())
                else:
                    broken = self.failed(tid, exc) or broken
            if broken:
                self.rebuild()
        return self.report

    def failed(self, tid: int, exc: BaseException) -> bool:
        """Handle task ``tid``'s exception; return whether it broke the pool.

        Raises
        ------
        Exception
            The task's own exception (not a worker death), with a note.
        TaskFailed
            If the task's worker died more than ``retries`` times while it ran alone.
        """
        n, desc = self.n, self.desc
        if not _is_worker_death(exc):
            exc.add_note(f"raised by task {tid} of {n} in run_tasks({desc!r})")
            raise exc
        pool_broke = isinstance(exc, BrokenExecutor)
        if not pool_broke:
            self.report.worker_deaths += 1  # Dask: this task's worker died
        if self.isolated or not pool_broke:
            self.lone_deaths[tid] += 1
            if self.lone_deaths[tid] > self.retries:
                raise TaskFailed(
                    f"task {tid} of {n} in run_tasks({desc!r}) failed: its worker process "
                    f"died {self.lone_deaths[tid]} times while it ran "
                    f"(retries={self.retries}); last error: {type(exc).__name__}: {exc}",
                    task_id=tid,
                    attempts=self.lone_deaths[tid],
                ) from exc
        self.resubmit_later(tid, alone=pool_broke)
        return pool_broke

    def rebuild(self) -> None:
        """Drain a broken pool's futures and replace the pool (owned factories only)."""
        self.report.worker_deaths += 1
        # A broken pool fails every future it still holds; drain them.
        for future in sorted(self.in_flight, key=self.in_flight.__getitem__):
            tid = self.in_flight.pop(future)
            if future.done() and future.exception() is None:
                self.finish(tid, future.result())
            else:
                future.cancel()
                self.resubmit_later(tid, alone=True)
        if not self.owned:
            raise TaskFailed(
                f"the executor passed to run_tasks({self.desc!r}) broke (a worker process "
                "died) and cannot be replaced; pass an executor factory "
                "(gdbn.executors.executor_factory) to retry",
                task_id=self.report.retried_tasks[-1],
                attempts=1,
            )
        _shutdown(self.executor, cancel=True)
        self.executor = self.factory()
        self.isolated = False

    def close(self) -> None:
        """Close the bar, cancel what is still in flight, shut down an owned executor."""
        self.bar.close()
        if self.in_flight:
            for future in self.in_flight:
                future.cancel()
        if self.owned and self.executor is not None:
            _shutdown(self.executor, cancel=True)
