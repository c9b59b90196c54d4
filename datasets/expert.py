"""The expert optimizer: demonstrations of problem (5) under H0 and H1 (Section III-A).

This module owns the expert that writes the demonstrations of datasets D0 and
D1. It sees the true jammers. Under H0 it solves the TSP of eq. (7) with
horizontal distances (2-opt and Or-opt from a nearest-neighbour start, see
:mod:`gdbn.datasets.tour`) and flies straight legs. Under H1 it records the
interference-aware tour of eq. (7) but, as the paper states ("under H1 the
region sequence is preserved"), flies the H0 region order, replacing every
leg that would be jammed by an evasive trajectory that minimises
``lambda_1 * length + lambda_2 * interference`` subject to the SINR floor
(5d) wherever that is feasible. The evasive leg is chosen among the
straight leg and the exact shortest paths around the jamming disks (grown by
a safety margin) computed on a tangent graph (bitangents between circles,
tangents from the leg ends, arcs along the circles); when all of them break
(5d) and either the disks leave no free path (gated model) or the SINR field
is smooth (physical model), a Dijkstra shortest path on a local grid of
per-cell costs (:mod:`scipy.sparse.csgraph`) followed by cost-aware string
pulling is tried too. Every path is resampled every ``step_m`` metres.

Modelling choices (documented here once):

- Edge cost under H0 is the horizontal distance. The paper's
  ``d_nm = sqrt(dx^2 + dy^2 + H^2)`` is not used: the UAV flies at constant
  altitude, so the vertical term would add a constant ``H`` per edge that
  is not flown and biases nothing but the cost's scale.
- The H1 edge cost is ``lambda_distance * d_nm + lambda_interference *
  sum_t sum_j I_j beta_j(t)`` over the ``step_m`` samples of the straight edge
  (the same samples :func:`resample_polyline` produces). As in the channel
  and the environment, the objective's interference is gated by the disks
  (eq. 6) under both jamming models; the physical model changes only the
  SINR of (5d), which then feels every jammer.
- The expert plans over the targets live at step 0 (``appear_step == 0``);
  targets that appear later are not part of its tour. Node ids in ``order``
  and ``tour`` stay the scenario's (0 = start, i = ``targets[i - 1]``).
- Jammers are taken at their step-0 positions and as always active (the
  default scenarios have static jammers active from step 0); the recorded
  ``sinr_db`` and ``feasible`` are nevertheless measured with the full
  :class:`~gdbn.datasets.channel.Channel`, which moves and activates them.
- An endpoint (region) inside a jamming disk makes (5d) infeasible there: the
  leg leaves (or enters) that disk radially, the shortest exposure, and the
  demonstration is flagged ``feasible=False``.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from gdbn.datasets.scenario import Scenario
from gdbn.datasets.tour import distance_matrix, solve_tour, tour_cost, two_opt

__all__ = [
    "Demonstration",
    "ExpertPlanner",
    "expert_demonstrations",
    "resample_polyline",
]

# Relative tolerance below which a last sample is merged with the polyline's end,
# so no two resampled points are closer than 1e-9 step (float noise, not geometry).
_MERGE_TOL = 1e-9
# A violation metre costs this many times the dearest nominal metre in the grid
# planner: (5d) is lexicographically first, the objective second.
_VIOLATION_WEIGHT = 1e4


# --------------------------------------------------------------------------- resampling


def _check_polyline(poly: np.ndarray, name: str = "poly") -> np.ndarray:
    poly = np.asarray(poly, dtype=np.float64)
    if poly.ndim != 2 or poly.shape[1] != 2 or poly.shape[0] < 1:
        raise ValueError(f"{name}: expected an array of shape (K, 2) with K >= 1, got {poly.shape}")
    if not np.all(np.isfinite(poly)):
        raise ValueError(f"{name}: expected finite coordinates, got non-finite values")
    return poly


def _check_positive(name: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ValueError(f"{name}: expected a positive finite number, got {value!r}")
    if not (math.isfinite(float(value)) and float(value) > 0):
        raise ValueError(f"{name}: expected a positive finite number, got {value!r}")
    return float(value)


def resample_polyline(poly: np.ndarray, step_m: float) -> np.ndarray:
    """Points every ``step_m`` metres along a polyline, both endpoints included.

    The points sit at arc lengths ``0, step_m, 2 step_m, ...`` along the
    polyline, followed by its last vertex (copied exactly). Only that last
    gap may be shorter than ``step_m`` (it lies in ``(1e-9 step_m, step_m]``:
    a sample closer than that to the end is merged with it, unless it is the
    start), so a leg lands exactly on its target region.

    Parameters
    ----------
    poly : ndarray of shape (K, 2)
        Vertices; repeated consecutive vertices are allowed.
    step_m : float
        Spacing along the path, in metres.

    Returns
    -------
    ndarray of shape (T, 2)
        ``T = ceil(L / step_m) + 1`` for a polyline of length ``L > 0`` (up to
        the merge tolerance); a single point for a zero-length polyline.
    """
    poly = _check_polyline(poly)
    step_m = _check_positive("step_m", step_m)
    seg = np.hypot(*np.diff(poly, axis=0).T) if len(poly) > 1 else np.zeros(0)
    keep = np.flatnonzero(seg > 0)
    if keep.size == 0:
        return poly[:1].copy()
    verts = np.concatenate([poly[:1], poly[keep + 1]])
    s = np.concatenate([[0.0], np.cumsum(seg[keep])])
    total = s[-1]
    n_full = int(math.floor(total / step_m))
    ts = np.arange(n_full + 1) * step_m
    # the start is always kept, so even a (numerically) tiny polyline keeps both ends
    ts = ts[(ts < total - _MERGE_TOL * step_m) | (ts == 0.0)]
    out = np.empty((len(ts) + 1, 2))
    out[:-1, 0] = np.interp(ts, s, verts[:, 0])
    out[:-1, 1] = np.interp(ts, s, verts[:, 1])
    out[0] = poly[0]
    out[-1] = poly[-1]
    return out


def _segment_samples(p0: np.ndarray, p1: np.ndarray, step_m: float):
    """Resample many straight segments at once, as :func:`resample_polyline` would.

    Parameters
    ----------
    p0, p1 : ndarray of shape (E, 2)

    Returns
    -------
    points : ndarray of shape (S, 2)
    segment : ndarray of shape (S,)
        Index of the segment each sample belongs to.
    """
    length = np.hypot(*(p1 - p0).T)
    n_full = np.floor(length / step_m).astype(np.int64)
    # samples k * step for k = 0..n_full that are not merged with the endpoint
    n_inner = n_full + (length - n_full * step_m > _MERGE_TOL * step_m)
    n_inner = np.maximum(n_inner, 1)  # the start is always a sample
    n_inner[length == 0] = 0
    counts = n_inner + 1
    segment = np.repeat(np.arange(len(p0)), counts)
    first = np.cumsum(counts) - counts
    k = np.arange(segment.size) - first[segment]
    s = k * step_m
    last = first + counts - 1
    s[last] = length
    safe = np.where(length > 0, length, 1.0)
    frac = s / safe[segment]
    pts = p0[segment] + frac[:, None] * (p1 - p0)[segment]
    pts[last] = p1
    return pts, segment


def _gated_segment_interference(
    p0: np.ndarray, p1: np.ndarray, step_m: float, field: _RadioField
) -> np.ndarray:
    """Objective interference sum_t sum_j I_j beta_j at the samples of straight segments.

    Equal to evaluating ``field.interference_w`` at the samples of
    :func:`_segment_samples`, but only the samples near each disk the segment
    crosses are generated (the others have beta_j = 0): with many edges and
    jammers this is what keeps the H1 edge costs of eq. (7) cheap.

    Parameters
    ----------
    p0, p1 : ndarray of shape (E, 2)
    step_m : float
    field : _RadioField

    Returns
    -------
    ndarray of shape (E,)
    """
    n_edges = len(p0)
    out = np.zeros(n_edges)
    if not field.n_jammers or not n_edges:
        return out
    near = _point_segment_distance(p0, p1, field.jammer_xy)
    e_idx, j_idx = np.nonzero(near <= field.radius_m)
    if not len(e_idx):
        return out
    d_all = p1 - p0
    length = np.hypot(*d_all.T)[e_idx]
    safe = np.where(length > 0, length, 1.0)
    rel = field.jammer_xy[j_idx] - p0[e_idx]
    along = (rel * d_all[e_idx]).sum(-1) / safe
    half = np.sqrt(np.maximum(field.radius_m[j_idx] ** 2 - ((rel**2).sum(-1) - along**2), 0.0))
    n_full = np.floor(length / step_m).astype(np.int64)
    n_inner = n_full + (length - n_full * step_m > _MERGE_TOL * step_m)
    n_inner = np.maximum(n_inner, 1)  # the start is always a sample
    n_inner[length == 0] = 0
    # one spare sample on each side: the exact gate below decides, as in the full sweep
    k_lo = np.maximum(np.floor((along - half) / step_m).astype(np.int64) - 1, 0)
    k_hi = np.minimum(np.ceil((along + half) / step_m).astype(np.int64) + 1, n_inner - 1)
    counts = np.maximum(k_hi - k_lo + 1, 0)
    pair = np.repeat(np.arange(len(e_idx)), counts)
    first = np.cumsum(counts) - counts
    k = k_lo[pair] + np.arange(pair.size) - first[pair]
    # same arithmetic as _segment_samples, so the points are bitwise the same
    s = k * step_m
    pts = p0[e_idx][pair] + (s / safe[pair])[:, None] * d_all[e_idx][pair]
    pts = np.concatenate([pts, p1[e_idx]])  # every segment's last sample is its end
    jam = np.concatenate([j_idx[pair], j_idx])
    edge = np.concatenate([e_idx[pair], e_idx])
    h2 = ((pts - field.jammer_xy[jam]) ** 2).sum(-1)
    d2 = h2 + field.altitude_m**2
    pl = 1.0 / d2 if field.exponent == 2.0 else d2 ** (-field.exponent / 2.0)
    inter = field.jammer_power_w[jam] * pl * (np.sqrt(h2) <= field.radius_m[jam])
    return np.bincount(edge, weights=inter, minlength=n_edges)


def _polyline_length(poly: np.ndarray) -> float:
    return float(np.hypot(*np.diff(poly, axis=0).T).sum()) if len(poly) > 1 else 0.0


# --------------------------------------------------------------------------- radio field


class _RadioField:
    """Numpy twin of :class:`~gdbn.datasets.channel.Channel` for static jammers.

    The planner evaluates the channel at tens of thousands of points per
    mission; numpy on small arrays avoids torch's per-call overhead. The
    formulas are those of eqs. (1)-(4) and (6) (a test checks the agreement).
    ``radius_pad_m`` grows every gating radius (the planner's safety margin).
    """

    def __init__(self, scenario: Scenario, *, with_jammers: bool = True, radius_pad_m: float = 0.0):
        ch = scenario.channel
        self.altitude_m = float(scenario.uav.altitude_m)
        self.exponent = float(ch.path_loss_exponent)
        self.bs_xy = np.asarray(scenario.base_station.position, dtype=np.float64)
        self.bs_power_w = float(scenario.base_station.power_w)
        self.g_los = 10.0 ** (-ch.beta_los_db / 10.0)
        self.g_nlos = 10.0 ** (-ch.beta_nlos_db / 10.0)
        self.los = ch.los
        self.noise_w = 1e-3 * 10.0 ** (ch.noise_power_dbm / 10.0)
        self.sinr_min_db = float(ch.sinr_min_db)
        self.sinr_min = 10.0 ** (ch.sinr_min_db / 10.0)
        self.gated = ch.jamming == "gated"
        jams = scenario.jammers if with_jammers else []
        self.jammer_xy = np.array([j.position for j in jams], dtype=np.float64).reshape(-1, 2)
        self.jammer_power_w = np.array([j.power_w for j in jams], dtype=np.float64)
        self.radius_m = np.array([j.radius_m for j in jams], dtype=np.float64) + radius_pad_m

    @property
    def n_jammers(self) -> int:
        return len(self.jammer_power_w)

    def signal_w(self, xy: np.ndarray) -> np.ndarray:
        """Received CBS power, shape (...) for ``xy`` of shape (..., 2)."""
        h2 = ((xy - self.bs_xy) ** 2).sum(-1)
        d = np.sqrt(h2 + self.altitude_m**2)
        if self.los.model == "fixed":
            p_los = self.los.p_los
        else:
            theta = np.degrees(np.arcsin(self.altitude_m / d))
            p_los = 1.0 / (1.0 + self.los.a * np.exp(-self.los.b * (theta - self.los.a)))
        gain = p_los * self.g_los + (1.0 - p_los) * self.g_nlos
        pl = 1.0 / (d * d) if self.exponent == 2.0 else d ** (-self.exponent)
        return self.bs_power_w * gain * pl

    def _raw(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Raw I_j of eq. (3) and the horizontal distances, both of shape (..., J)."""
        h2 = ((xy[..., None, :] - self.jammer_xy) ** 2).sum(-1)
        d2 = h2 + self.altitude_m**2
        # alpha = 2 (the default) is a reciprocal; a general power costs ~5x more
        pl = 1.0 / d2 if self.exponent == 2.0 else d2 ** (-self.exponent / 2.0)
        return self.jammer_power_w * pl, np.sqrt(h2)

    def interference_w(self, xy: np.ndarray, gated: bool = True) -> np.ndarray:
        """Interference from each jammer, shape (..., J) for ``xy`` of shape (..., 2).

        ``gated=True`` gives I_j beta_j, the summand of objective (5) under
        either jamming model; ``gated=False`` the raw I_j of eq. (3).
        """
        raw, h = self._raw(xy)
        return raw * (h <= self.radius_m) if gated else raw

    def evaluate(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Objective interference and (5d) violation at ``xy`` (..., 2).

        Returns
        -------
        interference_w : ndarray of shape (...)
            sum_j I_j beta_j, the objective's summand (gated under both models).
        violation : ndarray of shape (...)
            Whether the SINR is below Gamma_min; under the physical model the
            SINR feels every jammer, under the gated one only those in range.
        """
        if not self.n_jammers:
            zero = np.zeros(xy.shape[:-1])
            return zero, self.violation(self.signal_w(xy), zero)
        raw, h = self._raw(xy)
        gated = (raw * (h <= self.radius_m)).sum(-1)
        felt = gated if self.gated else raw.sum(-1)
        return gated, self.violation(self.signal_w(xy), felt)

    def violation(self, signal_w: np.ndarray, felt_w: np.ndarray) -> np.ndarray:
        """Whether (5d) fails, from signal and summed felt interference (same shape)."""
        return 10.0 * np.log10(signal_w / (felt_w + self.noise_w)) < self.sinr_min_db


# --------------------------------------------------------------------------- tangent graph


def _point_segment_distance(p0: np.ndarray, p1: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Distance from every centre to every segment.

    Parameters
    ----------
    p0, p1 : ndarray of shape (E, 2)
    c : ndarray of shape (M, 2)

    Returns
    -------
    ndarray of shape (E, M)
    """
    d = p1 - p0
    l2 = (d**2).sum(-1)
    rel = c[None, :, :] - p0[:, None, :]
    t = (rel * d[:, None, :]).sum(-1) / np.where(l2 > 0, l2, 1.0)[:, None]
    t = np.clip(t, 0.0, 1.0)
    closest = p0[:, None, :] + t[..., None] * d[:, None, :]
    return np.hypot(*(c[None] - closest).transpose(2, 0, 1))


def _unit(angle: np.ndarray) -> np.ndarray:
    return np.stack([np.cos(angle), np.sin(angle)], axis=-1)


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


# --------------------------------------------------------------------------- records


class _Leg(NamedTuple):
    poly: np.ndarray  # (K, 2) waypoints before resampling
    evasive: bool
    jammers: tuple[int, ...]  # jammers whose disk the straight leg crosses


@dataclass(frozen=True, eq=False)
class Demonstration:
    """One expert demonstration L_k^(h) = (high-level order, low-level trajectory).

    Attributes
    ----------
    hypothesis : int
        0 (nominal, H0) or 1 (jammed, H1).
    order : ndarray of shape (M + 1,)
        Node order flown, starting at 0 (the start); ``M`` is the number of
        targets live at step 0 (``M = N`` in the default scenarios). Under
        H1 it is the H0 order, as the paper prescribes.
    tour : ndarray of shape (M + 1,)
        The eq. (7) tour under this hypothesis (for H0 equal to ``order``);
        under H1 it is recorded for reference, not flown.
    path_xy : ndarray of shape (T, 2)
        Points every ``step_m`` metres along the flown path, restarting at
        every region: each leg's last gap is shorter (``<= step_m``) so every
        region position appears exactly. Starts and ends at the start.
    leg : ndarray of shape (T,)
        Leg index k (from ``order[k]`` to ``order[(k + 1) % len(order)]``) of
        each point; a region's arrival point belongs to the leg that reaches
        it, ``path_xy[0]`` to leg 0.
    leg_jammer : ndarray of shape (T,)
        On evasive legs, the jammer nearest to the point among those whose
        disk the straight leg crosses (under the physical model, if it
        crosses none, the one whose interference along it is largest);
        -1 on nominal (straight) legs and under H0.
    target_at : ndarray of shape (T,)
        0-based index into ``scenario.targets`` of the region reached at this
        point, -1 elsewhere.
    feasible : bool
        Whether SINR >= Gamma_min held at every point (5d) in the scenario's
        world. Both demonstrations are measured with the scenario's true
        channel, jammers included, so an H0 demonstration whose straight legs
        cross a disk is flagged infeasible: the nominal plan is unsafe there.
    sinr_db : ndarray of shape (T,)
        True SINR of eq. (4) along the path (scenario's channel, point t at step t).
    interference_w : ndarray of shape (T,)
        Felt interference sum_j I_j beta_j per point.
    waypoints : tuple of ndarray of shape (K_k, 2)
        Per-leg polyline before resampling.
    leg_evasive : ndarray of shape (M + 1,)
        Whether each leg deviates from the straight segment.
    leg_jammers : tuple of tuple of int
        Per leg, the jammers whose disk the straight leg crosses (H1, evasive legs).
    length_m : float
        Flown path length (along the waypoint polylines).
    total_interference_w : float
        sum_t sum_j I_j beta_j over the points of ``path_xy``.
    objective : float
        ``lambda_1 * length_m + lambda_2 * total_interference_w``, objective (5),
        in the scenario's world.

    References
    ----------
    Section III-A (expert demonstration generation), eqs. (5) and (7).
    """

    hypothesis: int
    order: np.ndarray
    tour: np.ndarray
    path_xy: np.ndarray
    leg: np.ndarray
    leg_jammer: np.ndarray
    target_at: np.ndarray
    feasible: bool
    sinr_db: np.ndarray
    interference_w: np.ndarray
    waypoints: tuple[np.ndarray, ...]
    leg_evasive: np.ndarray
    leg_jammers: tuple[tuple[int, ...], ...]
    length_m: float
    total_interference_w: float
    objective: float

    @property
    def n_steps(self) -> int:
        """Number of points T."""
        return int(self.path_xy.shape[0])


# --------------------------------------------------------------------------- planner


class ExpertPlanner:
    """The expert of Section III-A for one scenario, with full knowledge of the jammers.

    Parameters
    ----------
    scenario : Scenario
    grid_m : float
        Cell size of the local grid planner (physical jamming model, and the
        fallback when the jamming disks leave no free path).
    margin_m : float
        Safety margin added to every jamming radius when planning, so that
        resampled points never land inside a disk.
    arc_tol_m : float
        Largest distance between an arc around a disk and its chords.

    Notes
    -----
    Results are cached: :meth:`tour`, :meth:`edge_costs` and
    :meth:`demonstrate` compute once per hypothesis.
    """

    def __init__(
        self,
        scenario: Scenario,
        *,
        grid_m: float = 4.0,
        margin_m: float = 1.0,
        arc_tol_m: float = 0.02,
    ):
        if not isinstance(scenario, Scenario):
            raise ValueError(f"scenario: expected a Scenario, got {type(scenario).__name__}")
        self.scenario = scenario
        self.grid_m = _check_positive("grid_m", grid_m)
        if isinstance(margin_m, bool) or not (
            isinstance(margin_m, (int, float)) and math.isfinite(margin_m) and margin_m >= 0
        ):
            raise ValueError(f"margin_m: expected a finite number >= 0, got {margin_m!r}")
        self.margin_m = float(margin_m)
        self.arc_tol_m = _check_positive("arc_tol_m", arc_tol_m)
        if self.margin_m > 0 and self.arc_tol_m >= self.margin_m:
            raise ValueError(
                f"arc_tol_m: expected less than margin_m ({self.margin_m:g}), got {arc_tol_m!r}"
            )
        self.step_m = float(scenario.uav.step_m)
        self.lambda_distance = float(scenario.objective.lambda_distance)
        self.lambda_interference = float(scenario.objective.lambda_interference)
        self.nodes_xy = np.array(
            [scenario.start] + [t.position for t in scenario.targets], dtype=np.float64
        )
        self.live = np.array([True] + [t.appear_step == 0 for t in scenario.targets])
        self.area_m = np.asarray(scenario.area_m, dtype=np.float64)
        self.field = _RadioField(scenario)
        self.plan_field = _RadioField(scenario, radius_pad_m=self.margin_m)
        self._costs: dict[int, np.ndarray] = {}
        self._tours: dict[int, np.ndarray] = {}
        self._demos: dict[int, Demonstration] = {}
        self._forbidden: np.ndarray | None = None
        self._true_channel = None
        self._nominal_channel = None

    # ------------------------------------------------------------------ high level

    @staticmethod
    def _check_hypothesis(hypothesis: int) -> int:
        if isinstance(hypothesis, bool) or hypothesis not in (0, 1):
            raise ValueError(f"hypothesis: expected 0 or 1, got {hypothesis!r}")
        return int(hypothesis)

    def edge_costs(self, hypothesis: int) -> np.ndarray:
        """Edge costs c_nm of eq. (7) between all nodes (start and every target).

        Parameters
        ----------
        hypothesis : int
            0: horizontal distance. 1: ``lambda_distance * d_nm +
            lambda_interference * sum_t sum_j I_j beta_j(t)`` over the
            ``step_m`` samples of the straight edge.

        Returns
        -------
        ndarray of shape (N + 1, N + 1)
            Symmetric, zero diagonal (the H1 samples run from the lower to
            the higher node id).

        References
        ----------
        Eq. (7).
        """
        h = self._check_hypothesis(hypothesis)
        if h in self._costs:
            return self._costs[h].copy()
        dist = distance_matrix(self.nodes_xy)
        if h == 0:
            cost = dist
        else:
            cost = self.lambda_distance * dist
            if self.field.n_jammers:
                i, j = np.triu_indices(len(self.nodes_xy), k=1)
                total = _gated_segment_interference(
                    self.nodes_xy[i], self.nodes_xy[j], self.step_m, self.field
                )
                extra = np.zeros_like(cost)
                extra[i, j] = total
                extra[j, i] = total
                cost = cost + self.lambda_interference * extra
        self._costs[h] = cost
        return cost.copy()

    def tour(self, hypothesis: int) -> np.ndarray:
        """Solve the eq. (7) tour over the start and the targets live at step 0.

        2-opt with Or-opt moves from a nearest-neighbour start. Under H1 the
        search is also started from the H0 tour and the cheaper local optimum
        is kept, so the recorded H1 tour never costs more under H1 edge costs
        than the H0 order that is flown.

        Returns
        -------
        ndarray of shape (M + 1,)
            Node ids, starting at 0 (the closing edge back to 0 is implied).
        """
        h = self._check_hypothesis(hypothesis)
        if h in self._tours:
            return self._tours[h].copy()
        live = np.flatnonzero(self.live)
        cost = self.edge_costs(h)[np.ix_(live, live)]
        local = solve_tour(cost)
        if h == 1:
            pos = {int(n): k for k, n in enumerate(live)}
            seeded = two_opt(np.array([pos[int(n)] for n in self.tour(0)]), cost)
            if tour_cost(seeded, cost) < tour_cost(local, cost):
                local = seeded
        self._tours[h] = live[local]
        return self._tours[h].copy()

    # ------------------------------------------------------------------ low level

    def _forbidden_disks(self) -> np.ndarray:
        """Jammers whose disk (5d) may forbid: SINR < Gamma_min somewhere inside.

        Conservative test: the weakest CBS signal in the disk (its point
        farthest from the CBS; the signal falls with horizontal distance under
        both LoS models) against the strongest interference (above the jammer).
        """
        if self._forbidden is None:
            f = self.field
            away = f.jammer_xy - f.bs_xy
            norm = np.hypot(away[:, 0], away[:, 1])
            away = np.where(norm[:, None] > 0, away / np.where(norm > 0, norm, 1.0)[:, None], 0.0)
            far = f.jammer_xy + f.radius_m[:, None] * away
            worst = f.jammer_power_w * f.altitude_m ** (-f.exponent)
            self._forbidden = f.violation(f.signal_w(far), worst)
        return self._forbidden

    def _leaves_area(self, poly: np.ndarray) -> bool:
        """Whether a polyline's vertices leave the area (the env would clip the UAV back in)."""
        return bool(((poly < -1e-6) | (poly > self.area_m + 1e-6)).any())

    def _score(self, poly: np.ndarray) -> tuple[int, float]:
        """Score a leg: (number of (5d) violations, objective (5)) of its resampled points."""
        inter, viol = self.field.evaluate(resample_polyline(poly, self.step_m))
        cost = self.lambda_distance * _polyline_length(poly) + self.lambda_interference * float(
            inter.sum()
        )
        return int(viol.sum()), cost

    def _tangent_path(self, a: np.ndarray, b: np.ndarray, allowed: np.ndarray) -> np.ndarray | None:
        """Shortest path a -> b around the (margin-grown) disks of ``allowed`` jammers.

        Disks are added lazily: first those the straight segment cuts, then
        any the current path cuts, until the path is clear of all of them.
        An end inside a disk leaves it radially (the shortest exposure).
        """
        f = self.plan_field
        centers = f.jammer_xy[allowed]
        radii = f.radius_m[allowed].copy()
        true_r = self.field.radius_m[allowed]
        head, tail = [a], [b]
        keep = np.ones(len(radii), dtype=bool)
        da = np.hypot(*(a - centers).T)
        db = np.hypot(*(b - centers).T)
        keep &= ~((da < radii) & (db < radii))  # both ends in one disk: go straight through it
        exits = {}
        for end, dist, is_a in ((a, da, True), (b, db, False)):
            for k in np.flatnonzero(keep & (dist < radii)):
                if dist[k] > true_r[k]:
                    # inside the margin only: shrink the margin so the end sits on the circle
                    radii[k] = dist[k] * (1.0 - 1e-9)
                    continue
                other = b if is_a else a
                u = end - centers[k] if dist[k] > 1e-9 else other - centers[k]
                nu = math.hypot(*u)
                u = u / nu if nu > 0 else np.array([1.0, 0.0])
                exits[(k, is_a)] = centers[k] + radii[k] * (1.0 + 1e-9) * u
        for (k, is_a), e in exits.items():
            others = np.hypot(*(e - centers).T) < radii
            others[k] = False
            if (others & keep).any():
                keep[k] = False  # overlapping disks around an end: cross this one straight
                continue
            (head if is_a else tail).append(e)
        a2, b2 = head[-1], tail[-1]
        centers, radii = centers[keep], radii[keep]
        if len(radii) == 0:
            return np.array([*head, *tail[::-1]])
        active = _point_segment_distance(a2[None], b2[None], centers)[0] < radii - 1e-9
        poly = np.array([a2, b2])
        for _ in range(len(radii) + 1):
            if not active.any():
                break
            poly = _tangent_graph_path(a2, b2, centers[active], radii[active], self.arc_tol_m)
            if poly is None:
                return None
            rest = np.flatnonzero(~active)
            if rest.size == 0:
                break
            dist = _point_segment_distance(poly[:-1], poly[1:], centers[rest]).min(0)
            hit = rest[dist < radii[rest] - 2.0 * self.arc_tol_m]
            if hit.size == 0:
                break
            active[hit] = True
        return np.concatenate([np.array(head), poly[1:-1], np.array(tail[::-1])])

    def _density(self, xy: np.ndarray, penalty: float) -> np.ndarray:
        """Objective (5) per metre at ``xy`` (..., 2), plus ``penalty`` where (5d) fails."""
        inter, viol = self.plan_field.evaluate(xy)
        return (
            self.lambda_distance + self.lambda_interference * inter / self.step_m + penalty * viol
        )

    def _penalty(self) -> float:
        f = self.field
        dearest = self.lambda_distance + self.lambda_interference * float(
            (f.jammer_power_w * f.altitude_m ** (-f.exponent)).sum()
        ) / self.step_m
        return _VIOLATION_WEIGHT * dearest + 1.0

    def _grid_path(self, a: np.ndarray, b: np.ndarray, max_nodes: int = 40_000) -> np.ndarray:
        """Dijkstra on a local 16-neighbour grid of per-cell costs, then string pulling.

        The box spans the leg plus a pad of a third of its length (at least
        three jamming radii), so detours stay local. Cells are ``grid_m``
        wide unless the box would exceed ``max_nodes``.
        """
        length = math.hypot(*(b - a))
        r_max = float(self.plan_field.radius_m.max()) if self.plan_field.n_jammers else 0.0
        pad = max(length / 3.0, 3.0 * r_max, 10.0 * self.grid_m)
        # the UAV cannot leave the area (the env clips it), so neither may the grid
        lo = np.maximum(np.minimum(a, b) - pad, 0.0)
        hi = np.minimum(np.maximum(a, b) + pad, self.area_m)
        penalty = self._penalty()
        coarse = np.stack(
            np.meshgrid(*(np.linspace(lo[k], hi[k], 41) for k in range(2)), indexing="xy"), -1
        )
        if np.all(self._density(coarse, penalty) >= penalty):
            # (5d) fails in the whole box (the physical model with strong jammers):
            # violations cannot be traded for length, so the straight leg is best.
            return np.array([a, b])
        h = max(self.grid_m, math.sqrt(float(np.prod(hi - lo)) / max_nodes))
        nx = int(math.ceil((hi[0] - lo[0]) / h)) + 1
        ny = int(math.ceil((hi[1] - lo[1]) / h)) + 1
        gx = lo[0] + h * np.arange(nx)
        gy = lo[1] + h * np.arange(ny)
        grid = np.stack(np.meshgrid(gx, gy, indexing="xy"), -1)  # (ny, nx, 2)
        w = self._density(grid, penalty)
        ids = np.arange(nx * ny).reshape(ny, nx)
        rows, cols, vals = [], [], []
        for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1), (1, 2), (2, 1), (1, -2), (2, -1)):
            # every neighbour offset once; the reverse direction is added explicitly
            x0, x1 = max(0, -dx), nx - max(0, dx)
            u = ids[: ny - dy, x0:x1]
            v = ids[dy:, x0 + dx : x1 + dx]
            cost = 0.5 * (w.ravel()[u] + w.ravel()[v]) * h * math.hypot(dx, dy)
            rows += [u.ravel(), v.ravel()]
            cols += [v.ravel(), u.ravel()]
            vals += [cost.ravel(), cost.ravel()]
        vals_all = np.maximum(np.concatenate(vals), 1e-12)
        graph = csr_matrix(
            (vals_all, (np.concatenate(rows), np.concatenate(cols))), shape=(nx * ny, nx * ny)
        )

        def nearest(p):
            ix = int(np.clip(round((p[0] - lo[0]) / h), 0, nx - 1))
            iy = int(np.clip(round((p[1] - lo[1]) / h), 0, ny - 1))
            return int(ids[iy, ix])

        src, dst = nearest(a), nearest(b)
        _, pred = dijkstra(graph, directed=True, indices=src, return_predecessors=True)
        chain = [dst]
        while chain[-1] != src and pred[chain[-1]] >= 0:
            chain.append(int(pred[chain[-1]]))
        flat = grid.reshape(-1, 2)
        poly = np.concatenate([a[None], flat[chain[::-1]], b[None]])
        return self._pull_string(poly, penalty)

    def _pull_string(self, poly: np.ndarray, penalty: float) -> np.ndarray:
        """Cost-aware string pulling: replace sub-paths by chords that cost no more.

        From each kept vertex, jump to the farthest later vertex whose chord
        costs no more (objective plus violation penalty, midpoint rule at
        half-step spacing) than the sub-path it replaces.
        """
        hs = 0.5 * min(self.step_m, self.grid_m)

        def line_costs(p0, p1):
            pts, seg = _segment_samples(p0, p1, hs)
            # midpoint rule on the sample intervals of each chord
            same = seg[1:] == seg[:-1]
            mid = 0.5 * (pts[1:] + pts[:-1])[same]
            dl = np.hypot(*(pts[1:] - pts[:-1])[same].T)
            c = self._density(mid, penalty) * dl
            return np.bincount(seg[1:][same], weights=c, minlength=len(p0))

        seg_cost = line_costs(poly[:-1], poly[1:])
        cum = np.concatenate([[0.0], np.cumsum(seg_cost)])
        keep = [0]
        i, n = 0, len(poly)
        while i < n - 1:
            js = np.arange(i + 2, n)
            nxt = i + 1
            if js.size:
                chord = line_costs(np.repeat(poly[i][None], len(js), 0), poly[js])
                ok = chord <= (cum[js] - cum[i]) * (1.0 + 1e-9) + 1e-12
                if ok.any():
                    nxt = int(js[np.flatnonzero(ok)[-1]])
            keep.append(nxt)
            i = nxt
        return poly[keep]

    def _plan_leg(self, a: np.ndarray, b: np.ndarray) -> _Leg:
        f = self.field
        straight = np.array([a, b])
        if not f.n_jammers:
            return _Leg(straight, False, ())
        if f.gated:
            # Fast path: no sample can fall in a disk the segment misses, and outside
            # the disks the SINR is nominal, whose minimum on a segment is at the end
            # farthest from the CBS (the signal falls with horizontal distance).
            clear = (_point_segment_distance(a[None], b[None], f.jammer_xy)[0] > f.radius_m).all()
            if clear and not f.violation(f.signal_w(straight), np.zeros(2)).any():
                return _Leg(straight, False, ())
        pts = resample_polyline(straight, self.step_m)
        inter, viol = f.evaluate(pts)
        if not viol.any() and not inter.any():
            return _Leg(straight, False, ())
        inside = np.hypot(*(pts[:, None, :] - f.jammer_xy).transpose(2, 0, 1)) <= f.radius_m
        crossed = tuple(int(k) for k in np.flatnonzero(inside.any(0)))
        if not crossed:
            # physical model: the SINR floor fails outside every disk; name the loudest jammer
            crossed = (int(np.argmax(f.interference_w(pts, gated=False).sum(0))),)
        candidates = [straight]
        everyone = np.arange(f.n_jammers)
        forbidden = np.flatnonzero(self._forbidden_disks())
        subsets = [everyone]
        if f.gated and 0 < len(forbidden) < f.n_jammers:
            subsets.append(forbidden)  # cross the disks whose jammer leaves (5d) intact
        left_area = False
        for allowed in subsets:
            path = self._tangent_path(a, b, allowed)
            if path is not None and self._leaves_area(path):
                # a disk near the border: the tangent path's shortest side lies
                # outside the area; the grid (bounded by the area) finds the other
                left_area = True
            elif path is not None:
                candidates.append(path)
        scores = [self._score(p) for p in candidates]
        best = min(range(len(candidates)), key=lambda k: scores[k])
        if scores[best][0] > 0 and (not f.gated or len(candidates) == 1 or left_area):
            # Physical model (a smooth SINR field), or disks that separate the leg's
            # ends: the grid planner minimises violations first, the objective second.
            # (Under the gated model a tangent path whose only violations sit at an
            # end inside a disk is already the shortest exposure.)
            grid = self._grid_path(a, b)
            s = self._score(grid)
            if s < scores[best]:
                candidates.append(grid)
                scores.append(s)
                best = len(candidates) - 1
        if best == 0:
            return _Leg(straight, False, ())
        return _Leg(candidates[best], True, crossed)

    def evasive_leg(self, a_xy, b_xy) -> np.ndarray:
        """Plan the H1 trajectory of one leg, as a polyline before resampling.

        Minimises ``lambda_1 * length + lambda_2 * interference`` subject to
        SINR >= Gamma_min where a path satisfying it exists; otherwise the
        path with the fewest violating samples, then the least cost. A leg
        that is already clear stays straight.

        Parameters
        ----------
        a_xy, b_xy : array_like of shape (2,)

        Returns
        -------
        ndarray of shape (K, 2)
            Starts exactly at ``a_xy`` and ends exactly at ``b_xy``.

        References
        ----------
        Objective (5) with constraint (5d).
        """
        a = np.asarray(a_xy, dtype=np.float64)
        b = np.asarray(b_xy, dtype=np.float64)
        for name, p in (("a_xy", a), ("b_xy", b)):
            if p.shape != (2,) or not np.all(np.isfinite(p)):
                raise ValueError(f"{name}: expected 2 finite coordinates, got {p!r}")
        return self._plan_leg(a, b).poly.copy()

    def _channel(self, hypothesis: int = 1):
        # D0 holds demonstrations under nominal conditions (the paper's
        # "Dataset 1"): the H0 flight is measured in the jammer-free world.
        if hypothesis == 0:
            if self._nominal_channel is None:
                from gdbn.datasets.channel import Channel

                self._nominal_channel = Channel(self.scenario.model_copy(update={"jammers": []}))
            return self._nominal_channel
        if self._true_channel is None:
            from gdbn.datasets.channel import Channel

            self._true_channel = Channel(self.scenario)
        return self._true_channel

    def demonstrate(self, hypothesis: int) -> Demonstration:
        """Fly the expert demonstration under one hypothesis.

        Under H0 the H0 tour is flown with straight legs in the jammer-free
        (nominal) world, so its SINR is the nominal one and its interference
        zero; under H1 the same order is flown with evasive legs
        (:meth:`evasive_leg`) in the true, jammed world.

        Returns
        -------
        Demonstration

        References
        ----------
        Section III-A; problem (5).
        """
        h = self._check_hypothesis(hypothesis)
        if h in self._demos:
            return self._demos[h]
        order = self.tour(0)
        n = len(order)
        legs = []
        for k in range(n):
            a = self.nodes_xy[order[k]]
            b = self.nodes_xy[order[(k + 1) % n]]
            legs.append(_Leg(np.array([a, b]), False, ()) if h == 0 else self._plan_leg(a, b))
        chunks, leg_ids, jam_ids, targets = [], [], [], []
        for k, lg in enumerate(legs):
            pts = resample_polyline(lg.poly, self.step_m)
            if k == 0:
                chunks.append(pts[:1])
                leg_ids.append(np.zeros(1, dtype=np.int64))
                jam_ids.append(np.full(1, -1, dtype=np.int64))
                targets.append(np.full(1, -1, dtype=np.int64))
            # A zero-length leg (two regions at one spot) still gets its arrival point.
            body = pts[1:] if len(pts) > 1 else pts
            chunks.append(body)
            leg_ids.append(np.full(len(body), k, dtype=np.int64))
            if lg.evasive and lg.jammers:
                cand = np.array(lg.jammers)
                d = np.hypot(*(body[:, None, :] - self.field.jammer_xy[cand]).transpose(2, 0, 1))
                jam_ids.append(cand[np.argmin(d, axis=1)].astype(np.int64))
            else:
                jam_ids.append(np.full(len(body), -1, dtype=np.int64))
            t = np.full(len(body), -1, dtype=np.int64)
            dest = int(order[(k + 1) % n])
            if dest != 0:
                t[-1] = dest - 1
            targets.append(t)
        if jam_ids and legs[0].evasive and legs[0].jammers:
            # the start point belongs to leg 0: label it like leg 0's first point
            jam_ids[0][0] = jam_ids[1][0]
        path = np.concatenate(chunks)
        trace = self._channel(h).evaluate(path)
        sinr_db = trace.sinr_db.numpy().astype(np.float64)
        felt = trace.effective_interference_w.numpy().astype(np.float64)
        length = float(sum(_polyline_length(lg.poly) for lg in legs))
        total = float(felt.sum())
        demo = Demonstration(
            hypothesis=h,
            order=order,
            tour=self.tour(h),
            path_xy=path,
            leg=np.concatenate(leg_ids),
            leg_jammer=np.concatenate(jam_ids),
            target_at=np.concatenate(targets),
            feasible=bool(np.all(sinr_db >= self.scenario.channel.sinr_min_db)),
            sinr_db=sinr_db,
            interference_w=felt,
            waypoints=tuple(lg.poly for lg in legs),
            leg_evasive=np.array([lg.evasive for lg in legs], dtype=bool),
            leg_jammers=tuple(lg.jammers for lg in legs),
            length_m=length,
            total_interference_w=total,
            objective=self.lambda_distance * length + self.lambda_interference * total,
        )
        self._demos[h] = demo
        return demo


def expert_demonstrations(
    scenario: Scenario, **planner_kwargs
) -> tuple[Demonstration, Demonstration]:
    """Return the expert's H0 and H1 demonstrations of one scenario.

    Parameters
    ----------
    scenario : Scenario
    **planner_kwargs
        Passed to :class:`ExpertPlanner` (``grid_m``, ``margin_m``, ``arc_tol_m``).

    Returns
    -------
    (Demonstration, Demonstration)
        Under H0 and under H1.
    """
    planner = ExpertPlanner(scenario, **planner_kwargs)
    return planner.demonstrate(0), planner.demonstrate(1)
