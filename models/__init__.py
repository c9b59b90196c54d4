"""The world model: the paper's three dictionaries as Pyro generative models.

``gdbn.models`` owns Dictionary 1 (:class:`PlanDictionary`, symbolic region
plans), Dictionary 2 (:class:`MotionDictionary`, velocity words grouped into
jammer-type tokens), Dictionary 3 (:class:`SignalDictionary`, SINR letters
under H0 and H1) and their composition :class:`WorldModel` with its bundle
format; :mod:`gdbn.models.training` is the engine their fits stream a dataset
through, shard by shard (``docs/design.md``, "Scale"). Submodules are
imported on first attribute access.
"""

from __future__ import annotations

import importlib
from typing import Any

_LAZY = {
    "PlanDictionary": "gdbn.models.plan",
    "MotionDictionary": "gdbn.models.motion",
    "SignalDictionary": "gdbn.models.signal",
    "WorldModel": "gdbn.models.world",
}


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'gdbn.models' has no attribute {name!r}")
    return getattr(importlib.import_module(module), name)


__all__ = list(_LAZY)
