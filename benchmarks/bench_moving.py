"""Moving jammers (issue 13, item 3): localised at the end of the flight and avoided.

Flies the agent (bai), the expert and the jammer-unaware tour on scenarios of
``worlds/moving.toml`` (N = 10, J = 3, seeds 8 000 000 + i: never evaluated)
and prints, per flight and pooled, the figures issue 13 asks of moving
jammers, scored as the worlds suite scores them
(:func:`gdbn.inference.matching.score_flight`: every encountered jammer
against its position at the END of the flight, one-to-one within 2 radii):

- ``missed``: encountered jammers without an estimate (target 0);
- ``spurious_per_flight`` (target <= 0.05);
- ``rmse_end_m``: RMSE of theta* at the end of the flight over the matched
  encountered jammers (target <= 20 m, 10 m ideally);
- ``reduction``: pooled interference reduction against the unaware tour
  (target >= 0.9, 0.95 ideally);
- ``time_ratio``: mean completion time over the expert's (target <= 1.15).

With ``--replay`` it also feeds each bai flight's recorded SINR stream to a
fresh localiser built as the agent builds it (flushed at every jammed step,
as the agent's leg re-planning does) and lists, per true jammer, its
encounter steps, the tracker nearest its end position, that tracker's spawn
step, velocity error and end error: the diagnosis of why a jammer is missed
(no tracker, or a tracker whose velocity carried it away) and where a
spurious estimate comes from (a second tracker of a jammer re-met). The
replay is open loop (the path is the recorded one), so it is a diagnosis,
not the score.

Figures (20 seeds, model below, 1000 particles; docs/design.md, "Moving and
switching jammers"): before the joint position-velocity regeneration 11 of
21 encountered jammers missed, 0.6 spurious per flight, RMSE 47 m,
reduction 0.85, time ratio 1.01; after it 6 of 21, 0.3, 24 m, 0.88, 1.03.
With the worlds benchmark's 1000-mission moving-world model: 9 of 21, 0.45,
20.9 m, 0.877, 1.015.

Needs a model of the moving world::

    gdbn generate --world worlds/moving.toml --missions 300 --regions 10 \
        --jammers 3 --seed 0 --workers 1 --out out/mov/data
    gdbn train --data out/mov/data --out out/mov/model

Run ``python -m benchmarks.bench_moving --model out/mov/model [--seeds 4] [--replay]``;
it prints JSON. See docs/design.md, "Moving and switching jammers".
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np
import torch

FIRST_SEED = 8_000_000
WORLD = Path(__file__).resolve().parents[1] / "worlds" / "moving.toml"


def _scenario(seed: int):
    from gdbn.datasets.generator import scenario_from_world
    from gdbn.datasets.world import load_world

    return scenario_from_world(load_world(str(WORLD)), 10, 3, seed)


def _fly(policy: str, scenario, model, n_particles: int):
    from gdbn.inference.agent import ActiveInferenceAgent
    from gdbn.inference.baselines import fly_expert, fly_unaware

    if policy == "bai":
        return ActiveInferenceAgent(model, n_particles=n_particles, seed=0).fly(scenario)
    return fly_expert(scenario) if policy == "expert" else fly_unaware(scenario)


def _replay(record, scenario, model, n_particles: int):
    """Feed a flight's SINR stream to a fresh localiser (flushed at the end); return it."""
    from gdbn.inference.agent.state import _dynamics, _trained_jammer_prior
    from gdbn.inference.localisation import JammerLocaliser, priors_from_world

    radii, powers = priors_from_world(model)
    known = scenario.model_copy(update={"jammers": []})
    loc = JammerLocaliser(known, n_particles=n_particles, radius_prior_m=radii,
                          power_prior_w=powers, seed=0,
                          **_dynamics(_trained_jammer_prior(model)))
    traj = np.asarray(record.trajectory, dtype=float)
    for t, (xy, z) in enumerate(zip(traj, record.sinr_db, strict=True)):
        if z is None or not math.isfinite(z):
            continue
        heading = traj[t] - traj[t - 1] if t else None
        loc.observe(xy, z, t, heading=heading)
        if loc._store.jammed[loc._store.n - 1]:
            loc.flush()
    loc.flush()
    return loc


def _truth_gain(loc, k: int, scenario, j: int) -> float:
    """Log-likelihood of jammer ``j``'s true theta minus tracker ``k``'s best particle's.

    On the tracker's own history and model: a large positive gain means the
    sampler lost a hypothesis the data favour (an inference failure), a
    negative one that the data cannot pin the truth (an identifiability limit).
    """
    from gdbn.datasets.point_channel import PointChannel

    tr = loc._trackers[k]
    jam = scenario.jammers[j]
    data = loc._gather(k, tr.hist_idx)
    xy = torch.tensor(PointChannel(scenario).jammer_positions(tr.ref_step)[j:j + 1])
    one = lambda v: torch.tensor([v], dtype=torch.float64)  # noqa: E731
    ll = loc._loglik(tr, xy, one(jam.radius_m), one(jam.power_w),
                     torch.tensor([jam.velocity_mps], dtype=torch.float64), *data, tr.hist_idx)
    best = loc._loglik(tr, tr.jammer_xy, tr.radius_m, tr.power_w, tr.velocity, *data,
                       tr.hist_idx).max()
    return float(ll) - float(best)


