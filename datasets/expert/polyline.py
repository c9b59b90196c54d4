"""Polylines of the expert: resampling every ``step_m`` metres and segment geometry.

This module owns the arithmetic every expert path goes through:
:func:`resample_polyline` (the points a demonstration records), its
vectorised twin for many straight segments, and the distances between
segments and disk centres used by the tangent graph and the leg planner.
numpy only.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["resample_polyline"]

# Relative tolerance below which a last sample is merged with the polyline's end,
# so no two resampled points are closer than 1e-9 step (float noise, not geometry).
_MERGE_TOL = 1e-9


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


def _polyline_length(poly: np.ndarray) -> float:
    return float(np.hypot(*np.diff(poly, axis=0).T).sum()) if len(poly) > 1 else 0.0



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

