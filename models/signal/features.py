"""The generalized signal state and the kinds of training steps of Dictionary 3.

This module owns what a raw SINR stream becomes before any model sees it: the
generalized state ``gamma_t = [Gamma_t, dGamma_t]`` (:func:`signal_features`)
and the *kind* of every training step, the pair ``(J_{t-1}, J_t)`` of jammer
indicators (:func:`transition_kinds`, :data:`KIND_NAMES`), with the small
lookup tables that turn a kind into ``J_{t-1}`` and ``J_t``.

References
----------
Krayani et al., Section III-A (Dictionary 3); ``docs/design.md``, "Equation
numbering".
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

__all__ = ["KIND_NAMES", "signal_features", "sinr_features", "transition_kinds"]

#: Names of the four step kinds ``(J_{t-1}, J_t)``: (0,0), (0,1), (1,1), (1,0).
KIND_NAMES = ("nominal", "entry", "jammed", "exit")
# J_{t-1} and J_t of each kind.
KIND_PREV = np.array([0, 0, 1, 1])
KIND_J = np.array([0, 1, 1, 0])
# Kind of code 2 J_{t-1} + J_t.
_KIND_OF_CODE = np.array([0, 1, 3, 2])
EPS = 1e-12  # the floor of probabilities inside logs, as in gdbn.mjpf


def signal_features(sinr_db: Any) -> np.ndarray:
    """Generalized signal state ``gamma_t = [Gamma_t, Gamma_t - Gamma_{t-1}]``.

    Parameters
    ----------
    sinr_db : array-like of shape (T,)
        Measured SINR (dB). NaN marks a missing sample; it makes both its own
        step and the next one's difference NaN.

    Returns
    -------
    ndarray of float64 of shape (T, 2)
        ``dGamma_0 = 0``, like the dataset's ``dsinr_db`` column (the first
        step is not given an artificial jump).

    References
    ----------
    Krayani et al., Dictionary 3: ``gamma_i = [Gamma_i, dGamma_i]``.
    """
    g = np.asarray(sinr_db, dtype=np.float64)
    if g.ndim != 1 or g.shape[0] < 1:
        raise ValueError(f"sinr_db must have shape (T,) with T >= 1; got {g.shape}")
    d = np.zeros_like(g)
    d[1:] = np.diff(g)
    return np.stack([g, d], axis=-1)


def sinr_features(sequence: Any) -> torch.Tensor:
    """``[Gamma_t, dGamma_t]`` of a (T,) SINR or a (T, 2) ``[sinr_db, jammed]`` array.

    Parameters
    ----------
    sequence : array-like of shape (T,) or (T, 2)
        Raw sequence; only the first column is used.

    Returns
    -------
    Tensor of float64 of shape (T, 2)
    """
    s = np.asarray(sequence, dtype=np.float64)
    if s.ndim == 2 and s.shape[1] == 2:
        s = s[:, 0]
    if s.ndim != 1:
        raise ValueError(
            f"sequence must have shape (T,) (sinr_db) or (T, 2) ([sinr_db, jammed]); "
            f"got {np.shape(sequence)}"
        )
    return torch.from_numpy(signal_features(s))


def transition_kinds(jammed: Any, first: Any = None) -> np.ndarray:
    """Kind of every step: the index in :data:`KIND_NAMES` of ``(J_{t-1}, J_t)``.

    Parameters
    ----------
    jammed : array-like of bool of shape (n,)
        Jammer indicator ``J_t`` of concatenated streams.
    first : array-like of bool of shape (n,), optional
        True at the first step of every stream, whose ``J_{-1}`` is taken to
        be its own ``J_0`` (a stream starts nominal or jammed, never in a
        transition). Default: one stream.

    Returns
    -------
    ndarray of int64 of shape (n,)
        0 nominal, 1 entry, 2 jammed, 3 exit.
    """
    j = np.asarray(jammed).astype(np.int64)
    prev = np.empty_like(j)
    prev[1:] = j[:-1]
    if j.size:
        prev[0] = j[0]
    if first is not None:
        first = np.asarray(first, dtype=bool)
        prev[first] = j[first]
    return _KIND_OF_CODE[2 * prev + j]
