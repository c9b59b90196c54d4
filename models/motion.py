"""Dictionary 2: velocity words grouped into jammer-type tokens, executed by the attractor.

This module owns the paper's motion dictionary, :class:`MotionDictionary`:
the velocity letters ``l^v = [v_x, v_y, v_z]`` (a growing-neural-gas
vocabulary over the demonstrated velocities, held by the GDBN component
:class:`MotionLetters`), the velocity words of the expert's evasive legs
grouped into tokens ``T_j`` by jammer type ``(r_j, p_j)`` with ``T_0`` for
nominal (straight) legs, the token latent ``j_i`` of eq. (13), and the
Kalman attractor of eq. (14) that executes a word. It also owns the geometry
that makes a word transferable (:meth:`MotionDictionary.candidate_paths`),
a cheap batched risk of candidate paths against jammer particles
(:func:`path_risk`) and the reader of the dataset's evasive legs
(:func:`evasive_legs`).

Frames. A leg runs from region ``A`` to region ``B``; its *leg frame* has its
origin at ``A``, ``x`` along ``B - A`` and ``y`` to the left (the dataset's
``jammer_dx_m`` / ``jammer_dy_m`` columns give the evaded jammer there). A
word is stored in the *jammer frame*: mirrored so that the path passes on
the jammer's ``+y`` side (``y`` flipped when the expert passed it on its
right), translated so that the jammer sits at the origin and divided by the
jamming radius: ``xi = (x - dx) / r``, ``eta = (s y - s dy) / r`` with ``s = +-1`` the
mirror. The disk is then the unit disk whatever the leg, the jammer position
or the radius, so "outside the disk" is a property of the word alone. The
jammer's lateral offset ``q = s dy / r`` (negative when the jammer sits on
the other side of the leg from the detour, the usual case) indexes the words.

Words. The evasive path of a single-jammer leg is monotone in ``xi`` (the
expert's tangent paths are), so a word is its height profile
``eta = w(xi)`` on a fixed grid ``xi in [-window, window]`` (extended beyond
the recorded leg along its end segments, which are tangents to the disk),
together with its letter sequence (the demonstrated velocities, quantised by
the vocabulary) for the generative model. Words transfer to a new leg and a
new jammer position by placing the profile at the jammer and joining it to
the leg's ends by tangents: the path is the upper envelope (string pulling)
of the leg's start, the profile points between the ends and the leg's end.
It lies on or above the profile everywhere, so a profile that clears the disk
gives a path that clears it, for any leg. Scaling the profile (``scales``)
grows the disk it clears: a safety margin against an uncertain jammer
position.

Only single-jammer legs make words (a profile around one jammer of a
multi-jammer leg is shaped by the others); :meth:`MotionDictionary.plan_leg`
handles several jammers by joining their words' profiles on one side, or by
splitting the leg between them.

Execution. :meth:`MotionDictionary.execute` flies a path through
:class:`~gdbn.kalman.AttractorKalman` (eq. 14) in closed loop: at every step
the attractor's target is the path's next waypoint (the point a lookahead
ahead of the filtered position's projection on the path) and the velocity
letter points at it, so quantisation and process noise do not accumulate
along the path. The Pyro model (:meth:`MotionDictionary.model`) is the
generative account of the demonstrations instead: it integrates the word's
quantised letters open loop, so its sampled positions drift from the word's
profile by the accumulated quantisation error (``process_cov_`` per step).

References
----------
Krayani et al., Section III-A (Dictionary 2, the token sets ``T_j``),
Section III-B (eq. 13, the token latent; eq. 14, the attractor), Section III-C
(eq. 21, choosing the word of the lowest expected signal abnormality);
equation numbers as in DESIGN.md.
"""

from __future__ import annotations

import contextlib
import json
import math
import numbers
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import pyro
import pyro.distributions as dist
import torch
from pyro import poutine

from gdbn._checks import check_is_fitted, check_scalar
from gdbn.base import GDBN
from gdbn.kalman import AttractorKalman
from gdbn.transitions import TransitionTable

__all__ = [
    "CandidatePaths",
    "EvasiveLeg",
    "Execution",
    "MotionDictionary",
    "MotionLetters",
    "PathRisk",
    "evasive_legs",
    "path_risk",
]

_F64 = torch.float64
_STEP_COLUMNS = (
    "mission_id",
    "leg",
    "x",
    "y",
    "leg_jammer",
    "jammer_radius_m",
    "jammer_power_w",
    "jammer_dx_m",
    "jammer_dy_m",
)
_FITTED = ("tokens_", "token_probs_", "word_heights_", "word_probs_", "letters_")
# Feature scales of the word index (q, 1/|xi_a|, 1/|xi_b|): a tenth of a radius
# of lateral offset weighs as much as a third of the range of the approach
# features, which only move the tangent points a little.
_FEATURE_SCALE = np.array([0.1, 0.3, 0.3])
STATE_SCHEMA = 1


# --------------------------------------------------------------------------- letters


class MotionLetters(GDBN):
    """The velocity-letter level of Dictionary 2 as a GDBN.

    A raw sequence is a velocity word in the leg frame, shape (T, 2) or
    (T, 3) ``[v_x, v_y (, v_z)]`` in m/s; its generalized state is the
    horizontal velocity ``[v_x, v_y]`` (``v_z = 0`` at the fixed altitude, so
    it carries no information and would make every covariance singular). The
    growing neural gas learns the letters ``l^v``, the base class the letter
    transition table and the per-letter dynamics.

    Parameters
    ----------
    **kwargs
        :class:`~gdbn.base.GDBN` parameters (``max_letters``, ``reg_covar``,
        ``random_state``, ...).

    References
    ----------
    Krayani et al., Dictionary 2: ``l_i^v = [v_x^i, v_y^i, v_z^i]``.
    """

    def letter_features(self, sequence: Any) -> torch.Tensor:
        """Horizontal velocities of a velocity word.

        Parameters
        ----------
        sequence : array-like of shape (T, 2) or (T, 3)
            Velocity letters in m/s.

        Returns
        -------
        Tensor of float64 of shape (T, 2)
        """
        v = torch.as_tensor(np.asarray(sequence, dtype=np.float64))
        if v.dim() != 2 or v.shape[1] not in (2, 3):
            raise ValueError(
                f"sequence must be a velocity word of shape (T, 2) or (T, 3); got {tuple(v.shape)}"
            )
        return v[:, :2].clone()


# --------------------------------------------------------------------------- legs


@dataclass(frozen=True, eq=False)
class EvasiveLeg:
    """One evasive leg of the expert's H1 flight, in world coordinates.

    Attributes
    ----------
    mission_id, leg : int
    path_xy : ndarray of shape (T + 1, 2)
        The flown points from the leg's start region to its end region.
    leg_jammer : ndarray of shape (T + 1,)
        Jammer evaded at each point (the dataset's ``leg_jammer``; the start
        point takes the label of the first flown point).
    jammers : tuple of int
        The evaded jammers, in the order the leg meets them.
    jammer_xy : ndarray of shape (k, 2)
    radius_m, power_w : ndarray of shape (k,)
        Their positions and types.
    jammer_offset_m : ndarray of shape (k, 2)
        Their ``(dx, dy)`` in the leg frame.
    """

    mission_id: int
    leg: int
    path_xy: np.ndarray
    leg_jammer: np.ndarray
    jammers: tuple[int, ...]
    jammer_xy: np.ndarray
    radius_m: np.ndarray
    power_w: np.ndarray
    jammer_offset_m: np.ndarray

    @property
    def start_xy(self) -> np.ndarray:
        """Start region, shape (2,)."""
        return self.path_xy[0]

    @property
    def end_xy(self) -> np.ndarray:
        """End region, shape (2,)."""
        return self.path_xy[-1]

    @property
    def length_m(self) -> float:
        """Length of the expert's flown leg."""
        return float(np.hypot(*np.diff(self.path_xy, axis=0).T).sum())

    @property
    def straight_length_m(self) -> float:
        """Length of the straight (nominal) leg."""
        return float(np.hypot(*(self.end_xy - self.start_xy)))

    def velocity_word(self, speed_mps: float = 10.0) -> np.ndarray:
        """Return the leg's velocity letters in its leg frame, at cruise speed.

        Parameters
        ----------
        speed_mps : float
            The UAV's speed; every letter has this norm (the leg's last,
            shorter step is a resampling artefact, not a slower letter).

        Returns
        -------
        ndarray of shape (T, 3)
            ``[v_x, v_y, v_z]`` per flown step, ``x`` along the leg, ``y`` to
            its left, ``v_z = 0``.
        """
        u, nv, _ = _leg_frame(self.start_xy, self.end_xy)
        rel = self.path_xy - self.start_xy
        v, _ = _leg_velocities(np.stack([rel @ u, rel @ nv], -1), speed_mps)
        return np.concatenate([v, np.zeros((len(v), 1))], -1)


class _LegScan(NamedTuple):
    evasive: list[EvasiveLeg]
    n_nominal: int
    nominal_lengths: np.ndarray  # number of flown steps of every nominal leg


