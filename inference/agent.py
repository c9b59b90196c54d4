"""The online Bayesian active inference agent (Section III-C).

This module owns :class:`ActiveInferenceAgent`, which flies a new mission with
only the fitted :class:`~gdbn.models.world.WorldModel`, the mission
information (targets, CBS, channel parameters) and its own SINR observations.
One loop ties the paper's four stages together:

1. **plan** - Dictionary 1 picks the region order ``w* = argmin A(w)``
   (eq. 17) over a bounded candidate set (model samples, 2-opt / relocation
   neighbours of the current plan, all preserving the flown prefix); the UAV
   re-plans when a target appears or vanishes and when a jammer estimate
   changes a leg's cost;
2. **detect** - Dictionary 3's streaming detector turns the SINR stream into
   the per-step abnormality A_t^sig (eq. 18) and raises detections;
3. **localise** - a Pyro particle system per jammer
   (:class:`~gdbn.inference.localisation.JammerLocaliser`) gives theta*
   (eqs. 19-20) and the weighted posterior;
4. **move** - Dictionary 2's token of theta*'s type supplies candidate
   evasive paths for the current leg; the one of least expected cost under
   the posterior (length plus the expected price of the disks, weighted as
   in objective (5): the geometric form of eq. 21 under the gated model,
   priced closed loop - a disk entered is detected at once and left, see
   ``exit_m``) is executed through the Kalman attractor (eq. 14). Legs with no
   jammer estimate near them fly the nominal word (straight).

The agent never reads the scenario's jammers: it builds its own view of the
world from the scenario with the jammer list removed.
"""

from __future__ import annotations

import math
import time
import warnings
from typing import Any

import numpy as np
import torch

from gdbn.datasets.env import PointChannel, UavJammingEnv
from gdbn.datasets.scenario import Scenario
from gdbn.inference.localisation import JammerLocaliser
from gdbn.inference.records import RunRecord, record_from_env
from gdbn.models.motion import merge_particle_cells, path_risk

__all__ = ["ActiveInferenceAgent"]


