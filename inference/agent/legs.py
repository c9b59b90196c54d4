"""Stage 4 of the agent's loop, move: choose and execute the current leg's path (eqs. 14, 21).

This module owns how a flight chooses and executes the path of its current
leg: the jammer estimates near the leg (:func:`threats`), the candidate
evasive words of Dictionary 2 placed around the posterior's hypotheses (its
modes, theta* and, for a spread posterior, graded skims), the rest of the
word being flown (hysteresis), the tangent-arc rescue paths, the pick of
least expected free energy (risk priced by :mod:`gdbn.inference.agent.pricing`
minus the information of :mod:`gdbn.inference.agent.information`,
docs/design.md "Active sensing") and its execution through the Kalman
attractor a horizon at a time (:func:`refill`).
"""

from __future__ import annotations

import math

import numpy as np
import torch

from gdbn.inference.agent import information
from gdbn.inference.agent.geometry import (
    _arc_path,
    _outside_area,
    _polyline_length,
    _segment_distance,
)
from gdbn.inference.agent.pricing import score
from gdbn.inference.agent.state import AgentState, Belief, LegState, Mission, Settings

__all__ = ["plan_leg", "refill", "threats"]

HORIZON_M = 25.0  # metres of the evasive word executed per attractor call
SPREAD_M = 5.0  # posterior spread (principal standard deviation) that earns graded detours


def plan_leg(
    state: AgentState, mission: Mission, settings: Settings, least_exposed: bool = False
) -> None:
    """Choose the current leg's path: nominal, or the evasive candidate of least cost.

    With ``least_exposed`` (after a stall) the candidate of least expected
    exposure is taken (length only breaks ties) and kept for the leg.
    """
    belief, leg, wd = state.belief, state.leg, state.watchdog
    if wd.fallback and not least_exposed:
        return
    pos, goal = belief.position, state.plan.goal
    near = [] if wd.straight_only else threats(belief, pos, goal, mission.step_m)
    if not near:
        leg.active_path = None
        leg.queue = [goal.copy()]
        return
    candidates, cont_index = _candidates(belief, leg, mission, settings, goal, near)
    # the disk model's information gain; under physical jamming the whole trace
    # informs whichever path is flown (docs/design.md, "Physical jamming")
    epistemic = settings.epistemic_weight > 0 and belief.localiser.model.gated
    if epistemic:
        candidates = candidates + information.probes(pos, goal, near, belief.contacts,
                                                     mission, settings)
    cost, exposure, padded = score(candidates, near, belief, mission, settings)
    leaves = _leaves_area(candidates, mission.known.area_m)
    if cont_index is not None:
        leaves[cont_index] = False  # already being flown: it stays inside
    if least_exposed or (
        belief.jammed_run >= settings.rescue_after_steps
        and float(np.where(leaves, np.inf, exposure).min()) > settings.rescue_exposure_m
    ):
        arcs = _rescue_arcs(pos, goal, near, mission.known.area_m, settings.scales)
        if arcs:
            candidates = candidates + arcs
            arc_cost, arc_exp, _ = score(arcs, near, belief, mission, settings)
            padded = None  # resampled anew with the arcs (their point count differs)
            cost = np.concatenate([cost, arc_cost])
            exposure = np.concatenate([exposure, arc_exp])
            leaves = np.concatenate([leaves, _leaves_area(arcs, mission.known.area_m)])
    if epistemic:
        # expected free energy: risk minus the worth of the information
        cost = cost - settings.epistemic_weight * information.information(
            candidates, near, belief.localiser, mission.step_m, padded)
    state.log.candidates_scored += len(candidates)
    pick = _pick(candidates, cost, exposure, leaves, cont_index, least_exposed,
                 settings.switch_margin_m)
    _start_path(leg, candidates[pick], goal, belief, mission)


def threats(
    belief: Belief, pos: np.ndarray, goal: np.ndarray, step_m: float
) -> list[tuple[int, dict]]:
    """Return the (tracker, estimate) pairs whose disk, grown by twice its spread, nears the leg."""
    out = []
    for est in belief.localiser.estimates():
        c = np.asarray(est["position"], dtype=np.float64)
        if _segment_distance(c, pos, goal) <= threat_reach_m(est, step_m):
            out.append((int(est["tracker"]), est))
    return out


def threat_reach_m(est: dict, step_m: float) -> float:
    """Radius of an estimate's disk grown by twice its spread and two steps: its threat margin."""
    spread = math.sqrt(max(np.trace(np.asarray(est["position_cov"])), 0.0))
    return float(est["radius_m"]) + 2.0 * spread + 2.0 * step_m


