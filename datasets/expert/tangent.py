"""The tangent graph: exact shortest paths around a union of disks.

This module owns the geometry behind the expert's evasive legs: the graph
of tangent segments and boundary arcs among circular obstacles and the
shortest path on it.
"""

from __future__ import annotations

import heapq
import math

import numpy as np

from gdbn.datasets.expert.polyline import _point_segment_distance, _unit


def _tangent_graph_path(
    a: np.ndarray, b: np.ndarray, centers: np.ndarray, radii: np.ndarray, arc_tol_m: float
) -> np.ndarray | None:
    """Shortest path from ``a`` to ``b`` outside a union of open disks.

    The shortest path among disk obstacles is made of tangent segments and
    arcs of the obstacles' boundaries; it never passes through a point where
    two circles cross. The graph's nodes are the leg ends and the tangent
    points (tangents from the ends, outer and inner bitangents); its edges are
    the segments that cut no disk and the arcs between consecutive tangent
    points of a circle that run inside no other disk.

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
    # A disk nested in another is never touched by a path outside the bigger one.
    dc = np.hypot(*(centers[:, None, :] - centers[None, :, :]).transpose(2, 0, 1))
    nested = ((dc + radii[:, None] <= radii[None, :]) & ~np.eye(len(radii), dtype=bool)).any(1)
    centers, radii = centers[~nested], radii[~nested]
    m = len(radii)
    tol = 1e-7 * max(1.0, float(radii.max()))

    pts: list[np.ndarray] = [a[None], b[None]]
    circ: list[np.ndarray] = [np.array([-1, -1])]
    ang: list[np.ndarray] = [np.array([np.nan, np.nan])]
    seg_u: list[np.ndarray] = []
    seg_v: list[np.ndarray] = []
    n_nodes = 2

    def add_nodes(xy, circle, angle):
        nonlocal n_nodes
        idx = np.arange(n_nodes, n_nodes + len(xy))
        pts.append(xy)
        circ.append(np.full(len(xy), circle) if np.isscalar(circle) else circle)
        ang.append(angle)
        n_nodes += len(xy)
        return idx

    seg_u.append(np.array([0]))
    seg_v.append(np.array([1]))
    for end, end_idx in ((a, 0), (b, 1)):
        v = end - centers
        dist = np.hypot(v[:, 0], v[:, 1])
        ok = dist > radii
        phi = np.arctan2(v[:, 1], v[:, 0])
        beta = np.arccos(np.clip(radii / np.where(ok, dist, 1.0), -1.0, 1.0))
        for i in np.flatnonzero(ok):
            angles = np.array([phi[i] + beta[i], phi[i] - beta[i]])
            idx = add_nodes(centers[i] + radii[i] * _unit(angles), i, angles)
            seg_u.append(np.full(2, end_idx))
            seg_v.append(idx)
    for i in range(m):
        for j in range(i + 1, m):
            dvec = centers[j] - centers[i]
            d = math.hypot(*dvec)
            theta = math.atan2(dvec[1], dvec[0])
            if d > abs(radii[i] - radii[j]):
                g = math.acos((radii[i] - radii[j]) / d)
                n = np.array([theta + g, theta - g])
                ii = add_nodes(centers[i] + radii[i] * _unit(n), i, n)
                jj = add_nodes(centers[j] + radii[j] * _unit(n), j, n)
                seg_u.append(ii)
                seg_v.append(jj)
            if d > radii[i] + radii[j]:
                g = math.acos((radii[i] + radii[j]) / d)
                n = np.array([theta + g, theta - g])
                ii = add_nodes(centers[i] + radii[i] * _unit(n), i, n)
                jj = add_nodes(centers[j] + radii[j] * _unit(n + np.pi), j, n + np.pi)
                seg_u.append(ii)
                seg_v.append(jj)
    xy = np.concatenate(pts)
    circle_of = np.concatenate(circ)
    angle_of = np.concatenate(ang)
    su, sv = np.concatenate(seg_u), np.concatenate(seg_v)

    # Segments: visible iff they cut no disk (tangency with their own circles is allowed).
    dist = _point_segment_distance(xy[su], xy[sv], centers)
    visible = (dist >= radii - tol).all(1)
    adj: list[list[tuple[int, float, int]]] = [[] for _ in range(len(xy))]
    edges: list[tuple] = []
    seg_len = np.hypot(*(xy[sv] - xy[su]).T)
    for u, v, w in zip(su[visible], sv[visible], seg_len[visible], strict=True):
        e = len(edges)
        edges.append(("seg",))
        adj[u].append((int(v), float(w), e))
        adj[v].append((int(u), float(w), e))

    # Arcs between consecutive free tangent points of each circle.
    inside_other = np.zeros(len(xy), dtype=bool)
    dpc = np.hypot(*(xy[:, None, :] - centers[None]).transpose(2, 0, 1))
    for k in range(m):
        inside_other |= (dpc[:, k] < radii[k] - tol) & (circle_of != k)
    two_pi = 2.0 * np.pi
    for i in range(m):
        nodes = np.flatnonzero((circle_of == i) & ~inside_other)
        if len(nodes) < 2:
            continue
        theta = np.mod(angle_of[nodes], two_pi)
        order = np.argsort(theta)
        nodes, theta = nodes[order], theta[order]
        blocked = []
        for k in range(m):
            if k == i:
                continue
            d = math.hypot(*(centers[k] - centers[i]))
            if d >= radii[i] + radii[k] or d + radii[k] <= radii[i]:
                continue
            cos_a = (radii[i] ** 2 + d**2 - radii[k] ** 2) / (2.0 * radii[i] * d)
            half = math.acos(min(1.0, max(-1.0, cos_a)))
            phi = math.atan2(centers[k][1] - centers[i][1], centers[k][0] - centers[i][0])
            blocked.append((phi - half, 2.0 * half))
        for q in range(len(nodes)):
            u, v = nodes[q], nodes[(q + 1) % len(nodes)]
            delta = (theta[(q + 1) % len(nodes)] - theta[q]) % two_pi
            if len(nodes) == 2 and q == 1 and delta == 0.0:
                continue
            free = all(
                ((s - theta[q]) % two_pi) >= delta and ((theta[q] - s) % two_pi) >= w
                for s, w in blocked
            )
            if free:
                e = len(edges)
                edges.append(("arc", i, int(u), float(delta)))
                w_arc = float(radii[i] * delta)
                adj[u].append((int(v), w_arc, e))
                adj[v].append((int(u), w_arc, e))

    # Dijkstra on a graph of tens of nodes: heapq is faster than building a csgraph,
    # and keeps the two arcs that may join the same pair of nodes apart.
    best = np.full(len(xy), np.inf)
    prev = [(-1, -1)] * len(xy)
    best[0] = 0.0
    heap = [(0.0, 0)]
    while heap:
        d_u, u = heapq.heappop(heap)
        if d_u > best[u]:
            continue
        if u == 1:
            break
        for v, w, e in adj[u]:
            nd = d_u + w
            if nd < best[v]:
                best[v] = nd
                prev[v] = (u, e)
                heapq.heappush(heap, (nd, v))
    if not np.isfinite(best[1]):
        return None
    chain = []
    v = 1
    while v != 0:
        u, e = prev[v]
        chain.append((u, v, e))
        v = u
    out = [a[None]]
    for u, v, e in reversed(chain):
        kind = edges[e]
        if kind[0] == "arc":
            _, i, ccw_from, delta = kind
            sign = 1.0 if ccw_from == u else -1.0
            dth = 2.0 * math.acos(max(-1.0, 1.0 - arc_tol_m / radii[i]))
            n_seg = max(1, math.ceil(delta / max(dth, 1e-6)))
            t = angle_of[u] + sign * delta * np.arange(1, n_seg) / n_seg
            out.append(centers[i] + radii[i] * _unit(t))
        out.append(xy[v][None])
    return np.concatenate(out)
