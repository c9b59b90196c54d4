"""The Q-learning baseline's model of a mission: what it knows and its shaping potential.

This module owns what :class:`~gdbn.inference.qlearning.QLearningAgent`
knows of a mission and derives from it: :class:`_Mission` (read through the
env's public attributes, never the jammers), the compass-heading metric, and
the :class:`_MissionModel` part of the agent (grid of states, headings, the
nearest-neighbour tour, the step cap and the potential-based shaping
Phi(s, a) of the module notes of :mod:`gdbn.inference.qlearning`).
"""

from __future__ import annotations

import bisect
import math

import gymnasium as gym
import numpy as np

from gdbn.datasets.env import UavJammingEnv
from gdbn.datasets.scenario import Scenario

__all__: list[str] = []

# Weight of the Euclidean distance added to the compass-heading metric: that
# metric has many equally short paths (e.g. E then NE, or NE then E), and this
# tie-break picks the one that zigzags along the straight line, so the UAV
# flies the same corridor a straight-line planner would.
_TIE_BREAK = 1e-3


def _heading_metric(dx: np.ndarray, dy: np.ndarray, n_headings: int) -> np.ndarray:
    """Shortest path length from the origin to ``(dx, dy)`` using only compass headings.

    The shortest such path combines the two headings that bracket the
    direction; with bracket width ``delta = 2 pi / n`` and angle ``phi`` past
    the lower heading its length is ``r (sin(delta - phi) + sin(phi)) / sin(delta)``
    (the octile distance for ``n = 8``, Manhattan for ``n = 4``).

    Parameters
    ----------
    dx, dy : ndarray of shape (...)
        Displacement in metres.
    n_headings : int

    Returns
    -------
    ndarray of shape (...)
    """
    delta = 2.0 * math.pi / n_headings
    r = np.hypot(dx, dy)
    phi = np.mod(np.arctan2(dy, dx), delta)
    return r * (np.sin(delta - phi) + np.sin(phi)) / math.sin(delta)


class _Mission:
    """What the agent legitimately knows of a mission, read through the env's public attributes.

    Only ``targets_xy``, ``start_xy``, ``step_m``, ``area_m``, ``max_steps``
    and the scenario's objective weights and Gamma_min are read (through
    ``get_wrapper_attr``, so a wrapper can narrow what is visible); the
    jammers are never touched.
    """

    def __init__(self, env: gym.Env):
        get = env.get_wrapper_attr
        self.targets_xy = np.array(get("targets_xy"), dtype=np.float64)
        self.start_xy = np.array(get("start_xy"), dtype=np.float64)
        self.step_m = float(get("step_m"))
        self.area_m = tuple(float(v) for v in get("area_m"))
        self.max_steps = int(get("max_steps"))
        scenario = get("scenario")
        self.lambda_distance = float(scenario.objective.lambda_distance)
        self.sinr_min_db = float(scenario.channel.sinr_min_db)
        self.n_targets = len(self.targets_xy)
        # Goal points: the targets, then the start (goal index N).
        self.goals_xy = np.vstack([self.targets_xy, self.start_xy[None, :]])


def _as_env(source: Scenario | gym.Env, name: str) -> gym.Env:
    if isinstance(source, Scenario):
        return UavJammingEnv(source)
    if isinstance(source, gym.Env) and isinstance(source.unwrapped, UavJammingEnv):
        space = source.action_space
        if not (isinstance(space, gym.spaces.Box) and space.shape == (2,)):
            raise ValueError(
                f"{name}: expected a UavJammingEnv with its heading-vector action space "
                f"Box(-1, 1, (2,)), got action space {space}"
            )
        return source
    raise TypeError(f"{name}: expected a Scenario or a UavJammingEnv, got {type(source).__name__}")


