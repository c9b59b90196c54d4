"""Data access of Dictionary 1: the expert's plans of a demonstration dataset.

This module owns :func:`expert_plans`, which reads the H0 orders the
dictionary is fitted on from a dataset's ``missions`` table.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["expert_plans"]


def expert_plans(dataset: Any, mission_ids: Any = None) -> list[tuple[np.ndarray, np.ndarray]]:
    """Read the expert's H0 plans of a dataset as (points, order) pairs.

    Only the nodes of the flown order are kept (targets that appear later
    are not part of the expert's tour) and renumbered in their original
    order, so ``order`` is a permutation of ``range(M)`` starting at 0.

    Parameters
    ----------
    dataset : gdbn.datasets.storage.Dataset
    mission_ids : iterable of int, optional
        Subset of missions (e.g. a train split), in dataset order.

    Returns
    -------
    list of (ndarray of shape (M, 2), ndarray of int64 of shape (M,))
    """
    cols = ["mission_id", "start_x", "start_y", "targets_x", "targets_y", "h0_order"]
    table = dataset.missions(columns=cols)
    ids = table.column("mission_id").to_numpy()
    rows = np.arange(len(ids))
    if mission_ids is not None:
        wanted = np.asarray(list(mission_ids), dtype=np.int64)
        missing = np.setdiff1d(wanted, ids)
        if missing.size:
            raise ValueError(
                f"mission_ids must be missions of the dataset; got unknown ids "
                f"{missing[:10].tolist()}"
            )
        rows = rows[np.isin(ids, wanted)]
    sx = table.column("start_x").to_numpy()
    sy = table.column("start_y").to_numpy()
    tx = table.column("targets_x").to_pylist()
    ty = table.column("targets_y").to_pylist()
    orders = table.column("h0_order").to_pylist()
    out = []
    for r in rows:
        nodes = np.column_stack([np.r_[sx[r], tx[r]], np.r_[sy[r], ty[r]]]).astype(np.float64)
        order = np.asarray(orders[r], dtype=np.int64)
        if len(order) < 2:
            continue
        live = np.sort(order)
        relabel = np.full(len(nodes), -1, dtype=np.int64)
        relabel[live] = np.arange(len(live))
        out.append((nodes[live], relabel[order]))
    return out
