"""Dictionary 2 benchmark: held-out evasive legs rebuilt from the motion dictionary.

Figures (seeded: a rerun gives the same accuracy numbers; times vary):

- ``reconstruction``: every evasive leg of the held-out H1 flights is rebuilt
  from the dictionary given only its endpoints and its jammers' positions
  and types (each jammer's token by :meth:`MotionDictionary.nearest_token`,
  the token's words transformed to the leg, the least exposed then shortest
  candidate kept, the path flown through the Kalman attractor of eq. 14).
  Reported: the fraction of legs whose executed points all keep the
  horizontal distance to every jammer above its radius (done-when: all), the
  smallest clearance in radii, and the length overhead of the executed leg
  against the expert's evasive leg and against the straight leg (mean, max),
  for all legs and for single- and multi-jammer legs separately.
- ``trivial_baseline``: the same reconstruction with every leg planned from
  an *estimate* of its jammers instead of the truth, scored against the true
  disks: each true centre jittered by an isotropic Gaussian (seeded) whose
  2-D RMSE is the agent's measured theta* RMSE (10.3 m, bench_agent over the
  jammers whose range the UAV entered; also at the paper's 20 m bound).
  Jittered truth rather than a localisation run per leg: the estimate the
  agent plans a leg from comes from its own flight's partial touches of the
  disk, not from the expert's leg, so a per-leg localisation on the held-out
  stream would measure a different (better informed) estimate; matching the
  RMSE the agent actually achieves is the honest stand-in.
- ``dictionary``: tokens, words, letters, legs seen.
- ``fit_s``: :meth:`MotionDictionary.fit_dataset` wall time on the training
  set (K = 1000 missions in the full run, the training budget is ~15 s).
- ``online``: cost of :meth:`MotionDictionary.candidate_paths` (48
  candidates, two jammer hypotheses, from a mid-leg position at the disk
  boundary) and of one :func:`path_risk` pass of those candidates against
  1000 particles on an arc posterior (median of repeats).

Run ``python -m benchmarks.bench_motion_dictionary [--quick]``; it prints JSON.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
import timeit
from pathlib import Path

import numpy as np
import torch

from gdbn.datasets.generate import generate_dataset
from gdbn.datasets.storage import load_dataset
from gdbn.models.motion import MotionDictionary, evasive_legs, path_risk

TRAIN_SEED, HELD_OUT_SEED = 1_000_001, 2_000_002  # disjoint mission seeds
REGIONS, JAMMERS = 10, 3


#: theta* RMSE of the agent (bench_agent, README "Measured figures") and the paper's bound.
AGENT_RMSE_M, PAPER_RMSE_M = 10.3, 20.0
JITTER_SEED = 3_000_003


def jittered(legs: list, rmse_m: float, seed: int = JITTER_SEED) -> list:
    """Every leg's jammer centres moved by a Gaussian of 2-D RMSE ``rmse_m``.

    Parameters
    ----------
    legs : list of EvasiveLeg
    rmse_m : float
        Root mean square distance of the estimate from the truth (per-axis
        standard deviation ``rmse_m / sqrt(2)``).
    seed : int

    Returns
    -------
    list of ndarray of shape (J_leg, 2)
    """
    rng = np.random.default_rng(seed)
    sd = rmse_m / np.sqrt(2.0)
    return [lg.jammer_xy + rng.normal(0.0, sd, size=np.shape(lg.jammer_xy)) for lg in legs]


def reconstruction(md: MotionDictionary, legs: list, plan_xy: list | None = None) -> dict:
    t0 = time.perf_counter()
    plan_xy = [lg.jammer_xy for lg in legs] if plan_xy is None else plan_xy
    plans = [
        md.plan_leg(lg.start_xy, lg.end_xy, xy, lg.radius_m, lg.power_w)
        for lg, xy in zip(legs, plan_xy, strict=True)
    ]
    t1 = time.perf_counter()
    run = md.execute(plans)
    t2 = time.perf_counter()
    outside, clearance, over_expert, over_straight, multi = [], [], [], [], []
    for i, lg in enumerate(legs):
        pos = run.positions[i, : int(run.n_steps[i]) + 1].numpy()
        d = np.hypot(*(pos[:, None, :] - lg.jammer_xy[None]).transpose(2, 0, 1))
        outside.append(bool((d > lg.radius_m).all()))
        clearance.append(float((d / lg.radius_m).min()))
        length = float(np.hypot(*np.diff(pos, axis=0).T).sum())
        over_expert.append(length / lg.length_m - 1.0)
        over_straight.append(length / lg.straight_length_m - 1.0)
        multi.append(len(lg.jammers) > 1)
    outside, multi = np.array(outside), np.array(multi)
    over_expert, over_straight = np.array(over_expert), np.array(over_straight)
    expert_vs_straight = np.array([lg.length_m / lg.straight_length_m - 1.0 for lg in legs])

    def summary(mask: np.ndarray) -> dict:
        if not mask.any():
            return {"legs": 0}
        return {
            "legs": int(mask.sum()),
            "fraction_outside_disk": float(outside[mask].mean()),
            "overhead_vs_expert_mean": float(over_expert[mask].mean()),
            "overhead_vs_expert_max": float(over_expert[mask].max()),
            "overhead_vs_straight_mean": float(over_straight[mask].mean()),
            "overhead_vs_straight_max": float(over_straight[mask].max()),
        }

    everything = np.ones(len(legs), dtype=bool)
    return {
        **summary(everything),
        "min_clearance_radii": float(min(clearance)),
        "expert_overhead_vs_straight_mean": float(expert_vs_straight.mean()),
        "single_jammer": summary(~multi),
        "multi_jammer": summary(multi),
        "plan_s_per_leg": (t1 - t0) / max(len(legs), 1),
        "execute_s_batch": t2 - t1,
    }


def online_cost(md: MotionDictionary, legs: list, repeats: int) -> dict:
    leg = next(lg for lg in legs if len(lg.jammers) == 1)
    r = float(leg.radius_m[0])
    a, b, c = leg.start_xy, leg.end_xy, leg.jammer_xy[0]
    u = (b - a) / np.linalg.norm(b - a)
    t = float((c - a) @ u)
    off = float(np.sqrt(max((c - a) @ (c - a) - t * t, 0.0)))
    entry = a + (t - np.sqrt(max(r * r - off * off, 0.0)) + 0.5) * u  # just inside the disk
    # The gated posterior: jammers at distance r from the entry point, on an
    # arc ahead of the UAV (both sides of the leg: the mirror ambiguity).
    rng = np.random.default_rng(0)
    ang = np.arctan2(u[1], u[0]) + rng.uniform(-1.3, 1.3, 1000)
    particles = entry + r * np.stack([np.cos(ang), np.sin(ang)], -1)
    weights = torch.full((1000,), 1e-3, dtype=torch.float64)
    modes = np.stack([particles[np.argmin(ang)], particles[np.argmax(ang)]])
    token = md.nearest_token(r, float(leg.power_w[0]))

    def candidates():
        return md.candidate_paths(token, a, b, modes, from_xy=entry, n_max=48)

    cand = candidates()
    particles_t = torch.as_tensor(particles)

    def score():
        return path_risk(cand.paths, particles_t, weights, r)

    t_cand = timeit.repeat(candidates, number=1, repeat=repeats)
    t_score = timeit.repeat(score, number=1, repeat=repeats)
    risk = score()
    return {
        "candidates": int(cand.paths.shape[0]),
        "points_per_candidate": int(cand.paths.shape[1]),
        "particles": 1000,
        # Median and best of the repeats: on a shared machine the noise is
        # one-sided (other processes only ever slow a run down).
        "candidate_paths_ms": 1e3 * float(np.median(t_cand)),
        "path_risk_ms": 1e3 * float(np.median(t_score)),
        "total_ms": 1e3 * float(np.median(t_cand) + np.median(t_score)),
        "candidate_paths_best_ms": 1e3 * float(min(t_cand)),
        "path_risk_best_ms": 1e3 * float(min(t_score)),
        "total_best_ms": 1e3 * float(min(t_cand) + min(t_score)),
        "best_exposure_m": float(risk.exposure_m.min()),
    }


def trivial_baseline(md: MotionDictionary, legs: list) -> dict:
    """Legs rebuilt from jittered jammer estimates (agent's RMSE, paper's bound), scored on truth.

    Parameters
    ----------
    md : MotionDictionary
    legs : list of EvasiveLeg

    Returns
    -------
    dict
        ``how``, and per RMSE the legs, legs rebuilt outside every true
        disk, the fraction, the smallest true clearance in radii and the
        overheads.
    """
    out: dict = {
        "how": "legs planned from each true centre jittered by a seeded isotropic Gaussian "
        f"with the agent's theta* RMSE ({AGENT_RMSE_M} m) instead of the truth, scored "
        "against the true disks",
        "jitter_seed": JITTER_SEED,
    }
    for name, rmse in (("agent_rmse", AGENT_RMSE_M), ("paper_rmse", PAPER_RMSE_M)):
        est = jittered(legs, rmse)
        err = np.concatenate([np.hypot(*(e - lg.jammer_xy).T) for e, lg in zip(est, legs)])
        r = reconstruction(md, legs, est)
        out[name] = {
            "rmse_m": rmse,
            "realised_rmse_m": float(np.sqrt(np.mean(err**2))),
            "legs": r["legs"],
            "legs_outside_disk": int(round(r["fraction_outside_disk"] * r["legs"])),
            "fraction_outside_disk": r["fraction_outside_disk"],
            "min_clearance_radii": r["min_clearance_radii"],
            "overhead_vs_expert_mean": r["overhead_vs_expert_mean"],
            "overhead_vs_straight_mean": r["overhead_vs_straight_mean"],
        }
    return out


def run(quick: bool = False) -> dict:
    torch.set_num_threads(1)
    k_train, k_held = (60, 30) if quick else (1000, 100)
    with tempfile.TemporaryDirectory(prefix="gdbn-bench-motion-") as tmp:
        root = Path(tmp)
        t0 = time.perf_counter()
        train = load_dataset(
            generate_dataset(
                root / "train",
                missions=k_train,
                regions=REGIONS,
                jammers=JAMMERS,
                seed=TRAIN_SEED,
                workers=2,
            )
        )
        held = load_dataset(
            generate_dataset(
                root / "held",
                missions=k_held,
                regions=REGIONS,
                jammers=JAMMERS,
                seed=HELD_OUT_SEED,
                workers=2,
            )
        )
        gen_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        md = MotionDictionary(random_state=0).fit_dataset(train)
        fit_s = time.perf_counter() - t0
        legs = evasive_legs(held)
        result = {
            "benchmark": "motion_dictionary",
            "config": {
                "train_missions": k_train,
                "held_out_missions": k_held,
                "regions": REGIONS,
                "jammers": JAMMERS,
                "train_seed": TRAIN_SEED,
                "held_out_seed": HELD_OUT_SEED,
                "quick": quick,
            },
            "generate_s": round(gen_s, 2),
            "fit_s": round(fit_s, 3),
            "dictionary": {
                "tokens": md.tokens,
                "n_tokens": md.n_tokens,
                "n_words": md.n_words,
                "n_letters": md.n_letters,
                "legs": md.n_legs_,
            },
            "reconstruction": reconstruction(md, legs),
            "trivial_baseline": trivial_baseline(md, legs),
            "online": online_cost(md, legs, repeats=20 if quick else 100),
        }
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    print(json.dumps(run(quick=args.quick), indent=2, default=str))


if __name__ == "__main__":
    main()
