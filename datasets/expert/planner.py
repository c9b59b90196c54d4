"""The expert optimizer: demonstrations of problem (5) under H0 and H1 (Section III-A).

This module owns the expert that writes the demonstrations of datasets D0 and
D1. It sees the true jammers. Under H0 it solves the TSP of eq. (7) with
horizontal distances (2-opt and Or-opt from a nearest-neighbour start, see
:mod:`gdbn.datasets.tour`) and flies straight legs. Under H1 it records the
interference-aware tour of eq. (7) but, as the paper states ("under H1 the
region sequence is preserved"), flies the H0 region order, replacing every
leg that would be jammed by an evasive trajectory that minimises
``lambda_1 * length + lambda_2 * interference`` subject to the SINR floor
(5d) wherever that is feasible. The evasive leg is chosen among the
straight leg and the exact shortest paths around the jamming disks (grown by
a safety margin) computed on a tangent graph (bitangents between circles,
tangents from the leg ends, arcs along the circles); when all of them break
(5d) and either the disks leave no free path (gated model) or the SINR field
is smooth (physical model), a Dijkstra shortest path on a local grid of
per-cell costs (:mod:`scipy.sparse.csgraph`) followed by cost-aware string
pulling is tried too. Every path is resampled every ``step_m`` metres.

Modelling choices (documented here once):

- Edge cost under H0 is the horizontal distance. The paper's
  ``d_nm = sqrt(dx^2 + dy^2 + H^2)`` is not used: the UAV flies at constant
  altitude, so the vertical term would add a constant ``H`` per edge that
  is not flown and biases nothing but the cost's scale.
- The H1 edge cost is ``lambda_distance * d_nm + lambda_interference *
  sum_t sum_j I_j beta_j(t)`` over the ``step_m`` samples of the straight edge
  (the same samples :func:`resample_polyline` produces). As in the channel
  and the environment, the objective's interference is the interference the
  SINR feels: the disks' (eq. 6) under the gated model, every jammer's,
  everywhere, under the physical one (docs/design.md, "Decisions on the
  paper's loose ends").
- The eq. (7) tour is over the targets live at step 0 (``appear_step ==
  0``). On a mission whose targets appear or vanish, the demonstration
  re-plans at every such event from where the UAV is, over the live
  unvisited targets, and logs what it knew when
  (:mod:`gdbn.datasets.expert.replan`); ``replan=False`` keeps the step-0
  plan (targets that appear later are never visited). A mission without
  target events is flown exactly as the static expert always flew it. Node
  ids in ``order`` and ``tour`` stay the scenario's (0 = start, i =
  ``targets[i - 1]``).
- Jammers are taken at their step-0 positions and as always active (the
  default scenarios have static jammers active from step 0); a re-plan at
  step t takes moving jammers where the scenario's motion puts them at t.
  The recorded ``sinr_db`` and ``feasible`` are nevertheless measured with
  the full :class:`~gdbn.datasets.channel.Channel`, which moves and
  activates them.
- An endpoint (region) inside a jamming disk makes (5d) infeasible there: the
  leg leaves (or enters) that disk radially, the shortest exposure, and the
  demonstration is flagged ``feasible=False``.
"""


from __future__ import annotations

import math

import numpy as np

from gdbn.datasets import physics
from gdbn.datasets.expert.demonstration import Demonstration, _Leg, flown_fields
from gdbn.datasets.expert.grid import GridPlanner
from gdbn.datasets.expert.knowledge import (
    has_target_events,
    start_knowledge,
    target_outcomes,
    visited_targets,
)
from gdbn.datasets.expert.polyline import (
    _check_positive,
    _point_segment_distance,
    _polyline_length,
    resample_polyline,
)
from gdbn.datasets.expert.radio import _RadioField, _segment_interference
from gdbn.datasets.expert.replan import dynamic_demonstration
from gdbn.datasets.expert.tangent import _tangent_graph_path, tangent_graph
from gdbn.datasets.scenario import Scenario
from gdbn.datasets.tour import distance_matrix, mission_graph, solve_tour, tour_cost, two_opt

__all__ = ["ExpertPlanner", "expert_demonstrations"]


