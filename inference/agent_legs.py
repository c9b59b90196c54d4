"""Leg planning of the active-inference agent: stage 4, move (eqs. 14 and 21).

This module owns how a flight chooses and executes the path of its current
leg (:class:`_LegPlanner`): the jammer estimates near the leg (threats), the
candidate evasive words of Dictionary 2 placed around the posterior's
hypotheses (its modes, theta* and, for a spread posterior, graded skims),
the rest of the word being flown (hysteresis), the tangent-arc rescue paths,
the pick of least expected cost (priced by
:class:`~gdbn.inference.agent_pricing._Pricing`) and its execution through
the Kalman attractor a horizon at a time.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from gdbn.inference.agent_geometry import _arc_path, _polyline_length, _segment_distance

__all__: list[str] = []


class _LegPlanner:
    """Choose and execute the current leg's path (a :class:`_Flight` part).

    Reads the flight's ``agent`` settings, ``motion`` dictionary,
    ``localiser``, ``base`` env, ``known`` scenario and goal, and writes its
    ``queue`` of attractor points and ``active_path``.
    """

    HORIZON_M = 25.0  # metres of the evasive word executed per attractor call
    SPREAD_M = 5.0  # posterior spread (principal standard deviation) that earns graded detours

    def _set_goal(self) -> None:
        self._best_goal_dist = math.inf
        self._best_goal_step = int(self.base._step)
        self._straight_only = False
        self._fallback = False
        self._fallback_tried = False
        if self.plan:
            self.goal_target = self.plan[0]
            self.goal = self.targets[self.goal_target]
        else:
            self.goal_target = None
            self.goal = self.home
        self._plan_leg()

    def _spread_hypotheses(self, k: int) -> np.ndarray | None:
        """Return particles of tracker ``k`` at weighted quantiles of its principal axis.

        None when the posterior is compact.
        """
        parts, logw = self.localiser.posterior(k)
        w = torch.softmax(logw, 0).numpy()
        xy = parts["jammer_xy"].numpy()
        mean = w @ xy
        d = xy - mean
        cov = (w[:, None] * d).T @ d
        val, vec = np.linalg.eigh(cov)
        if math.sqrt(max(float(val[-1]), 0.0)) < self.SPREAD_M:
            return None
        proj = d @ vec[:, -1]
        order = np.argsort(proj, kind="stable")
        cdf = np.cumsum(w[order])
        idx = np.searchsorted(cdf, np.asarray(self.agent.skim_quantiles))
        return xy[order[np.minimum(idx, len(order) - 1)]]

    def _leaves_area(self, candidates: list[np.ndarray]) -> np.ndarray:
        width, height = self.known.area_m
        tol = 1e-6
        return np.array(
            [
                bool(
                    (c[:, 0] < -tol).any() or (c[:, 1] < -tol).any()
                    or (c[:, 0] > width + tol).any() or (c[:, 1] > height + tol).any()
                )
                for c in candidates
            ]
        )

    def _continuation(self, pos: np.ndarray, goal: np.ndarray) -> np.ndarray | None:
        """Return the unflown rest of the active evasive path from ``pos`` (None without one)."""
        path = self.active_path
        if path is None or self.active_goal is None or len(path) < 2:
            return None
        if float(np.hypot(*(self.active_goal - goal))) > 1e-6:
            return None
        s_all = self.active_s
        a, b = path[:-1], path[1:]
        ab = b - a
        l2 = np.maximum((ab * ab).sum(1), 1e-12)
        u = np.clip(((pos - a) * ab).sum(1) / l2, 0.0, 1.0)
        foot = a + u[:, None] * ab
        dist = np.hypot(*(foot - pos).T)
        s_foot = s_all[:-1] + u * np.sqrt(l2)
        # only the part already handed to the attractor can be where the UAV is
        dist = np.where(s_foot <= self.active_done_m + 1e-6, dist, np.inf)
        i = int(np.argmin(dist))
        if not np.isfinite(dist[i]) or dist[i] > 2.0 * self.HORIZON_M:
            return None
        rest = path[i + 1 :]
        return np.vstack([pos[None], rest]) if len(rest) else None

    def _refill(self) -> None:
        """Execute the next horizon of the active evasive path through the attractor."""
        s_all = self.active_s
        if self.active_path is None or self.active_done_m >= s_all[-1] - 1e-9:
            self.active_path = None
            self.queue = [self.goal.copy()]
            return
        lo = self.active_done_m
        hi = min(lo + self.HORIZON_M, float(s_all[-1]))
        inner = (s_all > lo) & (s_all < hi)
        ts = np.concatenate([[lo], s_all[inner], [hi]])
        chunk = np.stack(
            [np.interp(ts, s_all, self.active_path[:, 0]),
             np.interp(ts, s_all, self.active_path[:, 1])], -1,
        )
        pos = np.asarray(self.base.position, dtype=np.float64)
        chunk[0] = pos
        executed = self.motion.execute(
            torch.as_tensor(chunk), torch.as_tensor(pos), step_m=self.step_m,
            max_steps=int(2 * self.HORIZON_M / self.step_m) + 4,
        )
        pts = executed.positions.numpy()
        n = int(executed.n_steps)
        self.queue = [p for p in pts[1 : n + 1]]
        self.active_done_m = hi
        if not self.queue:
            self.queue = [chunk[-1]]

    def _threats(self, pos: np.ndarray, goal: np.ndarray) -> list[tuple[int, dict]]:
        out = []
        for est in self.localiser.estimates():
            c = np.asarray(est["position"], dtype=np.float64)
            spread = math.sqrt(max(np.trace(np.asarray(est["position_cov"])), 0.0))
            reach = float(est["radius_m"]) + 2.0 * spread + 2.0 * self.step_m
            if _segment_distance(c, pos, goal) <= reach:
                out.append((int(est["tracker"]), est))
        return out

    def _plan_leg(self, least_exposed: bool = False) -> None:
        """Choose the current leg's path: nominal, or the least risky evasive word.

        With ``least_exposed`` (after a stall) the candidate of least expected
        exposure is taken (length only breaks ties) and kept for the leg.
        """
        if self._fallback and not least_exposed:
            return
        pos = np.asarray(self.base.position, dtype=np.float64)
        goal = self.goal
        threats = [] if self._straight_only else self._threats(pos, goal)
        if not threats:
            self._evading = False
            self.active_path = None
            self.queue = [goal.copy()]
            return
        self._evading = True
        candidates, cont_index = self._candidates(pos, goal, threats)
        if self.agent.epistemic_weight > 0:
            candidates = candidates + self._probes(pos, goal, threats)
        cost, exposure = self._score(candidates, threats)
        leaves = self._leaves_area(candidates)
        if cont_index is not None:
            leaves[cont_index] = False  # already being flown: it stays inside
        if least_exposed or (
            self.jammed_run >= self.agent.rescue_after_steps
            and float(np.where(leaves, np.inf, exposure).min()) > self.agent.rescue_exposure_m
        ):
            arcs = self._rescue_arcs(pos, goal, threats)
            if arcs:
                candidates = candidates + arcs
                arc_cost, arc_exp = self._score(arcs, threats)
                cost = np.concatenate([cost, arc_cost])
                exposure = np.concatenate([exposure, arc_exp])
                leaves = np.concatenate([leaves, self._leaves_area(arcs)])
        if self.agent.epistemic_weight > 0:
            # expected free energy: risk minus the worth of the information
            cost = cost - self.agent.epistemic_weight * self._information(candidates, threats)
        self.candidates_scored += len(candidates)
        pick = self._pick(candidates, cost, exposure, leaves, cont_index, least_exposed)
        self._start_path(candidates[pick], goal)

    def _candidates(
        self, pos: np.ndarray, goal: np.ndarray, threats: list[tuple[int, dict]]
    ) -> tuple[list[np.ndarray], int | None]:
        """Return the candidate paths of the leg and the index of the word being flown (or None)."""
        candidates: list[np.ndarray] = [np.stack([pos, goal])]
        # The rest of the word being flown competes too, and keeps its place
        # unless another path is clearly cheaper: re-selecting from scratch at
        # every step lets two near-equal detours (left and right of a disk)
        # alternate and the UAV dither on the spot.
        cont = self._continuation(pos, goal)
        cont_index = None
        if cont is not None:
            cont_index = len(candidates)
            candidates.append(cont)
        # Inside a disk the cheapest exit is often straight back out: also try
        # every word from the last clear point, reached by retracing the path.
        starts = [(pos, None)]
        if self.jammed_now and self.last_clear is not None:
            starts.append((self.last_clear, np.stack([pos, self.last_clear])))
        for k, est in threats:
            candidates.extend(self._word_candidates(k, est, starts, goal))
        if len(threats) > 1:
            J = np.asarray([e["position"] for _, e in threats], dtype=np.float64)
            R = np.asarray([e["radius_m"] for _, e in threats], dtype=np.float64)
            P = np.asarray([e["power_w"] for _, e in threats], dtype=np.float64)
            for s in self.agent.scales:
                candidates.append(self.motion.plan_leg(pos, goal, J, R * s, P).numpy())
        return candidates, cont_index

    def _word_candidates(
        self, k: int, est: dict, starts: list[tuple[np.ndarray, np.ndarray | None]],
        goal: np.ndarray,
    ) -> list[np.ndarray]:
        """Return the words of threat ``k``'s token from every start, placed per hypothesis."""
        out: list[np.ndarray] = []
        token = self.motion.nearest_token(float(est["radius_m"]), float(est["power_w"]))
        hyps = [m["position"] for m in self.localiser.posterior_modes(k)]
        hyps.append(est["position"])
        for origin, lead in starts:
            cand = self.motion.candidate_paths(
                token,
                origin,
                goal,
                np.asarray(hyps, dtype=np.float64),
                from_xy=origin,
                scales=self.agent.scales,
                radius_m=float(est["radius_m"]),
            )
            for path in cand.paths.numpy():
                out.append(path if lead is None else np.vstack([lead, path[1:]]))
            skim = self._spread_hypotheses(k) if self.agent.skim_quantiles else None
            if skim is not None:
                # the tightest scale around points spread along the
                # posterior: detours of graded depth into an uncertain
                # disk, for the closed-loop price to choose among
                cand = self.motion.candidate_paths(
                    token, origin, goal, skim, from_xy=origin,
                    n_max=2 * len(skim) * 2, scales=self.agent.scales[:1],
                    radius_m=float(est["radius_m"]),
                )
                for path in cand.paths.numpy():
                    out.append(path if lead is None else np.vstack([lead, path[1:]]))
        return out

    def _rescue_arcs(
        self, pos: np.ndarray, goal: np.ndarray, threats: list[tuple[int, dict]]
    ) -> list[np.ndarray]:
        """Return the tangent-arc paths round every threat's disk, at every scale and side.

        The words have not taken the UAV out of a disk and none would soon (a
        word placed in the leg frame from a point at a disk's edge runs along
        the edge; the gap between a disk and the area's edge may be closed):
        these are the words' limit shape, each disk hugged at a scaled radius
        (tangent, arc, tangent) on both sides, leaving radially first.
        """
        arcs = []
        area = np.asarray(self.known.area_m, dtype=np.float64)
        for _, est in threats:
            for scale in self.agent.scales:
                for side in (1.0, -1.0):
                    arc = _arc_path(pos, goal, np.asarray(est["position"], dtype=np.float64),
                                    float(est["radius_m"]) * scale, side)
                    if arc is not None:
                        # held inside the area (where the env holds the UAV)
                        arcs.append(np.clip(arc, 0.0, area))
        return arcs

    def _pick(
        self, candidates: list[np.ndarray], cost: np.ndarray, exposure: np.ndarray,
        leaves: np.ndarray, cont_index: int | None, least_exposed: bool,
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
            if float(cost[pick]) > c_cont - self.agent.switch_margin_m - 0.02 * c_cont:
                pick = cont_index
        return pick

    def _start_path(self, best: np.ndarray, goal: np.ndarray) -> None:
        """Make ``best`` the active path and hand its first horizon to the attractor."""
        # the chosen word is executed through the attractor a horizon at a
        # time (closed loop from wherever the UAV is), not all at once
        seg = np.hypot(*np.diff(best, axis=0).T)
        self.active_path = best
        self.active_s = np.concatenate([[0.0], np.cumsum(seg)])
        self.active_done_m = 0.0
        self.active_goal = goal.copy()
        self.queue = []
        self._refill()
        self._last_evasion_step = int(self.base._step)

