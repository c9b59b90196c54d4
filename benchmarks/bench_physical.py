"""Physical jamming end to end: bai against the expert on `worlds/physical.toml` missions.

Flies the active-inference agent (bai, the worlds suite's 1000 particles)
and the full-knowledge expert on ``scenario_from_world(physical, N=10, J=3,
seed)`` for tuning seeds 8 000 000 + i (never evaluated by a suite), scores
every flight with the suite's own row (``gdbn.inference.evaluation_results._row``:
objective (5), steps with the true SINR below Gamma_min, the one-to-one
matching of :mod:`gdbn.inference.matching`) and prints, as JSON, the worlds
suite's physical figures for bai against the expert: the objective ratio
(sum over sum; requirement <= 1.10), the below-floor excess (share minus the
expert's; requirement <= +0.01), the completion-time ratio (<= 1.15), the
RMSE of the matched estimates (<= 20 m, target 10 m), jammers missed and
spurious trackers, and bai's wall time per flight and per step.

The model is trained the way the task brief says (from the worktree root)::

    gdbn generate --world worlds/physical.toml --missions 300 --regions 10 \
        --jammers 3 --seed 0 --workers 1 --out out/phys/data
    gdbn train --data out/phys/data --out out/phys/model

Run ``python -m benchmarks.bench_physical [--model out/phys/model] [--seeds 3]
[--particles 1000] [--profile] [--localiser-only]``; ``--profile`` prints
the top of a cProfile of the first bai flight (cumulative time);
``--localiser-only`` feeds the localiser the expert's paths with noisy SINR
instead (:func:`localise_expert_paths`: localisation without the agent).
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import math
import pstats
import time

import numpy as np
import torch

WORLD = "worlds/physical.toml"
SEED0 = 8_000_000


def _rows(model_dir: str, seeds: int, particles: int, profile: bool) -> list[dict]:
    from gdbn.datasets.generator import scenario_from_world
    from gdbn.datasets.world import load_world
    from gdbn.inference.agent import ActiveInferenceAgent
    from gdbn.inference.baselines import fly_expert
    from gdbn.inference.evaluation_models import world_model
    from gdbn.inference.evaluation_results import _row

    world = load_world(WORLD)
    wm = world_model(model_dir)
    rows = []
    for i in range(seeds):
        sc = scenario_from_world(world, 10, 3, SEED0 + i)
        for policy in ("expert", "bai"):
            task = {"point": "physical", "sweep": "", "x": 0.0, "seed_index": i,
                    "policy": policy}
            t0 = time.perf_counter()
            if policy == "bai":
                agent = ActiveInferenceAgent(wm, n_particles=particles, seed=0)
                if profile and i == 0:
                    prof = cProfile.Profile()
                    record = prof.runcall(agent.fly, sc)
                    out = io.StringIO()
                    pstats.Stats(prof, stream=out).sort_stats("cumulative").print_stats(30)
                    print(out.getvalue())
                else:
                    record = agent.fly(sc)
            else:
                record = fly_expert(sc)
            row = _row(task, sc, record)
            row["wall_s"] = time.perf_counter() - t0
            rows.append(row)
            print(json.dumps({k: row[k] for k in (
                "seed_index", "policy", "objective", "below_floor_steps", "steps",
                "completion_time_s", "loc_rmse_m", "n_jammers_missed", "n_spurious",
                "jammers", "n_encountered", "wall_s")}), flush=True)
    return rows


def localise_expert_paths(seeds: int, particles: int) -> dict:
    """Feed the localiser the expert's path with noisy SINR; theta* errors and ms per step.

    Isolates localisation from motion: the observations are the true SINR
    (eq. 4, every jammer) along the expert's flown path plus N(0, sigma)
    noise (seeded), the priors the world's jammer types.
    """
    from gdbn.datasets.channel import Channel
    from gdbn.datasets.generator import scenario_from_world
    from gdbn.datasets.world import load_world
    from gdbn.inference.baselines import fly_expert
    from gdbn.inference.localisation import JammerLocaliser
    from gdbn.inference.matching import match_estimates

    world = load_world(WORLD)
    errors, missed, spurious, steps, wall = [], 0, 0, 0, 0.0
    for i in range(seeds):
        sc = scenario_from_world(world, 10, 3, SEED0 + i)
        traj = np.asarray(fly_expert(sc).trajectory, dtype=float)
        z = Channel(sc).evaluate(torch.from_numpy(traj), start_step=0).sinr_db.numpy()
        z = z + sc.channel.sinr_noise_db * np.random.default_rng(i).standard_normal(len(z))
        loc = JammerLocaliser.for_world(sc, world, particles, seed=i)
        t0 = time.perf_counter()
        for t, (xy, zt) in enumerate(zip(traj, z, strict=True)):
            loc.observe(xy, float(zt), t)
        est = np.array([e["position"] for e in loc.estimates(flush=True)]).reshape(-1, 2)
        wall += time.perf_counter() - t0
        steps += len(traj)
        true = np.array([j.position for j in sc.jammers]).reshape(-1, 2)
        m = match_estimates(true, [j.radius_m for j in sc.jammers], est)
        errors.extend(m.matched_errors_m.tolist())
        missed += m.n_missed
        spurious += m.n_spurious
        print(json.dumps({"seed_index": i, "jammers": len(true), "trackers": len(est),
                          "errors_m": [round(e, 1) for e in m.matched_errors_m.tolist()],
                          "missed": m.n_missed, "spurious": m.n_spurious}), flush=True)
    return {"loc_rmse_m": float(np.sqrt(np.mean(np.square(errors)))) if errors else math.nan,
            "missed": missed, "spurious": spurious, "ms_per_step": 1000.0 * wall / steps}


def _summary(rows: list[dict]) -> dict:
    bai = [r for r in rows if r["policy"] == "bai"]
    exp = [r for r in rows if r["policy"] == "expert"]

    def total(rs, key):
        return float(sum(r[key] for r in rs))

    errors = [e for r in bai for e, enc in zip(r["jammer_error_m"], r["jammer_encountered"],
                                               strict=True) if enc and math.isfinite(e)]
    return {
        "flights": len(bai),
        "objective_ratio_vs_expert": total(bai, "objective") / total(exp, "objective"),
        "below_floor_excess_vs_expert": total(bai, "below_floor_steps") / total(bai, "steps")
        - total(exp, "below_floor_steps") / total(exp, "steps"),
        "time_ratio_vs_expert": total(bai, "completion_time_s") / total(exp, "completion_time_s"),
        "loc_rmse_m": float(np.sqrt(np.mean(np.square(errors)))) if errors else math.nan,
        "jammers_missed": int(total(bai, "n_jammers_missed")),
        "spurious": int(total(bai, "n_spurious")),
        "complete": int(sum(r["complete"] for r in bai)),
        "bai_wall_s_per_flight": total(bai, "wall_s") / len(bai),
        "bai_ms_per_step": 1000.0 * total(bai, "wall_s") / total(bai, "steps"),
    }


def main(argv: list[str] | None = None) -> dict:
    """Fly the seeds, print one JSON line per flight and the summary; return the summary."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="out/phys/model")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--particles", type=int, default=1000)
    ap.add_argument("--profile", action="store_true")
    ap.add_argument("--localiser-only", action="store_true",
                    help="feed the expert's paths to the localiser; no agent flights")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    if args.localiser_only:
        summary = localise_expert_paths(args.seeds, args.particles)
        print(json.dumps(summary, indent=2))
        return summary
    rows = _rows(args.model, args.seeds, args.particles, args.profile)
    summary = _summary(rows)
    print(json.dumps(summary, indent=2))
    return summary


if __name__ == "__main__":
    main()
