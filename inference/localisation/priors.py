"""Priors over a jammer hypothesis: the learned type value sets, the position box.

This module owns the Pyro distributions of the latent sites of
:class:`~gdbn.inference.localisation.JammerModel` (``DiscreteValues`` for the
learned radii and powers, a box-uniform position prior that gives ``-inf``
outside instead of failing validation) and :class:`_Prior`, the seeded
sampler and Metropolis proposal the resample-move SMC uses for one type
parameter. :func:`priors_from_world` reads the jammer types a fitted world
model learned (the motion dictionary's anti-jamming tokens), so a user's
Pyro model has the priors of the bundle it flies with.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import pyro.distributions as dist
import torch
from pyro.distributions import TorchDistribution
from torch import Tensor
from torch.distributions import constraints

from gdbn.inference.localisation._common import DTYPE, LocalisationError

__all__ = ["DiscreteValues", "priors_from_world", "world_prior_kwargs"]

# Used when a world model learned no jammer type (no jammed demonstration):
# the paper's setup, {50 m} x {0.2, 0.5, 1.0} W.
DEFAULT_RADII_M = (50.0,)
DEFAULT_POWERS_W = (0.2, 0.5, 1.0)


class _OneOf(constraints.Constraint):
    """Support of :class:`DiscreteValues`: a finite set of real values."""

    is_discrete = True
    event_dim = 0

    def __init__(self, values: Tensor):
        self.values = values
        super().__init__()

    def check(self, value: Tensor) -> Tensor:
        return torch.isclose(value[..., None], self.values, rtol=1e-9, atol=1e-12).any(-1)


class DiscreteValues(TorchDistribution):
    """A categorical distribution over a finite set of real values.

    The learned jammer types are a few radii and powers (e.g. {50 m} and
    {0.2, 0.5, 1.0} W); this keeps the Pyro sites ``radius_m`` and
    ``power_w`` in physical units instead of category indices.

    Parameters
    ----------
    values : Tensor of shape (K,)
        The values, distinct.
    probs : Tensor of shape (..., K), optional
        Their probabilities (normalised here); uniform by default.
    """

    arg_constraints: dict = {}
    has_enumerate_support = True

    def __init__(self, values, probs=None, validate_args=None):
        values = torch.as_tensor(values, dtype=DTYPE).reshape(-1)
        if probs is None:
            probs = torch.full_like(values, 1.0 / values.numel())
        probs = torch.as_tensor(probs, dtype=DTYPE)
        self.values = values
        self.probs = probs / probs.sum(-1, keepdim=True)
        super().__init__(self.probs.shape[:-1], torch.Size(), validate_args=validate_args)

    @constraints.dependent_property(is_discrete=True, event_dim=0)
    def support(self):
        """Return the value set as a constraint."""
        return _OneOf(self.values)

    def expand(self, batch_shape, _instance=None):
        """Expand the batch shape (the value set is shared)."""
        new = self._get_checked_instance(DiscreteValues, _instance)
        batch_shape = torch.Size(batch_shape)
        new.values = self.values
        new.probs = self.probs.expand(batch_shape + self.values.shape)
        super(DiscreteValues, new).__init__(batch_shape, torch.Size(), validate_args=False)
        new._validate_args = self._validate_args
        return new

    def sample(self, sample_shape=torch.Size()):
        """Draw values (from the global torch RNG, like every Pyro distribution)."""
        shape = torch.Size(sample_shape) + self.batch_shape
        cat = torch.distributions.Categorical(probs=self.probs, validate_args=False)
        return self.values[cat.sample(torch.Size(sample_shape))].reshape(shape)

    def log_prob(self, value):
        """Log probability of each value; -inf off the value set (without validation)."""
        if self._validate_args:
            self._validate_sample(value)
        match = torch.isclose(value[..., None], self.values, rtol=1e-9, atol=1e-12)
        return torch.where(match, torch.log(self.probs), -math.inf).logsumexp(-1)

    def enumerate_support(self, expand=True):
        """Return the values along a new leftmost dimension."""
        k = self.values.numel()
        out = self.values.reshape((k,) + (1,) * len(self.batch_shape))
        return out.expand((k,) + self.batch_shape) if expand else out


class _BoxUniform(TorchDistribution):
    """Uniform prior over an axis-aligned box of the ground plane.

    The log density is ``-inf`` outside rather than a validation error: the
    detection guide may propose centres outside the mission area, and those
    proposals must simply get zero importance weight.
    """

    arg_constraints: dict = {}
    support = constraints.real_vector

    def __init__(self, low: Tensor, high: Tensor, batch_shape=torch.Size(), validate_args=None):
        self.low = torch.as_tensor(low, dtype=DTYPE)
        self.high = torch.as_tensor(high, dtype=DTYPE)
        self._log_area = float(torch.log(torch.prod(self.high - self.low)))
        super().__init__(torch.Size(batch_shape), torch.Size([2]), validate_args=validate_args)

    def expand(self, batch_shape, _instance=None):
        return _BoxUniform(self.low, self.high, batch_shape, validate_args=False)

    def sample(self, sample_shape=torch.Size()):
        shape = torch.Size(sample_shape) + self.batch_shape + (2,)
        return self.low + (self.high - self.low) * torch.rand(shape, dtype=DTYPE)

    def log_prob(self, value):
        inside = ((value >= self.low) & (value <= self.high)).all(-1)
        return torch.where(inside, -self._log_area, -math.inf)


class _Prior:
    """A one-dimensional prior over a jammer type parameter: a value set or a Uniform range.

    Parameters
    ----------
    spec : float, sequence of float, mapping value -> probability, or pyro Uniform
    name : str
        The constructor argument, for error messages.
    """

    def __init__(self, spec: Any, name: str):
        self.name = name
        if isinstance(spec, dist.Uniform):
            lo, hi = float(spec.low), float(spec.high)
            if not (0 < lo < hi and math.isfinite(hi)):
                raise LocalisationError(f"{name}: expected 0 < low < high, got [{lo}, {hi}]")
            self.kind = "uniform"
            self.low, self.high = lo, hi
            self.values = None
            self.probs = None
            self.upper = hi
            self.lower = lo
            return
        if isinstance(spec, Mapping):
            values = [float(v) for v in spec.keys()]
            probs = [float(p) for p in spec.values()]
        elif isinstance(spec, (int, float)) and not isinstance(spec, bool):
            values, probs = [float(spec)], [1.0]
        elif isinstance(spec, Sequence) and not isinstance(spec, str):
            values = [float(v) for v in spec]
            probs = [1.0] * len(values)
        else:
            raise LocalisationError(
                f"{name}: expected a value, a list of values, a mapping value -> probability "
                f"or pyro.distributions.Uniform, got {spec!r}"
            )
        if not values or len(set(values)) != len(values):
            raise LocalisationError(f"{name}: expected distinct values, got {values}")
        if not all(math.isfinite(v) and v > 0 for v in values):
            raise LocalisationError(f"{name}: expected positive finite values, got {values}")
        if not all(math.isfinite(p) and p >= 0 for p in probs) or sum(probs) <= 0:
            raise LocalisationError(f"{name}: expected non-negative probabilities, got {probs}")
        self.kind = "discrete"
        self.values = torch.tensor(values, dtype=DTYPE)
        self.probs = torch.tensor(probs, dtype=DTYPE) / sum(probs)
        self.upper = max(values)
        self.lower = min(values)

    def distribution(self) -> TorchDistribution:
        """Return the prior as a Pyro distribution (batch shape ())."""
        if self.kind == "uniform":
            return dist.Uniform(
                torch.tensor(self.low, dtype=DTYPE), torch.tensor(self.high, dtype=DTYPE)
            )
        return DiscreteValues(self.values, self.probs)

    def sample(self, n: int, generator: torch.Generator) -> Tensor:
        """Draw ``n`` values, shape (n,)."""
        if self.kind == "uniform":
            u = torch.rand(n, generator=generator, dtype=DTYPE)
            return self.low + (self.high - self.low) * u
        idx = torch.multinomial(self.probs, n, replacement=True, generator=generator)
        return self.values[idx]

    def propose(
        self, value: Tensor, generator: torch.Generator, move_prob: float
    ) -> tuple[Tensor, Tensor]:
        """Metropolis proposal and its log acceptance term (prior ratio x proposal ratio).

        Discrete: with probability ``move_prob`` an independent draw from the
        prior, whose proposal ratio cancels the prior ratio (term 0).
        Uniform: a symmetric random walk of 2% of the range, the term being
        the prior ratio (0 inside, -inf outside).
        """
        n = value.shape[0]
        if self.kind == "uniform":
            step = 0.02 * (self.high - self.low) * torch.randn(n, generator=generator, dtype=DTYPE)
            move = torch.rand(n, generator=generator, dtype=DTYPE) < move_prob
            new = torch.where(move, value + step, value)
            ok = (new >= self.low) & (new <= self.high)
            return new, torch.where(ok, 0.0, -math.inf).to(DTYPE)
        if self.values.numel() == 1:
            return value, torch.zeros_like(value)
        move = torch.rand(n, generator=generator, dtype=DTYPE) < move_prob
        new = torch.where(move, self.sample(n, generator), value)
        return new, torch.zeros_like(value)

    def log_prob(self, value: Tensor) -> Tensor:
        """Prior log density (mass) at ``value``."""
        return self.distribution().log_prob(value)

    def rank_of(self, value: Tensor) -> Tensor:
        """Index of each value in the value set (0 for a continuous prior), for sorting."""
        if self.kind == "uniform":
            return torch.zeros_like(value)
        return (value[:, None] - self.values).abs().argmin(-1).to(DTYPE)


def priors_from_world(world: Any) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Jammer-type priors learned by a fitted world model: its radii and powers.

    The motion dictionary learns one anti-jamming token per (radius, power)
    type seen in training; the localiser's type priors are those value sets,
    uniform, as the agent flies them (the paper's types when none was seen).

    Parameters
    ----------
    world : gdbn.models.world.WorldModel
        Fitted (e.g. ``WorldModel.load(bundle)``).

    Returns
    -------
    radius_prior_m, power_prior_w : tuple of float
        Sorted distinct values.
    """
    motion = getattr(world, "motion", None)
    tokens = getattr(motion, "tokens", None)
    if tokens is None:
        raise LocalisationError(
            "world: expected a fitted gdbn.models.world.WorldModel (with a motion dictionary "
            f"holding tokens), got {type(world).__name__}"
        )
    typed = [t for t in tokens if t[0] > 0]
    radii = tuple(sorted({float(r) for r, _ in typed})) or DEFAULT_RADII_M
    powers = tuple(sorted({float(p) for _, p in typed})) or DEFAULT_POWERS_W
    return radii, powers


def world_prior_kwargs(world: Any) -> dict:
    """Return a world file's jammer prior as :class:`JammerLocaliser` arguments.

    ``radius_prior_m``, ``power_prior_w``, ``speed_prior_mps`` and
    ``switching`` from a World or its ``jammers`` (JammerPrior).
    """
    jammers = getattr(world, "jammers", world)
    for name in ("radius_m", "power_w", "speed_mps", "switching"):
        if not hasattr(jammers, name):
            raise LocalisationError(
                f"world: expected a World or a JammerPrior (with {name}), "
                f"got {type(world).__name__}"
            )
    return {
        "radius_prior_m": list(jammers.radius_m),
        "power_prior_w": list(jammers.power_w),
        "speed_prior_mps": tuple(jammers.speed_mps),
        "switching": bool(jammers.switching),
    }
