"""Expert optimizer benchmark: tour gaps, H1 path quality, and time per mission.

Figures (all seeded, so a rerun gives the same quality numbers; times vary):

- ``tour_vs_exact``: 2-opt/Or-opt (nearest-neighbour start) against Held-Karp on
  missions with N = 4..10 regions (done-when: mean gap <= 1%).
- ``tour_vs_lkh``: the same heuristic against LKH-3 (``elkai``, the ``lkh``
  extra) at N = 50 (target: mean gap <= 3%); ``None`` with a reason when
  ``elkai`` is not importable.
- ``h1``: on random_scenario layouts (N = 10, J = 1..5, seeds 10_000 + k), the
  mean H1/H0 length ratio (target <= 1.03), the fraction of H1 paths with zero
  interference, feasible, and both (measured with the true channel).
- ``timing``: expert wall time per mission (planner, both hypotheses, H1 tour,
  evasive legs, resampling, channel evaluation) at N = 10, J = 3 on one core,
  and the projection for the dataset generator's K = 1000 missions on 2 workers.

Run ``python -m benchmarks.bench_expert [--quick]``; it prints JSON.
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np
import torch

from gdbn.datasets.channel import Channel
from gdbn.datasets.expert import ExpertPlanner, expert_demonstrations
from gdbn.datasets.generator import random_scenario
from gdbn.datasets.tour import distance_matrix, held_karp, solve_tour, tour_cost


def _nodes(n_regions: int, seed: int) -> np.ndarray:
    sc = random_scenario(n_regions, 0, seed)
    return np.array([sc.start] + [t.position for t in sc.targets])


def tour_vs_exact(n_instances: int) -> dict:
    gaps = []
    for k in range(n_instances):
        cost = distance_matrix(_nodes(4 + k % 7, seed=1_000 + k))
        exact, _ = held_karp(cost)
        gaps.append(tour_cost(solve_tour(cost), cost) / exact - 1.0)
    gaps = np.array(gaps)
    return {
        "instances": n_instances,
        "regions": "4..10",
        "mean_gap": float(gaps.mean()),
        "max_gap": float(gaps.max()),
        "fraction_optimal": float(np.mean(gaps < 1e-9)),
    }


def tour_vs_lkh(n_instances: int, n_regions: int = 50, runs: int = 10) -> dict | None:
    try:
        import elkai
    except ImportError as exc:  # the optional `lkh` extra
        return {"value": None, "reason": f"elkai not importable: {exc}"}
    gaps, t_2opt, t_lkh = [], [], []
    for k in range(n_instances):
        cost = distance_matrix(_nodes(n_regions, seed=2_000 + k))
        t0 = time.perf_counter()
        tour = solve_tour(cost)
        t1 = time.perf_counter()
        # LKH reads integer weights: millimetres keep the rounding below 1e-6 relative.
        ints = np.rint(cost * 1000.0).astype(np.int64).tolist()
        lkh = elkai.DistanceMatrix(ints).solve_tsp(runs=runs)[:-1]
        t2 = time.perf_counter()
        assert sorted(lkh) == list(range(cost.shape[0]))
        gaps.append(tour_cost(tour, cost) / tour_cost(np.array(lkh), cost) - 1.0)
        t_2opt.append(t1 - t0)
        t_lkh.append(t2 - t1)
    gaps = np.array(gaps)
    return {
        "instances": n_instances,
        "regions": n_regions,
        "lkh_runs": runs,
        "mean_gap": float(gaps.mean()),
        "max_gap": float(gaps.max()),
        "min_gap": float(gaps.min()),
        "two_opt_ms": 1e3 * float(np.mean(t_2opt)),
        "lkh_ms": 1e3 * float(np.mean(t_lkh)),
    }


def h1_quality(n_scenarios: int) -> dict:
    ratios, zero, feasible, evasive = [], [], [], []
    for k in range(n_scenarios):
        sc = random_scenario(10, 1 + k % 5, 10_000 + k)
        d0, d1 = expert_demonstrations(sc)
        trace = Channel(sc).evaluate(torch.as_tensor(d1.path_xy))
        ratios.append(d1.length_m / d0.length_m)
        zero.append(trace.total_interference_w.item() == 0.0)
        feasible.append(bool((trace.sinr_db >= sc.channel.sinr_min_db).all()))
        evasive.append(int(d1.leg_evasive.sum()))
    ratios = np.array(ratios)
    zero, feasible = np.array(zero), np.array(feasible)
    return {
        "scenarios": n_scenarios,
        "regions": 10,
        "jammers": "1..5",
        "mean_length_ratio": float(ratios.mean()),
        "max_length_ratio": float(ratios.max()),
        "fraction_zero_interference": float(zero.mean()),
        "fraction_feasible": float(feasible.mean()),
        "fraction_zero_and_feasible": float((zero & feasible).mean()),
        "mean_evasive_legs": float(np.mean(evasive)),
    }


def timing(n_missions: int, jamming: str = "gated") -> dict:
    scenarios = []
    for k in range(n_missions):
        sc = random_scenario(10, 3, 50_000 + k)
        if jamming != "gated":
            data = sc.to_dict()
            data["channel"]["jamming"] = jamming
            sc = type(sc).model_validate(data)
        scenarios.append(sc)
    expert_demonstrations(scenarios[0])  # warm-up: imports, first-call caches
    times = []
    for sc in scenarios:
        t0 = time.perf_counter()
        planner = ExpertPlanner(sc)
        planner.demonstrate(0)
        planner.demonstrate(1)
        times.append(time.perf_counter() - t0)
    ms = 1e3 * np.array(times)
    return {
        "missions": n_missions,
        "regions": 10,
        "jammers": 3,
        "jamming": jamming,
        "mean_ms": float(ms.mean()),
        "median_ms": float(np.median(ms)),
        "p95_ms": float(np.percentile(ms, 95)),
        "max_ms": float(ms.max()),
        "projected_k1000_2_workers_s": float(ms.mean() * 1000 / 2 / 1e3),
    }


def run(quick: bool = False) -> dict:
    """Run the expert benchmark and return its figures (see the module docstring)."""
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    out = {
        "benchmark": "expert",
        "quick": quick,
        "python": platform.python_version(),
        "tour_vs_exact": tour_vs_exact(20 if quick else 100),
        "tour_vs_lkh": tour_vs_lkh(3 if quick else 20),
        "h1": h1_quality(20 if quick else 100),
        "timing": timing(30 if quick else 300),
        "timing_physical": timing(3 if quick else 20, jamming="physical"),
    }
    out["wall_s"] = time.perf_counter() - t0
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer instances (CI smoke run)")
    args = parser.parse_args(argv)
    print(json.dumps(run(quick=args.quick), indent=2))


if __name__ == "__main__":
    main()
