"""Online agent benchmark: the active-inference UAV against the expert and the unaware tour.

Trains a world model on K = 1000 missions (seed 0: mission seeds from
SeedSequence(0)), then flies >= 50 seeded random scenarios (N = 10, J = 1..5,
scenario seeds 200_000 + i, disjoint from training) with the agent, the
full-knowledge expert and the jammer-unaware H0 tour, plus jammer-free
scenarios for the false-detection rate. Reports:

- localisation of theta* over the jammers whose range the UAV entered,
  matched to the estimates one-to-one within 2 radii
  (:func:`gdbn.inference.matching.score_flight`): the number missed (no
  estimate), the RMSE over the matched ones beside it (target <= 10 m; the
  paper reports < 20 m), the spurious estimates, and the agent's own limit
  beside the error: the RMS of its posterior spread ``sqrt(tr Sigma)`` and
  the coverage of its 90% region;
- interference reduction 1 - I_agent / I_unaware (target >= 0.95);
- completion time agent / expert (target <= 1.10);
- false detections per km on jammer-free scenarios (target <= 0.1);
- the online loop's cost per 1 m step at 1000 particles (target <= 0.5 ms).
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

_WORLD = None


def _init(model_dir: str) -> None:
    global _WORLD
    import torch

    torch.set_num_threads(1)
    from gdbn.models.world import WorldModel

    _WORLD = WorldModel.load(model_dir)


def _fly(task: tuple[int, int]) -> dict:
    from gdbn.datasets.generator import random_scenario
    from gdbn.inference.agent import ActiveInferenceAgent
    from gdbn.inference.baselines import fly_expert, fly_unaware
    from gdbn.inference.matching import score_flight

    seed, n_jammers = task
    s = random_scenario(10, n_jammers, seed)
    agent = ActiveInferenceAgent(_WORLD, n_particles=1000, seed=0).fly(s)
    out = {
        "seed": seed,
        "jammers": len(s.jammers),
        "complete": agent.complete,
        "steps": len(agent.trajectory),
        "ms_per_step": 1000.0 * agent.wall_time_s / max(len(agent.trajectory) - 1, 1),
        "agent_i": agent.total_interference_w,
        "agent_len": agent.path_length_m,
        "agent_time": agent.completion_time_s,
        "agent_jammed_steps": agent.jammed_steps,
        "detections": len(agent.detections),
        "km": agent.path_length_m / 1000.0,
    }
    if not s.jammers:
        return out
    expert, unaware = fly_expert(s), fly_unaware(s)
    # one-to-one match within 2 radii (gdbn.inference.matching), the one
    # score of the evaluation, the benchmarks and the demo
    score = score_flight(agent, s.jammers)
    m = score["matching"]
    scored = m.encountered & m.matched
    out.update(
        expert_time=expert.completion_time_s,
        expert_i=expert.total_interference_w,
        unaware_i=unaware.total_interference_w,
        unaware_time=unaware.completion_time_s,
        unaware_complete=unaware.complete,
        errors_m=m.error_m[scored].tolist(),
        errors_mean_m=score["error_mean_m"][scored].tolist(),
        spread_m=score["spread_m"][scored].tolist(),
        encountered=m.n_encountered,
        missed=m.n_missed,
        spurious=m.n_spurious,
        estimates=len(m.spurious),
        covered=score["n_covered"],
        posterior_paired=score["posterior_paired"],
    )
    return out


def _rms(x: np.ndarray) -> float | None:
    return float(np.sqrt(np.mean(x**2))) if x.size else None


def run(quick: bool = False) -> dict:
    from gdbn.datasets.generate import generate_dataset
    from gdbn.inference.matching import DEFAULT_GATE_RADII
    from gdbn.models.world import WorldModel

    n_train = 200 if quick else 1000
    n_eval = 10 if quick else 50
    n_free = 4 if quick else 10
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        generate_dataset(root / "data", missions=n_train, regions=10, jammers=3, seed=0,
                         workers=2, progress=False)
        WorldModel.fit(root / "data", random_state=0).save(root / "model")
        tasks = [(200_000 + i, 1 + i % 5) for i in range(n_eval)]
        tasks += [(300_000 + i, 0) for i in range(n_free)]
        t0 = time.perf_counter()
        with ProcessPoolExecutor(2, initializer=_init, initargs=(str(root / "model"),)) as ex:
            rows = list(ex.map(_fly, tasks))
        fly_s = time.perf_counter() - t0
    jammed = [r for r in rows if r["jammers"]]
    free = [r for r in rows if not r["jammers"]]
    errors = np.array([e for r in jammed for e in r["errors_m"]])
    errors_mean = np.array([e for r in jammed for e in r["errors_mean_m"]])
    spread = np.array([e for r in jammed for e in r["spread_m"]])
    n_enc = sum(r["encountered"] for r in jammed)
    n_missed = sum(r["missed"] for r in jammed)
    n_covered = sum(r["covered"] for r in jammed)
    # coverage over the flights whose record pairs one tracker per estimate
    n_enc_paired = sum(r["encountered"] for r in jammed if r["posterior_paired"])
    i_agent = np.array([r["agent_i"] for r in jammed])
    i_unaware = np.array([r["unaware_i"] for r in jammed])
    ratio = np.array([r["agent_time"] / r["expert_time"] for r in jammed])
    red = [1 - a / u for a, u in zip(i_agent, i_unaware, strict=True) if u > 0]
    by_j = {}
    for j in range(1, 6):
        rj = [r for r in jammed if r["jammers"] == j]
        if rj:
            ia = sum(r["agent_i"] for r in rj)
            iu = sum(r["unaware_i"] for r in rj)
            by_j[j] = {
                "n": len(rj),
                "reduction_pooled": 1 - ia / iu if iu > 0 else None,
                "time_ratio_mean": float(np.mean([r["agent_time"] / r["expert_time"]
                                                   for r in rj])),
            }
    return {
        "train_missions": n_train,
        "scenarios": len(jammed),
        "jammer_free_scenarios": len(free),
        "complete_rate": float(np.mean([r["complete"] for r in rows])),
        "matching": f"one-to-one (linear_sum_assignment) within {DEFAULT_GATE_RADII:g} radii",
        "encountered_jammers": int(n_enc),
        "matched_encountered": int(errors.size),
        "missed_encountered": int(n_missed),
        "estimates": int(sum(r["estimates"] for r in jammed)),
        "spurious_estimates": int(sum(r["spurious"] for r in jammed)),
        # over the matched encountered jammers; missed_encountered beside it
        "rmse_m": _rms(errors),
        "median_error_m": float(np.median(errors)) if errors.size else None,
        "rmse_posterior_mean_m": _rms(errors_mean),
        # over the encountered jammers: a missed one is not within 10 m
        "fraction_within_10m": float(np.sum(errors <= 10) / n_enc) if n_enc else None,
        "target_rmse_m": 10.0,
        # the agent's own uncertainty: RMS of sqrt(tr Sigma) of the matched
        # trackers' weighted particles, and how often the 90% Mahalanobis
        # region holds the truth (over the encountered; a missed one is not)
        "posterior_spread_rms_m": _rms(spread),
        "coverage_90": float(n_covered / n_enc_paired) if n_enc_paired else None,
        "covered_90": int(n_covered),
        "posterior_unpaired_flights": int(sum(not r["posterior_paired"] for r in jammed)),
        "interference_reduction_pooled": float(1 - i_agent.sum() / i_unaware.sum()),
        "interference_reduction_mean": float(np.mean(red)),
        "target_reduction": 0.95,
        "time_ratio_mean": float(ratio.mean()),
        "time_ratio_max": float(ratio.max()),
        "target_time_ratio": 1.10,
        "false_detections_per_km": float(sum(r["detections"] for r in free)
                                         / max(sum(r["km"] for r in free), 1e-9)),
        "target_false_per_km": 0.1,
        "ms_per_step_mean": float(np.mean([r["ms_per_step"] for r in rows])),
        "target_ms_per_step": 0.5,
        "by_jammers": by_j,
        # The interference figure's trivial baseline, explicit: the straight
        # (jammer-unaware H0) tour of the same scenarios, the reference of the
        # reduction above.
        "trivial_baseline": {
            "how": "straight jammer-unaware H0 tour (fly_unaware) of the same scenarios; "
            "its reduction vs itself is 0 by definition",
            "unaware_interference_w_total": float(i_unaware.sum()),
            "unaware_interference_w_mean": float(i_unaware.mean()),
            "agent_interference_w_total": float(i_agent.sum()),
            "unaware_time_ratio_mean": float(np.mean([r["unaware_time"] / r["expert_time"]
                                                      for r in jammed])),
            "unaware_complete_rate": float(np.mean([r["unaware_complete"] for r in jammed])),
        },
        "fly_seconds": round(fly_s, 1),
    }


if __name__ == "__main__":
    print(json.dumps(run(quick="--quick" in sys.argv), indent=2))
