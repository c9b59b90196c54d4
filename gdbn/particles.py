"""Particle clouds and filter reports shared by both Markov jump particle filters.

This module owns the small typed records of MJPF filtering (BlackJAX style):
:class:`ParticleState` (the cloud after a step), :class:`StepInfo` (what one
step saw), :class:`FilterRun` (a filtered sequence), and the systematic
resampling both the Rao-Blackwellised filter (:mod:`gdbn.mjpf`) and the
general model filter (:mod:`gdbn.filtering`) use.

References
----------
``docs/design.md``, "The MJPF and its abnormalities".
"""

from __future__ import annotations

from typing import NamedTuple

import torch

__all__ = ["WEIGHTINGS", "FilterRun", "ParticleState", "StepInfo", "systematic_resample"]

WEIGHTINGS = ("likelihood", "diagnostic", "both")


class ParticleState(NamedTuple):
    """The particle cloud after a step.

    Attributes
    ----------
    letter : LongTensor of shape (N,)
        Letter ``S_t`` of each particle.
    duration : LongTensor of shape (N,)
        Steps spent in that letter so far (``tau >= 1``).
    mean : Tensor of shape (N, n)
        Kalman means.
    cov : Tensor of shape (n, n) or (N, n, n)
        Kalman covariances; a single shared matrix while every particle's
        covariance is the same (shared dynamics and initial covariance).
    log_weight : Tensor of shape (N,)
        Normalised log weights (``logsumexp == 0``).
    t : int
        Number of steps processed.
    """

    letter: torch.Tensor
    duration: torch.Tensor
    mean: torch.Tensor
    cov: torch.Tensor
    log_weight: torch.Tensor
    t: int


class StepInfo(NamedTuple):
    """What one step saw.

    Attributes
    ----------
    abnormality : Tensor of shape ()
        Discrete KL abnormality (NaN if the observation is missing).
    observation_distance : Tensor of shape ()
        Weighted mean over particles of ``D_B`` between the predicted
        observation ``N(H m, H P H^T)`` and ``N(z_t, R)`` (NaN if missing).
    letter_distance : Tensor of shape ()
        Weighted mean of ``D_B`` between the prediction ``N(m, P)`` and the
        particle letter's Gaussian ``N(mean_S, cov_S)``.
    diagnostic : Tensor of shape (K,)
        The diagnostic message ``lambda(S)`` (NaN if missing).
    letter_probs : Tensor of shape (K,)
        Filtered letter distribution ``P(S_t | z_{0:t})`` (weighted particles).
    state_mean : Tensor of shape (n,)
        Filtered mean of ``x_t``.
    log_evidence : Tensor of shape ()
        ``log p(z_t | z_{0:t-1})`` estimated with the Kalman likelihoods (0 if missing).
    ess : Tensor of shape ()
        Effective sample size after weighting, before resampling.
    resampled : BoolTensor of shape ()
    missing : BoolTensor of shape ()
    """

    abnormality: torch.Tensor
    observation_distance: torch.Tensor
    letter_distance: torch.Tensor
    diagnostic: torch.Tensor
    letter_probs: torch.Tensor
    state_mean: torch.Tensor
    log_evidence: torch.Tensor
    ess: torch.Tensor
    resampled: torch.Tensor
    missing: torch.Tensor


class FilterRun(NamedTuple):
    """A filtered sequence: every :class:`StepInfo` field stacked over time ``T``.

    Attributes
    ----------
    abnormality, observation_distance, letter_distance : Tensor of shape (T,)
    diagnostic, letter_probs : Tensor of shape (T, K)
    state_mean : Tensor of shape (T, n)
    log_evidence, ess : Tensor of shape (T,)
    resampled, missing : BoolTensor of shape (T,)
    final_state : ParticleState
    n_missing : int
        Number of missing (NaN) observations.
    """

    abnormality: torch.Tensor
    observation_distance: torch.Tensor
    letter_distance: torch.Tensor
    diagnostic: torch.Tensor
    letter_probs: torch.Tensor
    state_mean: torch.Tensor
    log_evidence: torch.Tensor
    ess: torch.Tensor
    resampled: torch.Tensor
    missing: torch.Tensor
    final_state: ParticleState
    n_missing: int


def systematic_resample(
    weights: torch.Tensor, generator: torch.Generator | None = None
) -> torch.Tensor:
    """Systematic resampling indices.

    Parameters
    ----------
    weights : Tensor of shape (N,)
        Normalised weights.
    generator : torch.Generator, optional

    Returns
    -------
    LongTensor of shape (N,)
        Ancestor of each new particle.
    """
    N = weights.shape[0]
    u = torch.rand((), dtype=weights.dtype, generator=generator)
    positions = (torch.arange(N, dtype=weights.dtype) + u) / N
    cdf = weights.cumsum(0)
    return torch.searchsorted(cdf, positions * cdf[-1]).clamp_max(N - 1)
