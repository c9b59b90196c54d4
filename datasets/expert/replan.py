"""The expert of dynamic missions: problem (5) solved again at every target event.

This module owns the demonstration of a mission whose targets appear or
vanish (:func:`dynamic_demonstration`), flown step by step in the
environment's time convention (point ``t`` of the path is the UAV's position
at step ``t``), and the open eq. (7) tour from the UAV's current position
through the live targets back home (:func:`open_tour`). The static expert is
:mod:`gdbn.datasets.expert.planner`'s; missions without target events never
come here, so their demonstrations are exactly what they always were.

What the expert knows, and when (docs/design.md, "Worlds"):

- **Targets.** Exactly what a scenario shows at that moment, as the
  environment's ``live`` observation does: the targets live now and not yet
  visited. It does not know where or when a target will appear, nor when a
  live one will vanish (so it plans no deadlines). Because the mission is not
  over while targets are still to appear (the environment's termination
  rule), a UAV back home with nothing live hovers there until the next
  appearance.
- **Events.** At step 0 it flies the static expert's tour. At every step at
  which a target appears, or a not-yet-visited target vanishes, it solves
  problem (5) again from its current position: the H0 order by the eq. (7)
  tour over the live unvisited targets and home (:func:`open_tour`); under
  H1 that order is flown with evasive legs, as the paper prescribes for the
  static mission. Visits follow the environment's rule (within one
  ``step_m`` of a step position), so a target passed on the way counts as
  visited and is dropped from the plan.
- **Jammers.** As the static expert: full knowledge, every jammer taken as
  active. A moving jammer is known through the scenario's motion: each
  (re-)plan places the jammers where that motion puts them at the plan's
  step (at step 0, where the static expert puts them), and the legs of the
  plan are planned around those positions. A space-time planner that follows
  the jammers along a leg is beyond problem (5), whose legs are static; the
  re-plan keeps the picture at most one event old.
"""

from __future__ import annotations

import math

import numpy as np

from gdbn.datasets.expert.demonstration import Demonstration, _Leg, flown_fields
from gdbn.datasets.expert.knowledge import KnowledgeEntry, target_events, target_outcomes
from gdbn.datasets.expert.polyline import _polyline_length, resample_polyline
from gdbn.datasets.tour import distance_matrix, solve_tour

__all__ = ["dynamic_demonstration", "open_tour"]

# A position this close to home is home (the environment's rounding tolerance).
_AT_HOME_M = 1e-9


def open_tour(position_xy, home_xy, targets_xy) -> np.ndarray:
    """Eq. (7) order of a path from ``position_xy`` through every target, ending at home.

    At home this is the closed tour of :func:`~gdbn.datasets.tour.solve_tour`.
    Elsewhere the open path is solved by the same solver on the tour that
    joins the position to home through a dummy node (zero cost to both, a
    prohibitive cost to every target), the standard reduction of a
    fixed-ends Hamiltonian path to a tour; horizontal distances, as the H0
    tour.

    Parameters
    ----------
    position_xy, home_xy : array_like of shape (2,)
    targets_xy : array_like of shape (M, 2)

    Returns
    -------
    ndarray of shape (M,), int64
        Indices into ``targets_xy`` in visiting order.
    """
    pos = np.asarray(position_xy, dtype=np.float64).reshape(2)
    home = np.asarray(home_xy, dtype=np.float64).reshape(2)
    pts = np.asarray(targets_xy, dtype=np.float64).reshape(-1, 2)
    if not (np.isfinite(pos).all() and np.isfinite(home).all() and np.isfinite(pts).all()):
        raise ValueError("open_tour: expected finite coordinates, got non-finite values")
    m = len(pts)
    if m == 0:
        return np.zeros(0, dtype=np.int64)
    if math.hypot(*(pos - home)) <= _AT_HOME_M:
        return solve_tour(distance_matrix(np.vstack([home, pts])))[1:] - 1
    # nodes: 0 = position, 1 = dummy, 2 = home, 3.. = targets
    cost = distance_matrix(np.vstack([pos, pos, home, pts]))
    big = 2.0 * (cost.sum() + 1.0)  # more than any tour without it: never chosen
    cost[1, :] = cost[:, 1] = big
    cost[1, 1] = cost[0, 1] = cost[1, 0] = cost[1, 2] = cost[2, 1] = 0.0
    tour = solve_tour(cost).tolist()
    if tour[1] == 1 and tour[2] == 2:
        seq = tour[3:][::-1]
    elif tour[-1] == 1 and tour[-2] == 2:
        seq = tour[1:-2]
    else:  # pragma: no cover - the local search never adds a prohibitive edge
        raise RuntimeError(f"open_tour: the dummy node left its place in {tour}")
    return np.asarray(seq, dtype=np.int64) - 3


