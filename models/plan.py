"""Dictionary 1, the plan dictionary: region orders as words of generalized letters.

This module owns :class:`PlanDictionary`, the paper's Dictionary 1 as a
GDBN with four layers (Section III-B): the symbolic plan ``w`` (which region
comes next), the transition ``l~_t = [l_n, e(l_n, l_m)]``, the expected cost
``c_t`` of the leg and the cumulative cost ``z_t`` (eq. 12). It also owns
:class:`PlanGDBN`, the generic-GDBN face of the same vocabulary (letters,
table, per-letter Gaussians), which the framework's Markov jump particle
filter and :func:`gdbn.testing.check_gdbn` run on, and the vectorised edge
features, candidate sampling, 2-opt neighbourhoods and abnormality scoring
(eqs. 15-17) that the online agent uses to choose a region order.

Design, in the terms of the paper.

- Nodes and plans. Node 0 is the start (the UAV start / CBS position),
  nodes ``1..N`` the targets; a plan is a closed tour given as the order of
  its ``M = N + 1`` nodes starting at 0; step ``t`` flies the leg from
  ``order[t]`` to ``order[(t + 1) % M]`` (the last step returns to 0).
- Generalized letters. A region has no identity that carries over to a new
  mission, so the region letter ``l_n`` of ``l~_n = [l_n, e(l_n, l_m)]`` is
  the position in the word and the edge part ``e`` carries the learning:
  every leg is described by four features that mean the same thing on any
  region set (:data:`FEATURE_NAMES`): the rank of the chosen next region's
  leg cost among the unvisited regions, normalised by their number; the
  log-ratio of the leg cost to the cheapest unvisited leg (0 for a
  nearest-neighbour choice); the leg cost normalised by the mission scale
  (the mean nearest-neighbour distance of the mission's nodes, so that
  missions of any size and density compare); and the turn angle in units
  of pi (at step 0 relative to the direction from the start to the nodes'
  centroid). A growing neural gas clusters the expert's legs into edge
  letters; a transition table ``P(e_t | e_{t-1})`` is counted over the
  expert's words. Leg *costs* are horizontal distances (as the expert's
  eq. (7) under H0) plus an optional per-leg extra cost in metres-equivalent
  (``edge_extra_cost``, e.g. ``lambda_2 / lambda_1`` times the expected
  interference of estimated jammers), and the rank, ratio and length
  features are computed from those costs, so a leg through a suspected
  jammer looks like a long detour in every layer.
- Cost layers. ``c_t`` is the normalised leg cost (the third feature), with a
  Gaussian per edge letter; ``z_t = z_{t-1} + c_t`` (eq. 12).
- Abnormality of a candidate order (eqs. 15-16), summed over its steps:
  the prediction ``pi(l~_t) = P(l~_t | l~_{t-1})`` is the table applied to
  the filtered letter belief of the previous step; the diagnostic message
  ``lambda(l~_t)`` (D_B^-n of :func:`gdbn.divergences.diagnostic_message`) comes
  from the candidate's own leg features; the letter term is their symmetric
  KL (DESIGN.md, "discrete abnormality"). The cost term compares the
  predicted cost distribution ``pi(c_t)`` (the letter prediction's mixture
  of per-letter cost Gaussians, moment-matched) with the observation
  ``lambda(c_t) = N(c_t, r^2)`` (``r^2`` the ``R`` of the length feature). By
  default it is ``KL(lambda(c_t) || pi(c_t))``, the surprise of the observed
  cost, rather than the paper's ``KL(pi || lambda)`` of eq. (16): with an
  almost exact observation the paper's direction is dominated by
  ``var(pi) / r^2``, the spread of the prediction, which is the same for
  every candidate sharing a letter prediction, and on held-out missions it
  ranked tours by length far worse (``cost_divergence`` selects either, or
  their sum). The cumulative-cost term compares ``z_T`` with the reference
  distribution of the cumulative cost, taken as the maximum-entropy (Boltzmann) reference
  ``pi(z_ref) proportional to exp(-beta z)`` of an expert that minimises cost
  (eq. 5): against the observed ``lambda(z_T) = delta(z - z_T)`` its KL is
  ``beta z_T`` up to a constant that is the same for every candidate. The
  letter and cost terms say "unlike the expert", the cumulative term
  "dearer than needed"; ``beta`` (``cost_weight_``) is calibrated at fit time
  as the smallest weight at which the expert's own tour is the least
  abnormal of its 2-opt and relocation neighbourhood in a fraction
  ``cost_quantile`` of the training missions, which is what makes the argmin
  of eq. (17) prefer short, expert-like tours.
- Generation (the Pyro model). With a region set, each step samples an edge
  letter from the table, then the next region among the unvisited ones
  with probability proportional to ``N(f(cur -> region); mean_e, cov_e + R)``
  raised to ``1 / temperature`` (the unvisited region whose leg features
  best match the letter, softly; ``temperature=0`` takes the best match),
  then observes the leg's cost under the letter's cost Gaussian and adds it
  to ``z_t``. Without a region set the model generates letters and costs
  only.

References
----------
Krayani et al., Section III-A/B (Dictionary 1, eq. 12) and Section III-C
(eqs. 15-17, numbered as in DESIGN.md); B. D. Ziebart et al., "Maximum
entropy inverse reinforcement learning", AAAI 2008 (the Boltzmann reference).
"""

from __future__ import annotations

import contextlib
import math
import numbers
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import pyro
import pyro.distributions as dist
import torch

import gdbn
from gdbn._checks import check_is_fitted, check_option, check_scalar
from gdbn.base import GDBN
from gdbn.transitions import TransitionTable

__all__ = [
    "FEATURE_NAMES",
    "EdgeFeatures",
    "PlanDictionary",
    "PlanGDBN",
    "PlanSelection",
    "edge_features",
    "expert_plans",
    "two_opt_neighbours",
]

#: Names of the leg features, in column order (all dimensionless).
FEATURE_NAMES = ("rank", "log_detour", "length", "turn")
_LENGTH = FEATURE_NAMES.index("length")
_DTYPE = torch.float64
_EPS = 1e-12
_STATE_SCHEMA = 1


# --------------------------------------------------------------------------- features


class EdgeFeatures(NamedTuple):
    """Leg features of a batch of candidate orders.

    Attributes
    ----------
    features : Tensor of shape (n_candidates, M, 4)
        :data:`FEATURE_NAMES` of every step's leg.
    cost : Tensor of shape (n_candidates, M)
        Normalised leg cost ``c_t`` (equal to the ``length`` feature).
    scale_m : float
        The mission scale (mean nearest-neighbour distance of the nodes, m).
    """

    features: torch.Tensor
    cost: torch.Tensor
    scale_m: float


