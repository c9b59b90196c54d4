"""Reference policies flown through the environment: the expert and the unaware tour.

This module owns the two yardsticks every evaluation compares against: the
full-knowledge expert (the H1 demonstration of :mod:`gdbn.datasets.expert`,
which sees the true jammers) and the jammer-unaware H0 tour (straight legs of
the nominal 2-opt tour). Both are flown step by step in
:class:`~gdbn.datasets.env.UavJammingEnv` and reported as a
:class:`~gdbn.inference.records.RunRecord`, so their metrics are computed
exactly like the agent's. On a mission whose targets appear or vanish both
re-plan at every target event (:mod:`gdbn.datasets.expert.replan`), fly
their demonstration one environment step per point (hovers included), and
their record (schema 2) carries the knowledge log: what they knew when. A
mission without target events gives the schema-1 record it always gave.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from gdbn.datasets.env import UavJammingEnv
from gdbn.datasets.expert import ExpertPlanner
from gdbn.datasets.expert.knowledge import has_target_events
from gdbn.datasets.scenario import Scenario
from gdbn.inference.records import RunRecord, record_from_env

__all__ = ["fly_expert", "fly_path", "fly_timed_path", "fly_unaware"]


def fly_path(env: Any, path_xy: np.ndarray) -> None:
    """Fly a polyline point by point until the episode ends.

    Parameters
    ----------
    env : UavJammingEnv
        Freshly reset.
    path_xy : ndarray of shape (T, 2)
        Points at most ``step_m`` apart (a resampled expert path); the first is
        the current position.
    """
    base = env.unwrapped
    # The env clips the UAV to the area. The expert keeps its paths inside it,
    # but a vertex may graze an edge by rounding (up to 1e-6 m); chasing such a
    # point would push against the edge until the episode is truncated.
    upper = np.asarray(base.scenario.area_m, dtype=float)
    for point in np.clip(np.asarray(path_xy, dtype=float)[1:], 0.0, upper):
        while np.hypot(*(base.position - point)) > 1e-9:
            _, _, terminated, truncated, _ = env.step(base.action_towards(point))
            if terminated or truncated:
                return


def fly_timed_path(env: Any, path_xy: np.ndarray) -> None:
    """Fly a timed path: point t is the position at step t, one step per point.

    Unlike :func:`fly_path`, a repeated point is a hover (a zero action, one
    time step), so a demonstration that waits for a target to appear keeps
    its timing in the environment.

    Parameters
    ----------
    env : UavJammingEnv
        Freshly reset.
    path_xy : ndarray of shape (T, 2)
        Consecutive points at most ``step_m`` apart; the first is the current
        position.
    """
    base = env.unwrapped
    upper = np.asarray(base.scenario.area_m, dtype=float)  # see fly_path
    for point in np.clip(np.asarray(path_xy, dtype=float)[1:], 0.0, upper):
        _, _, terminated, truncated, _ = env.step(base.action_towards(point))
        if terminated or truncated:
            return


def _fly_demo(scenario: Scenario, hypothesis: int, policy: str, replan: bool) -> RunRecord:
    if not isinstance(scenario, Scenario):
        raise TypeError(f"scenario: expected a Scenario, got {type(scenario).__name__}")
    t0 = time.perf_counter()
    demo = ExpertPlanner(scenario, replan=replan).demonstrate(hypothesis)
    env = UavJammingEnv(scenario)
    env.reset(seed=int(scenario.seed))
    dynamic = has_target_events(scenario)
    (fly_timed_path if dynamic else fly_path)(env, demo.path_xy)
    return record_from_env(
        env,
        policy=policy,
        sinr_db=[float(v) for v in env.sinr_history],
        wall_time_s=time.perf_counter() - t0,
        extra={"order": [int(i) for i in demo.order]},
        knowledge=[entry.to_dict() for entry in demo.knowledge] if dynamic else None,
    )


def fly_expert(scenario: Scenario, *, replan: bool = True) -> RunRecord:
    """Fly the full-knowledge expert (the H1 demonstration) through the environment.

    Parameters
    ----------
    scenario : Scenario
    replan : bool
        Re-plan at target events (the default); ``False`` flies the step-0
        plan only (the expert before dynamic missions, a yardstick).

    Returns
    -------
    RunRecord
        Schema 2 with the knowledge log on a mission with target events.
    """
    return _fly_demo(scenario, 1, "expert", replan)


def fly_unaware(scenario: Scenario, *, replan: bool = True) -> RunRecord:
    """Fly the jammer-unaware H0 tour (straight legs) through the environment.

    Parameters and result as :func:`fly_expert`.
    """
    return _fly_demo(scenario, 0, "unaware", replan)
