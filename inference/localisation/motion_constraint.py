"""Joint position-velocity proposals for a moving gated jammer, from its boundary contacts.

This module owns the proposal with which a moving tracker's particles are
regenerated (issue 13, item 3). In the gated model a boundary contact at
step ``s_i`` (a clear step next to a jammed one, the jammed side at ``b_i``,
``gap_i`` apart) says that the jammer's position *then*, ``c_i = q + v (s_i -
s_ref) dt``, lies in the thin annulus ``r - gap_i < |c_i - b_i| <= r``. For a
velocity ``v`` the contacts are the static constraint in the jammer's own
frame: contact ``j`` becomes the contact at ``b_j - v (s_j - s_i) dt`` seen at
step ``s_i``. So a draw takes ``v`` from its prior and then the position at
one contact's step from that contact's annulus, or from the intersection of
two contacts' annuli in the moving frame. Two contacts at different times
then pin position and velocity jointly: every draw fits both, and the other
contacts and the clear steps weigh the velocity. The static version of the
same mixture, with its Jacobians, is :mod:`~gdbn.inference.localisation.regenerate`.

References
----------
Eqs. (4) and (19), numbered as in docs/design.md, "Equation numbering";
moving jammers in docs/design.md, "Moving and switching jammers".
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import Tensor

from gdbn.inference.localisation._common import DTYPE
from gdbn.inference.localisation.dynamics import sample_velocity
from gdbn.inference.localisation.regenerate import MAX_CONTACTS, _pairs

__all__ = ["MAX_REFINE_CONTACTS", "moving_contacts", "refine_to_contacts", "sample_moving_centres"]

# The refinement uses up to this many contacts (its cost is linear in them; the
# mixture's pairs, quadratic, use MAX_CONTACTS of them)
MAX_REFINE_CONTACTS = 64
# Share of the draws from single contacts' annuli (the defensive part: it
# needs one contact only); the rest from pairs of contacts.
SINGLE_SHARE = 0.3


def moving_contacts(
    idx: np.ndarray, step: np.ndarray, xy: np.ndarray, jammed: np.ndarray, own: np.ndarray,
    max_gap_m: float, max_contacts: int = MAX_CONTACTS,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Boundary contacts of one jammer in a stored history, evenly spread over time.

    Parameters
    ----------
    idx : ndarray of int, shape (n,)
        Store indices of the history, sorted (consecutive steps are
        consecutive indices).
    step : ndarray of int, shape (n,)
        Their time steps.
    xy : ndarray of shape (n, 2)
        UAV positions.
    jammed : ndarray of bool, shape (n,)
        Jammed by any jammer.
    own : ndarray of bool, shape (n,)
        Jammed and not explained by the other trackers (this jammer's).
    max_gap_m : float
        A contact's clear and jammed sides are at most this far apart.
    max_contacts : int
        At most this many contacts, evenly spaced in time.

    Returns
    -------
    contact_xy : ndarray of shape (K, 2)
        The jammed side ``b`` of each contact (K <= ``max_contacts``, the
        first and last kept).
    contact_step : ndarray of shape (K,)
    gap_m : ndarray of shape (K,)
    """
    nxt = np.flatnonzero(np.diff(idx) == 1) + 1  # positions i of consecutive pairs (i - 1, i)
    entering = own[nxt] & ~jammed[nxt - 1]
    leaving = own[nxt - 1] & ~jammed[nxt]
    b = np.concatenate([nxt[entering], nxt[leaving] - 1])
    a = np.concatenate([nxt[entering] - 1, nxt[leaving]])
    order = np.argsort(step[b], kind="stable")
    b, a = b[order], a[order]
    gap = np.hypot(*(xy[b] - xy[a]).T)
    ok = (gap > 0) & (gap <= max_gap_m)
    b, gap = b[ok], gap[ok]
    if len(b) > max_contacts:
        pick = np.unique(np.linspace(0, len(b) - 1, max_contacts).round().astype(int))
        b, gap = b[pick], gap[pick]
    return xy[b], step[b].astype(float), gap


def _counts(n: int, n_pairs: int) -> tuple[int, int]:
    """Draws from the single annuli and from the pairs (summing to ``n``)."""
    if n_pairs == 0:
        return n, 0
    n_single = max(1, round(SINGLE_SHARE * n))
    return n_single, n - n_single


