"""Abnormality of candidate orders (eqs. 15-17): the plan dictionary's scorer.

This module owns :class:`PlanScoring`, the mixin that scores a batch of
candidate orders, and :func:`letter_forward`, the letter filter it runs on.
For a candidate order, the filter is the exact forward recursion of the
base GDBN's letter level (``P(e_0)``, then the table) with the diagnostic
message ``lambda(l~_t)`` as the evidence of step ``t``: the same letter
posterior the base's Markov jump particle filter with ``weighting=
"diagnostic"`` approximates by particles, computed in closed form because a
plan has at most a few dozen legs and K letters (the tests check it against
both that filter and :class:`pyro.distributions.DiscreteHMM`). The letter
term is the symmetric KL between the prediction and the message; the cost
term compares the predicted cost distribution with the observed leg cost;
the cumulative-cost term is the Boltzmann reference of eq. (5). The
directions and the calibration of ``beta`` are explained in
``docs/design.md``, "Decisions on the paper's loose ends", and which score
answers which question in "Which abnormality answers which question".
"""

from __future__ import annotations

import math
import numbers
from typing import Any

import torch

from gdbn._checks import check_scalar
from gdbn.models.plan.features import (
    DTYPE,
    EPS,
    LENGTH,
    as_orders,
    as_points,
    cost_matrix,
    mission_scale,
    order_features,
)
from gdbn.models.plan.vocabulary import half_logdet

__all__ = ["PlanScoring", "letter_forward"]


