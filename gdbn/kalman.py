"""Linear-Gaussian filtering: the continuous level of a GDBN.

This module owns the Kalman filter used inside every particle of the Markov
jump particle filter and by the motion dictionary's attractor: a functional
core (:func:`kalman_predict`, :func:`kalman_update`) that broadcasts over any
leading batch dimensions (particles, candidates, letters), small typed records
for its state and diagnostics (BlackJAX style), the :class:`KalmanFilter`
model object, :func:`kalman_filter`, which runs a whole sequence, and
:func:`check_linear_gaussian_levels`, the validation of a GDBN's per-letter
linear-Gaussian levels. The paper's velocity attractor (eq. 14) lives in
:mod:`gdbn.attractor` and is re-exported here.

Observations containing NaN (sensor dropout) skip the update: the state is the
prediction, the log-likelihood contribution is 0 and ``missing`` is True.

References
----------
Krayani et al., eq. (14) (``docs/design.md``, "Equation numbering").
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import pyro.distributions as dist
import torch

__all__ = [
    "KalmanFilter",
    "KalmanRun",
    "KalmanState",
    "KalmanUpdateInfo",
    "as_covariance",
    "check_linear_gaussian_levels",
    "kalman_filter",
    "kalman_predict",
    "kalman_update",
    "whiten",
]


class KalmanState(NamedTuple):
    """Gaussian belief ``N(mean, cov)`` over the continuous state.

    Attributes
    ----------
    mean : Tensor of shape (..., n)
    cov : Tensor of shape (..., n, n)
        May have fewer batch dimensions than ``mean`` when shared (the
        covariance of a linear-Gaussian filter does not depend on the data).
    """

    mean: torch.Tensor
    cov: torch.Tensor


class KalmanUpdateInfo(NamedTuple):
    """Diagnostics of one measurement update.

    Attributes
    ----------
    innovation : Tensor of shape (..., m)
        ``z - H mean_pred`` (0 where the observation is missing).
    innovation_cov : Tensor of shape (..., m, m)
        ``S = H P_pred H^T + R``.
    log_likelihood : Tensor of shape (...)
        ``log N(z; H mean_pred, S)``, the one-step predictive log density (0
        where missing).
    gain : Tensor of shape (..., n, m)
        Kalman gain ``P_pred H^T S^-1``.
    missing : BoolTensor of shape (...)
        Whether the observation held a NaN and the update was skipped.
    """

    innovation: torch.Tensor
    innovation_cov: torch.Tensor
    log_likelihood: torch.Tensor
    gain: torch.Tensor
    missing: torch.Tensor


class KalmanRun(NamedTuple):
    """A filtered sequence, stacked along a leading time dimension ``T``.

    Attributes
    ----------
    mean, cov : Tensor of shape (T, ..., n) and (T, ..., n, n)
        Filtered moments of ``p(x_t | z_{0:t})``.
    predicted_mean, predicted_cov : Tensor of shape (T, ..., n) and (T, ..., n, n)
        Predicted moments of ``p(x_t | z_{0:t-1})``.
    log_likelihood : Tensor of shape (T, ...)
        ``log p(z_t | z_{0:t-1})``; their sum is the log marginal likelihood.
    missing : BoolTensor of shape (T, ...)
        Steps whose observation was missing.
    """

    mean: torch.Tensor
    cov: torch.Tensor
    predicted_mean: torch.Tensor
    predicted_cov: torch.Tensor
    log_likelihood: torch.Tensor
    missing: torch.Tensor


def as_covariance(
    value: Any, n: int, name: str, dtype: torch.dtype = torch.float64
) -> torch.Tensor:
    """Read a covariance given as a scalar, variances or a full matrix.

    Parameters
    ----------
    value : float, array-like of shape (n,) or (..., n, n)
        ``s`` means ``s * I``; a vector gives a diagonal matrix.
    n : int
        Dimension.
    name : str
        Parameter name for error messages.
    dtype : torch.dtype
        Result dtype.

    Returns
    -------
    Tensor of shape (..., n, n)
        Symmetric (not checked for definiteness: zero is allowed for point masses).
    """
    t = torch.as_tensor(value, dtype=dtype)
    if t.dim() == 0:
        t = t * torch.eye(n, dtype=dtype)
    elif t.dim() == 1 and t.shape[0] == n:
        t = torch.diag(t)
    if t.dim() < 2 or t.shape[-2:] != (n, n):
        raise ValueError(
            f"{name} must be a scalar, {n} variances or a ({n}, {n}) matrix; got "
            f"shape {tuple(t.shape)}"
        )
    if not torch.isfinite(t).all() or not torch.allclose(t, t.transpose(-1, -2), atol=1e-10):
        raise ValueError(f"{name} must be finite and symmetric; got {t}")
    return t


def check_linear_gaussian_levels(
    K: int,
    letter_means: Any,
    letter_covs: Any,
    drift: Any,
    transition_matrix: Any,
    process_cov: Any,
    observation_matrix: Any,
    observation_cov: Any,
    dtype: torch.dtype,
) -> tuple[torch.Tensor, ...]:
    """Read and check per-letter linear-Gaussian levels (the MJPF's Kalman path).

    Parameters
    ----------
    K : int
        Number of letters.
    letter_means : array-like of shape (K, n)
    letter_covs : float or array-like of shape (K, n, n)
    drift : array-like of shape (K, n) or None
        Zeros if None.
    transition_matrix : array-like of shape (n, n) or (K, n, n), or None
        Identity if None.
    process_cov : float or array-like of shape (n,), (n, n) or (K, n, n)
    observation_matrix : array-like of shape (m, n) or None
        Identity if None.
    observation_cov : float or array-like of shape (m,) or (m, m)
        Positive definite.
    dtype : torch.dtype

    Returns
    -------
    tuple of Tensor
        ``(means, covs, drift, A, Q, H, R)``.
    """
    mu = torch.as_tensor(letter_means, dtype=dtype)
    if mu.dim() != 2 or mu.shape[0] != K:
        raise ValueError(
            f"letter_means must have shape ({K}, n) for the table's {K} letters; "
            f"got {tuple(mu.shape)}"
        )
    n = mu.shape[1]
    Sigma = as_covariance(letter_covs, n, "letter_covs", dtype)
    if Sigma.shape != (K, n, n):
        raise ValueError(
            f"letter_covs must have shape ({K}, {n}, {n}); got {tuple(Sigma.shape)}"
        )
    eye = torch.eye(n, dtype=dtype)
    A = eye if transition_matrix is None else torch.as_tensor(transition_matrix, dtype=dtype)
    if A.shape not in ((n, n), (K, n, n)):
        raise ValueError(
            f"transition_matrix must have shape ({n}, {n}) or ({K}, {n}, {n}); got "
            f"{tuple(A.shape)}"
        )
    Q = as_covariance(process_cov, n, "process_cov", dtype)
    if Q.shape not in ((n, n), (K, n, n)):
        raise ValueError(
            f"process_cov must have shape ({n}, {n}) or ({K}, {n}, {n}); got {tuple(Q.shape)}"
        )
    b = torch.zeros(K, n, dtype=dtype) if drift is None else torch.as_tensor(drift, dtype=dtype)
    if b.shape != (K, n):
        raise ValueError(f"drift must have shape ({K}, {n}); got {tuple(b.shape)}")
    H = eye if observation_matrix is None else torch.as_tensor(observation_matrix, dtype=dtype)
    if H.dim() != 2 or H.shape[1] != n:
        raise ValueError(f"observation_matrix must have shape (m, {n}); got {tuple(H.shape)}")
    m = H.shape[0]
    R = as_covariance(observation_cov, m, "observation_cov", dtype)
    if R.shape != (m, m) or torch.linalg.cholesky_ex(R)[1] > 0:
        raise ValueError(
            f"observation_cov must be a positive definite ({m}, {m}) matrix; got {R}"
        )
    return mu, Sigma, b, A, Q, H, R


def _matvec(M: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    if M.dim() == 2:
        return v @ M.transpose(-1, -2)
    return (M @ v.unsqueeze(-1)).squeeze(-1)


def whiten(L: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Solve ``L w = v`` for lower-triangular ``L``, broadcasting batch dimensions.

    Parameters
    ----------
    L : Tensor of shape (..., m, m)
        Cholesky factor.
    v : Tensor of shape (..., m)

    Returns
    -------
    Tensor of shape (broadcast batch, m)
        ``||w||^2`` is the squared Mahalanobis norm of ``v`` under ``L L^T``.
    """
    m = v.shape[-1]
    if L.dim() == 2:
        # One factor for the whole batch: a single solve with many right-hand
        # sides is much cheaper than a batch of tiny solves.
        flat = v.reshape(-1, m)
        return torch.linalg.solve_triangular(L, flat.T, upper=False).T.reshape(v.shape)
    batch = torch.broadcast_shapes(L.shape[:-2], v.shape[:-1])
    return torch.linalg.solve_triangular(
        L.expand(batch + (m, m)), v.expand(batch + (m,)).unsqueeze(-1), upper=False
    ).squeeze(-1)


def _symmetrise(P: torch.Tensor) -> torch.Tensor:
    return 0.5 * (P + P.transpose(-1, -2))


def kalman_predict(
    mean: torch.Tensor,
    cov: torch.Tensor,
    transition_matrix: torch.Tensor,
    process_cov: torch.Tensor,
    drift: torch.Tensor | None = None,
) -> KalmanState:
    """Time update ``x_t = F x_{t-1} + drift + w``, ``w ~ N(0, Q)``.

    Parameters
    ----------
    mean : Tensor of shape (..., n)
    cov : Tensor of shape (..., n, n)
    transition_matrix : Tensor of shape (..., n, n)
        ``F`` (the letter dynamics ``A``), broadcast with the state.
    process_cov : Tensor of shape (..., n, n)
        ``Q``.
    drift : Tensor of shape (..., n), optional
        Deterministic input ``B u`` (``B U_S`` of a letter, or the attractor's
        ``alpha * l^v * dt``).

    Returns
    -------
    KalmanState
        Moments of the prediction ``p(x_t | x_{t-1})``.
    """
    F = transition_matrix
    m = _matvec(F, mean)
    if drift is not None:
        m = m + drift
    P = _symmetrise(F @ cov @ F.transpose(-1, -2) + process_cov)
    return KalmanState(m, P)


def kalman_update(
    mean: torch.Tensor,
    cov: torch.Tensor,
    observation: torch.Tensor,
    observation_matrix: torch.Tensor,
    observation_cov: torch.Tensor,
    *,
    check_missing: bool = True,
) -> tuple[KalmanState, KalmanUpdateInfo]:
    """Measurement update with ``z = H x + v``, ``v ~ N(0, R)``.

    The covariance update ``P - K S K^T`` is symmetrised after every step, which
    is enough in float64 at the gains of an optimal filter. Observations with
    any NaN entry leave the state unchanged.

    Parameters
    ----------
    mean : Tensor of shape (..., n)
        Predicted mean.
    cov : Tensor of shape (..., n, n)
        Predicted covariance (may be shared across the batch of ``mean``).
    observation : Tensor of shape (..., m)
        ``z_t``, broadcast with ``mean``.
    observation_matrix : Tensor of shape (m, n)
        ``H``.
    observation_cov : Tensor of shape (m, m)
        ``R``.
    check_missing : bool
        Look for NaN observations; callers that already know the observation
        is finite pass False and save the masking.

    Returns
    -------
    state : KalmanState
        Moments of ``p(x_t | z_{0:t})``.
    info : KalmanUpdateInfo
        Innovation, its covariance, the log-likelihood, the gain and the
        missing mask.
    """
    H, R = observation_matrix, observation_cov
    PHt = cov @ H.transpose(-1, -2)
    S = _symmetrise(H @ PHt + R)
    try:
        L = torch.linalg.cholesky(S)
    except RuntimeError as exc:
        raise ValueError(
            "innovation covariance H P H^T + R must be positive definite; got a "
            "singular matrix (is observation_cov positive definite?)"
        ) from exc
    gain = torch.cholesky_solve(PHt.transpose(-1, -2), L).transpose(-1, -2)
    if check_missing:
        missing = torch.isnan(observation).any(-1)
        any_missing = bool(missing.any())
        z = torch.nan_to_num(observation, nan=0.0) if any_missing else observation
    else:
        any_missing = False
        z = observation
    innovation = z - _matvec(H, mean)
    if any_missing:
        innovation = torch.where(missing.unsqueeze(-1), torch.zeros_like(innovation), innovation)
    new_mean = mean + _matvec(gain, innovation)
    new_cov = _symmetrise(cov - gain @ S @ gain.transpose(-1, -2))
    white = whiten(L, innovation)
    m = innovation.shape[-1]
    logdet = 2.0 * torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1)
    loglik = -0.5 * (m * math.log(2 * math.pi) + logdet + white.pow(2).sum(-1))
    if any_missing:
        loglik = torch.where(missing, torch.zeros_like(loglik), loglik)
        new_mean = torch.where(missing.unsqueeze(-1), mean, new_mean)
        new_cov = torch.where(missing.unsqueeze(-1).unsqueeze(-1), cov, new_cov)
    else:
        missing = torch.zeros(loglik.shape, dtype=torch.bool)
    return KalmanState(new_mean, new_cov), KalmanUpdateInfo(innovation, S, loglik, gain, missing)