def _draw(contact_xy, lag_s, gap_m, radius_m, vel, g) -> Tensor:
    """Each row's position at its component's first contact step; NaN where void.

    ``lag_s[i]`` is contact ``i``'s time after the reference step, in s.
    """
    n, k = radius_m.shape[0], contact_xy.shape[0]
    pairs = _pairs(contact_xy)
    n_single, _ = _counts(n, pairs.shape[0])
    u = torch.rand((n, 3), generator=g, dtype=DTYPE)
    out = torch.empty((n, 2), dtype=DTYPE)
    rows = torch.arange(n)
    s = rows[:n_single]
    i = s % k
    rho = radius_m[s] - gap_m[i] * u[s, 0]
    phi = 2.0 * math.pi * u[s, 1]
    c = contact_xy[i] + rho[:, None] * torch.stack([phi.cos(), phi.sin()], -1)
    out[s] = c - vel[s] * lag_s[i][:, None]
    if n_single < n:
        s = rows[n_single:]
        ij = pairs[(s - n_single) % pairs.shape[0]]
        i, j = ij[:, 0], ij[:, 1]
        bi = contact_xy[i]
        bj = contact_xy[j] - vel[s] * (lag_s[j] - lag_s[i])[:, None]  # in i's frame
        rho_i = radius_m[s] - gap_m[i] * u[s, 0]
        rho_j = radius_m[s] - gap_m[j] * u[s, 1]
        e = bj - bi
        d = torch.linalg.vector_norm(e, dim=-1).clamp_min(1e-9)
        e = e / d[:, None]
        along = (rho_i**2 - rho_j**2 + d**2) / (2.0 * d)
        h = (rho_i**2 - along**2).sqrt()  # NaN where the circles miss each other
        side = torch.where(u[s, 2] < 0.5, 1.0, -1.0).to(DTYPE)
        normal = torch.stack([-e[:, 1], e[:, 0]], -1)
        c = bi + along[:, None] * e + (side * h)[:, None] * normal
        out[s] = c - vel[s] * lag_s[i][:, None]
    return out


def _mixture_log_density(xy, vel, contact_xy, lag_s, gap_m, radius_m) -> Tensor:
    """Log density of the mixture at reference positions ``xy`` (M, 2) given ``v``, (M,).

    The deterministic-mixture density given each row's velocity and radius
    (the velocity's prior density is common to every component and cancels
    against the prior in the importance weight): a single contact's annulus
    ``1 / (2 pi gap_i rho_i)`` at ``c_i = q + v lag_i``; a pair ``(i, j)``
    ``|cross(b_j' - b_i, c_i - b_i)| / (2 gap_i gap_j rho_i rho_j)`` with
    ``b_j' = b_j - v (lag_j - lag_i)`` (the static pair density in ``i``'s
    frame; ``q -> c_i`` is a shift, of unit Jacobian).
    """
    n, k = xy.shape[0], contact_xy.shape[0]
    pairs = _pairs(contact_xy)
    n_single, n_pair = _counts(n, pairs.shape[0])
    c = xy[:, None, :] + vel[:, None, :] * lag_s[None, :, None]  # (M, K, 2)
    rho = torch.linalg.vector_norm(c - contact_xy[None], dim=-1)  # (M, K)
    r = radius_m[:, None]
    ring = (rho <= r) & (rho >= r - gap_m)
    ann = torch.where(ring, 1.0 / (2.0 * math.pi * gap_m * rho.clamp_min(1e-9)), 0.0)
    q = (n_single / n / k) * ann.sum(-1)
    if n_pair:
        i, j = pairs[:, 0], pairs[:, 1]
        shift = vel[:, None, :] * (lag_s[j] - lag_s[i])[None, :, None]  # (M, n_pairs, 2)
        e = contact_xy[j][None] - shift - contact_xy[i][None]
        w = c[:, i, :] - contact_xy[i][None]
        cross = (e[..., 0] * w[..., 1] - e[..., 1] * w[..., 0]).abs()
        dens = cross / (2.0 * gap_m[i] * gap_m[j] * rho[:, i] * rho[:, j]).clamp_min(1e-12)
        both = ring[:, i] & ring[:, j]
        q = q + (n_pair / n / pairs.shape[0]) * torch.where(both, dens, 0.0).sum(-1)
    return torch.log(q)


