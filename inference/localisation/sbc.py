"""Simulation and simulation-based calibration of the localiser.

This module owns :func:`simulate_sinr` (the measured SINR along a path: the
true channel plus the scenario's dB noise) and :func:`sbc`, the
simulation-based calibration (Talts et al. 2018) that checks the localiser's
posterior is a proper Bayesian posterior of
:class:`~gdbn.inference.localisation.JammerModel`: ranks of prior draws among
the posterior particles are uniform, credible regions hold their mass.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from gdbn.datasets.channel import Channel
from gdbn.datasets.scenario import Scenario, parse_scenario
from gdbn.inference.localisation.localiser import JammerLocaliser
from gdbn.inference.localisation.model import JammerModel

__all__ = ["sbc", "simulate_sinr"]


def simulate_sinr(
    scenario: Scenario, path_xy, rng: np.random.Generator, start_step: int = 0
) -> np.ndarray:
    """Measured SINR along a path: the true channel plus N(0, sinr_noise_db^2) dB noise.

    Parameters
    ----------
    scenario : Scenario
        With the true jammers.
    path_xy : array of shape (T, 2)
    rng : numpy Generator
    start_step : int

    Returns
    -------
    ndarray of shape (T,)
    """
    trace = Channel(scenario).evaluate(torch.as_tensor(np.asarray(path_xy)), start_step)
    truth = trace.sinr_db.numpy()
    return truth + scenario.channel.sinr_noise_db * rng.standard_normal(truth.shape)


def _sbc_scenario(base: Scenario | None, jammer: dict | None) -> Scenario:
    data = (
        base.to_dict()
        if base is not None
        else {"schema": 1, "targets": [{"position": [500.0, 500.0]}]}
    )
    data["jammers"] = [jammer] if jammer else []
    return parse_scenario(data, source="sbc")


def _default_sbc_paths() -> list[np.ndarray]:
    from gdbn.datasets.expert import resample_polyline

    polys = [
        [(300.0, 500.0), (700.0, 500.0)],  # straight pass: mirror-ambiguous
        [(300.0, 450.0), (520.0, 450.0), (520.0, 700.0)],  # L-turn
        [(300.0, 420.0), (700.0, 420.0), (700.0, 580.0), (300.0, 580.0)],  # two passes
    ]
    return [resample_polyline(np.asarray(p), 1.0) for p in polys]


def _pit(values: np.ndarray, w: np.ndarray, truth: float, u: float) -> float:
    # Randomised probability integral transform of the truth under the weighted particles.
    below = float(w[values < truth].sum())
    ties = float(w[values == truth].sum())
    return below + u * ties


def _sbc_draw(task: tuple) -> dict:
    (i, seed_seq, path, base, priors, bounds, n_particles, kwargs, max_redraws) = task
    torch.set_num_threads(1)
    rng = np.random.default_rng(seed_seq)
    radius_prior_m, power_prior_w = priors
    model = JammerModel(
        _sbc_scenario(base, None),
        radius_prior_m=radius_prior_m,
        power_prior_w=power_prior_w,
        position_bounds=bounds,
    )
    gen = torch.Generator().manual_seed(int(rng.integers(2**62)))
    for redraw in range(max_redraws):
        theta = {k: v[0] for k, v in model.sample_prior(1, gen).items()}
        c = theta["jammer_xy"].numpy()
        r = float(theta["radius_m"])
        if np.min(np.hypot(*(path - c).T)) > r:
            continue  # never entered: no detection, not part of the conditioned ensemble
        jammer = {"position": [float(c[0]), float(c[1])], "power_w": float(theta["power_w"]),
                  "radius_m": r}
        sc = _sbc_scenario(base, jammer)
        z = simulate_sinr(sc, path, rng)
        loc = JammerLocaliser(
            sc,
            n_particles,
            radius_prior_m=radius_prior_m,
            power_prior_w=power_prior_w,
            position_bounds=bounds,
            seed=int(rng.integers(2**62)),
            **kwargs,
        )
        for t in range(len(path)):
            loc.observe(path[t], z[t], t)
        loc.flush()
        if loc.n_trackers == 0:
            continue
        particles, lw = loc.posterior(0)
        w = torch.exp(lw).numpy()
        xy = particles["jammer_xy"].numpy()
        pw = particles["power_w"].numpy()
        mean = (w[:, None] * xy).sum(0)
        d = xy - mean
        cov = (w[:, None, None] * d[:, :, None] * d[:, None, :]).sum(0) + 1e-9 * np.eye(2)
        prec = np.linalg.inv(cov)
        maha = np.einsum("pi,ij,pj->p", d, prec, d)
        dt = c - mean
        maha_t = float(dt @ prec @ dt)
        u = rng.uniform(size=4)
        star = np.asarray(loc.theta_star(0)["position"])
        return {
            "draw": i,
            "redraws": redraw,
            "truth": c.tolist(),
            "power_w": float(theta["power_w"]),
            "pit_x": _pit(xy[:, 0], w, float(c[0]), u[0]),
            "pit_y": _pit(xy[:, 1], w, float(c[1]), u[1]),
            "pit_power": _pit(pw, w, float(theta["power_w"]), u[2]),
            "pit_region": _pit(maha, w, maha_t, u[3]),
            "error_star_m": float(np.hypot(*(star - c))),
            "error_mean_m": float(np.hypot(*(mean - c))),
            "n_trackers": loc.n_trackers,
            "n_rescues": loc.n_rescues_,
            "ess": float(1.0 / (w * w).sum()),
        }
    return {"draw": i, "failed": True}


def sbc(
    n_draws: int = 200,
    *,
    n_particles: int = 1000,
    seed: int = 0,
    paths: Sequence[np.ndarray] | None = None,
    radius_prior_m: Any = (50.0,),
    power_prior_w: Any = (0.2, 0.5, 1.0),
    position_bounds: Sequence[Sequence[float]] = ((350.0, 650.0), (350.0, 650.0)),
    scenario: Scenario | None = None,
    executor=None,
    max_redraws: int = 500,
    **localiser_kwargs,
) -> dict:
    """Simulation-based calibration of the localiser (Talts et al. 2018).

    For every draw: a jammer from the localiser's own prior (position uniform
    on ``position_bounds``, radius and power from their priors), redrawn until
    the fixed path enters its disk (the localiser only runs on a detection,
    so the calibrated ensemble is the prior conditioned on detection); SINR
    simulated along the path with the scenario's noise; the localiser run over
    the whole path; and the randomised PIT (normalised rank) of the truth
    among the weighted posterior particles for x, y, power and the
    Mahalanobis distance to the posterior mean. Under a correct posterior
    every PIT is Uniform(0, 1), and the truth falls in the central alpha
    credible region (the Mahalanobis ellipse holding weight alpha) with
    probability alpha.

    Parameters
    ----------
    n_draws : int
        Number of calibrated draws.
    n_particles : int
    seed : int
        Per-draw seeds come from ``numpy.random.SeedSequence(seed).spawn(n_draws)``.
    paths : sequence of ndarray of shape (T, 2), optional
        Fixed paths, used in turn; by default a straight pass (mirror
        ambiguous), an L-turn and a two-pass lawnmower across the bounds.
    radius_prior_m, power_prior_w, position_bounds
        The prior, shared by the simulator and the localiser.
    scenario : Scenario, optional
        Mission information (CBS, channel); the default scenario otherwise.
    executor : concurrent.futures.Executor, optional
        Runs the draws (each sets torch to one thread); sequential by default.
    max_redraws : int
        Prior redraws per draw until the path enters the disk.
    **localiser_kwargs
        Passed to :class:`JammerLocaliser` (e.g. ``n_mcmc_steps``).

    Returns
    -------
    dict
        ``coverage_50``, ``coverage_90`` (Mahalanobis region), per-coordinate
        central-interval coverage, KS p-values of the PITs against
        Uniform(0, 1) (``pvalue_x``, ``pvalue_y``, ``pvalue_region``,
        ``pvalue_power``), ``median_error_star_m``, and ``draws`` (per-draw
        records).
    """
    paths = list(paths) if paths is not None else _default_sbc_paths()
    paths = [np.asarray(p, dtype=float) for p in paths]
    seqs = np.random.SeedSequence(seed).spawn(n_draws)
    priors = (radius_prior_m, power_prior_w)
    common = (scenario, priors, position_bounds, n_particles, localiser_kwargs, max_redraws)
    tasks = [(i, seqs[i], paths[i % len(paths)], *common) for i in range(n_draws)]
    if executor is not None:
        draws = list(executor.map(_sbc_draw, tasks))
    else:
        draws = [_sbc_draw(t) for t in tasks]
    for d, t in zip(draws, tasks, strict=True):
        d["path"] = t[0] % len(paths)
    return _sbc_summary(draws, n_draws)


def _sbc_summary(draws: list[dict], n_draws: int) -> dict:
    """Coverages, KS p-values of the PITs and error figures of the calibrated draws."""
    from scipy import stats

    ok = [d for d in draws if not d.get("failed")]
    out: dict[str, Any] = {"n_draws": n_draws, "n_failed": n_draws - len(ok)}
    if not ok:
        return out | {"draws": draws}
    pits = {k: np.array([d[f"pit_{k}"] for d in ok]) for k in ("x", "y", "power", "region")}
    out["coverage_50"] = float(np.mean(pits["region"] <= 0.5))
    out["coverage_90"] = float(np.mean(pits["region"] <= 0.9))
    for k in ("x", "y"):
        out[f"coverage_50_{k}"] = float(np.mean(np.abs(pits[k] - 0.5) <= 0.25))
        out[f"coverage_90_{k}"] = float(np.mean(np.abs(pits[k] - 0.5) <= 0.45))
    for k, v in pits.items():
        out[f"pvalue_{k}"] = float(stats.kstest(v, "uniform").pvalue)
    out["pvalue_min"] = min(out[f"pvalue_{k}"] for k in pits)
    out["median_error_star_m"] = float(np.median([d["error_star_m"] for d in ok]))
    out["multi_tracker_fraction"] = float(np.mean([d["n_trackers"] > 1 for d in ok]))
    out["rescue_fraction"] = float(np.mean([d["n_rescues"] > 0 for d in ok]))
    out["draws"] = draws
    return out