def _as_points(points_xy: Any) -> torch.Tensor:
    P = torch.as_tensor(points_xy, dtype=_DTYPE)
    if P.dim() != 2 or P.shape[1] != 2 or P.shape[0] < 2:
        raise ValueError(
            f"points_xy must have shape (n_nodes, 2) with n_nodes >= 2 (node 0 = the start); "
            f"got {tuple(P.shape)}"
        )
    if not torch.isfinite(P).all():
        raise ValueError("points_xy must be finite; got NaN or infinite coordinates")
    return P


def _as_orders(orders: Any, n_nodes: int) -> torch.Tensor:
    tours = torch.as_tensor(orders)
    if tours.dtype.is_floating_point or tours.dtype == torch.bool:
        raise TypeError(f"orders must hold integer node ids; got dtype {tours.dtype}")
    tours = tours.to(torch.int64)
    if tours.dim() == 1:
        tours = tours.unsqueeze(0)
    if tours.dim() != 2 or tours.shape[1] != n_nodes:
        raise ValueError(
            f"orders must have shape (n_candidates, {n_nodes}) (every node once, starting at 0); "
            f"got {tuple(tours.shape)}"
        )
    if (tours[:, 0] != 0).any():
        raise ValueError(
            "orders must start at node 0 (the start); got first nodes "
            f"{tours[:, 0].unique().tolist()}"
        )
    sorted_ = tours.sort(-1).values
    if not torch.equal(sorted_, torch.arange(n_nodes).expand_as(tours)):
        bad = int((sorted_ != torch.arange(n_nodes)).any(-1).nonzero()[0, 0])
        raise ValueError(
            f"orders must be permutations of range({n_nodes}); row {bad} is {tours[bad].tolist()}"
        )
    return tours


def _cost_matrix(P: torch.Tensor, edge_extra_cost: Any) -> tuple[torch.Tensor, torch.Tensor]:
    D = torch.cdist(P, P)
    n = P.shape[0]
    if edge_extra_cost is None:
        return D, D
    extra = torch.as_tensor(edge_extra_cost, dtype=_DTYPE)
    if extra.shape != (n, n):
        raise ValueError(
            f"edge_extra_cost must have shape ({n}, {n}) (metres-equivalent per leg); got "
            f"{tuple(extra.shape)}"
        )
    if not torch.isfinite(extra).all() or (extra < 0).any():
        raise ValueError("edge_extra_cost must be finite and non-negative (metres-equivalent)")
    return D, D + extra


def _mission_scale(D: torch.Tensor) -> torch.Tensor:
    # Mean nearest-neighbour distance: a length unit that transfers across
    # missions of any size and density (about half the typical leg).
    n = D.shape[0]
    off = D + torch.diag(torch.full((n,), math.inf, dtype=D.dtype))
    scale = off.min(-1).values.mean()
    return scale.clamp_min(1e-9)


def _turn(v_in: torch.Tensor, v_out: torch.Tensor) -> torch.Tensor:
    # Angle between two headings in units of pi; a zero vector counts as a right angle.
    dot = (v_in * v_out).sum(-1)
    norm = v_in.norm(dim=-1) * v_out.norm(dim=-1)
    cos = torch.where(norm > 0, dot / norm.clamp_min(1e-300), torch.zeros_like(dot))
    return torch.arccos(cos.clamp(-1.0, 1.0)) / math.pi


def _feature_block(
    leg: torch.Tensor,
    others: torch.Tensor,
    unvisited: torch.Tensor,
    n_left: torch.Tensor,
    scale: torch.Tensor,
    turn: torch.Tensor,
) -> torch.Tensor:
    """Stack the four features of legs ``leg`` (...,) given the unvisited costs (..., n)."""
    rank = ((others < leg.unsqueeze(-1)) & unvisited).sum(-1).to(_DTYPE)
    rank = rank / (n_left - 1).clamp_min(1).to(_DTYPE)
    cheapest = torch.where(unvisited, others, torch.full_like(others, math.inf)).min(-1).values
    cheapest = torch.where(torch.isfinite(cheapest), cheapest, leg)
    eps = 1e-9 * scale
    detour = torch.log((leg + eps) / (cheapest + eps)).clamp_min(0.0)
    return torch.stack([rank, detour, leg / scale, turn], dim=-1)


def edge_features(points_xy: Any, orders: Any, edge_extra_cost: Any = None) -> EdgeFeatures:
    """Leg features and normalised costs of candidate orders, batched.

    Parameters
    ----------
    points_xy : array-like of shape (n_nodes, 2)
        Node positions in metres; node 0 is the start.
    orders : array-like of int of shape (n_candidates, n_nodes) or (n_nodes,)
        Closed tours: permutations of ``range(n_nodes)`` starting at 0.
    edge_extra_cost : array-like of shape (n_nodes, n_nodes), optional
        Extra leg cost in metres-equivalent, added to the horizontal distance.

    Returns
    -------
    EdgeFeatures
        ``features`` (n_candidates, n_nodes, 4), ``cost`` (n_candidates, n_nodes).

    References
    ----------
    Krayani et al., Dictionary 1: the edge part ``e(l_n, l_m)`` of the
    generalized letter and the leg cost ``c(l_i, l_{i+1})`` of eq. (12).
    """
    P = _as_points(points_xy)
    tours = _as_orders(orders, P.shape[0])
    D, Cm = _cost_matrix(P, edge_extra_cost)
    scale = _mission_scale(D)
    f, c = _order_features(P, Cm, scale, tours)
    return EdgeFeatures(f, c, float(scale))