def _diagnose(record, scenario, loc) -> list[dict]:
    """Per true jammer: encounter steps, nearest tracker, its spawn step and errors."""
    from gdbn.datasets.point_channel import PointChannel

    estimates = loc.estimates()
    channel = PointChannel(scenario)
    traj = np.asarray(record.trajectory, dtype=float)
    jammed = np.array([channel.at(float(x), float(y), t).jammed
                       for t, (x, y) in enumerate(traj)]).reshape(len(traj), -1)
    end = channel.jammer_positions(len(traj) - 1)
    out = []
    for j, jam in enumerate(scenario.jammers):
        steps = np.flatnonzero(jammed[:, j]) if jammed.size else np.zeros(0, int)
        runs = np.split(steps, np.flatnonzero(np.diff(steps) > 1) + 1) if steps.size else []
        row: dict = {"jammer": j, "speed_mps": round(math.hypot(*jam.velocity_mps), 2),
                     "contacts": [[int(r[0]), int(r[-1])] for r in runs]}
        if estimates:
            d = [math.hypot(*(np.asarray(e["position"]) - end[j])) for e in estimates]
            i = int(np.argmin(d))
            e = estimates[i]
            dv = np.asarray(e.get("velocity_mps", (0.0, 0.0))) - np.asarray(jam.velocity_mps)
            row.update(nearest_tracker=int(e["tracker"]), spawn_step=int(e["spawn_step"]),
                       end_error_m=round(d[i], 1),
                       velocity_error_mps=round(float(np.hypot(*dv)), 2),
                       truth_gain_nats=round(_truth_gain(loc, int(e["tracker"]), scenario, j), 1))
        out.append(row)
    return out


def measure(model_dir: str, n_seeds: int, first: int, n_particles: int,
            replay: bool) -> dict:
    """Fly ``n_seeds`` scenarios with the three policies; return per-flight and pooled figures."""
    from gdbn.inference.matching import score_flight
    from gdbn.models.world import WorldModel

    torch.set_num_threads(1)
    model = WorldModel.load(model_dir)
    flights, errors = [], []
    totals = {"bai": 0.0, "unaware": 0.0}
    for i in range(n_seeds):
        scenario = _scenario(first + i)
        t0 = time.perf_counter()
        rec = {p: _fly(p, scenario, model, n_particles) for p in ("bai", "expert", "unaware")}
        m = score_flight(rec["bai"], scenario)["matching"]
        enc = m.encountered
        errors += [float(e) for e in m.error_m[enc & m.matched]]
        for p in totals:
            totals[p] += rec[p].total_interference_w
        row = {
            "seed": first + i,
            "encountered": int(m.n_encountered),
            "missed": int(m.n_missed),
            "spurious": int(m.spurious.sum()),
            "errors_m": [round(float(e), 1) for e in m.error_m[enc & m.matched]],
            "interference_w": {p: round(float(r.total_interference_w), 5)
                               for p, r in rec.items()},
            "time_ratio": rec["bai"].completion_time_s / rec["expert"].completion_time_s,
            "complete": bool(rec["bai"].complete),
            "seconds": round(time.perf_counter() - t0, 1),
        }
        if replay:
            loc = _replay(rec["bai"], scenario, model, n_particles)
            row["replay"] = {"n_estimates": loc.n_trackers,
                             "jammers": [d for d in _diagnose(rec["bai"], scenario, loc)
                                         if d["contacts"]]}
        flights.append(row)
        print(json.dumps(row), flush=True)
    n_enc = sum(f["encountered"] for f in flights)
    return {
        "flights": len(flights),
        "encountered": n_enc,
        "missed": sum(f["missed"] for f in flights),
        "spurious_per_flight": sum(f["spurious"] for f in flights) / max(len(flights), 1),
        "rmse_end_m": math.sqrt(np.mean(np.square(errors))) if errors else math.nan,
        "reduction": (1.0 - totals["bai"] / totals["unaware"]) if totals["unaware"] > 0
        else math.nan,
        "time_ratio": float(np.mean([f["time_ratio"] for f in flights])),
        "complete": sum(f["complete"] for f in flights),
    }


def main(argv: list[str] | None = None) -> None:
    """Parse the arguments, measure, print the pooled figures as JSON."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="out/mov/model", help="a moving-world model directory")
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--first", type=int, default=FIRST_SEED)
    ap.add_argument("--particles", type=int, default=1000)
    ap.add_argument("--replay", action="store_true", help="also diagnose each jammer")
    a = ap.parse_args(argv)
    print(json.dumps(measure(a.model, a.seeds, a.first, a.particles, a.replay), indent=1))


if __name__ == "__main__":
    main()
