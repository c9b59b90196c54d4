"""Executors for the toolkit's batch jobs, and a task runner that survives dying workers.

This module owns how offline jobs (dataset generation, fitting, evaluation
sweeps) fan out over processes: a :class:`SequentialExecutor` for debugging, a
process pool with a fork-safe start method, and a Dask cluster through
``Client(address).get_executor()``, and the factories a job rebuilds a broken
pool from. :func:`run_tasks` (defined in :mod:`gdbn.tasks`, importable from
here) runs tasks on any of them and survives dying workers. It is
model-agnostic: it never imports the UAV domain, and it imports
torch only inside worker processes that already use it.
"""

from __future__ import annotations

import contextlib
import math
import multiprocessing
import os
import sys
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Executor, Future
from concurrent.futures.process import ProcessPoolExecutor
from typing import Any

from gdbn._checks import check_scalar
from gdbn.tasks import TaskFailed, TaskReport, _shutdown, run_tasks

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
    oversubscribe the machine; docs/design.md ("Scale") asks for one thread per task.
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
