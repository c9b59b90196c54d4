"""Stage 1 of the agent's loop: plan the order of the live targets (eq. 17).

This module owns the region order of a flight: Dictionary 1 picks
``w* = argmin A(w)`` over a bounded candidate set that keeps the flown
prefix (:func:`select_plan`), with the expected detour round every jammer
estimate as an extra edge cost (:func:`edge_extra_cost`); the goal of the
next leg (:func:`set_goal`, which starts its watchdog afresh and plans its
path; a target a moving jammer will cover when the UAV gets there waits
behind one that is clear, :func:`blocked_targets`); and the bookkeeping of
visited targets (:func:`note_visits`).
"""

from __future__ import annotations

import math

import numpy as np

from gdbn.inference.agent.geometry import _polyline_length, _segment_distance
from gdbn.inference.agent.legs import plan_leg, threat_reach_m
from gdbn.inference.agent.pricing import watts_per_metre_inside
from gdbn.inference.agent.state import AgentState, Mission, PlanState, Settings, Watchdog

__all__ = ["blocked_targets", "defer_blocked", "defer_blocked_goal", "edge_extra_cost",
           "note_visits", "select_plan", "set_goal"]


def select_plan(state: AgentState, mission: Mission, settings: Settings) -> None:
    """Order the live targets not yet visited by eq. (17), keeping the flown prefix."""
    plans, log = state.plan, state.log
    remaining = [i for i in plans.live if i not in plans.visited]
    if len(remaining) <= 1:
        plans.plan = remaining
        return
    nodes = [*plans.visited, *remaining]  # target indices, node k + 1
    points = np.vstack([mission.home, mission.targets[nodes]])
    prefix = list(range(len(plans.visited) + 1))
    current = None
    if plans.plan and set(plans.plan) == set(remaining):
        pos = {t: k + 1 for k, t in enumerate(nodes)}
        current = prefix + [pos[t] for t in plans.plan]
    sel = mission.plan_dict.select_plan(
        points,
        n_samples=settings.n_plan_samples,
        current=current,
        prefix=prefix,
        edge_extra_cost=edge_extra_cost(state.belief.localiser.estimates(), points),
        max_rounds=settings.plan_rounds,
        seed=settings.seed + log.n_plans,
    )
    log.n_plans += 1
    log.candidates_scored += int(sel.n_scored)
    order = [int(k) for k in sel.order.tolist()]
    plans.plan = [nodes[k - 1] for k in order[len(prefix) :]]
    plans.planned_version = state.belief.version


def edge_extra_cost(estimates: list[dict], points: np.ndarray) -> np.ndarray | None:
    """Return the expected detour (m) of every edge around the estimated jammers.

    Parameters
    ----------
    estimates : list of dict
        The localiser's estimates (``position``, ``radius_m``).
    points : ndarray of shape (n, 2)
        The plan's nodes.

    Returns
    -------
    ndarray of shape (n, n) or None
        Symmetric extra cost per edge; None without estimates.
    """
    if not estimates:
        return None
    n = len(points)
    extra = np.zeros((n, n))
    for e in estimates:
        c = np.asarray(e["position"], dtype=np.float64)
        r = float(e["radius_m"])
        for a in range(n):
            for b in range(a + 1, n):
                d = _segment_distance(c, points[a], points[b])
                if d < r:
                    # going around a disk the segment cuts at offset d costs
                    # about the arc minus the chord
                    half = math.sqrt(max(r * r - d * d, 0.0))
                    theta = math.acos(min(max(d / r, -1.0), 1.0))
                    detour = 2.0 * (r * 1.05) * theta - 2.0 * half
                    extra[a, b] = extra[b, a] = extra[a, b] + max(detour, 0.0) + 1.0
    return extra


