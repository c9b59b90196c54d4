"""Polyline geometry of the active-inference agent's candidate paths.

This module owns the small, pure helpers the agent's leg planning and its
pricing of detours share: the distance of a point to a segment, the
tangent-arc path around one disk, the length of a polyline and the
resampling of polylines of different lengths to one tensor.
"""

from __future__ import annotations

import math

import numpy as np
import torch

__all__: list[str] = []


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    ab = b - a
    L2 = float(ab @ ab)
    u = 0.0 if L2 == 0 else min(max(float((p - a) @ ab) / L2, 0.0), 1.0)
    return float(np.hypot(*(p - (a + u * ab))))


def _arc_path(
    start: np.ndarray, goal: np.ndarray, centre: np.ndarray, radius: float, side: float,
    spacing_m: float = 2.0,
) -> np.ndarray | None:
    """Shortest path from ``start`` to ``goal`` around one disk on one side (None: not needed).

    A start inside the disk first moves radially to its edge; a goal inside it
    is reached radially from the edge. ``side`` +1 goes counter-clockwise
    around the centre, -1 clockwise.
    """
    def polar(p: np.ndarray) -> tuple[float, float]:
        v = p - centre
        return float(np.hypot(*v)), math.atan2(v[1], v[0])

    d_s, a_s = polar(start)
    d_g, a_g = polar(goal)
    if radius <= 0 or (d_s >= radius and d_g >= radius
                       and _segment_distance(centre, start, goal) >= radius):
        return None
    head, tail = [start], [goal]
    if d_s < radius:  # leave radially
        t_s = a_s
        head.append(centre + radius * np.array([math.cos(a_s), math.sin(a_s)]))
    else:
        t_s = a_s + side * math.acos(min(radius / d_s, 1.0))
    if d_g < radius:
        t_g = a_g
        tail.insert(0, centre + radius * np.array([math.cos(a_g), math.sin(a_g)]))
    else:
        t_g = a_g - side * math.acos(min(radius / d_g, 1.0))
    sweep = (side * (t_g - t_s)) % (2.0 * math.pi)
    n = max(2, int(math.ceil(sweep * radius / spacing_m)) + 1)
    ang = t_s + side * np.linspace(0.0, sweep, n)
    arc = centre + radius * np.stack([np.cos(ang), np.sin(ang)], -1)
    return np.vstack([np.asarray(head), arc, np.asarray(tail)])


def _outside_area(xy: np.ndarray, area_m: tuple[float, float], tol: float) -> np.ndarray:
    """Return which points ``xy`` (..., 2) lie more than ``tol`` outside the area, shape (...)."""
    width, height = area_m
    x, y = xy[..., 0], xy[..., 1]
    return (x < -tol) | (y < -tol) | (x > width + tol) | (y > height + tol)


def _polyline_length(poly: np.ndarray) -> float:
    return float(np.hypot(*np.diff(poly, axis=0).T).sum()) if len(poly) > 1 else 0.0


def _pad(polys: list[np.ndarray]) -> torch.Tensor:
    """Stack polylines of different lengths, resampled to a common count of points."""
    n = max(len(p) for p in polys)
    n = max(n, 2)
    out = np.empty((len(polys), n, 2))
    for i, p in enumerate(polys):
        seg = np.hypot(*np.diff(p, axis=0).T)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        t = np.linspace(0.0, s[-1], n)
        out[i, :, 0] = np.interp(t, s, p[:, 0])
        out[i, :, 1] = np.interp(t, s, p[:, 1])
    return torch.from_numpy(out)

