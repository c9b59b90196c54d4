"""The exact forward filter of the signal letter level, batched over streams.

This module owns the arithmetic of jamming detection: the precomputed arrays
of a fitted :class:`~gdbn.models.signal.letters.SignalGDBN` (:class:`Core`),
the letter log-likelihoods and diagnostic messages ``lambda_t`` of a block of
observations, the exact Bayes update of the letter belief (the forward
algorithm of the discrete HMM ``J_t -> S_t -> z_t ~ N(mean_S, cov_S)``, which
is the signal model with its continuous level collapsed onto the letter
Gaussians: ``SignalDictionary.model(..., context={"collapse_state": True})``),
the abnormality ``A_t^sig`` of eq. (18) and the persistence rule, and the
records :class:`DetectionInfo` / :class:`DetectionBlock`. It is the
closed-form specialisation of filtering of ``docs/design.md``, "The model is
the engine"; ``tests/test_signal_dictionary_pyro.py`` proves it equal to
enumeration (``TraceEnum_ELBO``) on that Pyro model.

References
----------
Krayani et al., eq. (18); ``docs/design.md``, "The MJPF and its abnormalities".
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from gdbn.models.signal.features import EPS

if TYPE_CHECKING:  # the GDBN imports this module to build its cores
    from gdbn.models.signal.letters import SignalGDBN

__all__ = ["DetectionBlock", "DetectionInfo"]


def _inv2(M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    # Inverse and log-determinant of a stack of 2x2 symmetric matrices.
    a, b, c = M[..., 0, 0], M[..., 0, 1], M[..., 1, 1]
    det = a * c - b * b
    inv = np.stack([np.stack([c, -b], -1), np.stack([-b, a], -1)], -2) / det[..., None, None]
    return inv, np.log(det)


def _quadratic_rows(prec: np.ndarray, mean: np.ndarray) -> np.ndarray:
    # (z - mu)^T L (z - mu) = w . [z0^2, z0 z1, z1^2, z0, z1, 1]: one matrix
    # product then evaluates every letter's quadratic form at once.
    a, b, c = prec[:, 0, 0], prec[:, 0, 1], prec[:, 1, 1]
    m0, m1 = mean[:, 0], mean[:, 1]
    return np.stack(
        [
            a,
            2.0 * b,
            c,
            -2.0 * (a * m0 + b * m1),
            -2.0 * (b * m0 + c * m1),
            a * m0 * m0 + 2.0 * b * m0 * m1 + c * m1 * m1,
        ],
        axis=-1,
    )


class Core(NamedTuple):
    # Everything a detector step needs, precomputed as float64 numpy arrays.
    K: int
    quad: np.ndarray  # (6, 2K): monomials -> [emission Mahalanobis | 8 x Bhattacharyya term]
    emit_const: np.ndarray  # (K,) -log(2 pi) - log det(cov_S) / 2
    diag_const: np.ndarray  # (K,) log-determinant part of D_B
    power: float  # n of lambda proportional to D_B^-n
    stats: np.ndarray  # (K, 3K + 2): [P_0 | log P_0 | P | c_0 | jammed]
    init_stats: np.ndarray  # (3K + 2,) the same for the step before the first
    transition: np.ndarray  # (K, K) P, the letter-level table


def core_arrays(g: SignalGDBN, diagnostic_power: float) -> Core:
    K = g.n_letters_
    mu = g.letter_means_.numpy()
    cov = g.letter_covs_.numpy()
    R = g.observation_cov_.numpy()
    # The same jitter as the MJPF's Bhattacharyya distances.
    jit = 1e-9 * np.eye(2)
    inv, logdet = _inv2(cov)
    mid_inv, mid_logdet = _inv2(0.5 * (cov + jit + R + jit))
    _, logdet_j = _inv2(cov + jit)
    _, logdet_r = _inv2(R + jit)
    quad = np.concatenate(
        [_quadratic_rows(inv, mu), 0.125 * _quadratic_rows(mid_inv, mu)], axis=0
    ).T.copy()
    emit_const = -math.log(2.0 * math.pi) - 0.5 * logdet
    diag_const = 0.5 * mid_logdet - 0.25 * (logdet_j + logdet_r)
    P0 = g.letter_tables_[0].numpy()
    logP0 = np.log(np.maximum(P0, EPS))
    c0 = (P0 * logP0).sum(-1)  # entries P_0 = 0 contribute 0 (xlogy)
    P = g.table_.probs_.numpy()
    jam = g.letter_jammed_.numpy().astype(np.float64)
    stats = np.concatenate([P0, logP0, P, c0[:, None], jam[:, None]], axis=1)
    # Before the first sample the "previous letter" is the initial
    # distribution itself; its nominal part is the H0 prediction of step 0.
    p0 = g.letter_initial_[0].numpy()
    logp0 = np.log(np.maximum(p0, EPS))
    init = g.table_.initial_probs_.numpy()
    init_stats = np.concatenate([p0, logp0, init, [(p0 * logp0).sum()], [float(init @ jam)]])
    return Core(K, quad, emit_const, diag_const, float(diagnostic_power), stats, init_stats, P)


def observation_terms(core: Core, z0: np.ndarray, z1: np.ndarray) -> tuple[np.ndarray, ...]:
    # Letter log-likelihoods and log lambda(S) of observations z (..., 2).
    K = core.K
    mono = np.stack([z0 * z0, z0 * z1, z1 * z1, z0, z1, np.ones_like(z0)], axis=-1)
    q = mono @ core.quad
    loglik = core.emit_const - 0.5 * q[..., :K]
    u = -core.power * np.log(np.maximum(q[..., K:] + core.diag_const, EPS))
    u = u - u.max(-1, keepdims=True)
    log_lam = u - np.log(np.exp(u).sum(-1, keepdims=True))
    return loglik, log_lam


def log_diagnostic(core: Core, z: np.ndarray) -> np.ndarray:
    return observation_terms(core, z[..., 0], z[..., 1])[1]


def _abnormality(stats: np.ndarray, log_lam: np.ndarray, K: int) -> np.ndarray:
    # sum_i h(i) symKL(P_0(. | i), lambda) from the sufficient statistics of h:
    # h P_0, h log P_0 and h . c_0 (c_0 = sum_k P_0 log P_0), with
    # symKL(p, q) = sum (p - q)(log p - log q) and log 0 floored at log eps.
    lam = np.exp(log_lam)
    return (
        stats[..., 3 * K]
        - (stats[..., :K] * log_lam).sum(-1)
        - (stats[..., K : 2 * K] * lam).sum(-1)
        + (lam * log_lam).sum(-1)
    )


def update_belief(prior: np.ndarray, loglik: np.ndarray) -> np.ndarray:
    # Exact Bayes update of the letter belief, shape (B, K); log space only
    # when the probability-space product underflows (an observation far from
    # every letter the belief can reach).
    ell = np.exp(loglik - loglik.max(-1, keepdims=True))
    post = prior * ell
    total = post.sum(-1, keepdims=True)
    bad = ~(total[..., 0] > 1e-280)
    if bad.any():
        with np.errstate(divide="ignore"):
            lp = np.log(prior[bad]) + loglik[bad]
        lp -= lp.max(-1, keepdims=True)
        post[bad] = np.exp(lp)
        total[bad] = post[bad].sum(-1, keepdims=True)
    return post / total


class FilterState(NamedTuple):
    # Per stream (leading dimension B); h is the last letter belief and stats
    # holds [h P_0 | h log P_0 | h P | h c_0 | h jammed], shape (B, 3K + 2).
    stats: np.ndarray
    last: np.ndarray  # (B,) last valid SINR sample (NaN before the first)
    gap: np.ndarray  # (B,) steps from that sample to the next step
    run: np.ndarray  # (B,) consecutive valid steps above the threshold
    n_missing: np.ndarray  # (B,)


def initial_state(core: Core, B: int) -> FilterState:
    return FilterState(
        stats=np.tile(core.init_stats, (B, 1)),
        last=np.full(B, np.nan),
        gap=np.ones(B),
        run=np.zeros(B, dtype=np.int64),
        n_missing=np.zeros(B, dtype=np.int64),
    )


def _filter_block(
    core: Core, state: FilterState, sinr_db: np.ndarray, threshold: float, persistence: int
) -> tuple[tuple[np.ndarray, ...], FilterState]:
    # T consecutive steps of B streams. Everything but the letter recursion is
    # vectorised over the block; the recursion is one (B, K) x (K, K) product
    # per step. The letter belief h_t is exact for the letter level of the
    # GDBN (forward algorithm); A_t^sig = sum_i h_{t-1}(i) symKL(P_0(. | i),
    # lambda_t) compares the nominal hypothesis' prediction with the
    # diagnostic message (eq. 18 in the h_i-weighted form of the MJPF).
    K = core.K
    B, T = sinr_db.shape
    valid = np.isfinite(sinr_db)
    g = np.where(valid, sinr_db, 0.0)
    steps = np.arange(T)
    lastpos = np.maximum.accumulate(np.where(valid, steps, -1), axis=1)
    prevpos = np.concatenate([np.full((B, 1), -1), lastpos[:, :-1]], axis=1)
    inside = prevpos >= 0
    prev_val = np.where(
        inside, np.take_along_axis(g, np.maximum(prevpos, 0), 1), state.last[:, None]
    )
    gap = np.where(inside, steps - prevpos, state.gap[:, None] + steps)
    started = np.isfinite(prev_val)
    dg = np.where(started & valid, (g - np.where(started, prev_val, 0.0)) / gap, 0.0)
    loglik, log_lam = observation_terms(core, g, dg)

    stats = state.stats
    prev_stats = np.empty((B, T, stats.shape[1]))
    all_valid = bool(valid.all())
    for t in range(T):
        prev_stats[:, t] = stats
        prior = stats[:, 2 * K : 3 * K]
        h = update_belief(prior, loglik[:, t])
        if not all_valid:
            h = np.where(valid[:, t, None], h, prior)
        stats = h @ core.stats
    abnormality = np.where(valid, _abnormality(prev_stats, log_lam, K), np.nan)
    p_jammed = np.concatenate([prev_stats[:, 1:, -1], stats[:, None, -1]], axis=1)

    # Persistence: run_t = valid steps above the threshold since the last
    # valid step below it (or since the block start, plus the carried run).
    above = valid & (abnormality > threshold)
    count = np.cumsum(above, axis=1)
    reset = valid & ~above
    base = np.maximum.accumulate(np.where(reset, count, -1), axis=1)
    run = np.where(base >= 0, count - base, state.run[:, None] + count)
    detected = run >= persistence
    onset = above & (run == persistence)

    end = lastpos[:, -1]
    new = FilterState(
        stats=stats,
        last=np.where(end >= 0, g[np.arange(B), np.maximum(end, 0)], state.last),
        gap=np.where(end >= 0, T - end, state.gap + T).astype(np.float64),
        run=run[:, -1].copy(),
        n_missing=state.n_missing + (~valid).sum(1),
    )
    return (abnormality, p_jammed, detected, onset, ~valid), new


def run_filter(
    core: Core,
    state: FilterState,
    sinr_db: np.ndarray,
    threshold: float,
    persistence: int,
    chunk: int = 256,
) -> tuple[DetectionBlock, FilterState]:
    # Time chunks bound the (B, chunk, K) work arrays whatever T.
    parts = []
    for start in range(0, sinr_db.shape[1], chunk):
        out, state = _filter_block(
            core, state, sinr_db[:, start : start + chunk], threshold, persistence
        )
        parts.append(out)
    if not parts:
        B = sinr_db.shape[0]
        empty = (np.empty((B, 0)),) * 2 + (np.empty((B, 0), dtype=bool),) * 3
        return DetectionBlock(*empty), state
    return DetectionBlock(*(np.concatenate(f, axis=1) for f in zip(*parts, strict=True))), state


class DetectionInfo(NamedTuple):
    """What one detector step saw.

    Attributes
    ----------
    abnormality : float
        ``A_t^sig`` (NaN if the sample is missing).
    p_jammed : float
        ``P(J_t = 1 | z_{0:t})`` (predicted through a missing sample).
    detected : bool
        The last ``persistence`` valid abnormalities all exceed the threshold.
    onset : bool
        ``detected`` became True at this step (a new detection event).
    missing : bool
        The sample was NaN or infinite and was skipped.
    """

    abnormality: float
    p_jammed: float
    detected: bool
    onset: bool
    missing: bool


class DetectionBlock(NamedTuple):
    """Detector outputs over a block of steps (every field of :class:`DetectionInfo`).

    Attributes
    ----------
    abnormality, p_jammed : ndarray of float64 of shape (T,) or (B, T)
    detected, onset, missing : ndarray of bool of shape (T,) or (B, T)
    """

    abnormality: np.ndarray
    p_jammed: np.ndarray
    detected: np.ndarray
    onset: np.ndarray
    missing: np.ndarray