class KalmanFilter:
    """Linear-Gaussian state-space model ``x_t = F x_{t-1} + B u_t + w``, ``z_t = H x_t + v``.

    Parameters
    ----------
    transition_matrix : array-like of shape (..., n, n)
        ``F``.
    observation_matrix : array-like of shape (m, n)
        ``H``.
    process_cov : float or array-like of shape (n,) or (..., n, n)
        ``Q`` (``w ~ N(0, Q)``).
    observation_cov : float or array-like of shape (m,) or (m, m)
        ``R`` (``v ~ N(0, R)``), positive definite.
    control_matrix : array-like of shape (n, c), optional
        ``B``; without it a control is added to the state directly (``B = I``).
    dtype : torch.dtype
        Dtype of the stored matrices.
    """

    def __init__(
        self,
        transition_matrix: Any,
        observation_matrix: Any,
        process_cov: Any,
        observation_cov: Any,
        control_matrix: Any = None,
        dtype: torch.dtype = torch.float64,
    ):
        F = torch.as_tensor(transition_matrix, dtype=dtype)
        if F.dim() < 2 or F.shape[-1] != F.shape[-2]:
            raise ValueError(f"transition_matrix must have shape (..., n, n); got {tuple(F.shape)}")
        n = F.shape[-1]
        H = torch.as_tensor(observation_matrix, dtype=dtype)
        if H.dim() != 2 or H.shape[1] != n:
            raise ValueError(f"observation_matrix must have shape (m, {n}); got {tuple(H.shape)}")
        m = H.shape[0]
        self.transition_matrix = F
        self.observation_matrix = H
        self.process_cov = as_covariance(process_cov, n, "process_cov", dtype)
        self.observation_cov = as_covariance(observation_cov, m, "observation_cov", dtype)
        if control_matrix is None:
            self.control_matrix = None
        else:
            B = torch.as_tensor(control_matrix, dtype=dtype)
            if B.dim() != 2 or B.shape[0] != n:
                raise ValueError(f"control_matrix must have shape ({n}, c); got {tuple(B.shape)}")
            self.control_matrix = B
        self.dtype = dtype

    @property
    def state_dim(self) -> int:
        """Dimension ``n`` of the state."""
        return self.transition_matrix.shape[-1]

    @property
    def obs_dim(self) -> int:
        """Dimension ``m`` of the observation."""
        return self.observation_matrix.shape[0]

    def _drift(self, control: Any) -> torch.Tensor | None:
        if control is None:
            return None
        u = torch.as_tensor(control, dtype=self.dtype)
        return u if self.control_matrix is None else _matvec(self.control_matrix, u)

    def predict(self, mean: Any, cov: Any, control: Any = None) -> KalmanState:
        """Predictive moments of ``p(x_t | z_{0:t-1})``.

        Parameters
        ----------
        mean : Tensor of shape (..., n)
        cov : Tensor of shape (..., n, n)
        control : Tensor of shape (..., c), optional
            ``u_t``; enters as ``B u_t``.

        Returns
        -------
        KalmanState
        """
        mean = torch.as_tensor(mean, dtype=self.dtype)
        cov = torch.as_tensor(cov, dtype=self.dtype)
        return kalman_predict(
            mean, cov, self.transition_matrix, self.process_cov, self._drift(control)
        )

    def update(self, mean: Any, cov: Any, observation: Any) -> tuple[KalmanState, KalmanUpdateInfo]:
        """Condition the prediction on ``z_t`` (see :func:`kalman_update`).

        Parameters
        ----------
        mean : Tensor of shape (..., n)
        cov : Tensor of shape (..., n, n)
        observation : Tensor of shape (..., m)
            May hold NaN (missing).

        Returns
        -------
        state : KalmanState
        info : KalmanUpdateInfo
        """
        mean = torch.as_tensor(mean, dtype=self.dtype)
        cov = torch.as_tensor(cov, dtype=self.dtype)
        z = torch.as_tensor(observation, dtype=self.dtype)
        if z.shape[-1:] != (self.obs_dim,):
            raise ValueError(
                f"observation must have shape (..., {self.obs_dim}); got {tuple(z.shape)}"
            )
        return kalman_update(mean, cov, z, self.observation_matrix, self.observation_cov)

    def step(
        self, state: KalmanState, observation: Any, control: Any = None
    ) -> tuple[KalmanState, KalmanUpdateInfo]:
        """Predict then update: one step of the filter.

        Parameters
        ----------
        state : KalmanState
            Filtered belief at ``t - 1``.
        observation : Tensor of shape (..., m)
        control : Tensor of shape (..., c), optional

        Returns
        -------
        state : KalmanState
        info : KalmanUpdateInfo
        """
        pred = self.predict(state.mean, state.cov, control)
        return self.update(pred.mean, pred.cov, observation)

    def observation_predictive(self, mean: Any, cov: Any) -> dist.MultivariateNormal:
        """Predictive distribution of the observation, ``N(H mean, H cov H^T + R)``.

        Parameters
        ----------
        mean : Tensor of shape (..., n)
        cov : Tensor of shape (..., n, n)

        Returns
        -------
        pyro.distributions.MultivariateNormal
            Batch shape (...), event shape (m,).
        """
        H = self.observation_matrix
        S = _symmetrise(H @ torch.as_tensor(cov, dtype=self.dtype) @ H.T + self.observation_cov)
        return dist.MultivariateNormal(_matvec(H, torch.as_tensor(mean, dtype=self.dtype)), S)


