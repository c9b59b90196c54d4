"""Rerun the tuning of the Q-learning baseline's defaults and print its tables.

:data:`gdbn.inference.qlearning.DEFAULT_HYPERPARAMS` records its tuning: one-at-
a-time changes from the chosen setting scored by
:func:`gdbn.inference.qlearning_tuning.tune` on ``random_scenario(N, J, seed)``
with training seeds below 100 000 (disjoint from every evaluation seed:
demos 100 000+, bench_agent 200 000+ and 300 000+, the agent's tuning
500 000-599 999, the smoke suite 2 000 000+, the paper and worlds suites
1 000 000+). This script reruns its two recorded rounds exactly:

- round 3 (``--round 3``): ``training="in_situ"``, the grid
  :data:`~gdbn.inference.qlearning_tuning.TUNING_GRID`, seeds 0..19,
  N in {5, 10}, J in {1, 2, 3} (120 scenarios);
- round 4 (``--round 4``, the default: the current ``training="prior"``):
  the five rows of its table, seeds 0..9, N in {5, 10}, J in {1, 2, 3}.

Rounds 1-2 used an earlier scoring that is not in the repository and are not
rerun. Wall times differ from the recorded ones (a shared machine); scores
are seeded. ``--quick`` scores the chosen setting and the round's first
change on one scenario (N = 5, J = 1, seed 0) only, to check the script
runs: its ranking is not the tuning's.

Run ``python -m benchmarks.tune_qlearning [--round 3|4] [--quick] [--workers 2]``.
"""

from __future__ import annotations

import argparse
from concurrent.futures import ProcessPoolExecutor

from benchmarks.tune_table import mark_default, print_table

ROUND_4 = [
    {},
    {"alpha": 0.2},
    {"alpha": 0.1},
    {"replay_sweeps": 0},
    {"epsilon": (0.3, 0.03)},
]


def main(argv: list[str] | None = None) -> list[dict]:
    """Score the round's grid and print its table; return the rows (best first)."""
    from gdbn.inference.qlearning import DEFAULT_HYPERPARAMS
    from gdbn.inference.qlearning_tuning import TUNING_GRID, tune

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--round", type=int, choices=(3, 4), default=4)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--workers", type=int, default=1)
    args = parser.parse_args(argv)
    if args.round == 3:
        grid, base, seeds = TUNING_GRID, {**DEFAULT_HYPERPARAMS, "training": "in_situ"}, range(20)
    else:
        grid, base, seeds = ROUND_4, dict(DEFAULT_HYPERPARAMS), range(10)
    regions, jammers = (5, 10), (1, 2, 3)
    if args.quick:
        grid, seeds, regions, jammers = grid[:2], range(1), (5,), (1,)
    kwargs = dict(seeds=seeds, n_regions=regions, n_jammers=jammers, base=base)
    if args.workers > 1:
        with ProcessPoolExecutor(args.workers) as pool:
            rows = tune(grid, executor=pool, **kwargs)
    else:
        rows = tune(grid, **kwargs)
    for r in rows:
        r["change"] = ", ".join(f"{k} {v}" for k, v in r["params"].items()) or "none"
    mark_default(rows, lambda r: not r["params"])
    n = len(list(seeds)) * len(regions) * len(jammers)
    print_table(
        f"Q-learning tuning round {args.round} ({base['training']}, {n} scenarios, seeds "
        f"{min(seeds)}..{max(seeds)}, N {list(regions)}, J {list(jammers)}); best first",
        rows,
        ["default", "change", "complete_rate", "mean_objective_ratio", "mean_interference_w",
         "max_jammed_steps"],
    )
    return rows


if __name__ == "__main__":
    main()