class ExpertPlanner:
    """The expert of Section III-A for one scenario, with full knowledge of the jammers.

    Parameters
    ----------
    scenario : Scenario
    grid_m : float
        Cell size of the local grid planner (physical jamming model, and the
        fallback when the jamming disks leave no free path).
    margin_m : float
        Safety margin added to every jamming radius when planning, so that
        resampled points never land inside a disk.
    arc_tol_m : float
        Largest distance between an arc around a disk and its chords.
    replan : bool
        Re-plan at target events (appear, vanish); ``False`` flies the
        step-0 plan only, as the expert did before dynamic missions.

    Notes
    -----
    Results are cached: :meth:`tour`, :meth:`edge_costs` and
    :meth:`demonstrate` compute once per hypothesis.
    """

    def __init__(
        self,
        scenario: Scenario,
        *,
        grid_m: float = 4.0,
        margin_m: float = 1.0,
        arc_tol_m: float = 0.02,
        replan: bool = True,
    ):
        if not isinstance(scenario, Scenario):
            raise ValueError(f"scenario: expected a Scenario, got {type(scenario).__name__}")
        self.scenario = scenario
        self.grid_m = _check_positive("grid_m", grid_m)
        if isinstance(margin_m, bool) or not (
            isinstance(margin_m, (int, float)) and math.isfinite(margin_m) and margin_m >= 0
        ):
            raise ValueError(f"margin_m: expected a finite number >= 0, got {margin_m!r}")
        self.margin_m = float(margin_m)
        self.arc_tol_m = _check_positive("arc_tol_m", arc_tol_m)
        if not isinstance(replan, (bool, np.bool_)):
            raise TypeError(f"replan: expected True or False, got {replan!r}")
        self.replan = bool(replan)
        if self.margin_m > 0 and self.arc_tol_m >= self.margin_m:
            raise ValueError(
                f"arc_tol_m: expected less than margin_m ({self.margin_m:g}), got {arc_tol_m!r}"
            )
        self.step_m = float(scenario.uav.step_m)
        self.lambda_distance = float(scenario.objective.lambda_distance)
        self.lambda_interference = float(scenario.objective.lambda_interference)
        self.nodes_xy = np.array(
            [scenario.start] + [t.position for t in scenario.targets], dtype=np.float64
        )
        self.live = np.array([True] + [t.appear_step == 0 for t in scenario.targets])
        self.area_m = np.asarray(scenario.area_m, dtype=np.float64)
        self.field = _RadioField(scenario)
        self.plan_field = _RadioField(scenario, radius_pad_m=self.margin_m)
        self.grid = GridPlanner(
            self.field,
            self.plan_field,
            lambda_distance=self.lambda_distance,
            lambda_interference=self.lambda_interference,
            step_m=self.step_m,
            grid_m=self.grid_m,
            area_m=self.area_m,
        )
        self._costs: dict[int, np.ndarray] = {}
        self._tours: dict[int, np.ndarray] = {}
        self._demos: dict[int, Demonstration] = {}
        self._forbidden: np.ndarray | None = None
        self._true_channel = None
        self._nominal_channel = None

    # ------------------------------------------------------------------ high level

    @staticmethod
    def _check_hypothesis(hypothesis: int) -> int:
        if isinstance(hypothesis, bool) or hypothesis not in (0, 1):
            raise ValueError(f"hypothesis: expected 0 or 1, got {hypothesis!r}")
        return int(hypothesis)

    def edge_costs(self, hypothesis: int) -> np.ndarray:
        """Edge costs c_nm of eq. (7) between all nodes (start and every target).

        Parameters
        ----------
        hypothesis : int
            0: horizontal distance. 1: ``lambda_distance * d_nm +
            lambda_interference * sum_t I(t)`` over the ``step_m`` samples of
            the straight edge, ``I`` the felt interference.

        Returns
        -------
        ndarray of shape (N + 1, N + 1)
            Symmetric, zero diagonal (the H1 samples run from the lower to
            the higher node id).

        References
        ----------
        Eq. (7).
        """
        h = self._check_hypothesis(hypothesis)
        if h in self._costs:
            return self._costs[h].copy()
        dist = distance_matrix(self.nodes_xy)
        if h == 0:
            cost = dist
        else:
            cost = self.lambda_distance * dist
            if self.field.n_jammers:
                i, j = np.triu_indices(len(self.nodes_xy), k=1)
                total = _segment_interference(
                    self.nodes_xy[i], self.nodes_xy[j], self.step_m, self.field
                )
                extra = np.zeros_like(cost)
                extra[i, j] = total
                extra[j, i] = total
                cost = cost + self.lambda_interference * extra
        self._costs[h] = cost
        return cost.copy()

    def tour(self, hypothesis: int) -> np.ndarray:
        """Solve the eq. (7) tour over the start and the targets live at step 0.

        2-opt with Or-opt moves from a nearest-neighbour start. Under H1 the
        search is also started from the H0 tour and the cheaper local optimum
        is kept, so the recorded H1 tour never costs more under H1 edge costs
        than the H0 order that is flown.

        Returns
        -------
        ndarray of shape (M + 1,)
            Node ids, starting at 0 (the closing edge back to 0 is implied).
        """
        h = self._check_hypothesis(hypothesis)
        if h in self._tours:
            return self._tours[h].copy()
        live = np.flatnonzero(self.live)
        cost = self.edge_costs(h)[np.ix_(live, live)]
        local = solve_tour(cost)
        if h == 1:
            pos = {int(n): k for k, n in enumerate(live)}
            seeded = two_opt(np.array([pos[int(n)] for n in self.tour(0)]), cost)
            if tour_cost(seeded, cost) < tour_cost(local, cost):
                local = seeded
        self._tours[h] = live[local]
        return self._tours[h].copy()

    def mission_graph(self, hypothesis: int):
        """Return the mission graph with this hypothesis's edge costs and tour.

        Returns
        -------
        networkx.Graph
            :func:`~gdbn.datasets.tour.mission_graph` with ``cost`` =
            :meth:`edge_costs` and the legs of :meth:`tour`.
        """
        h = self._check_hypothesis(hypothesis)
        return mission_graph(self.scenario, cost=self.edge_costs(h), order=self.tour(h))

    def tangent_graph(self, a_xy, b_xy):
        """Return the tangent graph of a leg around every margin-grown jamming disk.

        Parameters
        ----------
        a_xy, b_xy : array_like of shape (2,)
            The leg's ends, outside every grown disk.

        Returns
        -------
        networkx.MultiGraph
            :func:`~gdbn.datasets.expert.tangent.tangent_graph` of the leg among
            the jammers' disks grown by ``margin_m``, the graph
            :meth:`evasive_leg` searches; its shortest path is
            :func:`~gdbn.datasets.expert.tangent.shortest_tangent_path`.
        """
        f = self.plan_field
        return tangent_graph(a_xy, b_xy, f.jammer_xy, f.radius_m)

    def planner_at_step(self, step: int) -> ExpertPlanner:
        """Return the planner of this mission with the jammers where they are at ``step``.

        The scenario's jammer motion (``position + velocity_mps * step *
        step_duration_s``) places each jammer; static jammers give ``self``.

        Parameters
        ----------
        step : int
            Time step, >= 0.

        Returns
        -------
        ExpertPlanner
        """
        if isinstance(step, bool) or not isinstance(step, (int, np.integer)) or step < 0:
            raise ValueError(f"step: expected an integer >= 0, got {step!r}")
        sc = self.scenario
        if step == 0 or all(j.velocity_mps == (0.0, 0.0) for j in sc.jammers):
            return self
        t_s = int(step) * sc.step_duration_s
        jammers = [
            j.model_copy(update={"position": (j.position[0] + j.velocity_mps[0] * t_s,
                                              j.position[1] + j.velocity_mps[1] * t_s)})
            for j in sc.jammers
        ]
        return ExpertPlanner(
            sc.model_copy(update={"jammers": jammers}),
            grid_m=self.grid_m, margin_m=self.margin_m, arc_tol_m=self.arc_tol_m,
            replan=self.replan,
        )

    # ------------------------------------------------------------------ low level

    def _forbidden_disks(self) -> np.ndarray:
        """Jammers whose disk (5d) may forbid: SINR < Gamma_min somewhere inside.

        Conservative test: the weakest CBS signal in the disk (its point
        farthest from the CBS; the signal falls with horizontal distance under
        both LoS models) against the strongest interference (above the jammer).
        """
        if self._forbidden is None:
            f = self.field
            away = f.jammer_xy - f.bs_xy
            norm = np.hypot(away[:, 0], away[:, 1])
            away = np.where(norm[:, None] > 0, away / np.where(norm > 0, norm, 1.0)[:, None], 0.0)
            far = f.jammer_xy + f.radius_m[:, None] * away
            worst = physics.interference_w(f.jammer_power_w, f.altitude_m, f.exponent)
            self._forbidden = f.violation(f.signal_w(far), worst)
        return self._forbidden

    def _leaves_area(self, poly: np.ndarray) -> bool:
        """Whether a polyline's vertices leave the area (the env would clip the UAV back in)."""
        return bool(((poly < -1e-6) | (poly > self.area_m + 1e-6)).any())

    def _score(self, poly: np.ndarray) -> tuple[int, float]:
        """Score a leg: (number of (5d) violations, objective (5)) of its resampled points."""
        inter, viol = self.field.evaluate(resample_polyline(poly, self.step_m))
        cost = self.lambda_distance * _polyline_length(poly) + self.lambda_interference * float(
            inter.sum()
        )
        return int(viol.sum()), cost

    def _tangent_path(self, a: np.ndarray, b: np.ndarray, allowed: np.ndarray) -> np.ndarray | None:
        """Shortest path a -> b around the (margin-grown) disks of ``allowed`` jammers.

        Disks are added lazily: first those the straight segment cuts, then
        any the current path cuts, until the path is clear of all of them.
        An end inside a disk leaves it radially (the shortest exposure).
        """
        f = self.plan_field
        centers = f.jammer_xy[allowed]
        radii = f.radius_m[allowed].copy()
        true_r = self.field.radius_m[allowed]
        head, tail = [a], [b]
        keep = np.ones(len(radii), dtype=bool)
        da = np.hypot(*(a - centers).T)
        db = np.hypot(*(b - centers).T)
        keep &= ~((da < radii) & (db < radii))  # both ends in one disk: go straight through it
        exits = {}
        for end, dist, is_a in ((a, da, True), (b, db, False)):
            for k in np.flatnonzero(keep & (dist < radii)):
                if dist[k] > true_r[k]:
                    # inside the margin only: shrink the margin so the end sits on the circle
                    radii[k] = dist[k] * (1.0 - 1e-9)
                    continue
                other = b if is_a else a
                u = end - centers[k] if dist[k] > 1e-9 else other - centers[k]
                nu = math.hypot(*u)
                u = u / nu if nu > 0 else np.array([1.0, 0.0])
                exits[(k, is_a)] = centers[k] + radii[k] * (1.0 + 1e-9) * u
        for (k, is_a), e in exits.items():
            others = np.hypot(*(e - centers).T) < radii
            others[k] = False
            if (others & keep).any():
                keep[k] = False  # overlapping disks around an end: cross this one straight
                continue
            (head if is_a else tail).append(e)
        a2, b2 = head[-1], tail[-1]
        centers, radii = centers[keep], radii[keep]
        if len(radii) == 0:
            return np.array([*head, *tail[::-1]])
        active = _point_segment_distance(a2[None], b2[None], centers)[0] < radii - 1e-9
        poly = np.array([a2, b2])
        for _ in range(len(radii) + 1):
            if not active.any():
                break
            poly = _tangent_graph_path(a2, b2, centers[active], radii[active], self.arc_tol_m)
            if poly is None:
                return None
            rest = np.flatnonzero(~active)
            if rest.size == 0:
                break
            dist = _point_segment_distance(poly[:-1], poly[1:], centers[rest]).min(0)
            hit = rest[dist < radii[rest] - 2.0 * self.arc_tol_m]
            if hit.size == 0:
                break
            active[hit] = True
        return np.concatenate([np.array(head), poly[1:-1], np.array(tail[::-1])])

    def _grid_path(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Plan leg a -> b on the grid (see :class:`~gdbn.datasets.expert.grid.GridPlanner`)."""
        return self.grid.path(a, b)

    def _plan_leg(self, a: np.ndarray, b: np.ndarray) -> _Leg:
        f = self.field
        straight = np.array([a, b])
        if not f.n_jammers:
            return _Leg(straight, False, ())
        if f.gated:
            # Fast path: no sample can fall in a disk the segment misses, and outside
            # the disks the SINR is nominal, whose minimum on a segment is at the end
            # farthest from the CBS (the signal falls with horizontal distance).
            clear = (_point_segment_distance(a[None], b[None], f.jammer_xy)[0] > f.radius_m).all()
            if clear and not f.violation(f.signal_w(straight), np.zeros(2)).any():
                return _Leg(straight, False, ())
        pts = resample_polyline(straight, self.step_m)
        inter, viol = f.evaluate(pts)
        if not viol.any() and not inter.any():
            return _Leg(straight, False, ())
        inside = np.hypot(*(pts[:, None, :] - f.jammer_xy).transpose(2, 0, 1)) <= f.radius_m
        crossed = tuple(int(k) for k in np.flatnonzero(inside.any(0)))
        if not crossed:
            # physical model: the SINR floor fails outside every disk; name the loudest jammer
            crossed = (int(np.argmax(f.interference_w(pts, gated=False).sum(0))),)
        candidates = [straight]
        everyone = np.arange(f.n_jammers)
        forbidden = np.flatnonzero(self._forbidden_disks())
        subsets = [everyone]
        if f.gated and 0 < len(forbidden) < f.n_jammers:
            subsets.append(forbidden)  # cross the disks whose jammer leaves (5d) intact
        left_area = False
        for allowed in subsets:
            path = self._tangent_path(a, b, allowed)
            if path is not None and self._leaves_area(path):
                # a disk near the border: the tangent path's shortest side lies
                # outside the area; the grid (bounded by the area) finds the other
                left_area = True
            elif path is not None:
                candidates.append(path)
        scores = [self._score(p) for p in candidates]
        best = min(range(len(candidates)), key=lambda k: scores[k])
        if scores[best][0] > 0 and (not f.gated or len(candidates) == 1 or left_area):
            # Physical model (a smooth SINR field), or disks that separate the leg's
            # ends: the grid planner minimises violations first, the objective second.
            # (Under the gated model a tangent path whose only violations sit at an
            # end inside a disk is already the shortest exposure.)
            grid = self._grid_path(a, b)
            s = self._score(grid)
            if s < scores[best]:
                candidates.append(grid)
                scores.append(s)
                best = len(candidates) - 1
        if best == 0:
            return _Leg(straight, False, ())
        return _Leg(candidates[best], True, crossed)

    def evasive_leg(self, a_xy, b_xy) -> np.ndarray:
        """Plan the H1 trajectory of one leg, as a polyline before resampling.

        Minimises ``lambda_1 * length + lambda_2 * interference`` subject to
        SINR >= Gamma_min where a path satisfying it exists; otherwise the
        path with the fewest violating samples, then the least cost. A leg
        that is already clear stays straight.

        Parameters
        ----------
        a_xy, b_xy : array_like of shape (2,)

        Returns
        -------
        ndarray of shape (K, 2)
            Starts exactly at ``a_xy`` and ends exactly at ``b_xy``.

        References
        ----------
        Objective (5) with constraint (5d).
        """
        a = np.asarray(a_xy, dtype=np.float64)
        b = np.asarray(b_xy, dtype=np.float64)
        for name, p in (("a_xy", a), ("b_xy", b)):
            if p.shape != (2,) or not np.all(np.isfinite(p)):
                raise ValueError(f"{name}: expected 2 finite coordinates, got {p!r}")
        return self._plan_leg(a, b).poly.copy()

    def _channel(self, hypothesis: int = 1):
        # D0 holds demonstrations under nominal conditions (the paper's
        # "Dataset 1"): the H0 flight is measured in the jammer-free world.
        if hypothesis == 0:
            if self._nominal_channel is None:
                from gdbn.datasets.channel import Channel

                self._nominal_channel = Channel(self.scenario.model_copy(update={"jammers": []}))
            return self._nominal_channel
        if self._true_channel is None:
            from gdbn.datasets.channel import Channel

            self._true_channel = Channel(self.scenario)
        return self._true_channel

    def demonstrate(self, hypothesis: int) -> Demonstration:
        """Fly the expert demonstration under one hypothesis.

        Under H0 the H0 tour is flown with straight legs in the jammer-free
        (nominal) world, so its SINR is the nominal one and its interference
        zero; under H1 the same order is flown with evasive legs
        (:meth:`evasive_leg`) in the true, jammed world. On a mission whose
        targets appear or vanish (and ``replan``), problem (5) is solved
        again at every such event (:func:`~gdbn.datasets.expert.replan.dynamic_demonstration`).

        Returns
        -------
        Demonstration

        References
        ----------
        Section III-A; problem (5).
        """
        h = self._check_hypothesis(hypothesis)
        if h not in self._demos:
            if self.replan and has_target_events(self.scenario):
                self._demos[h] = dynamic_demonstration(self, h)
            else:
                self._demos[h] = self._static_demonstration(h)
        return self._demos[h]

    def _static_demonstration(self, h: int) -> Demonstration:
        """Fly the step-0 plan to the end (no re-plan)."""
        order = self.tour(0)
        n = len(order)
        legs = []
        for k in range(n):
            a = self.nodes_xy[order[k]]
            b = self.nodes_xy[order[(k + 1) % n]]
            legs.append(_Leg(np.array([a, b]), False, ()) if h == 0 else self._plan_leg(a, b))
        chunks, leg_ids, jam_ids, targets = [], [], [], []
        for k, lg in enumerate(legs):
            pts = resample_polyline(lg.poly, self.step_m)
            if k == 0:
                chunks.append(pts[:1])
                leg_ids.append(np.zeros(1, dtype=np.int64))
                jam_ids.append(np.full(1, -1, dtype=np.int64))
                targets.append(np.full(1, -1, dtype=np.int64))
            # A zero-length leg (two regions at one spot) still gets its arrival point.
            body = pts[1:] if len(pts) > 1 else pts
            chunks.append(body)
            leg_ids.append(np.full(len(body), k, dtype=np.int64))
            if lg.evasive and lg.jammers:
                cand = np.array(lg.jammers)
                d = np.hypot(*(body[:, None, :] - self.field.jammer_xy[cand]).transpose(2, 0, 1))
                jam_ids.append(cand[np.argmin(d, axis=1)].astype(np.int64))
            else:
                jam_ids.append(np.full(len(body), -1, dtype=np.int64))
            t = np.full(len(body), -1, dtype=np.int64)
            dest = int(order[(k + 1) % n])
            if dest != 0:
                t[-1] = dest - 1
            targets.append(t)
        if jam_ids and legs[0].evasive and legs[0].jammers:
            # the start point belongs to leg 0: label it like leg 0's first point
            jam_ids[0][0] = jam_ids[1][0]
        path = np.concatenate(chunks)
        length = float(sum(_polyline_length(lg.poly) for lg in legs))
        vanished = unreachable = ()
        if has_target_events(self.scenario):  # replan=False on a dynamic mission
            vanished, unreachable = target_outcomes(
                self.scenario, path, visited_targets(self.scenario, path)
            )
        return Demonstration(
            hypothesis=h,
            order=order,
            tour=self.tour(h),
            leg=np.concatenate(leg_ids),
            leg_jammer=np.concatenate(jam_ids),
            target_at=np.concatenate(targets),
            **flown_fields(path, self._channel(h).evaluate(path), legs, length,
                           self.scenario.channel.sinr_min_db, self.lambda_distance,
                           self.lambda_interference),
            knowledge=(start_knowledge(self.nodes_xy, self.live, order),),
            vanished=vanished,
            unreachable=unreachable,
        )


def expert_demonstrations(
    scenario: Scenario, **planner_kwargs
) -> tuple[Demonstration, Demonstration]:
    """Return the expert's H0 and H1 demonstrations of one scenario.

    Parameters
    ----------
    scenario : Scenario
    **planner_kwargs
        Passed to :class:`ExpertPlanner` (``grid_m``, ``margin_m``, ``arc_tol_m``).

    Returns
    -------
    (Demonstration, Demonstration)
        Under H0 and under H1.
    """
    planner = ExpertPlanner(scenario, **planner_kwargs)
    return planner.demonstrate(0), planner.demonstrate(1)
