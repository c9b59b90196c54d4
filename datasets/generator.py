"""Random scenarios that reproduce the paper's evaluation setup (Section IV-A).

This module owns the seeded generator of missions: a 1000 m x 1000 m area,
H = 200 m, N target regions placed uniformly, a CBS at 1 W, and J jammers of
50 m radius. The paper places jammers "with up to 30 m of positional jitter";
we read that as a jammer dropped on the nominal (H0) tour, at a uniform point
of a random leg, and displaced by up to 30 m, so that every jammer threatens
the mission (a jammer nobody flies near teaches nothing). Jammer types are
drawn from ``power_choices_w`` x ``radius_choices_m``.

It imports numpy only (not torch).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from gdbn.datasets.scenario import Scenario, parse_scenario
from gdbn.datasets.tour import distance_matrix, solve_tour

__all__ = ["DEFAULT_POWERS_W", "DEFAULT_RADII_M", "random_scenario", "sample_jammers"]

DEFAULT_POWERS_W = (0.2, 0.5, 1.0)
DEFAULT_RADII_M = (50.0,)


def _check_int(name: str, value: int, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name}: expected an integer in [{lo}, {hi}], got {value!r}")
    if not lo <= int(value) <= hi:
        raise ValueError(f"{name}: expected an integer in [{lo}, {hi}], got {value}")
    return int(value)


def random_scenario(
    n_regions: int,
    n_jammers: int,
    seed: int,
    *,
    area_m: tuple[float, float] = (1000.0, 1000.0),
    altitude_m: float = 200.0,
    jitter_m: float = 30.0,
    power_choices_w: Sequence[float] = DEFAULT_POWERS_W,
    radius_choices_m: Sequence[float] = DEFAULT_RADII_M,
    edge_margin_m: float = 50.0,
    min_separation_m: float = 40.0,
    name: str | None = None,
) -> Scenario:
    """Draw one scenario of the paper's setup from a seed.

    Parameters
    ----------
    n_regions : int
        Number of target regions N (1 to 200).
    n_jammers : int
        Number of jammers J (0 to 50).
    seed : int
        Seed; the same seed gives the same scenario.
    jitter_m : float
        Maximum displacement of a jammer from its point on the H0 tour.
    power_choices_w, radius_choices_m : sequence of float
        Jammer types (power, radius) are drawn uniformly from their product.
    edge_margin_m : float
        Regions keep this distance from the area's edges.
    min_separation_m : float
        Minimum distance between regions (and between regions and the start).

    Returns
    -------
    Scenario
        With ``seed`` recorded, so the SINR noise is reproducible too.

    Notes
    -----
    A jammer is redrawn (up to 200 times) while its disk, grown by 10 m, holds
    a region or the start, or overlaps another jammer's disk: those layouts
    make the (5d) constraint infeasible at a region the UAV must visit.
    """
    n_regions = _check_int("n_regions", n_regions, 1, 200)
    n_jammers = _check_int("n_jammers", n_jammers, 0, 50)
    seed = _check_int("seed", seed, 0, 2**63 - 1)
    rng = np.random.default_rng(np.random.SeedSequence(seed))
    width, height = map(float, area_m)
    start = np.array([width / 2.0, 0.0])

    regions = _place_regions(
        n_regions, rng, start, (width, height), edge_margin_m, min_separation_m
    )
    pts = np.array([start] + regions)
    tour = solve_tour(distance_matrix(pts))

    jammers = _place_jammers(pts, tour, n_jammers, rng, (width, height), jitter_m,
                             power_choices_w, radius_choices_m)

    data = {
        "schema": 1,
        "name": name or f"random-n{n_regions}-j{n_jammers}-s{seed}",
        "seed": seed,
        "area_m": [width, height],
        "uav": {"altitude_m": float(altitude_m)},
        "base_station": {"position": [float(start[0]), float(start[1])], "power_w": 1.0},
        "targets": [{"position": [float(p[0]), float(p[1])]} for p in regions],
        "jammers": jammers,
    }
    return parse_scenario(data, source="random_scenario")


def _place_regions(
    n_regions: int,
    rng: np.random.Generator,
    start: np.ndarray,
    area_m: tuple[float, float],
    edge_margin_m: float,
    min_separation_m: float,
) -> list[np.ndarray]:
    """Draw ``n_regions`` uniform regions, each ``min_separation_m`` from the others and the start.

    Returns
    -------
    list of ndarray of shape (2,)

    Raises
    ------
    ValueError
        If 100 draws per region cannot place them all.
    """
    width, height = area_m
    regions: list[np.ndarray] = []
    for _ in range(100 * n_regions):
        if len(regions) == n_regions:
            break
        lo, hi = [edge_margin_m, edge_margin_m], [width - edge_margin_m, height - edge_margin_m]
        p = rng.uniform(lo, hi)
        others = np.array(regions + [start])
        if np.min(np.linalg.norm(others - p, axis=1)) >= min_separation_m:
            regions.append(p)
    if len(regions) < n_regions:
        raise ValueError(
            f"n_regions: cannot place {n_regions} regions {min_separation_m:g} m apart "
            f"in a {width:g} x {height:g} m area"
        )
    return regions


def _place_jammers(
    pts: np.ndarray,
    tour: np.ndarray,
    n_jammers: int,
    rng: np.random.Generator,
    area_m: tuple[float, float],
    jitter_m: float,
    power_choices_w: Sequence[float],
    radius_choices_m: Sequence[float],
) -> list[dict]:
    """Drop jammers on the legs of ``tour`` over ``pts`` (start first): the generator's prior."""
    width, height = area_m
    legs = [(pts[tour[k]], pts[tour[(k + 1) % len(tour)]]) for k in range(len(tour))]
    jammers: list[dict] = []
    leg_order = rng.permutation(len(legs))
    for j in range(n_jammers):
        power = float(rng.choice(np.asarray(power_choices_w, dtype=float)))
        radius = float(rng.choice(np.asarray(radius_choices_m, dtype=float)))
        placed = None
        for attempt in range(200):
            # cycle through legs so jammers spread over the tour
            a, b = legs[int(leg_order[(j + attempt) % len(legs)])]
            u = rng.uniform(0.15, 0.85)
            r = jitter_m * np.sqrt(rng.uniform())
            ang = rng.uniform(0, 2 * np.pi)
            c = a + u * (b - a) + r * np.array([np.cos(ang), np.sin(ang)])
            if not (0 <= c[0] <= width and 0 <= c[1] <= height):
                continue
            if np.min(np.linalg.norm(pts - c, axis=1)) <= radius + 10.0:
                continue
            if any(
                np.linalg.norm(c - np.array(o["position"])) <= radius + o["radius_m"] + 10.0
                for o in jammers
            ):
                continue
            placed = c
            break
        if placed is None:
            continue  # crowded layout: fewer jammers rather than an infeasible mission
        jammers.append(
            {"position": [float(placed[0]), float(placed[1])], "power_w": power, "radius_m": radius}
        )
    return jammers