def kalman_filter(
    observations: Any,
    model: KalmanFilter,
    initial_mean: Any,
    initial_cov: Any,
    controls: Any = None,
    predict_first: bool = True,
) -> KalmanRun:
    """Filter a whole sequence.

    Parameters
    ----------
    observations : Tensor of shape (T, ..., m)
        ``z_0 .. z_{T-1}``; NaN rows are missing.
    model : KalmanFilter
        The state-space model.
    initial_mean : Tensor of shape (..., n)
    initial_cov : Tensor of shape (..., n, n)
        Prior of ``x_{-1}`` if ``predict_first`` (Pyro's ``GaussianHMM``
        convention: every step predicts then updates), else of ``x_0``.
    controls : Tensor of shape (T, ..., c), optional
        ``u_t`` used in the prediction of step ``t``.
    predict_first : bool
        Whether step 0 predicts before updating.

    Returns
    -------
    KalmanRun
    """
    zs = torch.as_tensor(observations, dtype=model.dtype)
    if zs.dim() < 2 or zs.shape[-1] != model.obs_dim:
        raise ValueError(
            f"observations must have shape (T, ..., {model.obs_dim}); got {tuple(zs.shape)}"
        )
    us = None if controls is None else torch.as_tensor(controls, dtype=model.dtype)
    if us is not None and us.shape[0] != zs.shape[0]:
        raise ValueError(
            f"controls must have {zs.shape[0]} steps like observations; got {us.shape[0]}"
        )
    state = KalmanState(
        torch.as_tensor(initial_mean, dtype=model.dtype),
        torch.as_tensor(initial_cov, dtype=model.dtype),
    )
    out: dict[str, list[torch.Tensor]] = {f: [] for f in KalmanRun._fields}
    for t in range(zs.shape[0]):
        if t > 0 or predict_first:
            pred = model.predict(state.mean, state.cov, None if us is None else us[t])
        else:
            pred = state
        state, info = model.update(pred.mean, pred.cov, zs[t])
        out["mean"].append(state.mean)
        out["cov"].append(state.cov)
        out["predicted_mean"].append(pred.mean)
        out["predicted_cov"].append(pred.cov)
        out["log_likelihood"].append(info.log_likelihood)
        out["missing"].append(info.missing)
    return KalmanRun(**{k: torch.stack(torch.broadcast_tensors(*v)) for k, v in out.items()})


def __getattr__(name: str) -> Any:
    # AttractorKalman moved to gdbn.attractor (which imports this module);
    # resolving it on first access keeps `from gdbn.kalman import
    # AttractorKalman` working without an import cycle (PEP 562).
    if name == "AttractorKalman":
        from gdbn.attractor import AttractorKalman

        return AttractorKalman
    raise AttributeError(f"module 'gdbn.kalman' has no attribute {name!r}")
