"""Counting and smoothing the tables of the signal GDBN.

This module owns the array work behind :meth:`SignalGDBN.fit_arrays`: the
checks of the concatenated training streams, the fast nearest-letter
assignment, the counts of letter and jammer transitions split by ``J_t``, the
smoothed tables within their structural support and the composite
letter-level table. Fitting and ``SignalGDBN.from_state_dict`` both build
the smoothed tables here, so a restored model's tables equal the fitted ones
bit for bit.

References
----------
Krayani et al., Section III-A (Dictionary 3); ``docs/design.md``, "State dicts".
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from gdbn.gng import GrowingNeuralGas
from gdbn.models.signal.features import KIND_J, KIND_PREV

__all__ = [
    "check_training_arrays",
    "count_tables",
    "nearest_letter",
    "nearest_node",
    "signal_tables",
]


def nearest_node(gng: GrowingNeuralGas, X: np.ndarray, chunk: int = 1 << 18) -> np.ndarray:
    """Letter of every sample, as ``gng.predict`` gives it, in fewer passes.

    Parameters
    ----------
    gng : GrowingNeuralGas
        Fitted.
    X : ndarray of float64 of shape (n, d)
    chunk : int
        Samples per pass.

    Returns
    -------
    ndarray of int64 of shape (n,)
    """
    if X.shape[1] != 2:
        return gng.predict(X)
    return nearest_letter(gng.nodes_, gng.feature_weights_, X, chunk)


def nearest_letter(
    nodes: np.ndarray, weights: np.ndarray, X: np.ndarray, chunk: int = 1 << 18
) -> np.ndarray:
    """Index of the nearest node of every 2-d sample under the weighted squared distance.

    What :func:`nearest_node` computes from a growing neural gas' ``nodes_``
    and ``feature_weights_`` alone, so a worker process can assign letters
    without the learner.

    Parameters
    ----------
    nodes : ndarray of shape (K, 2)
    weights : ndarray of shape (2,)
    X : ndarray of float64 of shape (n, 2)
    chunk : int
        Samples per pass.

    Returns
    -------
    ndarray of int64 of shape (n,)
    """
    # The GNG's own assignment (weighted squared distance), in fewer passes
    # over the data: argmin_k w.n_k^2 - 2 sum_j w_j x_j n_kj. At K = 1000
    # missions this assigns millions of samples.
    nodes = np.asarray(nodes, dtype=np.float64)
    w = np.asarray(weights, dtype=np.float64)
    lin = -2.0 * (nodes * w).T
    const = (w * nodes * nodes).sum(-1)
    out = np.empty(X.shape[0], dtype=np.int64)
    for start in range(0, X.shape[0], chunk):
        x = X[start : start + chunk]
        # Broadcasting, not a matmul: numpy's matmul is slow for an inner
        # dimension of 2.
        block = x[:, :1] * lin[0]
        block += x[:, 1:] * lin[1]
        block += const
        out[start : start + chunk] = block.argmin(-1)
    return out


def check_training_arrays(
    features: Any, jammed: Any, first: Any
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Check concatenated training streams and return them as arrays.

    Parameters
    ----------
    features : array-like of shape (n, 2)
    jammed, first : array-like of bool of shape (n,)

    Returns
    -------
    X : ndarray of float64 of shape (n, 2)
    jammed, first : ndarray of bool of shape (n,)
    """
    X = np.ascontiguousarray(features, dtype=np.float64)
    jammed = np.asarray(jammed, dtype=bool)
    first = np.asarray(first, dtype=bool)
    n = X.shape[0]
    if X.shape != (n, 2) or jammed.shape != (n,) or first.shape != (n,) or not n:
        raise ValueError(
            f"features must have shape (n, 2) with jammed and first of shape (n,); got "
            f"{X.shape}, {jammed.shape} and {first.shape}"
        )
    if not np.isfinite(X).all():
        raise ValueError(
            f"training features must be finite; got {int((~np.isfinite(X)).sum())} "
            "non-finite values"
        )
    if not first[0]:
        raise ValueError("first[0] must be True: the data must start with a stream")
    return X, jammed, first


