"""Fitting a GDBN: vocabulary, letters, transition table, then the variant's fit hooks.

This module owns :class:`GDBNFitting`, the part of :class:`gdbn.base.GDBN`
that learns parameters from raw sequences. :meth:`~GDBNFitting.fit` turns
every sequence into generalized states (the variant's ``letter_features``),
learns or reads the letters, counts the transition table, and then calls two
public hooks that a variant overrides to learn what its own levels need
(``docs/design.md``, "The model is the engine"):

* :meth:`~GDBNFitting.fit_dynamics` - the continuous level (default: the
  per-letter drift ``U_S``, ``A = I``, the pooled residual covariance ``Q`` and
  the prior covariance of ``x_0``);
* :meth:`~GDBNFitting.fit_observation` - the observation level (default:
  ``H = I`` and ``R``).

A variant sets its extra fitted attributes (ending in ``_``) inside these
hooks, on itself, so no code outside the class ever writes them.

References
----------
Krayani et al., Section III-B (vocabulary, tables and dynamics of a GDBN).
"""

from __future__ import annotations

import numbers
from typing import Any

import numpy as np
import torch

import gdbn
from gdbn._checks import check_is_fitted, check_option, check_scalar
from gdbn.gng import letter_statistics
from gdbn.kalman import as_covariance
from gdbn.transitions import TransitionTable, as_letter_sequences

__all__ = ["FITTED", "GDBNFitting"]

FITTED = ("table_", "letter_means_", "letter_covs_")


