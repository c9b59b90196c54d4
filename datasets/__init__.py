"""The jammed UAV world: scenarios, channel, environment, expert and datasets.

``gdbn.datasets`` owns the simulator of the paper's system model (Section II),
the expert optimizer that produces the demonstrations (Section III-A) and the
demonstration datasets D0/D1. Scenario validation imports neither torch nor
numpy; everything else is imported lazily on first attribute access.
"""

from __future__ import annotations

import importlib
from typing import Any

from gdbn.datasets.scenario import (
    SCHEMA_VERSION,
    Scenario,
    ScenarioError,
    load_scenario,
    parse_scenario,
    save_scenario,
)

_LAZY = {
    "random_scenario": "gdbn.datasets.generator",
    "Channel": "gdbn.datasets.channel",
    "ChannelTrace": "gdbn.datasets.channel",
    "UavJammingEnv": "gdbn.datasets.env",
    "solve_tour": "gdbn.datasets.tour",
    "held_karp": "gdbn.datasets.tour",
    "mission_graph": "gdbn.datasets.tour",
    "ExpertPlanner": "gdbn.datasets.expert",
    "tangent_graph": "gdbn.datasets.expert",
    "generate_dataset": "gdbn.datasets.generate",
    "load_dataset": "gdbn.datasets.storage",
}


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'gdbn.datasets' has no attribute {name!r}")
    return getattr(importlib.import_module(module), name)


__all__ = [
    "SCHEMA_VERSION",
    "Scenario",
    "ScenarioError",
    "load_scenario",
    "parse_scenario",
    "save_scenario",
    *_LAZY,
]
