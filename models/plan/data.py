"""Data access of Dictionary 1: the expert's plans of a demonstration dataset.

This module owns :func:`expert_plans`, which reads the H0 orders the
dictionary is fitted on from a dataset's ``missions`` table, one shard at a
time (:func:`plans_task`, ``docs/design.md``, "Scale"): a mission's plan is
its start and flown regions (a few dozen floats), so memory is a shard of
the table plus the plans, whatever the number of missions. Per-shard
results are concatenated in shard order, so the plans are the same for any
shard map: a callable ``shard_map(fn, tasks) -> list`` that runs the
module-level ``fn`` on every task (a small dict) and returns the results in
task order.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from gdbn.models.training import sequential_map

__all__ = ["expert_plans", "plans_task"]

_COLUMNS = ["mission_id", "start_x", "start_y", "targets_x", "targets_y", "h0_order"]


def _first_visits(order: np.ndarray) -> np.ndarray:
    """Return the order of first arrivals (a dynamic mission's flown order may pass home again).

    The expert of a dynamic mission (docs/design.md, "Worlds") re-plans as
    targets appear and may return home to wait for one, so its flown order
    can hold node 0 more than once. Eq. (17) scores a permutation of the
    nodes, so the plan learned is the order in which each node was first
    reached; a static mission's order is already one and is returned as is.
    """
    _, first = np.unique(order, return_index=True)
    return order if len(first) == len(order) else order[np.sort(first)]


def plans_task(task: dict) -> tuple[np.ndarray, list[tuple[np.ndarray, np.ndarray]]]:
    """Read the expert's H0 plans of one shard of the missions table.

    Parameters
    ----------
    task : dict
        ``path`` (str), ``shard`` (int) and ``mission_ids`` (list of int or
        None: every mission).

    Returns
    -------
    ids : ndarray of int64 of shape (n,)
        Every mission id of the shard (to check the requested ids).
    plans : list of (ndarray of shape (M, 2), ndarray of int64 of shape (M,))
        The plans of the selected missions, in table order.
    """
    # Imported here: the task runs in a worker that only gets the path.
    from gdbn.datasets.storage import open_for_shards

    dataset = open_for_shards(task["path"])
    table = dataset.read_shard("missions", task["shard"], columns=_COLUMNS)
    ids = table.column("mission_id").to_numpy()
    rows = np.arange(len(ids))
    if task["mission_ids"] is not None:
        rows = rows[np.isin(ids, np.asarray(task["mission_ids"], dtype=np.int64))]
    sx = table.column("start_x").to_numpy()
    sy = table.column("start_y").to_numpy()
    tx = table.column("targets_x").to_pylist()
    ty = table.column("targets_y").to_pylist()
    orders = table.column("h0_order").to_pylist()
    out = []
    for r in rows:
        nodes = np.column_stack([np.r_[sx[r], tx[r]], np.r_[sy[r], ty[r]]]).astype(np.float64)
        order = _first_visits(np.asarray(orders[r], dtype=np.int64))
        if len(order) < 2:
            continue
        live = np.sort(order)
        relabel = np.full(len(nodes), -1, dtype=np.int64)
        relabel[live] = np.arange(len(live))
        out.append((nodes[live], relabel[order]))
    return np.asarray(ids, dtype=np.int64), out


def expert_plans(
    dataset: Any, mission_ids: Any = None, *, shard_map: Any = None
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Read the expert's H0 plans of a dataset as (points, order) pairs.

    Only the nodes of the flown order are kept (targets that appear later
    are not part of the expert's tour) and renumbered in their original
    order, so ``order`` is a permutation of ``range(M)`` starting at 0.

    Parameters
    ----------
    dataset : gdbn.datasets.storage.Dataset
    mission_ids : iterable of int, optional
        Subset of missions (e.g. a train split), in dataset order.
    shard_map : callable, optional
        ``shard_map(fn, tasks) -> list`` running :func:`plans_task` on every
        shard in task order; default in this process.

    Returns
    -------
    list of (ndarray of shape (M_k, 2), ndarray of int64 of shape (M_k,))
        In dataset order.
    """
    wanted = None if mission_ids is None else np.asarray(list(mission_ids), dtype=np.int64)
    base = {
        "path": str(Path(dataset.path).resolve()),
        "mission_ids": None if wanted is None else np.unique(wanted).tolist(),
    }
    tasks = [{**base, "shard": i} for i in range(dataset.n_shards)]
    parts = (shard_map or sequential_map)(plans_task, tasks)
    if wanted is not None:
        ids = np.concatenate([p[0] for p in parts]) if parts else np.zeros(0, dtype=np.int64)
        missing = np.setdiff1d(wanted, ids)
        if missing.size:
            raise ValueError(
                f"mission_ids must be missions of the dataset; got unknown ids "
                f"{missing[:10].tolist()}"
            )
    return [plan for _, plans in parts for plan in plans]