def sample_moving_centres(
    contact_xy: Tensor,
    contact_lag_s: Tensor,
    gap_m: Tensor,
    radius_m: Tensor,
    speed: tuple[float, float],
    generator: torch.Generator,
) -> tuple[Tensor, Tensor, Tensor]:
    """Jointly draw reference positions and velocities consistent with the contacts.

    Parameters
    ----------
    contact_xy : Tensor of shape (K, 2)
        Jammed side of each boundary contact (K >= 1).
    contact_lag_s : Tensor of shape (K,)
        Each contact's time after the reference step, in s (negative: before).
    gap_m : Tensor of shape (K,)
    radius_m : Tensor of shape (M,)
        Radius of each draw (from the prior).
    speed : (lo, hi)
        The velocity prior (:func:`~gdbn.inference.localisation.dynamics.sample_velocity`).
    generator : torch.Generator

    Returns
    -------
    xy : Tensor of shape (M, 2)
        Positions at the reference step (NaN where void).
    velocity : Tensor of shape (M, 2)
        Drawn from the prior.
    log_q : Tensor of shape (M,)
        Log density of ``xy`` given the velocity and radius; ``-inf`` where
        void. ``prior_position x likelihood / exp(log_q)`` is then the
        importance weight of the joint posterior (types and velocity drawn
        from their priors).
    """
    vel = sample_velocity(radius_m.shape[0], speed, generator)
    xy = _draw(contact_xy, contact_lag_s, gap_m, radius_m, vel, generator)
    valid = torch.isfinite(xy).all(-1)
    safe = torch.where(valid[:, None], xy, 0.0)
    log_q = _mixture_log_density(safe, vel, contact_xy, contact_lag_s, gap_m, radius_m)
    valid = valid & torch.isfinite(log_q)
    return (torch.where(valid[:, None], xy, math.nan), vel,
            torch.where(valid, log_q, -math.inf))


def refine_to_contacts(
    xy: Tensor,
    velocity: Tensor,
    contact_xy: Tensor,
    contact_lag_s: Tensor,
    gap_m: Tensor,
    radius_m: Tensor,
    n_iter: int = 12,
    scale: tuple[float, float] = (10.0, 0.5),
) -> tuple[Tensor, Tensor]:
    """Pull draws ``(q, v)`` into every contact's annulus by damped Gauss-Newton steps.

    A pair of contacts pins a draw's position for its velocity, but with
    three or more contacts the velocity itself is pinned to a patch a few
    cm/s wide (a contact's jammed side may lie 2 cm inside the disk) that
    prior draws seldom hit. This search moves each draw's four coordinates
    to put ``|q + v lag_i - b_i|`` inside ``[r - gap_i + m_i, r - m_i]`` for
    every contact (``m_i = min(gap_i / 4, 5 cm)``; the residual is the
    distance to that interval, zero inside it), by ``n_iter`` vectorised
    Levenberg-Marquardt steps whose damping ``|dq|^2 / s_q^2 + |dv|^2 / s_v^2``
    (``scale = (s_q, s_v)``) keeps a step that the contacts leave
    undetermined (fewer distinct contacts than four unknowns) short. It is a
    search, not a proposal with a density: the caller weighs the refined
    draws by prior times likelihood and lets the Metropolis sweeps that
    follow the resampling restore the posterior around them.

    Parameters
    ----------
    xy, velocity : Tensor of shape (M, 2)
        Positions at the reference step and velocities (m/s).
    contact_xy : Tensor of shape (K, 2)
    contact_lag_s : Tensor of shape (K,)
    gap_m : Tensor of shape (K,)
    radius_m : Tensor of shape (M,)
    n_iter : int
    scale : (float, float)
        Damping lengths ``s_q`` (m) and ``s_v`` (m/s).

    Returns
    -------
    xy, velocity : Tensor of shape (M, 2)
    """
    margin = torch.clamp(0.25 * gap_m, max=0.05)
    hi = radius_m[:, None] - margin[None, :]  # (M, K)
    lo = radius_m[:, None] - gap_m[None, :] + margin[None, :]
    lag = contact_lag_s[None, :, None]
    x = torch.cat([xy, velocity], -1)  # (M, 4)
    damp = torch.diag(torch.tensor([scale[0]] * 2 + [scale[1]] * 2, dtype=DTYPE) ** -2)
    for _ in range(n_iter):
        d = x[:, None, :2] + x[:, None, 2:] * lag - contact_xy[None]  # (M, K, 2)
        dist = torch.linalg.vector_norm(d, dim=-1).clamp_min(1e-9)
        f = torch.relu(dist - hi) - torch.relu(lo - dist)
        u = torch.where((f != 0)[..., None], d / dist[..., None], 0.0)
        jac = torch.cat([u, u * lag], -1)  # (M, K, 4)
        jtj = jac.transpose(1, 2) @ jac + damp
        grad = (jac.transpose(1, 2) @ f[..., None])[..., 0]
        x = x - torch.linalg.solve(jtj, grad)
    return x[:, :2].contiguous(), x[:, 2:].contiguous()
