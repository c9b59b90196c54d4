"""Random scenarios: missions drawn from a world, by default the paper's (Section IV-A).

This module owns the seeded generator of missions. The paper's world is a
1000 m x 1000 m area, H = 200 m, N target regions placed uniformly, a CBS at
1 W, and J jammers of 50 m radius. The paper places jammers "with up to 30 m
of positional jitter"; we read that as a jammer dropped on the nominal (H0)
tour, at a uniform point of a random leg, and displaced by up to 30 m, so that
every jammer threatens the mission (a jammer nobody flies near teaches
nothing). Jammer types are drawn from ``power_choices_w`` x
``radius_choices_m``. Any other world (:mod:`gdbn.datasets.world`) changes
these priors and adds moving jammers, jammers that switch on mid-mission and
targets that appear mid-mission; see ``docs/design.md``, "Worlds".

It imports numpy only (not torch).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from gdbn.datasets.scenario import BaseStationConfig, Scenario, UavConfig, parse_scenario
from gdbn.datasets.tour import distance_matrix, solve_tour
from gdbn.datasets.world import PAPER_WORLD, JammerPrior, TargetPrior, World

__all__ = [
    "DEFAULT_POWERS_W",
    "DEFAULT_RADII_M",
    "nominal_tour_steps",
    "random_scenario",
    "sample_jammers",
    "scenario_from_world",
]

DEFAULT_POWERS_W = (0.2, 0.5, 1.0)
DEFAULT_RADII_M = (50.0,)


def _check_int(name: str, value: int, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name}: expected an integer in [{lo}, {hi}], got {value!r}")
    if not lo <= int(value) <= hi:
        raise ValueError(f"{name}: expected an integer in [{lo}, {hi}], got {value}")
    return int(value)


def random_scenario(
    n_regions: int | None,
    n_jammers: int | None,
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
    world: World | None = None,
) -> Scenario:
    """Draw one scenario of the paper's setup (or of ``world``) from a seed.

    Parameters
    ----------
    n_regions : int or None
        Number of target regions N (1 to 200); None: the world's ``targets.count``.
    n_jammers : int or None
        Number of jammers J (0 to 50); None: the world's ``jammers.count``.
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
    world : World, optional
        Draw from this world (:mod:`gdbn.datasets.world`) instead; the keyword
        options above must then keep their defaults (the world holds them).

    Returns
    -------
    Scenario
        With ``seed`` recorded, so the SINR noise is reproducible too.

    Notes
    -----
    Without ``world`` the options describe a world whose CBS sits at the
    middle of the area's lower edge, and :func:`scenario_from_world` draws
    from it; the paper's world gives the scenarios of before worlds existed.
    """
    options = {
        "area_m": area_m, "altitude_m": altitude_m, "jitter_m": jitter_m,
        "power_choices_w": power_choices_w, "radius_choices_m": radius_choices_m,
        "edge_margin_m": edge_margin_m, "min_separation_m": min_separation_m,
    }
    if world is None:
        world = _options_world(**options)
    else:
        _check_no_options("random_scenario", "world", options)
    return scenario_from_world(world, n_regions, n_jammers, seed, name=name)


_OPTION_DEFAULTS = {
    "area_m": (1000.0, 1000.0), "altitude_m": 200.0, "jitter_m": 30.0,
    "power_choices_w": DEFAULT_POWERS_W, "radius_choices_m": DEFAULT_RADII_M,
    "edge_margin_m": 50.0, "min_separation_m": 40.0,
}


def _as_tuple(value):
    if isinstance(value, (list, tuple, np.ndarray)):
        return tuple(float(v) for v in value)
    return value


def _check_no_options(func: str, source: str, options: dict) -> None:
    """Refuse keyword options changed from their defaults alongside a world or prior."""
    changed = sorted(k for k, v in options.items() if _as_tuple(v) != _OPTION_DEFAULTS[k])
    if changed:
        raise ValueError(
            f"{func}: give either {source} or the options {changed}, not both "
            f"(the {source} holds them)"
        )


def _options_world(
    area_m, altitude_m, jitter_m, power_choices_w, radius_choices_m, edge_margin_m,
    min_separation_m,
) -> World:
    """Return the world that :func:`random_scenario`'s keyword options describe."""
    given = {
        "area_m": area_m, "altitude_m": altitude_m, "jitter_m": jitter_m,
        "power_choices_w": power_choices_w, "radius_choices_m": radius_choices_m,
        "edge_margin_m": edge_margin_m, "min_separation_m": min_separation_m,
    }
    if all(_as_tuple(v) == _OPTION_DEFAULTS[k] for k, v in given.items()):
        return PAPER_WORLD  # the usual call: no world to build
    width, height = map(float, area_m)
    return World(
        area_m=(width, height),
        uav=UavConfig(altitude_m=float(altitude_m)),
        base_station=BaseStationConfig(position=(width / 2.0, 0.0), power_w=1.0),
        targets=TargetPrior(edge_margin_m=float(edge_margin_m),
                            min_separation_m=float(min_separation_m)),
        jammers=JammerPrior(power_w=[float(p) for p in power_choices_w],
                            radius_m=[float(r) for r in radius_choices_m],
                            jitter_m=float(jitter_m)),
    )


