"""Pricing of candidate paths under the jammer posteriors (objective (5), eq. 21).

This module owns what a detour costs the active-inference agent: the
closed-loop price of the disks (:func:`_closed_loop_penalty`: a disk entered
is detected at once and left around the known jammer), the open-loop expected
exposure (:func:`~gdbn.models.motion.path_risk`), and :func:`score`, which
applies them to the posterior of every threat, with disks grown to agree
with jammed samples the posterior leaves unexplained (``inside_mass_min``).
Under physical jamming :func:`score` hands over to
:func:`~gdbn.inference.agent.physical.score_physical` (no disks there).
"""

from __future__ import annotations

import numpy as np
import torch

from gdbn.inference.agent.geometry import _outside_area, _pad, _polyline_length
from gdbn.inference.agent.physical import score_physical
from gdbn.inference.agent.state import Belief, Mission, Settings
from gdbn.models.motion import merge_particle_cells, path_risk

__all__ = ["score", "watts_per_metre_inside"]


UNEXPLAINED_KEEP = 64  # unexplained jammed samples remembered (inside_mass_min)
# how far (m) an arc may stray past the area edge and still be flown (the UAV is held there)
AREA_TOL_M = 0.5


def watts_per_metre_inside(est: dict, mission: Mission) -> float:
    """Interference (W) objective (5) sums over one metre flown inside an estimated disk.

    ``power_w / altitude^2`` per step of ``step_m`` metres.
    """
    return float(est["power_w"]) / (mission.altitude_m**2) / mission.step_m


def score(
    candidates: list[np.ndarray], threats: list[tuple[int, dict]], belief: Belief,
    mission: Mission, settings: Settings,
) -> tuple[np.ndarray, np.ndarray, torch.Tensor]:
    """Return the expected cost (m) and metres inside the disks of candidates, and their resampling.

    Parameters
    ----------
    candidates : list of ndarray of shape (k_i, 2)
        Candidate paths.
    threats : list of (int, dict)
        The trackers near the leg and their estimates.
    belief, mission, settings
        The flight's belief (its posteriors; the unexplained jammed samples
        are updated), mission and settings.

    Returns
    -------
    cost, exposure : ndarray of shape (n,)
    padded : Tensor of shape (n, P, 2)
        The candidates resampled to one count of points (``_pad``), handed on
        to the information term so that it is not computed twice.
    """
    # the words placed from several hypotheses often coincide: price each once
    first: dict[tuple[int, bytes], int] = {}
    inv = np.array([first.setdefault((len(c), np.ascontiguousarray(c).tobytes()), len(first))
                    for c in candidates])
    if len(first) < len(candidates):
        uniq = [candidates[i] for i in np.unique(inv, return_index=True)[1]]
        cost, exposure, padded = score(uniq, threats, belief, mission, settings)
        return cost[inv], exposure[inv], padded[torch.from_numpy(inv)]
    if not belief.localiser.model.gated:
        # physical jamming: objective (5) and the Gamma_min region, no disks
        cost, below_m = score_physical(candidates, belief, mission, settings)
        return cost, below_m, _pad(candidates)
    lengths = np.array([_polyline_length(c) for c in candidates])
    cost = lengths.copy()
    exposure = np.zeros(len(candidates))
    padded = _pad(candidates)
    grown = _grown_radii(threats, belief, mission, settings)
    for k, est in threats:
        parts, logw = belief.localiser.posterior(k)
        w = torch.softmax(logw, 0)
        if k in grown:
            parts = {**parts, "radius_m": grown[k]}
        # objective (5) prices the interference; constraint (5d) forbids the
        # disk itself (the SINR there is below Gamma_min), priced per metre
        per_m = (watts_per_metre_inside(est, mission) * mission.metres_per_watt
                 + settings.violation_cost_m)
        if settings.exit_m is None:
            # open loop: every chord is flown to its end
            risk = path_risk(padded, parts["jammer_xy"], w, parts["radius_m"])
            exp_m = risk.exposure_m.numpy()
            cost = cost + exp_m * per_m
        else:
            penalty, exp_m = _closed_loop_penalty(
                padded.numpy(), lengths, parts["jammer_xy"].numpy(), w.numpy(),
                parts["radius_m"].numpy(), per_m, settings.exit_m, mission.known.area_m,
            )
            cost = cost + penalty
        exposure = exposure + exp_m
    return cost, exposure, padded