class ActiveInferenceAgent:
    """Fly missions by Bayesian active inference over a fitted world model.

    Parameters
    ----------
    world_model : WorldModel
        Fitted Dictionaries 1-3.
    n_particles : int
        Particles per jammer tracker.
    n_plan_samples : int
        Orders drawn from Dictionary 1's Pyro model per (re-)planning.
    plan_rounds : int
        Descent rounds of :meth:`PlanDictionary.select_plan`; with the samples
        and the current plan's neighbours this bounds the candidates scored
        per planning to about ``n_plan_samples + (1 + plan_rounds) * 3 M^2 / 2``
        for ``M`` nodes.
    scales : tuple of float
        Lateral scalings of the motion words (safety margins against an
        uncertain jammer position).
    replan_every : int
        While a jammer posterior is being updated, re-select the evasive word
        at most every this many steps (immediately on a new jammer).
    violation_cost_m : float
        Price, in metres of flight, of one expected metre inside a jamming
        disk on top of its interference cost: constraint (5d) made soft, so
        the agent prefers a detour of up to this many metres per metre of
        exposure avoided.
    switch_margin_m : float
        Hysteresis of the word choice: the rest of the evasive path being
        flown is kept unless another candidate is cheaper by this many metres
        (plus 2% of its cost), so near-equal detours do not alternate.
    rescue_after_steps, rescue_exposure_m : int, float
        After this many consecutive jammed steps, when every candidate of the
        words would still spend more than ``rescue_exposure_m`` expected
        metres inside the disks, the disks' tangent-arc paths (radial exit
        first) are scored too. A short chord through a disk is informative
        (a second boundary crossing away from the entry localises the jammer
        and shortens every later detour), a long one is not.
    exit_m : float or None
        Closed-loop pricing of the disks. Under the gated model the UAV
        knows it is inside a disk from the first jammed sample, so a path
        that enters the disk of a posterior particle is not flown through
        it: it costs ``exit_m`` metres inside (priced like ``violation_cost_m``
        plus the interference) and the detour from the entry point around
        that disk, once the jammer is known, instead of the rest of the path.
        The expected cost under the particles then rewards paths that skim
        an uncertain disk where most of the posterior lies clear of it (the
        observations they bring prune the arc-shaped posterior of a single
        boundary crossing) instead of clearing the whole arc. Metres inside
        from the start (the UAV jammed now) are priced per metre.
        None: the open-loop expected metres inside (every chord flown to its
        end) priced per metre, as before.
    skim_quantiles : tuple of float
        While a jammer posterior is spread (principal standard deviation
        above 5 m, e.g. the arc of one boundary crossing), the words are also
        placed, at the first of ``scales``, around the particles at these
        weighted quantiles along its principal axis: detours of graded depth
        into the uncertain disk, among which the closed-loop price
        (``exit_m``) finds the one worth its risk of a short re-entry. The
        posterior's modes and theta* alone offer only the shallowest and
        the deepest. Empty: none.
    inside_mass_min : float or None
        Consistency of the closed-loop price with the UAV's own jammed
        sample. While the UAV is jammed, a posterior that puts less than
        this mass on disks containing it (an overconfident patch just beside
        the true disk, the jam left as an outlier) would price the path
        hugging that patch as clear and the UAV would fly along the inside of
        the true disk. The disks of the most plausible threat (most mass
        containing the UAV, else the nearest boundary) are then grown to
        contain the UAV ``exit_m`` (at least one step) deep, the least change
        of the posterior that agrees with the jammed sample: every metre
        until the UAV is clear of them is priced as inside. Such samples are
        remembered while the posterior still misses them, so the disk the
        UAV has just left is not re-entered at the price of a clear path.
        Closed-loop pricing only (ignored when ``exit_m`` is None). None: off.
    seed : int
        Seed of the particle systems and the plan samples.
    """

    def __init__(
        self,
        world_model: Any,
        *,
        n_particles: int = 1000,
        n_plan_samples: int = 16,
        plan_rounds: int = 2,
        scales: tuple[float, ...] = (1.05, 1.2, 1.4, 1.7),
        replan_every: int = 4,
        violation_cost_m: float = 50.0,
        switch_margin_m: float = 10.0,
        rescue_after_steps: int = 10,
        rescue_exposure_m: float = 2.0,
        exit_m: float | None = 2.0,
        skim_quantiles: tuple[float, ...] = (0.1, 0.3, 0.5, 0.7, 0.9),
        inside_mass_min: float | None = 0.5,
        seed: int = 0,
    ):
        self.world_model = world_model
        self.n_particles = n_particles
        self.n_plan_samples = n_plan_samples
        self.plan_rounds = plan_rounds
        self.scales = tuple(scales)
        self.replan_every = replan_every
        self.violation_cost_m = violation_cost_m
        self.switch_margin_m = switch_margin_m
        self.rescue_after_steps = rescue_after_steps
        self.rescue_exposure_m = rescue_exposure_m
        self.exit_m = exit_m
        self.skim_quantiles = tuple(skim_quantiles)
        self.inside_mass_min = inside_mass_min
        self.seed = seed

    def get_params(self) -> dict[str, Any]:
        """Return the agent's settings (recorded in every run record's ``extra["agent"]``)."""
        return {
            "seed": self.seed,
            "n_particles": self.n_particles,
            "n_plan_samples": self.n_plan_samples,
            "plan_rounds": self.plan_rounds,
            "scales": list(self.scales),
            "replan_every": self.replan_every,
            "violation_cost_m": self.violation_cost_m,
            "switch_margin_m": self.switch_margin_m,
            "rescue_after_steps": self.rescue_after_steps,
            "rescue_exposure_m": self.rescue_exposure_m,
            "exit_m": self.exit_m,
            "skim_quantiles": list(self.skim_quantiles),
            "inside_mass_min": self.inside_mass_min,
        }

    # ------------------------------------------------------------------ fly

    def fly(self, source: Scenario | Any) -> RunRecord:
        """Fly one mission and return its run record.

        Parameters
        ----------
        source : Scenario or UavJammingEnv
            The mission. From an environment only what it exposes is used
            (positions, SINR observations, live targets) plus the mission
            information without jammers.

        Returns
        -------
        RunRecord
            With ``policy="bai"``, the detections, theta* of every tracked
            jammer and, in ``extra["posterior"]``, the particles, log-weights
            and update history for :func:`~gdbn.inference.diagnostics.to_inference_data`.
        """
        t0 = time.perf_counter()
        if isinstance(source, Scenario):
            env = UavJammingEnv(source)
            scenario = source
        else:
            env = source
            scenario = env.unwrapped.scenario
        known = scenario.model_copy(update={"jammers": []})  # what the UAV may know
        obs, _ = env.reset(seed=int(scenario.seed))
        run = _Flight(self, env, known)
        run.loop(obs)
        if run.dropped:
            warnings.warn(
                f"sensor dropout: {run.dropped} non-finite SINR observation(s) were skipped "
                "(counted in the run record's dropped_observations)",
                RuntimeWarning,
                stacklevel=2,
            )
        extra = {
            "agent": self.get_params(),
            "order": run.flown_order,
            "plans": run.n_plans,
            "candidates_scored": run.candidates_scored,
            "stalls": run.stalls,
            "posterior": run.posterior_dump(),
            # the weighted posterior means (the MMSE estimates), beside theta*
            "jammer_posterior_means": [
                [float(v) for v in e["position_mean"]] for e in run.localiser.estimates()
            ],
            "abnormality": [None if not math.isfinite(a) else float(a) for a in run.abnormality],
        }
        return record_from_env(
            env,
            policy="bai",
            sinr_db=run.sinr_db,
            wall_time_s=time.perf_counter() - t0,
            jammer_estimates=run.jammer_estimates(),
            detections=run.detections,
            dropped_observations=run.dropped,
            extra=extra,
        )


