"""Jammer localisation benchmark: accuracy on evasive encounters, cost per step, calibration.

Figures (seeded; times vary with the machine):

- ``encounters``: ~50 synthetic encounters with one jammer (type drawn from
  {0.2, 0.5, 1.0} W x 50 m) that the UAV enters, flown closed-loop with
  typical evasive behaviour driven by the localiser's own theta*:
  ``deflect`` (turn away by 60-100 deg a few steps after detection, exit,
  then skirt around theta* at r + 5 m back to the planned line), ``uturn``
  (reverse, exit, skirt) and ``turn90`` (turn 90 deg inside, exit, skirt).
  Estimates are matched to the true jammer one-to-one within 2 radii
  (:mod:`gdbn.inference.matching`): the encounters missed (no estimate
  there) and the spurious trackers are counted; the RMSE of theta* (eq. 20)
  and of the posterior mean over the matched ones beside them (target
  <= 10 m; the paper reports < 20 m); the RMS of the matched tracker's
  spread ``sqrt(tr Sigma)`` and the coverage of its 90% Mahalanobis region;
  the power-type accuracy, and, for reference, the mirror-ambiguous
  ``straight`` pass that no agent would fly.
- ``timing``: mean wall time of ``observe`` per 1 m step at 1000 particles on
  one core over whole H0 missions (random_scenario N = 10, J = 3, straight
  legs through the jammers, far-away steps included) and over the steps
  where some tracker was active; also over the evasive encounters.
- ``sbc``: simulation-based calibration over 200 prior draws along fixed
  paths: coverage of the 50% and 90% credible regions (targets [0.43, 0.57]
  and [0.85, 0.95]) and KS p-values of the ranks against uniformity.

- ``types`` (``--types``, issue 13): seeded two-chord traces through one
  jammer of radius drawn from {30, 40, 50, 60, 70} m (power from
  {0.2, 0.5, 1.0} W); theta* RMSE with the radius class inferred (prior
  over the five radii) against the radius fixed at 50 m, and how often the
  reported ``type`` is the true (radius, power) pair.

Run ``python -m benchmarks.bench_localisation [--quick] [--types]``; it prints JSON.
"""

from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np
import torch

from gdbn.datasets.env import PointChannel
from gdbn.datasets.expert import resample_polyline
from gdbn.datasets.generator import random_scenario
from gdbn.datasets.scenario import parse_scenario
from gdbn.datasets.tour import distance_matrix, solve_tour
from gdbn.inference.localisation import JammerLocaliser, sbc, simulate_sinr
from gdbn.inference.matching import match_estimates
from gdbn.inference.posterior_region import in_credible_region, posterior_spread_m

POWERS_W = (0.2, 0.5, 1.0)
RADIUS_M = 50.0
EVASIVE = ("deflect", "uturn", "turn90")


def _unit(v: np.ndarray) -> np.ndarray:
    n = float(np.hypot(*v))
    return v / n if n > 0 else v


def _rot(v: np.ndarray, angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]])


