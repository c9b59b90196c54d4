"""Letter transition tables of a GDBN, with optional time-in-letter refinement.

This module owns :class:`TransitionTable`: the discrete level of a GDBN,
``P(S_t | S_{t-1})``, counted from letter sequences with a symmetric Dirichlet
prior, and its semi-Markov refinement in which the probability of leaving a
letter depends on the time already spent in it. The refinement comes from the
empirical histogram of completed stays (Dirichlet-smoothed, censored final
stays counted as "at least this long"): the hazard ``h_i(tau)`` of leaving
letter ``i`` after ``tau`` steps grows up to 1 at the longest stay seen in
training, so a particle that outstays every training example must jump.

Tensor outputs have the table's ``dtype`` (float64 by default). The table is
a scikit-learn estimator, shows its letter graph as a :class:`networkx.DiGraph`
(``to_networkx``) and has a state dict (:mod:`gdbn.state`; ``docs/design.md``,
"State dicts"). Sampling and scoring stay on the probability tensors: they run
once per step for thousands of particles.

References
----------
Krayani et al., Section III-B (GDBN dictionaries) and eq. (15),
``pi(l_t) = P(l_t | l_{t-1}, w_k)`` (numbered as in ``docs/design.md``,
"Equation numbering"); the time-in-letter matrices follow the Markov jump
particle filter literature (Baydoun et al. 2018).
"""

from __future__ import annotations

import numbers
from typing import Any

import networkx as nx
import numpy as np
import pyro.distributions as dist
import torch
from sklearn.base import BaseEstimator, DensityMixin

import gdbn
from gdbn._checks import NotFittedError, check_is_fitted, check_option, check_scalar
from gdbn.sequences import as_letter_sequences, run_lengths, sample_categorical, stay_histogram
from gdbn.state import check_arrays, check_config, check_shapes, make_config, to_tensor

__all__ = ["TransitionTable", "as_letter_sequences", "run_lengths", "sample_categorical"]


