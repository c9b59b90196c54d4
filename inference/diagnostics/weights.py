"""Importance-weight diagnostics of a run's jammer particles: weighted moments, ESS, Pareto k-hat.

This module owns what can be read off one weighted particle set per
jammer without resampling: :func:`posterior_summary` (weighted means and
standard deviations, the effective sample size ``1 / sum w^2``, and the
Pareto k-hat of the weights with its status) and :func:`pareto_khat`, which
fits the generalized Pareto tail with Pyro's
:func:`pyro.ops.stats.fit_generalized_pareto` on the tail PSIS uses (as
:func:`pyro.infer.importance.psis_diagnostic` does), instead of a
hand-written fit. R-hat needs several chains and is not reported. It also
reads the run record's particles into arrays, for the ArviZ export and the
pair plots.
"""

from __future__ import annotations

import math
import os
from typing import Any

import numpy as np
import torch
from pyro.ops.stats import fit_generalized_pareto

from gdbn.inference.records import RunRecord

__all__ = ["PARETO_K_STATUS", "pareto_khat", "pareto_khat_status", "posterior_summary"]

VARS = ("jammer_x", "jammer_y", "radius_m", "power_w")

# What a non-finite k-hat means (JSON prints it as null beside this status).
PARETO_K_STATUS = {
    "ok": "k-hat fitted; below 0.7 the self-normalised estimates are reliable",
    "bounded": "the largest weights are equal (e.g. a resampled set): k-hat = -inf, reliable",
    "dominated": "fewer than five tail weights are distinguishable from zero: k-hat = +inf",
    "too_few_weights": "fewer than 25 finite weights: k-hat undefined (NaN)",
}

_MIN_WEIGHTS = 25  # PSIS's tail (min(S/5, 3 sqrt S)) has at least 5 members from S = 25 on
_MIN_TAIL = 5


def trackers_of(run: RunRecord | str | os.PathLike[str]) -> list[dict]:
    """Return the checked jammer posterior of a run record (or of the file at ``run``)."""
    if not isinstance(run, RunRecord):
        run = RunRecord.load(run)
    # checked: a malformed posterior is refused naming its field (RunRecordError)
    return run.posterior_trackers()


def particle_arrays(trackers: list[dict]) -> dict[str, np.ndarray]:
    """Stack the trackers' particles into arrays of shape (P, J), cut to the shortest.

    Returns
    -------
    dict of ndarray of shape (P, J)
        ``jammer_x``, ``jammer_y``, ``radius_m``, ``power_w`` and
        ``log_weight`` (the recorded log importance weights).
    """
    n = min(len(t["log_weights"]) for t in trackers)
    xy = np.stack([np.asarray(t["xy"], dtype=np.float64)[:n] for t in trackers], -1)

    def column(key: str) -> np.ndarray:
        return np.stack([np.asarray(t[key], dtype=np.float64)[:n] for t in trackers], -1)

    return {
        "jammer_x": xy[:, 0, :],
        "jammer_y": xy[:, 1, :],
        "radius_m": column("radius_m"),
        "power_w": column("power_w"),
        "log_weight": column("log_weights"),
    }


def pareto_khat(log_weights: np.ndarray) -> float:
    """Pareto k-hat of importance weights: the PSIS generalized Pareto fit of the upper tail.

    The tail is the ``ceil(min(S / 5, 3 sqrt(S)))`` largest weights above the
    cutoff, as in :func:`pyro.infer.importance.psis_diagnostic`; the fit is
    :func:`pyro.ops.stats.fit_generalized_pareto` (Zhang-Stephens with the
    PSIS weakly informative prior). ``k < 0.7`` is the usual threshold for
    reliable self-normalised estimates.

    Parameters
    ----------
    log_weights : ndarray of shape (S,)
        Unnormalised; ``-inf`` (dead particles) are ignored.

    Returns
    -------
    float
        ``-inf`` when the tail weights are equal (a resampled set),
        ``inf`` when fewer than five tail weights are distinguishable from
        zero (one weight dominates), ``nan`` for fewer than 25 finite weights
        (see :data:`PARETO_K_STATUS`).
    """
    lw = np.asarray(log_weights, dtype=np.float64).reshape(-1)
    lw = np.sort(lw[np.isfinite(lw)])
    s = lw.size
    if s < _MIN_WEIGHTS:
        return float("nan")
    lw = lw - lw[-1]
    m = int(math.ceil(min(0.2 * s, 3.0 * math.sqrt(s))))
    cutoff = lw[-m - 1]
    if lw[-1] - cutoff <= 1e-12:
        return float("-inf")
    cutoff = max(cutoff, math.log(1e-15))  # as psis_diagnostic: below it the tail is zero
    tail = lw[lw > cutoff]
    excess = np.exp(tail) - math.exp(cutoff)
    if np.count_nonzero(excess > 0) < _MIN_TAIL:
        return float("inf")
    k, _ = fit_generalized_pareto(torch.from_numpy(excess[excess > 0]))
    return float(k)


def pareto_khat_status(k: float) -> str:
    """Key of :data:`PARETO_K_STATUS` for a k-hat returned by :func:`pareto_khat`."""
    if math.isnan(k):
        return "too_few_weights"
    if k == -math.inf:
        return "bounded"
    if k == math.inf:
        return "dominated"
    return "ok"


def posterior_summary(run: RunRecord | str | os.PathLike[str]) -> list[dict[str, Any]]:
    """Weighted summary of every tracked jammer's posterior.

    Parameters
    ----------
    run : RunRecord or path to a run record

    Returns
    -------
    list of dict
        Per jammer: weighted ``mean`` and ``sd`` of each variable, the
        weighted ``ess`` (``1 / sum w^2``), ``pareto_k`` (float, possibly
        ``-inf`` / ``inf`` / ``nan``) and ``pareto_k_status`` (a key of
        :data:`PARETO_K_STATUS` saying what a non-finite k-hat means).
    """
    arrays = particle_arrays(trackers_of(run))
    out = []
    for j in range(arrays["log_weight"].shape[1]):
        lw = arrays["log_weight"][:, j]
        w = np.exp(lw - lw.max())
        w /= w.sum()
        row: dict[str, Any] = {"jammer": j}
        for name in VARS:
            v = arrays[name][:, j]
            mean = float((w * v).sum())
            row[name] = {"mean": mean, "sd": float(math.sqrt(max((w * (v - mean) ** 2).sum(), 0)))}
        row["ess"] = float(1.0 / (w**2).sum())
        row["pareto_k"] = pareto_khat(lw)
        row["pareto_k_status"] = pareto_khat_status(row["pareto_k"])
        out.append(row)
    return out
