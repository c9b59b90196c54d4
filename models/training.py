"""The training engine: shard maps, mergeable reductions and the training config.

This module owns how the dictionaries' fits visit a demonstration dataset
shard by shard (``docs/design.md``, "Scale"). A *shard map* is a callable
``shard_map(fn, tasks) -> list`` that runs a picklable module-level
``fn(task)`` on every task (a small dict: the dataset path as a string, a
shard index, small parameters; never a large array) and returns the results
in task order. :func:`sequential_map` runs them inline (the default of every
``fit_dataset``); :func:`shard_map_from_options` runs them on a process pool
or a Dask cluster through :func:`gdbn.executors.run_tasks`, which survives
dying workers. A fit reduces the per-shard results *in shard order* in the
caller (:func:`fold_shards`), so its fitted arrays, and a bundle's bytes, are
the same whatever the map: the shards are the dataset's, not the workers'.

It also owns the validation of a training config (the ``[plan]``,
``[motion]`` and ``[signal]`` sections of ``gdbn train --config``), done by
each dictionary's own parameter checks on an unfitted instance.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

__all__ = [
    "DICTIONARIES",
    "ShardMap",
    "TrainingConfigError",
    "check_training_options",
    "dictionary_classes",
    "fold_shards",
    "read_training_config",
    "sequential_map",
    "shard_map_from_options",
    "shard_tasks",
]

#: The dictionaries a world model fits, in order (one progress stage each).
DICTIONARIES = ("plan", "motion", "signal")
#: ``shard_map(fn, tasks) -> list of results in task order``.
ShardMap = Callable[[Callable[[Any], Any], Sequence[Any]], list]
# Modules a forkserver imports once for every worker of a training pool.
_PRELOAD = ("gdbn.datasets.storage", "gdbn.models.plan", "gdbn.models.motion",
            "gdbn.models.signal")
# Shards whose results are held at once by fold_shards: bounds the caller's
# memory by a batch of per-shard summaries, whatever the number of shards.
FOLD_BATCH = 64


class TrainingConfigError(ValueError):
    """A training config names an unknown dictionary or parameter, or holds a bad value."""


def sequential_map(fn: Callable[[Any], Any], tasks: Sequence[Any]) -> list:
    """Run ``fn`` on every task inline; the results in task order.

    Parameters
    ----------
    fn : callable
        A function of one task.
    tasks : sequence
        The tasks.

    Returns
    -------
    list
        ``[fn(task) for task in tasks]``.
    """
    return [fn(task) for task in tasks]


@contextlib.contextmanager
def shard_map_from_options(
    workers: int | None = None,
    scheduler: str | None = None,
    progress: bool | None = None,
) -> Iterator[ShardMap]:
    """Yield a shard map running on the executor the options describe.

    Parameters
    ----------
    workers : int or None
        0 or 1 inline, ``W > 1`` a process pool of ``W`` workers, None all cores
        (as :func:`gdbn.executors.executor_factory`).
    scheduler : str or None
        Address of a Dask scheduler; overrides ``workers``.
    progress : bool or None
        A tqdm bar counting shards on stderr; None draws it on a terminal only.

    Yields
    ------
    callable
        ``shard_map(fn, tasks) -> list``, results in task order.

    Raises
    ------
    ImportError
        If ``scheduler`` is given and Dask is not installed.
    ConnectionError
        If the scheduler cannot be reached (raised on entering, before any fit).
    """
    from gdbn.executors import executor_factory, run_tasks

    with executor_factory(workers, scheduler, preload=_PRELOAD) as factory:
        factory.max_workers  # noqa: B018 - connects to a Dask scheduler now

        def shard_map(fn: Callable[[Any], Any], tasks: Sequence[Any]) -> list:
            tasks = list(tasks)
            if not tasks:
                return []
            report = run_tasks(factory, fn, tasks, desc="train shards", unit="shard",
                                progress=progress)
            return report.results

        yield shard_map


def shard_tasks(dataset: Any, **params: Any) -> list[dict[str, Any]]:
    """One task per shard of ``dataset``: ``{"path": str, "shard": i, **params}``.

    The path is absolute, so a worker started in another directory (a Dask
    worker) finds the dataset.

    Parameters
    ----------
    dataset : gdbn.datasets.storage.Dataset
    **params
        Small, picklable parameters shared by every task.

    Returns
    -------
    list of dict
    """
    path = str(Path(dataset.path).resolve())
    return [{"path": path, "shard": i, **params} for i in range(dataset.n_shards)]


def fold_shards(
    shard_map: ShardMap | None,
    fn: Callable[[Any], Any],
    tasks: Sequence[Any],
    merge: Callable[[Any, Any], Any],
    initial: Any = None,
    *,
    batch: int = FOLD_BATCH,
) -> Any:
    """Map ``fn`` over ``tasks`` and fold the results in task order.

    ``acc = merge(acc, result)`` for each result in task order, starting from
    ``initial`` (the first result if None). The tasks go to the shard map in
    batches of ``batch``, so at most a batch of results is held at once; the
    order of the fold, hence its floating-point result, does not depend on
    the batch or on the map.

    Parameters
    ----------
    shard_map : callable or None
        None runs :func:`sequential_map`.
    fn : callable
        Picklable module-level function of one task.
    tasks : sequence
    merge : callable (acc, result) -> acc
    initial : object, optional
    batch : int
        Tasks per call of the shard map.

    Returns
    -------
    object
        The folded result (``initial`` if there are no tasks).
    """
    shard_map = shard_map or sequential_map
    tasks = list(tasks)
    acc = initial
    for start in range(0, len(tasks), batch):
        for result in shard_map(fn, tasks[start : start + batch]):
            acc = result if acc is None else merge(acc, result)
    return acc


def dictionary_classes() -> dict[str, type]:
    """Return the dictionary classes by section name, in fitting order."""
    from gdbn.models.motion import MotionDictionary
    from gdbn.models.plan import PlanDictionary
    from gdbn.models.signal import SignalDictionary

    return {"plan": PlanDictionary, "motion": MotionDictionary, "signal": SignalDictionary}


def check_training_options(options: Any) -> dict[str, dict[str, Any]]:
    """Check a training config: per dictionary, constructor parameters and their values.

    Every value is checked by the dictionary's own rules: it is set with
    ``set_params`` on an unfitted instance (unknown names are refused there)
    whose ``_validate_params`` then runs, one parameter at a time so the
    error names the parameter.

    Parameters
    ----------
    options : dict
        ``{"plan": {...}, "motion": {...}, "signal": {...}}`` (any subset).

    Returns
    -------
    dict
        ``options`` with every section present (empty if not given).

    Raises
    ------
    TrainingConfigError
        Naming ``<section>`` or ``<section>.<parameter>``, what was expected
        and what was given.
    """
    if not isinstance(options, dict):
        raise TrainingConfigError(f"expected a table of sections {list(DICTIONARIES)}, "
                                  f"got {type(options).__name__}")
    unknown = sorted(set(options) - set(DICTIONARIES))
    if unknown:
        raise TrainingConfigError(
            f"{unknown[0]}: unknown section; expected one of {list(DICTIONARIES)}"
        )
    classes = dictionary_classes()
    out: dict[str, dict[str, Any]] = {}
    for name in DICTIONARIES:
        section = options.get(name, {})
        if not isinstance(section, dict):
            raise TrainingConfigError(
                f"{name}: expected a table of parameters, got {type(section).__name__}"
            )
        for key, value in section.items():
            _check_parameter(classes[name], name, key, value)
        out[name] = dict(section)
    return out


def _check_parameter(klass: type, section: str, key: str, value: Any) -> None:
    # One parameter on a fresh unfitted instance, through the dictionary's
    # own set_params (unknown names) and _validate_params (values).
    if key == "random_state":
        raise TrainingConfigError(
            f"{section}.random_state: set by the training seed (--seed), not the config"
        )
    estimator = klass()
    valid = estimator.get_params(deep=False)
    if key not in valid:
        raise TrainingConfigError(
            f"{section}.{key}: unknown parameter; expected one of {sorted(valid)}"
        )
    try:
        estimator.set_params(**{key: value})
        estimator._validate_params()
    except (TypeError, ValueError) as exc:
        raise TrainingConfigError(f"{section}.{key}: {exc}") from None


def read_training_config(path: Any) -> dict[str, dict[str, Any]]:
    """Read and check a training config file (TOML, or JSON if it ends in ``.json``).

    Parameters
    ----------
    path : path
        ``[plan]``, ``[motion]`` and ``[signal]`` tables of constructor
        parameters (any subset).

    Returns
    -------
    dict
        :func:`check_training_options` of the file's content.

    Raises
    ------
    TrainingConfigError
        If the file cannot be read or parsed, or a section, name or value is bad.
    """
    import json
    import tomllib

    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise TrainingConfigError(f"cannot read {str(path)!r}: {exc.strerror or exc}") from None
    try:
        text = raw.decode("utf-8")
        content = json.loads(text) if path.suffix.lower() == ".json" else tomllib.loads(text)
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        kind = "JSON" if path.suffix.lower() == ".json" else "TOML"
        raise TrainingConfigError(f"{str(path)!r} is not valid {kind}: {exc}") from None
    return check_training_options(content)
