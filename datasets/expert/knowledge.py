"""What the expert knew when: target events, its knowledge log and target outcomes.

This module owns the bookkeeping of dynamic missions that the expert's
demonstrations and every run record share: whether a scenario has target
events at all (:func:`has_target_events`), the steps at which targets appear
or vanish (:func:`target_events`), one entry of the expert's knowledge log
(:class:`KnowledgeEntry`: at which step, after which events, from where,
which targets were live and which plan it chose), and the outcome of every
target a flight did not visit (:func:`target_outcomes`: vanished, and among
those the ones that appeared too late to reach). numpy only. See
``docs/design.md``, "Worlds".
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from gdbn.datasets.scenario import Scenario

__all__ = [
    "KnowledgeEntry",
    "has_target_events",
    "start_knowledge",
    "target_events",
    "target_outcomes",
    "visited_targets",
]

#: Event kinds of the knowledge log: the plan made at step 0, a target that
#: appears, a not-yet-visited target that vanishes.
EVENT_KINDS = ("start", "appear", "vanish")


@dataclass(frozen=True)
class KnowledgeEntry:
    """One entry of the expert's knowledge log: a (re-)plan and what it was made from.

    Attributes
    ----------
    step : int
        Time step of the (re-)plan (0 for the plan made at the start).
    events : tuple of (str, int or None)
        What happened at ``step``: ``("start", None)``, ``("appear", i)`` or
        ``("vanish", i)`` with ``i`` a 0-based index into ``scenario.targets``.
    position : tuple of float
        The UAV's position ``(x, y)`` in metres when it re-planned.
    live : tuple of int
        Targets live and not yet visited at ``step`` (0-based, ascending).
    plan : tuple of int
        The order in which it then planned to visit them (0-based; the return
        home is implied).
    """

    step: int
    events: tuple[tuple[str, int | None], ...]
    position: tuple[float, float]
    live: tuple[int, ...]
    plan: tuple[int, ...]

    def to_dict(self) -> dict[str, Any]:
        """Return the entry as the run record's ``knowledge`` item (JSON-compatible)."""
        return {
            "step": int(self.step),
            "events": [
                {"kind": k, "target": None if i is None else int(i)} for k, i in self.events
            ],
            "position": [float(self.position[0]), float(self.position[1])],
            "live": [int(i) for i in self.live],
            "plan": [int(i) for i in self.plan],
        }


def start_knowledge(nodes_xy: np.ndarray, live: np.ndarray, order: np.ndarray) -> KnowledgeEntry:
    """Return what the expert knew at step 0: the live targets and the tour it flies.

    Parameters
    ----------
    nodes_xy : ndarray of shape (N + 1, 2)
        The start, then every target.
    live : ndarray of shape (N + 1,), bool
        Nodes live at step 0 (the start included).
    order : ndarray of shape (M + 1,)
        The flown tour's node ids, 0 first.
    """
    return KnowledgeEntry(
        step=0,
        events=(("start", None),),
        position=(float(nodes_xy[0, 0]), float(nodes_xy[0, 1])),
        live=tuple(int(i) - 1 for i in np.flatnonzero(live) if i > 0),
        plan=tuple(int(n) - 1 for n in order[1:]),
    )


def _check_scenario(scenario: Any) -> Scenario:
    if not isinstance(scenario, Scenario):
        raise TypeError(f"scenario: expected a Scenario, got {type(scenario).__name__}")
    return scenario


def has_target_events(scenario: Scenario) -> bool:
    """Whether any target appears after step 0 or vanishes (a dynamic mission)."""
    _check_scenario(scenario)
    return any(t.appear_step > 0 or t.vanish_step is not None for t in scenario.targets)


