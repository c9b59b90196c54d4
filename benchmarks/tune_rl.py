"""Tuning of the deep-RL baselines' defaults: PPO/DQN candidates scored on tuning seeds only.

Reruns the search behind :data:`gdbn.inference.rl.training.DEFAULT_HYPERPARAMS`
and :data:`gdbn.inference.rl.env.ENV_DEFAULTS` (issue 15, "Reproducible
tuning"). Each candidate is trained as the paper suite's bundles are
(``benchmarks/bench_evaluate.py``: missions of the paper's prior with N in
5..30 and J in 1..8, 30 target slots; training seeds >= 10**9), then flown
greedily on the tuning scenarios: the paper suite's 14 points (N in 5..30 at
J = 3, J in 1..8 at N = 10) with seeds ``TUNE_SEED0 + 1000 k + i`` for point
``k``, disjoint from the suite's (1_000_000..1_013_019), bench_agent's
(200_000..) and the agent's tuning seeds (500_000..). The jammer-unaware
straight tour is flown on the same scenarios, and so is a hand-coded policy of
the same observation (always the heading nearest to the first target slot,
the nearest unvisited target, or home when none is left): the trivial
baseline a learner of this observation has to match.

Printed per row: configuration, decisions trained, wall time and steps/s
(measured on the shared machine: the load average is printed with them),
completion %, pooled interference / the unaware tour's on the same scenarios
(over all flights, and over the completed ones against the unaware tour on the
same missions), mean path length / the unaware tour's.

The behaviour-cloned candidates clone the demonstrations the bai agent learns
from (``gdbn generate --missions 1000 --regions 10 --jammers 3 --seed 0``;
generated into a temporary directory unless ``--demonstrations DATA`` names
one).

Usage: ``python -m benchmarks.tune_rl [--quick] [--timesteps N] [--workers 2]
[--demonstrations DATA] [--only NAME ...]``. ``--quick``: 30_000 decisions
per candidate and 2 seeds per point (28 missions); full: 300_000 (the suite's
budget) and 5 (70).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

TUNE_SEED0 = 700_000
QUICK_TIMESTEPS, FULL_TIMESTEPS = 30_000, 300_000
QUICK_SEEDS, FULL_SEEDS = 2, 5
# the paper suite's points (inference/suites/paper.toml), in its order
POINTS = [(n, 3) for n in (5, 10, 15, 20, 25, 30)] + [(10, j) for j in range(1, 9)]
# bench_evaluate.py's training missions (RL_MISSIONS)
SUITE_MISSIONS = {"regions": (5, 30), "jammers": (1, 8)}
SUITE_ENV = {"max_regions": 30}

# (name, algo, hyperparameter overrides, env overrides[, train_policy keyword overrides])
CANDIDATES: list[tuple] = [
    # the previous defaults: gamma 0.999, shaping gamma Phi' - Phi, all 30 target slots
    ("ppo-tour-g0.999", "ppo", {"gamma": 0.999}, {"shaping": "tour", "target_slots": None}),
    ("dqn-tour-g0.999", "dqn", {"gamma": 0.999}, {"shaping": "tour", "target_slots": None}),
    # shaping Phi' - Phi (objective (5)'s undiscounted optimum), gamma 0.99
    ("ppo-progress-g0.99", "ppo", {"gamma": 0.99}, {"target_slots": None}),
    ("dqn-progress-g0.99", "dqn", {"gamma": 0.99}, {"target_slots": None}),
    # behaviour cloning of the first K demonstrations, then RL ("-only": one PPO rollout,
    # no DQN update). DQN explores from 0.1 after a warm start (WARM_START_HYPERPARAMS)
    ("ppo-bc200-only", "ppo", {}, {"target_slots": None},
     {"demonstrations": 200, "timesteps": 1}),
    ("ppo-bc200", "ppo", {}, {"target_slots": None}, {"demonstrations": 200}),
    ("dqn-bc200", "dqn", {}, {"target_slots": None}, {"demonstrations": 200}),
    ("dqn-bc200-only", "dqn", {"learning_starts": 10}, {"target_slots": None},
     {"demonstrations": 200, "timesteps": 1}),
    ("dqn-bc200-lr1e-5", "dqn", {"learning_rate": 1e-5}, {"target_slots": None},
     {"demonstrations": 200}),
    # all 1000 demonstrations: the bai agent's information
    ("ppo-bc1000-only", "ppo", {}, {"target_slots": None},
     {"demonstrations": 1000, "timesteps": 1}),
    # the nearest 10 targets observed (the defaults): N = 30 looks like a denser N = 10
    ("ppo-bc200-only-slots10", "ppo", {}, {}, {"demonstrations": 200, "timesteps": 1}),
    ("ppo-bc200-slots10", "ppo", {}, {}, {"demonstrations": 200}),
    ("dqn-bc200-slots10", "dqn", {}, {}, {"demonstrations": 200}),
]


def tuning_scenarios(seeds_per_point: int) -> list[tuple[int, int, int]]:
    """Return ``(n_regions, n_jammers, seed)`` of every tuning scenario, point by point."""
    return [(n, j, TUNE_SEED0 + 1000 * k + i)
            for k, (n, j) in enumerate(POINTS) for i in range(seeds_per_point)]


def _figures(record) -> dict:
    return {"i": float(record.total_interference_w), "complete": bool(record.complete),
            "len": float(record.path_length_m)}


def _fly_reference(task: tuple[int, int, int]) -> dict:
    """Fly the unaware tour and the hand-coded nearest-slot policy on one tuning scenario."""
    from gdbn.datasets.generator import random_scenario
    from gdbn.inference.baselines import fly_unaware
    from gdbn.inference.records import record_from_env
    from gdbn.inference.rl.env import MissionEnv

    s = random_scenario(*task)
    env = MissionEnv(s, **SUITE_ENV)
    obs, _ = env.reset()
    done = False
    while not done:
        # slot 0 holds the nearest unvisited target (present and not visited), else go home
        goal = obs[10:12] if obs[14] > 0 and obs[13] == 0 else obs[4:6]
        obs, _, terminated, truncated, _ = env.step(int(np.argmax(env.headings @ goal)))
        done = terminated or truncated
    base = env.mission_env
    nearest = record_from_env(base, policy="nearest", sinr_db=[float(v) for v in base.sinr_history],
                              wall_time_s=0.0)
    return {"unaware": _figures(fly_unaware(s)), "nearest-slot (hand-coded)": _figures(nearest)}


def _candidate(task: tuple) -> dict:
    import torch

    torch.set_num_threads(1)
    from gdbn.datasets.generator import random_scenario
    from gdbn.inference.rl.flight import RlPolicy
    from gdbn.inference.rl.training import train_policy

    (name, algo, hyper, env, *extra), timesteps, scenarios, seed, root, demos = task
    kwargs = {**SUITE_MISSIONS, **(extra[0] if extra else {})}
    timesteps = kwargs.pop("timesteps", timesteps)
    if "demonstrations" in kwargs:  # a number of missions of the --demonstrations dataset
        if demos is None:
            raise ValueError(f"--demonstrations: candidate {name!r} clones demonstrations; "
                             f"pass a `gdbn generate` dataset")
        kwargs["demonstrations"] = {"dataset": demos, "missions": kwargs["demonstrations"]}
    t0 = time.perf_counter()
    m = train_policy(algo, Path(root) / name, timesteps=timesteps, seed=seed,
                     checkpoint_every=10**9, hyperparameters=hyper,
                     env_settings={**SUITE_ENV, **env}, **kwargs)
    train_s = time.perf_counter() - t0
    policy = RlPolicy.load(Path(root) / name, algo)
    flights = [_figures(policy.fly(random_scenario(*s))) for s in scenarios]
    return {"candidate": name, "algo": algo, "hyperparameters": hyper, "env": env,
            "training": {k: v for k, v in m["training"].items() if k != "world"},
            "timesteps": m["timesteps"], "train_s": round(train_s, 1),
            "steps_per_s": round((m["timesteps"] - m["resumed_from"]) / train_s, 1),
            "load_average": round(os.getloadavg()[0], 2), "flights": flights,
            "pretraining": m.get("pretraining")}


def _summary(name: str, flights: list[dict], unaware: list[dict]) -> dict:
    iu = sum(u["i"] for u in unaware)
    done = [k for k, f in enumerate(flights) if f["complete"]]
    iu_done = sum(unaware[k]["i"] for k in done)
    return {
        "candidate": name, "complete": float(np.mean([f["complete"] for f in flights])),
        "interference_vs_unaware": sum(f["i"] for f in flights) / iu if iu > 0 else None,
        # an incomplete flight meets less interference by flying less: read this beside it
        "interference_vs_unaware_completed": (sum(flights[k]["i"] for k in done) / iu_done
                                              if iu_done > 0 else None),
        "length_vs_unaware": (sum(f["len"] for f in flights)
                              / sum(u["len"] for u in unaware)),
        # completion per suite point, in POINTS order (where the learner fails)
        "complete_by_point": [float(np.mean(c)) for c in np.array_split(
            [f["complete"] for f in flights], len(POINTS))],
    }


def run(quick: bool = True, timesteps: int | None = None, workers: int = 2, seed: int = 0,
        only: list[str] | None = None, out: str | None = None,
        demonstrations: str | None = None) -> dict:
    """Train and score the candidates (``only``: by name); return the rows of the table."""
    timesteps = timesteps or (QUICK_TIMESTEPS if quick else FULL_TIMESTEPS)
    scenarios = tuning_scenarios(QUICK_SEEDS if quick else FULL_SEEDS)
    chosen = [c for c in CANDIDATES if not only or c[0] in only]
    with tempfile.TemporaryDirectory() as tmp, ProcessPoolExecutor(workers) as ex:
        root = out or tmp  # with --out the bundles are kept (and a rerun resumes them)
        reference = list(ex.map(_fly_reference, scenarios))
        trained = list(ex.map(_candidate, [(c, timesteps, scenarios, seed, root,
                                            demonstrations) for c in chosen]))
    unaware = [r["unaware"] for r in reference]
    rows = [{**_summary(name, [r[name] for r in reference], unaware), "timesteps": 0,
             "train_s": 0.0, "steps_per_s": None, "load_average": None}
            for name in ("unaware", "nearest-slot (hand-coded)")]
    for t in trained:
        info = {k: t[k] for k in ("algo", "hyperparameters", "env", "training", "timesteps",
                                  "train_s", "steps_per_s", "load_average", "pretraining")}
        rows.append({**_summary(t["candidate"], t["flights"], unaware), **info})
    return {"timesteps_per_candidate": timesteps, "training_seed": seed,
            "tuning_scenarios": f"random_scenario(N, J, {TUNE_SEED0} + 1000 k + i) over the "
                                f"paper suite's points k, i < {len(scenarios) // len(POINTS)}",
            "rows": rows}


def _table(result: dict) -> str:
    head = (f"{'configuration':28s} {'decisions':>9s} {'wall s':>7s} {'steps/s':>7s} "
            f"{'load':>5s} {'cmpl %':>6s} {'I/unaw':>7s} {'I/unaw done':>11s} {'len/unaw':>8s}")
    lines = [head]

    def num(value, fmt):
        return format(value, fmt) if value is not None else "-".rjust(len(format(0.0, fmt)))

    for r in result["rows"]:
        lines.append(
            f"{r['candidate']:28s} {r['timesteps']:9d} {r['train_s']:7.0f} "
            f"{num(r['steps_per_s'], '7.0f')} {num(r['load_average'], '5.2f')} "
            f"{100 * r['complete']:6.0f} {num(r['interference_vs_unaware'], '7.2f')} "
            f"{num(r['interference_vs_unaware_completed'], '11.2f')} "
            f"{r['length_vs_unaware']:8.2f}")
    lines.append("")
    lines.append(f"{'completion % by point':28s} " + " ".join(
        f"{f'N{n}J{j}':>6s}" for n, j in POINTS))
    for r in result["rows"]:
        lines.append(f"{r['candidate']:28s} " + " ".join(
            f"{100 * c:6.0f}" for c in r["complete_by_point"]))
    return "\n".join(lines)


def _generate_demonstrations(root: str) -> str:
    """Write the bai agent's demonstrations (``gdbn generate``, K = 1000) under ``root``."""
    out = str(Path(root) / "demonstrations")
    subprocess.run([sys.executable, "-m", "gdbn.cli", "generate", "--missions", "1000",
                    "--regions", "10", "--jammers", "3", "--seed", "0", "--workers", "2",
                    "--out", out, "--no-progress"], check=True, stdout=subprocess.DEVNULL)
    return out


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--timesteps", type=int, default=None)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--only", nargs="*", default=None, help="candidate names to run")
    parser.add_argument("--out", default=None, help="keep the candidates' bundles here")
    parser.add_argument("--json", default=None, help="also write the full result here")
    parser.add_argument("--demonstrations", default=None,
                        help="`gdbn generate --missions 1000 --regions 10 --jammers 3 --seed 0` "
                             "dataset for the behaviour-cloned candidates (default: generated)")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        cloned = any("demonstrations" in (c[4] if len(c) > 4 else {}) for c in CANDIDATES
                     if not args.only or c[0] in args.only)
        demos = args.demonstrations or (_generate_demonstrations(tmp) if cloned else None)
        result = run(args.quick, args.timesteps, args.workers, args.seed, args.only, args.out,
                     demos)
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    print(_table(result))
    return result["rows"]


if __name__ == "__main__":
    main()
