"""Divergences between letters, predictions and observations, batched in torch.

This module owns the distances a GDBN uses to compare what it predicted with
what it observed: Kullback-Leibler and Bhattacharyya divergences between
categorical distributions and between Gaussians, their symmetric forms, and
the diagnostic message ``lambda(S)`` that turns an observation into a
distribution over letters. Every function broadcasts over leading (batch)
dimensions; the last dimension is the category / event dimension.

Gaussian covariances are full, shape (..., d, d), or, with ``diagonal=True``,
variances of shape (..., d); a batch of univariate Gaussians is written with
``d = 1``: ``mean[..., None], var[..., None], diagonal=True``. Means and
covariances broadcast independently (one shared covariance for a batch of
means is the common case inside the particle filter).

References
----------
Krayani et al., eqs. (16), (18), (19): the KL abnormalities ``A(w_k)``,
``A_t^sig`` and ``A^jam`` (``docs/design.md``, "Equation numbering"); the diagnostic message and
the Bhattacharyya distance follow the Markov jump particle filter of
Baydoun et al. (2018).
"""

from __future__ import annotations

import torch

__all__ = [
    "bhattacharyya_categorical",
    "bhattacharyya_gaussian",
    "diagnostic_message",
    "kl_categorical",
    "kl_gaussian",
    "symmetric_kl",
    "symmetric_kl_categorical",
    "symmetric_kl_gaussian",
]

_EPS = 1e-12


def kl_categorical(p: torch.Tensor, q: torch.Tensor, eps: float = _EPS) -> torch.Tensor:
    """Kullback-Leibler divergence ``KL(p || q) = sum_k p_k log(p_k / q_k)``.

    Terms with ``p_k = 0`` contribute 0 (``xlogy``); ``q`` is clamped at
    ``eps`` so that an impossible category under ``q`` gives a large finite
    value rather than ``inf``.

    Parameters
    ----------
    p, q : Tensor of shape (..., K)
        Probability vectors (broadcastable).
    eps : float
        Floor on ``q``.

    Returns
    -------
    Tensor of shape (...)
        Non-negative divergences.
    """
    p, q = torch.broadcast_tensors(torch.as_tensor(p), torch.as_tensor(q))
    kl = torch.xlogy(p, p).sum(-1) - torch.xlogy(p, q.clamp_min(eps)).sum(-1)
    # Rounding can leave tiny negatives when p == q.
    return kl.clamp_min(0.0)


def symmetric_kl_categorical(p: torch.Tensor, q: torch.Tensor, eps: float = _EPS) -> torch.Tensor:
    """Symmetric KL ``KL(p || q) + KL(q || p)``, shape (...).

    Parameters
    ----------
    p, q : Tensor of shape (..., K)
        Probability vectors.
    eps : float
        Floor on the second argument of each KL.

    Returns
    -------
    Tensor of shape (...)

    References
    ----------
    The summand of the discrete abnormality ``A_t^sig``, Krayani et al. eq. (18).
    """
    return kl_categorical(p, q, eps) + kl_categorical(q, p, eps)


def bhattacharyya_categorical(p: torch.Tensor, q: torch.Tensor, eps: float = _EPS) -> torch.Tensor:
    """Bhattacharyya distance ``-log sum_k sqrt(p_k q_k)``, shape (...).

    Parameters
    ----------
    p, q : Tensor of shape (..., K)
        Probability vectors.
    eps : float
        Floor on the Bhattacharyya coefficient (disjoint supports give
        ``-log(eps)`` instead of ``inf``).

    Returns
    -------
    Tensor of shape (...)
    """
    bc = torch.sqrt(p * q).sum(-1)
    return -torch.log(bc.clamp(min=eps, max=1.0))


# ------------------------------------------------------------------ Gaussians


def _as_full(mean: torch.Tensor, cov: torch.Tensor, name: str, diagonal: bool) -> torch.Tensor:
    d = mean.shape[-1]
    if diagonal:
        if cov.dim() < 1 or cov.shape[-1] != d:
            raise ValueError(
                f"{name} must have shape (..., {d}) (variances) with diagonal=True; "
                f"got {tuple(cov.shape)}"
            )
        return torch.diag_embed(cov)
    if cov.dim() < 2 or cov.shape[-2:] != (d, d):
        raise ValueError(
            f"{name} must have shape (..., {d}, {d}) to match its mean (or pass "
            f"diagonal=True with variances of shape (..., {d})); got {tuple(cov.shape)}"
        )
    return cov


