"""Sweep the localiser's options on replays of the agent's own flights, tuning seeds.

The README states that the localiser was tuned with the agent on scenario
seeds 500 000-599 999; the grids and tables were not recorded in the
repository, so that tuning cannot be rerun exactly. This script is a fresh,
one-at-a-time sweep around the current defaults of
:class:`gdbn.inference.localisation.JammerLocaliser` (read from its
signature): ``theta_star_delta_nats``, ``merge_distance_m``,
``n_mcmc_steps``, ``ess_threshold``, ``defensive_prob``, ``regenerate``,
``arc_move_prob`` and ``constraint_move_prob`` (issue 14's moves along the
arc of centres a touch allows).

It flies the agent once per scenario with its defaults, then replays the
recorded positions and SINR through a fresh localiser per row (open loop:
the agent's path does not change with the row, which isolates the
localiser's options from the agent's reaction to them; the closed loop is
``benchmarks/tune_agent.py``'s). Scores, pooled over scenarios, with the one
matching of :func:`gdbn.inference.matching.match_flight`: encountered
jammers, missed, spurious estimates, theta* RMSE over the matched ones, the
fraction of the encountered within 10 m, the RMS posterior spread and the
coverage of the 90% region over the encountered jammers
(:func:`gdbn.inference.posterior_region.flight_calibration`), and the
localiser's milliseconds per replayed step; rows are ranked by fewest
missed, then RMSE.

Scenarios: ``random_scenario(10, J, 500_000 + i)``, ``J = 1 + i % 5``, i < 10
(``--quick``: i < 1), disjoint from every evaluation seed (demos 100 000+,
bench_agent 200 000+/300 000+, the paper and worlds suites 1 000 000+, the
smoke suite 2 000 000+; Q-learning's tuning below 100 000). World model as
bench_agent's (``generate_dataset(seed=0)``, 1000 missions; ``--quick``: 60),
or ``--world DIR`` (a saved world model).

Run ``python -m benchmarks.tune_localiser [--quick] [--scenarios 10]``.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from benchmarks.tune_table import mark_default, one_at_a_time, print_table, signature_defaults

SEED_BASE = 500_000
ALTERNATIVES = {
    "theta_star_delta_nats": (0.0, 3.0),
    "merge_distance_m": (5.0, 20.0),
    "n_mcmc_steps": (4, 16),
    "ess_threshold": (0.3, 0.7),
    "defensive_prob": (0.05, 0.2),
    "regenerate": (False,),
    "arc_move_prob": (0.0, 1.0),
    "constraint_move_prob": (0.0, 0.5),
}


def defaults() -> dict:
    """The localiser's current defaults of the swept options."""
    from gdbn.inference.localisation import JammerLocaliser

    return signature_defaults(JammerLocaliser, ALTERNATIVES)


def grid(quick: bool = False) -> list[dict]:
    """The rows: no change, then each option's alternatives."""
    return one_at_a_time(ALTERNATIVES, quick)


def replay(world, scenario, record, override: dict) -> dict:
    """Localise a recorded flight with the agent's priors and ``override``; match to the truth."""
    from gdbn.inference.localisation import JammerLocaliser
    from gdbn.inference.matching import match_flight
    from gdbn.inference.posterior_region import flight_calibration

    # the agent's priors (Belief.prior, inference/agent/state.py): the motion tokens' types
    tokens = [t for t in world.motion.tokens if t[0] > 0]
    radii = sorted({float(r) for r, _ in tokens}) or [50.0]
    powers = sorted({float(p) for _, p in tokens}) or [0.2, 0.5, 1.0]
    known = scenario.model_copy(update={"jammers": []})
    loc = JammerLocaliser(known, n_particles=1000, radius_prior_m=radii,
                          power_prior_w=powers, seed=0, **override)
    traj = np.asarray(record.trajectory, dtype=float)
    t0 = time.perf_counter()
    for t, (pos, z) in enumerate(zip(traj, record.sinr_db, strict=True)):
        d = traj[t] - traj[t - 1] if t else np.zeros(2)
        heading = d / np.hypot(*d) if t and np.hypot(*d) > 0 else None
        loc.observe(pos, float("nan") if z is None else z, t, heading=heading)
    estimates = loc.estimates(flush=True)
    wall_s = time.perf_counter() - t0
    est = [e["position"] for e in estimates]
    m = match_flight(traj, scenario.jammers, np.reshape(est, (-1, 2)))
    scored = m.encountered & (m.estimate_of >= 0)
    trackers = []
    for e in estimates:
        parts, logw = loc.posterior(e["tracker"])
        trackers.append({"xy": parts["jammer_xy"].numpy(), "log_weights": logw.numpy()})
    cal = flight_calibration(trackers, m, [j.position for j in scenario.jammers])
    return {"encountered": int(m.encountered.sum()),
            "missed": int((m.encountered & (m.estimate_of < 0)).sum()),
            "spurious": int(m.spurious.sum()), "errors": m.error_m[scored].tolist(),
            "spreads": cal["spread_m"][scored].tolist(), "covered": cal["n_covered"],
            "steps": len(traj), "wall_s": wall_s}