def target_events(scenario: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """Appear and vanish steps of every target.

    Returns
    -------
    appear : ndarray of shape (N,), int64
    vanish : ndarray of shape (N,), int64
        ``iinfo(int64).max`` for a target that never vanishes (the
        environment's convention).
    """
    targets = _check_scenario(scenario).targets
    never = np.iinfo(np.int64).max
    appear = np.array([t.appear_step for t in targets], dtype=np.int64)
    vanish = np.array(
        [never if t.vanish_step is None else t.vanish_step for t in targets], dtype=np.int64
    )
    return appear, vanish


def _check_trajectory(trajectory_xy: Any) -> np.ndarray:
    traj = np.asarray(trajectory_xy, dtype=np.float64)
    if traj.ndim != 2 or traj.shape[1] != 2 or traj.shape[0] < 1:
        raise ValueError(
            f"trajectory_xy: expected an array of shape (T, 2) with T >= 1, got {traj.shape}"
        )
    return traj


def visited_targets(scenario: Scenario, trajectory_xy: Any) -> list[int]:
    """Targets a trajectory visits under the environment's rule, in visit order.

    Target i is visited at the first step t at which it is live (``appear_step
    <= t < vanish_step``) and the UAV is within one ``step_m`` (the
    environment's default visit radius) of it; ties at one step go to the
    nearer target first, as in the environment.

    Parameters
    ----------
    scenario : Scenario
    trajectory_xy : array_like of shape (T, 2)
        Positions at steps 0..T-1.

    Returns
    -------
    list of int
    """
    _check_scenario(scenario)
    traj = _check_trajectory(trajectory_xy)
    xy = np.array([t.position for t in scenario.targets], dtype=np.float64)
    appear, vanish = target_events(scenario)
    steps = np.arange(len(traj))[:, None]
    d = np.hypot(traj[:, None, 0] - xy[:, 0], traj[:, None, 1] - xy[:, 1])
    # 1e-9: the environment's rounding tolerance on the visit radius
    hit = (d <= float(scenario.uav.step_m) + 1e-9) & (appear <= steps) & (steps < vanish)
    first = np.where(hit.any(0), hit.argmax(0), len(traj))
    near = d[np.minimum(first, len(traj) - 1), np.arange(len(xy))]
    order = np.lexsort((near, first))
    return [int(i) for i in order if first[i] < len(traj)]


def target_outcomes(
    scenario: Scenario, trajectory_xy: Any, visited: Any
) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """Targets that vanished unvisited, and those of them that appeared too late to reach.

    Point ``t`` of the trajectory is the UAV's position at step ``t`` (the
    environment's time convention). A target vanished if its ``vanish_step``
    is at most the last step and it was not visited; it appeared too late to
    reach if, from where the UAV was at its ``appear_step``, a straight
    flight at full speed could not come within one step (the environment's
    visit radius) before it vanished: distance > ``(vanish_step -
    appear_step) * step_m``. Neither is a miss of the policy flown.

    Parameters
    ----------
    scenario : Scenario
    trajectory_xy : array_like of shape (T, 2)
        Positions at steps 0..T-1, T >= 1.
    visited : sequence of int
        0-based indices of the targets visited.

    Returns
    -------
    vanished : tuple of int
        Ascending.
    unreachable : tuple of int
        Ascending, a subset of ``vanished``.
    """
    _check_scenario(scenario)
    traj = _check_trajectory(trajectory_xy)
    n = len(scenario.targets)
    seen = {int(i) for i in visited}
    if any(not 0 <= i < n for i in seen):
        raise ValueError(f"visited: expected target indices in [0, {n}), got {sorted(seen)}")
    appear, vanish = target_events(scenario)
    last = traj.shape[0] - 1
    step_m = float(scenario.uav.step_m)
    vanished, unreachable = [], []
    for i in range(n):
        if i in seen or vanish[i] > last:
            continue
        vanished.append(i)
        dist = float(np.hypot(*(traj[appear[i]] - scenario.targets[i].position)))
        # 1e-9: the environment's rounding tolerance on the visit radius
        if dist > (vanish[i] - appear[i]) * step_m + 1e-9:
            unreachable.append(i)
    return tuple(vanished), tuple(unreachable)