def _grown_radii(
    threats: list[tuple[int, dict]], belief: Belief, mission: Mission, settings: Settings
) -> dict[int, torch.Tensor]:
    """Return particle radii made to agree with jammed samples the posterior leaves unexplained.

    A jammed sample is unexplained when no threat's posterior puts
    ``inside_mass_min`` of its mass on disks containing it. Such samples
    are remembered (the UAV knows where it was jammed after it has left),
    and for as long as the posterior still misses them the disks of the
    most plausible threat of each (most mass containing it, else the
    nearest boundary, within half a radius) that miss it are grown to
    contain it ``exit_m`` (at least one step) deep.
    """
    floor = settings.inside_mass_min
    if floor is None or settings.exit_m is None or not threats:
        return {}
    if belief.jammed_now and belief.checked_step != belief.step:
        belief.checked_step = belief.step
        pos = belief.position
        if _inside_mass(threats, belief, pos[None]).max(0).values[0] < floor:
            belief.unexplained.append(pos)
            del belief.unexplained[:-UNEXPLAINED_KEEP]
    if not belief.unexplained:
        return {}
    pts = np.stack(belief.unexplained)
    mass, gap, d, inside = _inside_mass(threats, belief, pts, full=True)
    depth = max(settings.exit_m or 0.0, mission.step_m)
    explained = mass.max(0).values >= floor
    out: dict[int, torch.Tensor] = {}
    for q in torch.nonzero(~explained).flatten().tolist():
        # the most plausible threat: most mass containing it, else the nearest boundary
        j = max(range(len(threats)), key=lambda t: (float(mass[t, q]), -float(gap[t, q])))
        k, est = threats[j]
        if float(gap[j, q]) > 0.5 * float(est["radius_m"]):
            continue  # too far from every threat to be one of theirs
        r = out[k] if k in out else belief.localiser.posterior(k)[0]["radius_m"]
        # whole metres up: particles of equal radius in a cell still merge
        grow = torch.ceil(d[j][:, q] + depth).to(r.dtype)
        out[k] = torch.where(inside[j][:, q], r, torch.maximum(r, grow))
    return out


def _inside_mass(
    threats: list[tuple[int, dict]], belief: Belief, pts: np.ndarray, full: bool = False
):
    """Return the posterior mass of disks containing each of ``pts`` (Q, 2), shape (threats, Q).

    With ``full`` also the expected gap to the disks (threats, Q) and,
    per threat, the particle distances and inside masks (M, Q).
    """
    p = torch.as_tensor(pts, dtype=torch.float64)
    masses, gaps, ds, ins = [], [], [], []
    for k, _ in threats:
        parts, logw = belief.localiser.posterior(k)
        w = torch.softmax(logw.to(torch.float64), 0)
        r = parts["radius_m"].to(torch.float64)[:, None]
        xy = parts["jammer_xy"].to(torch.float64)
        d = torch.sqrt(((xy[:, None, :] - p[None]) ** 2).sum(-1))  # (M, Q)
        inside = d <= r
        masses.append(w @ inside.to(torch.float64))
        if full:
            gaps.append(w @ torch.clamp(d - r, min=0.0))
            ds.append(d)
            ins.append(inside)
    if not full:
        return torch.stack(masses)
    return torch.stack(masses), torch.stack(gaps), ds, ins


def _around_disk_m(
    x: np.ndarray, g: np.ndarray, c: np.ndarray, r: np.ndarray,
    area_m: tuple[float, float] | None = None,
) -> np.ndarray:
    """Shortest length from ``x`` (on a disk's boundary) to ``g`` outside the disk, batched.

    Along the arc to the tangent point of ``g`` (the nearer way round), then
    the tangent; the straight distance when it does not cross the disk or when
    ``g`` is inside it. With ``area_m`` the way round stays in the mission
    area: where the nearer arc leaves it (a disk against the area's edge,
    whose gap to the edge is closed) the UAV, held inside, goes the far way.
    """
    straight = np.hypot(*(g - x).T)
    vg, vx = g - c, x - c
    dg = np.hypot(*vg.T)
    outside = dg > r
    ratio = np.clip(r / np.maximum(dg, 1e-12), 0.0, 1.0)
    half = np.arccos(ratio)  # angle between c->g and c->tangent point
    a_x = np.arctan2(vx[:, 1], vx[:, 0])
    delta = (a_x - np.arctan2(vg[:, 1], vg[:, 0]) + np.pi) % (2.0 * np.pi) - np.pi
    ang = np.abs(delta)  # angle between c->x and c->g
    arc = np.clip(ang - half, 0.0, None)
    if area_m is not None:
        turn = -np.where(delta >= 0.0, 1.0, -1.0)  # the nearer way turns towards g
        far = 2.0 * np.pi - ang - half
        blocked = _arc_leaves_area(c, r, a_x, turn * arc, area_m)
        free_far = ~_arc_leaves_area(c, r, a_x, -turn * far, area_m)
        arc = np.where(blocked & free_far, far, arc)
    around = r * arc + np.sqrt(np.maximum(dg * dg - r * r, 0.0))
    # within the visible cap (ang <= half) the straight segment does not cross
    return np.where(outside & (arc > 0), np.maximum(around, straight), straight)


