"""Shared pieces of the localisation package: float dtype, a constant, error type, arg checks."""

from __future__ import annotations

import math

import torch

__all__ = ["DTYPE", "LocalisationError"]

DTYPE = torch.float64
LOG_2PI = math.log(2.0 * math.pi)


class LocalisationError(ValueError):
    """A localiser argument or state that cannot be used (names the parameter)."""


def _check_localiser_args(
    n_particles, block_size, ess_threshold, n_mcmc_steps, defensive_prob,
    theta_star_delta_nats, compute_dtype,
) -> None:
    """Refuse a bad scalar argument of :class:`JammerLocaliser`, naming it."""
    if isinstance(n_particles, bool) or not isinstance(n_particles, int) or n_particles < 2:
        raise LocalisationError(f"n_particles: expected an integer >= 2, got {n_particles!r}")
    if isinstance(block_size, bool) or not isinstance(block_size, int) or block_size < 1:
        raise LocalisationError(f"block_size: expected an integer >= 1, got {block_size!r}")
    if not 0.0 < ess_threshold <= 1.0:
        raise LocalisationError(
            f"ess_threshold: expected a value in (0, 1], got {ess_threshold}"
        )
    if not (isinstance(n_mcmc_steps, int) and n_mcmc_steps >= 0):
        raise LocalisationError(f"n_mcmc_steps: expected an integer >= 0, got {n_mcmc_steps!r}")
    if not 0.0 < defensive_prob <= 1.0:
        raise LocalisationError(
            f"defensive_prob: expected a value in (0, 1], got {defensive_prob}"
        )
    if not (
        isinstance(theta_star_delta_nats, (int, float))
        and not isinstance(theta_star_delta_nats, bool)
        and math.isfinite(theta_star_delta_nats)
        and theta_star_delta_nats >= 0
    ):
        raise LocalisationError(
            "theta_star_delta_nats: expected a finite value >= 0, "
            f"got {theta_star_delta_nats!r}"
        )
    if compute_dtype not in (torch.float32, torch.float64):
        raise LocalisationError(
            f"compute_dtype: expected torch.float32 or torch.float64, got {compute_dtype!r}"
        )


def _check_probability(name: str, value: float) -> float:
    """Return ``value`` as a float if it is a probability in [0, 1], else refuse it by name."""
    if not 0.0 <= float(value) <= 1.0:
        raise LocalisationError(f"{name}: expected a probability in [0, 1]; got {value!r}")
    return float(value)
