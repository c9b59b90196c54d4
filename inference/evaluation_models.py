"""Which world model flies each point of an evaluation suite, and the worlds the points draw from.

This module owns the per-point side of ``gdbn evaluate``: a point may draw
its scenarios from its own world file (``world = "FILE"``,
:func:`gdbn.datasets.generator.scenario_from_world`) and be flown by its own
world model (the suite's ``[models]`` table, ``--model POINT=DIR``; a plain
``--model DIR`` is every other point's). :func:`resolve_models` loads each
distinct bundle once and returns, per point, its directory, manifest digest
and training seeds (the seeds its scenarios must avoid);
:func:`model_fingerprint` is what a resumed evaluation compares;
:func:`scenario_of` draws a task's scenario. See docs/design.md, "Worlds".
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gdbn.inference.evaluation_suite import EvaluationError, Suite

__all__ = ["PointModel", "model_fingerprint", "resolve_models", "scenario_of", "world_model"]

# Loaded world models by directory. A process flies the points of a suite in
# cost order, so several models alternate; a handful stays loaded.
_MODEL_CACHE: dict[str, Any] = {}
_MAX_CACHED_MODELS = 8
_WORLD_FILES: dict[str, Any] = {}


@dataclass(frozen=True)
class PointModel:
    """The world model flying ``bai`` at one or more points.

    Attributes
    ----------
    dir : Path
        The bundle directory (absolute).
    sha256 : str
        Digest of its ``manifest.json``.
    train_seeds : set of int
        Seeds of its training missions (empty when the manifest has no
        dataset config).
    seeding : str
        One line saying how the evaluation seeds relate to them.
    """

    dir: Path
    sha256: str
    train_seeds: set[int] = field(default_factory=set)
    seeding: str = ""


def world_model(model_dir: str):
    """Return the world model of ``model_dir``, loaded once per process."""
    if model_dir not in _MODEL_CACHE:
        from gdbn.models.world import WorldModel

        if len(_MODEL_CACHE) >= _MAX_CACHED_MODELS:
            _MODEL_CACHE.pop(next(iter(_MODEL_CACHE)))
        _MODEL_CACHE[model_dir] = WorldModel.load(model_dir)
    return _MODEL_CACHE[model_dir]


def scenario_of(task: dict[str, Any]):
    """Return the scenario a task flies: its file, its point's world, or the paper's generator."""
    if task["file"] is not None:
        from gdbn.datasets.scenario import load_scenario

        return load_scenario(task["file"])
    if task.get("world"):
        from gdbn.datasets.generator import scenario_from_world
        from gdbn.datasets.world import load_world

        if task["world"] not in _WORLD_FILES:
            _WORLD_FILES[task["world"]] = load_world(task["world"])
        return scenario_from_world(_WORLD_FILES[task["world"]], task["regions"],
                                   task["jammers"], task["scenario_seed"])
    from gdbn.datasets.generator import random_scenario

    return random_scenario(task["regions"], task["jammers"], task["scenario_seed"])


def _training_seeds(world_training: dict[str, Any]) -> tuple[set[int], str]:
    config = world_training.get("dataset_config") or {}
    if "seed" not in config or "missions" not in config:
        return set(), "unknown (the model's manifest has no dataset config)"
    from gdbn.datasets.generate import mission_seed

    seeds = {mission_seed(int(config["seed"]), i) for i in range(int(config["missions"]))}
    return seeds, (
        f"disjoint from the {len(seeds)} training missions (dataset seed {config['seed']})"
    )


def _load(directory: Path) -> PointModel:
    from gdbn.bundle import BundleError, sha256_file
    from gdbn.models.world import WorldModel

    try:
        model = WorldModel.load(directory)
    except BundleError as exc:
        raise EvaluationError(f"--model: {exc}") from None
    seeds, seeding = _training_seeds(model.training_)
    _MODEL_CACHE.pop(str(directory), None)
    _MODEL_CACHE[str(directory)] = model
    return PointModel(directory, sha256_file(directory / "manifest.json"), seeds, seeding)


def resolve_models(
    suite: Suite,
    model_dir: str | os.PathLike[str] | None,
    point_models: dict[str, str | os.PathLike[str]] | None = None,
) -> dict[str, PointModel | None]:
    """Return the world model of every point (None where none is given and bai is not flown).

    Parameters
    ----------
    suite : Suite
    model_dir : path, optional
        ``--model DIR``: the model of every point without its own.
    point_models : dict, optional
        ``{point: DIR}`` from ``--model POINT=DIR``; over the suite's
        ``[models]`` table (relative to the suite's folder).

    Returns
    -------
    dict
        ``point name -> PointModel or None``, in the suite's point order.

    Raises
    ------
    EvaluationError
        A model for an unknown point, a point flying bai without a model, or
        a directory that is not a world-model bundle.
    """
    names = [p.name for p in suite.points]
    given = dict(point_models or {})
    unknown = sorted(set(given) - set(names))
    if unknown:
        raise EvaluationError(
            f"--model: POINT=DIR names unknown point(s) {unknown}; expected some of {names}")
    loaded: dict[Path, PointModel] = {}
    out: dict[str, PointModel | None] = {}
    for point in suite.points:
        if point.name in given:
            directory: str | os.PathLike[str] | None = given[point.name]
        elif point.name in suite.models:
            directory = Path(suite.base_dir) / suite.models[point.name]
        else:
            directory = model_dir
        if directory is None:
            if "bai" in suite.flown_policies(point):
                raise EvaluationError(
                    f"--model: required, point {point.name!r} flies 'bai' (a bundle from "
                    "`gdbn train`: --model DIR, --model POINT=DIR or the suite's [models])")
            out[point.name] = None
            continue
        path = Path(directory).resolve()
        if path not in loaded:
            loaded[path] = _load(path)
        out[point.name] = loaded[path]
    return out


def model_fingerprint(models: dict[str, PointModel | None]) -> tuple[Any, Any, str]:
    """Return (model_sha256, model_dir, seeding) as the evaluation state records them.

    One model for every point (the paper's suite) keeps the single digest and
    directory of before per-point models, so those evaluations still resume;
    several models give ``{point: value}`` maps.
    """
    distinct = {m.dir: m for m in models.values() if m is not None}
    if not distinct:
        return None, None, "no model: training seeds not checked"
    if len(distinct) == 1:
        (only,) = distinct.values()
        return only.sha256, str(only.dir), only.seeding
    sha = {p: (m.sha256 if m else None) for p, m in models.items()}
    dirs = {p: (str(m.dir) if m else None) for p, m in models.items()}
    seeding = "; ".join(f"{m.dir.name}: {m.seeding}" for m in distinct.values())
    return sha, dirs, seeding


def resolve_rl(
    suite: Suite, rl_models: dict[str, str | os.PathLike[str]] | None = None
) -> tuple[dict[str, dict[str, Any]], dict[str, dict[str, dict[str, Any]]]]:
    """Return the PPO/DQN bundles: the suite-wide ones and those of single points.

    Parameters
    ----------
    suite : Suite
        ``[rl]`` (policy -> DIR, every point) and ``[rl_points.POINT]``
        (policy -> DIR, that point, over ``[rl]``); relative to the suite's folder.
    rl_models : dict, optional
        ``--rl-model POLICY=DIR`` (key ``POLICY``, over ``[rl]``) and
        ``--rl-model POINT:POLICY=DIR`` (key ``"POINT:POLICY"``, over
        ``[rl_points.POINT]``).

    Returns
    -------
    (dict, dict)
        ``policy -> bundle`` (:func:`gdbn.inference.rl.suite.resolve_rl_bundles`'s
        description) for the policies some point flies without a bundle of its
        own; ``point -> policy -> bundle`` for the points that have one.

    Raises
    ------
    EvaluationError
        A learned policy flown at a point without any bundle, a ``POINT:`` key
    naming an unknown point, or a bad bundle.
    """
    from types import SimpleNamespace

    from gdbn.inference.evaluation_suite import RL_POLICIES

    flown = {p.name: [q for q in suite.flown_policies(p) if q in RL_POLICIES]
             for p in suite.points}
    if not rl_models and not any(flown.values()):
        return {}, {}
    from gdbn.inference.rl.suite import resolve_rl_bundles

    wide_given = {k: v for k, v in (rl_models or {}).items() if ":" not in k}
    tables = {name: {q: Path(suite.base_dir) / d for q, d in table.items()}
              for name, table in suite.rl_points.items()}
    for key, directory in (rl_models or {}).items():
        if ":" in key:
            name, _, policy = key.rpartition(":")
            if name not in flown:
                raise EvaluationError(f"--rl-model: {key!r} names unknown point {name!r}; "
                                      f"expected one of {list(flown)}")
            tables.setdefault(name, {})[policy] = Path(directory)
    per_point = {}
    for name, table in tables.items():
        given = {q: d for q, d in table.items() if q in flown[name]}
        if given:
            view = SimpleNamespace(policies=list(given), rl={}, base_dir=suite.base_dir)
            per_point[name] = resolve_rl_bundles(view, given)
    wide = sorted({q for name, qs in flown.items() for q in qs
                   if q not in per_point.get(name, {})}, key=RL_POLICIES.index)
    view = SimpleNamespace(policies=wide, rl=suite.rl, base_dir=suite.base_dir)
    return resolve_rl_bundles(view, wide_given), per_point