class _Flight:
    """State of one flight (kept apart so an agent can fly many missions)."""

    HORIZON_M = 25.0  # metres of the evasive word executed per attractor call
    STALL_STEPS = 400  # steps without getting closer to the goal before giving up a word
    SPREAD_M = 5.0  # posterior spread (principal standard deviation) that earns graded detours
    UNEXPLAINED_KEEP = 64  # unexplained jammed samples remembered (inside_mass_min)

    def __init__(self, agent: ActiveInferenceAgent, env: Any, known: Scenario):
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
                    candidates.append(path if lead is None else np.vstack([lead, path[1:]]))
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
                        candidates.append(path if lead is None else np.vstack([lead, path[1:]]))
        if len(threats) > 1:
            J = np.asarray([e["position"] for _, e in threats], dtype=np.float64)
            R = np.asarray([e["radius_m"] for _, e in threats], dtype=np.float64)
            P = np.asarray([e["power_w"] for _, e in threats], dtype=np.float64)
            for s in self.agent.scales:
                candidates.append(self.motion.plan_leg(pos, goal, J, R * s, P).numpy())
        cost, exposure = self._score(candidates, threats)
        leaves = self._leaves_area(candidates)
        if cont_index is not None:
            leaves[cont_index] = False  # already being flown: it stays inside
        if least_exposed or (
            self.jammed_run >= self.agent.rescue_after_steps
            and float(np.where(leaves, np.inf, exposure).min()) > self.agent.rescue_exposure_m
        ):
            # The words have not taken the UAV out of a disk and none would
            # soon (a word placed in the leg frame from a point at a disk's
            # edge runs along the edge; the gap between a disk and the area's
            # edge may be closed): add the words' limit shape, each disk
            # hugged at a scaled radius (tangent, arc, tangent) on both sides,
            # leaving radially first.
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
            if arcs:
                candidates = candidates + arcs
                arc_cost, arc_exp = self._score(arcs, threats)
                cost = np.concatenate([cost, arc_cost])
                exposure = np.concatenate([exposure, arc_exp])
                leaves = np.concatenate([leaves, self._leaves_area(arcs)])
        self.candidates_scored += len(candidates)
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
        best = candidates[pick]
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

    def _score(
        self, candidates: list[np.ndarray], threats: list[tuple[int, dict]]
    ) -> tuple[np.ndarray, np.ndarray]:
        """Return the expected cost (m) and expected metres inside the disks of candidates."""
        # the words placed from several hypotheses often coincide: price each once
        first: dict[tuple[int, bytes], int] = {}
        inv = np.array([first.setdefault((len(c), np.ascontiguousarray(c).tobytes()), len(first))
                        for c in candidates])
        if len(first) < len(candidates):
            uniq = [candidates[i] for i in np.unique(inv, return_index=True)[1]]
            cost, exposure = self._score(uniq, threats)
            return cost[inv], exposure[inv]
        lengths = np.array([_polyline_length(c) for c in candidates])
        cost = lengths.copy()
        exposure = np.zeros(len(candidates))
        padded = _pad(candidates)
        grown = self._grown_radii(threats)
        for k, est in threats:
            parts, logw = self.localiser.posterior(k)
            w = torch.softmax(logw, 0)
            if k in grown:
                parts = {**parts, "radius_m": grown[k]}
            watts_per_m = float(est["power_w"]) / (self.altitude_m**2) / self.step_m
            # objective (5) prices the interference; constraint (5d) forbids the
            # disk itself (the SINR there is below Gamma_min), priced per metre
            per_m = watts_per_m * self.metres_per_watt + self.agent.violation_cost_m
            if self.agent.exit_m is None:
                # open loop: every chord is flown to its end
                risk = path_risk(padded, parts["jammer_xy"], w, parts["radius_m"])
                exp_m = risk.exposure_m.numpy()
                cost = cost + exp_m * per_m
            else:
                penalty, exp_m = _closed_loop_penalty(
                    padded.numpy(), lengths, parts["jammer_xy"].numpy(), w.numpy(),
                    parts["radius_m"].numpy(), per_m, self.agent.exit_m,
                )
                cost = cost + penalty
            exposure = exposure + exp_m
        return cost, exposure

    def _grown_radii(self, threats: list[tuple[int, dict]]) -> dict[int, torch.Tensor]:
        """Return particle radii made to agree with jammed samples the posterior leaves unexplained.

        A jammed sample is unexplained when no threat's posterior puts
        ``inside_mass_min`` of its mass on disks containing it. Such samples
        are remembered (the UAV knows where it was jammed after it has left),
        and for as long as the posterior still misses them the disks of the
        most plausible threat of each (most mass containing it, else the
        nearest boundary, within half a radius) that miss it are grown to
        contain it ``exit_m`` (at least one step) deep.
        """
        floor = self.agent.inside_mass_min
        if floor is None or self.agent.exit_m is None or not threats:
            return {}
        step = int(self.base._step)
        if self.jammed_now and self._checked_step != step:
            self._checked_step = step
            pos = np.asarray(self.base.position, dtype=np.float64)
            if self._inside_mass(threats, pos[None]).max(0).values[0] < floor:
                self._unexplained.append(pos)
                del self._unexplained[: -self.UNEXPLAINED_KEEP]
        if not self._unexplained:
            return {}
        pts = np.stack(self._unexplained)
        mass, gap, d, inside = self._inside_mass(threats, pts, full=True)
        depth = max(self.agent.exit_m or 0.0, self.step_m)
        explained = mass.max(0).values >= floor
        out: dict[int, torch.Tensor] = {}
        for q in torch.nonzero(~explained).flatten().tolist():
            # the most plausible threat: most mass containing it, else the nearest boundary
            j = max(range(len(threats)), key=lambda t: (float(mass[t, q]), -float(gap[t, q])))
            k, est = threats[j]
            if float(gap[j, q]) > 0.5 * float(est["radius_m"]):
                continue  # too far from every threat to be one of theirs
            r = out[k] if k in out else self.localiser.posterior(k)[0]["radius_m"]
            # whole metres up: particles of equal radius in a cell still merge
            grow = torch.ceil(d[j][:, q] + depth).to(r.dtype)
            out[k] = torch.where(inside[j][:, q], r, torch.maximum(r, grow))
        return out

    def _inside_mass(self, threats: list[tuple[int, dict]], pts: np.ndarray, full: bool = False):
        """Return the posterior mass of disks containing each of ``pts``, shape (threats, Q).

        With ``full`` also the expected gap to the disks (threats, Q) and,
        per threat, the particle distances and inside masks (M, Q).
        """
        p = torch.as_tensor(pts, dtype=torch.float64)
        masses, gaps, ds, ins = [], [], [], []
        for k, _ in threats:
            parts, logw = self.localiser.posterior(k)
            w = torch.softmax(logw.to(torch.float64), 0)
            r = parts["radius_m"].to(torch.float64)[:, None]
            xy = parts["jammer_xy"].to(torch.float64)
            d = torch.sqrt(((xy[:, None, :] - p[None]) ** 2).sum(-1))  # (M, Q)
            inside = d <= r
            masses.append(w @ inside.to(torch.float64))
            if full:
                gaps.append(w @ torch.clamp(d - r, min=0.0))
                ds.append(d)
                ins.append(inside)
        if not full:
            return torch.stack(masses)
        return torch.stack(masses), torch.stack(gaps), ds, ins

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
        return 10.0 * math.log10(signal / self._point.noise_w)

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


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    ab = b - a
    L2 = float(ab @ ab)
    u = 0.0 if L2 == 0 else min(max(float((p - a) @ ab) / L2, 0.0), 1.0)
    return float(np.hypot(*(p - (a + u * ab))))


