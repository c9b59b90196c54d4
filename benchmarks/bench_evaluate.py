"""The paper's evaluation: `gdbn evaluate --suite paper`, timed, with its claims checked.

Trains the world model the way a user would (``gdbn generate`` K = 1000
missions, N = 10, J = 3, dataset seed 0; ``gdbn train``) and the PPO and DQN
baselines (``gdbn rl train``, ``RL_TIMESTEPS`` decisions each, missions of the
paper's world with N in 5..30 and J in 1..8 so every point of the suite is
in their prior; the two in parallel; skipped with ``--rl-model ppo=DIR
--rl-model dqn=DIR``), then runs ``gdbn evaluate --suite paper --workers 2``
in a fresh process: expert, active inference (bai), Q-learning trained on the
jammer prior and Q-learning trained in situ, PPO, DQN, plus the
jammer-unaware reference, on
14 points x 20 seeds (N in 5..30 at J = 3; J in 1..8 at N = 10; scenario
seeds 1_000_000 + 1000 k + i, checked disjoint from the training missions).

Target: the evaluation finishes in <= 20 minutes on this 2-core machine.
Reports the suite's checks at every point (interference reduction >= 0.95,
interference <= 0.3x Q-learning's and in-situ Q-learning's final flight's,
and, as targets, <= 0.3x PPO's and DQN's; completion time <= 1.10x the expert's,
RMSE <= 20 m and the 10 m target) and a per-point table. The outputs (results,
summary, figures) stay in ``out/bench/evaluate`` (``--quick``: the smoke suite).
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

OUT = Path("out/bench/evaluate")
# decisions per learned baseline (benchmarks/tune_rl.py; ~600 decisions/s on a quiet core),
# after a behaviour-cloning warm start on the 1000 demonstrations of data/ (~3 min on a
# quiet core: 638 s for the 306k replayed decisions at load 7.5 on the 2 cores)
RL_TIMESTEPS = 300_000
RL_MISSIONS = ("--regions", "5-30", "--jammers", "1-8", "--max-regions", "30")


def _gdbn(*args: str) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "gdbn.cli", *args], check=True)
    return time.perf_counter() - t0


def _train_rl(root: Path, given: dict[str, str]) -> tuple[dict[str, str], float]:
    """Train the PPO/DQN bundles the paper suite flies (in parallel), unless given."""
    dirs = {algo: given.get(algo, str(root / f"rl-{algo}")) for algo in ("ppo", "dqn")}
    t0 = time.perf_counter()
    jobs = [subprocess.Popen([sys.executable, "-m", "gdbn.cli", "rl", "train", "--algo", algo,
                              "--timesteps", str(RL_TIMESTEPS), "--seed", "0", *RL_MISSIONS,
                              # warm start from the demonstrations the world model learns from
                              "--demonstrations", str(root / "data"),
                              "--out", dirs[algo], "--no-progress"])
            for algo in dirs if algo not in given]
    for job in jobs:
        if job.wait() != 0:
            raise RuntimeError(f"gdbn rl train failed: {job.args}")
    return dirs, time.perf_counter() - t0


def run(quick: bool = False, rl_models: dict[str, str] | None = None) -> dict:
    suite = "smoke" if quick else "paper"
    missions = 200 if quick else 1000
    root = OUT / suite
    shutil.rmtree(root, ignore_errors=True)
    root.mkdir(parents=True)
    gen_s = _gdbn("generate", "--missions", str(missions), "--regions", "10", "--jammers", "3",
                  "--seed", "0", "--workers", "2", "--out", str(root / "data"))
    train_s = _gdbn("train", "--data", str(root / "data"), "--out", str(root / "model"))
    rl_args, rl_s = [], 0.0
    if not quick:  # the smoke suite flies no learned baseline
        dirs, rl_s = _train_rl(root, rl_models or {})
        rl_args = [a for algo, d in dirs.items() for a in ("--rl-model", f"{algo}={d}")]
    eval_s = _gdbn("evaluate", "--suite", suite, "--model", str(root / "model"), "--out",
                   str(root / "results"), "--workers", "2", "--no-progress", *rl_args)
    shutil.rmtree(root / "data")  # 160 MB of demonstrations; the model stays
    summary = json.loads((root / "results" / "summary.json").read_text())
    table: dict[str, dict] = {}
    for r in summary["points"]:
        if r["metric"] in ("total_interference_w", "completion_time_s", "learning_interference_w",
                           "interference_reduction_pooled", "interference_ratio_vs_qlearning",
                           "interference_ratio_vs_qlearning_insitu",
                           "interference_ratio_vs_qlearning_insitu_learning",
                           "interference_ratio_vs_ppo", "interference_ratio_vs_dqn",
                           "time_ratio_vs_expert", "loc_rmse_m", "loc_rmse_posterior_mean_m",
                           "complete", "wall_time_s"):
            table.setdefault(r["point"], {})[f"{r['policy']}.{r['metric']}"] = r["mean"]
    missed = [c for c in summary["checks"] if not c["passed"]]
    return {
        "suite": suite,
        "train_missions": missions,
        "generate_seconds": round(gen_s, 1),
        "train_seconds": round(train_s, 1),
        "rl_timesteps": None if quick else RL_TIMESTEPS,
        "rl_train_seconds": round(rl_s, 1),
        "evaluate_seconds": round(eval_s, 1),
        "target_evaluate_seconds": 1200,
        "checks_passed": len(summary["checks"]) - len(missed),
        "checks_total": len(summary["checks"]),
        "missed_checks": [
            f"{c['point']} {c['metric']} {c['op']} {c['target']}: {c['value']:.4g}" for c in missed
        ],
        "per_point": table,
        "outputs": str(root / "results"),
    }


def main(argv: list[str] | None = None) -> int:
    import argparse

    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--rl-model", action="append", default=[],
                        help="POLICY=DIR: use this bundle instead of training one")
    args = parser.parse_args(argv)
    given = dict(text.split("=", 1) for text in args.rl_model)
    print(json.dumps(run(args.quick, given), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