def _polyline_between(poly: np.ndarray, s0: float, s1: float, p0, p1) -> np.ndarray:
    """Return the part of ``poly`` between arc lengths ``s0`` and ``s1`` (points ``p0``, ``p1``)."""
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(poly, axis=0).T))])
    inner = poly[(cum > s0) & (cum < s1)]
    return np.vstack([np.asarray(p0)[None], inner, np.asarray(p1)[None]])


class _DynamicFlight:
    """One dynamic demonstration, flown step by step (see the module docstring).

    Legs follow the static demonstration's convention: leg k runs from node
    ``order[k]`` to node ``order[k + 1]`` (the last one home), whatever
    re-plans bent it on the way; a hover at home belongs to the leg that
    then leaves home. Each leg is assembled from the pieces flown.
    """

    def __init__(self, planner, hypothesis: int):
        self.planner, self.h = planner, hypothesis
        self.step_m = planner.step_m
        # the environment's default visit radius and its rounding tolerance
        self.r_visit = planner.step_m + 1e-9
        self.home = planner.nodes_xy[0].copy()
        self.targets_xy = planner.nodes_xy[1:]
        self.appear, self.vanish = target_events(planner.scenario)
        self.appear_steps = sorted({int(a) for a in self.appear if a > 0})
        self.visited = np.zeros(len(self.targets_xy), dtype=bool)
        self.visit_order: list[int] = []
        self.t, self.pos = 0, self.home.copy()
        self.points, self.leg_of, self.jam_of, self.target_at = [self.home.copy()], [0], [-1], [-1]
        self.order = [0]
        self.pieces: list[list[_Leg]] = [[]]  # per leg, the pieces flown
        self.knowledge: list[KnowledgeEntry] = []
        self.moving = any(j.velocity_mps != (0.0, 0.0) for j in planner.scenario.jammers)
        self.leg_planner = planner

    # ------------------------------------------------------------ bookkeeping

    def live(self) -> np.ndarray:
        t = self.t
        return np.flatnonzero((self.appear <= t) & (t < self.vanish) & ~self.visited)

    def close_leg(self, node: int) -> None:
        self.order.append(int(node))
        self.pieces.append([])

    def check_visits(self) -> None:
        idx = self.live()
        d = np.hypot(*(self.targets_xy[idx] - self.pos).T)
        for i in idx[d <= self.r_visit][np.argsort(d[d <= self.r_visit], kind="stable")]:
            self.visited[i] = True
            self.visit_order.append(int(i))
            if self.target_at[-1] < 0:
                self.target_at[-1] = int(i)
            self.close_leg(int(i) + 1)

    def advance(self, point: np.ndarray, jammer: int) -> list[tuple[str, int]]:
        """Move to the next step's point; return the target events of that step."""
        self.t += 1
        self.pos = np.asarray(point, dtype=np.float64).copy()
        self.points.append(self.pos.copy())
        self.leg_of.append(len(self.order) - 1)  # an arrival point belongs to its leg
        self.jam_of.append(jammer)
        self.target_at.append(-1)
        t = self.t
        events = [("appear", int(i)) for i in np.flatnonzero(self.appear == t)]
        events += [("vanish", int(i)) for i in np.flatnonzero((self.vanish == t) & ~self.visited)]
        self.check_visits()
        return events

    def plan(self, events) -> list[int]:
        """Solve the mission again at the current step; log what was known."""
        live = self.live()
        if self.t == 0:
            order = [int(n) - 1 for n in self.planner.tour(0)[1:]]
            order = [i for i in order if not self.visited[i]]
        else:
            order = live[open_tour(self.pos, self.home, self.targets_xy[live])].tolist()
            if self.moving:
                self.leg_planner = self.planner.planner_at_step(self.t)
        self.knowledge.append(KnowledgeEntry(
            step=self.t, events=tuple(events), position=(float(self.pos[0]), float(self.pos[1])),
            live=tuple(int(i) for i in live), plan=tuple(order),
        ))
        return order

    # ------------------------------------------------------------------ flying

    def fly_leg(self, goal: np.ndarray) -> list[tuple[str, int]]:
        """Fly to ``goal`` (evasively under H1); stop early at a target event."""
        a = self.pos.copy()
        lp = self.leg_planner
        leg = _Leg(np.array([a, goal]), False, ()) if self.h == 0 else lp._plan_leg(a, goal)
        pts = resample_polyline(leg.poly, self.step_m)[1:]
        jam = np.full(len(pts), -1, dtype=np.int64)
        if leg.evasive and leg.jammers:
            cand = np.array(leg.jammers)
            d = np.hypot(*(pts[:, None, :] - lp.field.jammer_xy[cand]).transpose(2, 0, 1))
            jam = cand[np.argmin(d, axis=1)]
        total = _polyline_length(leg.poly)
        s0, p0 = 0.0, a  # the part of this piece not yet given to a leg starts here
        for n, point in enumerate(pts):
            s = total if n == len(pts) - 1 else (n + 1) * self.step_m
            n_legs = len(self.order)
            events = self.advance(point, int(jam[n]))
            if len(self.order) > n_legs or events or n == len(pts) - 1:
                piece = leg._replace(poly=_polyline_between(leg.poly, s0, s, p0, self.pos))
                self.pieces[n_legs - 1].append(piece)
                s0, p0 = s, self.pos.copy()
            if events:
                return events
        return []

    def hold(self) -> list[tuple[str, int]]:
        """Hover at home until the next appearance (the mission is not over yet)."""
        last = self.pieces[-1][-1] if self.pieces[-1] else None
        if last is not None and len(last.poly) > 1:
            self.close_leg(0)  # the leg home ends here; the hover starts the next one
        nxt = next(a for a in self.appear_steps if a > self.t)
        self.pieces[-1].append(_Leg(self.pos[None].copy(), False, ()))
        while True:
            events = self.advance(self.pos, -1)
            if events or self.t >= nxt:
                return events

    def run(self) -> Demonstration:
        self.check_visits()
        queue = self.plan([("start", None)])
        while True:
            queue = [i for i in queue if not self.visited[i]]
            if queue:
                events = self.fly_leg(self.targets_xy[queue[0]])
                if not events and not self.visited[queue[0]]:
                    queue.pop(0)  # never happens (a leg ends on its target); no endless loop
            elif math.hypot(*(self.pos - self.home)) > _AT_HOME_M:
                events = self.fly_leg(self.home)
            elif self.appear_steps and self.t < self.appear_steps[-1]:
                events = self.hold()
            else:
                return self.demonstration()
            if events:
                queue = self.plan(events)

    def legs(self) -> list[_Leg]:
        """Assemble each leg's waypoints, evasion flag and jammers from its pieces."""
        legs = []
        for k, pieces in enumerate(self.pieces):
            if not pieces:  # two targets visited at one step: a leg of no points
                node = self.order[k]
                xy = self.home if node == 0 else self.targets_xy[node - 1]
                legs.append(_Leg(xy[None].copy(), False, ()))
                continue
            polys = [pieces[0].poly] + [pc.poly[1:] for pc in pieces[1:]]
            jammers = sorted({j for pc in pieces for j in pc.jammers})
            legs.append(_Leg(np.vstack(polys), any(pc.evasive for pc in pieces), tuple(jammers)))
        return legs

    def demonstration(self) -> Demonstration:
        p, h = self.planner, self.h
        path = np.array(self.points)
        length = float(sum(_polyline_length(pc.poly) for ps in self.pieces for pc in ps))
        vanished, unreachable = target_outcomes(p.scenario, path, self.visit_order)
        return Demonstration(
            hypothesis=h,
            order=np.array(self.order, dtype=np.int64),
            tour=p.tour(h),
            leg=np.array(self.leg_of, dtype=np.int64),
            leg_jammer=np.array(self.jam_of, dtype=np.int64),
            target_at=np.array(self.target_at, dtype=np.int64),
            **flown_fields(path, p._channel(h).evaluate(path), self.legs(), length,
                           p.scenario.channel.sinr_min_db, p.lambda_distance,
                           p.lambda_interference),
            knowledge=tuple(self.knowledge),
            vanished=vanished,
            unreachable=unreachable,
        )


def dynamic_demonstration(planner, hypothesis: int) -> Demonstration:
    """Fly the expert demonstration of a mission with target events.

    Parameters
    ----------
    planner : ExpertPlanner
        The mission's planner (its tour at step 0, its legs, its channels).
    hypothesis : int
        0: straight legs in the jammer-free world; 1: evasive legs in the
        true world.

    Returns
    -------
    Demonstration
        As the static one: leg k runs from node ``order[k]`` to node
        ``order[(k + 1) % len(order)]`` (``order`` may pass home, 0, when the
        UAV returned before a target appeared; a hover belongs to the leg
        that then leaves home); ``waypoints`` are each leg's flown polyline,
        re-plans included; ``knowledge`` is the log of (re-)plans.

    References
    ----------
    Problem (5), eq. (7); Section III-A.
    """
    return _DynamicFlight(planner, hypothesis).run()
