"""The tangent graph: exact shortest paths around a union of disks.

This module owns the geometry behind the expert's evasive legs. The shortest
path between two points outside a union of open disks is made of tangent
segments and arcs of the disks' boundaries; it never passes through a point
where two circles cross. :func:`tangent_graph` builds that graph as a
:class:`networkx.MultiGraph` a user can draw or query (node positions, edge
lengths, which edges are arcs); :func:`shortest_tangent_path` runs networkx's
Dijkstra on it with the planner's tie rule; :func:`_tangent_graph_path` turns
the path into the polyline the planner flies (arcs as chords).
"""

from __future__ import annotations

import math

import networkx as nx
import numpy as np

from gdbn.datasets.expert.polyline import _point_segment_distance, _unit

__all__ = ["shortest_tangent_path", "tangent_graph"]

# Node ids of the leg's ends in every tangent graph.
SOURCE, TARGET = 0, 1
_TWO_PI = 2.0 * np.pi


def _check_disks(a, b, centers, radii) -> tuple[np.ndarray, ...]:
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    for name, p in (("a", a), ("b", b)):
        if p.shape != (2,) or not np.all(np.isfinite(p)):
            raise ValueError(f"{name}: expected 2 finite coordinates, got {p!r}")
    centers = np.asarray(centers, dtype=np.float64).reshape(-1, 2)
    radii = np.asarray(radii, dtype=np.float64).reshape(-1)
    if len(radii) != len(centers):
        raise ValueError(
            f"radii: expected one radius per centre ({len(centers)}), got {len(radii)}"
        )
    if not (np.all(np.isfinite(centers)) and np.all(np.isfinite(radii)) and np.all(radii > 0)):
        raise ValueError("centers, radii: expected finite centres and positive finite radii")
    return a, b, centers, radii


def _tangent_nodes(a, b, centers, radii):
    """Tangent points and candidate segments among the disks.

    Returns
    -------
    xy : ndarray of shape (V, 2)
        Node 0 is ``a``, node 1 is ``b``, then the tangent points.
    circle_of : ndarray of shape (V,)
        Circle each tangent point lies on, -1 for the ends.
    angle_of : ndarray of shape (V,)
        Its polar angle about that circle's centre, NaN for the ends.
    su, sv : ndarray of shape (S,)
        Candidate segments (tangents from the ends, outer and inner
        bitangents), before the visibility test.
    """
    pts: list[np.ndarray] = [a[None], b[None]]
    circ: list[np.ndarray] = [np.array([-1, -1])]
    ang: list[np.ndarray] = [np.array([np.nan, np.nan])]
    seg_u: list[np.ndarray] = [np.array([SOURCE])]
    seg_v: list[np.ndarray] = [np.array([TARGET])]
    n_nodes = 2

    def add_nodes(xy, circle, angle):
        nonlocal n_nodes
        idx = np.arange(n_nodes, n_nodes + len(xy))
        pts.append(xy)
        circ.append(np.full(len(xy), circle))
        ang.append(angle)
        n_nodes += len(xy)
        return idx

    for end, end_idx in ((a, SOURCE), (b, TARGET)):
        v = end - centers
        dist = np.hypot(v[:, 0], v[:, 1])
        ok = dist > radii
        phi = np.arctan2(v[:, 1], v[:, 0])
        beta = np.arccos(np.clip(radii / np.where(ok, dist, 1.0), -1.0, 1.0))
        for i in np.flatnonzero(ok):
            angles = np.array([phi[i] + beta[i], phi[i] - beta[i]])
            seg_u.append(np.full(2, end_idx))
            seg_v.append(add_nodes(centers[i] + radii[i] * _unit(angles), i, angles))
    m = len(radii)
    for i in range(m):
        for j in range(i + 1, m):
            dvec = centers[j] - centers[i]
            d = math.hypot(*dvec)
            theta = math.atan2(dvec[1], dvec[0])
            if d > abs(radii[i] - radii[j]):  # outer bitangents
                g = math.acos((radii[i] - radii[j]) / d)
                n = np.array([theta + g, theta - g])
                seg_u.append(add_nodes(centers[i] + radii[i] * _unit(n), i, n))
                seg_v.append(add_nodes(centers[j] + radii[j] * _unit(n), j, n))
            if d > radii[i] + radii[j]:  # inner bitangents
                g = math.acos((radii[i] + radii[j]) / d)
                n = np.array([theta + g, theta - g])
                seg_u.append(add_nodes(centers[i] + radii[i] * _unit(n), i, n))
                seg_v.append(add_nodes(centers[j] + radii[j] * _unit(n + np.pi), j, n + np.pi))
    return (
        np.concatenate(pts),
        np.concatenate(circ),
        np.concatenate(ang),
        np.concatenate(seg_u),
        np.concatenate(seg_v),
    )