def blocked_targets(
    estimates: list[dict], position: np.ndarray, targets: np.ndarray, mission: Mission,
) -> np.ndarray:
    """Price (m) of visiting each target now, inside the disks moving jammers will have there.

    For every estimate with a velocity (``velocity_mps``; a fixed jammer
    never covers a target: missions keep them clear) the centre is carried
    forward by theta*'s velocity to the UAV's arrival, ``|target - position|``
    at the UAV's speed. A target within the disk grown by twice the
    estimate's spread and two steps (the margin of the leg's threats) at
    ``d`` from the centre costs the ``2 (reach - d)`` metres in and out, each
    priced by objective (5): the interference of
    :func:`~gdbn.inference.agent.pricing.watts_per_metre_inside` times
    ``metres_per_watt``. (The legs' pricing adds constraint (5d)'s cost per
    metre inside; a visit inside a disk cannot avoid it, and with it any
    detour up to kilometres would pay, so the tour weighs objective (5) alone;
    docs/design.md, "Moving and switching jammers".)

    Parameters
    ----------
    estimates : list of dict
        The localiser's estimates (``position``, ``radius_m``, ``power_w``,
        ``position_cov``, and ``velocity_mps`` for a moving jammer).
    position : ndarray of shape (2,)
        The UAV's position.
    targets : ndarray of shape (M, 2)
    mission : Mission
        The UAV's speed and step, and the price of a watt.

    Returns
    -------
    ndarray of shape (M,)
        Metres-equivalent; 0 for a target no moving jammer covers.
    """
    targets = np.asarray(targets, dtype=np.float64).reshape(-1, 2)
    price = np.zeros(len(targets))
    arrive_s = np.hypot(*(targets - position).T) / float(mission.known.uav.speed_mps)
    for e in estimates:
        if e.get("velocity_mps") is None:
            continue
        centre = np.asarray(e["position"]) + np.outer(arrive_s, e["velocity_mps"])
        reach = threat_reach_m(e, mission.step_m)
        inside_m = 2.0 * np.clip(reach - np.hypot(*(targets - centre).T), 0.0, None)
        price += inside_m * watts_per_metre_inside(e, mission) * mission.metres_per_watt
    return price


def defer_blocked(
    plan: list[int], price: dict[int, float], xy: np.ndarray, start: np.ndarray,
    home: np.ndarray,
) -> list[int]:
    """Start ``plan`` with a clear target when waiting costs less than flying in now.

    When the first target has a price (a moving jammer will cover it), every
    clear target is tried as the next goal, the targets that preceded it each
    re-inserted where it lengthens the rest of the tour least (cheapest
    insertion, straight legs from ``start`` back to ``home``). The shortest
    such tour is kept if it is longer than the plan's by less than the first
    target's price; otherwise the plan comes back unchanged.

    Parameters
    ----------
    plan : list of int
        Target indices in visiting order.
    price : dict
        Target index -> price (m) of visiting it now (0: clear).
    xy : ndarray of shape (N, 2)
        Every target's position (indexed by the plan's entries).
    start, home : ndarray of shape (2,)
        Where the UAV is and where the tour ends.
    """
    def length(order):
        return _polyline_length(np.vstack([start, xy[order], home]))

    if len(plan) < 2 or price.get(plan[0], 0.0) <= 0.0:
        return list(plan)
    best, best_len = list(plan), length(plan) + price[plan[0]]
    for c, head in enumerate(plan):
        if price.get(head, 0.0) > 0.0:
            continue
        order = [head, *plan[c + 1:]]
        for t in plan[:c]:
            stops = [xy[u] for u in order] + [home]
            extra = [math.dist(stops[k], xy[t]) + math.dist(xy[t], stops[k + 1])
                     - math.dist(stops[k], stops[k + 1]) for k in range(len(order))]
            order.insert(int(np.argmin(extra)) + 1, t)
        order_len = length(order)
        if order_len < best_len:
            best, best_len = order, order_len
    return best


def defer_blocked_goal(state: AgentState, mission: Mission) -> bool:
    """Let a target a moving jammer will cover wait behind a clear one; True if the plan changed.

    Only in a world whose jammers move (``mission.jammer_prior``); elsewhere
    nothing is read (:func:`blocked_targets`, :func:`defer_blocked`).
    """
    plans, belief = state.plan, state.belief
    prior = mission.jammer_prior
    if len(plans.plan) < 2 or prior is None or not prior.moving:
        return False
    price = blocked_targets(belief.localiser.estimates(), belief.position,
                            mission.targets[plans.plan], mission)
    order = defer_blocked(plans.plan, dict(zip(plans.plan, price.tolist(), strict=True)),
                          mission.targets, belief.position, mission.home)
    changed = order != plans.plan
    plans.plan = order
    return changed


def set_goal(state: AgentState, mission: Mission, settings: Settings, defer: bool = True) -> None:
    """Make the plan's first target (home when none is left) the goal and plan its leg.

    A first target that a moving jammer will cover on arrival waits behind a
    clear one when that costs less (:func:`defer_blocked_goal`; ``defer``
    False: the caller has just done so).
    """
    state.watchdog = Watchdog(best_goal_step=state.belief.step)
    plans = state.plan
    if defer:
        defer_blocked_goal(state, mission)
    if plans.plan:
        plans.goal_target = plans.plan[0]
        plans.goal = mission.targets[plans.goal_target]
    else:
        plans.goal_target = None
        plans.goal = mission.home
    plan_leg(state, mission, settings)


def note_visits(plans: PlanState, visited: tuple[int, ...]) -> bool:
    """Record the targets the environment reports visited since the last step; True on any."""
    if len(visited) > len(plans.visited):
        for t in visited[len(plans.visited) :]:
            plans.visited.append(int(t))
            plans.flown_order.append(int(t))
            if t in plans.plan:
                plans.plan.remove(t)
        return True
    return False