def scenario_from_world(
    world: World,
    n_regions: int | None = None,
    n_jammers: int | None = None,
    seed: int = 0,
    *,
    name: str | None = None,
) -> Scenario:
    """Draw one mission of ``world`` from a seed.

    Parameters
    ----------
    world : World
    n_regions, n_jammers : int or None
        Override the world's ``targets.count`` (1 to 200) and ``jammers.count``
        (0 to 50).
    seed : int
        Seed; the same seed gives the same scenario.
    name : str, optional
        Default ``random-n{N}-j{J}-s{seed}``.

    Returns
    -------
    Scenario
        With ``seed`` recorded, so the SINR noise is reproducible too.

    Notes
    -----
    Regions and jammer placements come from ``SeedSequence(seed)``, exactly as
    before worlds existed; jammer speeds, headings, switch-on times and
    mid-mission targets come from an independent child stream and are drawn
    only when the world's ranges are non-zero, so the paper's world draws the
    same scenarios as ever. A jammer is redrawn (up to 200 times) while its
    disk, grown by 10 m, holds a region or the start, or overlaps another
    jammer's disk: those layouts make the (5d) constraint infeasible at a
    region the UAV must visit. A moving jammer is checked at its start only.
    """
    n_regions = _check_int("n_regions", world.targets.count if n_regions is None else n_regions,
                           1, 200)
    n_jammers = _check_int("n_jammers", world.jammers.count if n_jammers is None else n_jammers,
                           0, 50)
    seed = _check_int("seed", seed, 0, 2**63 - 1)
    rng = np.random.default_rng(np.random.SeedSequence(seed))
    width, height = map(float, world.area_m)
    start = np.array(world.start, dtype=float)
    prior = world.targets
    regions = _place_regions(
        n_regions, rng, start, (width, height), prior.edge_margin_m, prior.min_separation_m
    )
    pts = np.array([start] + regions)
    tour = solve_tour(distance_matrix(pts))
    jammers = _place_jammers(pts, tour, n_jammers, rng, (width, height), world.jammers)
    targets = [{"position": [float(p[0]), float(p[1])]} for p in regions]
    if world.jammers.moving or world.jammers.switching or prior.appear_fraction > 0:
        extra = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(_EXTRA_STREAM,)))
        n_steps = nominal_tour_steps(pts, tour, world.uav.step_m)
        _draw_dynamics(jammers, world.jammers, extra, n_steps)
        _draw_appearances(targets, prior.appear_fraction, extra, n_steps)
    data = {
        "schema": 1,
        "name": name or f"random-n{n_regions}-j{n_jammers}-s{seed}",
        "seed": seed,
        "area_m": [width, height],
        "uav": world.uav.model_dump(mode="json"),
        "base_station": world.base_station.model_dump(mode="json"),
        "channel": world.channel.model_dump(mode="json"),
        "objective": world.objective.model_dump(mode="json"),
        "targets": targets,
        "jammers": jammers,
    }
    return parse_scenario(data, source="random_scenario")


# spawn key of the child stream of the dynamics (speeds, switch-on, appearing targets)
_EXTRA_STREAM = 1


def nominal_tour_steps(pts: np.ndarray, tour: Sequence[int], step_m: float) -> int:
    """Count the steps of the closed nominal tour ``tour`` over ``pts`` (start first), >= 1.

    Parameters
    ----------
    pts : ndarray of shape (N + 1, 2)
    tour : sequence of int
        Visiting order, starting at 0 (the start); the tour returns to it.
    step_m : float
        Trajectory step.
    """
    order = np.asarray(list(tour) + [tour[0]], dtype=int)
    length = float(np.linalg.norm(np.diff(pts[order], axis=0), axis=1).sum())
    return max(1, int(round(length / float(step_m))))


def _draw_dynamics(
    jammers: list[dict], prior: JammerPrior, rng: np.random.Generator, n_steps: int
) -> None:
    """Give each jammer a velocity and a switch-on step from ``prior`` (in place).

    Nothing is drawn for a zero range, so a prior without dynamics leaves the
    jammers as they are (and the stream untouched).
    """
    for jammer in jammers:
        if prior.moving:
            speed = float(rng.uniform(*prior.speed_mps))
            heading = float(rng.uniform(0.0, 2.0 * np.pi))
            jammer["velocity_mps"] = [speed * float(np.cos(heading)),
                                      speed * float(np.sin(heading))]
        if prior.switching:
            fraction = float(rng.uniform(*prior.active_from_fraction))
            jammer["active_from_step"] = int(fraction * n_steps)


