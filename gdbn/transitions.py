"""Letter transition tables of a GDBN, with optional time-in-letter refinement.

This module owns :class:`TransitionTable`: the discrete level of a GDBN,
``P(S_t | S_{t-1})``, counted from letter sequences with a symmetric Dirichlet
prior, and its semi-Markov refinement in which the probability of leaving a
letter depends on the time already spent in it. The refinement comes from the
empirical histogram of completed stays (Dirichlet-smoothed, censored final
stays counted as "at least this long"): the hazard ``h_i(tau)`` of leaving
letter ``i`` after ``tau`` steps grows up to 1 at the longest stay seen in
training, so a particle that outstays every training example must jump.

All tensor outputs are torch tensors of the table's ``dtype`` (float64 by default).

References
----------
Krayani et al., Section III-B (GDBN dictionaries) and eq. (15),
``pi(l_t) = P(l_t | l_{t-1}, w_k)`` (numbered as in DESIGN.md); the
time-in-letter matrices follow the Markov jump particle filter literature
(Baydoun et al. 2018).
"""

from __future__ import annotations

import numbers
from collections.abc import Sequence
from typing import Any

import numpy as np
import pyro.distributions as dist
import torch

import gdbn
from gdbn._checks import NotFittedError, check_is_fitted, check_option, check_scalar

__all__ = ["TransitionTable", "as_letter_sequences", "run_lengths", "sample_categorical"]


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


