"""The paper's evaluation: `gdbn evaluate --suite paper`, timed, with its claims checked.

Trains the world model the way a user would (``gdbn generate`` K = 1000
missions, N = 10, J = 3, dataset seed 0; ``gdbn train``), then runs
``gdbn evaluate --suite paper --workers 2`` in a fresh process: expert,
active inference (bai), Q-learning trained on the jammer prior and Q-learning
trained in situ, plus the jammer-unaware reference, on
14 points x 20 seeds (N in 5..30 at J = 3; J in 1..8 at N = 10; scenario
seeds 1_000_000 + 1000 k + i, checked disjoint from the training missions).

Target: the evaluation finishes in <= 20 minutes on this 2-core machine.
Reports the suite's checks at every point (interference reduction >= 0.95,
interference <= 0.3x Q-learning's and, as a target, in-situ Q-learning's
final flight's; completion time <= 1.10x the expert's,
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


def _gdbn(*args: str) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "gdbn.cli", *args], check=True)
    return time.perf_counter() - t0


def run(quick: bool = False) -> dict:
    suite = "smoke" if quick else "paper"
    missions = 200 if quick else 1000
    root = OUT / suite
    shutil.rmtree(root, ignore_errors=True)
    root.mkdir(parents=True)
    gen_s = _gdbn("generate", "--missions", str(missions), "--regions", "10", "--jammers", "3",
                  "--seed", "0", "--workers", "2", "--out", str(root / "data"))
    train_s = _gdbn("train", "--data", str(root / "data"), "--out", str(root / "model"))
    eval_s = _gdbn("evaluate", "--suite", suite, "--model", str(root / "model"), "--out",
                   str(root / "results"), "--workers", "2", "--no-progress")
    shutil.rmtree(root / "data")  # 160 MB of demonstrations; the model stays
    summary = json.loads((root / "results" / "summary.json").read_text())
    table: dict[str, dict] = {}
    for r in summary["points"]:
        if r["metric"] in ("total_interference_w", "completion_time_s", "learning_interference_w",
                           "interference_reduction_pooled", "interference_ratio_vs_qlearning",
                           "interference_ratio_vs_qlearning_insitu",
                           "interference_ratio_vs_qlearning_insitu_learning",
                           "time_ratio_vs_expert", "loc_rmse_m", "loc_rmse_posterior_mean_m",
                           "complete", "wall_time_s"):
            table.setdefault(r["point"], {})[f"{r['policy']}.{r['metric']}"] = r["mean"]
    missed = [c for c in summary["checks"] if not c["passed"]]
    return {
        "suite": suite,
        "train_missions": missions,
        "generate_seconds": round(gen_s, 1),
        "train_seconds": round(train_s, 1),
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


if __name__ == "__main__":
    print(json.dumps(run(quick="--quick" in sys.argv), indent=2))