class TransitionTable(DensityMixin, BaseEstimator):
    """Dirichlet-smoothed Markov (and semi-Markov) table over letters.

    A scikit-learn density estimator over letter sequences: ``__init__`` only
    stores its arguments, ``fit`` returns ``self``, :meth:`score` is the mean
    log-likelihood of sequences.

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
    prior_floor_ : Tensor of shape (K,)
        Probability that the prior alone gives a transition never observed
        from letter ``i``: ``c / (N_i + K c)`` with ``N_i = counts_[i].sum()``
        (uniform ``1 / K`` for an unseen row); 0 for a table built from known
        probabilities (:meth:`from_probs`).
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

    def fit(self, sequences: Any, y: Any = None) -> TransitionTable:
        """Count transitions (and stays) in letter sequences.

        Parameters
        ----------
        sequences : list of array-like of int, each of shape (T_k,)
            Letter sequences; empty ones are skipped.
        y : None
            Ignored; present for scikit-learn compatibility.

        Returns
        -------
        TransitionTable
            ``self``, fitted.
        """
        self._check_params()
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
            hist, max_stay = stay_histogram(seqs, K)
            self._set_hazard(torch.as_tensor(hist, dtype=self.dtype), torch.as_tensor(max_stay))
        self._validate_fitted()
        return self

    @classmethod
    def from_probs(
        cls,
        probs: Any,
        initial_probs: Any = None,
        *,
        durations: Any = None,
        counts: Any = None,
        initial_counts: Any = None,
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
        counts : array-like of shape (K, K), optional
            Transition counts behind ``probs`` (kept as ``counts_`` for the
            record; ``probs`` is not recomputed from them). Zero if omitted.
        initial_counts : array-like of shape (K,), optional
            Counts of first letters, likewise; zero if omitted.
        dtype : torch.dtype
            Floating dtype of the tensors.
        **kwargs
            Other constructor parameters (``duration_concentration``, ...).

        Returns
        -------
        TransitionTable
            A fitted table (``prior_floor_`` zero: every positive probability
            is a possible transition).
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
        table._check_params()
        table.n_letters_ = K
        table.counts_ = table._given_counts(counts, "counts", (K, K))
        table.initial_counts_ = table._given_counts(initial_counts, "initial_counts", (K,))
        table.prior_floor_ = torch.zeros(K, dtype=dtype)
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

    def _given_counts(self, value: Any, name: str, shape: tuple[int, ...]) -> torch.Tensor:
        if value is None:
            return torch.zeros(shape, dtype=self.dtype)
        t = torch.as_tensor(value, dtype=self.dtype).clone()
        if tuple(t.shape) != shape or (t < 0).any():
            raise ValueError(
                f"{name} must be non-negative of shape {shape}; got shape {tuple(t.shape)}"
            )
        return t

    def _check_params(self) -> None:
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
        # What the prior alone gives an unobserved transition, computed as
        # _normalise does (same total, same division) so that it equals those
        # entries bit for bit; uniform rows when there is no mass at all.
        total = (self.counts_ + c).sum(-1)
        self.prior_floor_ = torch.where(
            total > 0,
            c / total.clamp_min(torch.finfo(self.dtype).tiny),
            torch.full_like(total, 1.0 / K),
        )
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

    def to_networkx(self, threshold: float | None = None) -> nx.DiGraph:
        """Return the letter graph: edge ``i -> j`` weighted by ``P(S_t = j | S_{t-1} = i)``.

        Parameters
        ----------
        threshold : float in [0, 1], optional
            Keep the edges with ``probs_[i, j] > threshold``. By default the
            threshold of row ``i`` is the prior's floor ``prior_floor_[i]``, so
            a fitted table keeps exactly its observed transitions (with
            ``c > 0`` an observed one has at least ``(1 + c) / (N_i + K c)``)
            and a table of known probabilities every positive one.

        Returns
        -------
        networkx.DiGraph
            Nodes ``0..K-1`` with ``initial`` (``initial_probs_``); edges with
            ``weight`` (the probability) and ``count`` (``counts_``).
        """
        check_is_fitted(self, ["probs_"])
        if threshold is None:
            floor = self.prior_floor_[:, None]
        else:
            floor = check_scalar(threshold, "threshold", numbers.Real, low=0.0, high=1.0)
        graph = nx.DiGraph()
        graph.add_nodes_from(
            (i, {"initial": float(p)}) for i, p in enumerate(self.initial_probs_.tolist())
        )
        for i, j in torch.nonzero(self.probs_ > floor).tolist():
            graph.add_edge(i, j, weight=float(self.probs_[i, j]), count=float(self.counts_[i, j]))
        return graph

    def state_dict(self) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
        """Return the fitted table as tensors and a strict-JSON config (:mod:`gdbn.state`).

        Returns
        -------
        arrays : dict of str to Tensor
            ``counts``, ``probs``, ``jump_probs`` (K, K), ``initial_counts``,
            ``initial_probs``, ``prior_floor`` (K,); with the time-in-letter
            refinement also ``durations``, ``hazard`` (K, max_duration) and
            ``max_stay`` (K,).
        config : dict
            Kind, schema, params and ``n_letters``, ``max_duration`` (None
            without the refinement).
        """
        check_is_fitted(self, ["probs_"])
        names = ["counts", "initial_counts", "probs", "initial_probs", "jump_probs", "prior_floor"]
        hazard = getattr(self, "hazard_", None) is not None
        if hazard:
            names += ["durations", "max_stay", "hazard"]
        arrays = {name: to_tensor(getattr(self, f"{name}_")) for name in names}
        fitted = {
            "n_letters": self.n_letters_,
            "max_duration": self.max_duration_ if hazard else None,
        }
        return arrays, make_config(self, fitted)

    @classmethod
    def from_state_dict(cls, arrays: dict[str, Any], config: dict[str, Any]) -> TransitionTable:
        """Rebuild a fitted table from :meth:`state_dict` output.

        Parameters
        ----------
        arrays : dict of str to Tensor
        config : dict

        Returns
        -------
        TransitionTable
            The same tensors bit for bit (cast to the table's ``dtype``).

        Raises
        ------
        ValueError
            If the kind or schema differ, or an array is missing or misshapen.
        """
        self = cls(**check_config(config, cls.__name__))
        self._check_params()
        f = config["fitted"]
        K, T = int(f.get("n_letters", -1)), f.get("max_duration")
        shapes = {
            "counts": (K, K),
            "initial_counts": (K,),
            "probs": (K, K),
            "initial_probs": (K,),
            "jump_probs": (K, K),
            "prior_floor": (K,),
        }
        if T is not None:
            shapes.update(durations=(K, int(T)), max_stay=(K,), hazard=(K, int(T)))
        t = check_arrays(arrays, shapes, cls.__name__)
        check_shapes(t, shapes)
        self.n_letters_ = K
        for name, value in t.items():
            dtype = torch.int64 if name == "max_stay" else self.dtype
            setattr(self, f"{name}_", value.to(dtype).clone())
        if T is not None:
            self.max_duration_ = int(T)
        self._validate_fitted()
        return self

    def score(self, sequences: Any, y: Any = None) -> float:
        """Mean log-likelihood of letter sequences (scikit-learn's ``score``).

        Parameters
        ----------
        sequences : list of array-like of int, each of shape (T_k,)
            Letter sequences; empty ones are skipped.
        y : None
            Ignored.

        Returns
        -------
        float
            ``mean_k log P(sequence_k)`` under ``probs_``.
        """
        check_is_fitted(self, ["probs_"])
        seqs = [s for s in as_letter_sequences(sequences, self.n_letters_) if len(s)]
        return float(torch.stack([self.log_prob(torch.as_tensor(s)) for s in seqs]).mean())

    def __sklearn_is_fitted__(self) -> bool:
        return getattr(self, "probs_", None) is not None