def _arc_leaves_area(
    c: np.ndarray, r: np.ndarray, a0: np.ndarray, sweep: np.ndarray,
    area_m: tuple[float, float], n: int = 17,
) -> np.ndarray:
    """Whether the arcs ``c + r (cos a, sin a)``, a from ``a0`` by ``sweep``, leave the area."""
    theta = a0[:, None] + sweep[:, None] * np.linspace(0.0, 1.0, n)[None]
    pts = c[:, None, :] + r[:, None, None] * np.stack([np.cos(theta), np.sin(theta)], -1)
    return _outside_area(pts, area_m, AREA_TOL_M).any(1)


def _closed_loop_penalty(
    paths: np.ndarray, lengths: np.ndarray, xy: np.ndarray, w: np.ndarray, radius: np.ndarray,
    per_m: float, exit_m: float, area_m: tuple[float, float] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Return the expected extra cost (m) and metres inside of paths under one jammer's posterior.

    Under the gated model the UAV knows it is inside a disk from the first
    jammed sample. For particle ``i`` the cost of a path that starts outside
    its disk and enters it at arc length ``s_i`` is therefore not the whole
    chord priced per metre (the open-loop exposure) but: the metres flown
    inside before turning out (``exit_m``, priced ``per_m``) plus the detour
    from the entry point with the jammer then known (along its disk to the
    goal's tangent), instead of the rest of the path. A path starting inside
    the disk (the UAV jammed now) pays ``per_m`` for every metre until it
    first leaves, then the same for a re-entry. This is the value of a plan
    when the observations it will bring are acted on; a path skimming an
    uncertain disk is cheap when most of the posterior lies clear of it.

    The expected metres inside (the open-loop exposure of :func:`path_risk`,
    each segment counted by its midpoint) come from the same distances.

    Parameters
    ----------
    paths : ndarray of shape (n, P, 2)
        Candidate paths resampled to ``P`` points.
    lengths : ndarray of shape (n,)
        Their lengths, metres.
    xy, w, radius : ndarray of shape (M, 2), (M,), (M,)
        Posterior particles of one jammer: centres, weights, disk radii.
    per_m, exit_m : float
        Price of a metre inside, and metres flown inside before turning out.
    area_m : (float, float) or None
        The mission area the detour after an entry stays in (None: unbounded).

    Returns
    -------
    penalty, exposure : ndarray of shape (n,)
    """
    n = paths.shape[0]
    # particles of equal radius in one 2 m cell merge, as in path_risk
    C, W, R = merge_particle_cells(xy, w / w.sum(), radius, 2.0)
    out, exposure = np.zeros(n), np.zeros(n)
    mid = 0.5 * (paths[:, 1:] + paths[:, :-1])  # (n, K, 2)
    seg = np.hypot(*np.diff(paths, axis=1).transpose(2, 0, 1))  # (n, K)
    window = _inside_window(mid, seg, C, R)
    if window is None:
        return out, exposure
    hit, ks, k_lo, k_hi, inside, seg_w = window
    mass = inside.to(torch.float32) @ torch.from_numpy(W.astype(np.float32))  # (h, width)
    exposure[hit] = (mass * seg_w).sum(1).numpy()
    pen = _entry_penalty(paths, lengths, mid, seg, (C, R), window, per_m, exit_m, area_m)
    out[hit] = pen @ W
    return out, exposure


def _inside_window(mid: np.ndarray, seg: np.ndarray, C: np.ndarray, R: np.ndarray):
    """Return which segment midpoints lie inside which disk, over each path's window.

    Only midpoints in the particles' bounding box grown by the radius can be
    inside a disk: per path, the window of segments from the first to the
    last such midpoint is tested (float32 on torch: the hot loop of pricing).

    Returns
    -------
    tuple or None
        None when no path comes near the disks, else ``(hit, ks, k_lo, k_hi,
        inside, seg_w)``: the paths near (h,), their window's segment indices
        (h, width), its first and last index (h,), the mask (h, width, M) and
        the window's segment lengths (h, width), zero past its end.
    """
    K = mid.shape[1]
    lo, hi = (C - R[:, None]).min(0), (C + R[:, None]).max(0)
    near = ((mid >= lo) & (mid <= hi)).all(-1)  # (n, K)
    hit = np.flatnonzero(near.any(1))
    if not hit.size:
        return None
    near = near[hit]
    k_lo = near.argmax(1)
    k_hi = K - 1 - near[:, ::-1].argmax(1)
    width = int((k_hi - k_lo).max()) + 1
    ks = k_lo[:, None] + np.arange(width)[None]  # (h, width)
    valid = ks <= k_hi[:, None]
    ks = np.minimum(ks, K - 1)
    centre = C.mean(0)
    pts = torch.from_numpy((mid[hit[:, None], ks] - centre).astype(np.float32))  # (h, width, 2)
    c32 = torch.from_numpy((C - centre).astype(np.float32))
    # contiguous operands and squares taken in place: half the (h, width, M)
    # temporaries of dx * dx + dy * dy, the same float32 operations (same bits)
    dx = pts[..., 0, None].contiguous() - c32[:, 0].contiguous()
    dy = pts[..., 1, None].contiguous() - c32[:, 1].contiguous()
    dx.mul_(dx)
    dy.mul_(dy)
    inside = dx.add_(dy) <= torch.from_numpy((R * R).astype(np.float32))  # (h, width, M)
    inside &= torch.from_numpy(valid)[..., None]
    seg_w = torch.from_numpy(np.where(valid, seg[hit[:, None], ks], 0.0).astype(np.float32))
    return hit, ks, k_lo, k_hi, inside, seg_w


def _entry_penalty(
    paths: np.ndarray, lengths: np.ndarray, mid: np.ndarray, seg: np.ndarray,
    disks: tuple[np.ndarray, np.ndarray], window: tuple, per_m: float, exit_m: float,
    area_m: tuple[float, float] | None = None,
) -> np.ndarray:
    """Return the closed-loop extra cost (m) of the paths near the disks, shape (h, M).

    Metres inside from the start are priced per metre; the first entry after
    that (or the first entry of a path starting outside) costs ``exit_m``
    priced per metre plus the detour round the disk from the entry point.
    """
    C, R = disks
    hit, ks, k_lo, k_hi, inside, seg_w = window
    K = mid.shape[1]
    s_end = np.cumsum(seg, axis=1)
    ks_t = torch.from_numpy(ks)
    # the first segment outside the disk: 0 for a path that starts outside it
    # (its window starts later), else the first in the window that is not inside
    outside = ~inside
    first_w = outside.to(torch.uint8).argmax(1)  # (h, M)
    any_out = outside.any(1)
    fo = torch.where(any_out, ks_t.gather(1, first_w), torch.from_numpy(k_hi + 1)[:, None])
    fo = torch.where(torch.from_numpy(k_lo > 0)[:, None], torch.zeros_like(fo), fo)
    # a re-entry after that first exit: the UAV detects it there
    again = inside & (ks_t[..., None] > fo[:, None, :])
    entry_w = again.to(torch.uint8).argmax(1)
    has = again.any(1).numpy()
    entry = ks_t.gather(1, entry_w).numpy()  # (h, M)
    fo = fo.numpy()
    s_hit = s_end[hit]
    # metres inside from the start (the UAV in the disk now): flown, priced per metre
    before = np.where(fo > 0, np.take_along_axis(s_hit, np.clip(fo - 1, 0, K - 1), 1), 0.0)
    pen = per_m * before
    # a path that starts inside the disk and comes back to it (the retrace to
    # the last clear point followed by a word back through the UAV's own
    # position) re-enters a disk the UAV knows it is in: no closed-loop exit
    # is assumed there, every metre back inside is priced
    started = fo > 0
    if started.any():
        back_m = (again.to(torch.float32) * seg_w[..., None]).sum(1).numpy()
        pen = pen + np.where(started, per_m * back_m, 0.0)
        has = has & ~started
    if has.any():
        h_idx, m_idx = np.nonzero(has)
        k_e = entry[h_idx, m_idx]
        p_idx = hit[h_idx]
        x = mid[p_idx, k_e]
        s_e = s_end[p_idx, k_e] - 0.5 * seg[p_idx, k_e]
        L = _around_disk_m(x, paths[p_idx, -1], C[m_idx], R[m_idx], area_m)
        pen[h_idx, m_idx] += per_m * exit_m + np.maximum(s_e + L - lengths[p_idx], 0.0)
    return pen
