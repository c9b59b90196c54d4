"""Particle-system pieces of the resample-move SMC: resampling, weights, theta*, storage.

This module owns what one tracker's particle system is made of and the
statistics read off it: :func:`systematic_resample` (also used by the ArviZ
export), the weighted ESS, entropy and moments, :func:`_near_optimal_medoid`
(theta* of eq. 20 among the near-least-A^jam particles), the observation
store of a mission and the :class:`_Tracker` record.

References
----------
Eqs. (19) and (20), numbered as in docs/design.md, "Equation numbering".
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import Tensor

from gdbn.inference.localisation._common import DTYPE

__all__ = ["split_modes", "systematic_resample"]


def systematic_resample(
    log_weights: Tensor,
    generator: torch.Generator,
    order: Tensor | None = None,
    n_out: int | None = None,
) -> Tensor:
    """Systematic resampling: indices of the particles kept, ``N * w_i`` copies each (+-1).

    Parameters
    ----------
    log_weights : Tensor of shape (P,)
        Unnormalised log-weights.
    generator : torch.Generator
    order : LongTensor of shape (P,), optional
        The order in which the particles are laid on [0, 1). Any contiguous
        run of particles in that order (e.g. one mirror mode, once sorted
        along the axis between the modes) keeps its total weight to within
        ``1 / P``, so resampling cannot wipe out a mode by chance.
    n_out : int, optional
        Number of indices drawn (P by default): ``n_out * w_i`` copies each
        (+-1), e.g. to resample a large weighted proposal down to P particles.

    Returns
    -------
    LongTensor of shape (n_out,)
    """
    n = log_weights.shape[0]
    m = n if n_out is None else int(n_out)
    if order is None:
        order = torch.arange(n)
    w = torch.softmax(log_weights[order], 0)
    cdf = torch.cumsum(w, 0)
    cdf[-1] = 1.0
    u0 = torch.rand((), generator=generator, dtype=DTYPE)
    positions = (u0 + torch.arange(m, dtype=DTYPE)) / m
    idx = torch.searchsorted(cdf, positions, right=True).clamp_(max=n - 1)
    return order[idx]


def split_modes(xy: Tensor, log_weights: Tensor, min_separation_m: float) -> list[dict]:
    """Split a weighted position cloud along its principal axis at the widest gap.

    One mode, or two when the particles leave a gap wider than
    ``min_separation_m`` along the principal axis (the mirror ambiguity of a
    straight pass); each ``position`` (weighted mean) and ``weight``.
    """
    w = torch.softmax(log_weights, 0)
    keep = w > 1e-6 / w.numel()
    xy, w = xy[keep], w[keep]
    w = w / w.sum()
    mean = (w[:, None] * xy).sum(0)
    d = xy - mean
    cov = (w[:, None, None] * d[:, :, None] * d[:, None, :]).sum(0)
    axis = torch.linalg.eigh(cov).eigenvectors[:, -1]
    proj = d @ axis
    order = torch.argsort(proj)
    gaps = proj[order][1:] - proj[order][:-1]
    if gaps.numel() == 0 or float(gaps.max()) < min_separation_m:
        return [{"position": mean.tolist(), "weight": 1.0}]
    cut = int(torch.argmax(gaps))
    modes = []
    for part in (order[: cut + 1], order[cut + 1 :]):
        wm = w[part]
        modes.append({"position": ((wm[:, None] * xy[part]).sum(0) / wm.sum()).tolist(),
                      "weight": float(wm.sum())})
    return modes


def _ess(log_weights: Tensor) -> float:
    w = torch.softmax(log_weights, 0)
    return float(1.0 / (w * w).sum())


def _entropy(log_weights: Tensor) -> float:
    lw = log_weights - torch.logsumexp(log_weights, 0)
    w = torch.exp(lw)
    return float(-(torch.where(w > 0, w * lw, 0.0)).sum())


def _weighted_moments(xy: Tensor, log_weights: Tensor) -> tuple[np.ndarray, np.ndarray]:
    w = torch.softmax(log_weights, 0)
    mean = (w[:, None] * xy).sum(0)
    d = xy - mean
    cov = (w[:, None, None] * d[:, :, None] * d[:, None, :]).sum(0)
    return mean.numpy().copy(), cov.numpy().copy()


_MEDOID_MAX_REFS = 64


def _near_optimal_medoid(
    xy: Tensor,
    score: Tensor,
    delta: float,
    weights: Tensor | None = None,
    max_refs: int = _MEDOID_MAX_REFS,
    mode_gap_m: float = 5.0,
) -> int:
    """Index of theta*: the medoid of the particles within ``delta`` nats of the best score.

    ``score`` is each particle's log-likelihood (``-A^jam`` + const; ``-inf``
    where the prior excludes it). Every member of the near-optimal set
    ``{i : score_i >= max(score) - delta}`` minimises A^jam (eq. 20) to within
    ``delta``. The set is first cut down to the mode of the best particle
    (split along its principal axis at gaps wider than ``mode_gap_m``); the
    member returned then minimises the (weighted) summed distance to the
    others of that mode, so it lies in the middle of the mode the data
    favour rather than wherever along it the noise put the maximum.

    Parameters
    ----------
    xy : Tensor of shape (P, 2)
    score : Tensor of shape (P,)
    delta : float
        Width of the near-optimal set in nats (0: the maximum itself).
    weights : Tensor of shape (P,), optional
        Importance weights of the particles: the distances are weighted by
        them, so the medoid follows the posterior mass within the set (which
        between resamples is not the particles' density alone). Uniform when
        omitted (or when the members' weights vanish).
    max_refs : int
        The summed distances are taken against a deterministic strided subset
        of at most this many members (cost O(members x max_refs)).
    mode_gap_m : float
        A gap this wide along the principal axis separates two modes.

    Returns
    -------
    int
        A particle index; one or two members give the best-scoring one.
    """
    best = int(torch.argmax(score))
    top = float(score[best])
    if not math.isfinite(top) or delta <= 0.0:
        return best
    members = torch.nonzero(score >= top - delta).reshape(-1)
    if members.numel() > 2:
        # Keep the mode of the best fit: split the set along its principal axis
        # at every gap wider than mode_gap_m (as posterior_modes does). Mirror
        # images are rarely exactly equally likely; the argmax's mode is the
        # one the data favour, and a medoid over both could pick the other.
        c = xy[members] - xy[members].mean(0)
        axis = torch.linalg.eigh(c.T @ c).eigenvectors[:, -1]
        proj = c @ axis
        sp, _ = torch.sort(proj)
        wide = torch.nonzero(sp[1:] - sp[:-1] > mode_gap_m).reshape(-1)
        if wide.numel():
            p0 = proj[int((members == best).nonzero()[0, 0])]
            below, above = sp[wide], sp[wide + 1]
            # the segment holding the best: from the nearest gap below to the nearest above
            lo = float(above[above <= p0].max()) if bool((above <= p0).any()) else -math.inf
            hi = float(below[below >= p0].min()) if bool((below >= p0).any()) else math.inf
            members = members[(proj >= lo) & (proj <= hi)]
    if members.numel() <= 2:
        return best  # one or two members: both are medoids, keep the best fit
    stride = -(-members.numel() // max_refs)
    # float32 distances (centred coordinates lose nothing that matters here):
    # about half the cost of float64.
    pts = (xy[members] - xy[best]).to(torch.float32)
    refs = pts[::stride]
    dist_m = torch.cdist(pts, refs)
    wr = None if weights is None else weights[members[::stride]].to(torch.float32)
    if wr is not None and float(wr.sum()) > 0.0:
        cost = dist_m @ wr
    else:
        cost = dist_m.sum(-1)
    return int(members[int(torch.argmin(cost))])


class _ObservationStore:
    """All accepted observations of a mission, in growable numpy arrays."""

    def __init__(self, capacity: int = 4096):
        self.n = 0
        self.xy = np.empty((capacity, 2))
        self.sinr_db = np.empty(capacity)
        self.signal_w = np.empty(capacity)
        self.step = np.empty(capacity, dtype=np.int64)
        self.jammed = np.empty(capacity, dtype=bool)

    def append(self, x: float, y: float, z: float, signal: float, step: int, jammed: bool) -> int:
        if self.n == self.sinr_db.shape[0]:
            cap = 2 * self.n
            for name in ("xy", "sinr_db", "signal_w", "step", "jammed"):
                old = getattr(self, name)
                new = np.empty((cap,) + old.shape[1:], dtype=old.dtype)
                new[: self.n] = old[: self.n]
                setattr(self, name, new)
        i = self.n
        self.xy[i, 0] = x
        self.xy[i, 1] = y
        self.sinr_db[i] = z
        self.signal_w[i] = signal
        self.step[i] = step
        self.jammed[i] = jammed
        self.n += 1
        return i

    def within(self, centre: np.ndarray, radius: float) -> np.ndarray:
        d = self.xy[: self.n] - centre
        return np.flatnonzero((d * d).sum(1) <= radius * radius)


@dataclass
class _Tracker:
    """One particle system: the posterior of one detected jammer."""

    jammer_xy: Tensor  # (P, 2)
    radius_m: Tensor  # (P,)
    power_w: Tensor  # (P,)
    log_weights: Tensor  # (P,), normalised
    loglik: Tensor  # (P,), full-history log-likelihood = -A^jam + const
    hist_idx: np.ndarray
    spawn_step: int
    spawn_index: int
    pending: list[int] = field(default_factory=list)
    rw_scale: float = 1.0
    arc_scale: float = 0.02  # radians: the arc move's step (adapted like rw_scale)
    centre: np.ndarray = field(default_factory=lambda: np.zeros(2))
    reach_m: float = math.inf
    theta_star: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    last_jammed: bool = True
    n_resample: int = 0
    log_evidence: float = 0.0
    acceptance: float | None = None
    entry_line: np.ndarray | None = None  # (2, 2): entry point, unit heading
    theta_star_index: int = 0
    last_rescue: int = -(10**9)  # n_observed_ at the last forced move
    merged_into: int | None = None  # set when merged: the tracker stops (indices stay valid)
    regen_n_jammed: int = -1  # jammed observations in the history at the last regeneration try
    velocity: Tensor | None = None  # (P, 2) m/s, moving-jammer hypotheses only
    ref_step: int = 0  # the step jammer_xy refers to (moving jammers)
    last_contact_step: int = 0  # latest jammed step processed (moving jammers)
    theta_star_velocity: tuple[float, float] = (0.0, 0.0)
