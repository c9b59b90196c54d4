"""Writing the demonstration datasets D0/D1: seeded missions, expert, channel, Parquet shards.

This module owns the batch job behind ``gdbn generate``: for each of K
missions it draws a scenario of the paper's setup from a per-mission seed,
runs the expert under both hypotheses (H0 nominal, H1 jammed), evaluates the
channel along both trajectories, and writes the ``missions`` and ``steps``
tables (layout and columns: :mod:`gdbn.datasets.storage`) as sharded Parquet
plus ``manifest.json``. Shards are independent tasks on any
:class:`concurrent.futures.Executor` (process pool, sequential, Dask).

Guarantees:

- Determinism: mission ``i`` depends only on ``(seed, i)`` (its seed is child
  ``i`` of ``numpy.random.SeedSequence(seed)``), never on the executor, the
  number of workers or the order of completion; Parquet files carry no
  timestamps, so the same config on the same platform and library versions
  gives byte-identical files. A dataset of K missions is a prefix of one of
  more missions with the same seed (at equal shard size).
- Crash safety and resume: a shard is written to a temporary name in its
  directory and renamed, so a killed job never leaves a half-written shard;
  every shard carries its config fingerprint in its Parquet metadata, and a
  rerun of the same command skips the shards that are already complete. The
  manifest is written last, atomically; a directory without one is an
  unfinished dataset.
- A rerun with a different config into the same directory is refused.

On a Dask cluster the workers write the shards themselves: the output
directory must be on a filesystem every worker can write.
"""

from __future__ import annotations

import argparse
import hashlib
import inspect
import json
import logging
import numbers
import os
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gdbn._checks import check_scalar
from gdbn.datasets.shards import (
    MISSIONS_SCHEMA,
    STEPS_SCHEMA,
    _parquet_bytes,
    mission_seed,
    shard_tables,
)
from gdbn.datasets.storage import (
    DATASET_SCHEMA,
    MANIFEST_NAME,
    TABLES,
    DatasetError,
    DatasetWriteError,
    shard_name,
)
from gdbn.datasets.world import World, load_world
from gdbn.datasets.writer import (
    _atomic_write_bytes,
    _check_output_dir,
    _existing_shard,
    _make_output_dirs,
    _manifest,
    _remove_empty_dirs,
    _unlink_quietly,
    _versions,
)
from gdbn.executors import ExecutorFactory, limit_threads, run_tasks

__all__ = [
    "DEFAULT_SHARD_SIZE",
    "MISSIONS_SCHEMA",
    "STEPS_SCHEMA",
    "DatasetError",
    "DatasetWriteError",
    "GenerateReport",
    "generate",
    "generate_dataset",
    "mission_seed",
    "shard_tables",
]

log = logging.getLogger(__name__)

# 25 missions (N = 10) are ~165k step rows, ~6 MB of Parquet and ~0.5-1 s of
# work: small enough to bound memory per task and the work lost to a kill,
# large enough that per-task overhead is negligible and 1000 missions still
# give 40 tasks to balance over the workers.
DEFAULT_SHARD_SIZE = 25
MAX_MISSIONS = 10_000_000
# The worker modules the forkserver imports once for every worker process.
_PRELOAD = ("gdbn.datasets.generate",)


# ---------------------------------------------------------------------------
# Config


def _scenario_defaults() -> dict[str, Any]:
    from gdbn.datasets.generator import random_scenario

    params = inspect.signature(random_scenario).parameters
    return {
        name: p.default
        for name, p in params.items()
        # the world is recorded on its own (config["world"]), never as an option
        if p.kind is inspect.Parameter.KEYWORD_ONLY and name not in ("name", "world")
    }


def _jsonable(value: Any) -> Any:
    return json.loads(json.dumps(value))


