"""Whether a scenario belongs to the world a model was trained in: the world-mismatch rule.

This module owns the comparison behind ``gdbn fly`` and ``gdbn evaluate``'s
refusal to fly a model outside its world (see ``docs/design.md``, "Worlds"):
every key of the channel (jamming model included) and the jammer model a
scenario reveals (its jammer types, speeds and switch-on times) against the
trained world's. A model, or a dataset, that records no world was trained in
the paper's world. It imports numpy (for the nominal tour) but not torch.
"""

from __future__ import annotations

import math
from typing import Any

from gdbn.datasets.scenario import Scenario
from gdbn.datasets.world import PAPER_WORLD, World, parse_world

__all__ = ["format_differences", "trained_world", "world_differences"]

# Jammer types are compared as the floats a world writes: equal up to rounding.
_REL_TOL = 1e-9
# Speeds are recovered from velocity components (speed cos, speed sin).
_SPEED_TOL = 1e-9


def trained_world(recorded: dict[str, Any] | World | None) -> World:
    """Return the world a model or dataset records (None: the paper's world).

    Parameters
    ----------
    recorded : dict, World or None
        ``dataset_config.get("world")`` of a model's training record or a
        dataset's manifest.

    Raises
    ------
    gdbn.datasets.world.WorldError
        If the recorded world does not satisfy world schema 1.
    """
    if recorded is None:
        return PAPER_WORLD
    if isinstance(recorded, World):
        return recorded
    return parse_world(recorded, source="the model's training record (dataset_config.world)")


def _flatten(prefix: str, value: Any, out: dict[str, Any]) -> dict[str, Any]:
    if isinstance(value, dict):
        for key, sub in value.items():
            _flatten(f"{prefix}.{key}", sub, out)
    else:
        out[prefix] = value
    return out


def _channel_differences(old: World, new_channel: Any) -> list[tuple[str, Any, Any]]:
    a = _flatten("channel", old.channel.model_dump(mode="json"), {})
    b = _flatten("channel", new_channel.model_dump(mode="json"), {})
    return [(k, a.get(k), b.get(k)) for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]


def _outside(values: list[float], allowed: list[float]) -> bool:
    return any(
        not any(math.isclose(v, w, rel_tol=_REL_TOL) for w in allowed) for v in values
    )


def _type_differences(old: World, powers: list[float], radii: list[float]) -> list[tuple]:
    diffs = []
    prior = old.jammers
    if _outside(radii, prior.radius_m):
        diffs.append(("jammers.radius_m", list(prior.radius_m), sorted(set(radii))))
    if _outside(powers, prior.power_w):
        diffs.append(("jammers.power_w", list(prior.power_w), sorted(set(powers))))
    return diffs


def _scenario_jammer_differences(old: World, scenario: Scenario) -> list[tuple[str, Any, Any]]:
    jammers = scenario.jammers
    if not jammers:
        return []
    diffs = _type_differences(
        old, [j.power_w for j in jammers], [j.radius_m for j in jammers]
    )
    lo, hi = old.jammers.speed_mps
    speeds = [math.hypot(*j.velocity_mps) for j in jammers]
    if min(speeds) < lo - _SPEED_TOL or max(speeds) > hi + _SPEED_TOL:
        diffs.append(("jammers.speed_mps", [lo, hi], [min(speeds), max(speeds)]))
    steps = [j.active_from_step for j in jammers]
    lo, hi = old.jammers.active_from_fraction
    if max(steps) > 0 or lo > 0:
        n = _nominal_steps(scenario)
        # the generator switches a jammer on at int(fraction * n): allow that rounding
        if any(s > hi * n or s < math.floor(lo * n) for s in steps):
            diffs.append((
                "jammers.active_from_fraction", [lo, hi],
                [round(min(steps) / n, 4), round(max(steps) / n, 4)],
            ))
    return diffs


def _nominal_steps(scenario: Scenario) -> int:
    import numpy as np

    from gdbn.datasets.generator import nominal_tour_steps
    from gdbn.datasets.tour import distance_matrix, solve_tour

    pts = np.array([scenario.start] + [t.position for t in scenario.targets], dtype=float)
    return nominal_tour_steps(pts, solve_tour(distance_matrix(pts)), scenario.uav.step_m)


def _world_jammer_differences(old: World, new: World) -> list[tuple[str, Any, Any]]:
    diffs = _type_differences(old, new.jammers.power_w, new.jammers.radius_m)
    for key in ("speed_mps", "active_from_fraction"):
        a, b = list(getattr(old.jammers, key)), list(getattr(new.jammers, key))
        if a != b:
            diffs.append((f"jammers.{key}", a, b))
    return diffs


def world_differences(
    trained: dict[str, Any] | World | None, flown: Scenario | World
) -> list[tuple[str, Any, Any]]:
    """List what differs between a model's world and a scenario (or another world).

    Compared: every key of ``channel`` (``jamming``, noise, Gamma_min, path
    loss, LoS model...), and the jammer model: jammer types outside the
    trained ``power_w`` / ``radius_m`` lists, speeds outside ``speed_mps``,
    switch-on times outside ``active_from_fraction`` (a share of the nominal
    tour). The area, UAV, CBS and objective are the mission's own and are not
    compared, nor the counts.

    Parameters
    ----------
    trained : dict, World or None
        The trained world (``training_["dataset_config"].get("world")``);
        None: the paper's world.
    flown : Scenario or World
        The scenario to fly, or the world a suite draws its scenarios from.

    Returns
    -------
    list of (field, old, new)
        ``old`` is the trained world's value, ``new`` the scenario's; empty
        when the scenario belongs to the trained world.
    """
    old = trained_world(trained)
    diffs = _channel_differences(old, flown.channel)
    if isinstance(flown, World):
        return diffs + _world_jammer_differences(old, flown)
    return diffs + _scenario_jammer_differences(old, flown)


def format_differences(diffs: list[tuple[str, Any, Any]], what: str = "scenario") -> str:
    """Return one line per difference: ``  field: trained OLD, scenario NEW``."""
    return "\n".join(f"  {field}: trained {old!r}, {what} {new!r}" for field, old, new in diffs)
