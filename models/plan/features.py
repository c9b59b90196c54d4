"""Leg features of candidate orders: the edge part ``e(l_n, l_m)`` of Dictionary 1's letters.

This module owns the vocabulary-independent geometry of the plan
dictionary: node and order validation, the leg-cost matrix (distance plus an
optional per-leg extra cost), the mission scale, and the four leg features of
:data:`FEATURE_NAMES` computed for a batch of orders (:func:`edge_features`)
or, one step at a time, for every possible next region (:func:`step_features`,
used by the generative model). See ``docs/design.md``, "Decisions on the
paper's loose ends", for why the letters are generalized this way.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import torch

__all__ = ["FEATURE_NAMES", "EdgeFeatures", "edge_features", "step_features"]

#: Names of the leg features, in column order (all dimensionless).
FEATURE_NAMES = ("rank", "log_detour", "length", "turn")
LENGTH = FEATURE_NAMES.index("length")
DTYPE = torch.float64
EPS = 1e-12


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


def as_points(points_xy: Any) -> torch.Tensor:
    P = torch.as_tensor(points_xy, dtype=DTYPE)
    if P.dim() != 2 or P.shape[1] != 2 or P.shape[0] < 2:
        raise ValueError(
            f"points_xy must have shape (n_nodes, 2) with n_nodes >= 2 (node 0 = the start); "
            f"got {tuple(P.shape)}"
        )
    if not torch.isfinite(P).all():
        raise ValueError("points_xy must be finite; got NaN or infinite coordinates")
    return P


def as_orders(orders: Any, n_nodes: int) -> torch.Tensor:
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


def cost_matrix(P: torch.Tensor, edge_extra_cost: Any) -> tuple[torch.Tensor, torch.Tensor]:
    D = torch.cdist(P, P)
    n = P.shape[0]
    if edge_extra_cost is None:
        return D, D
    extra = torch.as_tensor(edge_extra_cost, dtype=DTYPE)
    if extra.shape != (n, n):
        raise ValueError(
            f"edge_extra_cost must have shape ({n}, {n}) (metres-equivalent per leg); got "
            f"{tuple(extra.shape)}"
        )
    if not torch.isfinite(extra).all() or (extra < 0).any():
        raise ValueError("edge_extra_cost must be finite and non-negative (metres-equivalent)")
    return D, D + extra


def mission_scale(D: torch.Tensor) -> torch.Tensor:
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
    rank = ((others < leg.unsqueeze(-1)) & unvisited).sum(-1).to(DTYPE)
    rank = rank / (n_left - 1).clamp_min(1).to(DTYPE)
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
    P = as_points(points_xy)
    tours = as_orders(orders, P.shape[0])
    D, Cm = cost_matrix(P, edge_extra_cost)
    scale = mission_scale(D)
    f, c = order_features(P, Cm, scale, tours)
    return EdgeFeatures(f, c, float(scale))


def order_features(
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
    return f, f[..., LENGTH]


def step_features(
    P: torch.Tensor,
    Cm: torch.Tensor,
    scale: torch.Tensor,
    cur: torch.Tensor,
    v_in: torch.Tensor,
    unvisited: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Features of the leg from the current node to every node, for a batch of partial tours.

    Parameters
    ----------
    P : Tensor of shape (n, 2)
        Node positions.
    Cm : Tensor of shape (n, n)
        Leg costs (distance plus extra cost).
    scale : Tensor of shape ()
        The mission scale.
    cur : LongTensor of shape batch
        Current node of every partial tour.
    v_in : Tensor of shape batch + (2,)
        Incoming heading (at step 0 the direction from the start to the centroid).
    unvisited : BoolTensor of shape batch + (n,)
        Nodes not yet visited.

    Returns
    -------
    features : Tensor of shape batch + (n, 4)
        :data:`FEATURE_NAMES` of the leg to every node.
    legs : Tensor of shape batch + (n,)
        Cost of the leg to every node.
    """
    n = P.shape[0]
    legs = Cm[cur]
    turn = _turn(v_in.unsqueeze(-2), P - P[cur].unsqueeze(-2))
    f = _feature_block(
        legs,
        legs.unsqueeze(-2).expand(cur.shape + (n, n)),
        unvisited.unsqueeze(-2),
        unvisited.sum(-1).unsqueeze(-1),
        scale,
        turn,
    )
    return f, legs