def _make_config(
    missions: int,
    regions: int | None,
    jammers: int | None,
    seed: int,
    shard_size: int,
    scenario_options: dict[str, Any] | None,
    world: World | None = None,
) -> dict[str, Any]:
    """Return the generation config recorded in the manifest and in every shard.

    A world other than the paper's is recorded as ``config["world"]`` (with
    its counts set to ``regions`` and ``jammers``) in place of the scenario
    options; the paper's world, and no world, give the config of before
    worlds existed, so their datasets are byte-identical.
    """
    from gdbn.datasets.world import PAPER_WORLD

    integer = numbers.Integral
    base = PAPER_WORLD if world is None else world
    regions = base.targets.count if regions is None else regions
    jammers = base.jammers.count if jammers is None else jammers
    missions = int(check_scalar(missions, "missions", integer, low=1, high=MAX_MISSIONS))
    regions = int(check_scalar(regions, "regions", integer, low=1, high=200))
    jammers = int(check_scalar(jammers, "jammers", integer, low=0, high=50))
    seed = int(check_scalar(seed, "seed", integer, low=0, high=2**63 - 1))
    shard_size = int(check_scalar(shard_size, "shard_size", integer, low=1))
    config: dict[str, Any] = {
        "missions": missions,
        "regions": regions,
        "jammers": jammers,
        "seed": seed,
        "shard_size": shard_size,
        "hypotheses": [0, 1],
    }
    if world is not None and scenario_options:
        raise ValueError(
            f"scenario_options: give either a world or scenario options, not both (the world "
            f"holds them), got options {sorted(scenario_options)}"
        )
    if world is not None and not world.is_paper_world():
        config["world"] = world.with_counts(regions, jammers).to_dict()
        return config
    config["scenario"] = _scenario_options(scenario_options)
    return config


def _scenario_options(scenario_options: dict[str, Any] | None) -> dict[str, Any]:
    """Return the keyword options of ``random_scenario`` as JSON, defaults filled in."""
    defaults = _scenario_defaults()
    options = dict(scenario_options or {})
    unknown = sorted(set(options) - set(defaults))
    if unknown:
        raise ValueError(
            f"scenario_options: unknown option(s) {unknown}; expected some of {sorted(defaults)}"
        )
    try:
        return _jsonable({**defaults, **options})
    except TypeError as exc:
        raise ValueError(f"scenario_options must be JSON-compatible: {exc}") from None


def _fingerprint(config: dict[str, Any]) -> str:
    canon = json.dumps({"dataset_schema": DATASET_SCHEMA, **config}, sort_keys=True)
    return hashlib.sha256(canon.encode()).hexdigest()



# ---------------------------------------------------------------------------
# Tasks


def _shard_task(task: dict[str, Any]) -> dict[str, Any]:
    """Generate and write one shard; return its small summary (paths, rows, sha256, timings)."""
    with limit_threads(1):
        t0 = time.perf_counter()
        config, index = task["config"], task["index"]
        root = Path(task["out_dir"])
        timings: dict[str, float] = {}
        missions, steps = shard_tables(config, task["start"], task["stop"], timings)
        t1 = time.perf_counter()
        common = {
            "dataset_schema": str(DATASET_SCHEMA),
            "config_sha256": task["fingerprint"],
            "config": json.dumps(config, sort_keys=True),
            "shard": str(index),
            "mission_start": str(task["start"]),
            "mission_stop": str(task["stop"]),
            "versions": json.dumps(_versions(), sort_keys=True),
        }
        steps_bytes = _parquet_bytes(steps, {**common, "table": "steps"})
        steps_sha = hashlib.sha256(steps_bytes).hexdigest()
        name = shard_name(index)
        _atomic_write_bytes(root / "steps" / name, steps_bytes)
        # The missions file is written second and records the steps file's
        # rows and checksum: its presence marks the shard complete.
        missions_bytes = _parquet_bytes(
            missions,
            {
                **common,
                "table": "missions",
                "steps_rows": str(steps.num_rows),
                "steps_sha256": steps_sha,
                "steps_bytes": str(len(steps_bytes)),
            },
        )
        _atomic_write_bytes(root / "missions" / name, missions_bytes)
        timings["write_s"] = time.perf_counter() - t1
        timings["task_s"] = time.perf_counter() - t0
        return {
            "index": index,
            "missions": {
                "path": f"missions/{name}",
                "rows": missions.num_rows,
                "bytes": len(missions_bytes),
                "sha256": hashlib.sha256(missions_bytes).hexdigest(),
            },
            "steps": {
                "path": f"steps/{name}",
                "rows": steps.num_rows,
                "bytes": len(steps_bytes),
                "sha256": steps_sha,
            },
            "steps_by_hypothesis": [
                int(v) for v in np.bincount(steps.column("hypothesis").to_numpy(), minlength=2)
            ],
            "timings": timings,
        }