class _MissionModel:
    """States, headings, tour and shaping potential of a mission (a :class:`QLearningAgent` part).

    Reads the agent's hyper-parameters; :meth:`_setup` derives the per-mission
    quantities (private attributes of the agent, set when it is fitted).
    """

    def _setup(self, mission: _Mission) -> None:
        """Precompute the grid, headings, the nearest-neighbour tour and the step cap."""
        n_a = int(self.n_headings)
        angles = 2.0 * np.pi * np.arange(n_a) / n_a
        headings = np.stack([np.cos(angles), np.sin(angles)], axis=-1)
        headings[np.abs(headings) < 1e-12] = 0.0  # same vectors as DiscreteHeadingWrapper
        self._headings = headings
        self._heading_list = [h.copy() for h in headings]
        self._macro_m = int(self.action_repeat) * mission.step_m
        self._move = headings * self._macro_m  # (A, 2)
        self._zeros = np.zeros(n_a)
        self._capture_m = self._macro_m if self.capture_m is None else float(self.capture_m)
        lam = mission.lambda_distance
        self._scale = self._macro_m * (lam if lam > 0.0 else 1.0)
        self._phi_coef = lam / self._scale
        width, height = mission.area_m
        self._nx = max(1, math.ceil(width / float(self.cell_m)))
        self._ny = max(1, math.ceil(height / float(self.cell_m)))
        self._edges = [mission.sinr_min_db + float(e) for e in self.sinr_edges_db]
        self._n_levels = len(self._edges) + 1
        self._n_goals = mission.n_targets + 1

        # The nearest-neighbour order from the start over all targets: the
        # tour the fixed target rule flies when every target is live from step 0.
        self._goals_xy = mission.goals_xy
        self._home = mission.n_targets
        self._rest_cache: dict[tuple[int, bytes], float] = {}
        order, tour_m = self._chain(mission.start_xy, np.ones(mission.n_targets, dtype=bool))
        self.tour_order_ = np.array(order, dtype=np.int64)
        cap = math.ceil(float(self.max_steps_factor) * max(tour_m, self._macro_m) / mission.step_m)
        self._cap_steps = min(cap, mission.max_steps)
        path = np.vstack([mission.start_xy, mission.goals_xy[order + [self._home]]])
        self.free_tour_m_ = float(np.hypot(*np.diff(path, axis=0).T).sum())

    def _leg_m(self, dx: float, dy: float) -> float:
        """Free-flight length of a leg: compass-heading path (lookahead) or straight."""
        if self.shaping == "lookahead":
            return float(_heading_metric(np.array(dx), np.array(dy), len(self._headings)))
        return math.hypot(dx, dy)

    def _chain(self, here: np.ndarray, mask: np.ndarray) -> tuple[list[int], float]:
        """Nearest-neighbour chain from ``here`` over the targets in ``mask``, then home.

        Returns the visiting order and the free-flight length of the chain.
        """
        goals = self._goals_xy
        left = [int(i) for i in np.flatnonzero(mask)]
        order: list[int] = []
        length = 0.0
        while left:
            d = np.hypot(*(goals[left] - here).T)
            i = left.pop(int(np.argmin(d)))
            length += self._leg_m(goals[i, 0] - here[0], goals[i, 1] - here[1])
            order.append(i)
            here = goals[i]
        home = goals[self._home]
        length += self._leg_m(home[0] - here[0], home[1] - here[1])
        return order, length

    def _rest_of_tour(self, goal: int, live: np.ndarray) -> float:
        """Free-flight length from ``goal`` through the other live targets and home, metres.

        A function of the mission state (goal and live set), so the potential
        is one; memoised because the same states recur every episode.
        """
        if goal == self._home:
            return 0.0
        key = (goal, live.tobytes())
        rest = self._rest_cache.get(key)
        if rest is None:
            mask = live.astype(bool)
            mask[goal] = False
            rest = self._chain(self._goals_xy[goal], mask)[1]
            self._rest_cache[key] = rest
        return rest

    def _potentials(self, x: float, y: float, goal_xy: np.ndarray, rest: float) -> np.ndarray:
        """Phi(s, a) for every heading, shape (n_headings,), in reward units.

        ``rest`` is :meth:`_rest_of_tour` of the current goal and live set.
        """
        shaping = self.shaping
        if shaping == "none":
            return self._zeros
        if shaping == "distance":
            d = math.hypot(goal_xy[0] - x, goal_xy[1] - y)
            return np.full(len(self._headings), -self._phi_coef * (d + rest))
        dx = goal_xy[0] - x - self._move[:, 0]
        dy = goal_xy[1] - y - self._move[:, 1]
        metric = _heading_metric(dx, dy, len(self._headings))
        metric += _TIE_BREAK * np.hypot(dx, dy)
        return -self._phi_coef * (self._macro_m + metric + rest)

    def _state(self, x: float, y: float, goal: int, sinr_db: float) -> int:
        cx = min(max(int(x / self.cell_m), 0), self._nx - 1)
        cy = min(max(int(y / self.cell_m), 0), self._ny - 1)
        level = bisect.bisect_right(self._edges, sinr_db)
        return ((cx * self._ny + cy) * self._n_goals + goal) * self._n_levels + level

    @staticmethod
    def _pick_goal(x: float, y: float, live: np.ndarray, mission: _Mission) -> int:
        idx = np.flatnonzero(live)
        if idx.size == 0:
            return mission.n_targets
        pts = mission.targets_xy[idx]
        d = np.hypot(pts[:, 0] - x, pts[:, 1] - y)
        return int(idx[int(np.argmin(d))])