def encounter(kind: str, seed: int, n_particles: int = 1000) -> dict:
    """Fly one closed-loop encounter with one jammer and localise it."""
    rng = np.random.default_rng(seed)
    power = float(rng.choice(POWERS_W))
    centre = rng.uniform(300.0, 700.0, size=2)
    heading = rng.uniform(0.0, 2.0 * math.pi)
    u = np.array([math.cos(heading), math.sin(heading)])
    normal = _rot(u, 0.5 * math.pi)
    offset = rng.uniform(-0.85, 0.85) * RADIUS_M
    start = centre + offset * normal - (RADIUS_M + 120.0) * u
    goal = centre + offset * normal + (RADIUS_M + 120.0) * u
    sc = parse_scenario(
        {
            "schema": 1,
            "targets": [{"position": goal.tolist()}],
            "jammers": [{"position": centre.tolist(), "power_w": power, "radius_m": RADIUS_M}],
            "uav": {"start": start.tolist()},
        }
    )
    truth = PointChannel(sc)
    sigma = sc.channel.sinr_noise_db
    loc = JammerLocaliser(sc, n_particles, seed=int(rng.integers(2**31)))
    k_in = int(rng.integers(2, 9))
    turn = float(rng.choice([-1.0, 1.0]))
    deflect = math.radians(rng.uniform(60.0, 100.0))
    pos = start.copy()
    direction = u.copy()
    mode = "approach"
    inside_steps = 0
    exit_steps = 0
    skirt_sign = 0.0
    times = []
    max_steps = 2000
    step = 0
    for step in range(max_steps):
        if mode == "approach" and loc.n_trackers and kind != "straight":
            inside_steps += 1
            if inside_steps >= k_in:
                if kind == "deflect":
                    direction = _rot(u, turn * deflect)
                elif kind == "uturn":
                    direction = -u
                else:
                    direction = _rot(u, turn * 0.5 * math.pi)
                mode = "escape"
        elif mode == "escape":
            jammed_now = truth.at(pos[0], pos[1], step).jammed.any()
            exit_steps = 0 if jammed_now else exit_steps + 1
            if exit_steps >= 15:
                mode = "skirt"
        if mode == "skirt":
            est = loc.theta_star(0)
            e = np.asarray(est["position"])
            ring = est["radius_m"] + 5.0
            v = pos - e
            rho = float(np.hypot(*v))
            vh = _unit(v)
            to_goal = goal - e
            if skirt_sign == 0.0:
                # Go round the side that turns towards the goal.
                skirt_sign = 1.0 if (vh[0] * to_goal[1] - vh[1] * to_goal[0]) > 0 else -1.0
            tangent = _rot(vh, skirt_sign * 0.5 * math.pi)
            direction = _unit(tangent + np.clip((ring - rho) / 5.0, -1.0, 2.0) * vh)
            cosang = float(vh @ _unit(to_goal))
            if cosang > math.cos(0.1) and rho >= ring - 2.0:
                mode = "depart"
        if mode == "depart" or (mode == "approach" and kind == "straight"):
            direction = _unit(goal - pos)
            if float(np.hypot(*(goal - pos))) < 1.0:
                break
        pos = pos + direction
        z = truth.at(pos[0], pos[1], step + 1).sinr_db + sigma * rng.standard_normal()
        t0 = time.perf_counter()
        loc.observe(pos, z, step + 1)
        times.append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    loc.flush()
    times[-1] += time.perf_counter() - t0
    if not loc.n_trackers:
        return {"kind": kind, "seed": seed, "detected": False, "matched": False,
                "n_spurious": 0}
    ests = loc.estimates()
    # the one score of localisation: one-to-one within 2 radii (one true
    # jammer here, so the other trackers are spurious unless none matches)
    m = match_estimates([centre], [RADIUS_M], [e["position"] for e in ests])
    base = {"kind": kind, "seed": seed, "detected": True, "steps": step + 1, "power_w": power,
            "n_trackers": loc.n_trackers, "n_spurious": m.n_spurious,
            "n_rescues": loc.n_rescues_, "ms_per_step": 1e3 * float(np.mean(times))}
    if m.n_missed:
        return {**base, "matched": False}
    best = ests[int(m.estimate_of[0])]
    particles, lw = loc.posterior(best["tracker"])
    xy, w = particles["jammer_xy"].numpy(), torch.softmax(lw, 0).numpy()
    return {
        **base,
        "matched": True,
        "error_star_m": float(m.error_m[0]),
        "error_mean_m": math.dist(best["position_mean"], centre),
        "power_correct": best["power_w"] == power,
        "n_modes": len(loc.posterior_modes(best["tracker"])),
        "spread_m": posterior_spread_m(xy, w),
        "covered_90": in_credible_region(xy, w, centre),
    }


def _rmse(x) -> float:
    x = np.asarray(x, dtype=float)
    return float(np.sqrt(np.mean(x * x))) if x.size else float("nan")


