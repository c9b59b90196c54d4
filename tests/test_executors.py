"""The executor layer: sequential vs process pool, dying workers, retries, options."""

from __future__ import annotations

import os
import textwrap
from concurrent.futures import ProcessPoolExecutor

import pytest

from gdbn.executors import (
    ExecutorFactory,
    SequentialExecutor,
    TaskFailed,
    chunk_ranges,
    executor_factory,
    executor_from_options,
    limit_threads,
    run_tasks,
)

# Worker processes unpickle task functions by module name, and a test module
# imported by pytest's importlib mode is not importable by name there. The
# helpers therefore live in a small module written to a temporary directory
# that is put on sys.path (forkserver/spawn children inherit sys.path).
HELPERS = textwrap.dedent(
    """
    import os

    def square(x):
        return x * x

    def threads(_):
        import torch
        return torch.get_num_threads()

    def die_once(arg):
        # Kill this worker process the first time task `victim` runs.
        i, victim, marker = arg
        if i == victim and not os.path.exists(marker):
            open(marker, "w").close()
            os._exit(13)
        return i

    def die_always(arg):
        i, victim = arg
        if i == victim:
            os._exit(13)
        return i

    def boom(i):
        if i == 2:
            raise ValueError(f"bad task {i}")
        return i
    """
)


@pytest.fixture
def helpers(tmp_path, monkeypatch):
    path = tmp_path / "helpers_mod"
    path.mkdir()
    (path / "gdbn_test_task_helpers.py").write_text(HELPERS)
    monkeypatch.syspath_prepend(str(path))
    import importlib

    mod = importlib.import_module("gdbn_test_task_helpers")
    yield mod


def test_sequential_executor_runs_inline_and_delivers_exceptions():
    ex = SequentialExecutor()
    assert ex.submit(pow, 2, 5).result() == 32
    fut = ex.submit(int, "x")
    assert isinstance(fut.exception(), ValueError)
    ex.shutdown()
    with pytest.raises(RuntimeError, match="after shutdown"):
        ex.submit(pow, 1, 1)


def test_sequential_equals_process_pool(helpers):
    tasks = list(range(7))
    seq = run_tasks(ExecutorFactory(workers=1), helpers.square, tasks, progress=False)
    with ExecutorFactory(workers=2) as factory:
        pool = run_tasks(factory, helpers.square, tasks, progress=False)
    assert seq.results == pool.results == [t * t for t in tasks]
    assert seq.retried == pool.retried == 0


def test_executor_instance_and_task_order(helpers):
    with executor_from_options(workers=2) as ex:
        assert isinstance(ex, ProcessPoolExecutor)
        report = run_tasks(ex, helpers.square, range(10), max_in_flight=3, progress=False)
    assert report.results == [i * i for i in range(10)]
    with executor_from_options(workers=0) as ex:
        assert isinstance(ex, SequentialExecutor)


def test_process_workers_run_one_torch_thread(helpers):
    with ExecutorFactory(workers=2) as factory:
        report = run_tasks(factory, helpers.threads, range(2), progress=False)
    assert report.results == [1, 1]


def test_limit_threads_restores_callers_setting():
    import torch

    before = torch.get_num_threads()
    with limit_threads(1):
        assert torch.get_num_threads() == 1
    assert torch.get_num_threads() == before


def test_dying_worker_is_retried_and_reported(helpers, tmp_path):
    marker = str(tmp_path / "died")
    tasks = [(i, 3, marker) for i in range(8)]
    with ExecutorFactory(workers=2) as factory:
        report = run_tasks(factory, helpers.die_once, tasks, progress=False)
    assert os.path.exists(marker)
    assert report.results == list(range(8))
    assert report.worker_deaths == 1
    assert report.retried >= 1 and 3 in report.retried_tasks


def test_exhausted_retries_raise_task_failed_naming_the_task(helpers):
    tasks = [(i, 2) for i in range(5)]
    with ExecutorFactory(workers=2) as factory:
        with pytest.raises(TaskFailed, match=r"task 2 of 5 .* died 2 times") as info:
            run_tasks(factory, helpers.die_always, tasks, retries=1, progress=False)
    assert info.value.task_id == 2


def test_caller_owned_pool_that_breaks_raises_task_failed(helpers):
    with executor_from_options(workers=2) as ex:
        with pytest.raises(TaskFailed, match="cannot be replaced"):
            run_tasks(ex, helpers.die_always, [(i, 0) for i in range(3)], progress=False)


def test_task_exception_propagates_unchanged_with_a_note(helpers):
    with pytest.raises(ValueError, match="bad task 2") as info:
        run_tasks(SequentialExecutor(), helpers.boom, range(4), progress=False)
    assert any("task 2 of 4" in note for note in info.value.__notes__)


def test_on_result_and_progress_flag(helpers, capsys):
    seen = []
    report = run_tasks(
        executor_factory(workers=1),
        helpers.square,
        range(3),
        progress=True,
        desc="squares",
        on_result=lambda tid, r: seen.append((tid, r)),
    )
    assert sorted(seen) == [(0, 0), (1, 1), (2, 4)]
    assert report.results == [0, 1, 4]
    assert "squares" in capsys.readouterr().err


def test_option_errors():
    with pytest.raises(ValueError, match="workers must be in"):
        ExecutorFactory(workers=-1)
    with pytest.raises(TypeError, match="scheduler must be an address"):
        ExecutorFactory(scheduler=8786)
    with pytest.raises(TypeError, match="executor_factory must be"):
        run_tasks(42, abs, [1])
    assert ExecutorFactory(workers=1).kind == "sequential"
    assert ExecutorFactory(workers=3).kind == "process"
    assert ExecutorFactory(scheduler="tcp://127.0.0.1:1").kind == "dask"


def test_missing_dask_names_the_extra(monkeypatch):
    import builtins

    real_import = builtins.__import__

    def no_dask(name, *args, **kwargs):
        if name.split(".")[0] in ("distributed", "dask"):
            raise ImportError(f"No module named {name!r}")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_dask)
    with pytest.raises(ImportError, match=r"gdbn\[dask\]"):
        ExecutorFactory(scheduler="tcp://127.0.0.1:1")()


def test_chunk_ranges():
    assert chunk_ranges(7, 3) == [(0, 3), (3, 6), (6, 7)]
    assert chunk_ranges(0, 3) == []
