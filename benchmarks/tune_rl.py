"""Tuning of the deep-RL baselines' defaults: PPO/DQN settings tried on training seeds only.

Reruns the search behind :data:`gdbn.inference.rl.training.DEFAULT_HYPERPARAMS`
and :data:`gdbn.inference.rl.env.ENV_DEFAULTS` (issue 15, "Reproducible
tuning"). Each candidate is trained on missions of the paper's prior
(``random_scenario(10, 3, seed)``, seeds drawn by the env in
``[10**9, 2**62)``) and then flown greedily on held-out missions of the same
prior with seeds ``TUNE_SEED0 + i`` (also >= 10**9, so no evaluation or
benchmark seed, all below 10**6, is ever seen while tuning). Printed per
candidate: completion rate and mean objective (5) of the greedy flights,
pooled interference, and the training curve (completion and objective of the
first and last tenth of the training episodes) -- the table the defaults
came from.

The suspected cause of PPO never completing at 100k decisions with the
first defaults is the reward's scale: a mission's return is of order minus
its decision count (hundreds), SB3 clips the gradient of the policy and value
losses together (``max_grad_norm=0.5``), so the value loss's gradient takes
the whole norm and the policy barely moves. The candidates vary the reward
scale, the discount and PPO's rollout length.

Usage: ``python -m benchmarks.tune_rl [--quick] [--timesteps N] [--workers 2]``.
``--quick``: 40_000 decisions per candidate, 20 held-out missions; full:
150_000 and 50.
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

TUNE_SEED0 = 1_500_000_000  # held-out tuning missions: seeds >= 10**9, like training
QUICK_TIMESTEPS, FULL_TIMESTEPS = 40_000, 150_000
QUICK_MISSIONS, FULL_MISSIONS = 20, 50

# (name, algo, hyperparameter overrides, env overrides[, training missions' N and J])
CANDIDATES: list[tuple] = [
    ("ppo-first", "ppo", {}, {"reward_scale": 1.0}),
    ("ppo-scale0.05", "ppo", {}, {"reward_scale": 0.05}),
    ("ppo-scale0.05-g0.99", "ppo", {"gamma": 0.99}, {"reward_scale": 0.05}),
    ("ppo-scale0.05-n2048", "ppo", {"n_steps": 2048}, {"reward_scale": 0.05}),
    ("dqn-first", "dqn", {}, {"reward_scale": 1.0}),
    ("dqn-scale0.05", "dqn", {}, {"reward_scale": 0.05}),
    # trained on N in 4..10 rather than 10 alone: a policy trained at N = 10 never saw
    # empty target slots, and flew none of the smoke suite's N = 5 missions to the end
    ("dqn-n4to10", "dqn", {}, {}, {"regions": (4, 10), "jammers": (1, 3)}),
]


def _tenth(curve: dict, first: bool) -> dict:
    n = len(curve["timestep"])
    k = max(n // 10, 1)
    sl = slice(0, k) if first else slice(n - k, n)
    obj = curve["objective"][sl]
    return {"complete": float(np.mean(curve["complete"][sl])) if obj else None,
            "objective": float(np.mean(obj)) if obj else None}


def _candidate(task: tuple) -> dict:
    import torch

    torch.set_num_threads(1)
    from gdbn.datasets.generator import random_scenario
    from gdbn.inference.rl.flight import RlPolicy
    from gdbn.inference.rl.training import train_policy

    (name, algo, hyper, env, *missions), timesteps, n_missions, seed, root = task
    t0 = time.perf_counter()
    m = train_policy(algo, Path(root) / name, timesteps=timesteps, seed=seed,
                     checkpoint_every=10**9, hyperparameters=hyper, env_settings=env,
                     **(missions[0] if missions else {}))
    train_s = time.perf_counter() - t0
    policy = RlPolicy.load(Path(root) / name, algo)
    flights = [policy.fly(random_scenario(10, 3, TUNE_SEED0 + i)) for i in range(n_missions)]
    lam = [random_scenario(10, 3, TUNE_SEED0 + i).objective for i in range(n_missions)]
    objective = [o.lambda_distance * r.path_length_m + o.lambda_interference
                 * r.total_interference_w for o, r in zip(lam, flights, strict=True)]
    return {
        "candidate": name, "algo": algo, "hyperparameters": hyper, "env": env,
        "missions": m["training"],
        "timesteps": m["timesteps"], "train_s": round(train_s, 1),
        "steps_per_s": round(m["timesteps"] / train_s, 1),
        "greedy_complete": float(np.mean([r.complete for r in flights])),
        "greedy_objective_mean": float(np.mean(objective)),
        "greedy_interference_w": float(sum(r.total_interference_w for r in flights)),
        "curve_first_tenth": _tenth(m["curve"], True),
        "curve_last_tenth": _tenth(m["curve"], False),
        "episodes": len(m["curve"]["timestep"]),
    }


def run(quick: bool = True, timesteps: int | None = None, workers: int = 2, seed: int = 0,
        only: list[str] | None = None, out: str | None = None) -> dict:
    timesteps = timesteps or (QUICK_TIMESTEPS if quick else FULL_TIMESTEPS)
    n_missions = QUICK_MISSIONS if quick else FULL_MISSIONS
    chosen = [c for c in CANDIDATES if not only or c[0] in only]
    with tempfile.TemporaryDirectory() as tmp:
        root = out or tmp  # with --out the bundles are kept (and a rerun resumes them)
        tasks = [(c, timesteps, n_missions, seed, root) for c in chosen]
        with ProcessPoolExecutor(workers) as ex:
            rows = list(ex.map(_candidate, tasks))
    return {"timesteps_per_candidate": timesteps, "training_seed": seed,
            "tuning_missions": f"random_scenario(10, 3, {TUNE_SEED0} + i), i < {n_missions}",
            "rows": rows}


def _table(result: dict) -> str:
    head = (f"{'candidate':24s} {'steps':>7s} {'cmpl':>5s} {'obj':>9s} {'I_w':>10s} "
            f"{'curve cmpl first->last':>23s} {'steps/s':>8s}")
    lines = [head]
    for r in result["rows"]:
        a, b = r["curve_first_tenth"], r["curve_last_tenth"]
        lines.append(
            f"{r['candidate']:24s} {r['timesteps']:7d} {r['greedy_complete']:5.2f} "
            f"{r['greedy_objective_mean']:9.1f} {r['greedy_interference_w']:10.3g} "
            f"{a['complete'] or 0:10.2f} -> {b['complete'] or 0:5.2f}     {r['steps_per_s']:8.1f}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--timesteps", type=int, default=None)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--only", nargs="*", default=None, help="candidate names to run")
    parser.add_argument("--out", default=None, help="keep the candidates' bundles here")
    args = parser.parse_args(argv)
    result = run(args.quick, args.timesteps, args.workers, args.seed, args.only, args.out)
    print(json.dumps(result, indent=2))
    print(_table(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
