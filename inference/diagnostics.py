"""ArviZ export and diagnostics of the jammer posterior of a flown mission.

This module owns :func:`to_inference_data`, the one converter from a run
record's weighted jammer particles to an ArviZ object (``InferenceData`` on
ArviZ 0.x, ``DataTree`` on ArviZ 1.x; their ``from_dict`` signatures differ),
and :func:`posterior_summary`, the importance-sampling diagnostics that fit a
single weighted particle set: weighted means and standard deviations, the
effective sample size ``1 / sum w^2`` and the Pareto k-hat of the weights
(Vehtari et al., PSIS). R-hat needs several chains and is not reported.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from gdbn.inference.records import RunRecord

__all__ = ["pareto_khat", "posterior_summary", "to_inference_data", "write_pair_plot"]

_VARS = ("jammer_x", "jammer_y", "radius_m", "power_w")


def _trackers(run: RunRecord | str | os.PathLike[str]) -> list[dict]:
    if not isinstance(run, RunRecord):
        run = RunRecord.load(run)
    # checked: a malformed posterior is refused naming its field (RunRecordError)
    return run.posterior_trackers()


def _arrays(trackers: list[dict]) -> dict[str, np.ndarray]:
    n = min(len(t["log_weights"]) for t in trackers)
    xy = np.stack([np.asarray(t["xy"], dtype=np.float64)[:n] for t in trackers], -1)
    out = {
        "jammer_x": xy[:, 0, :],
        "jammer_y": xy[:, 1, :],
        "radius_m": np.stack(
            [np.asarray(t["radius_m"], dtype=np.float64)[:n] for t in trackers], -1
        ),
        "power_w": np.stack(
            [np.asarray(t["power_w"], dtype=np.float64)[:n] for t in trackers], -1
        ),
        "log_weight": np.stack(
            [np.asarray(t["log_weights"], dtype=np.float64)[:n] for t in trackers], -1
        ),
    }
    return out  # each (draw, jammer)


def to_inference_data(run: RunRecord | str | os.PathLike[str]):
    """Convert a run's jammer posterior to an ArviZ object.

    Parameters
    ----------
    run : RunRecord or path to a run record

    Returns
    -------
    arviz.InferenceData (ArviZ 0.x) or xarray.DataTree (ArviZ 1.x)
        ``posterior``: ``jammer_x``, ``jammer_y``, ``radius_m``, ``power_w``
        with dims ``(chain, draw, jammer)`` (one chain: the particles);
        ``sample_stats``: ``log_weight`` (normalised log importance weights),
        same dims; ``constant_data``: the per-update history of each
        tracker's posterior mean (``history_step``, ``history_mean_x``,
        ``history_mean_y``, ``history_ess`` with dims ``(jammer, update)``,
        NaN-padded).
    """
    import arviz as az

    trackers = _trackers(run)
    arrays = _arrays(trackers)
    posterior = {k: arrays[k][None] for k in _VARS}
    sample_stats = {"log_weight": arrays["log_weight"][None]}
    n_up = max((len(t.get("history", [])) for t in trackers), default=0) or 1
    hist = {
        name: np.full((len(trackers), n_up), np.nan)
        for name in ("history_step", "history_mean_x", "history_mean_y", "history_ess")
    }
    for j, t in enumerate(trackers):
        for u, h in enumerate(t.get("history", [])):
            hist["history_step"][j, u] = h["step"]
            hist["history_mean_x"][j, u] = h["mean"][0]
            hist["history_mean_y"][j, u] = h["mean"][1]
            hist["history_ess"][j, u] = h["ess"]
    coords = {"jammer": np.arange(len(trackers)), "update": np.arange(n_up)}
    dims = {k: ["jammer"] for k in (*_VARS, "log_weight")}
    dims.update({k: ["jammer", "update"] for k in hist})
    major = int(str(az.__version__).split(".")[0])
    if major >= 1:
        groups = {"posterior": posterior, "sample_stats": sample_stats, "constant_data": hist}
        return az.from_dict(groups, coords=coords, dims=dims)
    return az.from_dict(
        posterior=posterior, sample_stats=sample_stats, constant_data=hist,
        coords=coords, dims=dims,
    )


def pareto_khat(log_weights: np.ndarray) -> float:
    """Pareto k-hat of importance weights (generalized Pareto fit of the upper tail).

    Uses the tail of ``min(S / 5, 3 sqrt(S))`` largest weights and the
    Zhang-Stephens estimator with the weakly informative prior of PSIS.
    ``k < 0.7`` is the usual threshold for reliable self-normalised estimates.

    Parameters
    ----------
    log_weights : ndarray of shape (S,)

    Returns
    -------
    float
        ``-inf`` for equal weights (a resampled set), ``inf`` when fewer than
        five tail weights are distinguishable from zero (one weight dominates),
        ``nan`` for fewer than 25 finite weights.
    """
    lw = np.sort(np.asarray(log_weights, dtype=np.float64))
    lw = lw[np.isfinite(lw)]
    s = lw.size
    m = int(min(0.2 * s, 3.0 * math.sqrt(s)))
    if m < 5:
        return float("nan")
    if lw[-1] - lw[-m - 1] <= 1e-12:
        return float("-inf")
    lw = lw - lw[-1]
    cutoff = lw[-m - 1]
    tail = np.exp(lw[-m:]) - math.exp(cutoff)
    x = np.sort(tail[tail > 0])
    if x.size < 5:
        return float("inf")
    n = x.size
    prior_bs, prior_k = 3.0, 10.0
    mm = 30 + int(math.sqrt(n))
    bs = 1.0 - np.sqrt(mm / (np.arange(1, mm + 1) - 0.5))
    bs /= prior_bs * x[max(int(n / 4 + 0.5) - 1, 0)]
    bs += 1.0 / x[-1]
    ks = np.log1p(-bs[:, None] * x).mean(axis=1)
    log_lik = n * (np.log(-bs / ks) - ks - 1.0)
    weights = 1.0 / np.exp(log_lik - log_lik[:, None]).sum(axis=1)
    b = float((bs * weights).sum())
    k = float(np.log1p(-b * x).mean())
    return (n * k + prior_k * 0.5) / (n + prior_k)


def posterior_summary(run: RunRecord | str | os.PathLike[str]) -> list[dict[str, Any]]:
    """Weighted summary of every tracked jammer's posterior.

    Returns
    -------
    list of dict
        Per jammer: weighted ``mean`` and ``sd`` of each variable, the
        weighted ``ess`` (``1 / sum w^2``) and ``pareto_k``.
    """
    arrays = _arrays(_trackers(run))
    out = []
    for j in range(arrays["log_weight"].shape[1]):
        lw = arrays["log_weight"][:, j]
        w = np.exp(lw - lw.max())
        w /= w.sum()
        row: dict[str, Any] = {"jammer": j}
        for name in _VARS:
            v = arrays[name][:, j]
            mean = float((w * v).sum())
            row[name] = {"mean": mean, "sd": float(math.sqrt(max((w * (v - mean) ** 2).sum(), 0)))}
        row["ess"] = float(1.0 / (w**2).sum())
        row["pareto_k"] = pareto_khat(lw)
        out.append(row)
    return out


def write_pair_plot(run: RunRecord | str | os.PathLike[str], path: str | os.PathLike[str]) -> Path:
    """Write a pair plot of each jammer's posterior (weighted resample) with ArviZ.

    ArviZ plots draws as equally weighted, so the particles are first
    resampled systematically by their importance weights.
    """
    import arviz as az
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    arrays = _arrays(_trackers(run))
    n, n_jam = arrays["log_weight"].shape
    rng = np.random.default_rng(0)
    resampled = {k: np.empty((1, n, n_jam)) for k in ("jammer_x", "jammer_y", "power_w")}
    for j in range(n_jam):
        lw = arrays["log_weight"][:, j]
        w = np.exp(lw - lw.max())
        w /= w.sum()
        idx = np.searchsorted(np.cumsum(w), (rng.uniform() + np.arange(n)) / n)
        idx = np.minimum(idx, n - 1)
        for k in resampled:
            resampled[k][0, :, j] = arrays[k][idx, j]
    names = ["jammer_x", "jammer_y", "power_w"]
    if int(str(az.__version__).split(".")[0]) < 1 and hasattr(az, "plot_pair"):
        data = az.convert_to_inference_data(resampled)
        axes = az.plot_pair(data, var_names=names, kind="scatter")
        fig = np.asarray(axes).ravel()[0].get_figure()
    else:
        # ArviZ 1.x moved its plots to arviz-plots: draw the scatter matrix here
        k = len(names)
        fig, axes = plt.subplots(k, k, figsize=(2.6 * k, 2.6 * k), squeeze=False)
        for r, a in enumerate(names):
            for c, b in enumerate(names):
                ax = axes[r][c]
                if r == c:
                    ax.hist(resampled[a][0].ravel(), bins=30, color="tab:green")
                else:
                    for j in range(n_jam):
                        ax.plot(resampled[b][0, :, j], resampled[a][0, :, j], ".", ms=2)
                if r == k - 1:
                    ax.set_xlabel(b)
                if c == 0:
                    ax.set_ylabel(a)
    from gdbn.inference.plots import save_figure

    return save_figure(fig, path)