def _leg_frame(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    d = np.asarray(b, dtype=np.float64) - np.asarray(a, dtype=np.float64)
    length = float(np.hypot(*d))
    u = d / length if length > 0 else np.array([1.0, 0.0])
    return u, np.array([-u[1], u[0]]), length


def _scan_legs(dataset: Any, mission_ids: Any = None) -> _LegScan:
    table = dataset.steps(columns=list(_STEP_COLUMNS), hypothesis=1)
    cols = {c: table.column(c).to_numpy() for c in _STEP_COLUMNS}
    mid = cols["mission_id"].astype(np.int64)
    if mission_ids is not None:
        wanted = np.unique(np.asarray(list(mission_ids), dtype=np.int64))
        keep = np.isin(mid, wanted)
        cols = {c: v[keep] for c, v in cols.items()}
        mid = mid[keep]
    if mid.size == 0:
        raise ValueError(
            f"mission_ids: no H1 steps for the requested missions in {dataset!r}; got "
            f"{None if mission_ids is None else len(np.atleast_1d(mission_ids))} ids"
        )
    leg = cols["leg"].astype(np.int64)
    key = mid * 65536 + leg
    cuts = np.flatnonzero(np.diff(key)) + 1
    lo = np.concatenate([[0], cuts])
    hi = np.concatenate([cuts, [len(key)]])
    jam = cols["leg_jammer"].astype(np.int64)
    evasive_leg = np.maximum.reduceat(jam, lo) >= 0
    xy = np.stack([cols["x"], cols["y"]], axis=-1)
    # The start region of leg k > 0 is the arrival point of leg k - 1 (the
    # previous row of the same mission); leg 0 starts at its own first point.
    new_mission = np.concatenate([[True], mid[lo[1:]] != mid[lo[1:] - 1]])
    first = np.where(new_mission, lo, lo - 1)
    nominal_steps = (hi - first - 1)[~evasive_leg]
    out: list[EvasiveLeg] = []
    for i in np.flatnonzero(evasive_leg):
        s, e, f = int(lo[i]), int(hi[i]), int(first[i])
        path = xy[f:e]
        labels = jam[f:e].copy()
        if f < s:
            labels[0] = labels[1]
        seen, order = np.unique(labels[labels >= 0], return_index=True)
        jammers = tuple(int(j) for j in seen[np.argsort(order)])
        u, nv, _ = _leg_frame(path[0], path[-1])
        # Read each jammer's columns on this leg's own rows (the start point
        # row belongs to the previous leg when f < s).
        own = labels[s - f :]
        rows = [s + int(np.flatnonzero(own == j)[0]) for j in jammers]
        offset = np.array([[cols["jammer_dx_m"][r], cols["jammer_dy_m"][r]] for r in rows])
        jxy = path[0] + offset[:, :1] * u + offset[:, 1:] * nv
        out.append(
            EvasiveLeg(
                mission_id=int(mid[s]),
                leg=int(leg[s]),
                path_xy=path.copy(),
                leg_jammer=labels,
                jammers=jammers,
                jammer_xy=jxy,
                radius_m=np.array([cols["jammer_radius_m"][r] for r in rows]),
                power_w=np.array([cols["jammer_power_w"][r] for r in rows]),
                jammer_offset_m=offset,
            )
        )
    return _LegScan(out, int((~evasive_leg).sum()), nominal_steps.astype(np.int64))


def evasive_legs(dataset: Any, mission_ids: Any = None) -> list[EvasiveLeg]:
    """Read the evasive legs (``leg_jammer >= 0``) of a dataset's H1 flights.

    Parameters
    ----------
    dataset : gdbn.datasets.storage.Dataset
    mission_ids : iterable of int, optional
        Restrict to these missions (e.g. a held-out split).

    Returns
    -------
    list of EvasiveLeg
        In mission and leg order.
    """
    return _scan_legs(dataset, mission_ids).evasive


class _Word(NamedTuple):
    token_key: tuple[float, float]
    offset: float  # q = s dy / r
    features: np.ndarray  # (3,)
    heights: np.ndarray  # (G,)
    letters_xy: np.ndarray  # (n, 2) canonical metres in the window (for letters)
    start: np.ndarray  # (2,) normalised start of the letter sequence


def _word_of_leg(leg: EvasiveLeg, grid: np.ndarray, window: float) -> _Word | None:
    """Build the jammer-frame word of a single-jammer leg (None when not x-monotone)."""
    u, nv, _ = _leg_frame(leg.start_xy, leg.end_xy)
    rel = leg.path_xy - leg.start_xy
    x, y = rel @ u, rel @ nv
    r = float(leg.radius_m[0])
    dx, dy = leg.jammer_offset_m[0]
    k = int(np.argmin(np.hypot(x - dx, y - dy)))
    side = 1.0 if y[k] >= dy else -1.0
    yc, dyc = side * y, side * dy
    xi, eta = (x - dx) / r, (yc - dyc) / r
    if len(xi) < 3 or np.any(np.diff(xi) < -1e-9):
        return None
    # Keep strictly increasing abscissae for the interpolation.
    keep = np.concatenate([[True], np.diff(xi) > 1e-12])
    xi, eta = xi[keep], eta[keep]
    heights = np.interp(grid, xi, eta)
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(xi), np.diff(eta)))])
    span = 2.0 / r  # about two metres: robust to the shorter last step of a leg

    def slope(i0: int, i1: int) -> float:
        dxi = xi[i1] - xi[i0]
        return float((eta[i1] - eta[i0]) / dxi) if dxi > 1e-9 else 0.0

    i_left = int(min(np.searchsorted(cum, span), len(xi) - 1))
    i_right = int(max(np.searchsorted(cum, cum[-1] - span, side="right") - 1, 0))
    left, right = grid < xi[0], grid > xi[-1]
    heights[left] = eta[0] + slope(0, i_left) * (grid[left] - xi[0])
    heights[right] = eta[-1] + slope(i_right, len(xi) - 1) * (grid[right] - xi[-1])
    inside = (x - dx) / r
    sel = np.flatnonzero((inside >= -window) & (inside <= window))
    if sel.size < 2:
        sel = np.arange(len(x))
    i0, i1 = int(sel[0]), int(sel[-1])
    letters_xy = np.stack([x[i0 : i1 + 1], yc[i0 : i1 + 1]], axis=-1)
    start = np.array([(x[i0] - dx) / r, (yc[i0] - dyc) / r])
    q = float(dyc / r)
    features = np.array([q, _approach(xi[0]), _approach(xi[-1])])
    return _Word((r, float(leg.power_w[0])), q, features, heights, letters_xy, start)


def _approach(xi: Any) -> Any:
    # 1 / distance (in radii) from the jammer's projection to a leg end: the
    # tangent points move with it, and it is bounded for ends near the disk.
    return 1.0 / np.maximum(np.abs(xi), 0.8)


def _leg_velocities(xy: np.ndarray, speed_mps: float) -> tuple[np.ndarray, np.ndarray]:
    """Unit-speed velocity letters along a polyline and whether each step is a full step."""
    d = np.diff(xy, axis=0)
    n = np.hypot(d[:, 0], d[:, 1])
    full = n >= 0.99 * np.median(n) if len(n) else np.zeros(0, dtype=bool)
    v = speed_mps * d / np.maximum(n, 1e-12)[:, None]
    return v, full


# --------------------------------------------------------------------------- records


class CandidatePaths(NamedTuple):
    """World-frame candidate paths of one leg built from a token's words.

    Attributes
    ----------
    paths : Tensor of float64 of shape (n, P, 2)
        Polylines, each resampled to ``P`` points equally spaced along it
        (spacing at most ``spacing_m``); they start at the start point (the
        leg's start or ``from_xy``) and end at the leg's end.
    lengths_m : Tensor of shape (n,)
        Their lengths.
    word : LongTensor of shape (n,)
        Global word index (``0`` is the nominal straight word of ``T_0``).
    side : Tensor of shape (n,)
        ``+1`` when the path passes the jammer on its left (the jammer on
        the path's right, looking along the leg), ``-1`` when mirrored.
    scale : Tensor of shape (n,)
        Profile scaling (the disk the word clears has radius ``scale * r``).
    hypothesis : LongTensor of shape (n,)
        Index of the jammer position the candidate was built for.
    clearance_m : Tensor of shape (n,)
        Smallest horizontal distance from that jammer position, over the
        points after the path has left its disk (a path starting inside the
        disk is judged from the first point outside it).
    """

    paths: torch.Tensor
    lengths_m: torch.Tensor
    word: torch.Tensor
    side: torch.Tensor
    scale: torch.Tensor
    hypothesis: torch.Tensor
    clearance_m: torch.Tensor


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


class Execution(NamedTuple):
    """A path flown through the Kalman attractor (eq. 14).

    Attributes
    ----------
    positions : Tensor of shape (..., T + 1, 2)
        Flown positions, the start included; after arriving a path repeats
        its last position.
    estimates : Tensor of shape (..., T + 1, 2)
        Filtered position estimates (equal to ``positions`` without noise).
    velocity_letters : Tensor of shape (..., T, 3)
        Flown velocities ``[v_x, v_y, v_z]`` in m/s (``v_z = 0``).
    commands : Tensor of shape (..., T, 3)
        Attractor letters ``l_t^v``, the flown velocity divided by ``alpha``.
    n_steps : LongTensor of shape (...)
        Steps taken until arrival.
    """

    positions: torch.Tensor
    estimates: torch.Tensor
    velocity_letters: torch.Tensor
    commands: torch.Tensor
    n_steps: torch.Tensor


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
    check_scalar(resolution_m, "resolution_m", numbers.Real, low=0.0)
    if resolution_m > 0:
        C, w, r = merge_particle_cells(C, w, r, resolution_m)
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
    out = PathRisk(torch.from_numpy(exposure), torch.from_numpy(p_enter))
    return PathRisk(out.exposure_m[0], out.p_enter[0]) if single else out


def _numpy(value: Any) -> np.ndarray:
    if isinstance(value, torch.Tensor):
        return value.detach().to(_F64).numpy()
    return np.asarray(value, dtype=np.float64)


