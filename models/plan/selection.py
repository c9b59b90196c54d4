"""Plan selection (eq. 17): candidate sets, 2-opt neighbourhoods and the descent.

This module owns :func:`two_opt_neighbours` (segment reversals and
single-node relocations of a tour), :class:`PlanSelection` and the mixin
:class:`PlanSelector`, whose :meth:`PlanSelector.select_plan` takes the
argmin of the abnormality over the candidate set ``W_t`` (model samples, given
candidates, the current plan and its neighbours) and optionally improves it
by descent over neighbourhoods.
"""

from __future__ import annotations

import numbers
from dataclasses import dataclass
from typing import Any

import torch

from gdbn._checks import check_scalar
from gdbn.models.plan.features import as_orders, as_points

__all__ = ["PlanSelection", "PlanSelector", "two_opt_neighbours"]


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


@dataclass
class PlanSelection:
    """The outcome of :meth:`PlanSelector.select_plan`.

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


class PlanSelector:
    """``w* = argmin_{w in W_t} A(w)`` over candidate sets (a mixin of the plan dictionary).

    References
    ----------
    Krayani et al., eq. (17).
    """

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
        P = as_points(points_xy)
        flown = self.check_prefix(prefix, P.shape[0])
        check_scalar(n_samples, "n_samples", numbers.Integral, low=0)
        check_scalar(max_rounds, "max_rounds", numbers.Integral, low=0)
        check_scalar(n_starts, "n_starts", numbers.Integral, low=1)
        W = self._candidate_set(P, flown, candidates, n_samples, current, edge_extra_cost, seed)
        scores = self.abnormality(P, W, edge_extra_cost)
        n_scored = W.shape[0]
        best = int(scores.argmin())
        chosen = (W[best], float(scores[best]), W, scores)
        if max_rounds:
            for start in scores.argsort()[: min(n_starts, W.shape[0])].tolist():
                point = (W[start], float(scores[start]), W, scores)
                end, n = self._descend(P, point, len(flown), max_rounds, edge_extra_cost)
                n_scored += n
                if end[1] < chosen[1]:
                    chosen = end
        order, value, W, scores = chosen
        return PlanSelection(order, value, W, scores, n_scored)

    def _candidate_set(
        self,
        P: torch.Tensor,
        flown: list[int],
        candidates: Any,
        n_samples: int,
        current: Any,
        edge_extra_cost: Any,
        seed: int,
    ) -> torch.Tensor:
        # W_t: given candidates, model samples, the current plan and its 2-opt
        # neighbours, deduplicated, each keeping the flown prefix.
        n, fixed = P.shape[0], len(flown)
        pool = []
        if candidates is not None:
            pool.append(as_orders(candidates, n))
        if n_samples:
            pool.append(
                self.sample_orders(
                    P, n_samples, seed=seed, prefix=flown, edge_extra_cost=edge_extra_cost
                )
            )
        if current is not None:
            cur = as_orders(current, n)[0]
            pool.extend([cur.unsqueeze(0), two_opt_neighbours(cur, fixed=fixed)])
        if not pool:
            raise ValueError("select_plan needs candidates, n_samples > 0 or a current plan")
        W = torch.unique(torch.cat(pool), dim=0)
        if fixed > 1:
            keep = (W[:, :fixed] == torch.tensor(flown)).all(-1)
            if not keep.any():
                raise ValueError(f"no candidate preserves the prefix {flown}")
            W = W[keep]
        return W

    def _descend(
        self,
        P: torch.Tensor,
        start: tuple[torch.Tensor, float, torch.Tensor, torch.Tensor],
        fixed: int,
        max_rounds: int,
        edge_extra_cost: Any,
    ) -> tuple[tuple[torch.Tensor, float, torch.Tensor, torch.Tensor], int]:
        # Steepest descent over 2-opt + relocation neighbourhoods from
        # (order, value, candidates, scores); returns the end point and the
        # number of orders scored.
        order, value, cands, s_cands = start
        n_scored = 0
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
        return (order, value, cands, s_cands), n_scored
