"""The jammer posterior of a user's own SINR trace, by Pyro's importance sampler.

This module owns the offline path from a trace to a posterior: the
:class:`~gdbn.inference.localisation.JammerModel` (priors from a fitted
bundle with :meth:`~gdbn.inference.localisation.JammerModel.from_world`)
conditioned on the measured ``sinr_db`` with :func:`pyro.condition` and run
with :class:`pyro.infer.Importance`, the detection guide of the online
localiser as proposal (:func:`detection_guide`). The result,
:class:`ImportancePosterior`, holds weighted samples of the same sites the
localiser's particles hold, so both export and diagnose alike.

References
----------
Eqs. (3), (4), (6) and (19), numbered as in docs/design.md, "Equation
numbering"; docs/design.md, "The model is the engine".
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pyro
import torch
from pyro.infer import Importance
from torch import Tensor

from gdbn.datasets import physics
from gdbn.inference.localisation._common import DTYPE, LocalisationError
from gdbn.inference.localisation.guide import _DetectionGuide
from gdbn.inference.localisation.model import JammerModel

__all__ = ["ImportancePosterior", "detection_guide", "importance_posterior"]

_SITES = ("jammer_xy", "radius_m", "power_w")


@dataclass(frozen=True)
class ImportancePosterior:
    """Weighted samples of a jammer posterior.

    Attributes
    ----------
    samples : dict of Tensor
        ``jammer_xy`` (S, 2), ``radius_m`` (S,), ``power_w`` (S,).
    log_weights : Tensor of shape (S,)
        Normalised (``logsumexp == 0``).
    log_evidence : float
        Importance estimate of ``log p(sinr_db)`` (mean unnormalised weight).
    """

    samples: dict[str, Tensor]
    log_weights: Tensor
    log_evidence: float

    @property
    def ess(self) -> float:
        """Effective sample size ``1 / sum w^2`` of the weights."""
        return float(torch.exp(-torch.logsumexp(2.0 * self.log_weights, 0)))

    def mean(self, site: str) -> Tensor:
        """Weighted posterior mean of a site (shape of one sample)."""
        w = torch.exp(self.log_weights)
        value = self.samples[site]
        return (w.reshape((-1,) + (1,) * (value.dim() - 1)) * value).sum(0)

    def as_tracker(self, k: int = 0) -> dict:
        """Return the samples in the run record's tracker layout (for the ArviZ export)."""
        return {
            "tracker": int(k),
            "xy": self.samples["jammer_xy"].tolist(),
            "radius_m": self.samples["radius_m"].tolist(),
            "power_w": self.samples["power_w"].tolist(),
            "log_weights": self.log_weights.tolist(),
            "history": [],
        }

    def to_inference_data(self, *, seed: int = 0, api: str = "auto"):
        """Export to ArviZ: equal-weight draws in ``posterior``, samples in ``weighted_posterior``.

        See :func:`gdbn.inference.diagnostics.to_inference_data` for the groups.
        """
        from gdbn.inference.diagnostics import trackers_to_inference_data

        return trackers_to_inference_data([self.as_tracker()], seed=seed, api=api)

    def pareto_k(self) -> float:
        """PSIS Pareto k-hat of the weights (see :func:`gdbn.inference.diagnostics.pareto_khat`)."""
        from gdbn.inference.diagnostics import pareto_khat

        return pareto_khat(self.log_weights.numpy())


def _as_trace(path_xy, sinr_db) -> tuple[Tensor, Tensor]:
    path = torch.as_tensor(np.asarray(path_xy, dtype=np.float64), dtype=DTYPE)
    z = torch.as_tensor(np.asarray(sinr_db, dtype=np.float64), dtype=DTYPE)
    if path.dim() != 2 or path.shape[1] != 2 or path.shape[0] == 0:
        raise LocalisationError(
            f"path_xy: expected shape (T, 2) with T >= 1, got {tuple(path.shape)}"
        )
    if z.shape != path.shape[:1]:
        raise LocalisationError(
            f"sinr_db: expected shape ({path.shape[0]},) to match path_xy, got {tuple(z.shape)}"
        )
    if not (bool(torch.isfinite(path).all()) and bool(torch.isfinite(z).all())):
        raise LocalisationError("path_xy, sinr_db: expected finite values (drop NaN steps first)")
    return path, z