def _cholesky(cov: torch.Tensor, name: str) -> torch.Tensor:
    L, info = torch.linalg.cholesky_ex(cov)
    if (info > 0).any():
        raise ValueError(f"{name} must be symmetric positive definite; got a singular matrix")
    return L


def _half_logdet(L: torch.Tensor) -> torch.Tensor:
    return torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1)


def _mahalanobis_sq(L: torch.Tensor, diff: torch.Tensor) -> torch.Tensor:
    # ||L^{-1} diff||^2 with broadcasting between L (..., d, d) and diff (..., d).
    d = diff.shape[-1]
    if L.dim() == 2:
        flat = diff.reshape(-1, d)
        sol = torch.linalg.solve_triangular(L, flat.T, upper=False).T.reshape(diff.shape)
        return sol.pow(2).sum(-1)
    batch = torch.broadcast_shapes(L.shape[:-2], diff.shape[:-1])
    sol = torch.linalg.solve_triangular(
        L.expand(batch + (d, d)), diff.expand(batch + (d,)).unsqueeze(-1), upper=False
    )
    return sol.squeeze(-1).pow(2).sum(-1)


def kl_gaussian(
    mean0: torch.Tensor,
    cov0: torch.Tensor,
    mean1: torch.Tensor,
    cov1: torch.Tensor,
    *,
    diagonal: bool = False,
) -> torch.Tensor:
    """``KL(N(mean0, cov0) || N(mean1, cov1))`` for multivariate Gaussians.

    Parameters
    ----------
    mean0, mean1 : Tensor of shape (..., d)
        Means (broadcastable).
    cov0, cov1 : Tensor of shape (..., d, d), or (..., d) if ``diagonal``
        Covariances (broadcastable).
    diagonal : bool
        Read ``cov0`` and ``cov1`` as variances of diagonal covariances.

    Returns
    -------
    Tensor of shape (...)
        ``0.5 * [tr(S1^-1 S0) + m^T S1^-1 m - d + log det S1 - log det S0]``.
    """
    cov0 = _as_full(mean0, torch.as_tensor(cov0), "cov0", diagonal)
    cov1 = _as_full(mean1, torch.as_tensor(cov1), "cov1", diagonal)
    d = mean0.shape[-1]
    L0 = _cholesky(cov0, "cov0")
    L1 = _cholesky(cov1, "cov1")
    batch = torch.broadcast_shapes(L0.shape[:-2], L1.shape[:-2])
    # tr(S1^-1 S0) = ||L1^-1 L0||_F^2
    M = torch.linalg.solve_triangular(
        L1.expand(batch + (d, d)), L0.expand(batch + (d, d)), upper=False
    )
    trace = M.pow(2).sum((-2, -1))
    maha = _mahalanobis_sq(L1, mean1 - mean0)
    kl = 0.5 * (trace + maha - d) + _half_logdet(L1) - _half_logdet(L0)
    return kl.clamp_min(0.0)


def symmetric_kl_gaussian(
    mean0: torch.Tensor,
    cov0: torch.Tensor,
    mean1: torch.Tensor,
    cov1: torch.Tensor,
    *,
    diagonal: bool = False,
) -> torch.Tensor:
    """Symmetric KL ``KL(N0 || N1) + KL(N1 || N0)``, shape (...).

    Parameters
    ----------
    mean0, mean1 : Tensor of shape (..., d)
        Means.
    cov0, cov1 : Tensor of shape (..., d, d), or (..., d) if ``diagonal``
        Covariances.
    diagonal : bool
        Read the covariances as variances.

    Returns
    -------
    Tensor of shape (...)
    """
    return kl_gaussian(mean0, cov0, mean1, cov1, diagonal=diagonal) + kl_gaussian(
        mean1, cov1, mean0, cov0, diagonal=diagonal
    )


def symmetric_kl(*args: torch.Tensor, diagonal: bool = False) -> torch.Tensor:
    """Symmetric KL of two categoricals ``(p, q)`` or two Gaussians ``(m0, S0, m1, S1)``.

    Parameters
    ----------
    *args : Tensor
        Either two probability tensors of shape (..., K), dispatched to
        :func:`symmetric_kl_categorical`, or four Gaussian parameters,
        dispatched to :func:`symmetric_kl_gaussian`.
    diagonal : bool
        For the Gaussian form: read the covariances as variances.

    Returns
    -------
    Tensor of shape (...)
    """
    if len(args) == 2:
        return symmetric_kl_categorical(*args)
    if len(args) == 4:
        return symmetric_kl_gaussian(*args, diagonal=diagonal)
    raise TypeError(f"symmetric_kl takes 2 (categorical) or 4 (Gaussian) tensors; got {len(args)}")


