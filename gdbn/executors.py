"""Executors for the toolkit's batch jobs, and a task runner that survives dying workers.

This module owns how offline jobs (dataset generation, fitting, evaluation
sweeps) fan out over processes: a :class:`SequentialExecutor` for debugging, a
process pool with a fork-safe start method, and a Dask cluster through
``Client(address).get_executor()``. :func:`run_tasks` submits tasks to any
:class:`concurrent.futures.Executor`, returns their results in task-id order,
shows a progress bar on a terminal, and, when a worker process dies, rebuilds
the pool and resubmits the unfinished tasks, counting and reporting every
retry. It is model-agnostic: it never imports the UAV domain, and it imports
torch only inside worker processes that already use it.
"""

from __future__ import annotations

import contextlib
import math
import multiprocessing
import os
import sys
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, BrokenExecutor, Executor, Future, wait
from concurrent.futures.process import ProcessPoolExecutor
from dataclasses import dataclass, field
from typing import Any

from gdbn._checks import check_scalar

__all__ = [
    "DEFAULT_START_METHOD",
    "ExecutorFactory",
    "SequentialExecutor",
    "TaskFailed",
    "TaskReport",
    "chunk_ranges",
    "executor_factory",
    "executor_from_options",
    "limit_threads",
    "run_tasks",
]

# fork would copy a parent whose torch/OpenMP thread pools may hold locks (a
# known deadlock); forkserver forks from a clean single-threaded server, which
# also lets us import the heavy modules once there ("preload") so a rebuilt
# pool starts in milliseconds. Measured on the 2-core box: 1.0 s to start two
# workers that import torch + pyarrow (spawn: 1.7 s).
DEFAULT_START_METHOD = (
    "forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else "spawn"
)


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


class SequentialExecutor(Executor):
    """A :class:`concurrent.futures.Executor` that runs every task inline, at submit time.

    Results and exceptions are delivered through ordinary futures, so code
    written for a process pool runs unchanged (and can be stepped through in a
    debugger). A task that kills its process kills the caller too.
    """

    def __init__(self) -> None:
        self._shutdown = False

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> Future:
        """Run ``fn(*args, **kwargs)`` now and return a completed future."""
        if self._shutdown:
            raise RuntimeError("cannot schedule new futures after shutdown")
        future: Future = Future()
        future.set_running_or_notify_cancel()
        try:
            result = fn(*args, **kwargs)
        except BaseException as exc:  # delivered through the future, like a pool would
            if isinstance(exc, KeyboardInterrupt | SystemExit):
                raise
            future.set_exception(exc)
        else:
            future.set_result(result)
        return future

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        """Refuse further submissions (there is never pending work)."""
        self._shutdown = True


def _set_single_thread_env() -> None:
    # BLAS/OpenMP read these at library load; a worker that has not imported
    # torch yet will then start with one thread.
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ[var] = "1"


def _worker_initializer() -> None:
    """Process-pool initializer: one compute thread per worker process.

    Two workers on two cores each running torch's default thread pool would
    oversubscribe the machine; DESIGN.md asks for one thread per task.
    """
    _set_single_thread_env()
    torch = sys.modules.get("torch")  # preloaded by the forkserver, or not at all
    if torch is not None:
        torch.set_num_threads(1)


@contextlib.contextmanager
def limit_threads(n_threads: int = 1) -> Iterator[None]:
    """Run a block with torch limited to ``n_threads`` intra-op threads, then restore.

    Task functions wrap their body in this, so a task gets one thread on every
    executor (process pool, Dask worker, or inline under
    :class:`SequentialExecutor`, where restoring the caller's setting matters).
    Torch is only touched if it is already imported.

    Parameters
    ----------
    n_threads : int
        Threads for the block.
    """
    torch = sys.modules.get("torch")
    if torch is None:
        yield
        return
    previous = torch.get_num_threads()
    torch.set_num_threads(n_threads)
    try:
        yield
    finally:
        torch.set_num_threads(previous)


