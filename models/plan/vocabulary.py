"""The generic-GDBN face of Dictionary 1: edge letters over leg features.

This module owns :class:`PlanGDBN`, the plan vocabulary as a plain
:class:`gdbn.GDBN` (letters ``letter_t``, leg features ``x_t``, observations
``z_t``): a raw sequence is one tour's node positions in visiting order, its
generalized states the leg features of :mod:`gdbn.models.plan.features`. The
framework's Markov jump particle filter and :func:`gdbn.testing.check_gdbn`
run on it, and :class:`~gdbn.models.plan.PlanDictionary` extends it with the
region and cost layers (``docs/design.md``, "Architecture").
"""

from __future__ import annotations

import math
import numbers
from typing import Any

import numpy as np
import torch

import gdbn
from gdbn._checks import check_is_fitted, check_scalar
from gdbn.base import GDBN
from gdbn.models.plan.features import DTYPE, FEATURE_NAMES, mission_scale, order_features

__all__ = ["PlanGDBN", "half_logdet", "nearest_letter"]


class PlanGDBN(GDBN):
    """The GDBN of Dictionary 1 over leg features: edge letters, features, observations.

    A raw sequence is one tour's node positions in visiting order, shape
    (M, 2), start first (the return to the start is implied); its
    generalized states are the leg features of :func:`edge_features`, one row
    per leg. Legs are independent given their letter:
    ``x_t | S_t ~ N(mean_S, Q)`` with ``Q`` the pooled within-letter
    covariance (transition matrix 0, drift the letter mean), observed as
    ``z_t = x_t + v``, ``v ~ N(0, R)`` with ``R = observation_noise`` times the
    features' variances (features are computed exactly from known positions,
    so ``R`` only softens the diagnostic message). A NaN row (a dropped node)
    marks the legs into and out of it missing; the others are computed
    without it.

    Parameters
    ----------
    max_letters : int
        Largest number of edge letters.
    observation_noise : float
        ``R`` as a fraction of each feature's variance.
    concentration : float
        Dirichlet prior of the transition table.
    vocabulary_params : dict, optional
        Extra growing-neural-gas parameters.
    reg_covar : float
        Diagonal regularisation of the covariances.
    random_state : int
        Seed of the vocabulary.

    Attributes
    ----------
    vocabulary_nodes_ : Tensor of shape (K, 4)
        Letter prototypes; :meth:`encode` assigns a leg to the nearest one in
        the ``feature_weights_`` metric (as the growing neural gas does).
    feature_weights_ : Tensor of shape (4,)
        Inverse training variances of the features.

    References
    ----------
    Krayani et al., Section III-B, Fig. 4(a).
    """

    # The base's state-dict fields plus the stored vocabulary (gdbn.state,
    # docs/design.md, "State dicts"); vocabulary_ itself is None once fitted.
    state_arrays: tuple[str, ...] = (
        *GDBN.state_arrays,
        "vocabulary_nodes_",
        "feature_weights_",
    )

    def __init__(
        self,
        *,
        max_letters: int = 12,
        observation_noise: float = 0.05,
        concentration: float = 1.0,
        vocabulary_params: dict[str, Any] | None = None,
        reg_covar: float = 1e-6,
        random_state: int = 0,
    ):
        super().__init__(
            max_letters=max_letters,
            vocabulary_params=vocabulary_params,
            concentration=concentration,
            durations=False,
            observation_cov=None,
            reg_covar=reg_covar,
            random_state=random_state,
        )
        self.observation_noise = observation_noise

    def letter_features(self, sequence: Any) -> torch.Tensor:
        """Leg features of one tour given as its points in visiting order.

        Parameters
        ----------
        sequence : array-like of shape (M, 2)
            Node positions in visiting order, start first; NaN rows are
            dropped nodes.

        Returns
        -------
        Tensor of float64 of shape (M, 4)
            Row ``t`` describes the leg from point ``t`` to point ``t + 1``
            (the last row the return to the start); NaN where either end is
            missing.
        """
        pts = torch.as_tensor(np.asarray(sequence, dtype=np.float64))
        if pts.dim() != 2 or pts.shape[1] != 2 or pts.shape[0] < 2:
            raise ValueError(
                f"sequence must be a tour's points of shape (M, 2) with M >= 2; got "
                f"{tuple(pts.shape)}"
            )
        M = pts.shape[0]
        valid = torch.isfinite(pts).all(-1)
        out = torch.full((M, len(FEATURE_NAMES)), math.nan, dtype=DTYPE)
        idx = valid.nonzero().squeeze(-1)
        if idx.numel() < 2:
            return out
        P = pts[idx]
        D = torch.cdist(P, P)
        f, _ = order_features(P, D, mission_scale(D), torch.arange(idx.numel()).unsqueeze(0))
        # A leg is observed when both its ends are: row idx[k] -> idx[k + 1] is a
        # leg of the original tour only if no dropped node lies between them.
        nxt = torch.roll(idx, -1)
        whole = (nxt - idx) % M == 1
        out[idx[whole]] = f[0][whole]
        return out

    def fit(self, sequences: Any, letters: Any = None) -> PlanGDBN:
        """Fit letters, table and per-letter Gaussians, then the leg dynamics.

        Parameters
        ----------
        sequences : list of array-like of shape (M_k, 2)
            Expert tours as points in visiting order.
        letters : list of array-like of int, optional
            Known edge letters (skips the vocabulary).

        Returns
        -------
        PlanGDBN
            ``self``, fitted.
        """
        check_scalar(
            self.observation_noise, "observation_noise", numbers.Real, low=0.0, include_low=False
        )
        super().fit(sequences, letters)
        d = self.n_features_
        if self.vocabulary_ is not None:
            self.vocabulary_nodes_ = torch.as_tensor(self.vocabulary_.nodes_, dtype=DTYPE)
            self.feature_weights_ = torch.as_tensor(self.vocabulary_.feature_weights_, dtype=DTYPE)
        else:
            self.vocabulary_nodes_ = self.letter_means_.clone()
            self.feature_weights_ = 1.0 / self.initial_cov_.diagonal().clamp_min(1e-12)
        self.vocabulary_ = None  # the stored prototypes and weights are the vocabulary
        # Legs are exchangeable given their letter: x_t ~ N(mean_S, Q).
        self.transition_matrix_ = torch.zeros(d, d, dtype=DTYPE)
        self.drift_ = self.letter_means_.clone()
        self.process_cov_ = self.initial_cov_.clone()
        w = self.letter_counts_ / self.letter_counts_.sum()
        centred = self.letter_means_ - (w[:, None] * self.letter_means_).sum(0)
        total = w[:, None, None] * (self.letter_covs_ + centred[:, :, None] * centred[:, None, :])
        variance = total.sum(0).diagonal().clamp_min(1e-8)
        self.observation_cov_ = torch.diag(float(self.observation_noise) * variance)
        if gdbn.is_validation_enabled():
            self._validate_fitted()
        return self

    def encode(self, sequence: Any) -> torch.Tensor:
        """Edge letters of a tour: the nearest prototype of each leg, LongTensor (M,)."""
        check_is_fitted(self, ("vocabulary_nodes_", "feature_weights_"))
        f = self._features(sequence, allow_nan=False)
        return nearest_letter(f, self.vocabulary_nodes_, self.feature_weights_)


def half_logdet(cov: torch.Tensor) -> torch.Tensor:
    """``log det(cov) / 2`` of covariances of shape (..., d, d), shape (...)."""
    return torch.log(torch.diagonal(torch.linalg.cholesky(cov), dim1=-2, dim2=-1)).sum(-1)


def nearest_letter(f: torch.Tensor, nodes: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """Nearest prototype (K, d) of features (..., d) in the ``weights`` (d,) metric, (...)."""
    d2 = ((f.unsqueeze(-2) - nodes) ** 2 * weights).sum(-1)
    return d2.argmin(-1)
