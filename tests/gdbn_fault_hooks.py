"""Fault hooks run inside dataset-generation worker processes (see tests/test_reliability.py).

Worker processes unpickle a pool's initializer by module name, and a test module
imported by pytest's importlib mode is not importable by name there; this helper
is, once the test puts ``tests/`` on ``sys.path`` (forkserver and spawn children
receive the parent's ``sys.path``). It is not a test module (no ``test_`` prefix).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path


def die_writing_shard(victim_name: str, marker: str) -> None:
    """Process-pool initializer: the first write of ``missions/<victim_name>`` kills the worker.

    The dying worker has already written the shard's steps file and half of
    the missions file's temporary copy, as a power cut or an OOM kill mid-write
    would leave them. ``marker`` is created with ``O_EXCL`` before dying, so
    exactly one attempt dies whichever worker (or rebuilt pool) runs the shard.
    Otherwise the worker is set up like a regular one (one compute thread).
    """
    import gdbn.datasets.generate as gen
    from gdbn.executors import _worker_initializer

    _worker_initializer()
    real_write = gen._atomic_write_bytes

    def write_or_die(path: Path, data: bytes) -> None:
        path = Path(path)
        if path.parent.name == "missions" and path.name == victim_name:
            try:
                fd = os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
            except FileExistsError:
                return real_write(path, data)  # the retry: write normally
            os.close(fd)
            fd, _ = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
            os.write(fd, data[: len(data) // 2])
            os._exit(1)
        return real_write(path, data)

    # _shard_task looks the writer up as a module global at call time.
    gen._atomic_write_bytes = write_or_die


def die_flying(victim_id: str, marker: str) -> None:
    """Process-pool initializer: the first attempt at flight ``victim_id`` kills its worker.

    ``victim_id`` is a flight id of :func:`gdbn.inference.evaluation.plan_tasks`
    (``"<point>/<seed>-<policy>"``); ``marker`` makes it happen exactly once.
    """
    import gdbn.inference.evaluation as ev
    from gdbn.executors import _worker_initializer

    _worker_initializer()
    real_scenario_of = ev._scenario_of

    def scenario_or_die(task: dict):
        if task["id"] == victim_id:
            try:
                fd = os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
            except FileExistsError:
                return real_scenario_of(task)  # the retry flies normally
            os.close(fd)
            os._exit(1)
        return real_scenario_of(task)

    # _fly_task looks the scenario builder up as a module global at call time.
    ev._scenario_of = scenario_or_die