def count_tables(
    labels: np.ndarray,
    jammed: np.ndarray,
    first: np.ndarray,
    jammer_rows: np.ndarray | None,
    K: int,
) -> dict[str, np.ndarray]:
    """Count letter transitions split by ``J_t`` and jammer transitions.

    Parameters
    ----------
    labels : ndarray of int64 of shape (n,)
        Letter of every step.
    jammed, first : ndarray of bool of shape (n,)
    jammer_rows : ndarray of bool of shape (n,) or None
        Steps counted in ``P(J_t | J_{t-1})`` and ``P(J_0)`` (the H0 flights
        in ``fit_dataset``); every step if None.
    K : int
        Number of letters.

    Returns
    -------
    dict
        ``transition_counts`` (2, K, K), ``initial_counts`` (2, K),
        ``jammer_counts`` (2, 2), ``jammer_initial_counts`` (2,).
    """
    n = labels.shape[0]
    pair = ~first[1:]
    prev, nxt, jt = labels[:-1][pair], labels[1:][pair], jammed[1:][pair].astype(np.int64)
    tcounts = np.bincount((jt * K + prev) * K + nxt, minlength=2 * K * K).reshape(2, K, K)
    icounts = np.zeros((2, K))
    np.add.at(icounts, (jammed[first].astype(np.int64), labels[first]), 1.0)
    rows = np.ones(n, dtype=bool) if jammer_rows is None else np.asarray(jammer_rows, bool)
    if rows.shape != (n,):
        raise ValueError(f"jammer_rows must have shape ({n},); got {rows.shape}")
    jpair = pair & rows[1:]
    jcounts = np.bincount(
        2 * jammed[:-1][jpair].astype(np.int64) + jammed[1:][jpair], minlength=4
    ).reshape(2, 2)
    j0 = np.bincount(jammed[first & rows].astype(np.int64), minlength=2)
    return {
        "transition_counts": tcounts,
        "initial_counts": icounts,
        "jammer_counts": jcounts,
        "jammer_initial_counts": j0,
    }


def signal_tables(
    kinds: torch.Tensor,
    tc: torch.Tensor,
    ic: torch.Tensor,
    jc: torch.Tensor,
    j0c: torch.Tensor,
    concentration: float,
    jammer_concentration: float,
) -> dict[str, torch.Tensor]:
    """Smooth the counts within their structural support into the signal tables.

    Parameters
    ----------
    kinds : LongTensor of shape (K,)
        Kind of every letter.
    tc, ic, jc, j0c : Tensor
        The counts of :func:`count_tables`, float64.
    concentration, jammer_concentration : float
        Dirichlet priors.

    Returns
    -------
    dict of str to Tensor
        ``letter`` ``P_j(S_t | S_{t-1})`` (2, K, K), ``letter_initial``
        ``P(S_0 | J_0)`` (2, K), ``jammer`` ``P(J_t | J_{t-1})`` (2, 2),
        ``jammer_initial`` ``P(J_0)`` (2,), and the letter-level ``composite``
        ``P(J_t | J_{t-1}) P_{J_t}(S_t | S_{t-1})`` (K, K) with its
        ``composite_initial`` (K,).
    """
    K = kinds.shape[0]
    kind_prev = torch.as_tensor(KIND_PREV)[kinds]
    kind_j = torch.as_tensor(KIND_J)[kinds]
    # support[j, i, k]: letter k can follow letter i when J_t = j, i.e.
    # kind(k) = (J(i), j).
    support = (kind_prev[None, None, :] == kind_j[None, :, None]) & (
        kind_j[None, None, :] == torch.arange(2)[:, None, None]
    )
    init_support = (kind_prev[None, :] == torch.arange(2)[:, None]) & (
        kind_j[None, :] == torch.arange(2)[:, None]
    )
    c = float(concentration)
    tables = torch.where(support, tc + c, torch.zeros_like(tc))
    tables = tables / tables.sum(-1, keepdim=True)
    initial = torch.where(init_support, ic + c, torch.zeros_like(ic))
    initial = initial / initial.sum(-1, keepdim=True)
    cj = float(jammer_concentration)
    jt = jc + cj
    jt = jt / jt.sum(-1, keepdim=True)
    j0 = j0c + cj
    j0 = j0 / j0.sum()
    if not (torch.isfinite(tables).all() and torch.isfinite(jt).all()):
        raise ValueError(
            "letter tables must be finite; with jammer_concentration = 0 every J_{t-1} "
            "needs observed transitions"
        )
    composite = (
        jt[kind_j[:, None], kind_j[None, :]]
        * tables[kind_j[None, :], torch.arange(K)[:, None], torch.arange(K)[None, :]]
    )
    composite = composite / composite.sum(-1, keepdim=True)
    composite_initial = j0[kind_j] * initial[kind_j, torch.arange(K)]
    composite_initial = composite_initial / composite_initial.sum()
    return {
        "letter": tables,
        "letter_initial": initial,
        "jammer": jt,
        "jammer_initial": j0,
        "composite": composite,
        "composite_initial": composite_initial,
    }
