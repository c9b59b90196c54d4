"""The paper's velocity attractor: a Kalman filter whose input is a symbolic velocity.

This module owns :class:`AttractorKalman` (eq. 14), the continuous level of
the motion dictionary: symbolic velocities ``l^v`` act as attractors of a
linear-Gaussian filter (:class:`~gdbn.kalman.KalmanFilter`). It is re-exported
from :mod:`gdbn.kalman`, where it used to live.

References
----------
Krayani et al., eq. (14) (``eq_dynamic_model_attractor``; ``docs/design.md``,
"Equation numbering"): ``x_{t+1} = x_t + alpha * l_t^v * dt + eps_t`` with
``alpha = K_v / (1 + K_v)``.
"""

from __future__ import annotations

from typing import Any

import pyro.distributions as dist
import torch

from gdbn.divergences import bhattacharyya_gaussian
from gdbn.kalman import KalmanFilter, KalmanRun, KalmanState, kalman_filter

__all__ = ["AttractorKalman"]


class AttractorKalman(KalmanFilter):
    """The paper's velocity attractor, ``x_{t+1} = x_t + alpha * l_t^v * dt + eps_t``.

    Symbolic velocities ``l^v`` (the letters of a velocity word) act as
    attractors: integrating ``dx/dt = -K_v (dx/dt - l^v)`` gives a step of
    ``alpha * l^v * dt`` with ``alpha = K_v / (1 + K_v)``. The position is
    observed directly (``H = I``), so the diagnostic message
    ``p(z_t | x_t)`` is the Gaussian ``N(z_t, R)`` in state space.

    Parameters
    ----------
    gain : float, optional
        ``K_v > 0``. Exactly one of ``gain`` and ``alpha`` is given.
    alpha : float, optional
        Attraction strength in (0, 1).
    dt : float
        Time step.
    process_cov : float or array-like of shape (n,) or (n, n)
        ``Sigma``, covariance of ``eps_t``.
    observation_cov : float or array-like of shape (n,) or (n, n)
        ``R`` of the position fixes.
    dim : int
        State dimension ``n`` (2 or 3 for a UAV).
    dtype : torch.dtype
        Dtype of the stored matrices.

    References
    ----------
    Krayani et al., eq. (14).
    """

    def __init__(
        self,
        gain: float | None = None,
        alpha: float | None = None,
        dt: float = 1.0,
        process_cov: Any = 1.0,
        observation_cov: Any = 1.0,
        dim: int = 2,
        dtype: torch.dtype = torch.float64,
    ):
        if (gain is None) == (alpha is None):
            raise ValueError(
                f"give exactly one of gain (K_v) and alpha; got gain={gain!r}, alpha={alpha!r}"
            )
        if gain is not None:
            if not gain > 0:
                raise ValueError(f"gain must be > 0; got {gain!r}")
            alpha = gain / (1.0 + gain)
        if not 0.0 < alpha < 1.0:
            raise ValueError(f"alpha must be in (0, 1); got {alpha!r}")
        if not dt > 0:
            raise ValueError(f"dt must be > 0; got {dt!r}")
        eye = torch.eye(dim, dtype=dtype)
        super().__init__(
            eye, eye, process_cov, observation_cov, control_matrix=alpha * dt * eye, dtype=dtype
        )
        self.alpha = float(alpha)
        self.dt = float(dt)

    def predictive_message(self, mean: Any, cov: Any, velocity: Any) -> dist.MultivariateNormal:
        """Predictive message ``p(x_t | x_{t-1})`` under the velocity letter ``l^v``.

        Parameters
        ----------
        mean : Tensor of shape (..., n)
        cov : Tensor of shape (..., n, n)
        velocity : Tensor of shape (..., n)
            Velocity letter ``l_t^v``.

        Returns
        -------
        pyro.distributions.MultivariateNormal
        """
        pred = self.predict(mean, cov, velocity)
        return dist.MultivariateNormal(pred.mean, pred.cov)

    def diagnostic_message(self, observation: Any) -> dist.MultivariateNormal:
        """Diagnostic message ``p(z_t | x_t)`` as a Gaussian over ``x_t``: ``N(z_t, R)``.

        Parameters
        ----------
        observation : Tensor of shape (..., n)

        Returns
        -------
        pyro.distributions.MultivariateNormal
        """
        z = torch.as_tensor(observation, dtype=self.dtype)
        return dist.MultivariateNormal(z, self.observation_cov)

    def abnormality(self, predicted: KalmanState, observation: Any) -> torch.Tensor:
        """Bhattacharyya distance between predictive and diagnostic messages.

        Parameters
        ----------
        predicted : KalmanState
            Output of :meth:`predict`.
        observation : Tensor of shape (..., n)

        Returns
        -------
        Tensor of shape (...)
            NaN where the observation is missing.
        """
        z = torch.as_tensor(observation, dtype=self.dtype)
        missing = torch.isnan(z).any(-1)
        db = bhattacharyya_gaussian(
            predicted.mean, predicted.cov, torch.nan_to_num(z), self.observation_cov, jitter=1e-12
        )
        return torch.where(missing, torch.full_like(db, float("nan")), db)

    def execute(
        self,
        velocity_word: Any,
        initial_mean: Any,
        initial_cov: Any,
        observations: Any = None,
    ) -> KalmanRun:
        """Execute a velocity word: predict along it, updating on any position fixes.

        Parameters
        ----------
        velocity_word : Tensor of shape (T, ..., n)
            Velocity letters ``l_1^v .. l_T^v``.
        initial_mean : Tensor of shape (..., n)
            Position before the first letter.
        initial_cov : Tensor of shape (..., n, n)
        observations : Tensor of shape (T, ..., n), optional
            Position fixes; NaN rows (or None for all) are dead reckoning.

        Returns
        -------
        KalmanRun
            Moments after each letter.
        """
        word = torch.as_tensor(velocity_word, dtype=self.dtype)
        if observations is None:
            observations = torch.full_like(word, float("nan"))
        return kalman_filter(observations, self, initial_mean, initial_cov, controls=word)
