"""One flight of the active-inference agent: the loop of Section III-C.

This module owns :class:`_Flight`, the state of one mission flown by
:class:`~gdbn.inference.agent.ActiveInferenceAgent`: the loop that ties
planning (Dictionary 1, eq. 17, with the expected detours round the jammer
estimates as extra edge costs), detection (Dictionary 3, eq. 18),
localisation (:class:`~gdbn.inference.localisation.JammerLocaliser`,
eqs. 19-20) and motion (:class:`~gdbn.inference.agent_legs._LegPlanner`,
priced by :class:`~gdbn.inference.agent_pricing._Pricing`) together, the
stall watchdog, and the flight's outputs (jammer estimates and the posterior
dump of the run record).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from gdbn.datasets.env import PointChannel
from gdbn.datasets.physics import linear_to_db
from gdbn.datasets.scenario import Scenario
from gdbn.inference.agent_geometry import _segment_distance
from gdbn.inference.agent_information import _Information
from gdbn.inference.agent_legs import _LegPlanner
from gdbn.inference.agent_pricing import _Pricing
from gdbn.inference.localisation import JammerLocaliser

__all__: list[str] = []


class _Flight(_LegPlanner, _Pricing, _Information):
    """State of one flight (kept apart so an agent can fly many missions).

    Parameters
    ----------
    agent : _Settings
        The validated settings of the agent flying (see
        :meth:`ActiveInferenceAgent._settings`).
    env : UavJammingEnv
        The mission's environment (only what it exposes is used).
    known : Scenario
        The mission information without jammers.
    """

    STALL_STEPS = 400  # steps without getting closer to the goal before giving up a word

    def __init__(self, agent: Any, env: Any, known: Scenario):
        wm = agent.world_model
        self.agent = agent
        self.env = env
        self.base = env.unwrapped
        self.known = known
        self.plan_dict, self.motion, self.signal = wm.plan, wm.motion, wm.signal
        tokens = [t for t in self.motion.tokens if t[0] > 0]
        radii = sorted({float(r) for r, _ in tokens}) or [50.0]
        powers = sorted({float(p) for _, p in tokens}) or [0.2, 0.5, 1.0]
        self.detector = self.signal.detector()
        self.localiser = JammerLocaliser(
            known,
            n_particles=agent.n_particles,
            radius_prior_m=radii,
            power_prior_w=powers,
            seed=agent.seed,
        )
        self._point = PointChannel(known)  # jammer-free: the nominal SINR map
        self.step_m = float(known.uav.step_m)
        self.altitude_m = float(known.uav.altitude_m)
        self.metres_per_watt = known.objective.lambda_interference / max(
            known.objective.lambda_distance, 1e-12
        )
        self.home = np.asarray(self.base.start_xy, dtype=np.float64)
        self.targets = np.asarray(self.base.targets_xy, dtype=np.float64)
        self.visited: list[int] = []
        self.plan: list[int] = []  # remaining target indices in order
        self.queue: list[np.ndarray] = []
        self.goal: np.ndarray | None = None
        self.goal_target: int | None = None
        self.sinr_db: list[float | None] = []
        self.abnormality: list[float] = []
        self.detections: list[dict] = []
        self.dropped = 0
        self.n_plans = 0
        self.candidates_scored = 0
        self.flown_order: list[int] = []
        self._last_evasion_step = -(10**9)
        self._evading = False
        self._estimate_version = 0
        self._planned_version = 0
        self.jammed_now = False
        self.jammed_run = 0
        self.last_clear: np.ndarray | None = None
        self.active_path: np.ndarray | None = None
        self.stalls = 0
        self._best_goal_dist = math.inf
        self._best_goal_step = 0
        self._straight_only = False
        self._fallback = False
        self._fallback_tried = False
        self.active_s = np.zeros(1)
        self.active_done_m = 0.0
        self.active_goal: np.ndarray | None = None
        self._unexplained: list[np.ndarray] = []  # jammed positions the posterior missed
        self._checked_step = -1
        self.contacts: list[np.ndarray] = []  # first jammed position of every jammed run

    # ------------------------------------------------------------- planning

    def _live(self, obs: dict) -> list[int]:
        return [int(i) for i in np.flatnonzero(np.asarray(obs["live"]) > 0)]

    def _select_plan(self, live: list[int]) -> None:
        """Order the live targets by eq. (17), keeping the flown prefix."""
        remaining = [i for i in live if i not in self.visited]
        if len(remaining) <= 1:
            self.plan = remaining
            return
        nodes = [*self.visited, *remaining]  # target indices, node k + 1
        points = np.vstack([self.home, self.targets[nodes]])
        prefix = list(range(len(self.visited) + 1))
        current = None
        if self.plan and set(self.plan) == set(remaining):
            pos = {t: k + 1 for k, t in enumerate(nodes)}
            current = prefix + [pos[t] for t in self.plan]
        extra = self._edge_extra_cost(points)
        sel = self.plan_dict.select_plan(
            points,
            n_samples=self.agent.n_plan_samples,
            current=current,
            prefix=prefix,
            edge_extra_cost=extra,
            max_rounds=self.agent.plan_rounds,
            seed=self.agent.seed + self.n_plans,
        )
        self.n_plans += 1
        self.candidates_scored += int(sel.n_scored)
        order = [int(k) for k in sel.order.tolist()]
        self.plan = [nodes[k - 1] for k in order[len(prefix) :]]
        self._planned_version = self._estimate_version

    def _edge_extra_cost(self, points: np.ndarray) -> np.ndarray | None:
        """Return the expected detour (m) of every edge around the estimated jammers."""
        ests = self.localiser.estimates()
        if not ests:
            return None
        n = len(points)
        extra = np.zeros((n, n))
        for e in ests:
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

    # -------------------------------------------------------------- motion

    # ----------------------------------------------------------------- loop

    def loop(self, obs: dict) -> None:
        live = self._live(obs)
        self._observe(obs, heading=None)
        self._select_plan(live)
        self._set_goal()
        while True:
            pos = np.asarray(self.base.position)
            while self.queue and np.hypot(*(self.queue[0] - pos)) < 1e-9:
                self.queue.pop(0)
            if not self.queue:
                if self.active_path is not None:
                    self._refill()
                else:
                    self.queue = [self.goal.copy()]
            target_point = self.queue[0]
            action = self.base.action_towards(target_point)
            heading = action / max(np.hypot(*action), 1e-12)
            obs, _, terminated, truncated, info = self.env.step(action)
            if terminated or truncated:
                self._observe(obs, heading)
                break
            new_jammer = self._observe(obs, heading)
            reached = self._reached(info)
            self._watchdog()
            live_now = self._live(obs)
            step = int(self.base._step)
            if reached or set(live_now) != set(live):
                live = live_now
                self._select_plan(live)
                self._set_goal()
            elif self.jammed_now and not self._straight_only:
                # inside a disk every step counts: fold the new sample into the
                # posterior now (not at the next block) and choose again
                if self.localiser.flush():
                    self._estimate_version += 1
                self._plan_leg()
                self._planned_version = self._estimate_version
            elif new_jammer or (
                self._estimate_version != self._planned_version
                and step - self._last_evasion_step >= self.agent.replan_every
            ):
                if new_jammer:
                    self._select_plan(live)  # a new jammer may change leg costs
                    self._set_goal()
                else:
                    self._plan_leg()
                    self._planned_version = self._estimate_version

    def _watchdog(self) -> None:
        # Evasion must make progress: if the goal has come no closer for
        # STALL_STEPS steps (a word that cannot be completed, e.g. around a
        # disk at the area's edge), fly the rest of this leg straight.
        d = float(np.hypot(*(np.asarray(self.base.position) - self.goal)))
        step = int(self.base._step)
        if d < self._best_goal_dist - 0.5:
            self._best_goal_dist, self._best_goal_step = d, step
        elif step - self._best_goal_step > self.STALL_STEPS and not self._fallback_tried:
            # first fall back to the least exposed path that stays in the area
            self._fallback_tried = True
            self.stalls += 1
            self._best_goal_step = step
            self._fallback = True
            self._plan_leg(least_exposed=True)
        elif step - self._best_goal_step > self.STALL_STEPS and not self._straight_only:
            self._straight_only = True
            self._fallback = False
            self.stalls += 1
            self.active_path = None
            self.queue = [self.goal.copy()]

    def _reached(self, info: dict) -> bool:
        visited = list(info.get("visited", ()))
        if len(visited) > len(self.visited):
            for t in visited[len(self.visited) :]:
                self.visited.append(int(t))
                self.flown_order.append(int(t))
                if t in self.plan:
                    self.plan.remove(t)
            return True
        return False

    def _observe(self, obs: dict, heading: Any) -> bool:
        """Feed one observation to the detector and the localiser; True on a new jammer."""
        z = float(np.asarray(obs["sinr_db"]).reshape(-1)[0])
        pos = np.asarray(obs["position"], dtype=np.float64)
        step = int(np.asarray(obs["step"]).reshape(-1)[0])
        if not math.isfinite(z):
            self.dropped += 1
            self.sinr_db.append(None)
            self.abnormality.append(math.nan)
            return False
        self.sinr_db.append(z)
        # the UAV knows the nominal SINR of every position (mission information)
        self.jammed_now = z < float(self._nominal_db(pos)) - self.localiser.jam_threshold_db
        self.jammed_run = self.jammed_run + 1 if self.jammed_now else 0
        if self.jammed_run == 1:
            self.contacts.append(pos.copy())
        if not self.jammed_now:
            self.last_clear = pos.copy()
        info = self.detector.step(z)
        self.abnormality.append(float(info.abnormality))
        if info.onset:
            self.detections.append({"step": step, "position": [float(pos[0]), float(pos[1])]})
        events = self.localiser.observe(pos, z, step, heading=heading)
        new = False
        for e in events:
            if e["event"] == "spawn":
                new = True
            if e["event"] in ("spawn", "update", "merge"):
                self._estimate_version += 1
        return new

    def _nominal_db(self, pos: np.ndarray) -> float:
        signal = self._point.signal_w(float(pos[0]), float(pos[1]))
        return linear_to_db(signal / self._point.noise_w)

    # -------------------------------------------------------------- outputs

    def jammer_estimates(self) -> list[dict]:
        out = []
        for e in self.localiser.estimates(flush=True):
            cov = np.asarray(e["position_cov"], dtype=np.float64)
            out.append(
                {
                    "position": (float(e["position"][0]), float(e["position"][1])),
                    "radius_m": float(e["radius_m"]),
                    "power_w": float(e["power_w"]),
                    "position_cov": tuple(tuple(float(v) for v in row) for row in cov),
                }
            )
        return out

    def posterior_dump(self) -> dict:
        trackers = []
        for e in self.localiser.estimates():
            k = int(e["tracker"])
            parts, logw = self.localiser.posterior(k)
            trackers.append(
                {
                    "tracker": k,
                    "xy": parts["jammer_xy"].tolist(),
                    "radius_m": parts["radius_m"].tolist(),
                    "power_w": parts["power_w"].tolist(),
                    "log_weights": logw.tolist(),
                    "history": [
                        {
                            "step": int(h["step"]),
                            "mean": [float(v) for v in np.asarray(h["mean"]).reshape(-1)],
                            "ess": float(h["ess"]),
                        }
                        for h in self.localiser.history
                        if int(h["tracker"]) == k
                    ],
                }
            )
        return {"trackers": trackers, "n_skipped": int(self.localiser.n_skipped_)}