@dataclass
class GenerateReport:
    """What one :func:`generate` call did.

    Attributes
    ----------
    out_dir : Path
    shards : int
        Shards in the dataset.
    written : int
        Shards generated by this call.
    skipped : int
        Shards found complete and kept (resume).
    retried : int
        Task resubmissions after a worker process died.
    worker_deaths : int
    seconds : float
        Wall-clock time of the call.
    timings : dict of str to float
        Seconds summed over this call's tasks: ``scenario_s``, ``expert_s``,
        ``channel_s``, ``tables_s``, ``write_s``, ``task_s``.
    """

    out_dir: Path
    shards: int
    written: int
    skipped: int
    retried: int = 0
    worker_deaths: int = 0
    seconds: float = 0.0
    timings: dict[str, float] = field(default_factory=dict)

    def summary(self) -> str:
        """One line: shards, directory, written and kept, seconds."""
        return (
            f"{self.shards} shard(s) in '{self.out_dir}' ({self.written} written, "
            f"{self.skipped} kept) in {self.seconds:.1f} s"
        )


def generate(
    out_dir: str | os.PathLike[str],
    *,
    missions: int,
    regions: int | None = None,
    jammers: int | None = None,
    seed: int,
    shard_size: int = DEFAULT_SHARD_SIZE,
    workers: int | None = None,
    scheduler: str | None = None,
    executor: Executor | Callable[[], Executor] | None = None,
    progress: bool | None = None,
    retries: int = 2,
    scenario_options: dict[str, Any] | None = None,
    world: World | None = None,
) -> GenerateReport:
    """Generate (or resume) a demonstration dataset and report what was done.

    Parameters are those of :func:`generate_dataset`.

    Returns
    -------
    GenerateReport
    """
    t0 = time.perf_counter()
    config = _make_config(missions, regions, jammers, seed, shard_size, scenario_options, world)
    fingerprint = _fingerprint(config)
    root = Path(out_dir)
    _check_output_dir(root, fingerprint)
    ranges, done, todo = _plan_shards(root, config, fingerprint)
    retried = deaths = 0
    timings: dict[str, float] = {}
    if todo:
        report = _run_shards(root, todo, executor, workers, scheduler, progress, retries)
        retried, deaths = report.retried, report.worker_deaths
        for summary in report.results:
            done[summary["index"]] = summary
            for k, v in summary["timings"].items():
                timings[k] = timings.get(k, 0.0) + v
        if retried:
            log.warning(
                "generate: %d worker process death(s); %d shard task(s) were resubmitted",
                deaths,
                retried,
            )
    _write_manifest(root, config, fingerprint, [done[index] for index, _, _ in ranges])
    return GenerateReport(
        out_dir=root,
        shards=len(ranges),
        written=len(todo),
        skipped=len(ranges) - len(todo),
        retried=retried,
        worker_deaths=deaths,
        seconds=time.perf_counter() - t0,
        timings=timings,
    )