def _table(overrides: list[dict], results: list[list[dict]]) -> list[dict]:
    rows = []
    for o, res in zip(overrides, results, strict=True):
        err = np.array([e for r in res for e in r["errors"]])
        spread = np.array([e for r in res for e in r["spreads"]])
        enc = sum(r["encountered"] for r in res)
        rows.append({
            "change": ", ".join(f"{k} {v}" for k, v in o.items()) or "none",
            "encountered": enc,
            "missed": sum(r["missed"] for r in res),
            "spurious": sum(r["spurious"] for r in res),
            "rmse_m": float(np.sqrt(np.mean(err**2))) if err.size else float("nan"),
            "within_10m": float((err <= 10).sum() / enc) if enc else float("nan"),
            "spread_rms_m": float(np.sqrt(np.mean(spread**2))) if spread.size else float("nan"),
            "coverage_90": sum(r["covered"] for r in res) / enc if enc else float("nan"),
            "ms_per_step": 1000.0 * sum(r["wall_s"] for r in res) / sum(r["steps"] for r in res),
            "override": o,
        })
    rows.sort(key=lambda r: (r["missed"], r["rmse_m"]))
    return mark_default(rows, lambda r: not r["override"])


def main(argv: list[str] | None = None) -> list[dict]:
    """Fly, replay every row, print the table (best first) and return the rows."""
    from gdbn.datasets.generate import generate_dataset
    from gdbn.datasets.generator import random_scenario
    from gdbn.inference.agent import ActiveInferenceAgent
    from gdbn.models.world import WorldModel

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--scenarios", type=int, default=10)
    parser.add_argument("--world", type=Path, default=None,
                        help="a saved world model to fly instead of training one")
    args = parser.parse_args(argv)
    n = 1 if args.quick else args.scenarios
    if not 1 <= n <= 100_000:
        raise ValueError(f"--scenarios must be in 1..100000 (seeds 500000-599999); got {n}")
    torch.set_num_threads(1)
    overrides = grid(args.quick)
    if args.world is not None:
        world = WorldModel.load(args.world)
    else:
        with tempfile.TemporaryDirectory(prefix="tune_localiser_") as tmp:
            data = generate_dataset(Path(tmp) / "data", missions=60 if args.quick else 1000,
                                    regions=10, jammers=3, seed=0, workers=2, progress=False)
            world = WorldModel.fit(data, random_state=0)
    results: list[list[dict]] = [[] for _ in overrides]
    for i in range(n):
        s = random_scenario(10, 1 + i % 5, SEED_BASE + i)
        rec = ActiveInferenceAgent(world, n_particles=1000, seed=0).fly(s)
        for row, o in zip(results, overrides, strict=True):
            row.append(replay(world, s, rec, o))
    rows = _table(overrides, results)
    print_table(
        f"Localiser sweep on replayed agent flights, N = 10, seeds {SEED_BASE}.."
        f"{SEED_BASE + n - 1} (defaults {defaults()}); best first",
        rows, ["default", "change", "encountered", "missed", "spurious", "rmse_m",
               "within_10m", "spread_rms_m", "coverage_90", "ms_per_step"],
    )
    return rows


if __name__ == "__main__":
    main()
