"""The Q-learning baseline's episodes: the learner (Watkins and Dayan 1992, Lin 1992).

This module owns :class:`_EpisodeLearner`, the part of
:class:`~gdbn.inference.qlearning.QLearningAgent` that flies one episode
through ``env.reset`` / ``env.step`` only: epsilon-greedy decisions on
``Q_hat + Phi``, each decision a macro-step of ``action_repeat`` env steps
(with the final approach to a target and the wait at home), the shaped
Q-learning update, and the backward experience replay of the episode.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np

from gdbn.inference.qlearning_env import _Mission

__all__: list[str] = []


class _EpisodeLearner:
    """Fly and learn from one episode (a :class:`QLearningAgent` part)."""

    def _episode(
        self,
        env: gym.Env,
        mission: _Mission,
        q: np.ndarray,
        rng: np.random.Generator | None,
        epsilon: float,
        learn: bool,
        reset_seed: int | None,
        replay: bool = False,
    ) -> tuple[float, bool, int]:
        """Fly one episode; return (objective, terminated, env steps).

        ``q`` (shape (n_states, n_headings)) is updated in place when
        ``learn``; ``rng`` None (or ``epsilon`` 0) flies greedily.
        """
        obs, _ = env.reset(seed=reset_seed)
        memory: list[tuple] | None = [] if learn and replay else None
        goals = mission.goals_xy
        n_a = len(self._heading_list)
        alpha, gamma, scale = float(self.alpha), float(self.gamma), self._scale
        stall_cost = self._scale / self._macro_m

        pos = obs["position"]
        x, y = float(pos[0]), float(pos[1])
        live = obs["live"]
        sinr = float(obs["sinr_db"][0])
        goal = self._pick_goal(x, y, live, mission)
        s = self._state(x, y, goal, sinr)
        phi = self._potentials(x, y, goals[goal], self._rest_of_tour(goal, live))
        n_steps, objective = 0, 0.0
        while True:
            if rng is not None and epsilon > 0.0 and rng.random() < epsilon:
                a = int(rng.integers(n_a))
            else:
                a = int(np.argmax(q[s] + phi))
            obs, x, y, n_steps, reward, stall, reached, terminated, truncated = self._macro_step(
                env.step, obs, a, goal, x, y, n_steps, mission
            )
            objective -= reward
            reward -= stall_cost * stall
            done = terminated or truncated or n_steps >= self._cap_steps
            if not terminated:
                # Truncation (the env's or the step cap) bootstraps like any step.
                sinr = float(obs["sinr_db"][0])
                live = obs["live"]
                goal = self._next_goal(goal, reached, x, y, live, mission)
                s_next = self._state(x, y, goal, sinr)
                phi_next = self._potentials(x, y, goals[goal], self._rest_of_tour(goal, live))
            if learn:
                base = reward / scale - phi[a]
                target = base
                if not terminated:
                    target += gamma * float(np.max(q[s_next] + phi_next))
                q[s, a] += alpha * (target - q[s, a])
                if memory is not None:
                    memory.append((s, a, base, -1 if terminated else s_next, phi_next))
            if done:
                if memory:
                    self._replay(q, memory, alpha, gamma)
                return objective, bool(terminated), n_steps
            s, phi = s_next, phi_next

    def _macro_step(
        self, step, obs: dict, a: int, goal: int, x: float, y: float, n_steps: int,
        mission: _Mission,
    ) -> tuple[dict, float, float, int, float, float, bool, bool, bool]:
        """Fly heading ``a`` for one decision: capture the goal, land, or hold at home.

        Returns
        -------
        tuple
            ``(obs, x, y, n_steps, reward, stall, reached, terminated,
            truncated)`` after the decision: the last observation and
            position, the env steps so far, the summed reward, the metres
            short of full steps (``stall``), whether the goal was reached and
            the env's end flags.
        """
        n_targets = mission.n_targets
        step_m = mission.step_m
        repeat = int(self.action_repeat)
        capture = self._capture_m
        cap = self._cap_steps
        headings = self._heading_list
        gx, gy = float(mission.goals_xy[goal, 0]), float(mission.goals_xy[goal, 1])
        reward = stall = 0.0
        reached = terminated = truncated = False
        at_home_waiting = goal == n_targets and math.hypot(gx - x, gy - y) <= step_m
        k = 0
        # Final approach lasts at most capture/step_m + 2 steps; the bound
        # guards against a target the env never marks (it always does).
        limit = repeat + int(capture / step_m) + 2
        while k < limit and n_steps < cap:
            if at_home_waiting:
                if k >= repeat:
                    break
                action = np.zeros(2)  # hold
            else:
                dx, dy = gx - x, gy - y
                dist = math.hypot(dx, dy)
                if dist <= capture:
                    inv = 1.0 / max(dist, step_m) if dist > 0.0 else 0.0
                    action = np.array([dx * inv, dy * inv])
                elif k < repeat:
                    action = headings[a]
                else:
                    break
            obs, r, terminated, truncated, _ = step(action)
            k += 1
            n_steps += 1
            reward += r
            pos = obs["position"]
            x0, y0 = x, y
            x, y = float(pos[0]), float(pos[1])
            # A step that moved less than step_m (a hold, a landing, a push
            # against the area's edge) is topped up to a full step's cost.
            stall += step_m - math.hypot(x - x0, y - y0)
            if terminated or truncated:
                break
            live = obs["live"]
            if goal < n_targets and not live[goal]:
                reached = True
                break
            if goal == n_targets and not at_home_waiting and math.hypot(gx - x, gy - y) <= 1e-9:
                # home but not done (targets still to appear): wait there
                reached = True
                break
        return obs, x, y, n_steps, reward, stall, reached, terminated, truncated

    def _next_goal(
        self, goal: int, reached: bool, x: float, y: float, live: np.ndarray, mission: _Mission
    ) -> int:
        """Return the goal after a decision (the fixed target rule)."""
        goals = mission.goals_xy
        if reached and goal < mission.n_targets:
            # Next goal: nearest to the target just visited (the UAV is
            # within the visit radius of it), which is the chain the
            # potential's rest-of-tour assumes, so a near-tie cannot make
            # the potential jump at the visit.
            return self._pick_goal(goals[goal, 0], goals[goal, 1], live, mission)
        if reached or goal == mission.n_targets or not live[goal]:
            return self._pick_goal(x, y, live, mission)
        return goal

    def _replay(self, q: np.ndarray, memory: list[tuple], alpha: float, gamma: float) -> None:
        """Backward experience replay of one episode's real transitions (Lin 1992).

        Sweeping from the last decision to the first carries a penalty met
        late in the episode back along the whole path in one pass, at no env
        step; every update is the same off-policy Q-learning update.
        """
        for _ in range(int(self.replay_sweeps)):
            for s, a, base, s_next, phi_next in reversed(memory):
                target = base
                if s_next >= 0:
                    target += gamma * float(np.max(q[s_next] + phi_next))
                q[s, a] += alpha * (target - q[s, a])