def _run_shards(
    root: Path,
    todo: list[dict[str, Any]],
    executor: Executor | Callable[[], Executor] | None,
    workers: int | None,
    scheduler: str | None,
    progress: bool | None,
    retries: int,
):
    """Run the shard tasks ``todo``; return their :class:`~gdbn.executors.TaskReport`.

    The output folders are created only once the executor is reachable (a
    Dask client connects first), and the ones this call created are removed
    again if the job fails before writing into them: a failed job leaves no
    empty folders behind.
    """
    if executor is None:
        executor = ExecutorFactory(workers, scheduler, preload=_PRELOAD)
    own = isinstance(executor, ExecutorFactory)  # a factory's Dask client is closed here
    created: list[Path] = []
    try:
        if own:
            # connects to the Dask scheduler (ConnectionError if unreachable)
            executor.max_workers  # noqa: B018
        created = _make_output_dirs(root)
        return run_tasks(
            executor,
            _shard_task,
            todo,
            desc="generate",
            unit="shard",
            progress=progress,
            retries=retries,
        )
    except BaseException:
        _remove_empty_dirs(created)
        raise
    finally:
        if own:
            executor.close()


def _plan_shards(
    root: Path, config: dict[str, Any], fingerprint: str
) -> tuple[list[tuple[int, int, int]], dict[int, dict], list[dict[str, Any]]]:
    """Split the missions into shards; find those already complete (resume).

    Returns
    -------
    ranges : list of (index, start, stop)
        Every shard of the dataset.
    done : dict of int to dict
        Summaries of the complete shards, by index.
    todo : list of dict
        The tasks of :func:`_shard_task` for the others.
    """
    missions, shard_size = config["missions"], config["shard_size"]
    ranges = [
        (i, a, min(a + shard_size, missions)) for i, a in enumerate(range(0, missions, shard_size))
    ]
    done: dict[int, dict] = {}
    versions = json.dumps(_versions(), sort_keys=True)
    for index, a, b in ranges:
        existing = _existing_shard(root, index, a, b, fingerprint, versions)
        if existing is not None:
            done[index] = existing
    todo = [
        {
            "out_dir": str(root.resolve()),
            "config": config,
            "fingerprint": fingerprint,
            "index": index,
            "start": a,
            "stop": b,
        }
        for index, a, b in ranges
        if index not in done
    ]
    if done:
        log.info("generate: %d of %d shard(s) already complete", len(done), len(ranges))
    return ranges, done, todo


def _write_manifest(
    root: Path, config: dict[str, Any], fingerprint: str, shards: list[dict]
) -> None:
    """Remove a killed run's temporary files, then write the manifest last, atomically."""
    for table in TABLES:
        # Leftovers of a killed run; nothing of ours is writing any more.
        for stale in (root / table).glob(".part-*.tmp"):
            _unlink_quietly(stale)
    manifest = _manifest(config, fingerprint, shards)
    text = json.dumps(manifest, indent=2, sort_keys=False) + "\n"
    _atomic_write_bytes(root / MANIFEST_NAME, text.encode("utf-8"))