def encounters(n_evasive: int = 48, n_straight: int = 12, n_particles: int = 1000) -> dict:
    runs = [encounter(EVASIVE[i % len(EVASIVE)], 10_000 + i, n_particles) for i in range(n_evasive)]
    straight = [encounter("straight", 20_000 + i, n_particles) for i in range(n_straight)]
    detected = [r for r in runs if r["detected"]]
    ok = [r for r in runs if r["matched"]]
    err = [r["error_star_m"] for r in ok]
    out = {
        "n_evasive": n_evasive,
        "n_detected": len(detected),
        # every encounter enters the disk: one with no estimate within 2 radii
        # is missed; the RMSE is over the matched ones, beside that count
        "n_matched": len(ok),
        "n_missed": n_evasive - len(ok),
        "n_spurious": int(sum(r["n_spurious"] for r in runs)),
        "rmse_star_m": _rmse(err),
        "rmse_mean_m": _rmse([r["error_mean_m"] for r in ok]),
        "median_error_star_m": float(np.median(err)) if err else None,
        "max_error_star_m": float(np.max(err)) if err else None,
        "fraction_within_10m": float(np.mean(np.asarray(err) <= 10.0)) if err else None,
        "power_accuracy": float(np.mean([r["power_correct"] for r in ok])) if ok else None,
        "duplicate_tracker_fraction": float(np.mean([r["n_trackers"] > 1 for r in detected])),
        # the localiser's own limit beside the error: RMS of sqrt(tr Sigma) of
        # the matched tracker, coverage of its 90% Mahalanobis region (a
        # missed encounter is not covered)
        "posterior_spread_rms_m": _rmse([r["spread_m"] for r in ok]),
        "coverage_90": float(sum(r["covered_90"] for r in ok) / n_evasive),
        "rescue_moves_per_encounter": float(np.mean([r["n_rescues"] for r in detected])),
        "ms_per_step_encounters": float(np.mean([r["ms_per_step"] for r in detected])),
        "target_rmse_m": 10.0,
    }
    out["pass_rmse_star"] = bool(out["rmse_star_m"] <= 10.0)
    out["pass_rmse_mean"] = bool(out["rmse_mean_m"] <= 10.0)
    for kind in EVASIVE:
        sub = [r for r in ok if r["kind"] == kind]
        out[f"rmse_star_m_{kind}"] = _rmse([r["error_star_m"] for r in sub])
        out[f"rmse_mean_m_{kind}"] = _rmse([r["error_mean_m"] for r in sub])
    st = [r for r in straight if r["matched"]]
    out["straight_reference"] = {
        "n": len(st),
        "n_missed": n_straight - len(st),
        "rmse_star_m": _rmse([r["error_star_m"] for r in st]),
        "rmse_mean_m": _rmse([r["error_mean_m"] for r in st]),
        "bimodal_fraction": float(np.mean([r["n_modes"] == 2 for r in st])) if st else None,
        "note": "one straight pass is mirror-ambiguous; the error is the distance to the "
        "wrong mode half of the time",
    }
    worst = sorted(ok, key=lambda r: -r["error_star_m"])[:3]
    out["worst"] = [{k: r[k] for k in ("kind", "seed", "error_star_m", "n_modes")} for r in worst]
    return out


def _mission_path(seed: int):
    sc = random_scenario(10, 3, seed)
    pts = np.array([sc.start] + [t.position for t in sc.targets])
    tour = solve_tour(distance_matrix(pts))
    poly = pts[list(tour) + [tour[0]]]
    return sc, resample_polyline(poly, sc.uav.step_m)


def timing(seeds=(0, 1, 2), n_particles: int = 1000) -> dict:
    torch.set_num_threads(1)
    all_times, active_times, spawned, n_jammers = [], [], 0, 0
    # Warm-up (first-call costs of torch and Pyro are not per-step costs).
    sc, xy = _mission_path(seeds[0])
    z = simulate_sinr(sc, xy, np.random.default_rng(0))
    warm = JammerLocaliser(sc, n_particles, seed=0)
    for t in range(min(len(xy), 600)):
        warm.observe(xy[t], z[t], t)
    for seed in seeds:
        sc, xy = _mission_path(seed)
        z = simulate_sinr(sc, xy, np.random.default_rng(seed))
        loc = JammerLocaliser(sc, n_particles, seed=seed)
        times = np.empty(len(xy))
        active = np.zeros(len(xy), dtype=bool)
        for t in range(len(xy)):
            active[t] = any(
                (xy[t, 0] - tr.centre[0]) ** 2 + (xy[t, 1] - tr.centre[1]) ** 2 <= tr.reach_m**2
                for tr in loc._trackers
            )
            t0 = time.perf_counter()
            loc.observe(xy[t], z[t], t)
            times[t] = time.perf_counter() - t0
        t0 = time.perf_counter()
        loc.flush()
        times[-1] += time.perf_counter() - t0
        all_times.append(times)
        active_times.append(times[active | (np.arange(len(xy)) == len(xy) - 1)])
        spawned += loc.n_trackers
        n_jammers += len(sc.jammers)
    every = np.concatenate(all_times)
    act = np.concatenate(active_times)
    return {
        "n_particles": n_particles,
        "missions": len(seeds),
        "steps": int(every.size),
        "ms_per_step_mean": 1e3 * float(every.mean()),
        "ms_per_step_active": 1e3 * float(act.mean()),
        "active_fraction": float(act.size / every.size),
        "us_per_step_far_median": 1e6 * float(np.median(every)),
        "ms_per_step_p99": 1e3 * float(np.quantile(every, 0.99)),
        "ms_max_single_step": 1e3 * float(every.max()),
        "trackers_spawned": spawned,
        "jammers": n_jammers,
        "budget_full_loop_ms": 0.5,
    }