class ExecutorFactory:
    """A callable that makes a fresh executor each time it is called.

    :func:`run_tasks` calls it again after a process pool breaks (a worker
    died), so the job can go on. Use it as a context manager: leaving the
    block closes the Dask client if one was opened.

    Parameters
    ----------
    workers : int or None
        0 or 1: :class:`SequentialExecutor`. ``W > 1``: a process pool of
        ``W`` workers. None: ``os.cpu_count()`` workers (sequential on one core).
    scheduler : str or None
        Address of a Dask scheduler (``tcp://host:8786``); overrides ``workers``.
    start_method : str
        Multiprocessing start method of the process pool.
    preload : sequence of str
        Modules the forkserver imports once, so every (re)started worker
        inherits them already imported (ignored by other start methods).
    """

    def __init__(
        self,
        workers: int | None = None,
        scheduler: str | None = None,
        *,
        start_method: str = DEFAULT_START_METHOD,
        preload: Sequence[str] = (),
    ):
        if workers is not None:
            check_scalar(workers, "workers", int, low=0)
        if scheduler is not None and not isinstance(scheduler, str):
            raise TypeError(f"scheduler must be an address string; got {scheduler!r}")
        if start_method not in multiprocessing.get_all_start_methods():
            raise ValueError(
                f"start_method must be one of {multiprocessing.get_all_start_methods()}; "
                f"got {start_method!r}"
            )
        self.workers = workers if workers is not None else (os.cpu_count() or 1)
        self.scheduler = scheduler
        self.start_method = start_method
        self.preload = tuple(preload)
        self._client = None

    @property
    def kind(self) -> str:
        """``"dask"``, ``"process"`` or ``"sequential"``."""
        if self.scheduler is not None:
            return "dask"
        return "process" if self.workers > 1 else "sequential"

    @property
    def max_workers(self) -> int:
        """Parallelism used to bound the number of tasks in flight."""
        if self.kind == "dask":
            client = self._dask_client()
            n = sum(w.get("nthreads", 1) for w in client.scheduler_info()["workers"].values())
            return max(1, n)
        return max(1, self.workers)

    def _dask_client(self):
        if self._client is None:
            try:
                from distributed import Client
            except ImportError as exc:
                raise ImportError(
                    "running on a Dask cluster (--scheduler) needs the optional Dask extra: "
                    "pip install 'gdbn[dask]'"
                ) from exc
            try:
                self._client = Client(self.scheduler, set_as_default=False)
            except OSError as exc:
                raise ConnectionError(
                    f"cannot connect to the Dask scheduler at {self.scheduler!r}: {exc}"
                ) from exc
        return self._client

    def __call__(self) -> Executor:
        """Return a new executor of the configured kind."""
        if self.kind == "dask":
            return self._dask_client().get_executor()
        if self.kind == "sequential":
            return SequentialExecutor()
        ctx = multiprocessing.get_context(self.start_method)
        if self.start_method == "forkserver" and self.preload:
            # Only takes effect when the (process-wide) forkserver first starts.
            ctx.set_forkserver_preload(list(self.preload))
        return ProcessPoolExecutor(
            max_workers=self.workers, mp_context=ctx, initializer=_worker_initializer
        )

    def close(self) -> None:
        """Close the Dask client, if one was opened."""
        if self._client is not None:
            self._client.close()
            self._client = None

    def __enter__(self) -> ExecutorFactory:
        return self

    def __exit__(self, *exc_info: Any) -> None:
        self.close()

    def __repr__(self) -> str:
        if self.kind == "dask":
            return f"ExecutorFactory(scheduler={self.scheduler!r})"
        return f"ExecutorFactory(workers={self.workers}, start_method={self.start_method!r})"


def executor_factory(
    workers: int | None = None,
    scheduler: str | None = None,
    *,
    preload: Sequence[str] = (),
) -> ExecutorFactory:
    """Build an :class:`ExecutorFactory` from command-line style options.

    Parameters
    ----------
    workers : int or None
        0/1 sequential, ``W > 1`` a process pool, None all cores.
    scheduler : str or None
        Dask scheduler address; when given, ``workers`` is ignored.
    preload : sequence of str
        Modules the forkserver imports once for all workers.
    """
    return ExecutorFactory(workers, scheduler, preload=preload)