def detection_guide(
    model: JammerModel,
    path_xy,
    sinr_db,
    *,
    jam_threshold_db: float | None = None,
    defensive_prob: float = 0.1,
) -> _DetectionGuide:
    """Build the localiser's detection guide for a trace (centre one radius from the entry).

    The first observation more than ``jam_threshold_db`` below the nominal
    (jammer-free) SINR is the entry point; when the one before it is nominal,
    the boundary lies between them and the guide concentrates on the crescent
    that crossing allows (see ``guide._EntryProposal``). Its defensive disk
    covers every centre that could jam the entry point, so importance
    sampling with it stays proper.

    Parameters
    ----------
    model : JammerModel
    path_xy : array of shape (T, 2)
    sinr_db : array of shape (T,)
    jam_threshold_db : float, optional
        ``max(6, 6 sigma)`` dB by default, as in the localiser.
    defensive_prob : float
        Weight of the defensive disk.

    Returns
    -------
    callable
        A Pyro guide with the model's signature ``(path_xy, sinr_db=None,
        signal_w=None, base_w=None)``.
    """
    path, z = _as_trace(path_xy, sinr_db)
    sigma = model.sinr_noise_db
    threshold = max(6.0, 6.0 * sigma) if jam_threshold_db is None else float(jam_threshold_db)
    nominal = physics.linear_to_db(model.channel.signal_w(path) / model.noise_w)
    jammed = z < nominal - threshold
    if not bool(jammed.any()):
        raise LocalisationError(
            f"sinr_db: no observation is {threshold:g} dB below the nominal SINR; "
            "the trace shows no jammer to localise"
        )
    i = int(torch.nonzero(jammed)[0, 0])
    heading_rad = step_m = None
    if i > 0:
        v = (path[i] - path[i - 1]).numpy()
        step_m = float(math.hypot(v[0], v[1]))
        heading_rad = math.atan2(v[1], v[0]) if step_m > 0 else None
        step_m = step_m if step_m > 0 else None
    return _DetectionGuide(model, path[i].numpy(), heading_rad, step_m, defensive_prob)


def importance_posterior(
    model: JammerModel,
    path_xy,
    sinr_db,
    *,
    num_samples: int = 2000,
    guide=None,
    seed: int = 0,
) -> ImportancePosterior:
    """Posterior of one jammer given a SINR trace: ``pyro.condition`` + ``pyro.infer.Importance``.

    Parameters
    ----------
    model : JammerModel
        E.g. ``JammerModel.from_world(WorldModel.load(bundle), scenario)``.
    path_xy : array of shape (T, 2)
        UAV ground positions of the measurements.
    sinr_db : array of shape (T,)
        The measured SINR, finite (the trace should see one jammer).
    num_samples : int
        Importance samples S.
    guide : callable, optional
        Proposal with the model's signature; :func:`detection_guide` by default.
    seed : int
        Seed of the sampler (run on a forked torch RNG: the global RNG is untouched).

    Returns
    -------
    ImportancePosterior

    Examples
    --------
    >>> import numpy as np
    >>> from gdbn.datasets.expert import resample_polyline
    >>> from gdbn.datasets.scenario import parse_scenario
    >>> from gdbn.inference.localisation import JammerModel, simulate_sinr
    >>> sc = parse_scenario({"schema": 1, "targets": [{"position": [100.0, 100.0]}],
    ...     "jammers": [{"position": [500.3, 520.6], "power_w": 0.5, "radius_m": 50.0}]})
    >>> xy = resample_polyline(np.array([[400.0, 500.0], [480.0, 500.0], [480.0, 530.0]]), 1.0)
    >>> z = simulate_sinr(sc, xy, np.random.default_rng(0))
    >>> model = JammerModel(sc, radius_prior_m=[50.0], power_prior_w=[0.2, 0.5, 1.0])
    >>> post = importance_posterior(model, xy, z, num_samples=500)
    >>> round(float(post.mean("power_w")), 1)
    0.5
    """
    if isinstance(num_samples, bool) or not isinstance(num_samples, int) or num_samples < 1:
        raise LocalisationError(f"num_samples: expected an integer >= 1, got {num_samples!r}")
    path, z = _as_trace(path_xy, sinr_db)
    guide = detection_guide(model, path, z) if guide is None else guide
    # Computed once: the model would recompute them in each of the S traces.
    signal_w = model.channel.signal_w(path)
    base_w = torch.full((path.shape[0],), model.noise_w, dtype=DTYPE)
    conditioned = pyro.condition(model, data={"sinr_db": z})
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(int(seed))
        sampler = Importance(conditioned, guide=guide, num_samples=num_samples)
        sampler.run(path, None, signal_w, base_w)
    log_w = torch.stack([torch.as_tensor(lw, dtype=DTYPE) for lw in sampler.log_weights])
    samples = {
        site: torch.stack([tr.nodes[site]["value"] for tr in sampler.exec_traces]).to(DTYPE)
        for site in _SITES
    }
    norm = torch.logsumexp(log_w, 0)
    if not bool(torch.isfinite(norm)):
        raise LocalisationError(
            "sinr_db: every importance sample has zero weight under the model "
            "(check the scenario's channel and the model's position bounds)"
        )
    return ImportancePosterior(
        samples=samples,
        log_weights=log_w - norm,
        log_evidence=float(norm - math.log(num_samples)),
    )