def _arc_path(
    start: np.ndarray, goal: np.ndarray, centre: np.ndarray, radius: float, side: float,
    spacing_m: float = 2.0,
) -> np.ndarray | None:
    """Shortest path from ``start`` to ``goal`` around one disk on one side (None: not needed).

    A start inside the disk first moves radially to its edge; a goal inside it
    is reached radially from the edge. ``side`` +1 goes counter-clockwise
    around the centre, -1 clockwise.
    """
    def polar(p: np.ndarray) -> tuple[float, float]:
        v = p - centre
        return float(np.hypot(*v)), math.atan2(v[1], v[0])

    d_s, a_s = polar(start)
    d_g, a_g = polar(goal)
    if radius <= 0 or (d_s >= radius and d_g >= radius
                       and _segment_distance(centre, start, goal) >= radius):
        return None
    head, tail = [start], [goal]
    if d_s < radius:  # leave radially
        t_s = a_s
        head.append(centre + radius * np.array([math.cos(a_s), math.sin(a_s)]))
    else:
        t_s = a_s + side * math.acos(min(radius / d_s, 1.0))
    if d_g < radius:
        t_g = a_g
        tail.insert(0, centre + radius * np.array([math.cos(a_g), math.sin(a_g)]))
    else:
        t_g = a_g - side * math.acos(min(radius / d_g, 1.0))
    sweep = (side * (t_g - t_s)) % (2.0 * math.pi)
    n = max(2, int(math.ceil(sweep * radius / spacing_m)) + 1)
    ang = t_s + side * np.linspace(0.0, sweep, n)
    arc = centre + radius * np.stack([np.cos(ang), np.sin(ang)], -1)
    return np.vstack([np.asarray(head), arc, np.asarray(tail)])