def refill(leg: LegState, pos: np.ndarray, goal: np.ndarray, mission: Mission) -> None:
    """Execute the next horizon of the active evasive path through the attractor (eq. 14)."""
    s_all = leg.active_s
    if leg.active_path is None or leg.active_done_m >= s_all[-1] - 1e-9:
        leg.active_path = None
        leg.queue = [goal.copy()]
        return
    lo = leg.active_done_m
    hi = min(lo + HORIZON_M, float(s_all[-1]))
    inner = (s_all > lo) & (s_all < hi)
    ts = np.concatenate([[lo], s_all[inner], [hi]])
    chunk = np.stack(
        [np.interp(ts, s_all, leg.active_path[:, 0]),
         np.interp(ts, s_all, leg.active_path[:, 1])], -1,
    )
    chunk[0] = pos
    executed = mission.motion.execute(
        torch.as_tensor(chunk), torch.as_tensor(pos), step_m=mission.step_m,
        max_steps=int(2 * HORIZON_M / mission.step_m) + 4,
    )
    pts = executed.positions.numpy()
    n = int(executed.n_steps)
    leg.queue = [p for p in pts[1 : n + 1]]
    leg.active_done_m = hi
    if not leg.queue:
        leg.queue = [chunk[-1]]


def _spread_hypotheses(belief: Belief, k: int, quantiles: tuple[float, ...]) -> np.ndarray | None:
    """Return particles of tracker ``k`` at weighted quantiles of its principal axis, (q, 2).

    None when the posterior is compact.
    """
    parts, logw = belief.localiser.posterior(k)
    w = torch.softmax(logw, 0).numpy()
    xy = parts["jammer_xy"].numpy()
    mean = w @ xy
    d = xy - mean
    cov = (w[:, None] * d).T @ d
    val, vec = np.linalg.eigh(cov)
    if math.sqrt(max(float(val[-1]), 0.0)) < SPREAD_M:
        return None
    proj = d @ vec[:, -1]
    order = np.argsort(proj, kind="stable")
    cdf = np.cumsum(w[order])
    idx = np.searchsorted(cdf, np.asarray(quantiles))
    return xy[order[np.minimum(idx, len(order) - 1)]]


def _leaves_area(candidates: list[np.ndarray], area_m: tuple[float, float]) -> np.ndarray:
    """Return which candidates leave the mission area, bool of shape (n,)."""
    return np.array([bool(_outside_area(c, area_m, 1e-6).any()) for c in candidates])


def _continuation(leg: LegState, pos: np.ndarray, goal: np.ndarray) -> np.ndarray | None:
    """Return the unflown rest of the active evasive path from ``pos`` (None without one)."""
    path = leg.active_path
    if path is None or leg.active_goal is None or len(path) < 2:
        return None
    if float(np.hypot(*(leg.active_goal - goal))) > 1e-6:
        return None
    s_all = leg.active_s
    a, b = path[:-1], path[1:]
    ab = b - a
    l2 = np.maximum((ab * ab).sum(1), 1e-12)
    u = np.clip(((pos - a) * ab).sum(1) / l2, 0.0, 1.0)
    foot = a + u[:, None] * ab
    dist = np.hypot(*(foot - pos).T)
    s_foot = s_all[:-1] + u * np.sqrt(l2)
    # only the part already handed to the attractor can be where the UAV is
    dist = np.where(s_foot <= leg.active_done_m + 1e-6, dist, np.inf)
    i = int(np.argmin(dist))
    if not np.isfinite(dist[i]) or dist[i] > 2.0 * HORIZON_M:
        return None
    rest = path[i + 1 :]
    return np.vstack([pos[None], rest]) if len(rest) else None


def _candidates(
    belief: Belief, leg: LegState, mission: Mission, settings: Settings, goal: np.ndarray,
    near: list[tuple[int, dict]],
) -> tuple[list[np.ndarray], int | None]:
    """Return the candidate paths of the leg and the index of the word being flown (or None)."""
    pos = belief.position
    candidates: list[np.ndarray] = [np.stack([pos, goal])]
    # The rest of the word being flown competes too, and keeps its place
    # unless another path is clearly cheaper: re-selecting from scratch at
    # every step lets two near-equal detours (left and right of a disk)
    # alternate and the UAV dither on the spot.
    cont = _continuation(leg, pos, goal)
    cont_index = None
    if cont is not None:
        cont_index = len(candidates)
        candidates.append(cont)
    # Inside a disk the cheapest exit is often straight back out: also try
    # every word from the last clear point, reached by retracing the path.
    starts = [(pos, None)]
    if belief.jammed_now and belief.last_clear is not None:
        starts.append((belief.last_clear, np.stack([pos, belief.last_clear])))
    for k, est in near:
        candidates.extend(_word_candidates(belief, mission, settings, k, est, starts, goal))
    if len(near) > 1:
        J = np.asarray([e["position"] for _, e in near], dtype=np.float64)
        R = np.asarray([e["radius_m"] for _, e in near], dtype=np.float64)
        P = np.asarray([e["power_w"] for _, e in near], dtype=np.float64)
        for s in settings.scales:
            candidates.append(mission.motion.plan_leg(pos, goal, J, R * s, P).numpy())
    return candidates, cont_index


