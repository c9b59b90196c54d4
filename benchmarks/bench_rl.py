"""Deep-RL baselines benchmark: PPO and DQN trained on the prior, flown on the agent's scenarios.

Trains Stable-Baselines3 PPO and DQN (``gdbn.inference.rl``, the ``[rl]``
extra) for a stated budget of heading decisions on missions drawn from the
prior (``random_scenario(10, 3, fresh seed)`` every episode: new targets and
jammers; seeds >= 10**9, disjoint from the evaluation seeds), the two in
parallel on two processes, then flies them greedily on the scenarios of
``bench_agent.py`` (N = 10, J = 1..5, seeds 200_000 + i) beside the
jammer-unaware tour and the full-knowledge expert. Reports per policy: pooled
interference and its ratio to the unaware tour's, the completion rate, mean
path length, per-J figures, the training budget, wall time and steps/s, and
the training curve (objective (5) and completion of the first and last tenth
of the training episodes).

Budget: 500_000 decisions per algorithm (full), 4_096 (quick). Measured on the
2-core machine with both trainings in parallel (one torch thread each): PPO
~580 and DQN ~660 decisions/s, so the full budget takes ~13-15 min of training
plus ~3-5 min of flights; too long for ``make bench``. Run on its own:
``python -m benchmarks.bench_rl [--quick] [--timesteps N] [--out DIR]``; with
``--out`` the bundles are kept and a rerun resumes them.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

FULL_TIMESTEPS = 500_000
QUICK_TIMESTEPS = 4_096
ALGOS = ("ppo", "dqn")


def _train(task: tuple[str, str, int, int]) -> dict:
    import torch

    torch.set_num_threads(1)
    from gdbn.inference.rl.training import train_policy

    algo, out, timesteps, seed = task
    t0 = time.perf_counter()
    cpu0 = time.process_time()
    m = train_policy(algo, out, timesteps=timesteps, seed=seed, regions=10, jammers=3,
                     checkpoint_every=20_000)
    wall, cpu = time.perf_counter() - t0, time.process_time() - cpu0
    curve = m["curve"]
    n = len(curve["timestep"])
    tenth = max(n // 10, 1)

    def summary(sl: slice) -> dict:
        obj = curve["objective"][sl]
        return {"episodes": len(obj), "objective_mean": float(np.mean(obj)) if obj else None,
                "complete_rate": float(np.mean(curve["complete"][sl])) if obj else None,
                "return_mean": float(np.mean(curve["return"][sl])) if obj else None}

    trained = m["timesteps"] - m["resumed_from"]
    return {
        "algo": algo, "timesteps": m["timesteps"], "resumed_from": m["resumed_from"],
        "wall_time_s": round(wall, 1), "cpu_time_s": round(cpu, 1),
        "steps_per_s": round(trained / wall, 1) if trained else None,
        "steps_per_cpu_s": round(trained / cpu, 1) if trained else None,
        "training_episodes": n, "first_tenth": summary(slice(0, tenth)),
        "last_tenth": summary(slice(n - tenth, n)),
    }


_POLICIES: dict = {}


def _init(dirs: dict[str, str]) -> None:
    import torch

    torch.set_num_threads(1)
    from gdbn.inference.rl.flight import RlPolicy

    for algo, d in dirs.items():
        _POLICIES[algo] = RlPolicy.load(d, algo)


def _fly(task: tuple[int, int]) -> dict:
    from gdbn.datasets.generator import random_scenario
    from gdbn.inference.baselines import fly_expert, fly_unaware

    seed, n_jammers = task
    s = random_scenario(10, n_jammers, seed)
    records = {"unaware": fly_unaware(s), "expert": fly_expert(s)}
    records.update({algo: p.fly(s) for algo, p in _POLICIES.items()})
    return {"seed": seed, "jammers": len(s.jammers), **{
        name: {"i": r.total_interference_w, "complete": r.complete, "len": r.path_length_m,
               "time": r.completion_time_s, "visited": len(r.visited)}
        for name, r in records.items()}}


def _report(rows: list[dict], names: list[str]) -> dict:
    out = {}
    iu = sum(r["unaware"]["i"] for r in rows)
    for name in names:
        i = sum(r[name]["i"] for r in rows)
        out[name] = {
            "interference_pooled_w": i,
            "interference_vs_unaware": i / iu if iu > 0 else None,
            "complete_rate": float(np.mean([r[name]["complete"] for r in rows])),
            "path_length_mean_m": float(np.mean([r[name]["len"] for r in rows])),
            # an incomplete flight's interference is not comparable: read it with these
            "visited_mean": float(np.mean([r[name]["visited"] for r in rows])),
            "interference_complete_only_w": sum(r[name]["i"] for r in rows
                                                if r[name]["complete"]),
            "by_jammers": {},
        }
        for j in range(1, 6):
            rj = [r for r in rows if r["jammers"] == j]
            if rj:
                iuj = sum(r["unaware"]["i"] for r in rj)
                out[name]["by_jammers"][j] = {
                    "n": len(rj),
                    "interference_vs_unaware": (sum(r[name]["i"] for r in rj) / iuj
                                                if iuj > 0 else None),
                    "complete_rate": float(np.mean([r[name]["complete"] for r in rj])),
                }
    return out


def run(quick: bool = False, timesteps: int | None = None, out: str | None = None,
        seed: int = 0) -> dict:
    timesteps = timesteps or (QUICK_TIMESTEPS if quick else FULL_TIMESTEPS)
    n_eval = 10 if quick else 50
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(out) if out else Path(tmp)
        dirs = {algo: str(root / algo) for algo in ALGOS}
        t0 = time.perf_counter()
        with ProcessPoolExecutor(2) as ex:
            training = list(ex.map(_train, [(a, dirs[a], timesteps, seed) for a in ALGOS]))
        train_s = time.perf_counter() - t0
        tasks = [(200_000 + i, 1 + i % 5) for i in range(n_eval)]
        t0 = time.perf_counter()
        with ProcessPoolExecutor(2, initializer=_init, initargs=(dirs,)) as ex:
            rows = list(ex.map(_fly, tasks))
        fly_s = time.perf_counter() - t0
    return {
        "timesteps_per_algo": timesteps,
        "timestep": "one heading decision (up to 10 env steps of 1 m)",
        "training_missions": "random_scenario(10, 3, seed >= 10**9), redrawn every episode",
        "training": {t["algo"]: t for t in training},
        "training_wall_s": round(train_s, 1),
        "scenarios": len(rows),
        "eval": "bench_agent scenarios: N = 10, J = 1 + i % 5, seeds 200_000 + i",
        "policies": _report(rows, ["unaware", "expert", *ALGOS]),
        "fly_wall_s": round(fly_s, 1),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--timesteps", type=int, default=None)
    parser.add_argument("--out", default=None, help="keep (and resume) the bundles here")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    print(json.dumps(run(args.quick, args.timesteps, args.out, args.seed), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
