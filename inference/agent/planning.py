"""Stage 1 of the agent's loop: plan the order of the live targets (eq. 17).

This module owns the region order of a flight: Dictionary 1 picks
``w* = argmin A(w)`` over a bounded candidate set that keeps the flown
prefix (:func:`select_plan`), with the expected detour round every jammer
estimate as an extra edge cost (:func:`edge_extra_cost`); the goal of the
next leg (:func:`set_goal`, which starts its watchdog afresh and plans its
path); and the bookkeeping of visited targets (:func:`note_visits`).
"""

from __future__ import annotations

import math

import numpy as np

from gdbn.inference.agent.geometry import _segment_distance
from gdbn.inference.agent.legs import plan_leg
from gdbn.inference.agent.state import AgentState, Mission, PlanState, Settings, Watchdog

__all__ = ["edge_extra_cost", "note_visits", "select_plan", "set_goal"]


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


def set_goal(state: AgentState, mission: Mission, settings: Settings) -> None:
    """Make the plan's first target (home when none is left) the goal and plan its leg."""
    state.watchdog = Watchdog(best_goal_step=state.belief.step)
    plans = state.plan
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