def calibration(n_draws: int) -> dict:
    t0 = time.perf_counter()
    out = sbc(n_draws, n_particles=1000, seed=0)
    out.pop("draws")
    out["seconds_per_draw"] = (time.perf_counter() - t0) / n_draws
    out["pass_coverage_50"] = bool(0.43 <= out["coverage_50"] <= 0.57)
    out["pass_coverage_90"] = bool(0.85 <= out["coverage_90"] <= 0.95)
    return out


TYPE_RADII_M = (30.0, 40.0, 50.0, 60.0, 70.0)


def _type_trace(seed: int):
    """One jammer of a random type, two crossing chords through its disk."""
    rng = np.random.default_rng(seed)
    radius = float(rng.choice(TYPE_RADII_M))
    power = float(rng.choice(POWERS_W))
    centre = rng.uniform(400.0, 600.0, size=2)
    a, b = rng.uniform(-0.6, 0.6, size=2) * radius  # chord offsets
    ext = radius + 60.0
    poly = np.array([
        centre + [-ext, a], centre + [ext, a], centre + [ext, ext],
        centre + [b, ext], centre + [b, -ext],
    ])
    xy = resample_polyline(poly, 1.0)
    sc = parse_scenario({
        "schema": 1, "targets": [{"position": [100.0, 100.0]}],
        "jammers": [{"position": centre.tolist(), "power_w": power, "radius_m": radius}],
    })
    return sc, xy, simulate_sinr(sc, xy, rng), centre, radius, power


def types(n_traces: int = 20, n_particles: int = 500) -> dict:
    """theta* error with the radius class inferred vs fixed at 50 m (issue 13, item 4)."""
    out: dict = {"n_traces": n_traces}
    for label, radii in (("inferred", list(TYPE_RADII_M)), ("fixed_50m", [RADIUS_M])):
        errors, right_type, n_est = [], 0, 0
        for seed in range(n_traces):
            sc, xy, z, centre, radius, power = _type_trace(seed)
            loc = JammerLocaliser(sc, n_particles, radius_prior_m=radii, seed=seed)
            for t in range(len(xy)):
                loc.observe(xy[t], z[t], t)
            ests = loc.estimates(flush=True)
            n_est += len(ests)
            if not ests:
                errors.append(math.inf)
                continue
            best = min(ests, key=lambda e: math.dist(e["position"], centre))
            errors.append(math.dist(best["position"], centre))
            right_type += best["type"]["radius_m"] == radius and best["type"]["power_w"] == power
        out[label] = {
            "rmse_star_m": _rmse(errors),
            "median_m": float(np.median(errors)),
            "type_correct": right_type / n_traces,
            "estimates_per_trace": n_est / n_traces,
        }
    return out


def run(quick: bool = False) -> dict:
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    enc = encounters(12 if quick else 48, 3 if quick else 12)
    t1 = time.perf_counter()
    tim = timing((0,) if quick else (0, 1, 2))
    t2 = time.perf_counter()
    cal = calibration(30 if quick else 200)
    t3 = time.perf_counter()
    return {
        "encounters": enc,
        "timing": tim,
        "sbc": cal,
        "seconds": {
            "encounters": round(t1 - t0, 1),
            "timing": round(t2 - t1, 1),
            "sbc": round(t3 - t2, 1),
        },
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--types", action="store_true",
                        help="only the radius-class figures (issue 13)")
    args = parser.parse_args()
    if args.types:
        torch.set_num_threads(1)
        print(json.dumps(types(8 if args.quick else 20), indent=2, default=str))
        return
    print(json.dumps(run(quick=args.quick), indent=2, default=str))


if __name__ == "__main__":
    main()
