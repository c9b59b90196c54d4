"""Letter sequences: validation, run lengths and fast categorical draws.

This module owns the small array utilities on letter sequences that the
transition table (:mod:`gdbn.transitions`), the GDBN base class, the Markov
jump particle filter and the test helpers share: checking user-given letter
sequences, the histogram of completed stays and the time spent in the current
letter (``tau_t`` of the time-in-letter refinement, ``docs/design.md``,
"Architecture") and drawing one category per row of a probability table.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

__all__ = ["as_letter_sequences", "run_lengths", "sample_categorical", "stay_histogram"]


def as_letter_sequences(sequences: Any, n_letters: int | None = None) -> list[np.ndarray]:
    """Validate letter sequences and return them as a list of int64 arrays.

    Parameters
    ----------
    sequences : sequence of array-like of int, or 2-D array-like
        Each element is one sequence of shape (T_k,) of letters ``>= 0``. A
        2-D array or tensor is read as a batch of equal-length sequences.
    n_letters : int, optional
        If given, every letter must be ``< n_letters``.

    Returns
    -------
    list of ndarray of int64
        The sequences.
    """
    if hasattr(sequences, "detach"):
        sequences = sequences.detach().cpu().numpy()
    if isinstance(sequences, np.ndarray):
        if sequences.ndim == 1:
            raise ValueError(
                "sequences must be a list of 1-D letter arrays (or a 2-D batch); got one 1-D "
                f"array of shape {sequences.shape}: wrap it in a list"
            )
        sequences = list(sequences)
    if not isinstance(sequences, Sequence) or isinstance(sequences, str):
        raise ValueError(
            f"sequences must be a list of 1-D integer arrays; got {type(sequences).__name__}"
        )
    out = []
    for k, seq in enumerate(sequences):
        if hasattr(seq, "detach"):
            seq = seq.detach().cpu().numpy()
        arr = np.asarray(seq)
        if arr.size == 0:
            out.append(arr.astype(np.int64).reshape(0))
            continue
        if arr.ndim != 1 or not (np.issubdtype(arr.dtype, np.integer) or arr.dtype == bool):
            raise ValueError(
                f"sequences[{k}] must be a 1-D integer array; got dtype {arr.dtype} and "
                f"shape {arr.shape}"
            )
        if arr.min() < 0 or (n_letters is not None and arr.max() >= n_letters):
            bound = "" if n_letters is None else f", {n_letters}"
            raise ValueError(
                f"sequences[{k}] must hold letters in [0{bound}); got values in "
                f"[{arr.min()}, {arr.max()}]"
            )
        out.append(arr.astype(np.int64))
    if not any(len(s) for s in out):
        raise ValueError("sequences must contain at least one non-empty sequence; got none")
    return out


def run_lengths(letters: torch.Tensor) -> torch.Tensor:
    """Time already spent in the current letter, along the last dimension.

    Parameters
    ----------
    letters : LongTensor of shape (..., T)
        Letter sequences.

    Returns
    -------
    LongTensor of shape (..., T)
        ``tau_t``: 1 at the first step of every stay, then 2, 3, ...
    """
    T = letters.shape[-1]
    idx = torch.arange(T, device=letters.device).expand(letters.shape)
    change = torch.ones_like(letters, dtype=torch.bool)
    change[..., 1:] = letters[..., 1:] != letters[..., :-1]
    start = torch.where(change, idx, torch.zeros_like(idx))
    return idx - torch.cummax(start, dim=-1).values + 1


def sample_categorical(
    probs: torch.Tensor, generator: torch.Generator | None = None
) -> torch.Tensor:
    """Draw one category per row by inverting the cumulative distribution.

    Cheaper than ``torch.multinomial`` for many short rows and reproducible
    through ``generator``.

    Parameters
    ----------
    probs : Tensor of shape (..., K)
        Rows summing to one.
    generator : torch.Generator, optional
        Source of randomness.

    Returns
    -------
    LongTensor of shape (...)
    """
    cdf = probs.cumsum(-1)
    u = torch.rand(probs.shape[:-1] + (1,), dtype=probs.dtype, generator=generator)
    # Scale by the row total so rounding in cumsum never pushes u past the end.
    idx = torch.searchsorted(cdf, u * cdf[..., -1:], right=True).squeeze(-1)
    return idx.clamp_max(probs.shape[-1] - 1)


def stay_histogram(sequences: list[np.ndarray], n_letters: int) -> tuple[np.ndarray, np.ndarray]:
    """Histogram of completed stays in each letter, and the longest stay.

    Parameters
    ----------
    sequences : list of ndarray of int64, each of shape (T_k,)
        Non-empty letter sequences in ``[0, n_letters)``.
    n_letters : int
        ``K``.

    Returns
    -------
    hist : ndarray of float64 of shape (K, max_duration)
        ``hist[i, tau - 1]`` = number of completed stays of exactly ``tau``
        steps in letter ``i``; ``max_duration = max(1, max_stay.max())``.
    max_stay : ndarray of int64 of shape (K,)
        Longest stay seen in each letter, censored final stays included.
    """
    completed: list[tuple[int, int]] = []
    max_stay = np.zeros(n_letters, dtype=np.int64)
    for s in sequences:
        change = np.flatnonzero(s[1:] != s[:-1]) + 1
        starts = np.concatenate([[0], change])
        lengths = np.diff(np.concatenate([starts, [len(s)]]))
        letters = s[starts]
        np.maximum.at(max_stay, letters, lengths)
        # The last stay of a sequence is censored: it lasted at least this
        # long but was never seen to end, so it only bounds max_stay.
        completed.extend(zip(letters[:-1].tolist(), lengths[:-1].tolist(), strict=True))
    T = max(1, int(max_stay.max()))
    hist = np.zeros((n_letters, T))
    for letter, length in completed:
        hist[letter, length - 1] += 1
    return hist, max_stay
