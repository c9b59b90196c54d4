"""Jammer localisation: Pyro importance sampling and resample-move SMC over jammer hypotheses.

This module owns the online inference of jammer hypotheses
``theta_j = (q_j, r_j, p_j)`` (ground position, jamming radius, transmit power)
from the SINR the UAV measures (Section III-C, eqs. 19-20). The measurement
model is an explicit Pyro program (:class:`JammerModel`, sites ``radius_m``,
``power_w``, ``jammer_xy`` and the observed ``sinr_db``): prior over the
mission area and the jammer types learned in training, times the Gaussian dB
noise of the channel. On a detection, :class:`JammerLocaliser` starts one
particle system per jammer with :func:`pyro.infer.importance.vectorized_importance_weights`
(a guide that puts the centre one radius away from the entry point, the
importance weights correcting for it), then updates log-weights on blocks of
new observations near that jammer and, when the effective sample size drops,
resamples systematically (in an order that keeps mirror modes' shares) and
moves every particle with random-walk Metropolis steps on the full history,
which leave the posterior invariant. The result is a proper Bayesian posterior
(checked by :func:`sbc`), and everything is batched over particles x steps x
jammers. theta* of eq. (20) is a particle of least cumulative abnormality
A^jam (= greatest log-likelihood) up to the noise floor: among the particles
whose A^jam is within ``theta_star_delta_nats`` (1 nat) of the least, the
weighted medoid. Under the gated model the likelihood is nearly flat over the arc of
centres consistent with a boundary crossing, so the plain argmin would be an
arbitrary point of that arc; the medoid is its middle. A mirror-ambiguous set
is first cut to the mode of the best particle, so theta* stays in one mode.

References
----------
Eqs. (3), (4), (6) for the measurement model; eq. (19) for the cumulative
abnormality A^jam and eq. (20) for theta*.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pyro
import pyro.distributions as dist
import torch
from pyro.distributions import TorchDistribution
from pyro.infer.importance import vectorized_importance_weights
from torch import Tensor
from torch.distributions import constraints

from gdbn.datasets.channel import Channel
from gdbn.datasets.env import PointChannel
from gdbn.datasets.scenario import Scenario, parse_scenario

__all__ = [
    "DiscreteValues",
    "JammerLocaliser",
    "JammerModel",
    "LocalisationError",
    "predicted_sinr_db",
    "sbc",
    "simulate_sinr",
    "systematic_resample",
]

DTYPE = torch.float64
_LOG_2PI = math.log(2.0 * math.pi)


class LocalisationError(ValueError):
    """A localiser argument or state that cannot be used (names the parameter)."""


# --------------------------------------------------------------------------- priors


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


class _EntryProposal(TorchDistribution):
    """Detection guide for a jammer centre: the entry point lies on the disk boundary.

    When the UAV steps from ``prev`` (not jammed) to ``entry`` (jammed), a
    gated jammer of radius r satisfies ``|c - entry| <= r < |c - prev|``: the
    centre lies in a crescent of width ``s = |entry - prev|`` one radius ahead
    of the entry point, within ``pi/2 + asin(s / 2r)`` of the heading (exact
    for ``s <= r``). The guide mixes that annular sector, sampled uniformly,
    with a defensive uniform disk of radius ``r + margin`` around the entry
    point, so its support covers every centre that could jam the entry point
    whatever happened before (importance sampling stays proper).

    Parameters
    ----------
    entry_xy : Tensor of shape (2,)
    radius_m : Tensor of shape batch_shape
        The radius of each hypothesis (sampled before the centre).
    heading_rad : float or None
        Direction from ``prev`` to ``entry``. None (no usable previous
        observation) makes the sector the whole disk of radius r.
    step_m : float or None
        ``|entry - prev|``; above the smallest radius the sector is the
        whole disk too (the half-plane argument needs ``s <= r``).
    defensive_prob : float
        Weight of the defensive disk.
    margin_m : float
        How far the defensive disk reaches beyond the radius.
    """

    arg_constraints: dict = {}
    support = constraints.real_vector

    def __init__(
        self,
        entry_xy,
        radius_m,
        heading_rad=None,
        step_m=None,
        defensive_prob=0.1,
        margin_m=2.0,
        validate_args=None,
    ):
        self.entry_xy = torch.as_tensor(entry_xy, dtype=DTYPE)
        self.radius_m = torch.as_tensor(radius_m, dtype=DTYPE)
        self.heading_rad = heading_rad
        self.step_m = step_m
        self.defensive_prob = float(defensive_prob)
        self.margin_m = float(margin_m)
        r = self.radius_m
        if heading_rad is None or step_m is None or step_m > float(r.min()):
            self._rho_lo = torch.zeros_like(r)
            self._half_span = torch.full_like(r, math.pi)
        else:
            self._rho_lo = torch.clamp(r - float(step_m), min=0.0)
            self._half_span = 0.5 * math.pi + torch.asin(torch.clamp(step_m / (2.0 * r), max=1.0))
        self._sector_area = self._half_span * (r * r - self._rho_lo**2)
        self._disk_area = math.pi * (r + self.margin_m) ** 2
        super().__init__(r.shape, torch.Size([2]), validate_args=validate_args)

    def expand(self, batch_shape, _instance=None):
        return _EntryProposal(
            self.entry_xy,
            self.radius_m.expand(batch_shape),
            self.heading_rad,
            self.step_m,
            self.defensive_prob,
            self.margin_m,
            validate_args=False,
        )

    def sample(self, sample_shape=torch.Size()):
        shape = torch.Size(sample_shape) + self.batch_shape
        r = self.radius_m.expand(shape)
        lo = self._rho_lo.expand(shape)
        half = self._half_span.expand(shape)
        u = torch.rand((4,) + shape, dtype=DTYPE)
        # Area-uniform radius in [lo, r] and uniform angle: uniform on the sector.
        rho_s = torch.sqrt(lo**2 + u[0] * (r * r - lo**2))
        phi_s = (self.heading_rad or 0.0) + (2.0 * u[1] - 1.0) * half
        rho_d = (r + self.margin_m) * torch.sqrt(u[2])
        phi_d = 2.0 * math.pi * u[1]
        defensive = u[3] < self.defensive_prob
        rho = torch.where(defensive, rho_d, rho_s)
        phi = torch.where(defensive, phi_d, phi_s)
        return self.entry_xy + torch.stack([rho * torch.cos(phi), rho * torch.sin(phi)], -1)

    def log_prob(self, value):
        d = value - self.entry_xy
        rho = torch.linalg.vector_norm(d, dim=-1)
        phi = torch.atan2(d[..., 1], d[..., 0]) - (self.heading_rad or 0.0)
        phi = torch.remainder(phi + math.pi, 2.0 * math.pi) - math.pi
        r = self.radius_m
        in_sector = (rho >= self._rho_lo) & (rho <= r) & (phi.abs() <= self._half_span)
        in_disk = rho <= r + self.margin_m
        dens = (1.0 - self.defensive_prob) * in_sector / self._sector_area
        dens = dens + self.defensive_prob * in_disk / self._disk_area
        return torch.log(dens)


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


# --------------------------------------------------------------------------- channel


def _path_gain(d2: Tensor, altitude_m: float, exponent: float) -> Tensor:
    """``(d_h^2 + H^2)^(-alpha/2)`` of eq. (3), with the common alpha = 2 as a reciprocal."""
    s = d2 + altitude_m * altitude_m
    if exponent == 2.0:
        return torch.reciprocal(s)
    return torch.pow(s, -0.5 * exponent)


def _single_jammer_sinr_db(
    path_xy: Tensor,
    jammer_xy: Tensor,
    radius_m: Tensor,
    power_w: Tensor,
    signal_w: Tensor,
    base_w: Tensor,
    altitude_m: float,
    exponent: float,
    gated: bool,
) -> Tensor:
    """SINR in dB along a path with one hypothetical jammer on top of a known floor.

    Broadcasting follows Pyro's plate convention: the path's step dimension is
    the rightmost batch dimension, so ``jammer_xy`` of shape (P, 1, 2) (or
    (2,)) against ``path_xy`` of shape (T, 2) gives (P, T) (or (T,)).

    Parameters
    ----------
    path_xy : Tensor of shape (T, 2)
    jammer_xy : Tensor of shape (..., 2)
    radius_m, power_w : Tensor of shape (...)
    signal_w, base_w : Tensor of shape (T,)
        Received CBS power and the interference-free floor (noise plus the
        other jammers' interference) at each step.

    References
    ----------
    Eqs. (3), (4) and (6).
    """
    dx = path_xy[..., 0] - jammer_xy[..., 0]
    dy = path_xy[..., 1] - jammer_xy[..., 1]
    d2 = dx * dx + dy * dy
    inter = power_w * _path_gain(d2, altitude_m, exponent)
    if gated:
        inter = torch.where(d2 <= radius_m * radius_m, inter, 0.0)
    return 10.0 * torch.log10(signal_w / (base_w + inter))


def predicted_sinr_db(
    channel: Channel,
    path_xy: Tensor,
    jammer_xy: Tensor,
    radius_m: Tensor,
    power_w: Tensor,
    *,
    signal_w: Tensor | None = None,
    extra_interference_w: Tensor | None = None,
) -> Tensor:
    """Predicted SINR along a path for batches of jammer hypotheses, in one torch expression.

    Parameters
    ----------
    channel : Channel
        Mission channel (CBS, altitude, path loss, noise, jamming model); its
        own jammers are ignored.
    path_xy : Tensor of shape (T, 2)
        UAV positions.
    jammer_xy : Tensor of shape (..., J, 2)
        J hypothetical jammers per leading index (e.g. particles ``(P, J, 2)``).
    radius_m, power_w : Tensor of shape (..., J)
    signal_w : Tensor of shape (T,), optional
        Received CBS power at the path points (computed when omitted).
    extra_interference_w : Tensor of shape (T,), optional
        Interference already known to be felt (added to the noise floor).

    Returns
    -------
    Tensor of shape (..., T)
        SINR in dB.

    References
    ----------
    Eqs. (3), (4) and (6); the gate follows ``channel.gated``.
    """
    path_xy = torch.as_tensor(path_xy, dtype=DTYPE)
    jammer_xy = torch.as_tensor(jammer_xy, dtype=DTYPE)
    radius_m = torch.as_tensor(radius_m, dtype=DTYPE)
    power_w = torch.as_tensor(power_w, dtype=DTYPE)
    if signal_w is None:
        signal_w = channel.signal_w(path_xy)
    uav = path_xy[:, None, :]  # (T, 1, 2) against jammers (..., 1, J, 2)
    diff = uav - jammer_xy[..., None, :, :]
    d2 = (diff * diff).sum(-1)  # (..., T, J)
    inter = power_w[..., None, :] * _path_gain(d2, channel.altitude_m, channel.exponent)
    if channel.gated:
        inter = torch.where(d2 <= (radius_m * radius_m)[..., None, :], inter, 0.0)
    floor = torch.as_tensor(channel.noise_w, dtype=DTYPE)
    if extra_interference_w is not None:
        floor = floor + torch.as_tensor(extra_interference_w, dtype=DTYPE)
    return 10.0 * torch.log10(signal_w / (inter.sum(-1) + floor))


def _no_jammers(scenario: Scenario) -> Scenario:
    # The localiser must never see the true jammers: drop them from its copy.
    return scenario.model_copy(update={"jammers": []})


# --------------------------------------------------------------------------- model


class JammerModel:
    """Generative model of the SINR measured along a path near one unknown jammer.

    ``radius_m ~ radius prior``, ``power_w ~ power prior``,
    ``jammer_xy ~ Uniform(position_bounds)``, and for every step t of the path
    ``sinr_db[t] ~ Normal(Gamma_t(theta), sinr_noise_db)`` where ``Gamma_t`` is
    eq. (4) with this jammer gated by eq. (6) on top of a known floor (noise
    plus the interference of jammers already estimated). With
    ``outlier_prob > 0`` the observation is a mixture with a broad
    ``Normal(Gamma_t, outlier_scale_db)``, for robustness to model mismatch.

    Calling the model runs it as a Pyro program (latent sites ``radius_m``,
    ``power_w``, ``jammer_xy``; observed site ``sinr_db`` in
    ``pyro.plate("steps", T, dim=-1)``). Particle plates go to the left of the
    step plate (``dim=-2``): ``max_plate_nesting=1``.

    Parameters
    ----------
    scenario : Scenario or Channel
        Mission information: CBS, altitude, channel parameters and area. Its
        jammers are ignored.
    radius_prior_m, power_prior_w : float, sequence, mapping or pyro Uniform
        The jammer types learned in training: value sets (uniform or with
        probabilities) or continuous Uniform ranges.
    position_bounds : ((x_lo, x_hi), (y_lo, y_hi)), optional
        Support of the uniform position prior; the mission area by default.
    sinr_noise_db : float, optional
        Measurement noise standard deviation; the scenario's by default
        (floored at 0.1 dB so a noise-free channel keeps a finite likelihood).
    outlier_prob : float
        Weight of the outlier component (0: the pure model, used by :func:`sbc`).
    outlier_scale_db : float
        Standard deviation of the outlier component.

    References
    ----------
    Eqs. (3), (4) and (6).
    """

    max_plate_nesting = 1

    def __init__(
        self,
        scenario: Scenario | Channel,
        *,
        radius_prior_m: Any = (50.0,),
        power_prior_w: Any = (0.2, 0.5, 1.0),
        position_bounds: Sequence[Sequence[float]] | None = None,
        sinr_noise_db: float | None = None,
        outlier_prob: float = 0.0,
        outlier_scale_db: float = 30.0,
    ):
        if isinstance(scenario, Channel):
            scenario = scenario.scenario
        if not isinstance(scenario, Scenario):
            raise LocalisationError(
                f"scenario: expected a Scenario or a Channel, got {type(scenario).__name__}"
            )
        self.scenario = _no_jammers(scenario)
        self.channel = Channel(self.scenario)
        self.altitude_m = float(self.channel.altitude_m)
        self.exponent = float(self.channel.exponent)
        self.noise_w = float(self.channel.noise_w)
        self.gated = bool(self.channel.gated)
        sigma = scenario.channel.sinr_noise_db if sinr_noise_db is None else sinr_noise_db
        if not (isinstance(sigma, (int, float)) and math.isfinite(sigma) and sigma >= 0):
            raise LocalisationError(f"sinr_noise_db: expected a finite value >= 0, got {sigma!r}")
        self.sinr_noise_db = max(float(sigma), 0.1)
        if not (0.0 <= outlier_prob < 1.0):
            raise LocalisationError(f"outlier_prob: expected a value in [0, 1), got {outlier_prob}")
        self.outlier_prob = float(outlier_prob)
        self.outlier_scale_db = float(outlier_scale_db)
        self.radius_prior = _Prior(radius_prior_m, "radius_prior_m")
        self.power_prior = _Prior(power_prior_w, "power_prior_w")
        if position_bounds is None:
            w, h = scenario.area_m
            position_bounds = ((0.0, float(w)), (0.0, float(h)))
        b = np.asarray(position_bounds, dtype=float)
        if b.shape != (2, 2) or not np.all(np.isfinite(b)) or not np.all(b[:, 1] > b[:, 0]):
            raise LocalisationError(
                "position_bounds: expected ((x_lo, x_hi), (y_lo, y_hi)) with lo < hi, "
                f"got {position_bounds!r}"
            )
        self.position_bounds = b
        self.position_prior = _BoxUniform(torch.tensor(b[:, 0]), torch.tensor(b[:, 1]))

    # -- the Pyro program ------------------------------------------------------------
    def __call__(
        self,
        path_xy: Tensor,
        sinr_db: Tensor | None = None,
        signal_w: Tensor | None = None,
        base_w: Tensor | None = None,
    ) -> Tensor:
        """Run the model as a Pyro program.

        Parameters
        ----------
        path_xy : Tensor of shape (T, 2)
            UAV positions of the observations.
        sinr_db : Tensor of shape (T,), optional
            Measured SINR (observed); sampled when omitted.
        signal_w : Tensor of shape (T,), optional
            Received CBS power at ``path_xy`` (computed when omitted).
        base_w : Tensor of shape (T,), optional
            Noise plus known other interference (the noise power by default).

        Returns
        -------
        Tensor of shape (..., T)
            The ``sinr_db`` site's value.
        """
        path_xy = torch.as_tensor(path_xy, dtype=DTYPE)
        n_steps = path_xy.shape[0]
        if signal_w is None:
            signal_w = self.channel.signal_w(path_xy)
        if base_w is None:
            base_w = torch.full((n_steps,), self.noise_w, dtype=DTYPE)
        radius_m = pyro.sample("radius_m", self.radius_prior.distribution())
        power_w = pyro.sample("power_w", self.power_prior.distribution())
        jammer_xy = pyro.sample("jammer_xy", self.position_prior)
        mu = self.sinr_db(path_xy, jammer_xy, radius_m, power_w, signal_w, base_w)
        with pyro.plate("steps", n_steps, dim=-1):
            return pyro.sample("sinr_db", self.obs_distribution(mu), obs=sinr_db)

    def sinr_db(self, path_xy, jammer_xy, radius_m, power_w, signal_w, base_w) -> Tensor:
        """Noise-free SINR in dB (the mean of the ``sinr_db`` site), broadcast as in the model."""
        return _single_jammer_sinr_db(
            path_xy,
            jammer_xy,
            radius_m,
            power_w,
            signal_w,
            base_w,
            self.altitude_m,
            self.exponent,
            self.gated,
        )

    def obs_distribution(self, mu: Tensor) -> TorchDistribution:
        """Distribution of the measured SINR given its noise-free value ``mu`` (same shape)."""
        normal = dist.Normal(mu, torch.tensor(self.sinr_noise_db, dtype=DTYPE))
        if self.outlier_prob == 0.0:
            return normal
        eps = self.outlier_prob
        probs = torch.tensor([1.0 - eps, eps], dtype=DTYPE).expand(mu.shape + (2,))
        mix = dist.Categorical(probs=probs)
        scales = torch.tensor([self.sinr_noise_db, self.outlier_scale_db], dtype=DTYPE)
        comp = dist.Normal(mu[..., None].expand(mu.shape + (2,)), scales)
        return dist.MixtureSameFamily(mix, comp)

    def log_likelihood_terms(self, sinr_db: Tensor, mu: Tensor) -> Tensor:
        """Per-observation log density of the ``sinr_db`` site, elementwise (fast path).

        Equal to ``obs_distribution(mu).log_prob(sinr_db)``; written out so the
        sequential updates avoid building distribution objects.
        """
        sigma = self.sinr_noise_db
        z = (sinr_db - mu) / sigma
        normal = -0.5 * z * z - math.log(sigma) - 0.5 * _LOG_2PI
        if self.outlier_prob == 0.0:
            return normal
        so = self.outlier_scale_db
        zo = (sinr_db - mu) / so
        broad = -0.5 * zo * zo - math.log(so) - 0.5 * _LOG_2PI
        return torch.logaddexp(
            normal + math.log1p(-self.outlier_prob), broad + math.log(self.outlier_prob)
        )

    def log_likelihood(
        self,
        jammer_xy: Tensor,
        radius_m: Tensor,
        power_w: Tensor,
        path_xy: Tensor,
        sinr_db: Tensor,
        signal_w: Tensor,
        base_w: Tensor,
        compute_dtype: torch.dtype | None = None,
    ) -> Tensor:
        """Log-likelihood of an observation block for a batch of particles.

        Parameters
        ----------
        jammer_xy : Tensor of shape (P, 2)
        radius_m, power_w : Tensor of shape (P,)
        path_xy : Tensor of shape (T, 2)
        sinr_db, signal_w, base_w : Tensor of shape (T,)
        compute_dtype : torch.dtype, optional
            Precision of the (P, T) intermediates (e.g. ``torch.float32``, about
            twice as fast); the per-particle sum is accumulated in float64.

        Returns
        -------
        Tensor of shape (P,), float64
            ``sum_t log p(sinr_db[t] | theta)``; for the pure model this is
            ``-A^jam(theta) - T (log sigma + log(2 pi) / 2)``.

        References
        ----------
        Eq. (19).
        """
        # The same numbers as sinr_db + log_likelihood_terms, rearranged for the
        # hot loop (resample-move sweeps): in-place ops on (P, T) buffers, and
        # (z - mu) / sigma = [(z - 10 log10 S) + 10 log10(floor + I)] / sigma with
        # the per-step part computed once.
        sigma = self.sinr_noise_db
        n_steps = path_xy.shape[0]
        offset = (sinr_db - 10.0 * torch.log10(signal_w)) / sigma
        log_base = torch.log(base_w)
        dt = compute_dtype or jammer_xy.dtype
        # Squared 3-D distances as one matrix product, in coordinates centred on
        # the block (so float32 loses nothing to cancellation):
        # d^2 + H^2 = [jx, jy, |j|^2 + H^2, 1] . [-2 px, -2 py, 1, |p|^2].
        origin = path_xy.mean(0)
        pc = path_xy - origin
        jc = jammer_xy - origin
        h2 = self.altitude_m * self.altitude_m
        ones_p = torch.ones(jc.shape[0], 1, dtype=jc.dtype)
        right = torch.cat(
            [-2.0 * pc.T, torch.ones(1, n_steps, dtype=pc.dtype), (pc * pc).sum(-1)[None]]
        )
        j2 = (jc * jc).sum(-1, keepdim=True)
        if self.exponent == 2.0:
            # I / floor = p / ((d^2 + H^2) floor): fold p and the floor into the product.
            left = torch.cat([jc, j2 + h2, ones_p], -1) / power_w[:, None]
            felt = (left.to(dt) @ (right * base_w).to(dt)).reciprocal_()
        else:
            left = torch.cat([jc, j2 + h2, ones_p], -1)
            felt = (left.to(dt) @ right.to(dt)).pow_(-0.5 * self.exponent)
            felt.mul_(power_w.to(dt)[:, None]).div_(base_w.to(dt))
        if self.gated:
            # beta_j = [d^2 <= r^2] as arithmetic (boolean where/masked_fill are
            # several times slower on CPU): outside = sign(max(d^2 - r^2, 0)).
            gate_left = torch.cat([jc, j2 - (radius_m * radius_m)[:, None], ones_p], -1)
            outside = (gate_left.to(dt) @ right.to(dt)).clamp_(min=0.0).sign_()
            felt.addcmul_(felt, outside, value=-1.0)
        felt.log1p_()
        k = 10.0 / (math.log(10.0) * sigma)
        resid = torch.add((offset + k * log_base).to(dt), felt, alpha=k)  # (z - mu) / sigma
        if self.outlier_prob == 0.0:
            const = -n_steps * (math.log(sigma) + 0.5 * _LOG_2PI)
            # (The sum runs in the compute dtype: converting the (P, T) buffer to
            # float64 first would cost more than the whole likelihood.)
            sq = resid.square_().sum(-1).to(DTYPE)
            return sq.mul_(-0.5).add_(const)
        ratio = sigma / self.outlier_scale_db
        sq = resid.square_()
        normal = -0.5 * sq + (-math.log(sigma) - 0.5 * _LOG_2PI + math.log1p(-self.outlier_prob))
        broad = -0.5 * (ratio * ratio) * sq + (
            -math.log(self.outlier_scale_db) - 0.5 * _LOG_2PI + math.log(self.outlier_prob)
        )
        return torch.logaddexp(normal, broad).sum(-1).to(DTYPE)

    def log_prior_position(self, jammer_xy: Tensor) -> Tensor:
        """Log prior density of positions, shape (P,) for ``jammer_xy`` of shape (P, 2)."""
        return self.position_prior.log_prob(jammer_xy)

    def sample_prior(self, n: int, generator: torch.Generator) -> dict[str, Tensor]:
        """Draw ``n`` jammer hypotheses from the prior (seeded, no global RNG).

        Returns
        -------
        dict with ``jammer_xy`` (n, 2), ``radius_m`` (n,), ``power_w`` (n,)
        """
        b = torch.tensor(self.position_bounds, dtype=DTYPE)
        u = torch.rand((n, 2), generator=generator, dtype=DTYPE)
        return {
            "jammer_xy": b[:, 0] + (b[:, 1] - b[:, 0]) * u,
            "radius_m": self.radius_prior.sample(n, generator),
            "power_w": self.power_prior.sample(n, generator),
        }


class _DetectionGuide:
    """Guide for the detection-time importance sampler (same signature as the model).

    Radius and power come from their priors (their weights cancel); the centre
    comes from :class:`_EntryProposal` (gated model) or the position prior
    (physical model, where the detection point says little about the position).
    """

    def __init__(self, model: JammerModel, entry_xy, heading_rad, step_m, defensive_prob):
        self.model = model
        self.entry_xy = torch.as_tensor(entry_xy, dtype=DTYPE)
        self.heading_rad = heading_rad
        self.step_m = step_m
        self.defensive_prob = defensive_prob

    def __call__(self, path_xy, sinr_db=None, signal_w=None, base_w=None):
        m = self.model
        radius_m = pyro.sample("radius_m", m.radius_prior.distribution())
        pyro.sample("power_w", m.power_prior.distribution())
        if m.gated:
            proposal = _EntryProposal(
                self.entry_xy,
                radius_m,
                self.heading_rad,
                self.step_m,
                self.defensive_prob,
            )
        else:
            proposal = m.position_prior
        pyro.sample("jammer_xy", proposal)


# --------------------------------------------------------------------------- SMC pieces


def systematic_resample(
    log_weights: Tensor, generator: torch.Generator, order: Tensor | None = None
) -> Tensor:
    """Systematic resampling: indices of the particles kept, ``N * w_i`` copies each (+-1).

    Parameters
    ----------
    log_weights : Tensor of shape (P,)
        Unnormalised log-weights.
    generator : torch.Generator
    order : LongTensor of shape (P,), optional
        The order in which the particles are laid on [0, 1). Any contiguous
        run of particles in that order (e.g. one mirror mode, once sorted
        along the axis between the modes) keeps its total weight to within
        ``1 / P``, so resampling cannot wipe out a mode by chance.

    Returns
    -------
    LongTensor of shape (P,)
    """
    n = log_weights.shape[0]
    if order is None:
        order = torch.arange(n)
    w = torch.softmax(log_weights[order], 0)
    cdf = torch.cumsum(w, 0)
    cdf[-1] = 1.0
    u0 = torch.rand((), generator=generator, dtype=DTYPE)
    positions = (u0 + torch.arange(n, dtype=DTYPE)) / n
    idx = torch.searchsorted(cdf, positions, right=True).clamp_(max=n - 1)
    return order[idx]


def _ess(log_weights: Tensor) -> float:
    w = torch.softmax(log_weights, 0)
    return float(1.0 / (w * w).sum())


def _entropy(log_weights: Tensor) -> float:
    lw = log_weights - torch.logsumexp(log_weights, 0)
    w = torch.exp(lw)
    return float(-(torch.where(w > 0, w * lw, 0.0)).sum())


def _weighted_moments(xy: Tensor, log_weights: Tensor) -> tuple[np.ndarray, np.ndarray]:
    w = torch.softmax(log_weights, 0)
    mean = (w[:, None] * xy).sum(0)
    d = xy - mean
    cov = (w[:, None, None] * d[:, :, None] * d[:, None, :]).sum(0)
    return mean.numpy().copy(), cov.numpy().copy()


_MEDOID_MAX_REFS = 64


def _near_optimal_medoid(
    xy: Tensor,
    score: Tensor,
    delta: float,
    weights: Tensor | None = None,
    max_refs: int = _MEDOID_MAX_REFS,
    mode_gap_m: float = 5.0,
) -> int:
    """Index of theta*: the medoid of the particles within ``delta`` nats of the best score.

    ``score`` is each particle's log-likelihood (``-A^jam`` + const; ``-inf``
    where the prior excludes it). Every member of the near-optimal set
    ``{i : score_i >= max(score) - delta}`` minimises A^jam (eq. 20) to within
    ``delta``. The set is first cut down to the mode of the best particle
    (split along its principal axis at gaps wider than ``mode_gap_m``); the
    member returned then minimises the (weighted) summed distance to the
    others of that mode, so it lies in the middle of the mode the data
    favour rather than wherever along it the noise put the maximum.

    Parameters
    ----------
    xy : Tensor of shape (P, 2)
    score : Tensor of shape (P,)
    delta : float
        Width of the near-optimal set in nats (0: the maximum itself).
    weights : Tensor of shape (P,), optional
        Importance weights of the particles: the distances are weighted by
        them, so the medoid follows the posterior mass within the set (which
        between resamples is not the particles' density alone). Uniform when
        omitted (or when the members' weights vanish).
    max_refs : int
        The summed distances are taken against a deterministic strided subset
        of at most this many members (cost O(members x max_refs)).
    mode_gap_m : float
        A gap this wide along the principal axis separates two modes.

    Returns
    -------
    int
        A particle index; one or two members give the best-scoring one.
    """
    best = int(torch.argmax(score))
    top = float(score[best])
    if not math.isfinite(top) or delta <= 0.0:
        return best
    members = torch.nonzero(score >= top - delta).reshape(-1)
    if members.numel() > 2:
        # Keep the mode of the best fit: split the set along its principal axis
        # at every gap wider than mode_gap_m (as posterior_modes does). Mirror
        # images are rarely exactly equally likely; the argmax's mode is the
        # one the data favour, and a medoid over both could pick the other.
        c = xy[members] - xy[members].mean(0)
        axis = torch.linalg.eigh(c.T @ c).eigenvectors[:, -1]
        proj = c @ axis
        sp, _ = torch.sort(proj)
        wide = torch.nonzero(sp[1:] - sp[:-1] > mode_gap_m).reshape(-1)
        if wide.numel():
            p0 = proj[int((members == best).nonzero()[0, 0])]
            below, above = sp[wide], sp[wide + 1]
            # the segment holding the best: from the nearest gap below to the nearest above
            lo = float(above[above <= p0].max()) if bool((above <= p0).any()) else -math.inf
            hi = float(below[below >= p0].min()) if bool((below >= p0).any()) else math.inf
            members = members[(proj >= lo) & (proj <= hi)]
    if members.numel() <= 2:
        return best  # one or two members: both are medoids, keep the best fit
    stride = -(-members.numel() // max_refs)
    # float32 distances (centred coordinates lose nothing that matters here):
    # about half the cost of float64.
    pts = (xy[members] - xy[best]).to(torch.float32)
    refs = pts[::stride]
    dist_m = torch.cdist(pts, refs)
    wr = None if weights is None else weights[members[::stride]].to(torch.float32)
    if wr is not None and float(wr.sum()) > 0.0:
        cost = dist_m @ wr
    else:
        cost = dist_m.sum(-1)
    return int(members[int(torch.argmin(cost))])


class _ObservationStore:
    """All accepted observations of a mission, in growable numpy arrays."""

    def __init__(self, capacity: int = 4096):
        self.n = 0
        self.xy = np.empty((capacity, 2))
        self.sinr_db = np.empty(capacity)
        self.signal_w = np.empty(capacity)
        self.step = np.empty(capacity, dtype=np.int64)
        self.jammed = np.empty(capacity, dtype=bool)

    def append(self, x: float, y: float, z: float, signal: float, step: int, jammed: bool) -> int:
        if self.n == self.sinr_db.shape[0]:
            cap = 2 * self.n
            for name in ("xy", "sinr_db", "signal_w", "step", "jammed"):
                old = getattr(self, name)
                new = np.empty((cap,) + old.shape[1:], dtype=old.dtype)
                new[: self.n] = old[: self.n]
                setattr(self, name, new)
        i = self.n
        self.xy[i, 0] = x
        self.xy[i, 1] = y
        self.sinr_db[i] = z
        self.signal_w[i] = signal
        self.step[i] = step
        self.jammed[i] = jammed
        self.n += 1
        return i

    def within(self, centre: np.ndarray, radius: float) -> np.ndarray:
        d = self.xy[: self.n] - centre
        return np.flatnonzero((d * d).sum(1) <= radius * radius)


@dataclass
class _Tracker:
    """One particle system: the posterior of one detected jammer."""

    jammer_xy: Tensor  # (P, 2)
    radius_m: Tensor  # (P,)
    power_w: Tensor  # (P,)
    log_weights: Tensor  # (P,), normalised
    loglik: Tensor  # (P,), full-history log-likelihood = -A^jam + const
    hist_idx: np.ndarray
    spawn_step: int
    spawn_index: int
    pending: list[int] = field(default_factory=list)
    rw_scale: float = 1.0
    centre: np.ndarray = field(default_factory=lambda: np.zeros(2))
    reach_m: float = math.inf
    theta_star: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    last_jammed: bool = True
    n_resample: int = 0
    log_evidence: float = 0.0
    acceptance: float | None = None
    entry_line: np.ndarray | None = None  # (2, 2): entry point, unit heading
    theta_star_index: int = 0
    last_rescue: int = -(10**9)  # n_observed_ at the last forced move
    merged_into: int | None = None  # set when merged: the tracker stops (indices stay valid)


# --------------------------------------------------------------------------- localiser


class JammerLocaliser:
    """Online localisation of every jammer the UAV meets, one particle system per jammer.

    Feed it one observation per trajectory step with :meth:`observe`. An
    observation is *jammed* when it lies more than ``jam_threshold_db`` below
    the nominal (jammer-free) SINR, which the UAV knows from the mission
    information. A jammed observation that no existing tracker explains (no
    appreciable weight of particles predicting it within ``jam_threshold_db``,
    the other trackers at their theta*) spawns a new tracker: importance
    sampling of :class:`JammerModel` over all stored observations near the
    entry point, with the detection guide (entry point on the disk boundary)
    as proposal, via :func:`pyro.infer.importance.vectorized_importance_weights`.
    Later observations are routed to the trackers whose particles could feel
    them (within ``r_max`` + cloud extent + ``reach_margin_m``; every tracker
    under the physical model), buffered, and processed in blocks of
    ``block_size`` or at once when the jammed/nominal status flips (a disk
    boundary: the informative moments). A block multiplies the weights by its
    likelihood; when the ESS falls below ``ess_threshold * n_particles``
    the particles are resampled systematically (sorted along the posterior's
    principal axis, so mirror modes keep their shares) and moved with
    Metropolis sweeps on the full history (random walk, plus reflections
    across the path that let the two modes of a straight pass rebalance),
    which leave the posterior invariant. A block that no particle fits
    (every particle misses an observation by many sigma, e.g. the next
    boundary crossing falls just outside a ~1 m posterior patch) forces a
    resample-move too.

    Parameters
    ----------
    scenario : Scenario or Channel
        Mission information (CBS, channel parameters, area). Its jammers, if
        any, are dropped and never used.
    n_particles : int
        Particles per tracker P.
    radius_prior_m, power_prior_w
        Jammer type prior learned in training (see :class:`JammerModel`).
    position_bounds, sinr_noise_db, outlier_prob
        See :class:`JammerModel`.
    jam_threshold_db : float, optional
        Drop below the prediction that counts as jammed / unexplained;
        ``max(6, 6 sigma)`` dB by default.
    block_size : int
        Observations per tracker buffered before a block update.
    ess_threshold : float
        Resample-move when ESS < ``ess_threshold * n_particles``.
    n_mcmc_steps : int
        Metropolis sweeps per move, times ``1 + log10(P / ESS)`` (more after a
        stronger collapse).
    discrete_move_prob : float
        Per-step probability that a particle also proposes a new radius/power.
    mirror_move_prob : float
        Per-step probability that a particle proposes its reflection across a
        mirror axis of the data (the path of a straight pass) instead of a
        random-walk step; this keeps both modes of a mirror-ambiguous
        posterior at their right weights.
    spawn_min_weight : float
        A jammed observation is explained by a tracker when at least this
        weight of its particles predicts it.
    explain_tolerance_m : float
        Radius widening used in that test, so a boundary point just outside a
        tracker's posterior goes to it (and rejuvenates it) instead of
        spawning a duplicate.
    defensive_prob : float
        Weight of the defensive disk in the detection guide.
    reach_margin_m : float
        Extra routing distance beyond ``r_max`` + cloud extent.
    merge_distance_m : float
        Two trackers whose theta* are closer than this are one jammer; the
        younger stops (it keeps its index, but leaves :meth:`estimates`,
        routing and ``n_trackers``).
    max_trackers : int
        At most this many trackers (further jammed observations are counted).
    theta_star_delta_nats : float
        Width of the near-optimal set from which theta* is taken: the
        particles whose A^jam exceeds the least by at most this many nats
        (0: the least itself). The default, 1 nat, is the expected
        log-likelihood deficit of the true (x, y) below the maximum in a
        regular fit (Wilks: chi^2_2 / 2 has mean 1), so particles inside it
        cannot be told from the best by the data; the gated likelihood is
        not regular (nearly flat along an arc, steep across it), so there
        the set is most of that arc.
    compute_dtype : torch.dtype
        Precision of the (particles x steps) likelihood intermediates of block
        updates and Metropolis sweeps; float32 halves their cost and changes
        log-likelihoods by ~1e-6 relative (sums are accumulated in float64;
        particles, weights and the detection-time Pyro model stay float64).
    seed : int
        Seed of every random choice (the guide runs on a forked global RNG).

    Attributes
    ----------
    history : list of dict
        One record per tracker update: ``tracker``, ``step``, ``n_obs``,
        ``ess``, ``mean`` (2,), ``cov`` (2, 2), ``theta_star``, ``resampled``,
        ``acceptance``, ``log_evidence``.
    n_skipped_ : int
        Observations skipped because position or SINR was NaN/inf.
    n_observed_ : int
        Observations accepted.
    n_rescues_ : int
        Forced resample-moves after a block no particle fits.

    Notes
    -----
    Each tracker's likelihood puts the other trackers' jammers at their
    current theta* (a plug-in, refreshed at every block and move), so
    overlapping disks are explained jointly; the weights of earlier blocks
    are not revisited when another tracker's theta* moves. Jammers are
    modelled as static and always active (the scenario's ``velocity_mps``
    and ``active_from_step`` are not part of the hypothesis); the outlier
    mixture (``outlier_prob``) softens such mismatch.

    References
    ----------
    Eqs. (19) and (20): theta* = argmin_j A^jam(theta_j). With Gaussian
    prediction and diagnostic messages of equal variance sigma^2,
    D_KL(N(mu, sigma^2) || N(z, sigma^2)) = (mu - z)^2 / (2 sigma^2), so
    A^jam(theta) = -log p(z_1:T | theta) - T (log sigma + log(2 pi) / 2): the
    cumulative abnormality is the negative log-likelihood up to a constant.
    Differences of A^jam below ~1 nat are within the noise (in a regular
    two-parameter fit the truth itself falls 1 nat short of the best fit on
    average), so theta* is taken among the particles within
    ``theta_star_delta_nats`` of the least A^jam, cut to the mode (gap-split
    along the principal axis) of the least: the member minimising the
    importance-weighted summed distance to the others (the weighted medoid,
    against a strided subset of at most 64 members). With
    ``theta_star_delta_nats=0`` it is the maximum-likelihood particle.
    """

    def __init__(
        self,
        scenario: Scenario | Channel,
        n_particles: int = 1000,
        *,
        radius_prior_m: Any = (50.0,),
        power_prior_w: Any = (0.2, 0.5, 1.0),
        position_bounds: Sequence[Sequence[float]] | None = None,
        sinr_noise_db: float | None = None,
        outlier_prob: float = 0.0,
        jam_threshold_db: float | None = None,
        block_size: int = 16,
        ess_threshold: float = 0.5,
        n_mcmc_steps: int = 8,
        discrete_move_prob: float = 0.2,
        mirror_move_prob: float = 0.2,
        spawn_min_weight: float = 1e-3,
        explain_tolerance_m: float = 3.0,
        defensive_prob: float = 0.1,
        reach_margin_m: float = 10.0,
        merge_distance_m: float = 10.0,
        max_trackers: int = 50,
        theta_star_delta_nats: float = 1.0,
        compute_dtype: torch.dtype = torch.float32,
        seed: int = 0,
    ):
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
        self.model = JammerModel(
            scenario,
            radius_prior_m=radius_prior_m,
            power_prior_w=power_prior_w,
            position_bounds=position_bounds,
            sinr_noise_db=sinr_noise_db,
            outlier_prob=outlier_prob,
        )
        self.scenario = self.model.scenario
        self.channel = self.model.channel
        self.n_particles = n_particles
        sigma = self.model.sinr_noise_db
        self.jam_threshold_db = (
            max(6.0, 6.0 * sigma) if jam_threshold_db is None else float(jam_threshold_db)
        )
        self.block_size = block_size
        self.ess_threshold = float(ess_threshold)
        self.n_mcmc_steps = n_mcmc_steps
        self.discrete_move_prob = float(discrete_move_prob)
        self.mirror_move_prob = float(mirror_move_prob)
        self.spawn_min_weight = float(spawn_min_weight)
        self.explain_tolerance_m = float(explain_tolerance_m)
        self.defensive_prob = float(defensive_prob)
        self.reach_margin_m = float(reach_margin_m)
        self.merge_distance_m = float(merge_distance_m)
        self.max_trackers = int(max_trackers)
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
        self.theta_star_delta_nats = float(theta_star_delta_nats)
        if compute_dtype not in (torch.float32, torch.float64):
            raise LocalisationError(
                f"compute_dtype: expected torch.float32 or torch.float64, got {compute_dtype!r}"
            )
        self.compute_dtype = compute_dtype
        self.seed = int(seed)
        self._gen = torch.Generator().manual_seed(self.seed)
        self._point = PointChannel(self.scenario)
        self._noise_w = self.model.noise_w
        self._r_max = self.model.radius_prior.upper
        self._store = _ObservationStore()
        self._trackers: list[_Tracker] = []
        self.history: list[dict] = []
        self.n_skipped_ = 0
        self.n_observed_ = 0
        self.n_unspawned_ = 0
        self.n_rescues_ = 0
        self._scale_mix = torch.tensor([0.25, 1.0, 4.0], dtype=DTYPE)

    # -- public API ----------------------------------------------------------------
    @property
    def n_trackers(self) -> int:
        """Number of jammers being tracked (merged duplicates excluded)."""
        return sum(tr.merged_into is None for tr in self._trackers)

    def _active(self) -> list[int]:
        return [k for k, tr in enumerate(self._trackers) if tr.merged_into is None]

    def observe(
        self, position_xy: Sequence[float], sinr_db: float, step: int, heading=None
    ) -> list[dict]:
        """Take one observation (buffered; blocks are processed internally).

        Parameters
        ----------
        position_xy : sequence of 2 floats
            UAV ground position of the measurement.
        sinr_db : float
            Measured SINR. NaN or inf observations are skipped and counted in
            ``n_skipped_``.
        step : int
            Time step of the measurement.
        heading : sequence of 2 floats, optional
            UAV heading. Used only when this observation spawns a tracker and
            the previous stored observation is not a usable nominal one (e.g.
            the very first): the guide then assumes a boundary crossing one
            ``uav.step_m`` back along it. A wrong guess costs efficiency, not
            correctness (the guide's defensive disk covers every centre that
            could jam this point).

        Returns
        -------
        list of dict
            Events: ``{"event": "spawn" | "update" | "merge" | "skip", ...}``.
        """
        x = float(position_xy[0])
        y = float(position_xy[1])
        z = float(sinr_db)
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
            self.n_skipped_ += 1
            return [{"event": "skip", "step": int(step), "reason": "non-finite observation"}]
        signal = self._point.signal_w(x, y)
        nominal_db = 10.0 * math.log10(signal / self._noise_w)
        jammed = z < nominal_db - self.jam_threshold_db
        idx = self._store.append(x, y, z, signal, int(step), jammed)
        self.n_observed_ += 1
        events: list[dict] = []
        near = []
        for k, tr in enumerate(self._trackers):
            if tr.merged_into is not None:
                continue
            dx = x - tr.centre[0]
            dy = y - tr.centre[1]
            if dx * dx + dy * dy <= tr.reach_m * tr.reach_m:
                near.append(k)
        if jammed and not any(self._explains(k, x, y, z, signal) for k in near):
            if len(self._trackers) < self.max_trackers:
                events.append(self._spawn(idx, int(step), heading))
            else:
                self.n_unspawned_ += 1
        for k in near:
            tr = self._trackers[k]
            tr.pending.append(idx)
            if len(tr.pending) >= self.block_size or jammed != tr.last_jammed:
                events.extend(self._process(k))
            tr.last_jammed = jammed
        if any(e["event"] in ("spawn", "update") for e in events):
            events.extend(self._merge())
        return events

    def flush(self) -> list[dict]:
        """Process every buffered observation now; returns the events."""
        events: list[dict] = []
        for k in self._active():
            events.extend(self._process(k))
        if events:
            events.extend(self._merge())
        return events

    def estimates(self, flush: bool = False) -> list[dict]:
        """Summary of every tracker's posterior.

        Parameters
        ----------
        flush : bool
            Process buffered observations first (by default the estimates
            reflect the blocks processed so far; boundary crossings are
            always processed at once).

        Returns
        -------
        list of dict
            Per tracker: ``position`` [x, y], ``radius_m`` and ``power_w`` of
            theta* (eq. 20: the medoid of the particles within
            ``theta_star_delta_nats`` of the least A^jam);
            ``position_mean`` and ``position_cov`` (2 x 2) of the weighted
            posterior; ``radius_mean_m``, ``power_probs`` {value: prob} (or
            ``power_mean_w``); ``ess``, ``weight_entropy`` (nats), ``n_obs``,
            ``spawn_step``, ``log_evidence``, ``abnormality`` (A^jam of theta*).
        """
        if flush:
            self.flush()
        out = []
        for k in self._active():
            tr = self._trackers[k]
            mean, cov = _weighted_moments(tr.jammer_xy, tr.log_weights)
            w = torch.softmax(tr.log_weights, 0)
            x, y, r, p = tr.theta_star
            est = {
                "tracker": k,
                "position": [x, y],
                "radius_m": r,
                "power_w": p,
                "position_mean": mean.tolist(),
                "position_cov": cov.tolist(),
                "radius_mean_m": float((w * tr.radius_m).sum()),
                "ess": _ess(tr.log_weights),
                "weight_entropy": _entropy(tr.log_weights),
                "n_obs": int(len(tr.hist_idx)),
                "spawn_step": tr.spawn_step,
                "log_evidence": tr.log_evidence,
                "abnormality": float(self.cumulative_abnormality(k)[tr.theta_star_index]),
            }
            prior = self.model.power_prior
            if prior.kind == "discrete":
                match = torch.isclose(tr.power_w[:, None], prior.values)
                probs = (w[:, None] * match).sum(0)
                est["power_probs"] = {
                    float(v): float(q) for v, q in zip(prior.values, probs, strict=True)
                }
            else:
                est["power_mean_w"] = float((w * tr.power_w).sum())
            out.append(est)
        return out

    def posterior(self, k: int) -> tuple[dict[str, Tensor], Tensor]:
        """Return the weighted particle posterior of tracker ``k``.

        Returns
        -------
        jammer_particles : dict of Tensor
            ``jammer_xy`` (P, 2), ``radius_m`` (P,), ``power_w`` (P,) (copies).
        log_weights : Tensor of shape (P,)
            Normalised (``logsumexp == 0``).
        """
        tr = self._tracker(k)
        particles = {
            "jammer_xy": tr.jammer_xy.clone(),
            "radius_m": tr.radius_m.clone(),
            "power_w": tr.power_w.clone(),
        }
        return particles, tr.log_weights.clone()

    def cumulative_abnormality(self, k: int) -> Tensor:
        """A^jam of eq. (19) for every particle of tracker ``k``, shape (P,).

        Computed as ``-loglik - T (log sigma + log(2 pi) / 2)`` over the
        tracker's processed history: exactly ``sum_t (mu_t - z_t)^2 / (2 sigma^2)``
        for the pure Gaussian model (up to the outlier mixture otherwise).

        References
        ----------
        Eq. (19).
        """
        tr = self._tracker(k)
        const = math.log(self.model.sinr_noise_db) + 0.5 * _LOG_2PI
        return -tr.loglik - len(tr.hist_idx) * const

    def theta_star(self, k: int) -> dict:
        """theta* of eq. (20) for tracker ``k``: the medoid of the near-least-A^jam particles."""
        x, y, r, p = self._tracker(k).theta_star
        return {"position": [x, y], "radius_m": r, "power_w": p}

    def posterior_modes(self, k: int, min_separation_m: float = 5.0) -> list[dict]:
        """Split tracker ``k``'s position posterior along its principal axis at the widest gap.

        Returns one mode, or two when the weighted particles leave a gap
        wider than ``min_separation_m`` along the principal axis (the mirror
        ambiguity of a straight pass).

        Returns
        -------
        list of dict
            ``position`` (weighted mean of the mode) and ``weight``.
        """
        tr = self._tracker(k)
        w = torch.softmax(tr.log_weights, 0)
        keep = w > 1e-6 / w.numel()
        xy, w = tr.jammer_xy[keep], w[keep]
        w = w / w.sum()
        mean = (w[:, None] * xy).sum(0)
        d = xy - mean
        cov = (w[:, None, None] * d[:, :, None] * d[:, None, :]).sum(0)
        axis = torch.linalg.eigh(cov).eigenvectors[:, -1]
        proj = d @ axis
        order = torch.argsort(proj)
        gaps = proj[order][1:] - proj[order][:-1]
        if gaps.numel() == 0 or float(gaps.max()) < min_separation_m:
            return [{"position": mean.tolist(), "weight": 1.0}]
        cut = int(torch.argmax(gaps))
        modes = []
        for part in (order[: cut + 1], order[cut + 1 :]):
            wm = w[part]
            modes.append(
                {
                    "position": ((wm[:, None] * xy[part]).sum(0) / wm.sum()).tolist(),
                    "weight": float(wm.sum()),
                }
            )
        return modes

    def predicted_sinr_db(
        self, path_xy, jammer_xy=None, radius_m=None, power_w=None
    ) -> Tensor:
        """Predicted SINR along a path, batched over particles x steps x jammers.

        Parameters
        ----------
        path_xy : Tensor of shape (T, 2)
        jammer_xy : Tensor of shape (..., J, 2), optional
            Hypotheses; every tracker's theta* by default (J = n_trackers).
        radius_m, power_w : Tensor of shape (..., J), optional

        Returns
        -------
        Tensor of shape (..., T)
        """
        if jammer_xy is None:
            stars = torch.tensor(
                [self._trackers[k].theta_star for k in self._active()], dtype=DTYPE
            )
            stars = stars.reshape(-1, 4)
            jammer_xy, radius_m, power_w = stars[:, :2], stars[:, 2], stars[:, 3]
        return predicted_sinr_db(self.channel, path_xy, jammer_xy, radius_m, power_w)

    # -- internals -------------------------------------------------------------------
    def _tracker(self, k: int) -> _Tracker:
        if not (isinstance(k, int) and 0 <= k < len(self._trackers)):
            raise LocalisationError(
                f"k: expected a tracker index in [0, {len(self._trackers)}), got {k!r}"
            )
        return self._trackers[k]

    def _others_interference(self, k: int | None, xy: np.ndarray) -> np.ndarray:
        """Interference of every tracker but ``k`` at their theta*, at points (n, 2) -> (n,)."""
        stars = [
            t.theta_star for j, t in enumerate(self._trackers) if j != k and t.merged_into is None
        ]
        if not stars:
            return np.zeros(len(xy))
        s = np.asarray(stars)
        d2 = ((xy[:, None, :] - s[None, :, :2]) ** 2).sum(-1)
        h2 = self.model.altitude_m**2
        inter = s[None, :, 3] * (d2 + h2) ** (-0.5 * self.model.exponent)
        if self.model.gated:
            inter = np.where(d2 <= s[None, :, 2] ** 2, inter, 0.0)
        return inter.sum(1)

    def _gather(self, k: int | None, idx: np.ndarray) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        st = self._store
        xy = st.xy[idx]
        base = self._noise_w + self._others_interference(k, xy)
        return (
            torch.from_numpy(xy),
            torch.from_numpy(st.sinr_db[idx]),
            torch.from_numpy(st.signal_w[idx]),
            torch.from_numpy(base),
        )

    def _explains(self, k: int, x: float, y: float, z: float, signal: float) -> bool:
        """Whether tracker ``k`` gives weight >= spawn_min_weight to the observed level.

        Particle radii are widened by ``explain_tolerance_m``: a posterior
        patch ~1 m across may just miss the next boundary point of its own
        jammer, which must go to that tracker (whose update then rejuvenates
        it), not spawn a duplicate.
        """
        tr = self._trackers[k]
        point = np.array([[x, y]])
        base = self._noise_w + float(self._others_interference(k, point)[0])
        tol = self.explain_tolerance_m
        # Fast path (most jammed steps inside a known disk): theta* alone explains it.
        sx, sy, sr, sp = tr.theta_star
        d2 = (x - sx) ** 2 + (y - sy) ** 2
        inter = sp * (d2 + self.model.altitude_m**2) ** (-0.5 * self.model.exponent)
        if self.model.gated and d2 > (sr + tol) ** 2:
            inter = 0.0
        if abs(z - 10.0 * math.log10(signal / (base + inter))) < self.jam_threshold_db:
            return True
        mu = self.model.sinr_db(
            torch.from_numpy(point),
            tr.jammer_xy[:, None, :],
            tr.radius_m[:, None] + tol,
            tr.power_w[:, None],
            torch.tensor([signal], dtype=DTYPE),
            torch.tensor([base], dtype=DTYPE),
        )[:, 0]
        w = torch.softmax(tr.log_weights, 0)
        hit = (mu - z).abs() < self.jam_threshold_db
        return float((w * hit).sum()) >= self.spawn_min_weight

    def _spawn(self, idx: int, step: int, heading) -> dict:
        st = self._store
        entry = st.xy[idx].copy()
        heading_rad = None
        step_m = None
        if idx > 0 and not st.jammed[idx - 1]:
            # The previous observation was nominal: the boundary lies between it and here.
            v = entry - st.xy[idx - 1]
            step_m = float(math.hypot(v[0], v[1]))
            if step_m > 0:
                heading_rad = math.atan2(v[1], v[0])
            else:
                step_m = None
        if heading_rad is None and heading is not None:
            hx, hy = float(heading[0]), float(heading[1])
            if math.isfinite(hx) and math.isfinite(hy) and (hx or hy):
                heading_rad = math.atan2(hy, hx)
                step_m = float(self.scenario.uav.step_m)
        margin = 2.0  # the guide's defensive disk reaches r + 2 m
        if self.model.gated:
            radius = 2.0 * self._r_max + margin + self.reach_margin_m
            hist = st.within(entry, radius)
        else:
            hist = np.arange(st.n)
        k_new = len(self._trackers)
        path_xy, sinr, signal, base = self._gather(None, hist)
        guide = _DetectionGuide(self.model, entry, heading_rad, step_m, self.defensive_prob)
        seed = int(torch.randint(0, 2**62, (), generator=self._gen))
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            log_weights, model_trace, guide_trace = vectorized_importance_weights(
                self.model,
                guide,
                path_xy,
                sinr,
                signal,
                base,
                num_samples=self.n_particles,
                max_plate_nesting=JammerModel.max_plate_nesting,
            )
        n = self.n_particles
        jammer_xy = guide_trace.nodes["jammer_xy"]["value"].reshape(n, 2).clone()
        radius_m = guide_trace.nodes["radius_m"]["value"].reshape(n).clone()
        power_w = guide_trace.nodes["power_w"]["value"].reshape(n).clone()
        loglik = model_trace.nodes["sinr_db"]["log_prob"].reshape(n, -1).sum(-1).clone()
        log_weights = log_weights.reshape(n).detach().clone()
        norm = torch.logsumexp(log_weights, 0)
        if not torch.isfinite(norm):
            raise LocalisationError(
                f"step {step}: every detection proposal has zero prior weight; "
                "check position_bounds against the mission area"
            )
        tr = _Tracker(
            jammer_xy=jammer_xy,
            radius_m=radius_m,
            power_w=power_w,
            log_weights=log_weights - norm,
            loglik=loglik,
            hist_idx=hist,
            spawn_step=step,
            spawn_index=idx,
            centre=entry,
            last_jammed=True,
            entry_line=(
                np.stack([entry, [math.cos(heading_rad), math.sin(heading_rad)]])
                if heading_rad is not None
                else None
            ),
            # mean log-weight over the proposal = importance estimate of the evidence
            log_evidence=float(norm - math.log(n)),
        )
        self._trackers.append(tr)
        resampled = self._maybe_resample_move(k_new)
        self._refresh(tr)
        self._record(k_new, step, len(hist), resampled)
        return {
            "event": "spawn",
            "tracker": k_new,
            "step": step,
            "entry": entry.tolist(),
            "ess": _ess(tr.log_weights),
        }

    def _process(self, k: int) -> list[dict]:
        tr = self._trackers[k]
        if not tr.pending:
            return []
        idx = np.asarray(tr.pending, dtype=np.int64)
        tr.pending = []
        path_xy, sinr, signal, base = self._gather(k, idx)
        inc = self.model.log_likelihood(
            tr.jammer_xy, tr.radius_m, tr.power_w, path_xy, sinr, signal, base, self.compute_dtype
        )
        lw = tr.log_weights + inc
        norm = torch.logsumexp(lw, 0)
        tr.log_evidence += float(norm)
        tr.log_weights = lw - norm
        tr.loglik = tr.loglik + inc
        tr.hist_idx = np.concatenate([tr.hist_idx, idx])
        force = False
        if self._surprised(inc, len(idx)):
            # Rescue at most once per few blocks: a misfit that a move cannot
            # repair (model mismatch) must not cost a move at every block.
            if self.n_observed_ - tr.last_rescue >= 4 * self.block_size:
                force = True
                tr.last_rescue = self.n_observed_
        resampled = self._maybe_resample_move(k, force=force)
        self._refresh(tr)
        step = int(self._store.step[idx[-1]])
        self._record(k, step, len(idx), resampled)
        return [
            {
                "event": "update",
                "tracker": k,
                "step": step,
                "n_obs": len(idx),
                "ess": _ess(tr.log_weights),
                "resampled": resampled,
            }
        ]

    def _surprised(self, inc: Tensor, n_obs: int) -> bool:
        """Whether no particle fits a block (some observation many sigma off for all).

        For the true theta the block's log-likelihood is
        ``-chi2_B / 2 - B (log sigma + log(2 pi) / 2)``; falling more than
        ``6 sqrt(B / 2) + 12`` below its mean means every particle misses an
        observation by ~5 sigma or more (e.g. the next boundary crossing lies
        just outside a ~1 m posterior patch). Equal misfits leave the weights
        and the ESS unchanged, so this triggers the move that repairs it.
        """
        const = n_obs * (math.log(self.model.sinr_noise_db) + 0.5 * _LOG_2PI)
        best = float(inc.max()) + const
        return best < -0.5 * n_obs - 6.0 * math.sqrt(0.5 * n_obs) - 12.0

    def _maybe_resample_move(self, k: int, force: bool = False) -> bool:
        tr = self._trackers[k]
        ess = _ess(tr.log_weights)
        if ess >= self.ess_threshold * self.n_particles and not force:
            return False
        if force:
            self.n_rescues_ += 1
            # Treat a misfit as a collapse to a handful of particles.
            ess = min(ess, 10.0)
        order = self._resample_order(tr)
        idx = systematic_resample(tr.log_weights, self._gen, order)
        tr.jammer_xy = tr.jammer_xy[idx]
        tr.radius_m = tr.radius_m[idx]
        tr.power_w = tr.power_w[idx]
        tr.loglik = tr.loglik[idx]
        tr.log_weights = torch.full_like(tr.log_weights, -math.log(self.n_particles))
        tr.n_resample += 1
        # A strong collapse (a boundary crossing leaves a few particles in a
        # ~1 m patch) needs more rejuvenation than a mild one: one extra set of
        # sweeps per decade of ESS lost.
        decades = math.log10(self.n_particles / max(ess, 1.0))
        self._move(k, round(self.n_mcmc_steps * (1.0 + decades)))
        return True

    def _resample_order(self, tr: _Tracker) -> Tensor:
        # Sort by type, then along the principal axis of the positions: modes
        # (mirror images across the path) become contiguous runs, whose total
        # weight systematic resampling preserves to 1/P.
        finite = torch.isfinite(tr.log_weights)
        lw = torch.where(finite, tr.log_weights, -math.inf)
        mean, cov = _weighted_moments(tr.jammer_xy, lw)
        axis = np.linalg.eigh(cov + 1e-12 * np.eye(2))[1][:, -1]
        proj = (tr.jammer_xy.numpy() - mean) @ axis
        keys = (
            proj,
            self.model.power_prior.rank_of(tr.power_w).numpy(),
            self.model.radius_prior.rank_of(tr.radius_m).numpy(),
        )
        return torch.from_numpy(np.lexsort(keys))

    def _move_history(self, k: int) -> np.ndarray:
        tr = self._trackers[k]
        if not self.model.gated:
            return np.arange(self._store.n)
        # Everything a particle (or a proposal near it) could feel, even if it
        # was never routed to this tracker.
        mean = tr.jammer_xy.mean(0).numpy()
        d = torch.linalg.vector_norm(tr.jammer_xy - torch.from_numpy(mean), dim=-1)
        reach = self._r_max + float(d.max()) + self.reach_margin_m
        return np.union1d(tr.hist_idx, self._store.within(mean, reach))

    def _mirror_lines(self, tr: _Tracker, hist: np.ndarray) -> Tensor | None:
        """Lines across which the data may be (nearly) symmetric, shape (L, 2, 2): point, unit.

        A straight pass cannot tell a centre from its reflection across the
        path: the entry heading line and the chord from the first to the last
        jammed observation are the candidate axes. They come from the data,
        not from the particles, so reflecting across them is a fixed
        involution: a valid Metropolis proposal.
        """
        lines = []
        if tr.entry_line is not None:
            lines.append(tr.entry_line)
        st = self._store
        jam = hist[st.jammed[hist]]
        if len(jam) >= 2:
            a, b = st.xy[jam[0]], st.xy[jam[-1]]
            length = float(np.hypot(*(b - a)))
            if length > 1e-6:
                lines.append(np.stack([a, (b - a) / length]))
        if not lines:
            return None
        return torch.from_numpy(np.stack(lines))

    def _move(self, k: int, n_sweeps: int | None = None) -> None:
        """Metropolis sweeps on (jammer_xy, radius_m, power_w) over the full history.

        Each particle proposes, independently of its state, either a Gaussian
        random walk (step scale drawn from {1/4, 1, 4} x an adapted scale) or,
        with probability ``mirror_move_prob``, its reflection across one of
        the data's mirror axes (a deterministic involution with unit
        Jacobian); both proposals are symmetric, so the acceptance ratio is
        the posterior ratio. The
        reflection lets a mirror-ambiguous posterior rebalance its two modes,
        which no local move can.
        """
        n_sweeps = self.n_mcmc_steps if n_sweeps is None else n_sweeps
        if n_sweeps == 0:
            return
        tr = self._trackers[k]
        g = self._gen
        m = self.model
        hist = self._move_history(k)
        tr.hist_idx = hist
        path_xy, sinr, signal, base = self._gather(k, hist)
        lines = self._mirror_lines(tr, hist)
        xy, r, p = tr.jammer_xy, tr.radius_m, tr.power_w
        cd = self.compute_dtype
        ll = m.log_likelihood(xy, r, p, path_xy, sinr, signal, base, cd)
        lp = m.log_prior_position(xy)
        n = xy.shape[0]
        # Start the walk no wider than the posterior's narrowest direction (after
        # a collapse the old scale is far too wide); adaptation takes it from there.
        _, cov = _weighted_moments(xy, torch.zeros(n, dtype=DTYPE))
        narrow = math.sqrt(max(float(np.linalg.eigvalsh(cov)[0]), 0.0))
        scale = min(tr.rw_scale, max(narrow, 0.02))
        accepted = 0.0
        for _ in range(n_sweeps):
            mult = self._scale_mix[torch.randint(0, 3, (n,), generator=g)]
            noise = torch.randn((n, 2), generator=g, dtype=DTYPE)
            xy_new = xy + (scale * mult)[:, None] * noise
            if lines is not None and self.mirror_move_prob > 0:
                mirror = torch.rand(n, generator=g, dtype=DTYPE) < self.mirror_move_prob
                which = torch.randint(0, lines.shape[0], (n,), generator=g)
                p0, u = lines[which, 0], lines[which, 1]
                v = xy - p0
                # A pure reflection: a deterministic involution with unit
                # Jacobian, accepted with the plain posterior ratio.
                reflected = p0 + 2.0 * (v * u).sum(-1, keepdim=True) * u - v
                xy_new = torch.where(mirror[:, None], reflected, xy_new)
            else:
                mirror = torch.zeros(n, dtype=torch.bool)
            r_new, r_term = m.radius_prior.propose(r, g, self.discrete_move_prob)
            p_new, p_term = m.power_prior.propose(p, g, self.discrete_move_prob)
            lp_new = m.log_prior_position(xy_new)
            ll_new = m.log_likelihood(xy_new, r_new, p_new, path_xy, sinr, signal, base, cd)
            log_acc = ll_new - ll + lp_new - lp + r_term + p_term
            u_acc = torch.rand(n, generator=g, dtype=DTYPE)
            accept = torch.log(u_acc) < log_acc  # NaN (-inf - -inf) rejects
            xy = torch.where(accept[:, None], xy_new, xy)
            r = torch.where(accept, r_new, r)
            p = torch.where(accept, p_new, p)
            ll = torch.where(accept, ll_new, ll)
            lp = torch.where(accept, lp_new, lp)
            walk = ~mirror
            rate = float(accept[walk].to(DTYPE).mean()) if bool(walk.any()) else 0.3
            accepted += rate
            # Adapt the walk's scale between sweeps (each sweep is a valid kernel)
            # towards ~30% acceptance.
            if rate < 0.15:
                scale *= 0.6
            elif rate > 0.45:
                scale *= 1.5
            scale = min(max(scale, 0.01), 100.0)
        tr.jammer_xy, tr.radius_m, tr.power_w, tr.loglik = xy, r, p, ll
        tr.rw_scale = scale
        tr.acceptance = accepted / n_sweeps

    def _refresh(self, tr: _Tracker) -> None:
        """Update routing centre/reach and theta* after a change of the particles."""
        w = torch.softmax(tr.log_weights, 0)
        live = w > 1e-6 * float(w.max())
        mean = (w[:, None] * tr.jammer_xy).sum(0)
        tr.centre = mean.numpy().copy()
        if self.model.gated:
            d = torch.linalg.vector_norm(tr.jammer_xy[live] - mean, dim=-1)
            tr.reach_m = self._r_max + float(d.max()) + self.reach_margin_m
        else:
            tr.reach_m = math.inf
        # theta* (eq. 20): among the particles the prior allows, those whose A^jam
        # is within theta_star_delta_nats of the least (= log-likelihood within
        # delta of the greatest) are equally good minimisers at the noise floor;
        # theta* is the weighted medoid of that set's mode holding the best
        # particle (see _near_optimal_medoid).
        score = torch.where(torch.isfinite(tr.log_weights), tr.loglik, -math.inf)
        i = _near_optimal_medoid(tr.jammer_xy, score, self.theta_star_delta_nats, w)
        tr.theta_star_index = i
        tr.theta_star = (
            float(tr.jammer_xy[i, 0]),
            float(tr.jammer_xy[i, 1]),
            float(tr.radius_m[i]),
            float(tr.power_w[i]),
        )

    def _record(self, k: int, step: int, n_obs: int, resampled: bool) -> None:
        tr = self._trackers[k]
        mean, cov = _weighted_moments(tr.jammer_xy, tr.log_weights)
        x, y, r, p = tr.theta_star
        self.history.append(
            {
                "tracker": k,
                "step": step,
                "n_obs": n_obs,
                "ess": _ess(tr.log_weights),
                "mean": mean.tolist(),
                "cov": cov.tolist(),
                "theta_star": {"position": [x, y], "radius_m": r, "power_w": p},
                "resampled": resampled,
                "acceptance": tr.acceptance if resampled else None,
                "log_evidence": tr.log_evidence,
            }
        )

    def _merge(self) -> list[dict]:
        """Stop the younger of two trackers whose theta* are one jammer (indices stay valid)."""
        events = []
        active = self._active()
        for pos, k in enumerate(active):
            a = np.asarray(self._trackers[k].theta_star[:2])
            for j in active[:pos]:
                if self._trackers[j].merged_into is not None:
                    continue
                b = np.asarray(self._trackers[j].theta_star[:2])
                if np.hypot(*(a - b)) < self.merge_distance_m:
                    self._trackers[k].merged_into = j
                    self._trackers[k].pending = []
                    events.append({"event": "merge", "tracker": k, "into": j})
                    break
        return events


# --------------------------------------------------------------------------- simulation / SBC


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
    from scipy import stats

    paths = list(paths) if paths is not None else _default_sbc_paths()
    paths = [np.asarray(p, dtype=float) for p in paths]
    seqs = np.random.SeedSequence(seed).spawn(n_draws)
    tasks = [
        (
            i,
            seqs[i],
            paths[i % len(paths)],
            scenario,
            (radius_prior_m, power_prior_w),
            position_bounds,
            n_particles,
            localiser_kwargs,
            max_redraws,
        )
        for i in range(n_draws)
    ]
    if executor is not None:
        draws = list(executor.map(_sbc_draw, tasks))
    else:
        draws = [_sbc_draw(t) for t in tasks]
    for d, t in zip(draws, tasks, strict=True):
        d["path"] = t[0] % len(paths)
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
