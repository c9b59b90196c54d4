"""Rerun a one-at-a-time sweep of the agent's pricing constants on its tuning seeds.

The README states that the agent (and the localiser it runs) were tuned on
scenario seeds 500 000-599 999; the rounds, grids and tables of that tuning
were not recorded in the repository, so they cannot be rerun exactly. This
script is a fresh sweep on those seeds that shows whether the current
defaults of :class:`gdbn.inference.agent.ActiveInferenceAgent` (read from its
signature, so it marks whatever the defaults are now) are still the choice:
each row changes one constant from the defaults - ``violation_cost_m``,
``switch_margin_m``, ``replan_every``, ``exit_m``, ``inside_mass_min``,
``rescue_after_steps`` - and flies the same scenarios.

Scenarios: ``random_scenario(10, J, 500_000 + i)`` with ``J = 1 + i % 5``,
i < 20 (``--quick``: i < 1), disjoint from every evaluation seed (demos
100 000+, bench_agent 200 000+ and 300 000+, the paper and worlds suites
1 000 000+, the smoke suite 2 000 000+: inference/suites/*.toml; Q-learning's
tuning below 100 000). The world model is trained as bench_agent's
(``generate_dataset(seed=0)``, 1000 missions; ``--quick``: 60; or ``--world DIR``). Score, per
row: completion rate, then the mean over scenarios of objective (5) of the
agent over the expert's (``length + lambda_2 / lambda_1 * interference``),
lower first; beside them the pooled interference reduction vs the straight
unaware tour and the completion time over the expert's.

Run ``python -m benchmarks.tune_agent [--quick] [--scenarios 20]``.
"""

from __future__ import annotations

import argparse
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from benchmarks.tune_table import mark_default, one_at_a_time, print_table, signature_defaults

SEED_BASE = 500_000
#: One-at-a-time alternatives to each default (either side of it where it is a number).
ALTERNATIVES = {
    "violation_cost_m": (25.0, 100.0),
    "switch_margin_m": (5.0, 20.0),
    "replan_every": (2, 8),
    "exit_m": (None, 5.0),
    "inside_mass_min": (None, 0.8),
    "rescue_after_steps": (5, 20),
}
_WORLD = None


def _init(model_dir: str) -> None:
    import torch

    global _WORLD
    torch.set_num_threads(1)
    from gdbn.models.world import WorldModel

    _WORLD = WorldModel.load(model_dir)


def _fly(task: tuple[dict, int, int]) -> dict:
    from gdbn.datasets.generator import random_scenario
    from gdbn.inference.agent import ActiveInferenceAgent
    from gdbn.inference.baselines import fly_expert, fly_unaware

    override, seed, n_jammers = task
    s = random_scenario(10, n_jammers, seed)
    agent = ActiveInferenceAgent(_WORLD, n_particles=1000, seed=0, **override).fly(s)
    expert, unaware = fly_expert(s), fly_unaware(s)
    k = s.objective.lambda_interference / max(s.objective.lambda_distance, 1e-12)
    return {
        "complete": agent.complete,
        "objective_ratio": (agent.path_length_m + k * agent.total_interference_w)
        / (expert.path_length_m + k * expert.total_interference_w),
        "agent_i": agent.total_interference_w,
        "unaware_i": unaware.total_interference_w,
        "time_ratio": agent.completion_time_s / expert.completion_time_s,
    }


def defaults() -> dict:
    """The agent's current defaults of the swept constants."""
    from gdbn.inference.agent import ActiveInferenceAgent

    return signature_defaults(ActiveInferenceAgent, ALTERNATIVES)


def grid(quick: bool = False) -> list[dict]:
    """The rows: no change, then each constant's alternatives."""
    return one_at_a_time(ALTERNATIVES, quick)


def main(argv: list[str] | None = None) -> list[dict]:
    """Fly the sweep, print its table (best first) and return the rows."""
    from gdbn.datasets.generate import generate_dataset
    from gdbn.models.world import WorldModel

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--scenarios", type=int, default=20)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--world", type=Path, default=None,
                        help="a saved world model to fly instead of training one")
    args = parser.parse_args(argv)
    n = 1 if args.quick else args.scenarios
    if not 1 <= n <= 100_000:
        raise ValueError(f"--scenarios must be in 1..100000 (seeds 500000-599999); got {n}")
    scen = [(SEED_BASE + i, 1 + i % 5) for i in range(n)]
    overrides = grid(args.quick)
    with tempfile.TemporaryDirectory(prefix="tune_agent_") as tmp:
        root = Path(tmp)
        model = args.world
        if model is None:
            generate_dataset(root / "data", missions=60 if args.quick else 1000, regions=10,
                             jammers=3, seed=0, workers=2, progress=False)
            model = root / "model"
            WorldModel.fit(root / "data", random_state=0).save(model)
        tasks = [(o, s, j) for o in overrides for s, j in scen]
        with ProcessPoolExecutor(args.workers, initializer=_init,
                                 initargs=(str(model),)) as ex:
            flights = list(ex.map(_fly, tasks))
    rows = []
    for i, o in enumerate(overrides):
        f = flights[i * n:(i + 1) * n]
        iu = sum(r["unaware_i"] for r in f)
        rows.append({
            "change": ", ".join(f"{k} {v}" for k, v in o.items()) or "none",
            "complete_rate": float(np.mean([r["complete"] for r in f])),
            "objective_ratio": float(np.mean([r["objective_ratio"] for r in f])),
            "reduction_pooled": 1 - sum(r["agent_i"] for r in f) / iu if iu > 0 else float("nan"),
            "time_ratio": float(np.mean([r["time_ratio"] for r in f])),
            "override": o,
        })
    rows.sort(key=lambda r: (-r["complete_rate"], r["objective_ratio"]))
    mark_default(rows, lambda r: not r["override"])
    print_table(
        f"Agent pricing sweep, N = 10, seeds {SEED_BASE}..{SEED_BASE + n - 1} "
        f"(defaults {defaults()}); best first",
        rows, ["default", "change", "complete_rate", "objective_ratio", "reduction_pooled",
               "time_ratio"],
    )
    return rows


if __name__ == "__main__":
    main()