class TransitionTable:
    """Dirichlet-smoothed Markov (and semi-Markov) table over letters.

    Parameters
    ----------
    n_letters : int, optional
        Size of the vocabulary; inferred as ``max(letter) + 1`` if omitted.
    concentration : float
        Symmetric Dirichlet prior on every row of the table (and on the initial
        distribution); ``probs_`` is the posterior mean, i.e. the posterior
        predictive of the next letter. 0 gives maximum likelihood (rows never
        seen become uniform).
    durations : bool
        Also fit the time-in-letter statistics (``durations_``, ``hazard_``).
    duration_concentration : float
        Symmetric Dirichlet prior on each letter's stay-length histogram over
        ``1..max_stay_[i]``.
    monotone_hazard : bool
        Enforce a non-decreasing hazard (running maximum), so that the
        probability of leaving never drops as the stay grows.
    dtype : torch.dtype
        Floating dtype of the fitted tensors.

    Attributes
    ----------
    n_letters_ : int
        Number of letters ``K``.
    counts_ : Tensor of shape (K, K)
        Observed transition counts ``counts_[i, j] = #(S_{t-1}=i, S_t=j)``.
    initial_counts_ : Tensor of shape (K,)
        Counts of the first letter of each sequence.
    probs_ : Tensor of shape (K, K)
        ``P(S_t = j | S_{t-1} = i)``; rows sum to one.
    initial_probs_ : Tensor of shape (K,)
        ``P(S_0)``.
    jump_probs_ : Tensor of shape (K, K)
        Where a letter goes when it is left: ``probs_`` with the diagonal
        removed and rows renormalised (the diagonal is 1 only when K = 1).
    durations_ : Tensor of shape (K, max_duration_)
        ``durations_[i, tau - 1]`` = number of completed stays of exactly
        ``tau`` steps in letter ``i`` (only if ``durations=True``).
    max_stay_ : LongTensor of shape (K,)
        Longest stay seen in each letter, censored final stays included.
    max_duration_ : int
        ``max(max_stay_)``.
    hazard_ : Tensor of shape (K, max_duration_)
        ``hazard_[i, tau - 1] = P(leave i after tau steps | stayed tau steps)``.

    References
    ----------
    Krayani et al., eq. (15): the transition ``P(l_t | l_{t-1})``.
    """

    def __init__(
        self,
        n_letters: int | None = None,
        concentration: float = 1.0,
        durations: bool = False,
        duration_concentration: float = 1.0,
        monotone_hazard: bool = True,
        dtype: torch.dtype = torch.float64,
    ):
        self.n_letters = n_letters
        self.concentration = concentration
        self.durations = durations
        self.duration_concentration = duration_concentration
        self.monotone_hazard = monotone_hazard
        self.dtype = dtype

    # ------------------------------------------------------------ fitting

    def fit(self, sequences: Any) -> TransitionTable:
        """Count transitions (and stays) in letter sequences.

        Parameters
        ----------
        sequences : list of array-like of int, each of shape (T_k,)
            Letter sequences; empty ones are skipped.

        Returns
        -------
        TransitionTable
            ``self``, fitted.
        """
        self._validate_params()
        seqs = as_letter_sequences(sequences, self.n_letters)
        K = (
            self.n_letters
            if self.n_letters is not None
            else 1 + max(int(s.max()) for s in seqs if len(s))
        )
        seqs = [s for s in seqs if len(s)]
        counts = np.zeros(K * K)
        initial = np.zeros(K)
        for s in seqs:
            initial[s[0]] += 1
            counts += np.bincount(s[:-1] * K + s[1:], minlength=K * K)
        self._set_tables(counts.reshape(K, K), initial)
        if self.durations:
            self._fit_durations(seqs, K)
        self._validate_fitted()
        return self

    @classmethod
    def from_probs(
        cls,
        probs: Any,
        initial_probs: Any = None,
        *,
        durations: Any = None,
        dtype: torch.dtype = torch.float64,
        **kwargs: Any,
    ) -> TransitionTable:
        """Build a fitted table from a known transition matrix.

        Parameters
        ----------
        probs : array-like of shape (K, K)
            Row-stochastic transition matrix.
        initial_probs : array-like of shape (K,), optional
            Initial distribution; uniform if omitted.
        durations : array-like of shape (K, max_duration), optional
            Completed-stay histogram enabling the time-in-letter refinement.
        dtype : torch.dtype
            Floating dtype of the tensors.
        **kwargs
            Other constructor parameters (``duration_concentration``, ...).

        Returns
        -------
        TransitionTable
            A fitted table whose ``counts_`` are zero.
        """
        P = torch.as_tensor(probs, dtype=dtype)
        if P.dim() != 2 or P.shape[0] != P.shape[1] or (P < 0).any():
            raise ValueError(
                f"probs must be a non-negative square matrix of shape (K, K); got shape "
                f"{tuple(P.shape)}"
            )
        if not torch.allclose(P.sum(-1), torch.ones((), dtype=dtype), atol=1e-6):
            raise ValueError(f"probs rows must sum to 1; got row sums {P.sum(-1).tolist()}")
        K = P.shape[0]
        table = cls(n_letters=K, durations=durations is not None, dtype=dtype, **kwargs)
        table._validate_params()
        table.n_letters_ = K
        table.counts_ = torch.zeros(K, K, dtype=dtype)
        table.initial_counts_ = torch.zeros(K, dtype=dtype)
        table.probs_ = P / P.sum(-1, keepdim=True)
        if initial_probs is None:
            table.initial_probs_ = torch.full((K,), 1.0 / K, dtype=dtype)
        else:
            p0 = torch.as_tensor(initial_probs, dtype=dtype)
            if p0.shape != (K,) or (p0 < 0).any() or abs(float(p0.sum()) - 1.0) > 1e-6:
                raise ValueError(
                    f"initial_probs must be a probability vector of shape ({K},); got {p0.tolist()}"
                )
            table.initial_probs_ = p0 / p0.sum()
        table.jump_probs_ = table._jump_probs(table.probs_)
        if durations is not None:
            hist = torch.as_tensor(durations, dtype=dtype)
            if hist.dim() != 2 or hist.shape[0] != K or (hist < 0).any():
                raise ValueError(
                    f"durations must be a non-negative array of shape ({K}, max_duration); got "
                    f"shape {tuple(hist.shape)}"
                )
            taus = torch.arange(1, hist.shape[1] + 1)
            max_stay = torch.where(hist > 0, taus, torch.zeros_like(taus)).max(-1).values
            table._set_hazard(hist, max_stay)
        table._validate_fitted()
        return table

    def _validate_params(self) -> None:
        if self.n_letters is not None:
            check_scalar(self.n_letters, "n_letters", numbers.Integral, low=1)
        check_scalar(self.concentration, "concentration", numbers.Real, low=0.0)
        check_option(self.durations, "durations", (True, False))
        check_scalar(self.duration_concentration, "duration_concentration", numbers.Real, low=0.0)
        check_option(self.monotone_hazard, "monotone_hazard", (True, False))
        if not (isinstance(self.dtype, torch.dtype) and self.dtype.is_floating_point):
            raise TypeError(f"dtype must be a floating torch.dtype; got {self.dtype!r}")

    def _set_tables(self, counts: np.ndarray, initial: np.ndarray) -> None:
        K = counts.shape[0]
        c = float(self.concentration)
        self.n_letters_ = K
        self.counts_ = torch.as_tensor(counts, dtype=self.dtype)
        self.initial_counts_ = torch.as_tensor(initial, dtype=self.dtype)
        self.probs_ = self._normalise(self.counts_ + c)
        self.initial_probs_ = self._normalise(self.initial_counts_ + c)
        self.jump_probs_ = self._jump_probs(self.probs_)

    @staticmethod
    def _normalise(t: torch.Tensor) -> torch.Tensor:
        # Rows with no data and no prior mass carry no information: uniform.
        total = t.sum(-1, keepdim=True)
        uniform = torch.full_like(t, 1.0 / t.shape[-1])
        return torch.where(total > 0, t / total.clamp_min(torch.finfo(t.dtype).tiny), uniform)

    @staticmethod
    def _jump_probs(probs: torch.Tensor) -> torch.Tensor:
        K = probs.shape[-1]
        eye = torch.eye(K, dtype=probs.dtype)
        if K == 1:
            return eye
        off = probs * (1 - eye)
        total = off.sum(-1, keepdim=True)
        fallback = (1 - eye) / (K - 1)
        return torch.where(
            total > 0, off / total.clamp_min(torch.finfo(probs.dtype).tiny), fallback
        )

    def _fit_durations(self, seqs: list[np.ndarray], K: int) -> None:
        completed: list[tuple[int, int]] = []
        max_stay = np.zeros(K, dtype=np.int64)
        for s in seqs:
            change = np.flatnonzero(s[1:] != s[:-1]) + 1
            starts = np.concatenate([[0], change])
            lengths = np.diff(np.concatenate([starts, [len(s)]]))
            letters = s[starts]
            np.maximum.at(max_stay, letters, lengths)
            # The last stay of a sequence is censored: it lasted at least this
            # long but was never seen to end, so it only bounds max_stay_.
            completed.extend(zip(letters[:-1].tolist(), lengths[:-1].tolist(), strict=True))
        T = max(1, int(max_stay.max()))
        hist = np.zeros((K, T))
        for letter, length in completed:
            hist[letter, length - 1] += 1
        self._set_hazard(torch.as_tensor(hist, dtype=self.dtype), torch.as_tensor(max_stay))

    def _set_hazard(self, hist: torch.Tensor, max_stay: torch.Tensor) -> None:
        K, T = hist.shape
        c = float(self.duration_concentration)
        taus = torch.arange(1, T + 1)
        support = taus[None, :] <= max_stay[:, None]
        pmf = torch.where(support, hist + c, torch.zeros_like(hist))
        total = pmf.sum(-1, keepdim=True)
        # Survival S(tau) = P(stay >= tau); hazard = pmf / S. Beyond the longest
        # stay the hazard is 1: a longer stay was never seen.
        survival = pmf.flip(-1).cumsum(-1).flip(-1)
        hazard = torch.where(
            support & (survival > 0), pmf / survival.clamp_min(1e-300), torch.ones_like(pmf)
        )
        if self.monotone_hazard:
            hazard = torch.cummax(hazard, dim=-1).values
        # Letters never seen to stay (or with no smoothing mass) keep the
        # Markov (geometric) hazard 1 - P(i -> i).
        markov = (1.0 - torch.diagonal(self.probs_)).unsqueeze(-1).expand(K, T)
        has_pmf = (total > 0).expand(K, T)
        self.durations_ = hist
        self.max_stay_ = max_stay.to(torch.int64)
        self.max_duration_ = T
        self.hazard_ = torch.where(has_pmf, hazard, markov).clamp(0.0, 1.0)

    def _validate_fitted(self) -> None:
        if not gdbn.is_validation_enabled():
            return
        one = torch.ones((), dtype=self.dtype)
        for name in ("probs_", "initial_probs_", "jump_probs_"):
            t = getattr(self, name)
            if (t < 0).any() or not torch.allclose(t.sum(-1), one, atol=1e-9):
                raise ValueError(f"{name} must be non-negative with rows summing to 1; got {t}")
        if getattr(self, "hazard_", None) is not None:
            h = self.hazard_
            if (h < 0).any() or (h > 1).any() or not torch.isfinite(h).all():
                raise ValueError(f"hazard_ must lie in [0, 1]; got {h}")

    # -------------------------------------------------------------- queries

    def _check_letters(self, letters: Any, name: str) -> torch.Tensor:
        check_is_fitted(self, ["probs_"])
        t = torch.as_tensor(letters)
        if t.dtype.is_floating_point or t.dtype == torch.bool:
            raise TypeError(f"{name} must hold integer letters; got dtype {t.dtype}")
        t = t.to(torch.int64)
        if (
            gdbn.is_validation_enabled()
            and t.numel()
            and (t.min() < 0 or t.max() >= self.n_letters_)
        ):
            raise ValueError(
                f"{name} must lie in [0, {self.n_letters_}); got values in "
                f"[{int(t.min())}, {int(t.max())}]"
            )
        return t

    def predictive(self, prev_letter: Any) -> dist.Categorical:
        """Distribution of the next letter given the previous one.

        Parameters
        ----------
        prev_letter : int or LongTensor of shape (...)
            Previous letters ``S_{t-1}``.

        Returns
        -------
        pyro.distributions.Categorical
            Batch shape ``(...)`` over ``K`` letters (a
            :class:`torch.distributions.Categorical` subclass).
        """
        prev = self._check_letters(prev_letter, "prev_letter")
        return dist.Categorical(probs=self.probs_[prev])

    def transition_probs_given_duration(self, prev_letter: Any, duration: Any) -> torch.Tensor:
        """Time-in-letter transition rows ``P(S_t | S_{t-1} = i, tau)``.

        With hazard ``h = hazard_[i, tau - 1]`` the row is
        ``(1 - h) * onehot(i) + h * jump_probs_[i]``: the longer a letter has
        been held, the likelier the jump, and past ``max_stay_[i]`` the letter is
        always left.

        Parameters
        ----------
        prev_letter : int or LongTensor of shape (...)
            Previous letters ``i``.
        duration : int or LongTensor of shape (...)
            Steps already spent in ``i`` (``tau >= 1``), broadcast with ``prev_letter``.

        Returns
        -------
        Tensor of shape (..., K)
            Rows summing to one.
        """
        prev = self._check_letters(prev_letter, "prev_letter")
        if getattr(self, "hazard_", None) is None:
            raise NotFittedError(
                "transition_probs_given_duration needs time-in-letter statistics: fit with "
                "durations=True (got durations=False)"
            )
        tau = torch.as_tensor(duration, dtype=torch.int64)
        prev, tau = torch.broadcast_tensors(prev, tau)
        h = self.hazard_[prev, tau.clamp(1, self.max_duration_) - 1].unsqueeze(-1)
        stay = torch.nn.functional.one_hot(prev, self.n_letters_).to(self.dtype)
        return (1.0 - h) * stay + h * self.jump_probs_[prev]

    def log_prob(self, sequence: Any, use_durations: bool = False) -> torch.Tensor:
        """Log probability of letter sequences under the table.

        Parameters
        ----------
        sequence : array-like of int of shape (..., T)
            One sequence or a batch of equal-length sequences.
        use_durations : bool
            Use the time-in-letter transitions instead of ``probs_``.

        Returns
        -------
        Tensor of shape (...)
            ``log P(S_0) + sum_t log P(S_t | S_{t-1} [, tau_{t-1}])``.
        """
        s = self._check_letters(sequence, "sequence")
        if s.dim() == 0 or s.shape[-1] == 0:
            raise ValueError(f"sequence must have shape (..., T) with T >= 1; got {tuple(s.shape)}")
        lp = torch.log(self.initial_probs_[s[..., 0]])
        if s.shape[-1] == 1:
            return lp
        prev, nxt = s[..., :-1], s[..., 1:]
        if use_durations:
            tau = run_lengths(s)[..., :-1]
            rows = self.transition_probs_given_duration(prev, tau)
            step = rows.gather(-1, nxt.unsqueeze(-1)).squeeze(-1)
        else:
            step = self.probs_[prev, nxt]
        return lp + torch.log(step).sum(-1)

    def sample(
        self,
        n_steps: int,
        n_sequences: int | None = None,
        *,
        generator: torch.Generator | None = None,
        use_durations: bool = False,
    ) -> torch.Tensor:
        """Draw letter sequences from the table.

        Parameters
        ----------
        n_steps : int
            Sequence length ``T``.
        n_sequences : int, optional
            Batch size; omitted gives a single sequence.
        generator : torch.Generator, optional
            Source of randomness.
        use_durations : bool
            Sample from the time-in-letter transitions.

        Returns
        -------
        LongTensor of shape (T,) or (n_sequences, T)
        """
        check_is_fitted(self, ["probs_"])
        check_scalar(n_steps, "n_steps", numbers.Integral, low=1)
        n = (
            1
            if n_sequences is None
            else check_scalar(n_sequences, "n_sequences", numbers.Integral, low=1)
        )
        out = torch.empty(n, n_steps, dtype=torch.int64)
        out[:, 0] = sample_categorical(self.initial_probs_.expand(n, -1), generator)
        tau = torch.ones(n, dtype=torch.int64)
        for t in range(1, n_steps):
            prev = out[:, t - 1]
            rows = (
                self.transition_probs_given_duration(prev, tau)
                if use_durations
                else self.probs_[prev]
            )
            out[:, t] = sample_categorical(rows, generator)
            tau = torch.where(out[:, t] == prev, tau + 1, torch.ones_like(tau))
        return out[0] if n_sequences is None else out

    def __repr__(self) -> str:
        K = getattr(self, "n_letters_", self.n_letters)
        return f"{type(self).__name__}(n_letters={K}, concentration={self.concentration})"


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