def _draw_appearances(
    targets: list[dict], fraction: float, rng: np.random.Generator, n_steps: int
) -> None:
    """Make a share ``fraction`` of the targets appear mid-mission (in place).

    ``round(fraction * N)`` targets (at most N - 1: one is always live at
    step 0) get an ``appear_step`` uniform in [1, n_steps).
    """
    n_late = min(int(round(fraction * len(targets))), len(targets) - 1)
    if n_late <= 0:
        return
    late = rng.choice(len(targets), size=n_late, replace=False)
    for k in sorted(int(i) for i in late):
        targets[k]["appear_step"] = int(rng.integers(1, max(2, n_steps)))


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
    prior: JammerPrior,
) -> list[dict]:
    """Place ``n_jammers`` jammers of ``prior`` around the mission ``pts`` (start first).

    ``on_tour``: on the legs of ``tour``, displaced by up to ``prior.jitter_m``;
    ``uniform``: anywhere in the area. Types are drawn before each placement.

    Returns
    -------
    list of dict
        ``position``, ``power_w``, ``radius_m`` of each placed jammer (fewer
        than ``n_jammers`` when the layout is crowded).
    """
    width, height = area_m
    legs = [(pts[tour[k]], pts[tour[(k + 1) % len(tour)]]) for k in range(len(tour))]
    powers = np.asarray(prior.power_w, dtype=float)
    radii = np.asarray(prior.radius_m, dtype=float)
    jammers: list[dict] = []
    leg_order = rng.permutation(len(legs))
    for j in range(n_jammers):
        power = float(rng.choice(powers))
        radius = float(rng.choice(radii))
        placed = None
        for attempt in range(200):
            if prior.placement == "uniform":
                c = rng.uniform([0.0, 0.0], [width, height])
            else:
                # cycle through legs so jammers spread over the tour
                a, b = legs[int(leg_order[(j + attempt) % len(legs)])]
                u = rng.uniform(0.15, 0.85)
                r = prior.jitter_m * np.sqrt(rng.uniform())
                ang = rng.uniform(0, 2 * np.pi)
                c = a + u * (b - a) + r * np.array([np.cos(ang), np.sin(ang)])
            if _feasible_jammer(c, radius, pts, jammers, (width, height)):
                placed = c
                break
        if placed is None:
            continue  # crowded layout: fewer jammers rather than an infeasible mission
        jammers.append(
            {"position": [float(placed[0]), float(placed[1])], "power_w": power, "radius_m": radius}
        )
    return jammers


def _feasible_jammer(
    c: np.ndarray, radius: float, pts: np.ndarray, jammers: list[dict],
    area_m: tuple[float, float],
) -> bool:
    """Check that a jammer of ``radius`` at ``c`` is in the area, clear of ``pts``, ``jammers``."""
    width, height = area_m
    if not (0 <= c[0] <= width and 0 <= c[1] <= height):
        return False
    if np.min(np.linalg.norm(pts - c, axis=1)) <= radius + 10.0:
        return False
    return not any(
        np.linalg.norm(c - np.array(o["position"])) <= radius + o["radius_m"] + 10.0
        for o in jammers
    )


def sample_jammers(
    scenario: Scenario,
    n_jammers: int | None,
    rng: np.random.Generator,
    *,
    jitter_m: float = 30.0,
    power_choices_w: Sequence[float] = DEFAULT_POWERS_W,
    radius_choices_m: Sequence[float] = DEFAULT_RADII_M,
    prior: JammerPrior | None = None,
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
    n_jammers : int or None
        Number of jammers to draw (0 to 50); fewer when the layout is crowded.
        None: ``prior.count``.
    rng : numpy.random.Generator
    prior : JammerPrior, optional
        A world's jammer prior (:class:`gdbn.datasets.world.JammerPrior`):
        its types, placement, jitter, speeds and switch-on times replace the
        keyword options above (which must then keep their defaults).

    Returns
    -------
    Scenario
        A validated copy with the new jammers (name and seed unchanged).
    """
    options = {"jitter_m": jitter_m, "power_choices_w": power_choices_w,
               "radius_choices_m": radius_choices_m}
    if prior is None:
        prior = _options_world(**{**_OPTION_DEFAULTS, **options}).jammers
    else:
        _check_no_options("sample_jammers", "prior", options)
    n_jammers = _check_int("n_jammers", prior.count if n_jammers is None else n_jammers, 0, 50)
    pts = np.array([scenario.start] + [t.position for t in scenario.targets], dtype=float)
    tour = solve_tour(distance_matrix(pts))
    area = (float(scenario.area_m[0]), float(scenario.area_m[1]))
    jammers = _place_jammers(pts, tour, n_jammers, rng, area, prior)
    if prior.moving or prior.switching:
        _draw_dynamics(jammers, prior, rng, nominal_tour_steps(pts, tour, scenario.uav.step_m))
    data = scenario.to_dict()
    data["jammers"] = jammers
    return parse_scenario(data, source="sample_jammers")