@contextlib.contextmanager
def executor_from_options(
    workers: int | None = None,
    scheduler: str | None = None,
    *,
    preload: Sequence[str] = (),
) -> Iterator[Executor]:
    """Yield one executor chosen from command-line style options, and shut it down after.

    ``workers`` 0 or 1 gives a :class:`SequentialExecutor`, ``W > 1`` a process
    pool (forkserver start method), and a ``scheduler`` address a Dask
    ``Client(address).get_executor()``. To let :func:`run_tasks` rebuild a
    pool whose worker died, pass it an :func:`executor_factory` instead.

    Raises
    ------
    ImportError
        If ``scheduler`` is given and Dask is not installed (names the
        ``gdbn[dask]`` extra).
    """
    with ExecutorFactory(workers, scheduler, preload=preload) as factory:
        executor = factory()
        try:
            yield executor
        finally:
            _shutdown(executor, cancel=True)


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
    check_scalar(retries, "retries", int, low=0)
    task_list = list(tasks)
    n = len(task_list)
    t0 = time.perf_counter()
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

    report = TaskReport(results=[None] * n)
    done_ids: set[int] = set()
    queue: deque[int] = deque(range(n))
    quarantine: deque[int] = deque()
    lone_deaths = [0] * n
    bar = _Progress(n, desc, progress, unit)
    executor: Executor | None = None
    in_flight: dict[Future, int] = {}
    isolated = False  # whether the single task in flight runs alone (quarantine)

    def submit(executor: Executor, tid: int) -> None:
        in_flight[executor.submit(fn, task_list[tid])] = tid

    def finish(tid: int, result: Any) -> None:
        report.results[tid] = result
        done_ids.add(tid)
        if on_result is not None:
            on_result(tid, result)
        bar.update(report.retried)

    def resubmit_later(tid: int, alone: bool) -> None:
        (quarantine if alone else queue).appendleft(tid)
        report.retried += 1
        report.retried_tasks.append(tid)

    try:
        executor = executor_factory() if owned else executor_factory
        while len(done_ids) < n:
            if not in_flight:
                # After a broken pool, suspects run one at a time, so the next
                # death is charged to the task that caused it.
                isolated = bool(quarantine)
                if isolated:
                    submit(executor, quarantine.pop())
            if not isolated:
                while queue and len(in_flight) < max_in_flight:
                    submit(executor, queue.popleft())
            finished, _ = wait(list(in_flight), return_when=FIRST_COMPLETED)
            broken = False
            for future in sorted(finished, key=in_flight.__getitem__):
                tid = in_flight.pop(future)
                exc = future.exception()
                if exc is None:
                    finish(tid, future.result())
                    continue
                if not _is_worker_death(exc):
                    exc.add_note(f"raised by task {tid} of {n} in run_tasks({desc!r})")
                    raise exc
                pool_broke = isinstance(exc, BrokenExecutor)
                broken = broken or pool_broke
                if not pool_broke:
                    report.worker_deaths += 1  # Dask: this task's worker died
                if isolated or not pool_broke:
                    lone_deaths[tid] += 1
                    if lone_deaths[tid] > retries:
                        raise TaskFailed(
                            f"task {tid} of {n} in run_tasks({desc!r}) failed: its worker process "
                            f"died {lone_deaths[tid]} times while it ran "
                            f"(retries={retries}); last error: {type(exc).__name__}: {exc}",
                            task_id=tid,
                            attempts=lone_deaths[tid],
                        ) from exc
                resubmit_later(tid, alone=pool_broke)
            if broken:
                report.worker_deaths += 1
                # A broken pool fails every future it still holds; drain them.
                for future in sorted(in_flight, key=in_flight.__getitem__):
                    tid = in_flight.pop(future)
                    if future.done() and future.exception() is None:
                        finish(tid, future.result())
                    else:
                        future.cancel()
                        resubmit_later(tid, alone=True)
                if not owned:
                    raise TaskFailed(
                        f"the executor passed to run_tasks({desc!r}) broke (a worker process "
                        "died) and cannot be replaced; pass an executor factory "
                        "(gdbn.executors.executor_factory) to retry",
                        task_id=report.retried_tasks[-1],
                        attempts=1,
                    )
                _shutdown(executor, cancel=True)
                executor = executor_factory()
                isolated = False
        return report
    finally:
        bar.close()
        if in_flight:
            for future in in_flight:
                future.cancel()
        if owned and executor is not None:
            _shutdown(executor, cancel=True)
        report.seconds = time.perf_counter() - t0


def chunk_ranges(n_items: int, chunk_size: int) -> list[tuple[int, int]]:
    """Split ``range(n_items)`` into consecutive half-open ``(start, stop)`` chunks.

    Parameters
    ----------
    n_items : int
    chunk_size : int
        Items per chunk; the last chunk may be shorter.

    Returns
    -------
    list of tuple of int
        ``ceil(n_items / chunk_size)`` ranges.
    """
    check_scalar(n_items, "n_items", int, low=0)
    check_scalar(chunk_size, "chunk_size", int, low=1)
    return [
        (i * chunk_size, min(n_items, (i + 1) * chunk_size))
        for i in range(math.ceil(n_items / chunk_size))
    ]
