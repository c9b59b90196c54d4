"""ArviZ export of a run's jammer posterior: equal-weight draws, the weighted particles beside.

This module owns :func:`to_inference_data`, the one converter from a run
record's weighted jammer particles to an ArviZ object, for both ArviZ 0.x
(``az.from_dict`` with one keyword per group, returns ``InferenceData``) and
ArviZ 1.x (``arviz_base.from_dict`` with a dict of groups, returns
``xarray.DataTree``): it detects the installed version and builds the same
groups through the right API.

ArviZ treats every draw of ``posterior`` as equally weighted, so weighted
particles cannot go there as they are (``az.summary`` would ignore the
weights). :func:`equal_weight_indices` resamples them systematically and then
shuffles the *blocks* of copies with a seeded permutation: each particle's
``c_i ~ N w_i`` copies stay adjacent, so the draws' autocorrelation makes
``az.ess`` estimate ``N^2 / sum c_i^2``, which is the weighted ESS
``1 / sum w_i^2`` up to the rounding of ``N w_i`` to whole copies (a full
shuffle would make ``az.ess`` report N however degenerate the weights).
Measured at N = 2000: ``az.ess / (1 / sum w^2)`` lies in [0.63, 0.98] for
lognormal weights of sigma 0.5; for heavier weights (copies up to ~20 long)
the single-chain estimate has a long right tail (up to 2.7 at the 99th
percentile for sigma 1), so read ``weighted ESS`` from
:func:`~gdbn.inference.diagnostics.posterior_summary` when they disagree.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np
import torch

from gdbn.inference.diagnostics.weights import VARS, particle_arrays, trackers_of
from gdbn.inference.localisation import systematic_resample
from gdbn.inference.records import RunRecord

__all__ = [
    "arviz_major",
    "equal_weight_indices",
    "inference_data_groups",
    "to_inference_data",
    "trackers_to_inference_data",
]

_HISTORY = ("history_step", "history_mean_x", "history_mean_y", "history_ess")


def equal_weight_indices(log_weights: np.ndarray, generator: torch.Generator) -> np.ndarray:
    """Pick N equal-weight draws from N weighted particles; return their indices.

    Systematic resampling (each particle kept ``floor`` or ``ceil`` of
    ``N w_i`` times), then a seeded shuffle of the order of the kept
    particles, each particle's copies staying adjacent.

    Parameters
    ----------
    log_weights : ndarray of shape (N,)
        Unnormalised log weights; ``-inf`` for dead particles.
    generator : torch.Generator
        Seeds the resampling offset and the shuffle.

    Returns
    -------
    ndarray of int64, shape (N,)
    """
    lw = torch.as_tensor(np.asarray(log_weights, dtype=np.float64))
    idx = systematic_resample(lw, generator)
    # Laid out in particle order, the kept indices are non-decreasing: runs of copies.
    kept, copies = torch.unique_consecutive(idx, return_counts=True)
    perm = torch.randperm(kept.numel(), generator=generator)
    return torch.repeat_interleave(kept[perm], copies[perm]).numpy()


def inference_data_groups(trackers: list[dict], seed: int = 0) -> tuple[dict, dict, dict]:
    """Build the groups, coords and dims of the export, whatever the ArviZ version.

    Returns
    -------
    groups : dict of dict of ndarray
        ``posterior``: ``jammer_x``, ``jammer_y``, ``radius_m``, ``power_w``,
        shape (1, N, J): equal-weight draws (:func:`equal_weight_indices`).
        ``sample_stats``: ``particle`` (1, N, J), the index in
        ``weighted_posterior`` of the particle each draw copies.
        ``weighted_posterior``: the raw particles (same variables) and
        ``log_weight``, their normalised log importance weights, (1, N, J).
        ``constant_data``: per-update history of each tracker
        (``history_step``, ``history_mean_x``, ``history_mean_y``,
        ``history_ess``), shape (J, U), NaN-padded.
    coords : dict
        ``jammer`` (J,) and ``update`` (U,).
    dims : dict
        Non-sample dims of every variable.
    """
    arrays = particle_arrays(trackers)
    n, n_jam = arrays["log_weight"].shape
    gen = torch.Generator().manual_seed(int(seed))
    lw = arrays["log_weight"]
    lw = lw - np.logaddexp.reduce(lw, axis=0, keepdims=True)
    picks = np.stack([equal_weight_indices(lw[:, j], gen) for j in range(n_jam)], -1)
    cols = np.arange(n_jam)[None, :]
    posterior = {k: arrays[k][picks, cols][None] for k in VARS}
    weighted = {k: arrays[k][None] for k in VARS} | {"log_weight": lw[None]}
    n_up = max((len(t.get("history", [])) for t in trackers), default=0) or 1
    hist = {name: np.full((n_jam, n_up), np.nan) for name in _HISTORY}
    for j, t in enumerate(trackers):
        for u, h in enumerate(t.get("history", [])):
            hist["history_step"][j, u] = h["step"]
            hist["history_mean_x"][j, u] = h["mean"][0]
            hist["history_mean_y"][j, u] = h["mean"][1]
            hist["history_ess"][j, u] = h["ess"]
    groups = {
        "posterior": posterior,
        "sample_stats": {"particle": picks[None].astype(np.int64)},
        "weighted_posterior": weighted,
        "constant_data": hist,
    }
    coords = {"jammer": np.arange(n_jam), "update": np.arange(n_up)}
    dims = {k: ["jammer"] for k in (*VARS, "log_weight", "particle")}
    dims.update({k: ["jammer", "update"] for k in _HISTORY})
    return groups, coords, dims


def arviz_major() -> int:
    """Major version of the installed ArviZ (0 or 1; 1.x re-exports ``arviz_base``)."""
    import arviz as az

    return int(str(az.__version__).split(".")[0])


def _build_0x(groups: dict, coords: dict, dims: dict):
    # ArviZ 0.x: from_dict knows the standard groups only; the weighted
    # particles join through add_groups as a Dataset (same coords and dims).
    import arviz as az

    standard = {k: v for k, v in groups.items() if k != "weighted_posterior"}
    idata = az.from_dict(**standard, coords=coords, dims=dims)
    weighted = az.dict_to_dataset(groups["weighted_posterior"], coords=coords, dims=dims)
    idata.add_groups(weighted_posterior=weighted)
    return idata


def _build_1x(groups: dict, coords: dict, dims: dict):
    # ArviZ 1.x: arviz_base.from_dict takes every group in one dict (custom
    # groups included) and returns an xarray.DataTree.
    import arviz_base

    return arviz_base.from_dict(groups, coords=coords, dims=dims)


def to_inference_data(
    run: RunRecord | str | os.PathLike[str], *, seed: int = 0, api: str = "auto"
) -> Any:
    """Convert a run's jammer posterior to an ArviZ object.

    Parameters
    ----------
    run : RunRecord or path to a run record
    seed : int
        Seed of the resampling and the shuffle of the equal-weight draws.
    api : {"auto", "0.x", "1.x"}
        Which ArviZ API builds the object: the installed ArviZ's by default;
        "1.x" uses ``arviz_base`` (installable beside ArviZ 0.x).

    Returns
    -------
    arviz.InferenceData (ArviZ 0.x) or xarray.DataTree (ArviZ 1.x)
        Groups as in :func:`inference_data_groups`: ``posterior`` with dims
        ``(chain, draw, jammer)`` (one chain of N equal-weight draws, safe
        for ``az.summary`` / ``az.ess`` / plots), ``sample_stats``,
        ``weighted_posterior`` (the particles with their ``log_weight``) and
        ``constant_data``.

    Examples
    --------
    >>> import arviz as az  # doctest: +SKIP
    >>> idata = to_inference_data("run.json")  # doctest: +SKIP
    >>> az.summary(idata, var_names=["jammer_x", "jammer_y"])  # doctest: +SKIP
    """
    return trackers_to_inference_data(trackers_of(run), seed=seed, api=api)


def trackers_to_inference_data(trackers: list[dict], *, seed: int = 0, api: str = "auto") -> Any:
    """Convert weighted particle sets in the run record's tracker layout to an ArviZ object.

    Parameters
    ----------
    trackers : list of dict
        Each with ``xy`` (P, 2), ``radius_m`` (P,), ``power_w`` (P,),
        ``log_weights`` (P,) and optionally ``history`` (as in
        ``RunRecord.posterior_trackers``; e.g. from
        :meth:`~gdbn.inference.localisation.ImportancePosterior.as_tracker`).
    seed, api
        As in :func:`to_inference_data`.
    """
    if api not in ("auto", "0.x", "1.x"):
        raise ValueError(f"api: expected 'auto', '0.x' or '1.x', got {api!r}")
    groups, coords, dims = inference_data_groups(trackers, seed)
    major = arviz_major() if api == "auto" else (1 if api == "1.x" else 0)
    return _build_1x(groups, coords, dims) if major >= 1 else _build_0x(groups, coords, dims)
