"""The expert's records: one demonstration and one planned leg.

This module owns :class:`Demonstration`, what the expert writes for one
mission under one hypothesis (with its knowledge log: what it knew when),
and :class:`_Leg`, a planned leg before resampling.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from gdbn.datasets.expert.knowledge import KnowledgeEntry


class _Leg(NamedTuple):
    poly: np.ndarray  # (K, 2) waypoints before resampling
    evasive: bool
    jammers: tuple[int, ...]  # jammers whose disk the straight leg crosses


@dataclass(frozen=True, eq=False)
class Demonstration:
    """One expert demonstration L_k^(h) = (high-level order, low-level trajectory).

    Attributes
    ----------
    hypothesis : int
        0 (nominal, H0) or 1 (jammed, H1).
    order : ndarray of shape (M + 1,)
        Node order flown, starting at 0 (the start); ``M`` is the number of
        targets live at step 0 (``M = N`` in the default scenarios). Under
        H1 it is the H0 order, as the paper prescribes.
    tour : ndarray of shape (M + 1,)
        The eq. (7) tour under this hypothesis (for H0 equal to ``order``);
        under H1 it is recorded for reference, not flown.
    path_xy : ndarray of shape (T, 2)
        Points every ``step_m`` metres along the flown path, restarting at
        every region: each leg's last gap is shorter (``<= step_m``) so every
        region position appears exactly. Starts and ends at the start.
    leg : ndarray of shape (T,)
        Leg index k (from ``order[k]`` to ``order[(k + 1) % len(order)]``) of
        each point; a region's arrival point belongs to the leg that reaches
        it, ``path_xy[0]`` to leg 0.
    leg_jammer : ndarray of shape (T,)
        On evasive legs, the jammer nearest to the point among those whose
        disk the straight leg crosses (under the physical model, if it
        crosses none, the one whose interference along it is largest);
        -1 on nominal (straight) legs and under H0.
    target_at : ndarray of shape (T,)
        0-based index into ``scenario.targets`` of the region reached at this
        point, -1 elsewhere.
    feasible : bool
        Whether SINR >= Gamma_min held at every point (5d) in the scenario's
        world. Both demonstrations are measured with the scenario's true
        channel, jammers included, so an H0 demonstration whose straight legs
        cross a disk is flagged infeasible: the nominal plan is unsafe there.
    sinr_db : ndarray of shape (T,)
        True SINR of eq. (4) along the path (scenario's channel, point t at step t).
    interference_w : ndarray of shape (T,)
        Felt interference sum_j I_j beta_j per point.
    waypoints : tuple of ndarray of shape (K_k, 2)
        Per-leg polyline before resampling.
    leg_evasive : ndarray of shape (M + 1,)
        Whether each leg deviates from the straight segment.
    leg_jammers : tuple of tuple of int
        Per leg, the jammers whose disk the straight leg crosses (H1, evasive legs).
    length_m : float
        Flown path length (along the waypoint polylines).
    total_interference_w : float
        sum_t sum_j I_j beta_j over the points of ``path_xy``.
    objective : float
        ``lambda_1 * length_m + lambda_2 * total_interference_w``, objective (5),
        in the scenario's world.
    knowledge : tuple of KnowledgeEntry
        What the expert knew when: one entry per (re-)plan, the first at
        step 0. A mission without target events has that one entry.
    vanished : tuple of int
        Targets that vanished before the expert visited them (not misses).
    unreachable : tuple of int
        Those of ``vanished`` that appeared too late to reach (see
        :func:`~gdbn.datasets.expert.knowledge.target_outcomes`).

    Notes
    -----
    On a mission with target events (:mod:`gdbn.datasets.expert.replan`),
    ``order`` is the node sequence flown (it passes home, 0, if the UAV
    returned before a target appeared); leg k still runs from ``order[k]``
    to ``order[(k + 1) % len(order)]``, along the polyline its re-plans bent
    (``waypoints[k]``, a hover at home included), and ``target_at`` marks
    where each target was visited (the environment's rule).

    References
    ----------
    Section III-A (expert demonstration generation), eqs. (5) and (7).
    """

    hypothesis: int
    order: np.ndarray
    tour: np.ndarray
    path_xy: np.ndarray
    leg: np.ndarray
    leg_jammer: np.ndarray
    target_at: np.ndarray
    feasible: bool
    sinr_db: np.ndarray
    interference_w: np.ndarray
    waypoints: tuple[np.ndarray, ...]
    leg_evasive: np.ndarray
    leg_jammers: tuple[tuple[int, ...], ...]
    length_m: float
    total_interference_w: float
    objective: float
    knowledge: tuple[KnowledgeEntry, ...] = ()
    vanished: tuple[int, ...] = ()
    unreachable: tuple[int, ...] = ()

    @property
    def n_steps(self) -> int:
        """Number of points T."""
        return int(self.path_xy.shape[0])


def flown_fields(
    path_xy: np.ndarray, trace, legs: list[_Leg], length_m: float, sinr_min_db: float,
    lambda_distance: float, lambda_interference: float,
) -> dict:
    """Return the :class:`Demonstration` fields every expert flight derives from its path.

    Parameters
    ----------
    path_xy : ndarray of shape (T, 2)
        The flown path.
    trace : gdbn.datasets.channel.ChannelTrace
        The channel evaluated along ``path_xy``.
    legs : list of _Leg
        The flight's legs (waypoints, evasive flag, jammers avoided).
    length_m : float
        The path's length as the planner measured it.
    sinr_min_db, lambda_distance, lambda_interference : float
        Constraint (5d)'s floor and objective (5)'s weights.

    Returns
    -------
    dict
        ``path_xy``, ``feasible``, ``sinr_db``, ``interference_w``,
        ``waypoints``, ``leg_evasive``, ``leg_jammers``, ``length_m``,
        ``total_interference_w`` and ``objective``.
    """
    sinr_db = trace.sinr_db.numpy().astype(np.float64)
    felt = trace.effective_interference_w.numpy().astype(np.float64)
    total = float(felt.sum())
    return {
        "path_xy": path_xy,
        "feasible": bool(np.all(sinr_db >= sinr_min_db)),
        "sinr_db": sinr_db,
        "interference_w": felt,
        "waypoints": tuple(lg.poly for lg in legs),
        "leg_evasive": np.array([lg.evasive for lg in legs], dtype=bool),
        "leg_jammers": tuple(lg.jammers for lg in legs),
        "length_m": length_m,
        "total_interference_w": total,
        "objective": lambda_distance * length_m + lambda_interference * total,
    }