class GDBNFitting:
    """Fitting of :class:`~gdbn.base.GDBN` (a mixin; see that class for the parameters)."""

    def _features(self, sequence: Any, *, allow_nan: bool) -> torch.Tensor:
        f = torch.as_tensor(self.letter_features(sequence), dtype=torch.float64)
        if f.dim() != 2 or f.shape[0] == 0:
            raise ValueError(
                f"{type(self).__name__}.letter_features must return shape (T, d) with T >= 1; got "
                f"{tuple(f.shape)}"
            )
        d = getattr(self, "n_features_", None)
        if d is not None and f.shape[1] != d:
            raise ValueError(
                f"letter_features must return {d} features, as in fit; got {f.shape[1]}"
            )
        bad = torch.isinf(f) if allow_nan else ~torch.isfinite(f)
        if bad.any():
            what = (
                "infinite (NaN marks a missing value)"
                if allow_nan
                else ("non-finite (training sequences must be finite)")
            )
            raise ValueError(
                f"letter_features must return finite values; got {int(bad.sum())} {what} values"
            )
        return f

    def _letters(self, X: np.ndarray, feats: list[torch.Tensor], letters: Any) -> tuple:
        # Learned (growing neural gas) or given letters, and their Gaussians.
        if letters is None:
            vocab = self.vocabulary().fit(X)
            labels = vocab.predict(X)
            return vocab, labels, vocab.n_letters_, vocab.means_, vocab.covariances_, vocab.counts_
        seqs = as_letter_sequences(list(letters))
        if [len(s) for s in seqs] != [len(f) for f in feats]:
            raise ValueError(
                f"letters must match the sequences' lengths "
                f"{[len(f) for f in feats]}; got {[len(s) for s in seqs]}"
            )
        labels = np.concatenate(seqs)
        K = int(labels.max()) + 1
        means, covs, counts = letter_statistics(X, labels, K, self.reg_covar)
        return None, labels, K, means, covs, counts

    def fit(self, sequences: Any, letters: Any = None) -> Any:
        """Learn vocabulary, transition table and the levels' parameters.

        After the letters are known, :meth:`fit_dynamics` and then
        :meth:`fit_observation` are called: override them (calling ``super()``
        if the base's parameters are still wanted) to learn a variant's own
        parameters, e.g. a constant-velocity ``A`` or an emission table.

        Parameters
        ----------
        sequences : list of array-like
            Raw training sequences (nominal data), each turned into
            generalized states by :meth:`letter_features`.
        letters : list of array-like of int, optional
            Known letters of every step (e.g. region indices of a plan); when
            given the vocabulary is not learned and the letter Gaussians are the
            per-letter statistics of the features.

        Returns
        -------
        GDBN
            ``self``, fitted.
        """
        check_scalar(self.max_letters, "max_letters", numbers.Integral, low=2)
        check_scalar(self.reg_covar, "reg_covar", numbers.Real, low=0.0)
        check_option(self.durations, "durations", (True, False))
        if (
            isinstance(sequences, (str, bytes))
            or not hasattr(sequences, "__len__")
            or not len(sequences)
        ):
            raise ValueError(
                f"sequences must be a non-empty list of raw sequences; got {sequences!r}"
            )
        self.n_features_ = None
        feats = [self._features(s, allow_nan=False) for s in sequences]
        dims = {f.shape[1] for f in feats}
        if len(dims) != 1:
            raise ValueError(
                f"letter_features must return the same number of features for every "
                f"sequence; got {sorted(dims)}"
            )
        X = torch.cat(feats).numpy()
        vocab, labels, K, means, covs, counts = self._letters(X, feats, letters)
        letter_seqs = np.split(labels, np.cumsum([len(f) for f in feats])[:-1])
        self.vocabulary_ = vocab
        self.n_letters_ = K
        self.n_features_ = X.shape[1]
        self.letter_means_ = torch.as_tensor(means, dtype=torch.float64)
        self.letter_covs_ = torch.as_tensor(covs, dtype=torch.float64)
        self.letter_counts_ = torch.as_tensor(counts, dtype=torch.float64)
        self.table_ = TransitionTable(
            n_letters=K, concentration=self.concentration, durations=self.durations
        ).fit(letter_seqs)
        seqs = [torch.as_tensor(s, dtype=torch.int64) for s in letter_seqs]
        self.fit_dynamics(feats, seqs)
        observations = [self._observation_rows(s, f) for s, f in zip(sequences, feats, strict=True)]
        self.fit_observation(feats, seqs, observations)
        if gdbn.is_validation_enabled():
            self._validate_fitted()
        return self

    def fit_dynamics(self, features: list[torch.Tensor], letters: list[torch.Tensor]) -> None:
        """Fit hook: learn the continuous level once the letters are known.

        The default fits the base's ``x_t = A x_{t-1} + U_S + w`` with
        ``A = I``: ``drift_`` (``U_S``, the mean step of each letter),
        ``transition_matrix_``, ``process_cov_`` (``Q``, pooled residual
        covariance) and ``initial_cov_`` (pooled within-letter covariance).
        Override it to learn other dynamics (e.g. a constant-velocity
        ``transition_matrix_``, which the base's :meth:`state_dist` and the
        Kalman path then use) and set the results on ``self``.

        Parameters
        ----------
        features : list of Tensor of shape (T_k, d)
            Generalized states of every training sequence.
        letters : list of LongTensor of shape (T_k,)
            Their letters.
        """
        d, K = self.n_features_, self.n_letters_
        eye = torch.eye(d, dtype=torch.float64)
        steps = [f[1:] - f[:-1] for f in features if len(f) > 1]
        to = [s[1:] for s in letters if len(s) > 1]
        self.transition_matrix_ = eye
        if steps:
            dx, S = torch.cat(steps), torch.cat(to)
            n_S = torch.bincount(S, minlength=K).to(torch.float64)
            sums = torch.zeros(K, d, dtype=torch.float64).index_add_(0, S, dx)
            self.drift_ = sums / n_S.clamp_min(1.0).unsqueeze(-1)
            resid = dx - self.drift_[S]
            Q = resid.T @ resid / max(len(resid), 1)
        else:
            self.drift_ = torch.zeros(K, d, dtype=torch.float64)
            Q = torch.zeros(d, d, dtype=torch.float64)
        self.process_cov_ = 0.5 * (Q + Q.T) + self.reg_covar * eye
        counts = self.letter_counts_
        within = (counts[:, None, None] * self.letter_covs_).sum(0) / counts.sum()
        self.initial_cov_ = 0.5 * (within + within.T)

    def fit_observation(
        self,
        features: list[torch.Tensor],
        letters: list[torch.Tensor],
        observations: list[torch.Tensor],
    ) -> None:
        """Fit hook: learn the observation level (called after :meth:`fit_dynamics`).

        The default observes the generalized state: ``observation_matrix_``
        ``H = I`` and ``observation_cov_`` ``R`` (the ``observation_cov``
        parameter, else ``Q``). Override it with :meth:`observation_dist` to
        learn e.g. an emission table of a discrete observation.

        Parameters
        ----------
        features : list of Tensor of shape (T_k, d)
        letters : list of LongTensor of shape (T_k,)
        observations : list of Tensor of shape (T_k, ...)
            What the ``z_t`` sites observe (:meth:`observation_data`).
        """
        d = self.n_features_
        self.observation_matrix_ = torch.eye(d, dtype=torch.float64)
        if self.observation_cov is None:
            self.observation_cov_ = self.process_cov_.clone()
        else:
            self.observation_cov_ = as_covariance(self.observation_cov, d, "observation_cov")

    def _validate_fitted(self) -> None:
        K, d = self.n_letters_, self.n_features_
        H = getattr(self, "observation_matrix_", None)
        m = d if H is None else H.shape[0]
        expected = {
            "letter_means_": (K, d),
            "letter_covs_": (K, d, d),
            "drift_": (K, d),
            "process_cov_": (d, d),
            "observation_cov_": (m, m),
            "initial_cov_": (d, d),
        }
        for name, shape in expected.items():
            value = getattr(self, name, None)
            if value is None and name not in FITTED:
                continue  # a variant whose hooks replace this level
            if tuple(value.shape) != shape or not torch.isfinite(value).all():
                raise ValueError(
                    f"{name} must be finite with shape {shape}; got {tuple(value.shape)}"
                )
            if name != "drift_" and name != "letter_means_":
                if (torch.linalg.cholesky_ex(value)[1] > 0).any():
                    raise ValueError(f"{name} must be positive definite; got {value}")

    def encode(self, sequence: Any) -> torch.Tensor:
        """Letters of a raw sequence (nearest letter of each generalized state).

        Parameters
        ----------
        sequence : array-like
            Raw sequence, finite.

        Returns
        -------
        LongTensor of shape (T,)
        """
        check_is_fitted(self, FITTED)
        f = self._features(sequence, allow_nan=False)
        if self.vocabulary_ is not None:
            return torch.as_tensor(self.vocabulary_.predict(f.numpy()))
        # Known letters: Mahalanobis-nearest letter Gaussian.
        L = torch.linalg.cholesky(self.letter_covs_)
        diff = (f.unsqueeze(-2) - self.letter_means_).unsqueeze(-1)
        white = torch.linalg.solve_triangular(L, diff, upper=False).squeeze(-1)
        return white.pow(2).sum(-1).argmin(-1)