def letter_forward(
    initial_probs: torch.Tensor, probs: torch.Tensor, evidence: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Forward recursion of a letter chain given per-step evidence over letters.

    Parameters
    ----------
    initial_probs : Tensor of shape (K,)
        ``P(e_0)``.
    probs : Tensor of shape (K, K)
        ``P(e_t | e_{t-1})``.
    evidence : Tensor of shape (n, T, K)
        Unnormalised likelihood of every letter at every step (here the
        diagnostic message ``lambda(l~_t)``).

    Returns
    -------
    prediction : Tensor of shape (n, T, K)
        ``pi(l~_t)``: the letter prediction given the evidence before ``t``.
    belief : Tensor of shape (n, T, K)
        The filtered letter posterior given the evidence up to ``t``.

    References
    ----------
    Krayani et al., eq. (15): ``pi(l~_t) = P(l~_t | l~_{t-1})`` applied to the
    filtered belief.
    """
    n, T, _ = evidence.shape
    pi = initial_probs.expand(n, -1)
    preds, beliefs = [], []
    belief = pi
    for t in range(T):
        if t > 0:
            pi = belief @ probs
        preds.append(pi)
        belief = pi * evidence[:, t]
        belief = belief / belief.sum(-1, keepdim=True).clamp_min(1e-300)
        beliefs.append(belief)
    return torch.stack(preds, 1), torch.stack(beliefs, 1)


def _whiten(features: torch.Tensor, W: torch.Tensor, Wm: torch.Tensor) -> torch.Tensor:
    # |W_k (f - mean_k)|^2 for every letter k as one matmul (..., d) @ (d, d K),
    # laid out (..., d, K) so that the sum over d runs along contiguous K.
    K, d = Wm.shape
    flat = features.reshape(-1, d) @ W.permute(2, 1, 0).reshape(d, d * K)
    white = flat.reshape(-1, d, K) - Wm.T
    return (white * white).sum(-2).reshape(features.shape[:-1] + (K,))


class PlanScoring:
    """Diagnostic messages, letter likelihoods and the abnormality ``A(w)`` (a mixin).

    References
    ----------
    Krayani et al., eqs. (12), (15)-(17).
    """

    def _prepare(self) -> None:
        # Precompute the diagnostic message's Bhattacharyya pieces: R and the
        # letter covariances are fixed, so D_B(f, k) = |W_k (f - mean_k)|^2 / 8
        # + const_k with W_k the inverse Cholesky factor of (R + cov_k) / 2.
        R = self.observation_cov_
        S = 0.5 * (R + self.letter_covs_)
        L = torch.linalg.cholesky(S)
        eye = torch.eye(S.shape[-1], dtype=DTYPE).expand_as(S)
        self._white = torch.linalg.solve_triangular(L, eye, upper=False)
        self._db_const = half_logdet(S) - 0.5 * (half_logdet(R) + half_logdet(self.letter_covs_))
        Lg = torch.linalg.cholesky(self.letter_covs_ + R)
        self._lik_white = torch.linalg.solve_triangular(Lg, eye, upper=False)
        means = self.letter_means_.unsqueeze(-1)
        self._white_means = (self._white @ means).squeeze(-1)
        self._lik_white_means = (self._lik_white @ means).squeeze(-1)
        self._lik_const = -torch.log(torch.diagonal(Lg, dim1=-2, dim2=-1)).sum(-1) - 0.5 * (
            S.shape[-1] * math.log(2 * math.pi)
        )

    def diagnostic(self, features: torch.Tensor) -> torch.Tensor:
        """Diagnostic message ``lambda(l~)`` of leg features, shape (..., K).

        Equals :func:`gdbn.divergences.diagnostic_message` with the
        observation noise ``R`` and the letter Gaussians (precomputed).

        Parameters
        ----------
        features : Tensor of shape (..., 4)

        Returns
        -------
        Tensor of shape (..., K)
        """
        self._check_fitted()
        return self._log_diagnostic(features).exp()

    def _log_diagnostic(self, features: torch.Tensor) -> torch.Tensor:
        white = _whiten(features, self._white, self._white_means)
        db = (0.125 * white + self._db_const).clamp_min(EPS)
        logits = -float(self.diagnostic_power) * torch.log(db)
        return logits - torch.logsumexp(logits, -1, keepdim=True)

    def letter_log_likelihood(self, features: torch.Tensor) -> torch.Tensor:
        """``log N(f; mean_e, cov_e + R)`` of leg features (..., 4) under every letter, (..., K)."""
        self._check_fitted()
        white = _whiten(features, self._lik_white, self._lik_white_means)
        return self._lik_const - 0.5 * white

    def abnormality_terms(
        self,
        points_xy: Any,
        orders: Any,
        edge_extra_cost: Any = None,
        from_step: int = 0,
    ) -> dict[str, torch.Tensor]:
        """Compute the layers' abnormalities of candidate orders, batched over candidates.

        Parameters
        ----------
        points_xy : array-like of shape (n_nodes, 2)
            Node positions (m); node 0 is the start.
        orders : array-like of int of shape (n_candidates, n_nodes)
            Candidate tours (permutations starting at 0).
        edge_extra_cost : array-like of shape (n_nodes, n_nodes), optional
            Extra leg cost in metres-equivalent (e.g. ``lambda_2 / lambda_1``
            times the expected interference of estimated jammers).
        from_step : int
            Sum the terms from this step on (the belief is still filtered
            over the earlier steps); steps before it are a shared prefix.

        Returns
        -------
        dict of str to Tensor
            ``"letter"``, ``"cost"``, ``"cumulative_cost"`` and ``"total"`` of
            shape (n_candidates,); ``"letter_steps"`` and ``"cost_steps"`` of
            shape (n_candidates, n_nodes); ``"prediction"`` (n_candidates,
            n_nodes, K) the predicted ``pi(l~_t)``, ``"belief"`` the filtered
            letter posterior and ``"diagnostic"`` the ``lambda(l~_t)``.
            ``cumulative_cost`` is ``z_T`` (normalised); the total is
            ``letter + cost + cost_weight_ * z_T``.

        References
        ----------
        Krayani et al., eqs. (12), (15), (16).
        """
        self._check_fitted()
        P = as_points(points_xy)
        tours = as_orders(orders, P.shape[0])
        check_scalar(from_step, "from_step", numbers.Integral, low=0, high=P.shape[0] - 1)
        D, Cm = cost_matrix(P, edge_extra_cost)
        f, c = order_features(P, Cm, mission_scale(D), tours)
        log_lam = self._log_diagnostic(f)
        lam = log_lam.exp()
        pred, belief = letter_forward(self.table_.initial_probs_, self.table_.probs_, lam)
        # symmetric_kl_categorical(pred, lam), in one pass from the logs.
        log_pred = torch.log(pred.clamp_min(EPS))
        letter_steps = ((pred - lam) * (log_pred - log_lam.clamp_min(math.log(EPS)))).sum(-1)
        letter_steps = letter_steps.clamp_min(0.0)
        cost_steps = self._cost_steps(pred, c)
        letter = letter_steps[:, from_step:].sum(-1)
        cost = cost_steps[:, from_step:].sum(-1)
        z = c[:, from_step:].sum(-1)
        return {
            "letter": letter,
            "cost": cost,
            "cumulative_cost": z,
            "total": letter + cost + self.cost_weight_ * z,
            "letter_steps": letter_steps,
            "cost_steps": cost_steps,
            "prediction": pred,
            "belief": belief,
            "diagnostic": lam,
        }

    def _cost_steps(self, pred: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        # Predicted cost distribution: the letter prediction's mixture of cost
        # Gaussians, moment-matched; lambda(c_t) = N(c_t, r^2).
        m = pred @ self.cost_mean_
        v = (pred @ (self.cost_var_ + self.cost_mean_**2) - m**2).clamp_min(1e-12)
        r2 = float(self.observation_cov_[LENGTH, LENGTH])
        if self.cost_divergence == "reverse":
            return 0.5 * (r2 / v + (m - c) ** 2 / v - 1.0 + torch.log(v / r2))
        forward = 0.5 * (v / r2 + (m - c) ** 2 / r2 - 1.0 + torch.log(r2 / v))
        if self.cost_divergence == "forward":
            return forward
        reverse = 0.5 * (r2 / v + (m - c) ** 2 / v - 1.0 + torch.log(v / r2))
        return forward + reverse

    def abnormality(
        self, points_xy: Any, orders: Any, edge_extra_cost: Any = None, from_step: int = 0
    ) -> torch.Tensor:
        """Abnormality ``A(w)`` of candidate orders (lower is more expert-like), (n_candidates,).

        ``A(w) = sum_t symKL(pi(l~_t), lambda(l~_t)) + sum_t KL(pi(c_t) || lambda(c_t))
        + cost_weight_ * z_T``; see :meth:`abnormality_terms` and
        ``docs/design.md``, "Decisions on the paper's loose ends". Vectorised
        over candidates. This replaces the base's per-step
        :meth:`gdbn.GDBN.abnormality` of a raw sequence: a plan is scored as
        a whole, and :meth:`gdbn.GDBN.filter` remains available for the
        per-step particle filter of one tour's legs.

        Parameters
        ----------
        points_xy : array-like of shape (n_nodes, 2)
        orders : array-like of int of shape (n_candidates, n_nodes)
        edge_extra_cost : array-like of shape (n_nodes, n_nodes), optional
        from_step : int

        Returns
        -------
        Tensor of shape (n_candidates,)

        References
        ----------
        Krayani et al., eqs. (15)-(16); the argmin is eq. (17).
        """
        return self.abnormality_terms(points_xy, orders, edge_extra_cost, from_step)["total"]
