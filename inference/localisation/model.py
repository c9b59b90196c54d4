"""The jammer localisation model: an explicit Pyro program of the SINR near one unknown jammer.

This module owns :class:`JammerModel`, the generative model every jammer
posterior of the toolkit is a posterior of: latent sites ``radius_m``,
``power_w`` (the jammer types learned in training) and ``jammer_xy`` (uniform
over the mission area), and the observed ``sinr_db`` along a path. It runs
under every Pyro handler (``poutine.trace``, ``pyro.condition``,
``pyro.infer.Importance``); :meth:`JammerModel.from_world` takes its priors
from a fitted world model. The localiser's sequential updates use the same
model through :meth:`JammerModel.log_likelihood`, the batched hot path, tested
equal to the site's ``log_prob``.

References
----------
Eqs. (3), (4), (6) and (19), numbered as in docs/design.md, "Equation
numbering"; docs/design.md, "The model is the engine".
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import pyro
import pyro.distributions as dist
import torch
from pyro.distributions import TorchDistribution
from torch import Tensor

from gdbn.datasets import physics
from gdbn.datasets.channel import Channel
from gdbn.datasets.scenario import Scenario
from gdbn.inference.localisation._common import DTYPE, LOG_2PI, LocalisationError
from gdbn.inference.localisation.likelihood import _log1p_felt, _single_jammer_sinr_db
from gdbn.inference.localisation.priors import _BoxUniform, _Prior, priors_from_world

__all__ = ["JammerModel"]


def _no_jammers(scenario: Scenario) -> Scenario:
    # The localiser must never see the true jammers: drop them from its copy.
    return scenario.model_copy(update={"jammers": []})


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

    @classmethod
    def from_world(cls, world: Any, scenario: Scenario | Channel, **kwargs: Any) -> JammerModel:
        """Build the model with the jammer-type priors a fitted world model learned.

        Parameters
        ----------
        world : gdbn.models.world.WorldModel
            A fitted bundle (``WorldModel.fit`` or ``WorldModel.load``); its
            motion dictionary's tokens give the radius and power value sets,
            the priors the agent's localiser flies with.
        scenario : Scenario or Channel
            The mission (or the world's scenario): CBS, channel and area.
        **kwargs
            Other constructor arguments (``position_bounds``, ``outlier_prob``, ...).

        Returns
        -------
        JammerModel

        Examples
        --------
        Condition the model on your own SINR trace and run Pyro's importance
        sampler, with the localiser's detection guide as proposal (the prior
        works too, at a far lower ESS); :func:`~gdbn.inference.localisation.importance_posterior`
        does the same in one call::

            import pyro, torch
            from pyro.infer import EmpiricalMarginal, Importance
            from gdbn.inference.localisation import JammerModel, detection_guide
            from gdbn.models.world import WorldModel

            model = JammerModel.from_world(WorldModel.load("model"), scenario)
            conditioned = pyro.condition(model, data={"sinr_db": torch.as_tensor(sinr_db)})
            guide = detection_guide(model, path_xy, sinr_db)
            sampler = Importance(conditioned, guide=guide, num_samples=2000)
            sampler.run(torch.as_tensor(path_xy))
            power_w = EmpiricalMarginal(sampler, "power_w").mean
        """
        if "radius_prior_m" in kwargs or "power_prior_w" in kwargs:
            raise LocalisationError(
                "from_world: the type priors come from the world model; got radius_prior_m "
                "or power_prior_w as well (use JammerModel(...) to set them by hand)"
            )
        radii, powers = priors_from_world(world)
        return cls(scenario, radius_prior_m=radii, power_prior_w=powers, **kwargs)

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
        normal = -0.5 * z * z - math.log(sigma) - 0.5 * LOG_2PI
        if self.outlier_prob == 0.0:
            return normal
        so = self.outlier_scale_db
        zo = (sinr_db - mu) / so
        broad = -0.5 * zo * zo - math.log(so) - 0.5 * LOG_2PI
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
        offset = (sinr_db - physics.linear_to_db(signal_w)) / sigma
        log_base = torch.log(base_w)
        dt = compute_dtype or jammer_xy.dtype
        felt = _log1p_felt(
            jammer_xy, radius_m, power_w, path_xy, base_w,
            self.altitude_m, self.exponent, self.gated, dt,
        )
        k = 10.0 / (math.log(10.0) * sigma)
        resid = torch.add((offset + k * log_base).to(dt), felt, alpha=k)  # (z - mu) / sigma
        if self.outlier_prob == 0.0:
            const = -n_steps * (math.log(sigma) + 0.5 * LOG_2PI)
            # (The sum runs in the compute dtype: converting the (P, T) buffer to
            # float64 first would cost more than the whole likelihood.)
            sq = resid.square_().sum(-1).to(DTYPE)
            return sq.mul_(-0.5).add_(const)
        ratio = sigma / self.outlier_scale_db
        sq = resid.square_()
        normal = -0.5 * sq + (-math.log(sigma) - 0.5 * LOG_2PI + math.log1p(-self.outlier_prob))
        broad = -0.5 * (ratio * ratio) * sq + (
            -math.log(self.outlier_scale_db) - 0.5 * LOG_2PI + math.log(self.outlier_prob)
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