# --------------------------------------------------------------------------- dictionary


class MotionDictionary:
    """Dictionary 2: velocity words in jammer-type tokens, with the attractor that flies them.

    Parameters
    ----------
    max_letters : int
        Largest velocity-letter vocabulary the growing neural gas may learn.
    offset_bin : float
        Width, in radii, of the grid of lateral offsets ``q`` on which a
        token keeps representative words.
    words_per_bin : int
        Representative words kept per token and offset bin (farthest-point
        sampling over the approach features), bounding memory whatever the
        number of demonstrations.
    window : float
        Half-width, in radii, of the word profile grid along the leg.
    grid_step : float
        Spacing, in radii, of the profile grid.
    scales : sequence of float
        Default profile scalings of :meth:`candidate_paths` (each >= 1).
    alpha : float
        Attraction strength of eq. (14), ``alpha = K_v / (1 + K_v)`` in (0, 1).
        The demonstrations fix only the flown step ``alpha * l^v * dt``, so a
        letter (a flown velocity) is commanded as ``l^v / alpha``.
    max_training_letters : int
        Cap on the velocity letters the vocabulary is learned from (legs are
        subsampled beyond it, deterministically given ``random_state``).
    reg_covar : float
        Diagonal regularisation of fitted covariances.
    random_state : int
        Seed of the subsampling and of the vocabulary.

    Attributes
    ----------
    tokens_ : Tensor of shape (n_tokens, 2)
        Token keys ``(radius_m, power_w)``; row 0 is ``T_0`` (nominal, key
        ``(0, 0)``), the others are sorted.
    token_counts_ : Tensor of shape (n_tokens,)
        Demonstrated H1 legs per token (a multi-jammer leg counts for the
        type of the first jammer it meets).
    token_probs_ : Tensor of shape (n_tokens,)
        ``P(j)``, the prior of the token latent (eq. 13).
    grid_ : Tensor of shape (G,)
        Profile abscissae ``xi`` (radii, jammer frame).
    word_token_ : LongTensor of shape (W,)
        Token of every word; words are grouped by token, word 0 is the
        nominal straight word.
    token_word_offsets_ : LongTensor of shape (n_tokens + 1,)
        Words of token ``j`` are ``token_word_offsets_[j] : [j + 1]``.
    word_offset_ : Tensor of shape (W,)
        Lateral offset ``q = s dy / r`` of the jammer that made each word
        (NaN for the nominal word).
    word_features_ : Tensor of shape (W, 3)
        Index features ``(q, 1/|xi_a|, 1/|xi_b|)`` (leg ends in radii).
    word_heights_ : Tensor of shape (W, G)
        Word profiles ``eta = w(xi)`` in the jammer frame (NaN row for word 0).
    word_weights_ : Tensor of shape (W,)
        Number of demonstrated legs each representative word stands for.
    word_probs_ : Tensor of shape (n_tokens, max_words)
        ``P(word | j)`` over the token's words (zero padded).
    word_letters_ : LongTensor of shape (W, L)
        Letter sequence of each word (``-1`` padded); word 0 has none.
    word_lengths_ : LongTensor of shape (W,)
    word_start_ : Tensor of shape (W, 2)
        Start of each word's letter sequence, jammer frame, in radii.
    letters_ : MotionLetters
        The fitted velocity-letter GDBN (vocabulary, transition table).
    letter_velocities_ : Tensor of shape (K, 3)
        Letter means ``[v_x, v_y, 0]`` in m/s (canonical leg frame).
    nominal_letter_ : int
        Letter of straight flight along the leg.
    process_cov_ : Tensor of shape (2, 2)
        ``Sigma`` of eq. (14): covariance (m^2) of the flown step around
        ``alpha * l^v * dt`` (the letters' quantisation error).
    speed_mps_, step_m_, step_duration_s_ : float
        The demonstrations' speed and sampling.
    n_legs_ : dict
        Counts of the legs seen (evasive, single_jammer, multi_jammer,
        nominal, words_from, non_monotone).

    References
    ----------
    Krayani et al., Section III-A (Dictionary 2), eqs. (13), (14), (21).
    """

    def __init__(
        self,
        *,
        max_letters: int = 16,
        offset_bin: float = 0.1,
        words_per_bin: int = 4,
        window: float = 3.0,
        grid_step: float = 0.05,
        scales: Sequence[float] = (1.0, 1.15, 1.3),
        alpha: float = 0.5,
        max_training_letters: int = 60_000,
        reg_covar: float = 1e-6,
        random_state: int = 0,
    ):
        self.max_letters = max_letters
        self.offset_bin = offset_bin
        self.words_per_bin = words_per_bin
        self.window = window
        self.grid_step = grid_step
        self.scales = scales
        self.alpha = alpha
        self.max_training_letters = max_training_letters
        self.reg_covar = reg_covar
        self.random_state = random_state

    # ------------------------------------------------------------ fitting

    def _validate_params(self) -> None:
        check_scalar(self.max_letters, "max_letters", numbers.Integral, low=2)
        check_scalar(self.offset_bin, "offset_bin", numbers.Real, low=0.0, include_low=False)
        check_scalar(self.words_per_bin, "words_per_bin", numbers.Integral, low=1)
        check_scalar(self.window, "window", numbers.Real, low=1.5)
        check_scalar(
            self.grid_step, "grid_step", numbers.Real, low=0.0, high=0.25, include_low=False
        )
        check_scalar(
            self.alpha,
            "alpha",
            numbers.Real,
            low=0.0,
            high=1.0,
            include_low=False,
            include_high=False,
        )
        check_scalar(self.max_training_letters, "max_training_letters", numbers.Integral, low=100)
        check_scalar(self.reg_covar, "reg_covar", numbers.Real, low=0.0)
        check_scalar(self.random_state, "random_state", numbers.Integral, low=0)
        _check_scales(self.scales)

    def fit_dataset(self, dataset: Any, mission_ids: Any = None) -> MotionDictionary:
        """Learn letters, words and tokens from a dataset's H1 (evasive) flights.

        Parameters
        ----------
        dataset : gdbn.datasets.storage.Dataset
        mission_ids : iterable of int, optional
            Train on these missions only.

        Returns
        -------
        MotionDictionary
            ``self``, fitted.

        Notes
        -----
        Only H1 rows are read: the H0 legs are all straight, and the straight
        H1 legs are the same nominal word. Words come from single-jammer
        evasive legs; a multi-jammer leg counts for its token but is not a
        word (its profile around one jammer is shaped by another).
        """
        self._validate_params()
        speed, step_m = _uav_sampling(dataset)
        scan = _scan_legs(dataset, mission_ids)
        grid = np.round(
            np.arange(-self.window, self.window + 0.5 * self.grid_step, self.grid_step), 12
        )
        words: list[_Word] = []
        first_type: list[tuple[float, float]] = []
        n_multi = n_nonmono = 0
        for leg in scan.evasive:
            first_type.append((float(leg.radius_m[0]), float(leg.power_w[0])))
            if len(leg.jammers) > 1:
                n_multi += 1
                continue
            word = _word_of_leg(leg, grid, float(self.window))
            if word is None:
                n_nonmono += 1
                continue
            words.append(word)
        if not words:
            raise ValueError(
                "dataset: no single-jammer evasive leg in the H1 flights of the selected "
                f"missions (evasive legs: {len(scan.evasive)}); Dictionary 2 needs at least one"
            )
        keys = sorted(set(first_type))
        tokens = [(0.0, 0.0)] + keys
        counts = np.zeros(len(tokens))
        counts[0] = scan.n_nominal
        for key in first_type:
            counts[1 + keys.index(key)] += 1

        rng = np.random.default_rng(self.random_state)
        self._fit_letters(scan, words, speed, step_m, rng)
        self._fit_words(words, tokens, grid, speed)
        self.tokens_ = torch.as_tensor(np.array(tokens), dtype=_F64)
        self.token_counts_ = torch.as_tensor(counts, dtype=_F64)
        self.token_probs_ = self.token_counts_ / self.token_counts_.sum()
        self.grid_ = torch.as_tensor(grid, dtype=_F64)
        self.speed_mps_ = float(speed)
        self.step_m_ = float(step_m)
        self.step_duration_s_ = float(step_m / speed)
        self.n_legs_ = {
            "evasive": len(scan.evasive),
            "single_jammer": len(scan.evasive) - n_multi,
            "multi_jammer": n_multi,
            "non_monotone": n_nonmono,
            "nominal": scan.n_nominal,
            "words_from": len(words),
        }
        return self

    def _fit_letters(
        self,
        scan: _LegScan,
        words: list[_Word],
        speed: float,
        step_m: float,
        rng: np.random.Generator,
    ) -> None:
        # The problem is symmetric about the leg and words are executed in
        # both orientations, so the vocabulary learns every word mirrored too.
        seqs: list[np.ndarray] = []
        fulls: list[np.ndarray] = []
        budget = int(self.max_training_letters)
        order = rng.permutation(len(words))
        for i in order:
            v, full = _leg_velocities(words[i].letters_xy, speed)
            if len(v) < 2:
                continue
            if 2 * len(v) > budget and seqs:
                break
            mirrored = v * np.array([1.0, -1.0])
            seqs += [v, mirrored]
            fulls += [full, full]
            budget -= 2 * len(v)
        # A few nominal words, so that straight flight is a letter of its own
        # without dominating the vocabulary (every nominal letter is equal).
        n_nom = min(len(scan.nominal_lengths), max(1, len(seqs) // 20))
        for length in scan.nominal_lengths[rng.permutation(len(scan.nominal_lengths))[:n_nom]]:
            length = int(min(max(length, 2), 200))
            seqs.append(np.tile([speed, 0.0], (length, 1)))
            fulls.append(np.ones(length, dtype=bool))
        letters = MotionLetters(
            max_letters=int(self.max_letters),
            reg_covar=max(float(self.reg_covar), 1e-6),
            random_state=int(self.random_state),
        ).fit(seqs)
        vocab = letters.vocabulary_
        means = letters.letter_means_
        self.letters_ = letters
        self.letter_velocities_ = torch.cat([means, torch.zeros(len(means), 1, dtype=_F64)], dim=-1)
        self.nominal_letter_ = int(vocab.predict(np.array([[speed, 0.0]]))[0])
        # Sigma of eq. (14): the flown step around the letter's step, over
        # full steps (the last, shorter step of a leg is a resampling artefact).
        dt = step_m / speed  # a full step is v * dt
        resid = []
        for v, full in zip(seqs, fulls, strict=True):
            lab = vocab.predict(v)
            r = (v - means.numpy()[lab]) * dt
            resid.append(r[full])
        R = np.concatenate(resid) if resid else np.zeros((0, 2))
        cov = R.T @ R / max(len(R), 1)
        self.process_cov_ = torch.as_tensor(
            0.5 * (cov + cov.T) + max(float(self.reg_covar), 1e-8) * np.eye(2), dtype=_F64
        )

    def _fit_words(
        self,
        words: list[_Word],
        tokens: list[tuple[float, float]],
        grid: np.ndarray,
        speed: float,
    ) -> None:
        vocab = self.letters_.vocabulary_
        G = len(grid)
        chosen: list[tuple[int, int, float]] = []  # (token, word id, weight)
        by_token: dict[int, list[int]] = {}
        for i, w in enumerate(words):
            by_token.setdefault(tokens.index(w.token_key), []).append(i)
        for t in range(1, len(tokens)):
            ids = by_token.get(t)
            if not ids:
                # A type met only on multi-jammer legs: borrow the nearest token's words.
                ids = by_token[min(by_token, key=lambda s: _token_distance(tokens[s], tokens[t]))]
            feats = np.stack([words[i].features for i in ids])
            q = np.clip(feats[:, 0], -1.2, 1.2)
            bins = np.floor((q + 1.2) / float(self.offset_bin)).astype(np.int64)
            for b in np.unique(bins):
                members = np.array(ids)[bins == b]
                f = feats[bins == b] / _FEATURE_SCALE
                reps = _farthest_points(f, int(self.words_per_bin))
                d = ((f[:, None, :] - f[reps][None, :, :]) ** 2).sum(-1)
                owner = d.argmin(1)
                weight = np.bincount(owner, minlength=len(reps)).astype(np.float64)
                order = np.argsort(feats[bins == b][reps, 0], kind="stable")
                for k in order:
                    chosen.append((t, int(members[reps[k]]), float(weight[k])))
        W = 1 + len(chosen)
        letter_seqs = [np.zeros(0, dtype=np.int64)]
        heights = np.full((W, G), np.nan)
        offsets = np.full(W, np.nan)
        features = np.full((W, 3), np.nan)
        weights = np.zeros(W)
        start = np.zeros((W, 2))
        token_of = np.zeros(W, dtype=np.int64)
        weights[0] = 1.0
        for k, (t, i, wgt) in enumerate(chosen, start=1):
            w = words[i]
            v, _ = _leg_velocities(w.letters_xy, speed)
            letter_seqs.append(vocab.predict(v) if len(v) else np.zeros(0, dtype=np.int64))
            heights[k] = w.heights
            offsets[k] = w.offset
            features[k] = w.features
            weights[k] = wgt
            start[k] = w.start
            token_of[k] = t
        L = max(1, max(len(s) for s in letter_seqs))
        letters = np.full((W, L), -1, dtype=np.int64)
        for k, s in enumerate(letter_seqs):
            letters[k, : len(s)] = s
        n_tokens = len(tokens)
        offsets_tok = np.searchsorted(token_of, np.arange(n_tokens + 1), side="left")
        offsets_tok[-1] = W
        per = np.diff(offsets_tok)
        probs = np.zeros((n_tokens, int(per.max())))
        for t in range(n_tokens):
            wts = weights[offsets_tok[t] : offsets_tok[t + 1]]
            probs[t, : len(wts)] = wts / wts.sum()
        self.word_token_ = torch.as_tensor(token_of)
        self.token_word_offsets_ = torch.as_tensor(offsets_tok.astype(np.int64))
        self.word_offset_ = torch.as_tensor(offsets, dtype=_F64)
        self.word_features_ = torch.as_tensor(features, dtype=_F64)
        self.word_heights_ = torch.as_tensor(heights, dtype=_F64)
        self.word_weights_ = torch.as_tensor(weights, dtype=_F64)
        self.word_probs_ = torch.as_tensor(probs, dtype=_F64)
        self.word_letters_ = torch.as_tensor(letters)
        self.word_lengths_ = torch.as_tensor(np.array([len(s) for s in letter_seqs]))
        self.word_start_ = torch.as_tensor(start, dtype=_F64)

    # ------------------------------------------------------------ state

    def state_dict(self) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
        """All fitted arrays and a JSON-serialisable config.

        Returns
        -------
        arrays : dict of str to Tensor
            Contiguous tensors (names without prefix).
        config : dict
            Constructor parameters, scalars and the letter vocabulary's
            settings.
        """
        check_is_fitted(self, _FITTED)
        lt = self.letters_
        vocab = lt.vocabulary_
        arrays = {
            "tokens": self.tokens_,
            "token_counts": self.token_counts_,
            "token_probs": self.token_probs_,
            "grid": self.grid_,
            "word_token": self.word_token_,
            "token_word_offsets": self.token_word_offsets_,
            "word_offset": self.word_offset_,
            "word_features": self.word_features_,
            "word_heights": self.word_heights_,
            "word_weights": self.word_weights_,
            "word_probs": self.word_probs_,
            "word_letters": self.word_letters_,
            "word_lengths": self.word_lengths_,
            "word_start": self.word_start_,
            "letter_velocities": self.letter_velocities_,
            "process_cov": self.process_cov_,
            "letters.nodes": torch.as_tensor(vocab.nodes_),
            "letters.edges": torch.as_tensor(vocab.edges_),
            "letters.feature_weights": torch.as_tensor(vocab.feature_weights_),
            "letters.means": torch.as_tensor(vocab.means_),
            "letters.covariances": torch.as_tensor(vocab.covariances_),
            "letters.counts": torch.as_tensor(vocab.counts_),
            "letters.letter_means": lt.letter_means_,
            "letters.letter_covs": lt.letter_covs_,
            "letters.letter_counts": lt.letter_counts_,
            "letters.drift": lt.drift_,
            "letters.process_cov": lt.process_cov_,
            "letters.observation_cov": lt.observation_cov_,
            "letters.initial_cov": lt.initial_cov_,
            "letters.table_counts": lt.table_.counts_,
            "letters.table_initial_counts": lt.table_.initial_counts_,
            "letters.table_probs": lt.table_.probs_,
            "letters.table_initial_probs": lt.table_.initial_probs_,
            "letters.table_jump_probs": lt.table_.jump_probs_,
        }
        arrays = {k: v.detach().clone().contiguous() for k, v in arrays.items()}
        config = {
            "schema": STATE_SCHEMA,
            "kind": "motion-dictionary",
            "params": {
                "max_letters": int(self.max_letters),
                "offset_bin": float(self.offset_bin),
                "words_per_bin": int(self.words_per_bin),
                "window": float(self.window),
                "grid_step": float(self.grid_step),
                "scales": [float(s) for s in self.scales],
                "alpha": float(self.alpha),
                "max_training_letters": int(self.max_training_letters),
                "reg_covar": float(self.reg_covar),
                "random_state": int(self.random_state),
            },
            "nominal_letter": int(self.nominal_letter_),
            "speed_mps": self.speed_mps_,
            "step_m": self.step_m_,
            "step_duration_s": self.step_duration_s_,
            "n_legs": dict(self.n_legs_),
            "letters": {
                "max_letters": int(lt.max_letters),
                "reg_covar": float(lt.reg_covar),
                "concentration": float(lt.concentration),
                "random_state": int(lt.random_state),
                "n_samples_seen": int(vocab.n_samples_seen_),
            },
        }
        json.dumps(config)  # fail here, not in the bundle writer
        return arrays, config

    @classmethod
    def from_state_dict(
        cls, arrays: dict[str, torch.Tensor], config: dict[str, Any]
    ) -> MotionDictionary:
        """Rebuild a fitted dictionary from :meth:`state_dict` output.

        Parameters
        ----------
        arrays : dict of str to Tensor
        config : dict

        Returns
        -------
        MotionDictionary
            Reproduces the original's outputs exactly.
        """
        if not isinstance(config, dict) or config.get("kind") != "motion-dictionary":
            raise ValueError(
                f"config must be a motion-dictionary state (kind 'motion-dictionary'); got "
                f"{config.get('kind') if isinstance(config, dict) else type(config).__name__!r}"
            )
        if config.get("schema") != STATE_SCHEMA:
            raise ValueError(f"config schema must be {STATE_SCHEMA}; got {config.get('schema')!r}")
        a = {k: torch.as_tensor(v) for k, v in arrays.items()}
        self = cls(**config["params"])
        self.tokens_ = a["tokens"].to(_F64)
        self.token_counts_ = a["token_counts"].to(_F64)
        self.token_probs_ = a["token_probs"].to(_F64)
        self.grid_ = a["grid"].to(_F64)
        self.word_token_ = a["word_token"].long()
        self.token_word_offsets_ = a["token_word_offsets"].long()
        self.word_offset_ = a["word_offset"].to(_F64)
        self.word_features_ = a["word_features"].to(_F64)
        self.word_heights_ = a["word_heights"].to(_F64)
        self.word_weights_ = a["word_weights"].to(_F64)
        self.word_probs_ = a["word_probs"].to(_F64)
        self.word_letters_ = a["word_letters"].long()
        self.word_lengths_ = a["word_lengths"].long()
        self.word_start_ = a["word_start"].to(_F64)
        self.letter_velocities_ = a["letter_velocities"].to(_F64)
        self.process_cov_ = a["process_cov"].to(_F64)
        self.nominal_letter_ = int(config["nominal_letter"])
        self.speed_mps_ = float(config["speed_mps"])
        self.step_m_ = float(config["step_m"])
        self.step_duration_s_ = float(config["step_duration_s"])
        self.n_legs_ = dict(config["n_legs"])
        lc = config["letters"]
        lt = MotionLetters(
            max_letters=lc["max_letters"],
            reg_covar=lc["reg_covar"],
            concentration=lc["concentration"],
            random_state=lc["random_state"],
        )
        vocab = lt.vocabulary()
        nodes = a["letters.nodes"].to(_F64).numpy().copy()
        fw = a["letters.feature_weights"].to(_F64).numpy().copy()
        vocab.n_features_in_ = nodes.shape[1]
        vocab.feature_weights_ = fw
        vocab._scale = np.sqrt(fw)
        vocab._W = nodes * vocab._scale
        vocab.nodes_ = nodes
        vocab.edges_ = a["letters.edges"].long().numpy().copy()
        vocab.n_letters_ = nodes.shape[0]
        vocab.means_ = a["letters.means"].to(_F64).numpy().copy()
        vocab.covariances_ = a["letters.covariances"].to(_F64).numpy().copy()
        vocab.counts_ = a["letters.counts"].long().numpy().copy()
        vocab.n_samples_seen_ = int(lc["n_samples_seen"])
        K = nodes.shape[0]
        table = TransitionTable.from_probs(
            a["letters.table_probs"].to(_F64),
            a["letters.table_initial_probs"].to(_F64),
            concentration=lc["concentration"],
        )
        table.counts_ = a["letters.table_counts"].to(_F64)
        table.initial_counts_ = a["letters.table_initial_counts"].to(_F64)
        table.probs_ = a["letters.table_probs"].to(_F64)
        table.initial_probs_ = a["letters.table_initial_probs"].to(_F64)
        table.jump_probs_ = a["letters.table_jump_probs"].to(_F64)
        lt.vocabulary_ = vocab
        lt.n_letters_ = K
        lt.n_features_ = nodes.shape[1]
        lt.letter_means_ = a["letters.letter_means"].to(_F64)
        lt.letter_covs_ = a["letters.letter_covs"].to(_F64)
        lt.letter_counts_ = a["letters.letter_counts"].to(_F64)
        lt.table_ = table
        eye = torch.eye(lt.n_features_, dtype=_F64)
        lt.transition_matrix_ = eye
        lt.observation_matrix_ = eye.clone()
        lt.drift_ = a["letters.drift"].to(_F64)
        lt.process_cov_ = a["letters.process_cov"].to(_F64)
        lt.observation_cov_ = a["letters.observation_cov"].to(_F64)
        lt.initial_cov_ = a["letters.initial_cov"].to(_F64)
        self.letters_ = lt
        return self

    # ------------------------------------------------------------ tokens

    @property
    def tokens(self) -> list[tuple[float, float]]:
        """Token keys ``(radius_m, power_w)``; index 0 is ``T_0`` (nominal, ``(0, 0)``)."""
        check_is_fitted(self, _FITTED)
        return [(float(r), float(p)) for r, p in self.tokens_.tolist()]

    @property
    def n_tokens(self) -> int:
        """Number of tokens, ``T_0`` included."""
        check_is_fitted(self, _FITTED)
        return int(self.tokens_.shape[0])

    @property
    def n_words(self) -> int:
        """Number of words, the nominal word included."""
        check_is_fitted(self, _FITTED)
        return int(self.word_token_.shape[0])

    @property
    def n_letters(self) -> int:
        """Number of velocity letters."""
        check_is_fitted(self, _FITTED)
        return int(self.letters_.n_letters_)

    def nearest_token(self, radius_m: float, power_w: float) -> int:
        """Index of the jammer-type token closest to ``(radius_m, power_w)``.

        Distance is relative in radius and logarithmic in power; ``T_0`` is
        never returned.

        Parameters
        ----------
        radius_m : float
            Jamming radius (> 0).
        power_w : float
            Jammer power (> 0).

        Returns
        -------
        int
            Token index in ``[1, n_tokens)``.
        """
        check_is_fitted(self, _FITTED)
        check_scalar(radius_m, "radius_m", numbers.Real, low=0.0, include_low=False)
        check_scalar(power_w, "power_w", numbers.Real, low=0.0, include_low=False)
        keys = self.tokens[1:]
        return 1 + min(
            range(len(keys)), key=lambda i: _token_distance(keys[i], (radius_m, power_w))
        )

    def words_of(self, token: int) -> torch.Tensor:
        """Global word indices of a token, sorted by lateral offset.

        Parameters
        ----------
        token : int

        Returns
        -------
        LongTensor of shape (n_words_of_token,)
        """
        t = self._check_token(token)
        lo, hi = self.token_word_offsets_[t : t + 2].tolist()
        return torch.arange(lo, hi)

    def _check_token(self, token: Any) -> int:
        check_is_fitted(self, _FITTED)
        if isinstance(token, bool) or not isinstance(token, (numbers.Integral,)):
            raise TypeError(f"token must be an integer token index; got {token!r}")
        if not 0 <= int(token) < self.n_tokens:
            raise ValueError(f"token must lie in [0, {self.n_tokens}); got {token}")
        return int(token)

    # ------------------------------------------------------------ geometry

    def word_path(self, word: int, radius_m: float | None = None) -> torch.Tensor:
        """Return a word's profile as a polyline in the jammer frame, in metres.

        Parameters
        ----------
        word : int
            Global word index (not the nominal word 0).
        radius_m : float, optional
            Radius to scale by (the token's by default).

        Returns
        -------
        Tensor of shape (G, 2)
            ``(xi * r, w(xi) * r)``: the jammer at the origin, the leg along
            ``+x``, the path passing the jammer on its left.
        """
        check_is_fitted(self, _FITTED)
        if not 1 <= int(word) < self.n_words:
            raise ValueError(f"word must lie in [1, {self.n_words}) (0 is straight); got {word}")
        r = float(self.tokens_[self.word_token_[word], 0]) if radius_m is None else radius_m
        return torch.stack([self.grid_, self.word_heights_[word]], -1) * r

    def candidate_paths(
        self,
        token: int,
        leg_start_xy: Any,
        leg_end_xy: Any,
        jammer_xy: Any,
        from_xy: Any = None,
        *,
        n_max: int = 48,
        scales: Sequence[float] | None = None,
        radius_m: float | None = None,
        spacing_m: float = 2.0,
        include_nominal: bool = False,
    ) -> CandidatePaths:
        """Transform the token's words to this leg and jammer position, in both mirrors.

        For every jammer hypothesis, mirror orientation and scale, the words
        whose index features ``(q, 1/|xi_a|, 1/|xi_b|)`` are nearest to the
        leg's are placed at the jammer and joined to the start and end point
        by tangents (module docstring). All candidates are built in one
        batched pass.

        Parameters
        ----------
        token : int
            Token index (e.g. :meth:`nearest_token`); ``0`` gives the straight path.
        leg_start_xy, leg_end_xy : array-like of shape (2,)
            The leg's regions (they define the leg frame).
        jammer_xy : array-like of shape (2,) or (k, 2)
            Jammer position hypotheses (e.g. the posterior's modes).
        from_xy : array-like of shape (2,), optional
            The UAV's current position mid-leg: paths start there.
        n_max : int
            Largest number of candidates: ``max(1, n_max // (k * 2 *
            len(scales)))`` words per hypothesis, mirror and scale, in
            hypothesis order (so pass a few modes of a posterior, not its
            particles: candidates past ``n_max`` are dropped).
        scales : sequence of float, optional
            Profile scalings (>= 1; ``self.scales`` by default).
        radius_m : float, optional
            Jamming radius (the token's by default).
        spacing_m : float
            Largest spacing of the resampled points.
        include_nominal : bool
            Also return the straight path (word 0) first.

        Returns
        -------
        CandidatePaths

        References
        ----------
        Krayani et al., Section III-C: the token ``T_theta*`` and its words
        (eq. 21 chooses among them).
        """
        t = self._check_token(token)
        scales = np.array(_check_scales(self.scales if scales is None else scales))
        check_scalar(n_max, "n_max", numbers.Integral, low=1)
        check_scalar(spacing_m, "spacing_m", numbers.Real, low=0.0, include_low=False)
        A = _point(leg_start_xy, "leg_start_xy")
        B = _point(leg_end_xy, "leg_end_xy")
        S = A if from_xy is None else _point(from_xy, "from_xy")
        J = _numpy(jammer_xy).reshape(-1, 2)
        if J.shape[0] == 0 or not np.isfinite(J).all():
            raise ValueError(f"jammer_xy must hold finite (k, 2) positions; got {jammer_xy!r}")
        r = float(self.tokens_[t, 0]) if radius_m is None else float(radius_m)
        if t == 0 or r <= 0:
            one = np.zeros(1)
            return _pack(np.stack([S, B])[None], one, one + 1, one + 1, one, J, r, spacing_m)
        u, nv, L = _leg_frame(A, B)
        dx, dy = (J - A) @ u, (J - A) @ nv  # (k,)
        xs, ys = float((S - A) @ u), float((S - A) @ nv)
        lo, hi = self.token_word_offsets_[t : t + 2].tolist()
        feats = self.word_features_.numpy()[lo:hi] / _FEATURE_SCALE
        k = J.shape[0]
        sides = np.array([1.0, -1.0])
        f = np.stack(
            np.broadcast_arrays(
                sides[None, :] * dy[:, None] / r,
                _approach((xs - dx) / r)[:, None],
                _approach((L - dx) / r)[:, None],
            ),
            -1,
        )
        f = f / _FEATURE_SCALE  # (k, 2, 3)
        d = ((feats[None, None] - f[:, :, None]) ** 2).sum(-1)  # (k, 2, n_words)
        per = max(1, min(hi - lo, n_max // (k * 2 * len(scales))))
        near = lo + np.argsort(d, axis=-1, kind="stable")[..., :per]  # (k, 2, per)
        shape = (k, 2, len(scales), per)
        hyp = np.broadcast_to(np.arange(k)[:, None, None, None], shape).reshape(-1)
        side = np.broadcast_to(sides[None, :, None, None], shape).reshape(-1)
        scale = np.broadcast_to(scales[None, None, :, None], shape).reshape(-1)
        word = np.broadcast_to(near[:, :, None, :], shape).reshape(-1)
        m = max(1, n_max - (1 if include_nominal else 0))
        hyp, side, scale, word = hyp[:m], side[:m], scale[:m], word[:m]
        R = r * scale
        dxh, dyc = dx[hyp], side * dy[hyp]
        verts = _envelope(
            self.grid_.numpy(),
            self.word_heights_.numpy()[word],
            (xs - dxh) / R,
            (side * ys - dyc) / R,
            (L - dxh) / R,
            -dyc / R,
        )  # (n, G + 2, 2) jammer frame
        x = dxh[:, None] + R[:, None] * verts[..., 0]
        y = side[:, None] * (dyc[:, None] + R[:, None] * verts[..., 1])
        world = A + x[..., None] * u + y[..., None] * nv
        if include_nominal:
            straight = np.concatenate([S[None], np.broadcast_to(B, (world.shape[1] - 1, 2))])
            world = np.concatenate([straight[None], world])
            word = np.concatenate([[0], word])
            side = np.concatenate([[1.0], side])
            scale = np.concatenate([[1.0], scale])
            hyp = np.concatenate([[0], hyp])
        return _pack(world, word, side, scale, hyp, J, r, spacing_m)

    def plan_leg(
        self,
        leg_start_xy: Any,
        leg_end_xy: Any,
        jammer_xy: Any,
        radius_m: Any,
        power_w: Any,
        *,
        n_max: int = 48,
        scales: Sequence[float] | None = None,
        spacing_m: float = 2.0,
    ) -> torch.Tensor:
        """Plan a leg around known jammers with the dictionary's words.

        The leg is split at the midpoints between consecutive jammers'
        projections on it; each piece takes the candidates of its jammer's
        token (:meth:`candidate_paths`) and keeps the one of least exposure
        to all the given disks (:func:`path_risk`, the known-jammer case of
        eq. 21), then the shortest.

        Parameters
        ----------
        leg_start_xy, leg_end_xy : array-like of shape (2,)
        jammer_xy : array-like of shape (k, 2)
        radius_m, power_w : array-like of shape (k,)
            The jammers' types (each picks its token with :meth:`nearest_token`).
        n_max, scales, spacing_m
            As in :meth:`candidate_paths`.

        Returns
        -------
        Tensor of shape (P, 2)
            The planned polyline from the start to the end.
        """
        check_is_fitted(self, _FITTED)
        A = _point(leg_start_xy, "leg_start_xy")
        B = _point(leg_end_xy, "leg_end_xy")
        J = _numpy(jammer_xy).reshape(-1, 2)
        radii = _numpy(radius_m).reshape(-1)
        powers = _numpy(power_w).reshape(-1)
        if not (len(radii) == len(powers) == J.shape[0]):
            raise ValueError(
                f"jammer_xy, radius_m and power_w must describe the same k jammers; got "
                f"{J.shape[0]}, {len(radii)} and {len(powers)}"
            )
        if J.shape[0] == 0:
            return torch.from_numpy(np.stack([A, B]))
        u, _, L = _leg_frame(A, B)
        along = (J - A) @ u
        order = np.argsort(along, kind="stable")
        mids = 0.5 * (along[order[1:]] + along[order[:-1]])
        cuts = np.clip(np.concatenate([[0.0], mids, [L]]), 0.0, L)
        pieces = []
        for i, j in enumerate(order.tolist()):
            # Each piece is a sub-leg from one cut to the next with one jammer.
            cand = self.candidate_paths(
                self.nearest_token(float(radii[j]), float(powers[j])),
                A + cuts[i] * u,
                A + cuts[i + 1] * u,
                J[j],
                n_max=n_max,
                scales=scales,
                radius_m=float(radii[j]),
                spacing_m=spacing_m,
                include_nominal=True,
            )
            pieces.append(cand.paths[_least_exposed(cand, J, radii)].numpy())
        paths = [np.concatenate([pieces[0]] + [p[1:] for p in pieces[1:]])]
        if len(order) > 1:
            # Jammers passed on one side: one envelope over all their profiles
            # (the expert's bitangent between two disks), for either side.
            for side in (1.0, -1.0):
                for scale in _check_scales(self.scales if scales is None else scales):
                    paths.append(self._joint_path(A, B, J, radii, powers, side, scale))
        if len(paths) == 1:
            return torch.from_numpy(paths[0])
        P = max(len(p) for p in paths)
        padded = np.stack(
            [np.concatenate([p, np.broadcast_to(p[-1], (P - len(p), 2))]) for p in paths]
        )
        seg = np.hypot(*np.diff(padded, axis=1).transpose(2, 0, 1))
        P = max(2, int(math.ceil(float(seg.sum(-1).max()) / spacing_m)) + 1)
        resampled, lengths = _resample(padded, P)
        risk = path_risk(resampled, J, None, radii, resolution_m=0.0)
        best = int(np.argmin(risk.exposure_m.numpy() * 1e6 + lengths))
        return torch.from_numpy(np.ascontiguousarray(paths[best]))

    def _joint_path(self, A, B, J, radii, powers, side, scale) -> np.ndarray:
        """Upper hull of several jammers' word profiles, all passed on one side."""
        u, nv, L = _leg_frame(A, B)
        dx, dy = (J - A) @ u, (J - A) @ nv
        pts = []
        for k in range(J.shape[0]):
            t = self.nearest_token(float(radii[k]), float(powers[k]))
            lo, hi = self.token_word_offsets_[t : t + 2].tolist()
            r = float(radii[k])
            f = np.array([side * dy[k] / r, _approach(-dx[k] / r), _approach((L - dx[k]) / r)])
            feats = self.word_features_.numpy()[lo:hi]
            w = lo + int(np.argmin((((feats - f) / _FEATURE_SCALE) ** 2).sum(-1)))
            R = r * scale
            pts.append(
                np.stack(
                    [
                        dx[k] + R * self.grid_.numpy(),
                        side * dy[k] + R * self.word_heights_.numpy()[w],
                    ],
                    -1,
                )
            )
        prof = np.concatenate(pts)
        prof = prof[(prof[:, 0] > 0.0) & (prof[:, 0] < L)]
        prof = prof[np.argsort(prof[:, 0], kind="stable")]
        hull = _upper_hull(np.zeros(2), prof, np.array([L, 0.0]), len(prof) + 2)
        return A + hull[:, :1] * u + side * hull[:, 1:] * nv

    # ------------------------------------------------------------ execution

    def attractor(
        self, process_std_m: float = 0.0, observation_std_m: float = 0.5
    ) -> AttractorKalman:
        """Build the Kalman attractor of eq. (14) at the demonstrations' step duration.

        Parameters
        ----------
        process_std_m : float
            Standard deviation of ``eps_t`` per axis (0: the fitted
            ``process_cov_``).
        observation_std_m : float
            Standard deviation of a position fix per axis.

        Returns
        -------
        AttractorKalman
        """
        check_is_fitted(self, _FITTED)
        Q = self.process_cov_ if process_std_m <= 0 else process_std_m**2
        return AttractorKalman(
            alpha=float(self.alpha),
            dt=self.step_duration_s_,
            process_cov=Q,
            observation_cov=max(observation_std_m, 1e-6) ** 2,
            dim=2,
        )

    def execute(
        self,
        path: Any,
        start_xy: Any = None,
        *,
        step_m: float | None = None,
        lookahead_m: float | None = None,
        process_std_m: float = 0.0,
        observation_std_m: float = 0.5,
        seed: int = 0,
        max_steps: int | None = None,
    ) -> Execution:
        """Fly polylines through the Kalman attractor, closed loop.

        At every step the attractor's target is the path's next waypoint: the
        point ``lookahead_m`` ahead of the projection of the current position
        estimate on the path (pure pursuit). The velocity letter points at it,
        ``l_t = (step / (alpha dt)) * unit(target - x_hat_t)``, so the flown
        step ``alpha l_t dt`` has length ``step_m`` (shorter only on arrival).
        Aiming at the path itself rather than integrating the word's letters
        open loop keeps quantisation and noise errors from accumulating; the
        corners of the path are cut by at most about ``lookahead_m``
        (``lookahead_m^2 / (8 R)`` on an arc of radius ``R``). With ``process_std_m > 0`` the true
        position gets ``eps_t ~ N(0, process_std_m^2 I)`` and a position fix
        of standard deviation ``observation_std_m`` at every step, which the
        Kalman filter fuses into the estimate that steers.

        Parameters
        ----------
        path : Tensor of shape (P, 2) or (n, P, 2), a list of (P_i, 2), or int
            Waypoints (world frame), e.g. :attr:`CandidatePaths.paths` (a
            list is padded with its last points); an int is a word, flown
            along its profile in its jammer frame (:meth:`word_path`).
        start_xy : Tensor of shape (2,) or (n, 2), optional
            Start (the first waypoint by default).
        step_m : float, optional
            Flown step (the demonstrations' by default).
        lookahead_m : float, optional
            Pure-pursuit lookahead along the path (``2 * step_m`` by default).
        process_std_m : float
            Process noise of the flown position (0: deterministic).
        observation_std_m : float
            Position-fix noise when ``process_std_m > 0``.
        seed : int
            Seed of the noise.
        max_steps : int, optional
            Step cap (1.5 times the longest path in steps by default).

        Returns
        -------
        Execution

        References
        ----------
        Krayani et al., eq. (14).
        """
        check_is_fitted(self, _FITTED)
        if isinstance(path, numbers.Integral) and not isinstance(path, bool):
            path = self.word_path(int(path))
        W, single = _as_waypoints(path)
        n, P, _ = W.shape
        step = self.step_m_ if step_m is None else float(step_m)
        check_scalar(step, "step_m", numbers.Real, low=0.0, include_low=False)
        look = 2.0 * step if lookahead_m is None else float(lookahead_m)
        check_scalar(look, "lookahead_m", numbers.Real, low=0.0)
        check_scalar(process_std_m, "process_std_m", numbers.Real, low=0.0)
        x = (
            W[:, 0].clone()
            if start_xy is None
            else torch.as_tensor(np.asarray(start_xy, dtype=np.float64)).expand(n, 2).clone()
        )
        seg = torch.linalg.vector_norm(W[:, 1:] - W[:, :-1], dim=-1)
        if max_steps is None:
            far = torch.linalg.vector_norm(W[:, 0] - x, dim=-1)
            max_steps = int(math.ceil(1.5 * float((seg.sum(-1) + far).max()) / step)) + 10
        att = self.attractor(process_std_m, observation_std_m)
        alpha_dt = att.alpha * att.dt
        noisy = process_std_m > 0
        gen = torch.Generator().manual_seed(int(seed))
        est, cov = x.clone(), torch.zeros(2, 2, dtype=_F64)
        rows = torch.arange(n)
        seg_len = seg if P > 1 else torch.zeros(n, 1, dtype=_F64)
        cum = torch.cat([torch.zeros(n, 1, dtype=_F64), seg_len.cumsum(-1)], -1)  # (n, P)
        total = cum[:, -1]
        # Rows shifted past each other: one searchsorted serves the whole batch.
        shift = (torch.arange(n, dtype=_F64) * (float(total.max()) + look + 1.0))[:, None]
        flat_cum = (cum + shift).reshape(-1).contiguous()
        k = torch.zeros(n, dtype=torch.long)  # current segment
        # The last segment of positive length of each row (lists are padded).
        idx = torch.arange(max(P - 1, 1)).expand(n, -1)
        last_k = torch.where(seg_len > 0, idx, torch.zeros_like(idx)).max(-1).values
        done = torch.zeros(n, dtype=torch.bool)
        last_seg = max(P - 2, 0)
        pos_hist, est_hist, vel_hist, cmd_hist = [x.clone()], [est.clone()], [], []
        n_steps = torch.zeros(n, dtype=torch.long)
        for _ in range(max_steps):
            # Pure pursuit: project the estimate on the path (segments only
            # move forward), then aim at the path point lookahead_m ahead.
            if P > 1:
                for _ in range(P):
                    t, d_here = _project(W, rows, k, est)
                    ahead = torch.minimum(k + 1, last_k)
                    _, d_next = _project(W, rows, ahead, est)
                    # Move on past a segment's end, or when the next segment is
                    # nearer (a corner already cut).
                    adv = (k < last_k) & ((t >= 1.0) | (d_next < d_here))
                    if not adv.any():
                        break
                    k = k + adv.long()
                s_proj = cum[rows, k] + t.clamp(0.0, 1.0) * seg_len[rows, k]
                s_aim = torch.minimum(s_proj + look, total)
                at_end = s_aim >= total - 1e-12
                j = torch.searchsorted(flat_cum, (s_aim + shift[:, 0]).contiguous(), right=True)
                j = (j - 1 - rows * P).clamp(0, last_seg)
                sl = seg_len[rows, j]
                frac = torch.where(
                    sl > 0, (s_aim - cum[rows, j]) / sl.clamp_min(1e-300), torch.zeros_like(sl)
                ).clamp(0.0, 1.0)
                aim = W[rows, j] + frac[:, None] * (W[rows, j + 1] - W[rows, j])
                aim = torch.where(at_end[:, None], W[:, -1], aim)
            else:
                aim, at_end = W[:, 0], torch.ones(n, dtype=torch.bool)
            delta = aim - est
            dist_t = torch.linalg.vector_norm(delta, dim=-1)
            moving = (dist_t > 1e-9) & ~done
            if not moving.any():
                break
            # Full steps, except the one that lands on the end.
            arriving = at_end & (dist_t <= step)
            length = torch.where(arriving, dist_t, torch.full_like(dist_t, step))
            direction = delta / dist_t.clamp_min(1e-12)[:, None]
            command = torch.where(
                moving[:, None], direction * (length / alpha_dt)[:, None], torch.zeros_like(delta)
            )
            pred = att.predict(est, cov, command)
            if noisy:
                eps = torch.randn(n, 2, generator=gen, dtype=_F64) * process_std_m
                x = x + alpha_dt * command + eps * moving[:, None]
                z = x + torch.randn(n, 2, generator=gen, dtype=_F64) * observation_std_m
                state, _ = att.update(pred.mean, pred.cov, z)
                est = torch.where(moving[:, None], state.mean, est)
                cov = state.cov
            else:
                x = pred.mean
                est = pred.mean
            n_steps = n_steps + moving.long()
            done = done | (arriving & moving)
            pos_hist.append(x.clone())
            est_hist.append(est.clone())
            flown = alpha_dt * command / att.dt
            vel_hist.append(torch.cat([flown, torch.zeros(n, 1, dtype=_F64)], -1))
            cmd_hist.append(torch.cat([command, torch.zeros(n, 1, dtype=_F64)], -1))
        positions = torch.stack(pos_hist, 1)
        estimates = torch.stack(est_hist, 1)
        if vel_hist:
            velocity = torch.stack(vel_hist, 1)
            commands = torch.stack(cmd_hist, 1)
        else:
            velocity = commands = torch.zeros(n, 0, 3, dtype=_F64)
        out = Execution(positions, estimates, velocity, commands, n_steps)
        if single:
            out = Execution(*(v[0] for v in out))
        return out

    # ------------------------------------------------------------ Pyro model

    def model(
        self,
        n_steps: int,
        token: int | None = None,
        positions: Any = None,
        n_samples: int | None = None,
    ) -> dict[str, torch.Tensor]:
        """Run Dictionary 2 as a Pyro generative model: token, word, letters, positions.

        ``j ~ Categorical(token_probs_)`` picks the token (eq. 13), ``word ~
        Categorical(word_probs_[j])`` a word of it; the word spells its
        velocity letters (after its last letter, and for ``T_0``, the nominal
        letter: straight flight), and the attractor of eq. (14) moves the
        position by ``alpha * l_t^v * dt`` with ``l_t^v`` the letter's velocity
        commanded at ``1 / alpha`` (so the step is the demonstrated one) plus
        ``eps_t ~ N(0, process_cov_)``. Positions are in the word's jammer
        frame in metres (jammer at the origin, leg along ``+x``, the detour to
        ``+y``; a nominal word starts at the origin).

        Sites (batch is ``()`` or ``(n_samples,)``, plate ``"samples"``):

        - ``j``: LongTensor of shape batch, token index in ``[0, n_tokens)``;
        - ``word``: LongTensor of shape batch, word index within the token;
        - ``letter_t`` for ``t`` in ``0 .. n_steps - 1``: LongTensor of shape
          batch, velocity letter in ``[0, n_letters)`` (a point mass given
          the word);
        - ``velocity_t``: deterministic, shape batch + (3,), the letter's
          velocity ``[v_x, v_y, 0]`` in m/s;
        - ``x_t`` for ``t`` in ``0 .. n_steps``: shape batch + (2,), position
          before letter ``t`` (``x_0`` around the word's start).

        Parameters
        ----------
        n_steps : int
            Number of letters ``T``.
        token : int, optional
            Condition on this token (``j`` observed).
        positions : Tensor of shape (n_steps + 1, 2), optional
            Observed positions conditioning the ``x_t`` sites (NaN rows are
            left latent).
        n_samples : int, optional
            Independent draws in parallel.

        Returns
        -------
        dict
            ``"j"``, ``"word"`` (global index), ``"letters"`` (batch + (T,)),
            ``"x"`` (batch + (T + 1, 2)).

        References
        ----------
        Krayani et al., eqs. (13), (14).
        """
        check_is_fitted(self, _FITTED)
        check_scalar(n_steps, "n_steps", numbers.Integral, low=1)
        if token is not None:
            token = self._check_token(token)
        fn = self._unrolled
        if positions is not None:
            z = torch.as_tensor(np.asarray(positions, dtype=np.float64))
            if z.shape != (n_steps + 1, 2):
                raise ValueError(
                    f"positions must have shape ({n_steps + 1}, 2); got {tuple(z.shape)}"
                )
            data = {f"x_{t}": z[t] for t in range(n_steps + 1) if torch.isfinite(z[t]).all()}
            fn = poutine.condition(fn, data=data)
        return fn(int(n_steps), token, n_samples)

    def _unrolled(self, n_steps: int, token: int | None, n_samples: int | None) -> dict:
        batch = () if n_samples is None else (int(n_samples),)
        plate = (
            contextlib.nullcontext()
            if n_samples is None
            else pyro.plate("samples", n_samples, dim=-1)
        )
        att = self.attractor()
        radius = self.tokens_[:, 0]
        with plate:
            obs = None if token is None else torch.full(batch, token, dtype=torch.long)
            j = pyro.sample("j", dist.Categorical(probs=self.token_probs_), obs=obs)
            word_in = pyro.sample("word", dist.Categorical(probs=self.word_probs_[j]))
            word = self.token_word_offsets_[j] + word_in
            start = self.word_start_[word] * radius[j].unsqueeze(-1)
            x = pyro.sample("x_0", dist.MultivariateNormal(start, self.process_cov_))
            K = self.n_letters
            letters, xs = [], [x]
            length = self.word_lengths_[word]
            L = self.word_letters_.shape[1]
            for t in range(n_steps):
                spelled = self.word_letters_[word, min(t, L - 1)]
                letter_t = torch.where(
                    (t < length) & (spelled >= 0),
                    spelled,
                    torch.full_like(spelled, self.nominal_letter_),
                )
                onehot = torch.nn.functional.one_hot(letter_t, K).to(_F64)
                letter = pyro.sample(f"letter_{t}", dist.Categorical(probs=onehot))
                velocity = pyro.deterministic(
                    f"velocity_{t}", self.letter_velocities_[letter], event_dim=1
                )
                command = velocity[..., :2] / att.alpha
                msg = att.predictive_message(x, torch.zeros(2, 2, dtype=_F64), command)
                x = pyro.sample(f"x_{t + 1}", msg)
                letters.append(letter)
                xs.append(x)
        return {
            "j": j,
            "word": word,
            "letters": torch.stack(letters, -1),
            "x": torch.stack(xs, -2),
        }

    def generate(
        self, n_steps: int, seed: int = 0, n_samples: int | None = None, token: int | None = None
    ) -> dict[str, torch.Tensor]:
        """Sample :meth:`model` under a seed.

        Parameters
        ----------
        n_steps : int
        seed : int
            Random seed (Pyro's global RNG state is restored afterwards).
        n_samples : int, optional
        token : int, optional

        Returns
        -------
        dict
            As :meth:`model`.
        """
        check_scalar(seed, "seed", numbers.Integral, low=0)
        with poutine.seed(rng_seed=int(seed)):
            return self.model(n_steps, token=token, n_samples=n_samples)

    def __repr__(self) -> str:
        if getattr(self, "tokens_", None) is None:
            return f"{type(self).__name__}(random_state={self.random_state})"
        return (
            f"{type(self).__name__}(n_tokens={self.n_tokens}, n_words={self.n_words}, "
            f"n_letters={self.n_letters})"
        )


# --------------------------------------------------------------------------- helpers


def _check_scales(scales: Any) -> tuple[float, ...]:
    try:
        out = tuple(float(s) for s in scales)
    except TypeError:
        raise ValueError(f"scales must be a sequence of floats >= 1; got {scales!r}") from None
    if not out or any(not (math.isfinite(s) and s >= 1.0) for s in out):
        raise ValueError(
            f"scales must be a non-empty sequence of finite floats >= 1; got {scales!r}"
        )
    return out


def _point(value: Any, name: str) -> np.ndarray:
    t = _numpy(value)
    if t.shape != (2,) or not np.isfinite(t).all():
        raise ValueError(f"{name} must be 2 finite coordinates; got {value!r}")
    return t


def _token_distance(a: tuple[float, float], b: tuple[float, float]) -> float:
    ra, pa = a
    rb, pb = b
    dr = (ra - rb) / max(ra, rb, 1e-9)
    dp = math.log(max(pa, 1e-12) / max(pb, 1e-12))
    return dr * dr + dp * dp


def _farthest_points(f: np.ndarray, k: int) -> np.ndarray:
    """Deterministic farthest-point sample of ``k`` rows, starting at the medoid-ish row."""
    n = len(f)
    if n <= k:
        return np.arange(n)
    centre = np.median(f, axis=0)
    chosen = [int(np.argmin(((f - centre) ** 2).sum(-1)))]
    d = ((f - f[chosen[0]]) ** 2).sum(-1)
    while len(chosen) < k:
        nxt = int(np.argmax(d))
        chosen.append(nxt)
        d = np.minimum(d, ((f - f[nxt]) ** 2).sum(-1))
    return np.array(chosen)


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


def _pack(verts, word, side, scale, hyp, J, r, spacing_m) -> CandidatePaths:
    seg = np.hypot(*np.diff(verts, axis=1).transpose(2, 0, 1))
    P = max(2, int(math.ceil(float(seg.sum(-1).max()) / spacing_m)) + 1)
    paths, _ = _resample(verts, P)
    lengths = np.hypot(*np.diff(paths, axis=1).transpose(2, 0, 1)).sum(-1)
    hyp = np.asarray(hyp, dtype=np.int64)
    d = np.hypot(*(paths - J[hyp][:, None, :]).transpose(2, 0, 1))  # (n, P)
    if r > 0:
        # Judge a path that starts inside the disk from its first point outside.
        outside = d > r
        first = np.where(outside.any(-1), outside.argmax(-1), P - 1)
        clearance = np.where(np.arange(P)[None, :] >= first[:, None], d, np.inf).min(-1)
    else:
        clearance = d.min(-1)
    # Copies: some inputs are read-only broadcast views.
    return CandidatePaths(
        torch.tensor(paths, dtype=_F64),
        torch.tensor(lengths, dtype=_F64),
        torch.tensor(np.asarray(word), dtype=torch.long),
        torch.tensor(np.asarray(side), dtype=_F64),
        torch.tensor(np.asarray(scale), dtype=_F64),
        torch.tensor(hyp, dtype=torch.long),
        torch.tensor(clearance, dtype=_F64),
    )


def _least_exposed(cand: CandidatePaths, J: np.ndarray, radii: np.ndarray) -> int:
    risk = path_risk(cand.paths, J, None, radii, resolution_m=0.0)
    # Lexicographic: exposure to the known disks first, then length.
    key = risk.exposure_m.numpy() * 1e6 + cand.lengths_m.numpy()
    return int(np.argmin(key))


def _project(
    W: torch.Tensor, rows: torch.Tensor, k: torch.Tensor, p: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Projection parameter and distance of points ``p`` (n, 2) on segments ``k`` of ``W``."""
    a, ab = W[rows, k], W[rows, k + 1] - W[rows, k]
    L2 = (ab * ab).sum(-1)
    t = torch.where(L2 > 0, ((p - a) * ab).sum(-1) / L2.clamp_min(1e-300), torch.ones_like(L2))
    foot = a + t.clamp(0.0, 1.0)[:, None] * ab
    return t, torch.linalg.vector_norm(p - foot, dim=-1)


def _as_waypoints(path: Any) -> tuple[torch.Tensor, bool]:
    if isinstance(path, CandidatePaths):
        path = path.paths
    if isinstance(path, (list, tuple)):
        items = [torch.as_tensor(np.asarray(p, dtype=np.float64)) for p in path]
        if not items or any(p.dim() != 2 or p.shape[-1] != 2 or p.shape[0] < 1 for p in items):
            raise ValueError("path: a list of waypoint arrays, each of shape (P_i, 2)")
        P = max(p.shape[0] for p in items)
        W = torch.stack([torch.cat([p, p[-1:].expand(P - p.shape[0], 2)]) for p in items])
        return W, False
    W = torch.as_tensor(np.asarray(path, dtype=np.float64))
    if W.dim() == 2:
        W, single = W.unsqueeze(0), True
    else:
        single = False
    if W.dim() != 3 or W.shape[-1] != 2 or W.shape[1] < 1 or not torch.isfinite(W).all():
        raise ValueError(
            f"path must be finite waypoints of shape (P, 2) or (n, P, 2); got {tuple(W.shape)}"
        )
    return W, single


def _uav_sampling(dataset: Any) -> tuple[float, float]:
    """Read the demonstrations' UAV speed and step (the same in every mission)."""
    table = dataset.missions(columns=["scenario_json"])
    pairs = set()
    for text in table.column("scenario_json").to_pylist():
        uav = json.loads(text).get("uav", {})
        pairs.add((float(uav.get("speed_mps", 10.0)), float(uav.get("step_m", 1.0))))
    if len(pairs) != 1:
        raise ValueError(
            f"dataset: every mission must fly at one speed and step; got (speed_mps, step_m) "
            f"pairs {sorted(pairs)}"
        )
    return pairs.pop()
