"""Streaming read of Dictionary 2's training data: the H1 flights one shard at a time.

This module owns the two per-shard passes of
:meth:`~gdbn.models.motion.MotionDictionary.fit_dataset` and their merge
(``docs/design.md``, "Scale"). The first pass (:func:`leg_summary_task`)
cuts one shard's H1 steps into legs and keeps only compact per-leg
summaries: the type of every evasive leg, the length of every nominal leg
and, for every single-jammer word, its index features, lateral offset and
number of points. The fit chooses the words it needs from those summaries
alone (the letters' training words and the representative words of every
token); the second pass (:func:`word_task`) rebuilds just those words from
their shards. Memory is a shard of steps plus the summaries, whatever the
number of missions. A leg never spans missions and a mission never spans
shards, so cutting per shard gives the same legs, in the same order, as
cutting the whole table; per-shard results are merged in shard order, so
the fit is the same for any shard map (sequential, process pool, Dask).

A *shard map* is a callable ``shard_map(fn, tasks) -> list`` that runs the
module-level ``fn`` on every task (a small dict: the dataset path, a shard
index and small parameters) and returns the results in task order.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from gdbn.models.motion.legs import (
    _cut_legs,
    _leg_of_cut,
    _no_rows_error,
    _one_sampling,
    _read_h1,
    _uav_pairs,
    _wanted,
    _Word,
    _word_of_leg,
)
from gdbn.models.training import sequential_map

__all__ = ["leg_summary_task", "word_task"]

ShardMap = Callable[[Callable[[dict], Any], list[dict]], list]


def word_grid(window: float, grid_step: float) -> np.ndarray:
    """Return the word profiles' abscissae ``xi``, shape (G,), from ``-window`` to ``window``."""
    return np.round(np.arange(-window, window + 0.5 * grid_step, grid_step), 12)


class _ShardLegs(NamedTuple):
    """What the first pass keeps of one shard (W words, E evasive legs)."""

    n_rows: int  # H1 steps of the selected missions
    uav_pairs: set  # (speed_mps, step_m) of every mission of the shard
    nominal_lengths: np.ndarray  # (n_nominal,) int64
    leg_type: np.ndarray  # (E, 2) (radius, power) of the first jammer met
    leg_multi: np.ndarray  # (E,) bool, several jammers on the leg
    n_nonmono: int  # single-jammer legs that are not x-monotone (no word)
    word_leg: np.ndarray  # (W,) int64, the word's leg among the shard's evasive legs
    word_offset: np.ndarray  # (W,) q
    word_features: np.ndarray  # (W, 3)
    word_points: np.ndarray  # (W,) int64, points of the word's letter polyline


def _open(task: dict) -> Any:
    # Imported here: the task runs in a worker that only gets the path.
    from gdbn.datasets.storage import open_for_shards

    return open_for_shards(task["path"])


def _wanted_of(task: dict) -> np.ndarray | None:
    ids = task.get("mission_ids")
    return None if ids is None else np.asarray(ids, dtype=np.int64)


def leg_summary_task(task: dict) -> _ShardLegs:
    """First pass over one shard: the compact summaries of its H1 legs.

    Parameters
    ----------
    task : dict
        ``path`` (str), ``shard`` (int), ``mission_ids`` (sorted list of int
        or None), ``window`` and ``grid_step`` (the dictionary's).

    Returns
    -------
    _ShardLegs
    """
    dataset = _open(task)
    cuts = _cut_legs(_read_h1(dataset, task["shard"], _wanted_of(task)))
    grid = word_grid(task["window"], task["grid_step"])
    leg_type, leg_multi, word_leg, offsets, feats, points = [], [], [], [], [], []
    n_nonmono = 0
    for k, i in enumerate(cuts.evasive_index):
        leg = _leg_of_cut(cuts, int(i))
        leg_type.append((float(leg.radius_m[0]), float(leg.power_w[0])))
        leg_multi.append(len(leg.jammers) > 1)
        if leg_multi[-1]:
            continue
        word = _word_of_leg(leg, grid, float(task["window"]))
        if word is None:
            n_nonmono += 1
            continue
        word_leg.append(k)
        offsets.append(word.offset)
        feats.append(word.features)
        points.append(len(word.letters_xy))
    return _ShardLegs(
        n_rows=len(cuts.cols["mission_id"]),
        uav_pairs=_uav_pairs(dataset, task["shard"]),
        nominal_lengths=cuts.nominal_lengths,
        leg_type=np.array(leg_type, dtype=np.float64).reshape(-1, 2),
        leg_multi=np.array(leg_multi, dtype=bool),
        n_nonmono=n_nonmono,
        word_leg=np.array(word_leg, dtype=np.int64),
        word_offset=np.array(offsets, dtype=np.float64),
        word_features=np.array(feats, dtype=np.float64).reshape(-1, 3),
        word_points=np.array(points, dtype=np.int64),
    )