def generate_dataset(
    out_dir: str | os.PathLike[str],
    *,
    missions: int,
    regions: int | None = None,
    jammers: int | None = None,
    seed: int,
    shard_size: int = DEFAULT_SHARD_SIZE,
    workers: int | None = None,
    scheduler: str | None = None,
    executor: Executor | Callable[[], Executor] | None = None,
    progress: bool | None = None,
    retries: int = 2,
    scenario_options: dict[str, Any] | None = None,
    world: World | None = None,
) -> Path:
    """Write the demonstration datasets D0/D1 (both hypotheses of K missions) to ``out_dir``.

    Rerunning the same call resumes an interrupted job: complete shards are
    kept, missing ones generated, and the manifest written last.

    Parameters
    ----------
    out_dir : path-like
        Dataset directory (created if needed).
    missions : int
        Number of missions K.
    regions : int or None
        Target regions per mission N; None: the world's ``targets.count``
        (10 in the paper's world).
    jammers : int or None
        Jammers per mission J (a crowded layout may place fewer; see
        :func:`gdbn.datasets.generator.random_scenario`); None: the world's
        ``jammers.count`` (3 in the paper's world).
    seed : int
        Dataset seed; mission ``i`` uses child ``i`` of ``SeedSequence(seed)``.
    shard_size : int
        Missions per shard (one task each).
    workers : int or None
        0/1: in this process; ``W > 1``: a pool of ``W`` processes; None: one per core.
    scheduler : str or None
        Dask scheduler address; the job runs on that cluster (needs the
        ``gdbn[dask]`` extra and an ``out_dir`` all workers can write).
    executor : Executor or callable returning one, optional
        Overrides ``workers`` and ``scheduler``.
    progress : bool or None
        Progress bar; None shows it when stderr is a terminal.
    retries : int
        Extra attempts for a shard whose worker process dies.
    scenario_options : dict, optional
        Keyword options of :func:`~gdbn.datasets.generator.random_scenario`
        (``jitter_m``, ``power_choices_w``, ...); recorded in the manifest.
        Not with ``world``.
    world : World, optional
        The world the missions are drawn from (:mod:`gdbn.datasets.world`);
        None: the paper's. A world other than the paper's is recorded in the
        manifest's ``config["world"]`` (and so in every model trained on the
        dataset); the paper's world gives the same bytes as None.

    Returns
    -------
    Path
        ``out_dir``.

    Raises
    ------
    DatasetError
        If ``out_dir`` holds a dataset of another configuration.
    DatasetWriteError
        If ``out_dir`` cannot be written (read-only, disk full, not a directory).
    gdbn.executors.TaskFailed
        If a shard's worker process died more than ``retries + 1`` times.
    """
    report = generate(
        out_dir, missions=missions, regions=regions, jammers=jammers, seed=seed,
        shard_size=shard_size, workers=workers, scheduler=scheduler, executor=executor,
        progress=progress, retries=retries, scenario_options=scenario_options, world=world,
    )
    log.info("generate: %s", report.summary())
    return report.out_dir


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry: ``python -m gdbn.datasets.generate --missions K ... --out DIR``."""
    parser = argparse.ArgumentParser(
        prog="python -m gdbn.datasets.generate",
        description="Write the demonstration datasets D0/D1 (sharded Parquet + manifest.json).",
    )
    parser.add_argument("--missions", type=int, required=True, help="number of missions K")
    parser.add_argument("--regions", type=int, default=None, help="regions per mission N")
    parser.add_argument("--jammers", type=int, default=None, help="jammers per mission J")
    parser.add_argument("--world", default=None, help="world file (default: the paper's)")
    parser.add_argument("--seed", type=int, default=0, help="dataset seed")
    parser.add_argument("--out", required=True, help="output directory")
    parser.add_argument("--shard-size", type=int, default=DEFAULT_SHARD_SIZE)
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--workers", type=int, default=None, help="worker processes (0/1: inline)")
    group.add_argument("--scheduler", default=None, help="Dask scheduler address")
    parser.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None)
    args = parser.parse_args(argv)
    try:
        world = None if args.world is None else load_world(args.world)
        report = generate(
            args.out,
            missions=args.missions,
            regions=args.regions,
            jammers=args.jammers,
            seed=args.seed,
            shard_size=args.shard_size,
            workers=args.workers,
            scheduler=args.scheduler,
            progress=args.progress,
            world=world,
        )
    except (DatasetError, DatasetWriteError, ValueError, ImportError, ConnectionError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(
        json.dumps(
            {
                "out": str(report.out_dir),
                "shards": report.shards,
                "written": report.written,
                "skipped": report.skipped,
                "retried": report.retried,
                "worker_deaths": report.worker_deaths,
                "seconds": round(report.seconds, 3),
                "timings": {k: round(v, 3) for k, v in report.timings.items()},
            }
        )
    )
    return 0


if __name__ == "__main__":
    # Run the imported module's main, not this __main__ copy: worker processes
    # unpickle the task function by its module name, gdbn.datasets.generate.
    import importlib

    sys.exit(importlib.import_module("gdbn.datasets.generate").main())
