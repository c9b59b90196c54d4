"""The online loop of the active-inference agent (Section III-C), one step at a time.

This module owns :func:`step`, the loop as the paper draws it:
``step(state, observation) -> (state, action, info)`` runs

1. **detect** - Dictionary 3's detector on the SINR (eq. 18,
   :func:`~gdbn.inference.agent.belief.detect`);
2. **localise** - the jammer particle systems (eqs. 19-20,
   :func:`~gdbn.inference.agent.belief.localise`);
3. **plan** - on its triggers (:func:`plan_on_triggers`): the region order of
   eq. 17 when a target is reached, appears or vanishes and on a new jammer,
   the leg's path while jammed and when the posterior has moved;
4. **move** - the next action towards the leg's attractor points
   (:func:`move`, the leg planner of :mod:`gdbn.inference.agent.legs`).

The flight's state is the typed records of :mod:`gdbn.inference.agent.state`;
:func:`fly_env` drives an environment with it, :func:`watchdog` gives up a
word that makes no progress. docs/design.md, "Architecture", places the loop
in the inference layer.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from gdbn.inference.agent.belief import detect, localise
from gdbn.inference.agent.legs import plan_leg, refill
from gdbn.inference.agent.planning import defer_blocked_goal, note_visits, select_plan, set_goal
from gdbn.inference.agent.state import (
    AgentState,
    Belief,
    Mission,
    Observation,
    Settings,
    StepInfo,
)

__all__ = ["STALL_STEPS", "fly_env", "move", "new_state", "plan_on_triggers", "step", "watchdog"]

STALL_STEPS = 400  # steps without getting closer to the goal before giving up a word


def new_state(mission: Mission, settings: Settings, observation: Observation) -> AgentState:
    """Return the state of a flight before its first observation is read."""
    state = AgentState(belief=Belief.prior(mission, settings, observation.position))
    state.belief.step = observation.step
    return state


def step(
    state: AgentState, observation: Observation, mission: Mission, settings: Settings
) -> tuple[AgentState, np.ndarray | None, StepInfo]:
    """Read one observation and return the action to take next.

    Parameters
    ----------
    state : AgentState
        The flight's records (updated in place and returned: the belief's
        particle systems are too large to copy every step).
    observation : Observation
        What the UAV observed after its last action (the first: at the start).
    mission, settings : Mission, Settings
        Read only.

    Returns
    -------
    state : AgentState
    action : ndarray of shape (2,) or None
        The heading to fly (the environment's action), None once the
        observation ends the mission.
    info : StepInfo
    """
    finite = detect(state.belief, state.log, observation, mission)
    new_jammer = finite and localise(state.belief, observation, state.leg.heading)
    jammed = finite and state.belief.jammed_now
    if observation.done:
        return state, None, StepInfo(jammed=jammed, new_jammer=new_jammer, trigger=None,
                                     target=None)
    if not state.started:
        state.started = True
        state.plan.live = list(observation.live)
        select_plan(state, mission, settings)
        set_goal(state, mission, settings)
        trigger = "plan"
    else:
        reached = note_visits(state.plan, observation.visited)
        trigger = watchdog(state, mission, settings)
        trigger = plan_on_triggers(state, observation, reached, new_jammer, mission,
                                   settings) or trigger
    action, target = move(state, mission)
    return state, action, StepInfo(jammed=jammed, new_jammer=new_jammer, trigger=trigger,
                                   target=target)


def plan_on_triggers(
    state: AgentState, observation: Observation, reached: bool, new_jammer: bool,
    mission: Mission, settings: Settings,
) -> str | None:
    """Re-plan on the loop's triggers; return which fired (``"plan"``, ``"leg"`` or None).

    The region order (eq. 17) when a target is reached, appears or vanishes
    and on a new jammer (it may change leg costs); the leg's path at every
    jammed step (inside a disk every step counts: the new sample is folded
    into the posterior at once) and, at most every ``replan_every`` steps,
    when the posterior has changed since the leg was planned.
    """
    belief, plans = state.belief, state.plan
    if reached or set(observation.live) != set(plans.live):
        plans.live = list(observation.live)
        select_plan(state, mission, settings)
        set_goal(state, mission, settings)
        return "plan"
    if belief.jammed_now and not state.watchdog.straight_only:
        if belief.localiser.flush():
            belief.version += 1
        if defer_blocked_goal(state, mission):  # a moving jammer sits on the goal
            set_goal(state, mission, settings, defer=False)
            return "plan"
        plan_leg(state, mission, settings)
        plans.planned_version = belief.version
        return "leg"
    if new_jammer:
        select_plan(state, mission, settings)
        set_goal(state, mission, settings)
        return "plan"
    if (belief.version != plans.planned_version
            and belief.step - state.leg.last_evasion_step >= settings.replan_every):
        plan_leg(state, mission, settings)
        plans.planned_version = belief.version
        return "leg"
    return None


def watchdog(state: AgentState, mission: Mission, settings: Settings) -> str | None:
    """Give up a word whose goal has come no closer for ``STALL_STEPS`` steps.

    A word that cannot be completed (e.g. around a disk at the area's edge)
    first falls back to the least exposed path that stays in the area, then
    to flying the rest of the leg straight. Returns ``"stall"`` when either
    fires, else None.
    """
    wd, belief, goal = state.watchdog, state.belief, state.plan.goal
    d = float(np.hypot(*(belief.position - goal)))
    if d < wd.best_goal_dist - 0.5:
        wd.best_goal_dist, wd.best_goal_step = d, belief.step
        return None
    if belief.step - wd.best_goal_step <= STALL_STEPS:
        return None
    if not wd.fallback_tried:
        wd.fallback_tried = True
        state.log.stalls += 1
        wd.best_goal_step = belief.step
        wd.fallback = True
        plan_leg(state, mission, settings, least_exposed=True)
        return "stall"
    if not wd.straight_only:
        wd.straight_only = True
        wd.fallback = False
        state.log.stalls += 1
        state.leg.active_path = None
        state.leg.queue = [goal.copy()]
        return "stall"
    return None


def move(state: AgentState, mission: Mission) -> tuple[np.ndarray, np.ndarray]:
    """Return the next action and the attractor point it flies at, shape (2,) each.

    Attractor points already reached are dropped; an empty queue is refilled
    with the next horizon of the active path, or the goal itself.
    """
    leg, pos, goal = state.leg, state.belief.position, state.plan.goal
    while leg.queue and np.hypot(*(leg.queue[0] - pos)) < 1e-9:
        leg.queue.pop(0)
    if not leg.queue:
        if leg.active_path is not None:
            refill(leg, pos, goal, mission)
        else:
            leg.queue = [goal.copy()]
    target = leg.queue[0]
    action = action_towards(pos, target, mission.step_m)
    leg.heading = action / max(np.hypot(*action), 1e-12)
    return action, target


def action_towards(pos: np.ndarray, point: np.ndarray, step_m: float) -> np.ndarray:
    """Return the heading that flies from ``pos`` straight at ``point``, shape (2,).

    The environment's own rule (:meth:`~gdbn.datasets.env.UavJammingEnv.action_towards`),
    computed from the observation so that a step needs no environment: a
    unit heading beyond ``step_m``, the exact remaining move within it.
    """
    px, py = (float(v) for v in np.asarray(point, dtype=np.float64).reshape(2))
    dx, dy = px - float(pos[0]), py - float(pos[1])
    dist = math.hypot(dx, dy)
    scale = 1.0 / max(dist, step_m) if dist > 0.0 else 0.0
    return np.array([dx * scale, dy * scale])


def fly_env(env: Any, obs: dict, mission: Mission, settings: Settings) -> AgentState:
    """Fly ``env`` from its reset observation ``obs`` to the mission's end; return the state.

    The driver of :func:`step`: each action goes to ``env.step`` and what it
    returns is the next :class:`~gdbn.inference.agent.state.Observation`.
    """
    observation = Observation.from_env(obs)
    state = new_state(mission, settings, observation)
    while True:
        state, action, _ = step(state, observation, mission, settings)
        if action is None:
            return state
        obs, _, terminated, truncated, info = env.step(action)
        observation = Observation.from_env(obs, info, terminated or truncated)