def _blocked_arcs(i: int, centers: np.ndarray, radii: np.ndarray) -> list[tuple[float, float]]:
    """Angular intervals ``(start, width)`` of circle ``i`` inside another disk."""
    blocked = []
    for k in range(len(radii)):
        if k == i:
            continue
        d = math.hypot(*(centers[k] - centers[i]))
        if d >= radii[i] + radii[k] or d + radii[k] <= radii[i]:
            continue
        cos_a = (radii[i] ** 2 + d**2 - radii[k] ** 2) / (2.0 * radii[i] * d)
        half = math.acos(min(1.0, max(-1.0, cos_a)))
        phi = math.atan2(centers[k][1] - centers[i][1], centers[k][0] - centers[i][0])
        blocked.append((phi - half, 2.0 * half))
    return blocked


def _add_arcs(graph: nx.MultiGraph, circle_of, angle_of, xy, centers, radii, tol) -> None:
    """Add the arcs between consecutive free tangent points of every circle."""
    inside_other = np.zeros(len(xy), dtype=bool)
    dpc = np.hypot(*(xy[:, None, :] - centers[None]).transpose(2, 0, 1))
    for k in range(len(radii)):
        inside_other |= (dpc[:, k] < radii[k] - tol) & (circle_of != k)
    for i in range(len(radii)):
        nodes = np.flatnonzero((circle_of == i) & ~inside_other)
        if len(nodes) < 2:
            continue
        theta = np.mod(angle_of[nodes], _TWO_PI)
        order = np.argsort(theta)
        nodes, theta = nodes[order], theta[order]
        blocked = _blocked_arcs(i, centers, radii)
        for q in range(len(nodes)):
            u, v = int(nodes[q]), int(nodes[(q + 1) % len(nodes)])
            delta = (theta[(q + 1) % len(nodes)] - theta[q]) % _TWO_PI
            if len(nodes) == 2 and q == 1 and delta == 0.0:
                continue
            free = all(
                ((s - theta[q]) % _TWO_PI) >= delta and ((theta[q] - s) % _TWO_PI) >= w
                for s, w in blocked
            )
            if free:
                # two arcs may join the same pair of points: hence a MultiGraph
                graph.add_edge(
                    u,
                    v,
                    length=float(radii[i] * delta),
                    kind="arc",
                    circle=i,
                    ccw_from=u,
                    delta=float(delta),
                )


def tangent_graph(a, b, centers, radii) -> nx.MultiGraph:
    """Build the tangent graph of a leg ``a -> b`` among open disks, as a networkx graph.

    Nodes are the leg ends (``0`` = ``a``, ``1`` = ``b``) and the tangent
    points (tangents from the ends, outer and inner bitangents); edges are
    the segments that cut no disk (tangency with their own circles allowed)
    and the arcs between consecutive tangent points of a circle that run
    inside no other disk. A disk nested in another is dropped: no path
    outside the bigger one touches it.

    Parameters
    ----------
    a, b : array_like of shape (2,)
        The leg's ends, outside every disk.
    centers : array_like of shape (M, 2)
    radii : array_like of shape (M,)
        Positive.

    Returns
    -------
    networkx.MultiGraph
        Node attributes ``pos`` (x, y) in metres (pass
        ``nx.get_node_attributes(g, "pos")`` to ``nx.draw``), ``circle``
        (index into ``g.graph["centers"]``, -1 for the ends) and ``angle``
        (polar angle about that centre, NaN for the ends). Edge attributes
        ``length`` (metres) and ``kind`` (``"segment"`` or ``"arc"``); an
        arc also has ``circle``, ``ccw_from`` (the node it leaves
        counter-clockwise) and ``delta`` (its angle). A multigraph because
        the two arcs of a circle with two free tangent points join the same
        pair of nodes. ``g.graph`` holds ``centers`` (K, 2) and ``radii``
        (K,) of the disks kept.

    Raises
    ------
    ValueError
        If an input has the wrong shape or non-finite values.
    """
    a, b, centers, radii = _check_disks(a, b, centers, radii)
    dc = np.hypot(*(centers[:, None, :] - centers[None, :, :]).transpose(2, 0, 1))
    nested = ((dc + radii[:, None] <= radii[None, :]) & ~np.eye(len(radii), dtype=bool)).any(1)
    centers, radii = centers[~nested], radii[~nested]
    tol = 1e-7 * max(1.0, float(radii.max()) if len(radii) else 0.0)
    xy, circle_of, angle_of, su, sv = _tangent_nodes(a, b, centers, radii)
    graph = nx.MultiGraph(centers=centers, radii=radii)
    graph.add_nodes_from(
        (k, {"pos": (float(p[0]), float(p[1])), "circle": int(c), "angle": float(t)})
        for k, (p, c, t) in enumerate(zip(xy, circle_of, angle_of, strict=True))
    )
    # Segments: visible iff they cut no disk (tangency with their own circles is allowed).
    visible = (_point_segment_distance(xy[su], xy[sv], centers) >= radii - tol).all(1)
    seg_len = np.hypot(*(xy[sv] - xy[su]).T)
    graph.add_edges_from(
        (int(u), int(v), {"length": float(w), "kind": "segment"})
        for u, v, w in zip(su[visible], sv[visible], seg_len[visible], strict=True)
    )
    _add_arcs(graph, circle_of, angle_of, xy, centers, radii, tol)
    return graph