def _order_features(
    P: torch.Tensor, Cm: torch.Tensor, scale: torch.Tensor, tours: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    n_cand, M = tours.shape
    n = Cm.shape[0]
    nxt = torch.roll(tours, -1, dims=1)
    # Flat index_select: much cheaper than two-tensor advanced indexing.
    flat = Cm.reshape(-1)
    leg = flat.index_select(0, (tours * n + nxt).reshape(-1)).view(n_cand, M)
    # others[c, t, s]: cost from the step-t node to the node at position s.
    pairs = tours.unsqueeze(-1) * n + tours.unsqueeze(-2)
    others = flat.index_select(0, pairs.reshape(-1)).view(n_cand, M, M)
    pos = torch.arange(M)
    unvisited = (pos.unsqueeze(0) > pos.unsqueeze(1)).expand(n_cand, M, M)
    n_left = (M - 1 - pos).expand(n_cand, M)
    X = P[tours]
    v_out = P[nxt] - X
    v_in = torch.cat([(P.mean(0) - X[:, 0]).unsqueeze(1), X[:, 1:] - X[:, :-1]], dim=1)
    f = _feature_block(leg, others, unvisited, n_left, scale, _turn(v_in, v_out))
    return f, f[..., _LENGTH]


def two_opt_neighbours(
    order: Any, k: int | None = None, *, fixed: int = 1, relocations: bool = False, seed: int = 0
) -> torch.Tensor:
    """2-opt neighbours of a closed tour (segment reversals), optionally with relocations.

    Parameters
    ----------
    order : array-like of int of shape (M,)
        A tour starting at 0.
    k : int, optional
        Keep a seeded random subset of at most ``k`` neighbours (all if omitted).
    fixed : int
        Positions ``0 .. fixed - 1`` are kept (1 keeps the start; ``len(prefix)``
        preserves an already-flown prefix).
    relocations : bool
        Also move every single free node to every other free position (Or-opt
        moves of one node).
    seed : int
        Seed of the subset.

    Returns
    -------
    LongTensor of shape (n_neighbours, M)
        Distinct from ``order``; at most ``(M - fixed)(M - fixed - 1) / 2`` reversals
        (plus ``(M - fixed)(M - fixed - 1)`` relocations).
    """
    o = torch.as_tensor(order).to(torch.int64).reshape(-1)
    M = o.shape[0]
    check_scalar(fixed, "fixed", numbers.Integral, low=1, high=max(M, 1))
    q = torch.arange(M)
    free = torch.arange(fixed, M)
    # Reversal of positions i..j: new[q] = o[i + j - q] inside the segment.
    i, j = torch.triu_indices(len(free), len(free), offset=1)
    i, j = free[i].unsqueeze(-1), free[j].unsqueeze(-1)
    out = [torch.where((q >= i) & (q <= j), i + j - q, q)]
    if relocations:
        # Move the node at position i to position p, shifting the ones between.
        i, p = torch.meshgrid(free, free, indexing="ij")
        keep = i != p
        i, p = i[keep].unsqueeze(-1), p[keep].unsqueeze(-1)
        shift = torch.where(p < i, ((q > p) & (q <= i)).long() * -1, ((q >= i) & (q < p)).long())
        out.append(torch.where(q == p, i, q + shift))
    index = torch.cat(out)
    if index.shape[0] == 0:
        return o.new_empty((0, M))
    nb = torch.unique(o.index_select(0, index.reshape(-1)).reshape(index.shape), dim=0)
    nb = nb[(nb != o).any(-1)]
    if k is not None:
        check_scalar(k, "k", numbers.Integral, low=0)
        if k < nb.shape[0]:
            g = torch.Generator().manual_seed(int(seed))
            nb = nb[torch.randperm(nb.shape[0], generator=g)[:k].sort().values]
    return nb


# ------------------------------------------------------------------------ the GDBN face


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
        out = torch.full((M, len(FEATURE_NAMES)), math.nan, dtype=_DTYPE)
        idx = valid.nonzero().squeeze(-1)
        if idx.numel() < 2:
            return out
        P = pts[idx]
        D = torch.cdist(P, P)
        f, _ = _order_features(P, D, _mission_scale(D), torch.arange(idx.numel()).unsqueeze(0))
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
            self.vocabulary_nodes_ = torch.as_tensor(self.vocabulary_.nodes_, dtype=_DTYPE)
            self.feature_weights_ = torch.as_tensor(self.vocabulary_.feature_weights_, dtype=_DTYPE)
        else:
            self.vocabulary_nodes_ = self.letter_means_.clone()
            self.feature_weights_ = 1.0 / self.initial_cov_.diagonal().clamp_min(1e-12)
        self.vocabulary_ = None  # the stored prototypes and weights are the vocabulary
        # Legs are exchangeable given their letter: x_t ~ N(mean_S, Q).
        self.transition_matrix_ = torch.zeros(d, d, dtype=_DTYPE)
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
        return _nearest_letter(f, self.vocabulary_nodes_, self.feature_weights_)


def _half_logdet(cov: torch.Tensor) -> torch.Tensor:
    return torch.log(torch.diagonal(torch.linalg.cholesky(cov), dim1=-2, dim2=-1)).sum(-1)


def _nearest_letter(f: torch.Tensor, nodes: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    d2 = ((f.unsqueeze(-2) - nodes) ** 2 * weights).sum(-1)
    return d2.argmin(-1)


# ------------------------------------------------------------------------ data access


def expert_plans(dataset: Any, mission_ids: Any = None) -> list[tuple[np.ndarray, np.ndarray]]:
    """Read the expert's H0 plans of a dataset as (points, order) pairs.

    Only the nodes of the flown order are kept (targets that appear later
    are not part of the expert's tour) and renumbered in their original
    order, so ``order`` is a permutation of ``range(M)`` starting at 0.

    Parameters
    ----------
    dataset : gdbn.datasets.storage.Dataset
    mission_ids : iterable of int, optional
        Subset of missions (e.g. a train split), in dataset order.

    Returns
    -------
    list of (ndarray of shape (M, 2), ndarray of int64 of shape (M,))
    """
    cols = ["mission_id", "start_x", "start_y", "targets_x", "targets_y", "h0_order"]
    table = dataset.missions(columns=cols)
    ids = table.column("mission_id").to_numpy()
    rows = np.arange(len(ids))
    if mission_ids is not None:
        wanted = np.asarray(list(mission_ids), dtype=np.int64)
        missing = np.setdiff1d(wanted, ids)
        if missing.size:
            raise ValueError(
                f"mission_ids must be missions of the dataset; got unknown ids "
                f"{missing[:10].tolist()}"
            )
        rows = rows[np.isin(ids, wanted)]
    sx = table.column("start_x").to_numpy()
    sy = table.column("start_y").to_numpy()
    tx = table.column("targets_x").to_pylist()
    ty = table.column("targets_y").to_pylist()
    orders = table.column("h0_order").to_pylist()
    out = []
    for r in rows:
        nodes = np.column_stack([np.r_[sx[r], tx[r]], np.r_[sy[r], ty[r]]]).astype(np.float64)
        order = np.asarray(orders[r], dtype=np.int64)
        if len(order) < 2:
            continue
        live = np.sort(order)
        relabel = np.full(len(nodes), -1, dtype=np.int64)
        relabel[live] = np.arange(len(live))
        out.append((nodes[live], relabel[order]))
    return out


# ------------------------------------------------------------------- the dictionary


@dataclass
class PlanSelection:
    """The outcome of :meth:`PlanDictionary.select_plan`.

    Attributes
    ----------
    order : LongTensor of shape (M,)
        The chosen plan ``w*`` (eq. 17).
    abnormality : float
        Its ``A(w*)``.
    candidates : LongTensor of shape (n_candidates, M)
        The last candidate set scored on the way to ``order``: ``W_t``, or the
        final neighbourhood of the descent.
    scores : Tensor of shape (n_candidates,)
        ``A`` of every candidate.
    n_scored : int
        Candidates scored in total (over all improvement rounds).
    """

    order: torch.Tensor
    abnormality: float
    candidates: torch.Tensor
    scores: torch.Tensor
    n_scored: int


class PlanDictionary:
    """Dictionary 1: a GDBN over region orders with cost layers, and its abnormality.

    Parameters
    ----------
    max_letters : int
        Largest number of edge letters (growing neural gas nodes).
    concentration : float
        Dirichlet prior of the edge-letter transition table.
    observation_noise : float
        Observation noise ``R`` of the leg features and of ``lambda(c_t)``, as a
        fraction of each feature's variance.
    diagnostic_power : float
        ``n`` of the diagnostic message ``lambda proportional to D_B^-n``.
    cost_divergence : {"reverse", "forward", "symmetric"}
        Direction of the cost-layer KL between the predicted ``pi(c_t)`` and
        the observed ``lambda(c_t)``: ``"reverse"`` is ``KL(lambda || pi)``,
        the surprise of the observed cost (default; see the module docstring),
        ``"forward"`` the paper's ``KL(pi || lambda)``, ``"symmetric"`` their sum.
    cost_weight : float or "auto"
        ``beta`` of the cumulative-cost term (per unit of normalised cost);
        ``"auto"`` calibrates it on the training missions.
    cost_quantile : float
        Fraction of training missions in which the calibrated ``beta`` makes
        the expert's tour the least abnormal in its neighbourhood.
    max_missions : int, optional
        Fit on at most this many missions (a seeded subset).
    max_calibration_missions : int
        Missions used to calibrate ``beta`` (a seeded subset).
    temperature : float
        Default softness of the letter-to-region choice in :meth:`model`.
    random_state : int
        Seed of the vocabulary and of the subsets.

    Attributes
    ----------
    gdbn_ : PlanGDBN
        Edge letters, table ``table_``, letter Gaussians, ``R``.
    n_letters_ : int
        ``K``.
    cost_mean_, cost_var_ : Tensor of shape (K,)
        Gaussian of the normalised leg cost ``c_t`` per edge letter (the
        variance includes the observation noise ``r^2``).
    cost_weight_ : float
        ``beta`` of the cumulative-cost term.
    reference_cost_ : tuple of float
        Mean and standard deviation of the expert's cumulative normalised
        cost ``z_T`` in training (eq. 12), for reference.
    n_missions_ : int
        Training missions used.
    calibration_ : dict
        How ``beta`` was chosen.

    References
    ----------
    Krayani et al., Section III-A/B (Dictionary 1, eq. 12), eqs. (15)-(17).
    """

    def __init__(
        self,
        max_letters: int = 12,
        concentration: float = 1.0,
        observation_noise: float = 0.05,
        diagnostic_power: float = 3.0,
        cost_divergence: str = "reverse",
        cost_weight: float | str = "auto",
        cost_quantile: float = 0.9,
        max_missions: int | None = None,
        max_calibration_missions: int = 300,
        temperature: float = 1.0,
        random_state: int = 0,
    ):
        self.max_letters = max_letters
        self.concentration = concentration
        self.observation_noise = observation_noise
        self.diagnostic_power = diagnostic_power
        self.cost_divergence = cost_divergence
        self.cost_weight = cost_weight
        self.cost_quantile = cost_quantile
        self.max_missions = max_missions
        self.max_calibration_missions = max_calibration_missions
        self.temperature = temperature
        self.random_state = random_state

    # ------------------------------------------------------------------ fitting

    def _validate_params(self) -> None:
        check_scalar(self.max_letters, "max_letters", numbers.Integral, low=2)
        check_scalar(self.concentration, "concentration", numbers.Real, low=0.0)
        check_scalar(
            self.observation_noise, "observation_noise", numbers.Real, low=0.0, include_low=False
        )
        check_scalar(
            self.diagnostic_power, "diagnostic_power", numbers.Real, low=0.0, include_low=False
        )
        check_option(self.cost_divergence, "cost_divergence", ("reverse", "forward", "symmetric"))
        if isinstance(self.cost_weight, str):
            check_option(self.cost_weight, "cost_weight", ("auto",))
        else:
            check_scalar(self.cost_weight, "cost_weight", numbers.Real, low=0.0)
        check_scalar(self.cost_quantile, "cost_quantile", numbers.Real, low=0.0, high=1.0)
        if self.max_missions is not None:
            check_scalar(self.max_missions, "max_missions", numbers.Integral, low=1)
        check_scalar(
            self.max_calibration_missions, "max_calibration_missions", numbers.Integral, low=1
        )
        check_scalar(self.temperature, "temperature", numbers.Real, low=0.0)
        check_scalar(self.random_state, "random_state", numbers.Integral, low=0)

    def fit_dataset(self, dataset: Any, mission_ids: Any = None) -> PlanDictionary:
        """Fit on the expert's H0 orders of a demonstration dataset.

        Reads only the ``missions`` table's start, targets and ``h0_order``
        columns.

        Parameters
        ----------
        dataset : gdbn.datasets.storage.Dataset
        mission_ids : iterable of int, optional
            Training subset.

        Returns
        -------
        PlanDictionary
            ``self``, fitted.
        """
        plans = expert_plans(dataset, mission_ids)
        if not plans:
            raise ValueError("dataset: no mission with a flown order to fit the plan dictionary")
        return self.fit([p for p, _ in plans], [o for _, o in plans])

    def fit(self, points: list[Any], orders: list[Any]) -> PlanDictionary:
        """Fit on expert plans given as node positions and orders.

        Parameters
        ----------
        points : list of array-like of shape (M_k, 2)
            Node positions of each mission (node 0 the start).
        orders : list of array-like of int of shape (M_k,)
            The expert's order of each mission (permutations starting at 0).

        Returns
        -------
        PlanDictionary
            ``self``, fitted.
        """
        self._validate_params()
        if len(points) != len(orders) or not len(points):
            raise ValueError(
                f"points and orders must be non-empty lists of equal length; got {len(points)} "
                f"and {len(orders)}"
            )
        plans = [
            (_as_points(p), _as_orders(o, len(p))[0]) for p, o in zip(points, orders, strict=True)
        ]
        if self.max_missions is not None and len(plans) > self.max_missions:
            g = torch.Generator().manual_seed(int(self.random_state))
            keep = torch.randperm(len(plans), generator=g)[: self.max_missions].sort().values
            plans = [plans[i] for i in keep.tolist()]
        sequences = [P[o].numpy() for P, o in plans]
        self.gdbn_ = PlanGDBN(
            max_letters=self.max_letters,
            observation_noise=self.observation_noise,
            concentration=self.concentration,
            random_state=self.random_state,
        ).fit(sequences)
        g = self.gdbn_
        feats = torch.cat([g.letter_features(s) for s in sequences])
        labels = _nearest_letter(feats, g.vocabulary_nodes_, g.feature_weights_)
        K = g.n_letters_
        cost = feats[:, _LENGTH]
        n = torch.bincount(labels, minlength=K).to(_DTYPE)
        mean = torch.zeros(K, dtype=_DTYPE).index_add_(0, labels, cost) / n.clamp_min(1)
        mean = torch.where(n > 0, mean, cost.mean())
        sq = torch.zeros(K, dtype=_DTYPE).index_add_(0, labels, (cost - mean[labels]) ** 2)
        pooled = float(((cost - mean[labels]) ** 2).mean())
        var = torch.where(n >= 2, sq / n.clamp_min(1), torch.full_like(mean, pooled))
        self.n_letters_ = K
        self.cost_mean_ = mean
        self.cost_var_ = var + float(g.observation_cov_[_LENGTH, _LENGTH])
        totals = torch.stack(
            [f[:, _LENGTH].sum() for f in feats.split([len(s) for s in sequences])]
        )
        self.reference_cost_ = (
            float(totals.mean()),
            float(totals.std()) if len(totals) > 1 else 0.0,
        )
        self.n_missions_ = len(plans)
        self._prepare()
        self.cost_weight_ = 0.0  # the calibration scores the letter and cost terms only
        if isinstance(self.cost_weight, str):
            self.cost_weight_, self.calibration_ = self._calibrate(plans)
        else:
            self.cost_weight_ = float(self.cost_weight)
            self.calibration_ = {"method": "given", "cost_weight": self.cost_weight_}
        return self

    def _calibrate(self, plans: list[tuple[torch.Tensor, torch.Tensor]]) -> tuple[float, dict]:
        # For a mission, the expert's tour is the least abnormal of its
        # neighbourhood once beta * (z_k - z_0) > D_0 - D_k for every neighbour
        # k that costs more (D = letter + cost terms). Neighbours that cost
        # no more (the reversed tour) cannot be beaten by beta and are left out.
        if len(plans) > self.max_calibration_missions:
            g = torch.Generator().manual_seed(int(self.random_state) + 1)
            keep = torch.randperm(len(plans), generator=g)[: self.max_calibration_missions]
            plans = [plans[i] for i in keep.sort().values.tolist()]
        needed = []
        for P, o in plans:
            if o.shape[0] < 4:
                continue
            cands = torch.cat([o.unsqueeze(0), two_opt_neighbours(o, relocations=True)])
            terms = self.abnormality_terms(P, cands)
            d = terms["letter"] + terms["cost"]
            z = terms["cumulative_cost"]
            dearer = z > z[0] + 1e-9 * z[0].abs().clamp_min(1.0)
            if not dearer[1:].any():
                needed.append(0.0)
                continue
            ratio = (d[0] - d[1:]) / (z[1:] - z[0])
            needed.append(float(ratio[dearer[1:]].clamp_min(0.0).max()))
        if not needed:
            return 1.0, {"method": "default", "cost_weight": 1.0, "missions": 0}
        values = torch.tensor(needed, dtype=_DTYPE)
        beta = float(torch.quantile(values, float(self.cost_quantile)))
        info = {
            "method": "quantile",
            "cost_quantile": float(self.cost_quantile),
            "missions": len(needed),
            "cost_weight": beta,
            "median_needed": float(values.median()),
            "fraction_zero": float((values == 0).double().mean()),
        }
        return beta, info

    def _prepare(self) -> None:
        # Precompute the diagnostic message's Bhattacharyya pieces: R and the
        # letter covariances are fixed, so D_B(f, k) = |W_k (f - mean_k)|^2 / 8
        # + const_k with W_k the inverse Cholesky factor of (R + cov_k) / 2.
        g = self.gdbn_
        R = g.observation_cov_
        S = 0.5 * (R + g.letter_covs_)
        L = torch.linalg.cholesky(S)
        eye = torch.eye(S.shape[-1], dtype=_DTYPE).expand_as(S)
        self._white = torch.linalg.solve_triangular(L, eye, upper=False)
        self._db_const = _half_logdet(S) - 0.5 * (_half_logdet(R) + _half_logdet(g.letter_covs_))
        Lg = torch.linalg.cholesky(g.letter_covs_ + R)
        self._lik_white = torch.linalg.solve_triangular(Lg, eye, upper=False)
        means = g.letter_means_.unsqueeze(-1)
        self._white_means = (self._white @ means).squeeze(-1)
        self._lik_white_means = (self._lik_white @ means).squeeze(-1)
        self._lik_const = -torch.log(torch.diagonal(Lg, dim1=-2, dim2=-1)).sum(-1) - 0.5 * (
            S.shape[-1] * math.log(2 * math.pi)
        )
        self._log_probs = torch.log(g.table_.probs_)
        self._log_initial = torch.log(g.table_.initial_probs_)

    def _check_fitted(self) -> None:
        check_is_fitted(self, ("gdbn_", "cost_mean_", "cost_var_", "cost_weight_"))

    # ------------------------------------------------------------ scoring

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
        white = self._whiten(features, self._white, self._white_means)
        db = (0.125 * white + self._db_const).clamp_min(_EPS)
        logits = -float(self.diagnostic_power) * torch.log(db)
        return logits - torch.logsumexp(logits, -1, keepdim=True)

    def letter_log_likelihood(self, features: torch.Tensor) -> torch.Tensor:
        """``log N(f; mean_e, cov_e + R)`` of leg features under every letter, (..., K)."""
        self._check_fitted()
        white = self._whiten(features, self._lik_white, self._lik_white_means)
        return self._lik_const - 0.5 * white

    @staticmethod
    def _whiten(features: torch.Tensor, W: torch.Tensor, Wm: torch.Tensor) -> torch.Tensor:
        # |W_k (f - mean_k)|^2 for every letter k as one matmul (..., d) @ (d, d K),
        # laid out (..., d, K) so that the sum over d runs along contiguous K.
        K, d = Wm.shape
        flat = features.reshape(-1, d) @ W.permute(2, 1, 0).reshape(d, d * K)
        white = flat.reshape(-1, d, K) - Wm.T
        return (white * white).sum(-2).reshape(features.shape[:-1] + (K,))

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
            n_nodes, K) the predicted ``pi(l~_t)`` and ``"diagnostic"`` the
            ``lambda(l~_t)``. ``cumulative_cost`` is ``z_T`` (normalised); the
            total is ``letter + cost + cost_weight_ * z_T``.

        References
        ----------
        Krayani et al., eqs. (12), (15), (16).
        """
        self._check_fitted()
        P = _as_points(points_xy)
        tours = _as_orders(orders, P.shape[0])
        check_scalar(from_step, "from_step", numbers.Integral, low=0, high=P.shape[0] - 1)
        D, Cm = _cost_matrix(P, edge_extra_cost)
        f, c = _order_features(P, Cm, _mission_scale(D), tours)
        log_lam = self._log_diagnostic(f)
        lam = log_lam.exp()
        n_cand, M = tours.shape
        probs = self.gdbn_.table_.probs_
        pi = self.gdbn_.table_.initial_probs_.expand(n_cand, -1)
        preds = []
        belief = pi
        for t in range(M):
            if t > 0:
                pi = belief @ probs
            preds.append(pi)
            belief = pi * lam[:, t]
            belief = belief / belief.sum(-1, keepdim=True).clamp_min(1e-300)
        pred = torch.stack(preds, 1)
        # symmetric_kl_categorical(pred, lam), in one pass from the logs.
        log_floor = math.log(_EPS)
        log_pred = torch.log(pred.clamp_min(_EPS))
        letter_steps = ((pred - lam) * (log_pred - log_lam.clamp_min(log_floor))).sum(-1)
        letter_steps = letter_steps.clamp_min(0.0)
        # Predicted cost distribution: the letter prediction's mixture of cost
        # Gaussians, moment-matched; lambda(c_t) = N(c_t, r^2).
        m = pred @ self.cost_mean_
        v = (pred @ (self.cost_var_ + self.cost_mean_**2) - m**2).clamp_min(1e-12)
        r2 = float(self.gdbn_.observation_cov_[_LENGTH, _LENGTH])
        forward = 0.5 * (v / r2 + (m - c) ** 2 / r2 - 1.0 + torch.log(r2 / v))
        reverse = 0.5 * (r2 / v + (m - c) ** 2 / v - 1.0 + torch.log(v / r2))
        cost_steps = {"reverse": reverse, "forward": forward, "symmetric": forward + reverse}[
            self.cost_divergence
        ]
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
            "diagnostic": lam,
        }

    def abnormality(
        self, points_xy: Any, orders: Any, edge_extra_cost: Any = None, from_step: int = 0
    ) -> torch.Tensor:
        """Abnormality ``A(w)`` of candidate orders (lower is more expert-like), (n_candidates,).

        ``A(w) = sum_t symKL(pi(l~_t), lambda(l~_t)) + sum_t KL(pi(c_t) || lambda(c_t))
        + cost_weight_ * z_T``; see :meth:`abnormality_terms` and the module
        docstring. Vectorised over candidates.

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

    # ---------------------------------------------------------- generation

    def model(
        self,
        points_xy: Any = None,
        n_steps: int | None = None,
        n_samples: int | None = None,
        prefix: Any = None,
        edge_extra_cost: Any = None,
        temperature: float | None = None,
    ) -> torch.Tensor | None:
        """Run the Pyro generative model of Dictionary 1.

        Sites, for ``t`` in ``0 .. T - 1``, with batch ``()`` or
        ``(n_samples,)`` (plate ``"plans"``, dim -1):

        - ``edge_letter_t``: LongTensor of shape batch, the edge letter of
          the generalized letter ``l~_t`` (``P(e_0)`` then ``P(e_t | e_{t-1})``);
        - ``region_t`` (only with ``points_xy``): LongTensor of shape batch,
          the node flown to at step ``t`` (``T - 1``: always 0, the return);
        - ``cost_t``: Tensor of shape batch, the normalised leg cost
          ``c_t ~ N(cost_mean_[e_t], cost_var_[e_t])``, observed (the cost
          of the chosen leg) when ``points_xy`` is given;
        - ``cumulative_cost_t``: deterministic, shape batch,
          ``z_t = z_{t-1} + c_t`` (eq. 12).

        Parameters
        ----------
        points_xy : array-like of shape (n_nodes, 2), optional
            A region set; without it only letters and costs are generated.
        n_steps : int, optional
            ``T`` without ``points_xy`` (required then); with it ``T = n_nodes``.
        n_samples : int, optional
            Plans drawn in parallel.
        prefix : array-like of int of shape (p,), optional
            An already-flown prefix starting at 0: ``region_t`` for
            ``t < p - 1`` is observed, and so is its edge letter (the most
            probable letter of that leg given the previous one).
        edge_extra_cost : array-like of shape (n_nodes, n_nodes), optional
            Extra leg cost (metres-equivalent).
        temperature : float, optional
            Softness of the letter-to-region choice (default ``self.temperature``;
            0 picks the best-matching region).

        Returns
        -------
        LongTensor of shape batch + (n_nodes,) or None
            The sampled orders (starting at 0) when ``points_xy`` is given.

        References
        ----------
        Krayani et al., Section III-B (the four layers of Dictionary 1, eq. 12).
        """
        self._check_fitted()
        plate = (
            contextlib.nullcontext()
            if n_samples is None
            else pyro.plate(
                "plans", check_scalar(n_samples, "n_samples", numbers.Integral, low=1), dim=-1
            )
        )
        batch = () if n_samples is None else (n_samples,)
        if points_xy is None:
            if n_steps is None:
                raise ValueError("n_steps must be given when points_xy is not; got None")
            check_scalar(n_steps, "n_steps", numbers.Integral, low=1)
            with plate:
                self._letters_and_costs(n_steps, batch)
            return None
        tau = self.temperature if temperature is None else temperature
        check_scalar(tau, "temperature", numbers.Real, low=0.0)
        P = _as_points(points_xy)
        if n_steps is not None and n_steps != P.shape[0]:
            raise ValueError(
                f"n_steps must equal n_nodes={P.shape[0]} when points_xy is given; got {n_steps}"
            )
        with plate:
            return self._plans(P, batch, prefix, edge_extra_cost, float(tau))

    def _letters_and_costs(self, n_steps: int, batch: tuple[int, ...]) -> None:
        table = self.gdbn_.table_
        z = torch.zeros(batch, dtype=_DTYPE)
        e = None
        for t in range(n_steps):
            probs = table.initial_probs_.expand(batch + (-1,)) if e is None else table.probs_[e]
            e = pyro.sample(f"edge_letter_{t}", dist.Categorical(probs=probs))
            c = pyro.sample(f"cost_{t}", dist.Normal(self.cost_mean_[e], self.cost_var_[e].sqrt()))
            z = pyro.deterministic(f"cumulative_cost_{t}", z + c)

    def _plans(
        self,
        P: torch.Tensor,
        batch: tuple[int, ...],
        prefix: Any,
        edge_extra_cost: Any,
        tau: float,
    ) -> torch.Tensor:
        table = self.gdbn_.table_
        n = P.shape[0]
        D, Cm = _cost_matrix(P, edge_extra_cost)
        scale = _mission_scale(D)
        flown = self._check_prefix(prefix, n)
        B = batch if batch else (1,)
        unvisited = torch.ones(B + (n,), dtype=torch.bool)
        unvisited[..., 0] = False
        cur = torch.zeros(B, dtype=torch.int64)
        v_in = (P.mean(0) - P[0]).expand(B + (2,))
        z = torch.zeros(B, dtype=_DTYPE)
        e = None
        order = [cur]
        for t in range(n):
            last = t == n - 1
            legs = Cm[cur]  # (B, n) cost from the current node to every node
            n_left = unvisited.sum(-1)
            if last:  # the only leg left returns to the start
                options = torch.zeros(B + (n,), dtype=torch.bool)
                options[..., 0] = True
            else:
                options = unvisited
            turn = _turn(v_in.unsqueeze(-2), P - P[cur].unsqueeze(-2))
            f = _feature_block(
                legs,
                legs.unsqueeze(-2).expand(B + (n, n)),
                unvisited.unsqueeze(-2),
                n_left.unsqueeze(-1),
                scale,
                turn,
            )  # (B, n, 4): features of the leg to every node
            loglik = self.letter_log_likelihood(f)  # (B, n, K)
            probs = table.initial_probs_.expand(B + (-1,)) if e is None else table.probs_[e]
            nxt_obs = e_obs = None
            if t < len(flown) - 1:
                # A flown leg: its region is observed, and so is its letter
                # (the most probable one given the previous letter).
                nxt_obs = torch.full(B, int(flown[t + 1]), dtype=torch.int64)
                lik = loglik.gather(-2, nxt_obs.view(B + (1, 1)).expand(B + (1, loglik.shape[-1])))
                e_obs = (torch.log(probs) + lik.squeeze(-2)).argmax(-1)
            e = pyro.sample(
                f"edge_letter_{t}",
                dist.Categorical(probs=self._b(probs, batch)),
                obs=None if e_obs is None else self._b(e_obs, batch),
            ).reshape(B)
            match = loglik.gather(-1, e.view(B + (1, 1)).expand(B + (n, 1))).squeeze(-1)
            region_probs = self._region_probs(match, options, tau)
            if nxt_obs is not None:
                # Keep the observed region possible whatever the letter says.
                region_probs = torch.where(options, region_probs.clamp_min(1e-300), region_probs)
                region_probs = region_probs / region_probs.sum(-1, keepdim=True)
            nxt = pyro.sample(
                f"region_{t}",
                dist.Categorical(probs=self._b(region_probs, batch)),
                obs=None if nxt_obs is None else self._b(nxt_obs, batch),
            ).reshape(B)
            c = legs.gather(-1, nxt.unsqueeze(-1)).squeeze(-1) / scale
            pyro.sample(
                f"cost_{t}",
                dist.Normal(
                    self._b(self.cost_mean_[e], batch), self._b(self.cost_var_[e].sqrt(), batch)
                ),
                obs=self._b(c, batch),
            )
            z = z + c
            pyro.deterministic(f"cumulative_cost_{t}", self._b(z, batch))
            v_in = P[nxt] - P[cur]
            unvisited = unvisited.scatter(-1, nxt.unsqueeze(-1), False)
            cur = nxt
            if not last:
                order.append(nxt)
        out = torch.stack(order, -1)
        return out if batch else out[0]

    @staticmethod
    def _b(x: torch.Tensor, batch: tuple[int, ...]) -> torch.Tensor:
        # Sites without a plate have batch shape (); the internal batch is (1,).
        return x if batch else x[0]

    @staticmethod
    def _region_probs(match: torch.Tensor, options: torch.Tensor, tau: float) -> torch.Tensor:
        if tau == 0:
            masked = torch.where(options, match, torch.full_like(match, -math.inf))
            best = masked.argmax(-1, keepdim=True)
            return torch.zeros_like(match).scatter(-1, best, 1.0)
        logits = torch.where(options, match / tau, torch.full_like(match, -math.inf))
        return torch.softmax(logits, -1)

    @staticmethod
    def _check_prefix(prefix: Any, n: int) -> list[int]:
        if prefix is None:
            return [0]
        p = [int(x) for x in torch.as_tensor(prefix).reshape(-1).tolist()]
        if not p or p[0] != 0 or len(set(p)) != len(p) or any(x < 0 or x >= n for x in p):
            raise ValueError(f"prefix must be distinct node ids in [0, {n}) starting at 0; got {p}")
        return p

    def sample_orders(
        self,
        points_xy: Any,
        n: int,
        seed: int = 0,
        prefix: Any = None,
        edge_extra_cost: Any = None,
        temperature: float | None = None,
    ) -> torch.Tensor:
        """Draw candidate orders from the Pyro model (the plate ``"plans"`` of :meth:`model`).

        Parameters
        ----------
        points_xy : array-like of shape (n_nodes, 2)
        n : int
            Number of orders.
        seed : int
            Seed (the global RNG state is restored afterwards).
        prefix : array-like of int, optional
            Already-flown prefix starting at 0, kept in every order.
        edge_extra_cost : array-like of shape (n_nodes, n_nodes), optional
        temperature : float, optional
            See :meth:`model`.

        Returns
        -------
        LongTensor of shape (n, n_nodes)
            Permutations starting with ``prefix`` (duplicates possible).
        """
        check_scalar(n, "n", numbers.Integral, low=1)
        check_scalar(seed, "seed", numbers.Integral, low=0)
        with pyro.poutine.seed(rng_seed=int(seed)):
            return self.model(
                points_xy,
                n_samples=int(n),
                prefix=prefix,
                edge_extra_cost=edge_extra_cost,
                temperature=temperature,
            )

    def select_plan(
        self,
        points_xy: Any,
        *,
        candidates: Any = None,
        n_samples: int = 32,
        current: Any = None,
        prefix: Any = None,
        edge_extra_cost: Any = None,
        max_rounds: int = 0,
        n_starts: int = 3,
        seed: int = 0,
    ) -> PlanSelection:
        """Choose ``w* = argmin_{w in W_t} A(w)`` (eq. 17), optionally improving it.

        The candidate set ``W_t`` is ``candidates`` (if given), ``n_samples``
        orders from :meth:`sample_orders` and, if given, the ``current`` plan
        with its 2-opt neighbours; every order keeps ``prefix``. With
        ``max_rounds > 0`` the argmin is then improved by descent: each round
        scores the 2-opt and single-relocation neighbours of the plan and
        moves to the least abnormal one while that lowers ``A``, starting from
        each of the ``n_starts`` least abnormal candidates.

        Parameters
        ----------
        points_xy : array-like of shape (n_nodes, 2)
        candidates : array-like of int of shape (k, n_nodes), optional
        n_samples : int
            Orders drawn from the model (0 for none).
        current : array-like of int of shape (n_nodes,), optional
        prefix : array-like of int, optional
        edge_extra_cost : array-like of shape (n_nodes, n_nodes), optional
        max_rounds : int
            Descent rounds; each scores at most ``(M - p)(M - p - 1) * 3 / 2``
            orders (``p = len(prefix)``).
        n_starts : int
            Descend from this many of the least abnormal candidates and keep
            the best end point (escapes some local minima of ``A``).
        seed : int

        Returns
        -------
        PlanSelection
        """
        self._check_fitted()
        P = _as_points(points_xy)
        n = P.shape[0]
        flown = self._check_prefix(prefix, n)
        fixed = len(flown)
        check_scalar(n_samples, "n_samples", numbers.Integral, low=0)
        check_scalar(max_rounds, "max_rounds", numbers.Integral, low=0)
        check_scalar(n_starts, "n_starts", numbers.Integral, low=1)
        pool = []
        if candidates is not None:
            pool.append(_as_orders(candidates, n))
        if n_samples:
            pool.append(
                self.sample_orders(
                    P, n_samples, seed=seed, prefix=flown, edge_extra_cost=edge_extra_cost
                )
            )
        if current is not None:
            cur = _as_orders(current, n)[0]
            pool.extend([cur.unsqueeze(0), two_opt_neighbours(cur, fixed=fixed)])
        if not pool:
            raise ValueError("select_plan needs candidates, n_samples > 0 or a current plan")
        W = torch.unique(torch.cat(pool), dim=0)
        if fixed > 1:
            keep = (W[:, :fixed] == torch.tensor(flown)).all(-1)
            if not keep.any():
                raise ValueError(f"no candidate preserves the prefix {flown}")
            W = W[keep]
        scores = self.abnormality(P, W, edge_extra_cost)
        n_scored = W.shape[0]
        best = int(scores.argmin())
        chosen = (W[best], float(scores[best]), W, scores)
        if max_rounds:
            starts = scores.argsort()[: min(n_starts, W.shape[0])].tolist()
            for start in starts:
                order, value, cands, s_cands = W[start], float(scores[start]), W, scores
                for _ in range(max_rounds):
                    nb = two_opt_neighbours(order, fixed=fixed, relocations=True)
                    if nb.shape[0] == 0:
                        break
                    s = self.abnormality(P, nb, edge_extra_cost)
                    n_scored += nb.shape[0]
                    k = int(s.argmin())
                    if float(s[k]) >= value:
                        break
                    order, value, cands, s_cands = nb[k], float(s[k]), nb, s
                if value < chosen[1]:
                    chosen = (order, value, cands, s_cands)
        order, value, W, scores = chosen
        return PlanSelection(order, value, W, scores, n_scored)

    # ------------------------------------------------------------ persistence

    def state_dict(self) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
        """All fitted arrays and the JSON-serialisable configuration.

        Returns
        -------
        arrays : dict of str to Tensor
        config : dict
        """
        self._check_fitted()
        g, table = self.gdbn_, self.gdbn_.table_
        arrays = {
            "letter_means": g.letter_means_,
            "letter_covs": g.letter_covs_,
            "letter_counts": g.letter_counts_,
            "vocabulary_nodes": g.vocabulary_nodes_,
            "feature_weights": g.feature_weights_,
            "transition_probs": table.probs_,
            "initial_probs": table.initial_probs_,
            "jump_probs": table.jump_probs_,
            "transition_counts": table.counts_,
            "initial_counts": table.initial_counts_,
            "process_cov": g.process_cov_,
            "initial_cov": g.initial_cov_,
            "observation_cov": g.observation_cov_,
            "cost_mean": self.cost_mean_,
            "cost_var": self.cost_var_,
        }
        arrays = {k: v.detach().clone().contiguous() for k, v in arrays.items()}
        params = {
            k: getattr(self, k)
            for k in (
                "max_letters",
                "concentration",
                "observation_noise",
                "diagnostic_power",
                "cost_divergence",
                "cost_weight",
                "cost_quantile",
                "max_missions",
                "max_calibration_missions",
                "temperature",
                "random_state",
            )
        }
        config = {
            "schema": _STATE_SCHEMA,
            "class": "PlanDictionary",
            "params": params,
            "features": list(FEATURE_NAMES),
            "n_letters": self.n_letters_,
            "n_missions": self.n_missions_,
            "cost_weight": self.cost_weight_,
            "reference_cost": list(self.reference_cost_),
            "calibration": self.calibration_,
        }
        return arrays, config

    @classmethod
    def from_state_dict(cls, arrays: dict[str, Any], config: dict[str, Any]) -> PlanDictionary:
        """Rebuild a fitted dictionary from :meth:`state_dict` output.

        Parameters
        ----------
        arrays : dict of str to Tensor
        config : dict

        Returns
        -------
        PlanDictionary
            Scores, samples and states identical to the original's.
        """
        if config.get("schema") != _STATE_SCHEMA or config.get("class") != "PlanDictionary":
            raise ValueError(
                f"config must be a PlanDictionary state of schema {_STATE_SCHEMA}; got class "
                f"{config.get('class')!r}, schema {config.get('schema')!r}"
            )
        need = (
            "letter_means",
            "letter_covs",
            "letter_counts",
            "vocabulary_nodes",
            "feature_weights",
            "transition_probs",
            "initial_probs",
            "jump_probs",
            "transition_counts",
            "initial_counts",
            "process_cov",
            "initial_cov",
            "observation_cov",
            "cost_mean",
            "cost_var",
        )
        missing = [k for k in need if k not in arrays]
        if missing:
            raise ValueError(f"arrays must hold {list(need)}; missing {missing}")
        a = {k: torch.as_tensor(arrays[k]).to(_DTYPE) for k in need}
        K = int(config["n_letters"])
        d = len(FEATURE_NAMES)
        if a["letter_means"].shape != (K, d) or a["transition_probs"].shape != (K, K):
            raise ValueError(
                f"arrays must describe {K} letters of {d} features; got letter_means "
                f"{tuple(a['letter_means'].shape)}, transition_probs "
                f"{tuple(a['transition_probs'].shape)}"
            )
        self = cls(**config["params"])
        g = PlanGDBN(
            max_letters=self.max_letters,
            observation_noise=self.observation_noise,
            concentration=self.concentration,
            random_state=self.random_state,
        )
        table = TransitionTable(n_letters=K, concentration=self.concentration)
        table.n_letters_ = K
        table.probs_ = a["transition_probs"]
        table.initial_probs_ = a["initial_probs"]
        table.jump_probs_ = a["jump_probs"]
        table.counts_ = a["transition_counts"]
        table.initial_counts_ = a["initial_counts"]
        g.table_ = table
        g.vocabulary_ = None
        g.n_letters_, g.n_features_ = K, d
        g.letter_means_ = a["letter_means"]
        g.letter_covs_ = a["letter_covs"]
        g.letter_counts_ = a["letter_counts"]
        g.vocabulary_nodes_ = a["vocabulary_nodes"]
        g.feature_weights_ = a["feature_weights"]
        g.transition_matrix_ = torch.zeros(d, d, dtype=_DTYPE)
        g.observation_matrix_ = torch.eye(d, dtype=_DTYPE)
        g.drift_ = a["letter_means"].clone()
        g.process_cov_ = a["process_cov"]
        g.initial_cov_ = a["initial_cov"]
        g.observation_cov_ = a["observation_cov"]
        if gdbn.is_validation_enabled():
            g._validate_fitted()
        self.gdbn_ = g
        self.n_letters_ = K
        self.cost_mean_ = a["cost_mean"]
        self.cost_var_ = a["cost_var"]
        self.cost_weight_ = float(config["cost_weight"])
        self.reference_cost_ = tuple(float(x) for x in config["reference_cost"])
        self.n_missions_ = int(config["n_missions"])
        self.calibration_ = dict(config["calibration"])
        self._prepare()
        return self

    def __repr__(self) -> str:
        K = getattr(self, "n_letters_", None)
        return f"{type(self).__name__}(max_letters={self.max_letters}, n_letters_={K})"