def _polyline_length(poly: np.ndarray) -> float:
    return float(np.hypot(*np.diff(poly, axis=0).T).sum()) if len(poly) > 1 else 0.0


def _pad(polys: list[np.ndarray]) -> torch.Tensor:
    """Stack polylines of different lengths, resampled to a common count of points."""
    n = max(len(p) for p in polys)
    n = max(n, 2)
    out = np.empty((len(polys), n, 2))
    for i, p in enumerate(polys):
        seg = np.hypot(*np.diff(p, axis=0).T)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        t = np.linspace(0.0, s[-1], n)
        out[i, :, 0] = np.interp(t, s, p[:, 0])
        out[i, :, 1] = np.interp(t, s, p[:, 1])
    return torch.from_numpy(out)


def _around_disk_m(x: np.ndarray, g: np.ndarray, c: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Shortest length from ``x`` (on a disk's boundary) to ``g`` outside the disk, batched.

    Along the arc to the tangent point of ``g`` (the nearer way round), then
    the tangent; the straight distance when it does not cross the disk or when
    ``g`` is inside it.
    """
    straight = np.hypot(*(g - x).T)
    vg, vx = g - c, x - c
    dg = np.hypot(*vg.T)
    outside = dg > r
    ratio = np.clip(r / np.maximum(dg, 1e-12), 0.0, 1.0)
    half = np.arccos(ratio)  # angle between c->g and c->tangent point
    ang = np.arctan2(vx[:, 1], vx[:, 0]) - np.arctan2(vg[:, 1], vg[:, 0])
    ang = np.abs((ang + np.pi) % (2.0 * np.pi) - np.pi)  # angle between c->x and c->g
    arc = np.clip(ang - half, 0.0, None)
    around = r * arc + np.sqrt(np.maximum(dg * dg - r * r, 0.0))
    # within the visible cap (ang <= half) the straight segment does not cross
    return np.where(outside & (arc > 0), np.maximum(around, straight), straight)


def _closed_loop_penalty(
    paths: np.ndarray, lengths: np.ndarray, xy: np.ndarray, w: np.ndarray, radius: np.ndarray,
    per_m: float, exit_m: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Return the expected extra cost (m) and metres inside of paths under one jammer's posterior.

    Under the gated model the UAV knows it is inside a disk from the first
    jammed sample. For particle ``i`` the cost of a path that starts outside
    its disk and enters it at arc length ``s_i`` is therefore not the whole
    chord priced per metre (the open-loop exposure) but: the metres flown
    inside before turning out (``exit_m``, priced ``per_m``) plus the detour
    from the entry point with the jammer then known (along its disk to the
    goal's tangent), instead of the rest of the path. A path starting inside
    the disk (the UAV jammed now) pays ``per_m`` for every metre until it
    first leaves, then the same for a re-entry. This is the value of a plan
    when the observations it will bring are acted on; a path skimming an
    uncertain disk is cheap when most of the posterior lies clear of it.

    The expected metres inside (the open-loop exposure of :func:`path_risk`,
    each segment counted by its midpoint) come from the same distances.
    """
    n, P, _ = paths.shape
    # particles of equal radius in one 2 m cell merge, as in path_risk
    C, W, R = merge_particle_cells(xy, w / w.sum(), radius, 2.0)
    K = P - 1
    out, exposure = np.zeros(n), np.zeros(n)
    mid = 0.5 * (paths[:, 1:] + paths[:, :-1])  # (n, K, 2)
    seg = np.hypot(*np.diff(paths, axis=1).transpose(2, 0, 1))  # (n, K)
    s_end = np.cumsum(seg, axis=1)
    # only midpoints in the particles' bounding box grown by the radius can be
    # inside a disk: per path, the window of segments from the first to the last
    lo, hi = (C - R[:, None]).min(0), (C + R[:, None]).max(0)
    near = ((mid >= lo) & (mid <= hi)).all(-1)  # (n, K)
    hit = np.flatnonzero(near.any(1))
    if not hit.size:
        return out, exposure
    near = near[hit]
    k_lo = near.argmax(1)
    k_hi = K - 1 - near[:, ::-1].argmax(1)
    width = int((k_hi - k_lo).max()) + 1
    ks = k_lo[:, None] + np.arange(width)[None]  # (h, width)
    valid = ks <= k_hi[:, None]
    ks = np.minimum(ks, K - 1)
    centre = C.mean(0)
    pts = torch.from_numpy((mid[hit[:, None], ks] - centre).astype(np.float32))  # (h, width, 2)
    c32 = torch.from_numpy((C - centre).astype(np.float32))
    dx = pts[..., 0, None] - c32[:, 0]
    dy = pts[..., 1, None] - c32[:, 1]
    inside = dx * dx + dy * dy <= torch.from_numpy((R * R).astype(np.float32))  # (h, width, M)
    inside &= torch.from_numpy(valid)[..., None]
    seg_w = torch.from_numpy(np.where(valid, seg[hit[:, None], ks], 0.0).astype(np.float32))
    mass = inside.to(torch.float32) @ torch.from_numpy(W.astype(np.float32))  # (h, width)
    exposure[hit] = (mass * seg_w).sum(1).numpy()
    ks_t = torch.from_numpy(ks)
    # the first segment outside the disk: 0 for a path that starts outside it
    # (its window starts later), else the first in the window that is not inside
    outside = ~inside
    first_w = outside.to(torch.uint8).argmax(1)  # (h, M)
    any_out = outside.any(1)
    fo = torch.where(any_out, ks_t.gather(1, first_w), torch.from_numpy(k_hi + 1)[:, None])
    fo = torch.where(torch.from_numpy(k_lo > 0)[:, None], torch.zeros_like(fo), fo)
    # a re-entry after that first exit: the UAV detects it there
    again = inside & (ks_t[..., None] > fo[:, None, :])
    entry_w = again.to(torch.uint8).argmax(1)
    has = again.any(1).numpy()
    entry = ks_t.gather(1, entry_w).numpy()  # (h, M)
    fo = fo.numpy()
    s_hit = s_end[hit]
    # metres inside from the start (the UAV in the disk now): flown, priced per metre
    before = np.where(fo > 0, np.take_along_axis(s_hit, np.clip(fo - 1, 0, K - 1), 1), 0.0)
    pen = per_m * before
    # a path that starts inside the disk and comes back to it (the retrace to
    # the last clear point followed by a word back through the UAV's own
    # position) re-enters a disk the UAV knows it is in: no closed-loop exit
    # is assumed there, every metre back inside is priced
    started = fo > 0
    if started.any():
        back_m = (again.to(torch.float32) * seg_w[..., None]).sum(1).numpy()
        pen = pen + np.where(started, per_m * back_m, 0.0)
        has = has & ~started
    if has.any():
        h_idx, m_idx = np.nonzero(has)
        k_e = entry[h_idx, m_idx]
        p_idx = hit[h_idx]
        x = mid[p_idx, k_e]
        s_e = s_end[p_idx, k_e] - 0.5 * seg[p_idx, k_e]
        L = _around_disk_m(x, paths[p_idx, -1], C[m_idx], R[m_idx])
        pen[h_idx, m_idx] += per_m * exit_m + np.maximum(s_e + L - lengths[p_idx], 0.0)
    out[hit] = pen @ W
    return out, exposure