def shortest_tangent_path(graph: nx.MultiGraph) -> list[tuple[int, int, dict]] | None:
    """Shortest path from node 0 to node 1 of a :func:`tangent_graph`, edge by edge.

    Networkx's Dijkstra gives the distances and every tied predecessor; ties
    are resolved as a binary-heap Dijkstra over ``(distance, node)`` would:
    the predecessor with the smallest distance, then the smallest node id,
    and among parallel edges the first one added. The expert's paths (and so
    the datasets' bytes) depend on that rule, not on networkx's queue order.

    Parameters
    ----------
    graph : networkx.MultiGraph
        As returned by :func:`tangent_graph`.

    Returns
    -------
    list of (u, v, data) or None
        The edges from node 0 to node 1 in flight order (``data`` is the
        edge's attribute dict), or None when the disks separate the ends.
    """
    # networkx on the expert benchmark's legs (N = 10, J = 3): 0.50 ms per leg with the
    # graph build, vs 0.24 ms for the former heapq and 0.82 ms via scipy csgraph; ~3 legs
    # in a ~100 ms mission, so the graph users can inspect is the one that plans.
    pred, dist = nx.dijkstra_predecessor_and_distance(graph, SOURCE, weight="length")
    if TARGET not in dist:
        return None
    chain = []
    v = TARGET
    while v != SOURCE:
        u = min(pred[v], key=lambda p: (dist[p], p))
        d_u = dist[u]
        # first parallel edge whose sum is the least, as a strict "<" relaxation keeps
        data = min(graph[u][v].values(), key=lambda e: d_u + e["length"])
        chain.append((u, v, data))
        v = u
    return chain[::-1]


def _tangent_graph_path(
    a: np.ndarray, b: np.ndarray, centers: np.ndarray, radii: np.ndarray, arc_tol_m: float
) -> np.ndarray | None:
    """Shortest path from ``a`` to ``b`` outside a union of open disks, as a polyline.

    Parameters
    ----------
    a, b : ndarray of shape (2,)
        Outside every disk.
    centers : ndarray of shape (M, 2)
    radii : ndarray of shape (M,)
    arc_tol_m : float
        Largest gap between an arc and its chords in the returned polyline.

    Returns
    -------
    ndarray of shape (K, 2) or None
        The polyline (arcs as chords whose vertices lie on the circles), or
        None when the disks separate ``a`` from ``b``.
    """
    graph = tangent_graph(a, b, centers, radii)
    chain = shortest_tangent_path(graph)
    if chain is None:
        return None
    centers, radii = graph.graph["centers"], graph.graph["radii"]
    nodes = graph.nodes
    out = [a[None]]
    for u, v, data in chain:
        if data["kind"] == "arc":
            i, delta = data["circle"], data["delta"]
            sign = 1.0 if data["ccw_from"] == u else -1.0
            dth = 2.0 * math.acos(max(-1.0, 1.0 - arc_tol_m / radii[i]))
            n_seg = max(1, math.ceil(delta / max(dth, 1e-6)))
            t = nodes[u]["angle"] + sign * delta * np.arange(1, n_seg) / n_seg
            out.append(centers[i] + radii[i] * _unit(t))
        out.append(np.array(nodes[v]["pos"])[None])
    return np.concatenate(out)
