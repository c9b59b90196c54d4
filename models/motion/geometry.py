"""Plane geometry of Dictionary 2: leg frames, tangent envelopes and resampling.

This module owns the array-level geometry the motion dictionary shares
between its words, its candidate paths and its risk: the leg frame of a leg
from ``A`` to ``B``, the batched string pulling that joins a word's profile
to a leg's ends by tangents (:func:`_envelope`, with the upper hull it falls
back on) and the resampling of polylines to equally spaced points. See
``docs/design.md``, "Decisions on the paper's loose ends" (word transfer).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

_F64 = torch.float64


def _numpy(value: Any) -> np.ndarray:
    if isinstance(value, torch.Tensor):
        return value.detach().to(_F64).numpy()
    return np.asarray(value, dtype=np.float64)


def _point(value: Any, name: str) -> np.ndarray:
    t = _numpy(value)
    if t.shape != (2,) or not np.isfinite(t).all():
        raise ValueError(f"{name} must be 2 finite coordinates; got {value!r}")
    return t


def _leg_frame(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    d = np.asarray(b, dtype=np.float64) - np.asarray(a, dtype=np.float64)
    length = float(np.hypot(*d))
    u = d / length if length > 0 else np.array([1.0, 0.0])
    return u, np.array([-u[1], u[0]]), length


def _envelope(
    grid: np.ndarray,
    H: np.ndarray,
    xi_s: np.ndarray,
    eta_s: np.ndarray,
    xi_b: np.ndarray,
    eta_b: np.ndarray,
) -> np.ndarray:
    """Join profiles to a start and an end point by tangents (batched string pulling).

    Returns vertices of shape (n, G + 2, 2): the start, the profile points
    kept (the others collapsed onto the start or the end: zero-length
    segments) and the end. The start's tangent goes to the profile point of
    steepest slope seen from it, so every profile point in between lies
    below it; likewise for the end. The path therefore lies on or above every
    profile point strictly between the two ends' abscissae.
    """
    n, G = H.shape
    g = np.broadcast_to(grid, (n, G))
    valid = (g > xi_s[:, None] + 1e-12) & (g < xi_b[:, None] - 1e-12) & np.isfinite(H)
    Hf = np.where(valid, H, 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        slope_s = np.where(valid, (Hf - eta_s[:, None]) / (g - xi_s[:, None]), -np.inf)
        slope_b = np.where(valid, (Hf - eta_b[:, None]) / (xi_b[:, None] - g), -np.inf)
    k1 = slope_s.argmax(-1)
    k2 = slope_b.argmax(-1)
    best_s = slope_s[np.arange(n), k1]
    chord = (eta_b - eta_s) / np.maximum(xi_b - xi_s, 1e-12)
    straight = ~valid.any(-1) | (best_s <= chord + 1e-12)
    idx = np.arange(G)[None, :]
    keep = (idx >= k1[:, None]) & (idx <= k2[:, None]) & ~straight[:, None]
    start = np.stack([xi_s, eta_s], -1)
    end = np.stack([xi_b, eta_b], -1)
    prof = np.stack([g, Hf], -1)
    before = idx < np.where(straight, G, k1)[:, None]
    pts = np.where(keep[..., None], prof, np.where(before[..., None], start[:, None], end[:, None]))
    verts = np.concatenate([start[:, None], pts, end[:, None]], 1)
    for i in np.flatnonzero((k1 > k2) & ~straight):
        # The two tangents cross: a profile that is not concave; take its hull.
        verts[i] = _upper_hull(start[i], prof[i][valid[i]], end[i], G + 2)
    return verts


def _upper_hull(s: np.ndarray, pts: np.ndarray, e: np.ndarray, size: int) -> np.ndarray:
    """Upper convex hull from ``s`` to ``e`` over ``pts`` (sorted by x), padded to ``size``."""
    chain: list[np.ndarray] = []
    for p in [s, *pts, e]:
        while len(chain) >= 2:
            o, a = chain[-2], chain[-1]
            if (a[0] - o[0]) * (p[1] - o[1]) - (a[1] - o[1]) * (p[0] - o[0]) >= 0:
                chain.pop()  # a lies on or below the chord o -> p
            else:
                break
        chain.append(p)
    out = np.stack(chain)
    return np.concatenate([out, np.broadcast_to(out[-1], (size - len(out), 2))])


def _resample(verts: np.ndarray, P: int) -> tuple[np.ndarray, np.ndarray]:
    """Resample polylines (n, V, 2) to P points equally spaced along each; return their lengths."""
    n, V, _ = verts.shape
    seg = np.hypot(*np.diff(verts, axis=1).transpose(2, 0, 1))  # (n, V - 1)
    cum = np.concatenate([np.zeros((n, 1)), np.cumsum(seg, -1)], -1)  # (n, V)
    lengths = cum[:, -1]
    s = np.linspace(0.0, 1.0, P)[None, :] * lengths[:, None]
    # One searchsorted for all rows: shift each row past the previous one.
    offset = (np.arange(n) * (lengths.max() + 1.0))[:, None]
    j = np.searchsorted((cum + offset).reshape(-1), (s + offset).reshape(-1), side="right")
    j = (j.reshape(n, P) - 1 - np.arange(n)[:, None] * V).clip(0, V - 2)
    rows = np.arange(n)[:, None]
    sl = seg[rows, j]
    frac = np.where(sl > 0, (s - cum[rows, j]) / np.where(sl > 0, sl, 1.0), 0.0).clip(0.0, 1.0)
    p0, p1 = verts[rows, j], verts[rows, j + 1]
    out = p0 + frac[..., None] * (p1 - p0)
    out[:, 0], out[:, -1] = verts[:, 0], verts[:, -1]
    return out, lengths