def _word_candidates(
    belief: Belief, mission: Mission, settings: Settings, k: int, est: dict,
    starts: list[tuple[np.ndarray, np.ndarray | None]], goal: np.ndarray,
) -> list[np.ndarray]:
    """Return the words of threat ``k``'s token from every start, placed per hypothesis."""
    out: list[np.ndarray] = []
    motion = mission.motion
    token = motion.nearest_token(float(est["radius_m"]), float(est["power_w"]))
    hyps = [m["position"] for m in belief.localiser.posterior_modes(k)]
    hyps.append(est["position"])
    for origin, lead in starts:
        cand = motion.candidate_paths(
            token, origin, goal, np.asarray(hyps, dtype=np.float64), from_xy=origin,
            scales=settings.scales, radius_m=float(est["radius_m"]),
        )
        for path in cand.paths.numpy():
            out.append(path if lead is None else np.vstack([lead, path[1:]]))
        skim = (_spread_hypotheses(belief, k, settings.skim_quantiles)
                if settings.skim_quantiles else None)
        if skim is not None:
            # the tightest scale around points spread along the
            # posterior: detours of graded depth into an uncertain
            # disk, for the closed-loop price to choose among
            cand = motion.candidate_paths(
                token, origin, goal, skim, from_xy=origin,
                n_max=2 * len(skim) * 2, scales=settings.scales[:1],
                radius_m=float(est["radius_m"]),
            )
            for path in cand.paths.numpy():
                out.append(path if lead is None else np.vstack([lead, path[1:]]))
    return out


def _rescue_arcs(
    pos: np.ndarray, goal: np.ndarray, near: list[tuple[int, dict]],
    area_m: tuple[float, float], scales: tuple[float, ...],
) -> list[np.ndarray]:
    """Return the tangent-arc paths round every threat's disk, at every scale and side.

    The words have not taken the UAV out of a disk and none would soon (a
    word placed in the leg frame from a point at a disk's edge runs along
    the edge; the gap between a disk and the area's edge may be closed):
    these are the words' limit shape, each disk hugged at a scaled radius
    (tangent, arc, tangent) on both sides, leaving radially first.
    """
    arcs = []
    area = np.asarray(area_m, dtype=np.float64)
    for _, est in near:
        for scale in scales:
            for side in (1.0, -1.0):
                arc = _arc_path(pos, goal, np.asarray(est["position"], dtype=np.float64),
                                float(est["radius_m"]) * scale, side)
                if arc is not None:
                    # held inside the area (where the env holds the UAV)
                    arcs.append(np.clip(arc, 0.0, area))
    return arcs


def _pick(
    candidates: list[np.ndarray], cost: np.ndarray, exposure: np.ndarray, leaves: np.ndarray,
    cont_index: int | None, least_exposed: bool, switch_margin_m: float,
) -> int:
    """Return the index of the candidate to fly (least cost, with hysteresis)."""
    # a path that leaves the area cannot be flown (the UAV is held at the
    # edge): take it only if nothing else is left
    cost = np.where(leaves, cost + 1e9, cost)
    pick = int(np.argmin(cost))
    if least_exposed:
        lengths = np.array([_polyline_length(c) for c in candidates])
        pick = int(np.argmin(np.where(leaves, np.inf, exposure + 1e-3 * lengths)))
    elif cont_index is not None:
        c_cont = float(cost[cont_index])
        if float(cost[pick]) > c_cont - switch_margin_m - 0.02 * c_cont:
            pick = cont_index
    return pick


def _start_path(
    leg: LegState, best: np.ndarray, goal: np.ndarray, belief: Belief, mission: Mission
) -> None:
    """Make ``best`` the active path and hand its first horizon to the attractor."""
    # the chosen word is executed through the attractor a horizon at a
    # time (closed loop from wherever the UAV is), not all at once
    seg = np.hypot(*np.diff(best, axis=0).T)
    leg.active_path = best
    leg.active_s = np.concatenate([[0.0], np.cumsum(seg)])
    leg.active_done_m = 0.0
    leg.active_goal = goal.copy()
    leg.queue = []
    refill(leg, belief.position, goal, mission)
    leg.last_evasion_step = belief.step