def word_task(task: dict) -> list[_Word]:
    """Second pass over one shard: rebuild the words of the listed evasive legs.

    Parameters
    ----------
    task : dict
        As :func:`leg_summary_task`'s, plus ``legs``: indices among the
        shard's evasive legs (list of int).

    Returns
    -------
    list of _Word
        In the order of ``legs``.
    """
    dataset = _open(task)
    cuts = _cut_legs(_read_h1(dataset, task["shard"], _wanted_of(task)))
    grid = word_grid(task["window"], task["grid_step"])
    evasive = cuts.evasive_index
    return [
        _word_of_leg(_leg_of_cut(cuts, int(evasive[k])), grid, float(task["window"]))
        for k in task["legs"]
    ]


class LegSummary(NamedTuple):
    """The first pass merged over every shard, in mission order (W words)."""

    speed_mps: float
    step_m: float
    leg_type: list  # (radius, power) of every evasive leg
    n_multi: int
    n_nonmono: int
    nominal_lengths: np.ndarray  # (n_nominal,) int64
    word_key: list  # (radius, power) token key of every word
    word_offset: np.ndarray  # (W,)
    word_features: np.ndarray  # (W, 3)
    word_points: np.ndarray  # (W,) int64
    word_where: np.ndarray  # (W, 2) int64: shard, index among its evasive legs
    tasks: list  # the first pass's tasks (reused by the second)


def scan_legs(
    dataset: Any,
    mission_ids: Any,
    window: float,
    grid_step: float,
    shard_map: ShardMap | None = None,
) -> LegSummary:
    """Run the first pass on every shard and merge it in shard order.

    Parameters
    ----------
    dataset : gdbn.datasets.storage.Dataset
    mission_ids : iterable of int or None
    window, grid_step : float
        The dictionary's word window and grid step.
    shard_map : callable, optional
        Shard map (default :func:`gdbn.models.training.sequential_map`).

    Returns
    -------
    LegSummary
    """
    wanted = _wanted(mission_ids)
    base = {
        "path": str(Path(dataset.path).resolve()),
        "mission_ids": None if wanted is None else wanted.tolist(),
        "window": window,
        "grid_step": grid_step,
    }
    tasks = [{**base, "shard": i} for i in range(dataset.n_shards)]
    parts: list[_ShardLegs] = (shard_map or sequential_map)(leg_summary_task, tasks)
    speed, step_m = _one_sampling(set().union(*(p.uav_pairs for p in parts)))
    if sum(p.n_rows for p in parts) == 0:
        raise _no_rows_error(dataset, mission_ids)
    leg_type = [tuple(t) for p in parts for t in p.leg_type.tolist()]
    word_key = [tuple(p.leg_type[k].tolist()) for p in parts for k in p.word_leg]
    where = [np.stack([np.full(len(p.word_leg), s), p.word_leg], -1) for s, p in enumerate(parts)]
    return LegSummary(
        speed_mps=speed,
        step_m=step_m,
        leg_type=leg_type,
        n_multi=int(sum(p.leg_multi.sum() for p in parts)),
        n_nonmono=sum(p.n_nonmono for p in parts),
        nominal_lengths=np.concatenate([p.nominal_lengths for p in parts]),
        word_key=word_key,
        word_offset=np.concatenate([p.word_offset for p in parts]),
        word_features=np.concatenate([p.word_features for p in parts]),
        word_points=np.concatenate([p.word_points for p in parts]),
        word_where=np.concatenate(where).astype(np.int64).reshape(-1, 2),
        tasks=tasks,
    )


def fetch_words(
    scan: LegSummary, ids: list[int], shard_map: ShardMap | None = None
) -> dict[int, _Word]:
    """Run the second pass: rebuild the words ``ids`` (indices into the summary's words).

    Parameters
    ----------
    scan : LegSummary
    ids : list of int
    shard_map : callable, optional

    Returns
    -------
    dict
        Word index -> :class:`~gdbn.models.motion.legs._Word`.
    """
    ids = sorted(set(int(i) for i in ids))
    by_shard: dict[int, list[int]] = {}
    for i in ids:
        by_shard.setdefault(int(scan.word_where[i, 0]), []).append(i)
    shards = sorted(by_shard)
    tasks = [
        {**scan.tasks[s], "legs": [int(scan.word_where[i, 1]) for i in by_shard[s]]} for s in shards
    ]
    results = (shard_map or sequential_map)(word_task, tasks)
    out: dict[int, _Word] = {}
    for s, words in zip(shards, results, strict=True):
        out.update(zip(by_shard[s], words, strict=True))
    return out
