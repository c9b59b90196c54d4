"""Tuning of the Q-learning baseline's hyper-parameters on training seeds.

This module owns :func:`tune` (score settings on ``random_scenario`` missions
with seeds below 100_000, never the evaluation seeds), the one-at-a-time grid
:data:`TUNING_GRID` behind :data:`~gdbn.inference.qlearning.DEFAULT_HYPERPARAMS`
and the ``python -m gdbn.inference.qlearning`` command line.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import Executor
from typing import Any

import numpy as np

from gdbn.datasets.scenario import Scenario
from gdbn.inference.records import RunRecord

__all__ = ["TUNING_GRID", "tune"]



def _tune_task(task: tuple[dict[str, Any], int, int, int]) -> dict[str, Any]:
    params, n_regions, n_jammers, seed = task
    from gdbn.datasets.generator import random_scenario

    scenario = random_scenario(n_regions, n_jammers, seed)
    from gdbn.inference.qlearning import QLearningAgent  # imported late: qlearning re-exports tune

    agent = QLearningAgent(**params, random_state=seed)
    rec = agent.fit(scenario).fly(scenario)
    return {
        "n_regions": n_regions,
        "n_jammers": n_jammers,
        "seed": seed,
        "complete": rec.complete,
        "objective_ratio": (rec.path_length_m + _objective_interference(scenario, rec))
        / max(agent.free_tour_m_, 1e-9),
        "total_interference_w": rec.total_interference_w,
        "path_length_m": rec.path_length_m,
        "wall_time_s": rec.wall_time_s,
        "training_env_steps": rec.extra["qlearning"]["training_env_steps"],
        "jammed_steps": rec.jammed_steps,
    }


def _objective_interference(scenario: Scenario, rec: RunRecord) -> float:
    lam1 = float(scenario.objective.lambda_distance)
    lam2 = float(scenario.objective.lambda_interference)
    return lam2 * rec.total_interference_w / (lam1 if lam1 > 0 else 1.0)


def tune(
    grid: Iterable[dict[str, Any]],
    *,
    seeds: Iterable[int] = range(20),
    n_regions: Iterable[int] = (5, 10),
    n_jammers: Iterable[int] = (0, 1, 2, 3),
    base: dict[str, Any] | None = None,
    executor: Executor | None = None,
    progress: Callable[[dict[str, Any]], None] | None = None,
) -> list[dict[str, Any]]:
    """Score hyper-parameter settings on training scenarios (seeds < 100_000 only).

    Each setting is trained and flown on ``random_scenario(N, J, seed)`` for
    every combination; its score is the completion rate (higher first) and
    then the mean of objective (5) divided by ``lambda_distance`` and by the
    jammer-free nearest-neighbour tour length (lower is better).

    Parameters
    ----------
    grid : iterable of dict
        Overrides of ``base`` to try.
    seeds, n_regions, n_jammers : iterable of int
        The training scenarios.
    base : dict, optional
        Starting hyper-parameters; default
        :data:`~gdbn.inference.qlearning.DEFAULT_HYPERPARAMS`.
    executor : concurrent.futures.Executor, optional
        Runs the (setting, scenario) tasks; default sequential.
    progress : callable, optional
        Called with each setting's summary as it finishes.

    Returns
    -------
    list of dict
        One summary per setting (``params``, ``complete_rate``,
        ``mean_objective_ratio``, ``mean_interference_w``, ``mean_wall_time_s``,
        ``mean_wall_time_s_n10``), best first.
    """
    seeds = [int(s) for s in seeds]
    if any(s >= 100_000 for s in seeds):
        raise ValueError(
            f"seeds: tuning must use training seeds below 100_000 (evaluation seeds); got {seeds}"
        )
    from gdbn.inference.qlearning import DEFAULT_HYPERPARAMS

    base = dict(DEFAULT_HYPERPARAMS if base is None else base)
    combos = [(n, j, s) for n in n_regions for j in n_jammers for s in seeds]
    out = []
    for override in grid:
        params = {**base, **override}
        tasks = [(params, n, j, s) for n, j, s in combos]
        rows = list(executor.map(_tune_task, tasks)) if executor else list(map(_tune_task, tasks))
        n10 = [r["wall_time_s"] for r in rows if r["n_regions"] == 10]
        summary = {
            "params": {k: (list(v) if isinstance(v, tuple) else v) for k, v in override.items()},
            "complete_rate": float(np.mean([r["complete"] for r in rows])),
            "mean_objective_ratio": float(np.mean([r["objective_ratio"] for r in rows])),
            "mean_interference_w": float(np.mean([r["total_interference_w"] for r in rows])),
            "mean_wall_time_s": float(np.mean([r["wall_time_s"] for r in rows])),
            "mean_wall_time_s_n10": float(np.mean(n10)) if n10 else math.nan,
            "mean_training_env_steps": float(np.mean([r["training_env_steps"] for r in rows])),
            "max_jammed_steps": int(max(r["jammed_steps"] for r in rows)),
        }
        if progress is not None:
            progress(summary)
        out.append(summary)
    out.sort(key=lambda r: (-r["complete_rate"], r["mean_objective_ratio"]))
    return out


#: The one-at-a-time changes scored by ``python -m gdbn.inference.qlearning --tune``
#: (round 3 of the tuning note of :data:`~gdbn.inference.qlearning.DEFAULT_HYPERPARAMS`),
#: as overrides of those.
TUNING_GRID: list[dict[str, Any]] = [
    {},
    {"replay_sweeps": 0},
    {"alpha": 0.8},
    {"epsilon": (0.05, 0.005)},
    {"action_repeat": 5},
    {"n_headings": 16},
]


def _main(argv: Sequence[str] | None = None) -> None:
    import argparse
    import json
    from concurrent.futures import ProcessPoolExecutor

    parser = argparse.ArgumentParser(
        prog="python -m gdbn.inference.qlearning",
        description="Tune the Q-learning baseline on training seeds and print JSON.",
    )
    parser.add_argument("--tune", action="store_true", help="score TUNING_GRID")
    parser.add_argument("--seeds", type=int, default=20, help="training seeds 0..S-1")
    parser.add_argument("--jammers", type=int, nargs="+", default=[1, 2, 3])
    parser.add_argument("--regions", type=int, nargs="+", default=[5, 10])
    parser.add_argument("--workers", type=int, default=1)
    args = parser.parse_args(argv)
    grid = TUNING_GRID if args.tune else [{}]

    def show(summary: dict[str, Any]) -> None:
        print(json.dumps(summary), flush=True)

    kwargs = dict(
        seeds=range(args.seeds), n_regions=args.regions, n_jammers=args.jammers, progress=show
    )
    if args.workers > 1:
        with ProcessPoolExecutor(args.workers) as pool:
            tune(grid, executor=pool, **kwargs)
    else:
        tune(grid, **kwargs)
