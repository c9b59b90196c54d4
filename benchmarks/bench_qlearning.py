"""Q-learning baseline: completion, interference and cost on seeded scenarios.

Flies :func:`gdbn.inference.qlearning.fly_qlearning` (training per scenario,
then one greedy flight) on ``random_scenario(10, J, seed)`` for J = 0 and
J = 3, once per training (``"prior"``: simulated copies of the mission with
jammers from the generator's prior, the default; ``"in_situ"``: the mission
itself), and reports, per training and J, the completion rate, the mean training and total
time, the mean total interference (W, objective (5)'s second sum), jammed
steps and path length, with the jammer-free nearest-neighbour tour length as
reference. Seeds start at 100_000, disjoint from the tuning seeds (0..19).

Run ``python -m benchmarks.bench_qlearning [--quick] [--workers 2]``; it
prints JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import numpy as np

EVAL_SEED0 = 100_000


def _one(task: tuple[int, int, int, dict[str, Any]]) -> dict[str, Any]:
    import torch

    torch.set_num_threads(1)
    from gdbn.datasets.generator import random_scenario
    from gdbn.inference.qlearning import fly_qlearning

    n_regions, n_jammers, seed, params = task
    scenario = random_scenario(n_regions, n_jammers, seed)
    t0 = time.perf_counter()
    rec = fly_qlearning(scenario, random_state=seed, **params)
    wall = time.perf_counter() - t0
    info = rec.extra["qlearning"]
    return {
        "seed": seed,
        "n_jammers_placed": len(scenario.jammers),
        "complete": rec.complete,
        "n_visited": len(set(rec.visited)),
        "training_time_s": info["training_time_s"],
        "total_time_s": wall,
        "training_env_steps": info["training_env_steps"],
        "total_interference_w": rec.total_interference_w,
        "jammed_steps": rec.jammed_steps,
        "path_length_m": rec.path_length_m,
    }


def run(
    quick: bool = False,
    *,
    n_regions: int = 10,
    n_jammers: tuple[int, ...] = (0, 3),
    n_seeds: int | None = None,
    workers: int = 1,
    params: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Run the benchmark and return its summary (JSON-compatible dict).

    Parameters
    ----------
    quick : bool
        Four seeds per J instead of twenty.
    n_regions : int
        Targets per scenario.
    n_jammers : tuple of int
        Jammer counts to run.
    n_seeds : int, optional
        Overrides the number of seeds.
    workers : int
        Worker processes (1 runs in this process).
    params : dict, optional
        Hyper-parameter overrides of ``DEFAULT_HYPERPARAMS``.
    """
    from gdbn.inference.qlearning import DEFAULT_HYPERPARAMS

    params = dict(params or {})
    trainings = [params.pop("training")] if "training" in params else ["prior", "in_situ"]
    n = n_seeds if n_seeds is not None else (4 if quick else 20)
    seeds = list(range(EVAL_SEED0, EVAL_SEED0 + n))
    tasks = [(n_regions, j, s, {**params, "training": t})
             for t in trainings for j in n_jammers for s in seeds]
    t0 = time.perf_counter()
    if workers > 1:
        with ProcessPoolExecutor(workers) as pool:
            rows = list(pool.map(_one, tasks))
    else:
        rows = [_one(t) for t in tasks]
    elapsed = time.perf_counter() - t0
    out: dict[str, Any] = {
        "benchmark": "qlearning",
        "n_regions": n_regions,
        "seeds": [seeds[0], seeds[-1]],
        "hyperparams": {
            k: (list(v) if isinstance(v, tuple) else v)
            for k, v in {**DEFAULT_HYPERPARAMS, **params}.items()
        },
        "workers": workers,
        "elapsed_s": elapsed,
        "machine": {"python": platform.python_version(), "cpus": os.cpu_count()},
        "by_training": {},
    }
    for training in trainings:
        out["by_training"][training] = _summarise(
            [r for r, t in zip(rows, tasks, strict=True) if t[3]["training"] == training],
            [t for t in tasks if t[3]["training"] == training], n_jammers)
    return out


def _summarise(rows: list[dict[str, Any]], tasks: list[tuple], n_jammers: tuple[int, ...]
               ) -> dict[str, Any]:
    out: dict[str, Any] = {}
    free_path = None
    for j in n_jammers:
        sub = [r for r, t in zip(rows, tasks, strict=True) if t[1] == j]
        summary = {
            "n": len(sub),
            "complete_rate": float(np.mean([r["complete"] for r in sub])),
            "mean_training_time_s": float(np.mean([r["training_time_s"] for r in sub])),
            "max_training_time_s": float(np.max([r["training_time_s"] for r in sub])),
            "mean_total_time_s": float(np.mean([r["total_time_s"] for r in sub])),
            "mean_training_env_steps": float(np.mean([r["training_env_steps"] for r in sub])),
            "mean_total_interference_w": float(np.mean([r["total_interference_w"] for r in sub])),
            "mean_jammed_steps": float(np.mean([r["jammed_steps"] for r in sub])),
            "runs_with_interference": int(sum(r["total_interference_w"] > 0 for r in sub)),
            "mean_path_length_m": float(np.mean([r["path_length_m"] for r in sub])),
        }
        if j == 0:
            free_path = summary["mean_path_length_m"]
        out[str(j)] = summary
    if free_path is not None:
        for j in n_jammers:
            row = out[str(j)]
            row["path_length_vs_jammer_free"] = row["mean_path_length_m"] / free_path
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--seeds", type=int, default=None)
    parser.add_argument("--params", type=json.loads, default=None, help="JSON overrides")
    args = parser.parse_args()
    result = run(args.quick, workers=args.workers, n_seeds=args.seeds, params=args.params)
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
