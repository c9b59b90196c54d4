"""The expert's grid planner: Dijkstra on per-cell costs, then cost-aware string pulling.

This module owns the fallback of the evasive-leg planner for the cases the
tangent graph cannot answer: the physical jamming model (a smooth SINR
field) and disks that leave no free path. A local grid of 16-neighbour
moves carries objective (5) per metre plus a violation penalty that makes
(5d) lexicographically first; :func:`scipy.sparse.csgraph.dijkstra` finds
the cheapest grid path (tens of thousands of nodes: a compiled shortest
path, not networkx), and string pulling straightens it where a chord costs
no more.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from gdbn.datasets import physics
from gdbn.datasets.expert.polyline import _segment_samples
from gdbn.datasets.expert.radio import _RadioField

__all__ = ["GridPlanner"]

# A violation metre costs this many times the dearest nominal metre in the grid
# planner: (5d) is lexicographically first, the objective second.
_VIOLATION_WEIGHT = 1e4


class GridPlanner:
    """Cheapest leg on a local grid of objective (5) per metre, (5d) first.

    Parameters
    ----------
    field : _RadioField
        The true radio field (its jammers set the violation penalty).
    plan_field : _RadioField
        The field planned against (radii grown by the safety margin).
    lambda_distance, lambda_interference : float
        Weights of objective (5).
    step_m : float
        Trajectory step; interference per sample becomes per metre through it.
    grid_m : float
        Cell size of the grid.
    area_m : ndarray of shape (2,)
        The mission area; the grid never leaves it.
    """

    def __init__(
        self,
        field: _RadioField,
        plan_field: _RadioField,
        *,
        lambda_distance: float,
        lambda_interference: float,
        step_m: float,
        grid_m: float,
        area_m: np.ndarray,
    ):
        self.field = field
        self.plan_field = plan_field
        self.lambda_distance = float(lambda_distance)
        self.lambda_interference = float(lambda_interference)
        self.step_m = float(step_m)
        self.grid_m = float(grid_m)
        self.area_m = np.asarray(area_m, dtype=np.float64)

    def density(self, xy: np.ndarray, penalty: float) -> np.ndarray:
        """Objective (5) per metre at ``xy`` (..., 2), plus ``penalty`` where (5d) fails."""
        inter, viol = self.plan_field.evaluate(xy)
        return (
            self.lambda_distance + self.lambda_interference * inter / self.step_m + penalty * viol
        )

    def penalty(self) -> float:
        """Cost of one violating metre: ``1e4`` times the dearest nominal metre, plus one."""
        f = self.field
        dearest = self.lambda_distance + self.lambda_interference * float(
            physics.interference_w(f.jammer_power_w, f.altitude_m, f.exponent).sum()
        ) / self.step_m
        return _VIOLATION_WEIGHT * dearest + 1.0

    def path(self, a: np.ndarray, b: np.ndarray, max_nodes: int = 40_000) -> np.ndarray:
        """Return the cheapest leg a -> b: grid Dijkstra, then string pulling.

        Dijkstra runs on a local 16-neighbour grid of per-cell costs.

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
        penalty = self.penalty()
        coarse = np.stack(
            np.meshgrid(*(np.linspace(lo[k], hi[k], 41) for k in range(2)), indexing="xy"), -1
        )
        if np.all(self.density(coarse, penalty) >= penalty):
            # (5d) fails in the whole box (the physical model with strong jammers):
            # violations cannot be traded for length, so the straight leg is best.
            return np.array([a, b])
        h = max(self.grid_m, math.sqrt(float(np.prod(hi - lo)) / max_nodes))
        nx = int(math.ceil((hi[0] - lo[0]) / h)) + 1
        ny = int(math.ceil((hi[1] - lo[1]) / h)) + 1
        gx = lo[0] + h * np.arange(nx)
        gy = lo[1] + h * np.arange(ny)
        grid = np.stack(np.meshgrid(gx, gy, indexing="xy"), -1)  # (ny, nx, 2)
        w = self.density(grid, penalty)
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
        return self.pull_string(poly, penalty)

    def pull_string(self, poly: np.ndarray, penalty: float) -> np.ndarray:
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
            c = self.density(mid, penalty) * dl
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