def sample_jammers(
    scenario: Scenario,
    n_jammers: int,
    rng: np.random.Generator,
    *,
    jitter_m: float = 30.0,
    power_choices_w: Sequence[float] = DEFAULT_POWERS_W,
    radius_choices_m: Sequence[float] = DEFAULT_RADII_M,
) -> Scenario:
    """Return ``scenario`` with its jammers replaced by a draw from the generator's prior.

    The jammers are placed as :func:`random_scenario` places them: on the legs
    of the mission's jammer-free tour (start, then the targets, by
    :func:`~gdbn.datasets.tour.solve_tour`), displaced by up to ``jitter_m``,
    with types drawn from ``power_choices_w`` x ``radius_choices_m``. Only the
    mission geometry is read, never the scenario's own jammers, so a policy
    that does not know the jammers can use this as a simulator of the worlds
    it might be in (the Q-learning baseline trains on such draws).

    Parameters
    ----------
    scenario : Scenario
    n_jammers : int
        Number of jammers to draw (0 to 50); fewer when the layout is crowded.
    rng : numpy.random.Generator

    Returns
    -------
    Scenario
        A validated copy with the new jammers (name and seed unchanged).
    """
    n_jammers = _check_int("n_jammers", n_jammers, 0, 50)
    pts = np.array([scenario.start] + [t.position for t in scenario.targets], dtype=float)
    tour = solve_tour(distance_matrix(pts))
    area = (float(scenario.area_m[0]), float(scenario.area_m[1]))
    jammers = _place_jammers(pts, tour, n_jammers, rng, area, jitter_m, power_choices_w,
                             radius_choices_m)
    data = scenario.to_dict()
    data["jammers"] = jammers
    return parse_scenario(data, source="sample_jammers")
