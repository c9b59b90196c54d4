"""Expected exposure of candidate paths to a weighted jammer posterior.

This module owns :func:`path_risk`, the cheap batched geometric part of the
expected signal abnormality of eq. (21) (the metres a path flies inside the
jamming disks of weighted jammer particles), the record it returns
(:class:`PathRisk`) and :func:`merge_particle_cells`, the grid merge of
particles that keeps it fast on a thousand-particle posterior (the agent
also calls it directly). Equation numbers as in ``docs/design.md``,
"Equation numbering".
"""

from __future__ import annotations

import numbers
from typing import Any, NamedTuple

import numpy as np
import torch

from gdbn._checks import check_scalar
from gdbn.models.motion.geometry import _numpy

__all__ = ["PathRisk", "merge_particle_cells", "path_risk"]


class PathRisk(NamedTuple):
    """Expected exposure of candidate paths to a jammer posterior.

    Attributes
    ----------
    exposure_m : Tensor of shape (n,)
        Expected metres flown inside the jamming disk,
        ``sum_m w_m * length(path inside disk(theta_m))``.
    p_enter : Tensor of shape (n,)
        Posterior probability that the path enters the disk at all.
    """

    exposure_m: torch.Tensor
    p_enter: torch.Tensor


def merge_particle_cells(
    xy: np.ndarray, w: np.ndarray, r: np.ndarray, resolution_m: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Merge weighted particles of equal radius that share a ``resolution_m`` grid cell.

    Parameters
    ----------
    xy : ndarray of shape (M, 2)
    w : ndarray of shape (M,)
        Weights (not renormalised here).
    r : ndarray of shape (M,)
        Radii; only particles of the same radius are merged.
    resolution_m : float
        Cell side, > 0.

    Returns
    -------
    centres : ndarray of shape (K, 2)
        Weighted mean position of each occupied cell.
    weights : ndarray of shape (K,)
        Summed weight of each cell.
    radii : ndarray of shape (K,)
        Weighted mean radius of each cell.
    """
    cell = np.floor((xy - xy.min(0)) / resolution_m).astype(np.int64)
    kind = np.unique(r, return_inverse=True)[1].reshape(-1)
    ny, nk = int(cell[:, 1].max()) + 1, int(kind.max()) + 1
    _, inv = np.unique((cell[:, 0] * ny + cell[:, 1]) * nk + kind, return_inverse=True)
    inv = inv.reshape(-1)
    W = np.bincount(inv, w)
    safe = np.where(W > 0, W, 1.0)
    C = np.stack([np.bincount(inv, w * xy[:, 0]), np.bincount(inv, w * xy[:, 1])], -1)
    return C / safe[:, None], W, np.bincount(inv, w * r) / safe


def path_risk(
    paths: Any,
    jammer_particles: Any,
    weights: Any = None,
    radius_m: Any = 50.0,
    *,
    resolution_m: float = 2.0,
) -> PathRisk:
    """Compute the expected exposure of candidate paths to weighted jammer particles.

    Under the gated jamming model the signal is abnormal exactly while the
    UAV is inside a disk, so the expected metres inside the disk is the
    geometric part of the expected signal abnormality of eq. (21); an agent
    may use it directly or as a cheap pre-filter before Dictionary 3.
    Each path segment counts as inside a disk when its midpoint is.

    Parameters
    ----------
    paths : Tensor of shape (n, P, 2) or (P, 2)
        Polylines (e.g. :attr:`CandidatePaths.paths`).
    jammer_particles : Tensor of shape (M, 2)
        Jammer positions ``q_j``.
    weights : Tensor of shape (M,), optional
        Particle weights (uniform if omitted; normalised here).
    radius_m : float or Tensor of shape (M,)
        Jamming radius of every particle.
    resolution_m : float
        Particles of equal radius in one ``resolution_m`` cell are merged at
        their weighted mean before the distances (0: exact). A posterior of
        a thousand particles on an arc holds ~100 such cells; the merge moves
        a particle by at most ``resolution_m / sqrt(2)``.

    Returns
    -------
    PathRisk
        Batch shape (n,) (or () for a single path).

    References
    ----------
    Krayani et al., eq. (21).
    """
    P, single, C, w, r = _risk_inputs(paths, jammer_particles, weights, radius_m)
    check_scalar(resolution_m, "resolution_m", numbers.Real, low=0.0)
    if resolution_m > 0:
        C, w, r = merge_particle_cells(C, w, r, resolution_m)
    exposure, p_enter = _exposure(P, C, w, r)
    out = PathRisk(torch.from_numpy(exposure), torch.from_numpy(p_enter))
    return PathRisk(out.exposure_m[0], out.p_enter[0]) if single else out


def _risk_inputs(
    paths: Any, jammer_particles: Any, weights: Any, radius_m: Any
) -> tuple[np.ndarray, bool, np.ndarray, np.ndarray, np.ndarray]:
    """Check and normalise :func:`path_risk`'s inputs.

    Returns
    -------
    P : ndarray of shape (n, P, 2)
    single : bool
        Whether one path of shape (P, 2) was given.
    C : ndarray of shape (M, 2)
    w : ndarray of shape (M,)
        Normalised weights.
    r : ndarray of shape (M,)
    """
    P = _numpy(paths)
    single = P.ndim == 2
    if single:
        P = P[None]
    if P.ndim != 3 or P.shape[-1] != 2 or P.shape[1] < 2:
        raise ValueError(f"paths must have shape (n, P, 2) with P >= 2; got {P.shape}")
    C = _numpy(jammer_particles).reshape(-1, 2)
    M = C.shape[0]
    if M == 0 or not np.isfinite(C).all():
        raise ValueError(f"jammer_particles must be finite of shape (M, 2); got {C.shape}")
    w = np.full(M, 1.0 / M) if weights is None else _numpy(weights).reshape(-1)
    if w.shape != (M,) or (w < 0).any() or not w.sum() > 0:
        raise ValueError(
            f"weights must be {M} non-negative weights with a positive sum; got shape {w.shape}"
        )
    w = w / w.sum()
    r = np.broadcast_to(_numpy(radius_m), (M,))
    return P, single, C, w, r


def _exposure(
    P: np.ndarray, C: np.ndarray, w: np.ndarray, r: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Compute the expected metres inside the disks and the probability of entering them.

    Parameters
    ----------
    P : ndarray of shape (n, P, 2)
    C : ndarray of shape (M, 2)
    w : ndarray of shape (M,), normalised
    r : ndarray of shape (M,)

    Returns
    -------
    exposure, p_enter : ndarray of shape (n,)
    """
    # Centred float32 coordinates and element-wise torch ops (one thread): on
    # a busy machine a small multi-threaded BLAS product can cost milliseconds
    # of thread wake-ups.
    centre = C.mean(0)
    n, K = P.shape[0], P.shape[1] - 1
    mid = (0.5 * (P[:, 1:] + P[:, :-1]) - centre).reshape(-1, 2)
    seg = np.hypot(*np.diff(P, axis=1).transpose(2, 0, 1)).reshape(-1)
    c = C - centre
    # Only midpoints in the particles' bounding box grown by the radius can be
    # inside a disk: a leg is long, the posterior compact.
    lo, hi = (c - r[:, None]).min(0), (c + r[:, None]).max(0)
    near = np.flatnonzero(((mid >= lo) & (mid <= hi)).all(-1))
    exposure = np.zeros(n)
    p_enter = np.zeros(n)
    if near.size:
        m32 = torch.from_numpy(mid[near].astype(np.float32))
        c32 = torch.from_numpy(c.astype(np.float32))
        dx = m32[:, 0, None] - c32[:, 0]
        dy = m32[:, 1, None] - c32[:, 1]
        inside = dx * dx + dy * dy <= torch.from_numpy((r * r).astype(np.float32))  # (Q, M')
        wf = torch.from_numpy(w.astype(np.float32))
        path_of = near // K
        mass = (inside.float() @ wf).numpy()
        exposure = np.bincount(path_of, mass * seg[near], minlength=n)
        # Which particles' disks each path enters: OR of its rows (rows are
        # grouped by path since `near` is sorted).
        starts = np.flatnonzero(np.concatenate([[True], path_of[1:] != path_of[:-1]]))
        hit = np.logical_or.reduceat(inside.numpy(), starts, axis=0)
        p_enter[path_of[starts]] = hit.astype(np.float32) @ w.astype(np.float32)
    return exposure, p_enter