def bhattacharyya_gaussian(
    mean0: torch.Tensor,
    cov0: torch.Tensor,
    mean1: torch.Tensor,
    cov1: torch.Tensor,
    jitter: float = 0.0,
    *,
    diagonal: bool = False,
) -> torch.Tensor:
    """Bhattacharyya distance between two Gaussians.

    ``D_B = 1/8 m^T S^-1 m + 1/2 log(det S / sqrt(det S0 det S1))`` with
    ``S = (S0 + S1) / 2`` and ``m = mean1 - mean0``.

    Parameters
    ----------
    mean0, mean1 : Tensor of shape (..., d)
        Means (broadcastable).
    cov0, cov1 : Tensor of shape (..., d, d), or (..., d) if ``diagonal``
        Covariances (broadcastable).
    jitter : float
        Added to the diagonal of both covariances, so that a point-mass (zero
        covariance) argument gives a large finite distance instead of ``inf``.
    diagonal : bool
        Read the covariances as variances.

    Returns
    -------
    Tensor of shape (...)
        Non-negative distances.
    """
    cov0 = _as_full(mean0, torch.as_tensor(cov0), "cov0", diagonal)
    cov1 = _as_full(mean1, torch.as_tensor(cov1), "cov1", diagonal)
    if jitter:
        eye = torch.eye(mean0.shape[-1], dtype=cov0.dtype)
        cov0 = cov0 + jitter * eye
        cov1 = cov1 + jitter * eye
    L = _cholesky(0.5 * (cov0 + cov1), "0.5 * (cov0 + cov1)")
    L0 = _cholesky(cov0, "cov0")
    L1 = _cholesky(cov1, "cov1")
    maha = _mahalanobis_sq(L, mean1 - mean0)
    db = 0.125 * maha + _half_logdet(L) - 0.5 * (_half_logdet(L0) + _half_logdet(L1))
    return db.clamp_min(0.0)


def diagnostic_message(
    obs_mean: torch.Tensor,
    obs_cov: torch.Tensor,
    letter_means: torch.Tensor,
    letter_covs: torch.Tensor,
    n: float = 3.0,
    eps: float = _EPS,
    jitter: float = 0.0,
    *,
    diagonal: bool = False,
) -> torch.Tensor:
    """Diagnostic message over letters, ``lambda(S) proportional to D_B(S)^(-n)``.

    ``D_B(S)`` is the Bhattacharyya distance between the observation's
    Gaussian ``N(obs_mean, obs_cov)`` and the letter's ``N(mean_S, cov_S)``.
    The power is taken in log space and ``D_B`` is floored at ``eps``, so an
    observation exactly on a letter gives that letter (almost) all the mass
    instead of a division by zero.

    Parameters
    ----------
    obs_mean : Tensor of shape (..., d)
        Observations ``z_t``.
    obs_cov : Tensor of shape (..., d, d), or (..., d) if ``diagonal``
        Observation noise ``R`` (broadcast with ``obs_mean``).
    letter_means : Tensor of shape (K, d)
        Letter means.
    letter_covs : Tensor of shape (K, d, d), or (K, d) if ``diagonal``
        Letter covariances.
    n : float
        Power of the inverse distance (3 in the authors' code).
    eps : float
        Floor on ``D_B``.
    jitter : float
        Passed to :func:`bhattacharyya_gaussian`.
    diagonal : bool
        Read ``obs_cov`` and ``letter_covs`` as variances.

    Returns
    -------
    Tensor of shape (..., K)
        Probability vectors over letters.

    References
    ----------
    Krayani et al., after eq. (16): ``lambda(c_t) = P(z_t | c_t)``; eq. (18).
    """
    obs_mean = torch.as_tensor(obs_mean)
    letter_means = torch.as_tensor(letter_means)
    obs_cov = _as_full(obs_mean, torch.as_tensor(obs_cov), "obs_cov", diagonal)
    letter_covs = _as_full(letter_means, torch.as_tensor(letter_covs), "letter_covs", diagonal)
    db = bhattacharyya_gaussian(
        obs_mean.unsqueeze(-2), obs_cov.unsqueeze(-3), letter_means, letter_covs, jitter=jitter
    )
    return torch.softmax(-n * torch.log(db.clamp_min(eps)), dim=-1)
