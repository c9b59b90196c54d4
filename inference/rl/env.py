"""The deep-RL baselines' view of a mission: a fixed-size, jammer-blind Gymnasium environment.

This module owns :class:`MissionEnv`, the environment PPO and DQN train and
fly in. It wraps :class:`~gdbn.datasets.env.UavJammingEnv` (one mission,
1 m steps) so that one decision is a macro-step along one of ``n_headings``
compass headings, the observation is a flat vector of what the
active-inference agent observes (own position, measured SINR and its change,
the targets and their visited flags; never the jammers), and the reward is
minus the increment of objective (5) plus the documented completion terms
(see :class:`MissionEnv`). During training every episode is a fresh mission
drawn from the world's prior: new targets and new jammers (docs/design.md,
"Worlds").
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from gdbn.datasets.env import UavJammingEnv
from gdbn.datasets.generator import scenario_from_world
from gdbn.datasets.scenario import Scenario

__all__ = ["ENV_DEFAULTS", "MissionEnv", "prior_missions"]

# Environment settings a trained policy depends on; they go into its manifest.
ENV_DEFAULTS: dict[str, Any] = {
    "max_regions": 10,
    # the observation's target slots: the nearest 10 (see MissionEnv); None: max_regions
    "target_slots": 10,
    "n_headings": 8,
    "action_repeat": 10,
    "shaping": "progress",
    "max_decisions_factor": 3.0,
    "reward_scale": 1.0,
}
# Training missions take their seeds from [_SEED_LOW, 2**62): disjoint from
# every evaluation and benchmark seed (all below 10**6).
_SEED_LOW = 10**9
# SINR offsets are divided by this (dB) in the observation: Gamma_min +- 20 dB maps to +-1.
_SINR_SCALE_DB = 20.0
_SHAPINGS = ("progress", "tour", "none")
# Observation layout: 10 entries about the UAV and home, then 5 per target slot.
_HEAD, _SLOT = 10, 5


def _count_range(name: str, value: int | tuple[int, int] | list[int]) -> tuple[int, int]:
    """Return ``(lo, hi)`` of a mission count given as an integer or an inclusive range."""
    lo, hi = (value, value) if isinstance(value, (int, np.integer)) else tuple(value)
    if isinstance(lo, bool) or isinstance(hi, bool) or not lo <= hi:
        raise ValueError(f"{name}: expected an integer or a range [lo, hi] with lo <= hi, "
                         f"got {value!r}")
    return int(lo), int(hi)


def prior_missions(
    n_regions: int | tuple[int, int], n_jammers: int | tuple[int, int], world=None
) -> Callable[[np.random.Generator], Scenario]:
    """Return a mission sampler of a world's prior with a fresh seed per mission.

    Parameters
    ----------
    n_regions, n_jammers : int or (int, int)
        N and J of every drawn mission, or an inclusive range drawn uniformly
        per mission (``scenario_from_world`` checks them).
    world : gdbn.datasets.world.World, optional
        The world whose prior missions come from (None: the paper's world,
        ``random_scenario``; docs/design.md, "Worlds").

    Returns
    -------
    callable
        ``sample(rng) -> Scenario``; each call draws a new seed in
        ``[10**9, 2**62)`` from ``rng`` (disjoint from the evaluation seeds),
        so targets and jammers are both redrawn.
    """
    regions = _count_range("n_regions", n_regions)
    jammers = _count_range("n_jammers", n_jammers)
    if world is None:
        from gdbn.datasets.world import PAPER_WORLD

        world = PAPER_WORLD
    for n, j in ((regions[0], jammers[0]), (regions[1], jammers[1])):
        scenario_from_world(world, n, j, _SEED_LOW)  # fail now, naming the bad parameter

    def count(rng: np.random.Generator, lo: int, hi: int) -> int:
        # a fixed count draws nothing, so the paper's missions come as before ranges existed
        return lo if lo == hi else int(rng.integers(lo, hi + 1))

    def sample(rng: np.random.Generator) -> Scenario:
        n, j = count(rng, *regions), count(rng, *jammers)
        return scenario_from_world(world, n, j, int(rng.integers(_SEED_LOW, 2**62)))

    return sample


def _tour_length(here: np.ndarray, points: np.ndarray, home: np.ndarray) -> float:
    """Nearest-neighbour chain length from ``here`` through ``points`` (shape (K, 2)), then home."""
    left = list(range(len(points)))
    length = 0.0
    while left:
        d = np.hypot(*(points[left] - here).T)
        k = int(np.argmin(d))
        length += float(d[k])
        here = points[left.pop(k)]
    return length + float(math.hypot(*(home - here)))


class MissionEnv(gym.Env):
    """Missions flown by heading decisions, observed as the agent observes them.

    Parameters
    ----------
    missions : Scenario or callable
        A fixed mission (flights), or ``sample(rng) -> Scenario`` called at
        every reset with the env's ``np_random`` (training; see
        :func:`prior_missions`).
    max_regions : int
        The most targets a mission may have; a mission with more is refused.
    target_slots : int, optional
        Target slots of the observation (at most ``max_regions``; None: all
        ``max_regions``): the nearest unvisited targets first (see Notes).
    n_headings : int
        Compass headings of the action space (the Q-learning baseline's, 8).
    action_repeat : int
        1 m env steps per decision (a macro-step of ``action_repeat * step_m``).
    shaping : {"progress", "tour", "none"}
        Potential-based shaping (see Notes).
    max_decisions_factor : float
        Episodes are truncated after ``factor * L0 / macro_m`` decisions, with
        ``L0`` the nearest-neighbour tour length from the start.
    gamma : float
        Discount of the learner, used by the shaping term.
    reward_scale : float
        Multiplies the reward (after the shaping), so a learner's value
        targets are of order one (see Notes); objective (5) in
        ``info["objective"]`` is not scaled.

    Notes
    -----
    **Action** -- ``Discrete(n_headings)``: heading ``k`` at angle
    ``2 pi k / n_headings`` (the vectors of
    :class:`~gdbn.datasets.headings.DiscreteHeadingWrapper`), flown for
    ``action_repeat`` steps. Final approach, as in the Q-learning baseline:
    when a live unvisited target (or, with none left, the start) is within one
    macro-step, the UAV flies straight at it and lands on it; the decision
    ends early at a visit.

    **Observation** -- ``Box(-inf, inf, (10 + 5 S,), float32)``, ``S`` the
    target slots:
    position and start (divided by the area's size), the unit vector from
    the UAV to the start and that distance (divided by the area's diagonal),
    ``(SINR - Gamma_min) / 20 dB`` and its change since the previous
    decision, the fraction of the decision budget used, then one slot per
    target: unit vector from the UAV to the target, distance (divided by the
    diagonal), visited flag, present flag (0 in padding slots). Directions
    are unit vectors rather than raw offsets so every input of the network
    is of order one whatever the distance. Slots list the unvisited targets
    nearest first, then the visited ones, then padding, so the first slot is
    always the nearest unvisited target; with more targets than slots the
    farthest are left out, so a mission of 30 targets looks to the policy like
    a denser one of ``S`` rather than filling slots that a policy cloned from
    N = 10 demonstrations has only seen empty (benchmarks/tune_rl.py, cloned
    from 200 missions: with 30 slots 0/2 tuning missions completed at N = 15,
    with 10 slots 1/2; at N >= 20 neither completes without RL). Jammers
    appear nowhere.

    **Reward** (divided by ``lambda_1 * macro_m``, so a free full decision
    costs 1) has three documented terms:

    1. minus the increment of objective (5) over the decision,
       ``-(lambda_1 * moved_m + lambda_2 * sum_j I_j beta_j)`` summed over its
       steps (the env's reward);
    2. a per-step time charge ``-lambda_1 * (step_m - moved_m)`` for steps that
       move less than a full step (landing, pushing on the area's edge):
       objective (5) treats completion as a constraint ((5a)-(5b)), and as a
       reward alone "stop moving" would be free; with every step charged at
       least a full step, finishing is the only way to stop paying (the
       Q-learning baseline's rule);
    3. with ``shaping="progress"`` (the default), ``Phi(s') - Phi(s)``,
       ``Phi(s) = -lambda_1 *`` (nearest-neighbour chain from the UAV through
       the unvisited targets and home), 0 at completion; with
       ``shaping="tour"``, ``gamma Phi(s') - Phi(s)`` (Ng, Harada and Russell
       1999). Both are potential-based; "tour" keeps the learner's
       *discounted* optimum, "progress" keeps objective (5)'s *undiscounted*
       one (the sum telescopes to ``-Phi(s_0)`` without discount). They
       differ where it matters: ``(gamma - 1) Phi(s') > 0`` pays every
       decision spent far from completion (+6 per decision at gamma = 0.99
       on a 6 km tour), and a discounted return over a mission longer than
       ``1 / (1 - gamma)`` decisions cannot see that finishing stops the time
       charge, so under "tour" loitering and finishing are worth nearly the
       same. Under "progress" a decision towards the next target nets 0, any
       other heading a loss, and interference is the only other cost.

    ``info["objective"]`` carries term 1 alone, so training curves report
    objective (5) itself. The reward is finally multiplied by
    ``reward_scale``: a mission's return is of order minus its decision
    count (hundreds), and PPO's value loss at that scale dominates the
    gradient that SB3 clips as one (``max_grad_norm``), so the policy barely
    moves; a scale of 0.01-0.1 keeps returns of order one.

    References
    ----------
    Objective (5); Ng, Harada and Russell (1999).
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        missions: Scenario | Callable[[np.random.Generator], Scenario],
        *,
        max_regions: int = 10,
        target_slots: int | None = None,
        n_headings: int = 8,
        action_repeat: int = 10,
        shaping: str = "progress",
        max_decisions_factor: float = 3.0,
        gamma: float = 0.99,
        reward_scale: float = 1.0,
    ):
        if not (isinstance(missions, Scenario) or callable(missions)):
            raise TypeError(
                f"missions: expected a Scenario or a callable rng -> Scenario, "
                f"got {type(missions).__name__}"
            )
        for name, value, low in (
            ("max_regions", max_regions, 1),
            ("n_headings", n_headings, 3),
            ("action_repeat", action_repeat, 1),
        ):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
                raise ValueError(f"{name}: expected an integer >= {low}, got {value!r}")
        if shaping not in _SHAPINGS:
            raise ValueError(f"shaping: expected one of {_SHAPINGS}, got {shaping!r}")
        if not (isinstance(max_decisions_factor, (int, float)) and max_decisions_factor >= 1.0):
            raise ValueError(
                f"max_decisions_factor: expected a number >= 1, got {max_decisions_factor!r}"
            )
        if not (isinstance(gamma, (int, float)) and 0.0 < gamma <= 1.0):
            raise ValueError(f"gamma: expected a number in (0, 1], got {gamma!r}")
        if not (isinstance(reward_scale, (int, float)) and 0.0 < reward_scale < math.inf):
            raise ValueError(f"reward_scale: expected a number > 0, got {reward_scale!r}")
        self.missions = missions
        self.max_regions = int(max_regions)
        if target_slots is not None and (isinstance(target_slots, bool) or not isinstance(
                target_slots, (int, np.integer)) or target_slots < 1):
            raise ValueError(f"target_slots: expected an integer >= 1 or None, got "
                             f"{target_slots!r}")
        # a bundle without the setting (older) observed all max_regions slots
        self.target_slots = min(int(target_slots or max_regions), self.max_regions)
        self.n_headings = int(n_headings)
        self.action_repeat = int(action_repeat)
        self.shaping = shaping
        self.max_decisions_factor = float(max_decisions_factor)
        self.gamma = float(gamma)
        self.reward_scale = float(reward_scale)
        angles = 2.0 * np.pi * np.arange(self.n_headings) / self.n_headings
        headings = np.stack([np.cos(angles), np.sin(angles)], axis=-1)
        headings[np.abs(headings) < 1e-12] = 0.0  # the DiscreteHeadingWrapper's vectors
        self.headings = headings
        self.action_space = gym.spaces.Discrete(self.n_headings)
        dim = _HEAD + _SLOT * self.target_slots
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(dim,), dtype=np.float32)
        self.mission_env: UavJammingEnv | None = None
        if isinstance(missions, Scenario):
            self._check_size(missions)

    def settings(self) -> dict[str, Any]:
        """Return the settings a trained policy depends on (the manifest's ``env`` entry)."""
        return {
            "max_regions": self.max_regions,
            "target_slots": self.target_slots,
            "n_headings": self.n_headings,
            "action_repeat": self.action_repeat,
            "shaping": self.shaping,
            "max_decisions_factor": self.max_decisions_factor,
            "reward_scale": self.reward_scale,
        }

    def _check_size(self, scenario: Scenario) -> None:
        if len(scenario.targets) > self.max_regions:
            raise ValueError(
                f"scenario: expected at most max_regions={self.max_regions} targets (the "
                f"policy's observation size), got {len(scenario.targets)}"
            )

    # ------------------------------------------------------------- gym API

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode: a fresh prior mission (training) or the fixed one (flights).

        A fixed mission's SINR noise is seeded by ``scenario.seed``, as for
        every other policy's flight; a drawn mission's by ``np_random``.

        Returns
        -------
        observation : ndarray of shape (10 + 5 target_slots,), float32
        info : dict
        """
        super().reset(seed=seed)
        if isinstance(self.missions, Scenario):
            scenario, noise_seed = self.missions, int(self.missions.seed)
        else:
            scenario = self.missions(self.np_random)
            self._check_size(scenario)
            noise_seed = int(self.np_random.integers(2**63 - 1))
        env = self.mission_env = UavJammingEnv(scenario)
        obs, _ = env.reset(seed=noise_seed)
        self._targets = env.targets_xy
        self._home = env.start_xy
        self._area = np.array(env.area_m, dtype=np.float64)
        self._step_m = env.step_m
        self._macro_m = self.action_repeat * env.step_m
        self._lam = float(scenario.objective.lambda_distance)
        self._scale = self._macro_m * (self._lam if self._lam > 0.0 else 1.0)
        self._sinr_min = float(scenario.channel.sinr_min_db)
        tour0 = _tour_length(self._home, self._targets, self._home)
        self.max_decisions = math.ceil(
            self.max_decisions_factor * max(tour0, self._macro_m) / self._macro_m
        )
        self._decisions = 0
        self._obs = obs
        self._prev_sinr = float(obs["sinr_db"][0])
        self._phi = self._potential()
        return self._vector(0.0), {"scenario": scenario.name}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Fly one decision (up to ``action_repeat`` steps) along heading ``action``.

        Returns
        -------
        observation : ndarray of shape (10 + 5 target_slots,), float32
        reward : float
            The three terms of the class notes, in units of a free decision.
        terminated : bool
            Mission complete and the UAV home.
        truncated : bool
            The env's step limit or the decision budget reached first.
        info : dict
            ``objective`` (objective (5) over the decision) and ``is_success``.
        """
        if self.mission_env is None:
            raise RuntimeError("step() called before reset(); call reset()")
        k = int(action)
        if k != action or not 0 <= k < self.n_headings:
            raise ValueError(
                f"action: expected an integer in [0, {self.n_headings - 1}], got {action!r}"
            )
        env = self.mission_env
        objective = charge = 0.0
        terminated = truncated = False
        for _ in range(self.action_repeat):
            goal = self._capture_goal()
            heading = self.headings[k] if goal is None else env.action_towards(goal)
            n_visited = len(env.visited)
            self._obs, reward, terminated, truncated, info = env.step(heading)
            objective -= reward
            charge += self._lam * (self._step_m - info["moved_m"])
            if terminated or truncated or len(env.visited) > n_visited:
                break
        self._decisions += 1
        truncated = not terminated and (truncated or self._decisions >= self.max_decisions)
        phi = 0.0 if terminated else self._potential()
        reward = -(objective + charge) / self._scale
        if self.shaping != "none":
            discount = self.gamma if self.shaping == "tour" else 1.0
            reward += (discount * phi - self._phi) / self._scale
        reward *= self.reward_scale
        self._phi = phi
        sinr = float(self._obs["sinr_db"][0])
        obs = self._vector(sinr - self._prev_sinr)
        self._prev_sinr = sinr
        return obs, float(reward), terminated, truncated, {
            "objective": objective,
            "is_success": terminated,
        }

    # -------------------------------------------------------------- helpers

    def _unvisited(self) -> np.ndarray:
        mask = np.ones(len(self._targets), dtype=bool)
        mask[self.mission_env.visited] = False
        return mask

    def _potential(self) -> float:
        """Phi(s) of the class notes, in objective units (0 with shaping "none")."""
        if self.shaping == "none":
            return 0.0
        here = self.mission_env.position
        return -self._lam * _tour_length(here, self._targets[self._unvisited()], self._home)

    def _capture_goal(self) -> np.ndarray | None:
        """Return the final-approach point (a live target, else home, within reach) or None."""
        env = self.mission_env
        here = env.position
        live = np.flatnonzero(self._obs["live"])
        if live.size:
            d = np.hypot(*(self._targets[live] - here).T)
            i = int(np.argmin(d))
            return self._targets[live[i]] if d[i] <= self._macro_m else None
        if not self._unvisited().any() and math.hypot(*(self._home - here)) <= self._macro_m:
            return self._home
        return None

    def _vector(self, dsinr_db: float) -> np.ndarray:
        here = self.mission_env.position
        area = self._area
        diag = float(np.hypot(*area))
        n = len(self._targets)
        unvisited = self._unvisited()
        rel = self._targets - here
        dist = np.hypot(*rel.T)
        # unvisited nearest first, then visited nearest first
        order = np.lexsort((dist, ~unvisited))
        slots = np.zeros((max(self.max_regions, n), _SLOT))
        slots[:n, 0:2] = rel[order] / np.maximum(dist[order], 1e-9)[:, None]
        slots[:n, 2] = dist[order] / diag
        slots[:n, 3] = ~unvisited[order]
        slots[:n, 4] = 1.0
        home = self._home - here
        home_d = float(np.hypot(*home))
        sinr = float(self._obs["sinr_db"][0])
        head = [
            *(here / area), *(self._home / area), *(home / max(home_d, 1e-9)), home_d / diag,
            (sinr - self._sinr_min) / _SINR_SCALE_DB, dsinr_db / _SINR_SCALE_DB,
            self._decisions / self.max_decisions,
        ]
        kept = slots[:self.target_slots]  # the nearest (unvisited first): the farthest dropped
        return np.concatenate([np.asarray(head), kept.ravel()]).astype(np.float32)
