"""Digests of the event-free expert's demonstrations and flights (a test helper).

``tests/data/expert_static_fixture.json`` holds these digests: missions
without target events must keep giving the demonstrations and flights of the
code before re-planning existed. They were made with :func:`make_fixture` on
that code, and made again (commit after 8534431) on code shown byte-identical
to it there, once float arrays hash as float32 and float numbers as 12
significant digits: the last bit of a float64 differs between CPUs (the SIMD
``log10`` of the SINR in dB differed on a newer machine), a float32 rounding
of it almost never (a chance of about 1e-9 per element).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from gdbn.datasets.generator import random_scenario, scenario_from_world
from gdbn.datasets.world import PAPER_WORLD, load_world

ROOT = Path(__file__).resolve().parents[1]
FIXTURE = Path(__file__).with_name("data") / "expert_static_fixture.json"

# paper-world missions, one physical-world mission, one with moving and
# switching jammers (no target events), one without jammers
FIXTURE_MISSIONS = [
    "paper-10-1-10000",
    "paper-10-3-10002",
    "paper-10-5-10004",
    "paper-8-3-100003",
    "physical-6-3-7",
    "moving-8-3-5",
    "paper-6-0-11",
]


def mission(key: str):
    """Return the scenario a fixture key names (``world-N-J-seed``)."""
    world, n, j, seed = key.split("-")
    n, j, seed = int(n), int(j), int(seed)
    if world == "paper":
        return random_scenario(n, j, seed)
    if world == "physical":
        return scenario_from_world(load_world(ROOT / "worlds" / "physical.toml"), n, j, seed)
    data = PAPER_WORLD.to_dict()
    data["jammers"]["speed_mps"] = [0.5, 3.0]
    data["jammers"]["active_from_fraction"] = [0.0, 0.5]
    from gdbn.datasets.world import parse_world

    return scenario_from_world(parse_world(data), n, j, seed)


def _sha(array) -> str:
    a = np.asarray(array)
    if a.dtype.kind == "f":
        a = a.astype(np.float32)
    a = np.ascontiguousarray(a)
    return hashlib.sha256(str(a.dtype).encode() + str(a.shape).encode() + a.tobytes()).hexdigest()


def digest_demo(demo) -> dict:
    """Digest of every array and number of a :class:`Demonstration`."""
    out = {
        name: _sha(getattr(demo, name))
        for name in ("order", "tour", "path_xy", "leg", "leg_jammer", "target_at",
                     "sinr_db", "interference_w", "leg_evasive")
    }
    out["waypoints"] = _sha(np.concatenate([np.asarray(w).ravel() for w in demo.waypoints]))
    out["leg_jammers"] = repr(demo.leg_jammers)
    for name in ("feasible", "length_m", "total_interference_w", "objective", "hypothesis"):
        value = getattr(demo, name)
        out[name] = f"{value:.12g}" if isinstance(value, float) else repr(value)
    return out


def _rounded(obj):
    """JSON data with every float to 12 significant digits (see the module docstring)."""
    if isinstance(obj, float):
        return float(f"{obj:.12g}")
    if isinstance(obj, dict):
        return {k: _rounded(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_rounded(v) for v in obj]
    return obj


def digest_record(record) -> dict:
    """Digest of a run record's flight (everything but wall time and library versions)."""
    data = record.to_dict()
    data.pop("wall_time_s")
    data.pop("versions")
    out = {"n_points": len(data["trajectory"])}
    out["trajectory"] = _sha(np.array(data.pop("trajectory"), dtype=np.float64))
    out["sinr_db"] = _sha(np.array(data.pop("sinr_db"), dtype=np.float64))
    out["rest"] = hashlib.sha256(
        json.dumps(_rounded(data), sort_keys=True).encode()).hexdigest()
    out["keys"] = sorted(data)
    return out


def digests(key: str) -> dict:
    """The four digests of one fixture mission, as the current code computes them."""
    from gdbn.datasets.expert import ExpertPlanner
    from gdbn.inference.baselines import fly_expert, fly_unaware

    s = mission(key)
    planner = ExpertPlanner(s)
    return {
        "demo0": digest_demo(planner.demonstrate(0)),
        "demo1": digest_demo(planner.demonstrate(1)),
        "expert": digest_record(fly_expert(s)),
        "unaware": digest_record(fly_unaware(s)),
    }


def make_fixture() -> None:
    """Write the fixture from the code at hand (run once, on the pre-re-planning code)."""
    out = {key: digests(key) for key in FIXTURE_MISSIONS}
    FIXTURE.write_text(json.dumps(out, indent=1, sort_keys=True) + "\n")
