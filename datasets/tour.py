"""High-level tours: the TSP over the mission graph (Section III-A, eq. 7).

This module owns the combinatorial part of the expert: distance matrices,
the nearest-neighbour construction, 2-opt and Or-opt local search, and the
exact Held-Karp dynamic programme used to measure the heuristic's gap. The
solvers are numpy only; edge costs are any symmetric matrix, so the H0
(distance) and H1 (distance plus weighted interference) tours share one
solver. :func:`mission_graph` gives the mission graph itself (regions and
legs) as a networkx graph to look at; networkx is imported only there.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import networkx as nx

    from gdbn.datasets.scenario import Scenario

__all__ = [
    "distance_matrix",
    "held_karp",
    "mission_graph",
    "nearest_neighbour_tour",
    "solve_tour",
    "tour_cost",
    "two_opt",
]


def distance_matrix(points: np.ndarray) -> np.ndarray:
    """Pairwise horizontal distances.

    Parameters
    ----------
    points : ndarray of shape (n, 2)

    Returns
    -------
    ndarray of shape (n, n)
    """
    points = np.asarray(points, dtype=np.float64)
    diff = points[:, None, :] - points[None, :, :]
    return np.sqrt((diff**2).sum(-1))


def tour_cost(tour: np.ndarray, cost: np.ndarray) -> float:
    """Cost of the closed tour ``tour`` (returns to ``tour[0]``)."""
    tour = np.asarray(tour)
    return float(cost[tour, np.roll(tour, -1)].sum())


def nearest_neighbour_tour(cost: np.ndarray, start: int = 0) -> np.ndarray:
    """Greedy nearest-neighbour tour from ``start``."""
    n = cost.shape[0]
    visited = np.zeros(n, dtype=bool)
    tour = np.empty(n, dtype=np.int64)
    tour[0] = start
    visited[start] = True
    for k in range(1, n):
        row = np.where(visited, np.inf, cost[tour[k - 1]])
        tour[k] = int(np.argmin(row))
        visited[tour[k]] = True
    return tour


def two_opt(tour: np.ndarray, cost: np.ndarray, max_rounds: int = 1000) -> np.ndarray:
    """Improve a closed tour by 2-opt and Or-opt moves until no move helps.

    ``tour[0]`` (the depot) stays first. Each round applies the best 2-opt
    move (segment reversal), then, if none improves, the best Or-opt move
    (relocating a segment of 1-3 nodes, either orientation).

    Parameters
    ----------
    tour : ndarray of shape (n,)
        Initial tour, a permutation starting at the depot.
    cost : ndarray of shape (n, n)
        Symmetric edge costs.
    max_rounds : int
        Safety bound on improvement rounds.

    Returns
    -------
    ndarray of shape (n,)
        A 2-opt and Or-opt local optimum.
    """
    tour = np.array(tour, dtype=np.int64)
    n = len(tour)
    if n < 4:
        return tour
    eps = 1e-10
    for _ in range(max_rounds):
        # 2-opt: reverse tour[i..j]; edges (a=t[i-1], b=t[i]) and (c=t[j], d=t[j+1]).
        nxt = np.roll(tour, -1)
        i_idx, j_idx = np.triu_indices(n, k=1)
        keep = (i_idx >= 1) & ~((i_idx == 1) & (j_idx == n - 1))
        i_idx, j_idx = i_idx[keep], j_idx[keep]
        a, b = tour[i_idx - 1], tour[i_idx]
        c, d = tour[j_idx], nxt[j_idx]
        delta = cost[a, c] + cost[b, d] - cost[a, b] - cost[c, d]
        k = int(np.argmin(delta))
        if delta[k] < -eps:
            i, j = i_idx[k], j_idx[k]
            tour[i : j + 1] = tour[i : j + 1][::-1]
            continue
        moved = _best_or_opt(tour, cost, eps)
        if moved is None:
            break
        tour = moved
    return tour


def _best_or_opt(tour: np.ndarray, cost: np.ndarray, eps: float) -> np.ndarray | None:
    n = len(tour)
    best, best_tour = -eps, None
    for seg_len in (1, 2, 3):
        if seg_len > n - 3:
            break
        for i in range(1, n - seg_len + 1):
            seg = tour[i : i + seg_len]
            prev, after = tour[i - 1], tour[(i + seg_len) % n]
            removed = cost[prev, seg[0]] + cost[seg[-1], after] - cost[prev, after]
            rest = np.concatenate([tour[:i], tour[i + seg_len :]])
            u, v = rest, np.roll(rest, -1)
            fwd = cost[u, seg[0]] + cost[seg[-1], v] - cost[u, v]
            rev = cost[u, seg[-1]] + cost[seg[0], v] - cost[u, v]
            for gain, s in ((fwd, seg), (rev, seg[::-1])):
                k = int(np.argmin(gain))
                delta = gain[k] - removed
                if delta < best:
                    best = delta
                    best_tour = np.concatenate([rest[: k + 1], s, rest[k + 1 :]])
    return best_tour


def solve_tour(cost: np.ndarray, start: int = 0) -> np.ndarray:
    """Expert tour: nearest-neighbour start improved by 2-opt (with Or-opt moves).

    Parameters
    ----------
    cost : ndarray of shape (n, n)
        Symmetric edge costs c_nm of eq. (7); node ``start`` is the depot.

    Returns
    -------
    ndarray of shape (n,)
        Node order starting at ``start`` (the return edge is implied).
    """
    cost = np.asarray(cost, dtype=np.float64)
    if cost.ndim != 2 or cost.shape[0] != cost.shape[1]:
        raise ValueError(f"cost: expected a square matrix, got shape {cost.shape}")
    if cost.shape[0] <= 3:
        return np.arange(cost.shape[0])
    return two_opt(nearest_neighbour_tour(cost, start), cost)


def held_karp(cost: np.ndarray) -> tuple[float, np.ndarray]:
    """Exact TSP optimum by the Held-Karp dynamic programme (depot 0).

    Memory and time grow as O(2^n n^2): intended for n <= 15 (tests).

    Returns
    -------
    cost : float
    tour : ndarray of shape (n,)
    """
    cost = np.asarray(cost, dtype=np.float64)
    n = cost.shape[0]
    if n > 16:
        raise ValueError(f"held_karp: n must be <= 16, got {n}")
    if n <= 3:
        tour = np.arange(n)
        return tour_cost(tour, cost), tour
    m = n - 1  # nodes 1..n-1 as bits 0..m-1
    full = 1 << m
    dp = np.full((full, m), np.inf)
    parent = np.full((full, m), -1, dtype=np.int64)
    for k in range(m):
        dp[1 << k, k] = cost[0, k + 1]
    sub = cost[1:, 1:]
    masks = np.arange(full)
    popcount = np.array([bin(x).count("1") for x in range(full)])
    for size in range(2, m + 1):
        for mask in masks[popcount == size]:
            for k in range(m):
                if not mask & (1 << k):
                    continue
                prev = mask ^ (1 << k)
                cand = dp[prev] + sub[:, k]
                # only predecessors inside prev are valid (others are inf in dp[prev])
                j = int(np.argmin(cand))
                dp[mask, k] = cand[j]
                parent[mask, k] = j
    last = dp[full - 1] + cost[1:, 0]
    k = int(np.argmin(last))
    best = float(last[k])
    order = []
    mask = full - 1
    while k >= 0:
        order.append(k + 1)
        prev_k = parent[mask, k]
        mask ^= 1 << k
        k = int(prev_k)
    return best, np.array([0, *order[::-1]], dtype=np.int64)


def mission_graph(
    scenario: Scenario, *, cost: np.ndarray | None = None, order: np.ndarray | None = None
) -> nx.Graph:
    """Build the mission graph of eq. (7): the start, the target regions and every leg.

    Parameters
    ----------
    scenario : Scenario
    cost : ndarray of shape (N + 1, N + 1), optional
        Edge costs c_nm (e.g. :meth:`~gdbn.datasets.expert.ExpertPlanner.edge_costs`),
        recorded as the edges' ``cost``.
    order : array_like of shape (M + 1,), optional
        A tour (node ids, starting at 0; the closing leg is implied): its legs
        get ``leg = k`` (leg k runs from ``order[k]`` to ``order[k + 1]``).

    Returns
    -------
    networkx.Graph
        Complete graph on nodes ``0`` (the start) and ``i`` (``targets[i - 1]``).
        Node attributes ``pos`` (x, y) in metres (pass
        ``nx.get_node_attributes(g, "pos")`` to ``nx.draw``), ``kind``
        (``"start"`` or ``"target"``) and ``appear_step``; edge attributes
        ``length`` (horizontal metres), ``cost`` when given and ``leg`` on the
        tour's legs. ``g.graph`` holds the scenario's ``name`` and the
        ``order`` (a list, or None).

    Raises
    ------
    ValueError
        If ``cost`` or ``order`` do not fit the scenario's N + 1 nodes.
    """
    import networkx as nx

    xy = np.array([scenario.start] + [t.position for t in scenario.targets], dtype=np.float64)
    n = len(xy)
    if cost is not None:
        cost = np.asarray(cost, dtype=np.float64)
        if cost.shape != (n, n):
            raise ValueError(f"cost: expected shape ({n}, {n}), got {cost.shape}")
    tour = None
    if order is not None:
        tour = [int(k) for k in np.asarray(order).reshape(-1)]
        if (
            not tour
            or tour[0] != 0
            or len(set(tour)) != len(tour)
            or not set(tour) <= set(range(n))
        ):
            raise ValueError(
                f"order: expected distinct node ids in [0, {n}) starting at 0, got {tour}"
            )
    graph = nx.Graph(name=scenario.name, order=tour)
    graph.add_node(0, pos=(float(xy[0, 0]), float(xy[0, 1])), kind="start", appear_step=0)
    for i, t in enumerate(scenario.targets, start=1):
        graph.add_node(
            i, pos=(float(xy[i, 0]), float(xy[i, 1])), kind="target", appear_step=t.appear_step
        )
    dist = distance_matrix(xy)
    for u in range(n):
        for v in range(u + 1, n):
            graph.add_edge(u, v, length=float(dist[u, v]))
            if cost is not None:
                graph.edges[u, v]["cost"] = float(cost[u, v])
    if tour is not None and len(tour) > 1:
        for k in range(len(tour)):
            graph.edges[tour[k], tour[(k + 1) % len(tour)]]["leg"] = k
    return graph
