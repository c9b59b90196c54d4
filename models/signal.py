"""Dictionary 3: signal letters, the jammer indicator and the streaming jamming detector.

This module owns the paper's third dictionary. The generalized signal state is
``gamma_t = [Gamma_t, dGamma_t]`` (measured SINR in dB and its per-step
difference, ``dGamma_0 = 0`` as in the dataset's ``dsinr_db`` column). Every
training step has a *kind*, the pair ``(J_{t-1}, J_t)`` of jammer indicators:
nominal ``(0, 0)``, entry ``(0, 1)``, jammed ``(1, 1)`` and exit ``(1, 0)``.
A growing neural gas per kind learns its letters; ``Upsilon_0`` (letters of
nominal conditions) is the nominal kind's, ``Upsilon_1`` (letters of jamming)
the union of the entry, jammed and exit kinds'. Each letter is therefore
emitted under one value of ``J_t`` only (exit letters under ``J_t = 0``),
which is what makes the hierarchy exact:

* :class:`SignalGDBN` - the GDBN over the union vocabulary; its letter table
  is ``P(S_t | S_{t-1}) = P(J_t | J_{t-1}) P_{J_t}(S_t | S_{t-1})`` with
  ``J`` read off the letters, so the framework (check_gdbn, the Markov jump
  particle filter) applies unchanged;
* :class:`SignalDictionary` - the fitted dictionary: the explicit Pyro model
  ``J_t -> letter_t -> x_t -> z_t`` of Fig. 4(c), ``fit_dataset`` on a
  demonstration dataset (with calibration of the detection threshold on
  held-out nominal streams), ``state_dict`` / ``from_state_dict``;
* :class:`SignalDetector` - the online detector: an exact forward filter over
  letters (the letter level of the GDBN, no particles) giving
  ``P(J_t = 1 | z_{0:t})`` and the signal abnormality ``A_t^sig`` of eq. (18),
  with a persistence rule; NaN / inf samples are skipped and counted.

References
----------
Krayani et al., Section III-A (Dictionary 3, ``Upsilon_0``, ``Upsilon_1``),
Section III-B and Fig. 4(c) (the GDBN), eq. (18) (``A_t^sig``; numbered as in
DESIGN.md).
"""

from __future__ import annotations

import contextlib
import json
import math
import numbers
import time
from typing import Any, NamedTuple

import numpy as np
import pyro
import pyro.distributions as dist
import torch
from pyro import poutine

import gdbn
from gdbn._checks import check_is_fitted, check_scalar
from gdbn.base import GDBN, sample_site_families
from gdbn.gng import GrowingNeuralGas, letter_statistics
from gdbn.kalman import as_covariance
from gdbn.transitions import TransitionTable

__all__ = [
    "KIND_NAMES",
    "DetectionBlock",
    "DetectionInfo",
    "SignalDetector",
    "SignalDictionary",
    "SignalGDBN",
    "calibrate_threshold",
    "signal_features",
    "transition_kinds",
]

#: Names of the four step kinds ``(J_{t-1}, J_t)``: (0,0), (0,1), (1,1), (1,0).
KIND_NAMES = ("nominal", "entry", "jammed", "exit")
# J_{t-1} and J_t of each kind.
_KIND_PREV = np.array([0, 0, 1, 1])
_KIND_J = np.array([0, 1, 1, 0])
# Kind of code 2 J_{t-1} + J_t.
_KIND_OF_CODE = np.array([0, 1, 3, 2])
_EPS = 1e-12  # the floor of probabilities inside logs, as in gdbn.mjpf
_FITTED = ("table_", "letter_means_", "letter_tables_", "jammer_transition_")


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


def _nearest_node(gng: GrowingNeuralGas, X: np.ndarray, chunk: int = 1 << 18) -> np.ndarray:
    # The GNG's own assignment (weighted squared distance), in fewer passes
    # over the data: argmin_k w.n_k^2 - 2 sum_j w_j x_j n_kj. At K = 1000
    # missions this assigns millions of samples.
    w = gng.feature_weights_
    nodes = gng.nodes_
    if X.shape[1] != 2:
        return gng.predict(X)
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


# ------------------------------------------------------------------ the GDBN


class SignalGDBN(GDBN):
    """The signal GDBN over the union vocabulary ``Upsilon_0 u Upsilon_1``.

    Raw training sequences are arrays of shape (T, 2) holding
    ``[sinr_db, jammed]`` (the jammer indicator supervises the vocabulary);
    sequences to filter may be (T,) SINR or the same (T, 2) arrays, whose
    second column is then ignored.

    Parameters
    ----------
    max_nominal_letters : int
        Largest ``Upsilon_0`` (GNG on nominal steps).
    max_jammed_letters : int
        Largest set of jammed letters (GNG on steps inside a jammer disk).
    max_transition_letters : int
        Largest set of entry letters and of exit letters (one GNG each).
    vocabulary_params : dict, optional
        Extra :class:`~gdbn.gng.GrowingNeuralGas` parameters of every kind.
    concentration : float
        Symmetric Dirichlet prior of every letter-table row, spread over the
        letters the row can reach (its structural support), so smoothing
        never lets a nominal step emit a jammed letter.
    jammer_concentration : float
        Dirichlet prior of the rows of ``P(J_t | J_{t-1})`` and of ``P(J_0)``.
    max_vocabulary_samples : int
        Samples per kind that the GNG sees (a seeded subsample); every sample
        is then assigned to its letter for the tables and letter Gaussians.
    sinr_noise_db : float
        Standard deviation ``sigma`` of the SINR measurement noise; the
        observation covariance of ``[Gamma, dGamma]`` is
        ``sigma^2 [[1, 1], [1, 2]]`` (a white noise and its difference).
    observation_cov : array-like of shape (2, 2), optional
        Overrides that ``R``.
    reg_covar : float
        Diagonal regularisation of every fitted covariance.
    random_state : int
        Seed of the subsampling and of the vocabulary learners.

    Attributes
    ----------
    letter_kinds_ : LongTensor of shape (K,)
        Kind of each letter (index into :data:`KIND_NAMES`); letters are
        stored kind by kind.
    letter_jammed_ : BoolTensor of shape (K,)
        ``J_t`` under which the letter is emitted (entry and jammed letters).
    letter_tables_ : Tensor of shape (2, K, K)
        ``P_j(S_t = k | S_{t-1} = i) = P(S_t = k | S_{t-1} = i, J_t = j)``;
        ``P_0`` is the nominal hypothesis' table, ``P_1`` the jamming one's.
    letter_initial_ : Tensor of shape (2, K)
        ``P(S_0 | J_0 = j)``.
    jammer_transition_ : Tensor of shape (2, 2)
        ``P(J_t | J_{t-1})``.
    jammer_initial_ : Tensor of shape (2,)
        ``P(J_0)``.
    transition_counts_ : Tensor of shape (2, K, K)
        Observed ``(S_{t-1}, S_t)`` counts split by ``J_t``.
    vocabularies_ : list of GrowingNeuralGas or None
        The four learners (None after :meth:`SignalDictionary.from_state_dict`).
    table_ : TransitionTable
        The letter-level table ``P(J_t | J_{t-1}) P_{J_t}(S_t | S_{t-1})``.
    (and every attribute of :class:`~gdbn.base.GDBN`)

    References
    ----------
    Krayani et al., Section III-A and Fig. 4(c).
    """

    def __init__(
        self,
        *,
        max_nominal_letters: int = 12,
        max_jammed_letters: int = 8,
        max_transition_letters: int = 3,
        vocabulary_params: dict[str, Any] | None = None,
        concentration: float = 1.0,
        jammer_concentration: float = 1.0,
        max_vocabulary_samples: int = 20000,
        sinr_noise_db: float = 1.0,
        observation_cov: Any = None,
        reg_covar: float = 1e-6,
        random_state: int = 0,
    ):
        super().__init__(
            max_letters=max_nominal_letters + max_jammed_letters + 2 * max_transition_letters,
            vocabulary_params=vocabulary_params,
            concentration=concentration,
            durations=False,
            observation_cov=observation_cov,
            reg_covar=reg_covar,
            random_state=random_state,
        )
        self.max_nominal_letters = max_nominal_letters
        self.max_jammed_letters = max_jammed_letters
        self.max_transition_letters = max_transition_letters
        self.jammer_concentration = jammer_concentration
        self.max_vocabulary_samples = max_vocabulary_samples
        self.sinr_noise_db = sinr_noise_db

    # ----------------------------------------------------------- features

    def letter_features(self, sequence: Any) -> torch.Tensor:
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

    # ------------------------------------------------------------ fitting

    def _validate_params(self) -> None:
        for name in ("max_nominal_letters", "max_jammed_letters", "max_transition_letters"):
            check_scalar(getattr(self, name), name, numbers.Integral, low=1)
        check_scalar(self.concentration, "concentration", numbers.Real, low=0.0, include_low=False)
        check_scalar(self.jammer_concentration, "jammer_concentration", numbers.Real, low=0.0)
        check_scalar(self.max_vocabulary_samples, "max_vocabulary_samples", numbers.Integral, low=2)
        check_scalar(self.sinr_noise_db, "sinr_noise_db", numbers.Real, low=0.0, include_low=False)
        check_scalar(self.reg_covar, "reg_covar", numbers.Real, low=0.0)
        check_scalar(self.random_state, "random_state", numbers.Integral, low=0)

    def fit(self, sequences: Any, letters: Any = None) -> SignalGDBN:
        """Learn the four vocabularies, the tables and the per-letter dynamics.

        Parameters
        ----------
        sequences : list of array-like of shape (T_k, 2)
            ``[sinr_db, jammed]`` streams (SINR finite; ``jammed`` 0/1).
        letters : None
            Known letters are not supported: the vocabulary is the point of
            Dictionary 3.

        Returns
        -------
        SignalGDBN
            ``self``, fitted.
        """
        if letters is not None:
            raise ValueError(f"letters must be None for SignalGDBN; got {type(letters).__name__}")
        if (
            isinstance(sequences, (str, bytes))
            or not hasattr(sequences, "__len__")
            or not len(sequences)
        ):
            raise ValueError(
                f"sequences must be a non-empty list of (T, 2) [sinr_db, jammed] arrays; "
                f"got {sequences!r}"
            )
        feats, jams, firsts = [], [], []
        for k, seq in enumerate(sequences):
            a = np.asarray(seq, dtype=np.float64)
            if a.ndim != 2 or a.shape[1] != 2 or a.shape[0] < 1:
                raise ValueError(
                    f"sequences[{k}] must have shape (T, 2) holding [sinr_db, jammed]; got "
                    f"{a.shape}"
                )
            if not np.isin(a[:, 1], (0.0, 1.0)).all():
                raise ValueError(f"sequences[{k}][:, 1] (jammed) must hold 0 or 1")
            feats.append(signal_features(a[:, 0]))
            jams.append(a[:, 1] > 0.5)
            first = np.zeros(a.shape[0], dtype=bool)
            first[0] = True
            firsts.append(first)
        return self._fit_arrays(np.concatenate(feats), np.concatenate(jams), np.concatenate(firsts))

    def _fit_arrays(
        self,
        features: np.ndarray,
        jammed: np.ndarray,
        first: np.ndarray,
        jammer_rows: np.ndarray | None = None,
    ) -> SignalGDBN:
        # The whole fit on concatenated streams: a handful of vectorised
        # passes instead of one Python iteration per stream, which is what
        # keeps K = 1000 missions (6.6 M steps) within seconds.
        self._validate_params()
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
        kinds = transition_kinds(jammed, first)
        per_kind = np.bincount(kinds, minlength=4)
        if (per_kind < 2).any():
            got = ", ".join(f"{k}={c}" for k, c in zip(KIND_NAMES, per_kind, strict=True))
            raise ValueError(
                "Dictionary 3 needs at least 2 training steps of every kind (streams that "
                f"enter and leave jamming); got {got}"
            )
        caps = (
            self.max_nominal_letters,
            self.max_transition_letters,
            self.max_jammed_letters,
            self.max_transition_letters,
        )
        labels = np.empty(n, dtype=np.int64)
        means, covs, counts, letter_kinds, vocabs = [], [], [], [], []
        offset = 0
        for kind in range(4):
            idx = np.flatnonzero(kinds == kind)
            Xk = X[idx]
            rng = np.random.default_rng([int(self.random_state), kind])
            m = min(len(idx), int(self.max_vocabulary_samples))
            sub = np.sort(rng.choice(len(idx), size=m, replace=False)) if m < len(idx) else None
            params: dict[str, Any] = {
                "max_nodes": caps[kind],
                "random_state": int(self.random_state) + kind,
                "feature_weights": "inverse_variance",
                "reg_covar": self.reg_covar,
            }
            params.update(self.vocabulary_params or {})
            gng = GrowingNeuralGas(**params).fit(Xk if sub is None else Xk[sub])
            local = _nearest_node(gng, Xk)
            Kk = gng.n_letters_
            mu, cov, cnt = letter_statistics(Xk, local, Kk, self.reg_covar)
            labels[idx] = local + offset
            means.append(mu)
            covs.append(cov)
            counts.append(cnt)
            letter_kinds.append(np.full(Kk, kind, dtype=np.int64))
            vocabs.append(gng)
            offset += Kk
        K = offset
        letter_kinds_np = np.concatenate(letter_kinds)

        # Letter tables, split by J_t, over consecutive steps of a stream.
        pair = ~first[1:]
        prev, nxt, jt = labels[:-1][pair], labels[1:][pair], jammed[1:][pair].astype(np.int64)
        tcounts = np.bincount((jt * K + prev) * K + nxt, minlength=2 * K * K).reshape(2, K, K)
        icounts = np.zeros((2, K))
        np.add.at(icounts, (jammed[first].astype(np.int64), labels[first]), 1.0)
        # P(J_t | J_{t-1}) and P(J_0) count only the jammer_rows streams (the
        # H0 flights in fit_dataset); every stream by default.
        rows = np.ones(n, dtype=bool) if jammer_rows is None else np.asarray(jammer_rows, bool)
        if rows.shape != (n,):
            raise ValueError(f"jammer_rows must have shape ({n},); got {rows.shape}")
        jpair = pair & rows[1:]
        jcounts = np.bincount(
            2 * jammed[:-1][jpair].astype(np.int64) + jammed[1:][jpair], minlength=4
        ).reshape(2, 2)
        j0 = np.bincount(jammed[first & rows].astype(np.int64), minlength=2)

        self.vocabulary_ = None
        self.vocabularies_ = vocabs
        self._set_fitted(
            letter_means=np.concatenate(means),
            letter_covs=np.concatenate(covs),
            letter_counts=np.concatenate(counts),
            letter_kinds=letter_kinds_np,
            transition_counts=tcounts,
            initial_counts=icounts,
            jammer_counts=jcounts,
            jammer_initial_counts=j0,
        )
        self._fit_signal_dynamics(X, labels, pair)
        if gdbn.is_validation_enabled():
            self._validate_fitted()
        return self

    def _set_fitted(
        self,
        *,
        letter_means: Any,
        letter_covs: Any,
        letter_counts: Any,
        letter_kinds: Any,
        transition_counts: Any,
        initial_counts: Any,
        jammer_counts: Any,
        jammer_initial_counts: Any,
    ) -> None:
        # Tables from counts plus their structural support: the single place
        # where fitted tables are made, so fit and from_state_dict agree bit
        # for bit.
        f64 = torch.float64
        kinds = torch.as_tensor(np.asarray(letter_kinds), dtype=torch.int64)
        K = kinds.shape[0]
        kind_prev = torch.as_tensor(_KIND_PREV)[kinds]
        kind_j = torch.as_tensor(_KIND_J)[kinds]
        # support[j, i, k]: letter k can follow letter i when J_t = j, i.e.
        # kind(k) = (J(i), j).
        support = (kind_prev[None, None, :] == kind_j[None, :, None]) & (
            kind_j[None, None, :] == torch.arange(2)[:, None, None]
        )
        init_support = (kind_prev[None, :] == torch.arange(2)[:, None]) & (
            kind_j[None, :] == torch.arange(2)[:, None]
        )
        c = float(self.concentration)
        tc = torch.as_tensor(np.asarray(transition_counts), dtype=f64)
        ic = torch.as_tensor(np.asarray(initial_counts), dtype=f64)
        tables = torch.where(support, tc + c, torch.zeros_like(tc))
        tables = tables / tables.sum(-1, keepdim=True)
        initial = torch.where(init_support, ic + c, torch.zeros_like(ic))
        initial = initial / initial.sum(-1, keepdim=True)
        cj = float(self.jammer_concentration)
        jt = torch.as_tensor(np.asarray(jammer_counts), dtype=f64) + cj
        jt = jt / jt.sum(-1, keepdim=True)
        j0 = torch.as_tensor(np.asarray(jammer_initial_counts), dtype=f64) + cj
        j0 = j0 / j0.sum()
        if not (torch.isfinite(tables).all() and torch.isfinite(jt).all()):
            raise ValueError(
                "letter tables must be finite; with jammer_concentration = 0 every J_{t-1} "
                "needs observed transitions"
            )
        # The letter-level table P(J_t | J_{t-1}) P_{J_t}(S_t | S_{t-1}), J read
        # off the letters.
        composite = (
            jt[kind_j[:, None], kind_j[None, :]]
            * tables[kind_j[None, :], torch.arange(K)[:, None], torch.arange(K)[None, :]]
        )
        composite = composite / composite.sum(-1, keepdim=True)
        composite_initial = j0[kind_j] * initial[kind_j, torch.arange(K)]
        composite_initial = composite_initial / composite_initial.sum()

        self.n_letters_ = K
        self.n_features_ = 2
        self.letter_means_ = torch.as_tensor(np.asarray(letter_means), dtype=f64)
        self.letter_covs_ = torch.as_tensor(np.asarray(letter_covs), dtype=f64)
        self.letter_counts_ = torch.as_tensor(np.asarray(letter_counts), dtype=f64)
        self.letter_kinds_ = kinds
        self.letter_jammed_ = kind_j.bool()
        self.letter_tables_ = tables
        self.letter_initial_ = initial
        self.jammer_transition_ = jt
        self.jammer_initial_ = j0
        self.transition_counts_ = tc
        self.initial_counts_ = ic
        self.jammer_counts_ = torch.as_tensor(np.asarray(jammer_counts), dtype=f64)
        self.jammer_initial_counts_ = torch.as_tensor(np.asarray(jammer_initial_counts), dtype=f64)
        table = TransitionTable.from_probs(composite, composite_initial)
        table.counts_ = tc.sum(0)
        table.initial_counts_ = ic.sum(0)
        self.table_ = table
        self._cores: dict[float, _Core] = {}

    def _core(self, diagnostic_power: float) -> _Core:
        # The detector's precomputed arrays, built once per fitted model.
        key = float(diagnostic_power)
        cores = self.__dict__.setdefault("_cores", {})
        if key not in cores:
            cores[key] = _core_arrays(self, key)
        return cores[key]

    def _fit_signal_dynamics(self, X: np.ndarray, labels: np.ndarray, pair: np.ndarray) -> None:
        # The base class's per-letter dynamics (drift U_S, pooled residual Q,
        # pooled within-letter initial covariance) on concatenated streams.
        d, K = 2, self.n_letters_
        eye = torch.eye(d, dtype=torch.float64)
        dx = torch.from_numpy(X[1:][pair] - X[:-1][pair])
        S = torch.from_numpy(labels[1:][pair])
        n_S = torch.bincount(S, minlength=K).to(torch.float64)
        sums = torch.zeros(K, d, dtype=torch.float64).index_add_(0, S, dx)
        drift = sums / n_S.clamp_min(1.0).unsqueeze(-1)
        resid = dx - drift[S]
        Q = resid.T @ resid / max(len(resid), 1)
        self._set_dynamics(drift, 0.5 * (Q + Q.T) + self.reg_covar * eye)

    def _set_dynamics(self, drift: torch.Tensor, process_cov: torch.Tensor) -> None:
        d = 2
        eye = torch.eye(d, dtype=torch.float64)
        self.transition_matrix_ = eye
        self.observation_matrix_ = eye
        self.drift_ = drift
        self.process_cov_ = process_cov
        counts = self.letter_counts_
        within = (counts[:, None, None] * self.letter_covs_).sum(0) / counts.sum()
        self.initial_cov_ = 0.5 * (within + within.T)
        if self.observation_cov is None:
            s2 = float(self.sinr_noise_db) ** 2
            self.observation_cov_ = (
                torch.tensor([[s2, s2], [s2, 2.0 * s2]], dtype=torch.float64) + self.reg_covar * eye
            )
        else:
            self.observation_cov_ = as_covariance(self.observation_cov, d, "observation_cov")

    # -------------------------------------------------------------- queries

    @property
    def upsilon_(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Letter indices of ``Upsilon_0`` (nominal) and ``Upsilon_1`` (entry, jammed, exit)."""
        check_is_fitted(self, _FITTED)
        nominal = self.letter_kinds_ == 0
        return torch.nonzero(nominal).flatten(), torch.nonzero(~nominal).flatten()

    def diagnostic_message(self, observations: Any, diagnostic_power: float = 3.0) -> torch.Tensor:
        """Diagnostic message ``lambda(S)`` of generalized observations, batched.

        ``lambda(S)`` is proportional to ``D_B(N(z, R), N(mean_S, cov_S))^-n``,
        exactly as in the Markov jump particle filter.

        Parameters
        ----------
        observations : Tensor of shape (..., 2)
            ``[Gamma, dGamma]`` (finite).
        diagnostic_power : float
            ``n``.

        Returns
        -------
        Tensor of shape (..., K)

        References
        ----------
        Krayani et al., after eq. (16): ``lambda(c_t) = P(z_t | c_t)``.
        """
        check_is_fitted(self, _FITTED)
        z = torch.as_tensor(observations, dtype=torch.float64)
        if z.shape[-1:] != (2,):
            raise ValueError(f"observations must have shape (..., 2); got {tuple(z.shape)}")
        log_lam = _log_diagnostic(self._core(diagnostic_power), z.reshape(-1, 2).numpy())
        return torch.from_numpy(log_lam).exp().reshape(z.shape[:-1] + (self.n_letters_,))


# --------------------------------------------------------- detector internals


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


class _Core(NamedTuple):
    # Everything a detector step needs, precomputed as float64 numpy arrays.
    K: int
    quad: np.ndarray  # (6, 2K): monomials -> [emission Mahalanobis | 8 x Bhattacharyya term]
    emit_const: np.ndarray  # (K,) -log(2 pi) - log det(cov_S) / 2
    diag_const: np.ndarray  # (K,) log-determinant part of D_B
    power: float  # n of lambda proportional to D_B^-n
    stats: np.ndarray  # (K, 3K + 2): [P_0 | log P_0 | P | c_0 | jammed]
    init_stats: np.ndarray  # (3K + 2,) the same for the step before the first
    transition: np.ndarray  # (K, K) P, the letter-level table


def _core_arrays(g: SignalGDBN, diagnostic_power: float) -> _Core:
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
    logP0 = np.log(np.maximum(P0, _EPS))
    c0 = (P0 * logP0).sum(-1)  # entries P_0 = 0 contribute 0 (xlogy)
    P = g.table_.probs_.numpy()
    jam = g.letter_jammed_.numpy().astype(np.float64)
    stats = np.concatenate([P0, logP0, P, c0[:, None], jam[:, None]], axis=1)
    # Before the first sample the "previous letter" is the initial
    # distribution itself; its nominal part is the H0 prediction of step 0.
    p0 = g.letter_initial_[0].numpy()
    logp0 = np.log(np.maximum(p0, _EPS))
    init = g.table_.initial_probs_.numpy()
    init_stats = np.concatenate([p0, logp0, init, [(p0 * logp0).sum()], [float(init @ jam)]])
    return _Core(K, quad, emit_const, diag_const, float(diagnostic_power), stats, init_stats, P)


def _observation_terms(core: _Core, z0: np.ndarray, z1: np.ndarray) -> tuple[np.ndarray, ...]:
    # Letter log-likelihoods and log lambda(S) of observations z (..., 2).
    K = core.K
    mono = np.stack([z0 * z0, z0 * z1, z1 * z1, z0, z1, np.ones_like(z0)], axis=-1)
    q = mono @ core.quad
    loglik = core.emit_const - 0.5 * q[..., :K]
    u = -core.power * np.log(np.maximum(q[..., K:] + core.diag_const, _EPS))
    u = u - u.max(-1, keepdims=True)
    log_lam = u - np.log(np.exp(u).sum(-1, keepdims=True))
    return loglik, log_lam


def _log_diagnostic(core: _Core, z: np.ndarray) -> np.ndarray:
    return _observation_terms(core, z[..., 0], z[..., 1])[1]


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


def _update(prior: np.ndarray, loglik: np.ndarray) -> np.ndarray:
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


class _FilterState(NamedTuple):
    # Per stream (leading dimension B); h is the last letter belief and stats
    # holds [h P_0 | h log P_0 | h P | h c_0 | h jammed], shape (B, 3K + 2).
    stats: np.ndarray
    last: np.ndarray  # (B,) last valid SINR sample (NaN before the first)
    gap: np.ndarray  # (B,) steps from that sample to the next step
    run: np.ndarray  # (B,) consecutive valid steps above the threshold
    n_missing: np.ndarray  # (B,)


def _initial_state(core: _Core, B: int) -> _FilterState:
    return _FilterState(
        stats=np.tile(core.init_stats, (B, 1)),
        last=np.full(B, np.nan),
        gap=np.ones(B),
        run=np.zeros(B, dtype=np.int64),
        n_missing=np.zeros(B, dtype=np.int64),
    )


def _filter_block(
    core: _Core, state: _FilterState, sinr_db: np.ndarray, threshold: float, persistence: int
) -> tuple[tuple[np.ndarray, ...], _FilterState]:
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
    loglik, log_lam = _observation_terms(core, g, dg)

    stats = state.stats
    prev_stats = np.empty((B, T, stats.shape[1]))
    all_valid = bool(valid.all())
    for t in range(T):
        prev_stats[:, t] = stats
        prior = stats[:, 2 * K : 3 * K]
        h = _update(prior, loglik[:, t])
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
    new = _FilterState(
        stats=stats,
        last=np.where(end >= 0, g[np.arange(B), np.maximum(end, 0)], state.last),
        gap=np.where(end >= 0, T - end, state.gap + T).astype(np.float64),
        run=run[:, -1].copy(),
        n_missing=state.n_missing + (~valid).sum(1),
    )
    return (abnormality, p_jammed, detected, onset, ~valid), new


def _run_filter(
    core: _Core,
    state: _FilterState,
    sinr_db: np.ndarray,
    threshold: float,
    persistence: int,
    chunk: int = 256,
) -> tuple[DetectionBlock, _FilterState]:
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


class SignalDetector:
    """Streaming jamming detector over the SINR stream of one UAV.

    Built by :meth:`SignalDictionary.detector`. Each step turns the SINR
    sample into ``z_t = [Gamma_t, dGamma_t]`` (``dGamma`` against the last
    valid sample, divided by the steps elapsed; 0 for the first sample),
    computes the diagnostic message ``lambda_t``, the abnormality
    ``A_t^sig = sum_i h_{t-1}(i) symKL(P_0(. | i), lambda_t)`` (the nominal
    hypothesis' letter prediction against the observation) and the exact
    letter posterior ``h_t`` under the full model (so
    ``p_jammed = P(J_t = 1 | z_{0:t})``), then applies the persistence rule:
    a detection holds while the last ``persistence`` valid abnormalities all
    exceed ``threshold``. NaN / inf samples are skipped: the letter belief is
    only predicted through them, they are counted in :attr:`n_missing` and
    they neither extend nor break a run.

    Parameters
    ----------
    gdbn_model : SignalGDBN
        Fitted signal GDBN.
    threshold : float
        Detection threshold on ``A_t^sig``.
    persistence : int
        ``k``: consecutive valid steps above the threshold.
    diagnostic_power : float
        ``n`` of the diagnostic message.

    Attributes
    ----------
    threshold : float
    persistence : int
    n_missing : int
        Skipped (NaN / inf) samples since :meth:`reset`.
    n_steps : int
        Samples seen since :meth:`reset`, skipped ones included.

    Notes
    -----
    No particles: the letter level has ``K`` (about 26) states, so the exact
    forward filter is cheaper than any particle cloud and deterministic. A
    :meth:`step` is about 25 numpy operations on arrays of at most a few
    hundred numbers (about 20 microseconds on an idle core);
    :meth:`step_block` and :meth:`SignalDictionary.score` vectorise
    everything but the letter recursion. The three paths agree to rounding
    (about 1e-12). The continuous level ``x_t`` is not filtered here: the
    letter Gaussians already carry the signal's noise, jammed and nominal
    SINR are more than 20 dB apart, and the framework's Markov jump particle
    filter over the same GDBN (``gdbn_.filter``, with per-particle Kalman
    filters) costs about 0.4 ms per step at any particle count.

    References
    ----------
    Krayani et al., eq. (18).
    """

    def __init__(
        self,
        gdbn_model: SignalGDBN,
        threshold: float,
        persistence: int = 2,
        diagnostic_power: float = 3.0,
    ):
        check_is_fitted(gdbn_model, _FITTED)
        check_scalar(threshold, "threshold", numbers.Real)
        check_scalar(persistence, "persistence", numbers.Integral, low=1)
        self.threshold = float(threshold)
        self.persistence = int(persistence)
        self._core = gdbn_model._core(diagnostic_power)
        self.reset()

    def reset(self) -> None:
        """Forget the stream: back to the initial belief, counters at zero."""
        self._state = _initial_state(self._core, 1)
        self._last = math.nan
        self._gap = 1.0
        self._run = 0
        self._stats = self._state.stats[0].copy()
        self.n_missing = 0
        self.n_steps = 0

    @property
    def p_jammed(self) -> float:
        """Current ``P(J_t = 1 | z_{0:t})``."""
        return float(self._stats[-1])

    @property
    def letter_probs(self) -> np.ndarray:
        """Predicted distribution of the next letter under the full model, shape (K,)."""
        K = self._core.K
        return self._stats[2 * K : 3 * K].copy()

    def step(self, sinr_db: float) -> DetectionInfo:
        """Process one SINR sample.

        Parameters
        ----------
        sinr_db : float
            Measured SINR (dB); NaN / inf marks a dropout.

        Returns
        -------
        DetectionInfo
        """
        core, K = self._core, self._core.K
        g = float(sinr_db)
        self.n_steps += 1
        if not math.isfinite(g):
            # Time passes: predict the belief one step, keep everything else.
            self._stats = self._stats[2 * K : 3 * K] @ core.stats
            self._gap += 1.0
            self.n_missing += 1
            return DetectionInfo(
                math.nan, float(self._stats[-1]), self._run >= self.persistence, False, True
            )
        dg = (g - self._last) / self._gap if math.isfinite(self._last) else 0.0
        # _observation_terms / _abnormality / _update written out for one
        # sample: a step is dominated by numpy's per-call overhead.
        q = np.array([g * g, g * dg, dg * dg, g, dg, 1.0]) @ core.quad
        loglik = core.emit_const - 0.5 * q[:K]
        u = -core.power * np.log(np.maximum(q[K:] + core.diag_const, _EPS))
        u -= u.max()
        e = np.exp(u)
        total = e.sum()
        lam = e / total
        log_lam = u - math.log(total)
        s = self._stats
        abnormality = float(s[3 * K] - s[:K] @ log_lam - s[K : 2 * K] @ lam + lam @ log_lam)
        post = s[2 * K : 3 * K] * np.exp(loglik - loglik.max())
        norm = post.sum()
        if not norm > 1e-280:
            post = _update(s[None, 2 * K : 3 * K], loglik[None])[0]
            norm = 1.0
        self._stats = (post / norm) @ core.stats
        self._last, self._gap = g, 1.0
        self._run = self._run + 1 if abnormality > self.threshold else 0
        detected = self._run >= self.persistence
        onset = self._run == self.persistence
        return DetectionInfo(abnormality, float(self._stats[-1]), detected, onset, False)

    def step_block(self, sinr_db: Any) -> DetectionBlock:
        """Process consecutive samples of the stream at once.

        Parameters
        ----------
        sinr_db : array-like of shape (T,)
            Measured SINR (dB); NaN / inf entries are dropouts.

        Returns
        -------
        DetectionBlock
            Fields of shape (T,), as :meth:`step` would give one by one.
        """
        g = np.asarray(sinr_db, dtype=np.float64).reshape(1, -1)
        state = _FilterState(
            self._stats[None, :],
            np.array([self._last]),
            np.array([self._gap]),
            np.array([self._run]),
            np.array([self.n_missing]),
        )
        block, state = _run_filter(self._core, state, g, self.threshold, self.persistence)
        self._stats = state.stats[0]
        self._last, self._gap = float(state.last[0]), float(state.gap[0])
        self._run, self.n_missing = int(state.run[0]), int(state.n_missing[0])
        self.n_steps += g.shape[1]
        return DetectionBlock(*(a[0] for a in block))


# -------------------------------------------------------------- calibration


def _run_statistic(abnormality: np.ndarray, persistence: int) -> np.ndarray:
    # m_t = min of the last k valid abnormalities (NaN until k are seen):
    # a detection holds at t iff m_t > threshold. Streams are rows; NaN
    # entries (dropouts, padding) are skipped, as the detector does.
    out = []
    for row in abnormality:
        a = row[np.isfinite(row)]
        if len(a) < persistence:
            continue
        m = a[persistence - 1 :].copy()
        for j in range(1, persistence):
            np.minimum(m, a[persistence - 1 - j : len(a) - j], out=m)
        out.append(m)
    return out


def _onset_counts(runs: list[np.ndarray], levels: np.ndarray) -> np.ndarray:
    # Number of upcrossings of every level: the detector's onsets, counted
    # as intervals [m_{t-1}, m_t) holding the level (m_{-1} = -inf).
    lo, hi = [], []
    for m in runs:
        prev = np.concatenate([[-np.inf], m[:-1]])
        up = m > prev
        lo.append(prev[up])
        hi.append(m[up])
    lo, hi = np.sort(np.concatenate(lo)), np.sort(np.concatenate(hi))
    return np.searchsorted(lo, levels, side="right") - np.searchsorted(hi, levels, side="right")


def calibrate_threshold(
    abnormality: Any,
    persistence: int,
    false_alarm_per_km: float,
    km: float,
    *,
    confidence: float = 0.9,
    min_events: int = 10,
    tail_events: int = 30,
) -> dict[str, Any]:
    """Threshold on ``A_t^sig`` bounding the false-detection rate on nominal streams.

    A false detection is an onset of the persistence rule (``k`` consecutive
    valid steps above the threshold) on a jammer-free stream. The threshold is
    the lowest level at which a one-sided ``confidence`` upper bound of the
    onset rate is at most ``false_alarm_per_km``, so the target is met with
    that confidence rather than on average:

    * "empirical", when the budget ``false_alarm_per_km * km`` is at least
      ``min_events`` onsets: the Poisson upper bound of the observed onset
      count at the level must fit the budget;
    * "tail", otherwise: the onset rate above a level ``u`` crossed by
      ``tail_events`` excursions is extrapolated with an exponential fit to
      the excursions' peaks (peaks over threshold), using the upper bounds
      of both the crossing rate and the exponential scale.

    Parameters
    ----------
    abnormality : array-like of shape (n_streams, T)
        ``A_t^sig`` of held-out nominal streams (NaN = missing / padding).
    persistence : int
        ``k``.
    false_alarm_per_km : float
        Target rate.
    km : float
        Total length of the streams.
    confidence : float
        Level of the upper bounds, in (0, 1).
    min_events : int
        Fewest budgeted onsets for the empirical rule.
    tail_events : int
        Excursions used by the tail fit.

    Returns
    -------
    dict
        ``threshold``, ``method``, ``km``, ``budget_events``, ``confidence``,
        ``onsets_at_threshold`` (on the calibration streams), and for the
        tail method ``tail_level``, ``tail_scale``, ``tail_events``.
    """
    from scipy.special import gammaincinv  # scipy.stats costs a second to import

    check_scalar(persistence, "persistence", numbers.Integral, low=1)
    check_scalar(false_alarm_per_km, "false_alarm_per_km", numbers.Real, low=0.0, include_low=False)
    check_scalar(km, "km", numbers.Real, low=0.0, include_low=False)
    check_scalar(
        confidence,
        "confidence",
        numbers.Real,
        low=0.0,
        high=1.0,
        include_low=False,
        include_high=False,
    )
    a = np.atleast_2d(np.asarray(abnormality, dtype=np.float64))
    runs = _run_statistic(a, persistence)
    if not runs:
        raise ValueError(
            f"abnormality must hold at least one stream with {persistence} valid steps; got none"
        )
    levels = np.unique(np.concatenate(runs))
    counts = _onset_counts(runs, levels)
    budget = false_alarm_per_km * km

    def upper(n: np.ndarray) -> np.ndarray:
        # One-sided Poisson upper confidence bound of a count n.
        # (the chi-square quantile with 2 (n + 1) dof, halved).
        return gammaincinv(np.asarray(n, dtype=np.float64) + 1.0, confidence)

    def lowest_within(allowed: float) -> float:
        # The lowest level above which every level has at most `allowed` onsets.
        bad = np.flatnonzero(counts > allowed)
        if not bad.size:
            return float(levels[0])
        i = bad[-1]
        return float(levels[i + 1]) if i + 1 < len(levels) else float(levels[i])

    out: dict[str, Any] = {
        "km": float(km),
        "budget_events": float(budget),
        "confidence": float(confidence),
    }
    if budget >= min_events:
        n_ok = np.arange(int(budget) + 1)
        allowed = int(n_ok[upper(n_ok) <= budget].max(initial=-1))
        thr = lowest_within(max(allowed, 0))
        out["method"] = "empirical"
    else:
        u = lowest_within(tail_events - 1)
        peaks = []
        for m in runs:
            above = m > u
            if not above.any():
                continue
            edges = np.flatnonzero(np.diff(np.concatenate([[0], above.astype(np.int8), [0]])))
            peaks.extend(m[s:e].max() for s, e in zip(edges[::2], edges[1::2], strict=True))
        n_u = len(peaks)
        if n_u:
            scale = float(np.mean(np.asarray(peaks) - u))
            # Upper bounds: the exponential mean (chi-square with 2 n dof) and
            # the crossing rate (Poisson).
            scale_up = n_u * scale / float(gammaincinv(n_u, 1.0 - confidence))
            rate_up = float(upper(n_u))
            thr = u + scale_up * math.log(max(rate_up / budget, 1.0))
        else:
            scale = scale_up = 0.0
            thr = u
        out.update(
            method="tail",
            tail_level=float(u),
            tail_scale=scale,
            tail_scale_upper=scale_up,
            tail_events=n_u,
        )
    out["threshold"] = float(thr)
    out["onsets_at_threshold"] = int(_onset_counts(runs, np.array([thr]))[0])
    return out


# --------------------------------------------------------------- dictionary


_DICT_PARAMS = (
    "max_nominal_letters",
    "max_jammed_letters",
    "max_transition_letters",
    "vocabulary_params",
    "concentration",
    "jammer_concentration",
    "max_vocabulary_samples",
    "sinr_noise_db",
    "false_alarm_per_km",
    "persistence",
    "calibration_fraction",
    "max_calibration_missions",
    "diagnostic_power",
    "reg_covar",
    "random_state",
)
_GDBN_PARAMS = (
    "max_nominal_letters",
    "max_jammed_letters",
    "max_transition_letters",
    "vocabulary_params",
    "concentration",
    "jammer_concentration",
    "max_vocabulary_samples",
    "reg_covar",
    "random_state",
)
_STATE_ARRAYS = (
    "letter_means",
    "letter_covs",
    "letter_counts",
    "letter_kinds",
    "transition_counts",
    "initial_counts",
    "jammer_counts",
    "jammer_initial_counts",
    "drift",
    "process_cov",
    "observation_cov",
)
_COLUMNS = ["mission_id", "hypothesis", "sinr_db", "jammed"]


class SignalDictionary:
    """Dictionary 3: signal letters, jammer indicator and jamming detection.

    Parameters
    ----------
    max_nominal_letters, max_jammed_letters, max_transition_letters : int
        Vocabulary sizes (see :class:`SignalGDBN`).
    vocabulary_params : dict, optional
        Extra growing-neural-gas parameters.
    concentration : float
        Dirichlet prior of the letter tables (within their support).
    jammer_concentration : float
        Dirichlet prior of ``P(J_t | J_{t-1})``.
    max_vocabulary_samples : int
        Samples per kind seen by the growing neural gas.
    sinr_noise_db : float, optional
        SINR measurement noise; read from the dataset's scenarios if omitted.
    false_alarm_per_km : float
        Target false-detection rate on jammer-free flight, per km.
    persistence : int
        ``k`` consecutive abnormal steps make a detection.
    calibration_fraction : float
        Share of the missions held out of training to calibrate the threshold.
    max_calibration_missions : int
        Cap on the held-out missions.
    diagnostic_power : float
        ``n`` of the diagnostic message ``lambda proportional to D_B^-n``.
    reg_covar : float
        Diagonal regularisation of the covariances.
    random_state : int
        Seed of the split, the subsampling and the vocabularies.

    Attributes
    ----------
    gdbn_ : SignalGDBN
        The fitted GDBN.
    threshold_ : float
        Calibrated detection threshold on ``A_t^sig``.
    calibration_ : dict
        How it was calibrated (method, km, onsets, missions).
    train_missions_, calibration_missions_ : list of int
        The split.
    sinr_noise_db_ : float
    step_m_ : float
        Trajectory step (m); a km is ``1000 / step_m_`` steps.

    References
    ----------
    Krayani et al., Section III-A/B (Dictionary 3, Fig. 4(c)), eq. (18).
    """

    def __init__(
        self,
        *,
        max_nominal_letters: int = 12,
        max_jammed_letters: int = 8,
        max_transition_letters: int = 3,
        vocabulary_params: dict[str, Any] | None = None,
        concentration: float = 1.0,
        jammer_concentration: float = 1.0,
        max_vocabulary_samples: int = 20000,
        sinr_noise_db: float | None = None,
        false_alarm_per_km: float = 0.05,
        persistence: int = 2,
        calibration_fraction: float = 0.2,
        max_calibration_missions: int = 200,
        diagnostic_power: float = 3.0,
        reg_covar: float = 1e-6,
        random_state: int = 0,
    ):
        self.max_nominal_letters = max_nominal_letters
        self.max_jammed_letters = max_jammed_letters
        self.max_transition_letters = max_transition_letters
        self.vocabulary_params = vocabulary_params
        self.concentration = concentration
        self.jammer_concentration = jammer_concentration
        self.max_vocabulary_samples = max_vocabulary_samples
        self.sinr_noise_db = sinr_noise_db
        self.false_alarm_per_km = false_alarm_per_km
        self.persistence = persistence
        self.calibration_fraction = calibration_fraction
        self.max_calibration_missions = max_calibration_missions
        self.diagnostic_power = diagnostic_power
        self.reg_covar = reg_covar
        self.random_state = random_state

    # ------------------------------------------------------------- fitting

    def _make_gdbn(self, sinr_noise_db: float) -> SignalGDBN:
        params = {k: getattr(self, k) for k in _GDBN_PARAMS}
        return SignalGDBN(sinr_noise_db=sinr_noise_db, **params)

    def _validate_params(self) -> None:
        check_scalar(
            self.false_alarm_per_km, "false_alarm_per_km", numbers.Real, low=0.0, include_low=False
        )
        check_scalar(self.persistence, "persistence", numbers.Integral, low=1)
        check_scalar(
            self.calibration_fraction,
            "calibration_fraction",
            numbers.Real,
            low=0.0,
            high=1.0,
            include_low=False,
            include_high=False,
        )
        check_scalar(
            self.max_calibration_missions, "max_calibration_missions", numbers.Integral, low=1
        )
        check_scalar(
            self.diagnostic_power, "diagnostic_power", numbers.Real, low=0.0, include_low=False
        )
        if self.sinr_noise_db is not None:
            check_scalar(
                self.sinr_noise_db, "sinr_noise_db", numbers.Real, low=0.0, include_low=False
            )

    def fit_dataset(self, dataset: Any, mission_ids: Any = None) -> SignalDictionary:
        """Fit on a demonstration dataset and calibrate the detection threshold.

        The missions (all, or ``mission_ids``) are split with ``random_state``:
        ``calibration_fraction`` of them (at most ``max_calibration_missions``)
        are held out, the rest train the GDBN on both hypotheses' streams:
        ``P_0`` counts the steps with ``J_t = 0`` (the H1 flights, the H0
        flights outside the disks, the exits), ``P_1`` the steps with
        ``J_t = 1`` (the H0 flights inside the disks, entries included), and
        ``P(J_t | J_{t-1})`` the H0 streams only (the nominal flights that
        meet the jammers; the H1 expert avoids them). The threshold is then
        calibrated with :func:`calibrate_threshold` on the held-out missions'
        jammer-free streams (their H1 flights, and any stream with no jammed
        step) so that ``false_alarm_per_km`` bounds the false-detection rate
        with 90% confidence.

        Parameters
        ----------
        dataset : gdbn.datasets.storage.Dataset
        mission_ids : array-like of int, optional
            Missions to use (e.g. a training split).

        Returns
        -------
        SignalDictionary
            ``self``, fitted.
        """
        self._validate_params()
        t0 = time.perf_counter()
        steps = dataset.steps(columns=_COLUMNS)
        col = {name: steps.column(name).to_numpy() for name in _COLUMNS}
        mid = col["mission_id"].astype(np.int64)
        all_ids = np.unique(mid)
        ids = all_ids if mission_ids is None else np.unique(np.asarray(mission_ids, np.int64))
        unknown = np.setdiff1d(ids, all_ids)
        if unknown.size:
            raise ValueError(
                "mission_ids must be missions of the dataset; got unknown ids "
                f"{unknown[:5].tolist()}"
            )
        if len(ids) < 2:
            raise ValueError(
                f"mission_ids must hold at least 2 missions (training and calibration); got "
                f"{len(ids)}"
            )
        rng = np.random.default_rng([int(self.random_state), 3])
        n_cal = int(round(self.calibration_fraction * len(ids)))
        n_cal = min(max(n_cal, 1), int(self.max_calibration_missions), len(ids) - 1)
        perm = rng.permutation(len(ids))
        cal_ids = np.sort(ids[perm[:n_cal]])
        train_ids = np.sort(ids[perm[n_cal:]])

        sinr_noise_db, step_m = self._scenario_constants(dataset)
        self.sinr_noise_db_ = float(
            sinr_noise_db if self.sinr_noise_db is None else self.sinr_noise_db
        )
        self.step_m_ = float(step_m)

        keep = np.isin(mid, train_ids)
        hyp = col["hypothesis"][keep].astype(np.int64)
        key = mid[keep] * 2 + hyp
        # Rows are ordered by (mission, hypothesis, step): a stream starts
        # where the key changes; dGamma is the dataset's dsinr_db (0 at step 0).
        first = np.ones(len(key), dtype=bool)
        first[1:] = key[1:] != key[:-1]
        gamma = col["sinr_db"][keep].astype(np.float64)
        dgamma = np.zeros_like(gamma)
        dgamma[1:] = np.diff(gamma)
        dgamma[first] = 0.0
        X = np.stack([gamma, dgamma], axis=-1)
        jammed = col["jammed"][keep].astype(bool)
        g = self._make_gdbn(self.sinr_noise_db_)
        g._fit_arrays(X, jammed, first, jammer_rows=hyp == 0)
        self.gdbn_ = g
        self.fit_seconds_ = time.perf_counter() - t0

        # Held-out jammer-free streams, padded with NaN into one batch.
        cal = np.isin(mid, cal_ids)
        key = mid[cal] * 2 + col["hypothesis"][cal].astype(np.int64)
        sinr = col["sinr_db"][cal].astype(np.float64)
        jam = col["jammed"][cal].astype(bool)
        streams = _split_streams(key, sinr, jam)
        nominal = [s for s, j in streams if not j.any()]
        if not nominal:
            raise ValueError("the calibration missions have no jammer-free stream to calibrate on")
        self.threshold_ = float("nan")
        abnormality = self.score(_pad(nominal)).abnormality
        km = sum(len(s) for s in nominal) * self.step_m_ / 1000.0
        calib = calibrate_threshold(abnormality, self.persistence, self.false_alarm_per_km, km)
        calib.update(n_streams=len(nominal), n_missions=len(cal_ids))
        self.threshold_ = calib["threshold"]
        self.calibration_ = calib
        self.train_missions_ = train_ids.tolist()
        self.calibration_missions_ = cal_ids.tolist()
        self.total_fit_seconds_ = time.perf_counter() - t0
        return self

    @staticmethod
    def _scenario_constants(dataset: Any) -> tuple[float, float]:
        # The measurement noise and the step length of the dataset's scenarios
        # (the generator gives every mission the same ones).
        table = dataset.missions(columns=["scenario_json"])
        scen = json.loads(table.column("scenario_json")[0].as_py())
        noise = float(scen.get("channel", {}).get("sinr_noise_db", 1.0))
        step = float(scen.get("uav", {}).get("step_m", 1.0))
        return noise, step

    # --------------------------------------------------------------- state

    def state_dict(self) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
        """All fitted arrays and the JSON configuration.

        Returns
        -------
        arrays : dict of str to Tensor
            ``letter_means`` (K, 2), ``letter_covs`` (K, 2, 2), ``letter_counts``
            (K,), ``letter_kinds`` (K,), ``transition_counts`` (2, K, K),
            ``initial_counts`` (2, K), ``jammer_counts`` (2, 2),
            ``jammer_initial_counts`` (2,), ``drift`` (K, 2), ``process_cov``,
            ``observation_cov`` (2, 2) and ``threshold`` (1,). The tables are
            rebuilt from the counts.
        config : dict
            Constructor parameters and fitted scalars (``sinr_noise_db_``,
            ``step_m_``, the calibration record, the split).
        """
        check_is_fitted(self, ["gdbn_", "threshold_"])
        g = self.gdbn_
        arrays = {
            "letter_means": g.letter_means_,
            "letter_covs": g.letter_covs_,
            "letter_counts": g.letter_counts_,
            "letter_kinds": g.letter_kinds_,
            "transition_counts": g.transition_counts_,
            "initial_counts": g.initial_counts_,
            "jammer_counts": g.jammer_counts_,
            "jammer_initial_counts": g.jammer_initial_counts_,
            "drift": g.drift_,
            "process_cov": g.process_cov_,
            "observation_cov": g.observation_cov_,
            "threshold": torch.tensor([self.threshold_], dtype=torch.float64),
        }
        config = {
            "kind": "signal_dictionary",
            "params": {k: getattr(self, k) for k in _DICT_PARAMS},
            "sinr_noise_db_": self.sinr_noise_db_,
            "step_m_": self.step_m_,
            "calibration_": self.calibration_,
            "train_missions_": list(self.train_missions_),
            "calibration_missions_": list(self.calibration_missions_),
        }
        return {k: v.detach().clone() for k, v in arrays.items()}, config

    @classmethod
    def from_state_dict(cls, arrays: dict[str, Any], config: dict[str, Any]) -> SignalDictionary:
        """Rebuild a fitted dictionary from :meth:`state_dict` output.

        Parameters
        ----------
        arrays : dict of str to Tensor
        config : dict

        Returns
        -------
        SignalDictionary
        """
        missing = [k for k in (*_STATE_ARRAYS, "threshold") if k not in arrays]
        if missing or config.get("kind") != "signal_dictionary":
            raise ValueError(
                f"arrays and config must come from SignalDictionary.state_dict; missing arrays "
                f"{missing}, config kind {config.get('kind')!r}"
            )
        self = cls(**config["params"])
        self.sinr_noise_db_ = float(config["sinr_noise_db_"])
        self.step_m_ = float(config["step_m_"])
        g = self._make_gdbn(self.sinr_noise_db_)
        t = {k: torch.as_tensor(arrays[k]) for k in _STATE_ARRAYS}
        g.vocabulary_ = None
        g.vocabularies_ = None
        g._set_fitted(
            letter_means=t["letter_means"].to(torch.float64).numpy(),
            letter_covs=t["letter_covs"].to(torch.float64).numpy(),
            letter_counts=t["letter_counts"].to(torch.float64).numpy(),
            letter_kinds=t["letter_kinds"].to(torch.int64).numpy(),
            transition_counts=t["transition_counts"].to(torch.float64).numpy(),
            initial_counts=t["initial_counts"].to(torch.float64).numpy(),
            jammer_counts=t["jammer_counts"].to(torch.float64).numpy(),
            jammer_initial_counts=t["jammer_initial_counts"].to(torch.float64).numpy(),
        )
        g._set_dynamics(
            t["drift"].to(torch.float64).clone(), t["process_cov"].to(torch.float64).clone()
        )
        g.observation_cov_ = t["observation_cov"].to(torch.float64).clone()
        if gdbn.is_validation_enabled():
            g._validate_fitted()
        self.gdbn_ = g
        self.threshold_ = float(torch.as_tensor(arrays["threshold"]).reshape(-1)[0])
        self.calibration_ = config["calibration_"]
        self.train_missions_ = list(config["train_missions_"])
        self.calibration_missions_ = list(config["calibration_missions_"])
        return self

    # -------------------------------------------------------------- queries

    @property
    def n_letters_(self) -> int:
        """``K``, the size of the union vocabulary."""
        check_is_fitted(self, ["gdbn_"])
        return self.gdbn_.n_letters_

    def features(self, sinr_db: Any) -> torch.Tensor:
        """``[Gamma_t, dGamma_t]`` of a SINR stream, Tensor of shape (T, 2)."""
        return torch.from_numpy(signal_features(sinr_db))

    def diagnostic_message(self, observations: Any) -> torch.Tensor:
        """``lambda(S)`` of generalized observations (..., 2), shape (..., K)."""
        check_is_fitted(self, ["gdbn_"])
        return self.gdbn_.diagnostic_message(observations, self.diagnostic_power)

    def detector(
        self,
        threshold: float | None = None,
        persistence: int | None = None,
        *,
        n_particles: int | None = None,
        seed: int = 0,
    ) -> SignalDetector:
        """Build a fresh streaming detector.

        Parameters
        ----------
        threshold : float, optional
            Defaults to the calibrated ``threshold_``.
        persistence : int, optional
            Defaults to ``persistence``.
        n_particles : int, optional
            Accepted for the interface of particle detectors and only
            validated: the detector filters the letter level exactly (the
            limit of infinitely many particles), at a cost independent of it.
        seed : int
            Accepted likewise: the exact detector is deterministic.

        Returns
        -------
        SignalDetector
        """
        check_is_fitted(self, ["gdbn_", "threshold_"])
        if n_particles is not None:
            check_scalar(n_particles, "n_particles", numbers.Integral, low=1)
        check_scalar(seed, "seed", numbers.Integral, low=0)
        return SignalDetector(
            self.gdbn_,
            self.threshold_ if threshold is None else threshold,
            self.persistence if persistence is None else persistence,
            self.diagnostic_power,
        )

    def score(self, sinr_db: Any, threshold: float | None = None) -> DetectionBlock:
        """Run the detector over many streams at once (batched along streams).

        Parameters
        ----------
        sinr_db : array-like of shape (T,) or (B, T)
            SINR streams, NaN-padded to a common length (NaN = dropout).
        threshold : float, optional
            Defaults to ``threshold_``.

        Returns
        -------
        DetectionBlock
            Fields of the input's shape; identical to stepping a
            :class:`SignalDetector` through each stream.
        """
        check_is_fitted(self, ["gdbn_"])
        g = np.asarray(sinr_db, dtype=np.float64)
        single = g.ndim == 1
        g = np.atleast_2d(g)
        if g.ndim != 2:
            raise ValueError(f"sinr_db must have shape (T,) or (B, T); got {np.shape(sinr_db)}")
        thr = getattr(self, "threshold_", float("nan")) if threshold is None else threshold
        core = self.gdbn_._core(self.diagnostic_power)
        parts = []
        # Groups of streams bound the work arrays (streams x 256 steps x K).
        for start in range(0, g.shape[0], 256):
            rows = g[start : start + 256]
            block, _ = _run_filter(
                core, _initial_state(core, rows.shape[0]), rows, float(thr), int(self.persistence)
            )
            parts.append(block)
        block = DetectionBlock(*(np.concatenate(f, axis=0) for f in zip(*parts, strict=True)))
        return DetectionBlock(*(a[0] for a in block)) if single else block

    def evaluate(self, dataset: Any, mission_ids: Any = None) -> dict[str, Any]:
        """Measure detection on (held-out) missions of a dataset.

        Every stream (both hypotheses) is run through the detector from its
        first step. Figures:

        * ``auc_h1_legs``: per-step AUC of ``A_t^sig`` against the true
          ``jammed`` label on the *H1 legs* (the legs on which the H1 expert
          evades a jammer), both hypotheses' steps: the H0 steps of those legs
          hold the jammed steps (the nominal path flown through the disk) and
          nominal ones, the H1 steps are nominal (the evasive flight).
          ``auc_h1_legs_p_jammed`` is the same for ``P(J_t = 1 | z_{0:t})``,
          ``auc_all_steps`` uses every step of every stream;
        * ``delay_*``: steps from the first jammed step of a disk crossing to
          the first detection inside the crossing (0 = at the first jammed
          step); ``missed_crossings`` never detected;
        * ``false_detections_per_km``: detection onsets on the jammer-free
          streams (no jammed step), per km flown.

        Parameters
        ----------
        dataset : gdbn.datasets.storage.Dataset
        mission_ids : array-like of int, optional

        Returns
        -------
        dict
        """
        check_is_fitted(self, ["gdbn_", "threshold_"])
        cols = ["mission_id", "hypothesis", "leg", "leg_jammer", "sinr_db", "jammed"]
        steps = dataset.steps(columns=cols)
        c = {k: steps.column(k).to_numpy() for k in cols}
        mid = c["mission_id"].astype(np.int64)
        if mission_ids is not None:
            keep = np.isin(mid, np.asarray(mission_ids, dtype=np.int64))
            c = {k: v[keep] for k, v in c.items()}
            mid = mid[keep]
        if not len(mid):
            raise ValueError(
                f"mission_ids must select missions of the dataset; got {mission_ids!r}"
            )
        hyp = c["hypothesis"].astype(np.int64)
        leg = c["leg"].astype(np.int64)
        jammed = c["jammed"].astype(bool)
        # A mission's H1 legs: where the H1 rows carry an evaded jammer.
        evasive = (hyp == 1) & (c["leg_jammer"].astype(np.int64) >= 0)
        n_legs = int(leg.max()) + 1
        h1_leg = np.zeros((int(mid.max()) + 1) * n_legs, dtype=bool)
        h1_leg[mid[evasive] * n_legs + leg[evasive]] = True
        on_h1_leg = h1_leg[mid * n_legs + leg]

        key = mid * 2 + hyp
        cuts = np.flatnonzero(np.diff(key)) + 1
        sinr = np.split(c["sinr_db"].astype(np.float64), cuts)
        block = self.score(_pad(sinr))
        lengths = [len(s) for s in sinr]
        A = np.concatenate([block.abnormality[i, :n] for i, n in enumerate(lengths)])
        P = np.concatenate([block.p_jammed[i, :n] for i, n in enumerate(lengths)])

        out: dict[str, Any] = {
            "threshold": self.threshold_,
            "persistence": int(self.persistence),
            "missions": int(len(np.unique(mid))),
            "jammed_steps_h1_legs": int((jammed & on_h1_leg).sum()),
            "nominal_steps_h1_legs": int((~jammed & on_h1_leg).sum()),
            "auc_h1_legs": _auc(A[on_h1_leg], jammed[on_h1_leg]),
            "auc_h1_legs_p_jammed": _auc(P[on_h1_leg], jammed[on_h1_leg]),
            "auc_all_steps": _auc(A, jammed),
        }
        delays, missed = [], 0
        free_steps, false_onsets = 0, 0
        for i, j in enumerate(np.split(jammed, cuts)):
            det = block.detected[i, : len(j)]
            if not j.any():
                free_steps += len(j)
                false_onsets += int(block.onset[i, : len(j)].sum())
                continue
            edges = np.flatnonzero(np.diff(np.concatenate([[0], j.astype(np.int8), [0]])))
            for e, x in zip(edges[::2], edges[1::2], strict=True):
                hit = np.flatnonzero(det[e:x])
                if hit.size:
                    delays.append(int(hit[0]))
                else:
                    missed += 1
        km = free_steps * self.step_m_ / 1000.0
        d = np.asarray(delays)
        out.update(
            crossings=len(delays) + missed,
            missed_crossings=missed,
            delay_mean_steps=float(d.mean()) if d.size else float("nan"),
            delay_max_steps=int(d.max()) if d.size else -1,
            delay_histogram={
                int(k): int(v) for k, v in zip(*np.unique(d, return_counts=True), strict=True)
            },
            jammer_free_km=km,
            false_detections=false_onsets,
            false_detections_per_km=false_onsets / km if km else float("nan"),
        )
        return out

    # ----------------------------------------------------------- the model

    def model(
        self, n_steps: int, observations: Any = None, n_samples: int | None = None
    ) -> dict[str, torch.Tensor]:
        """Run the Dictionary 3 GDBN as a Pyro model: ``J_t -> letter_t -> x_t -> z_t``.

        Sites, for ``t`` in ``0 .. n_steps - 1``, with batch ``()`` or
        ``(n_samples,)`` (plate ``"sequences"``, dim -1):

        * ``J_t`` - jammer indicator, LongTensor of shape batch, values {0, 1}:
          ``J_0 ~ P(J_0)``, ``J_t ~ P(J_t | J_{t-1})`` (``jammer_transition_``);
        * ``letter_t`` - signal letter, LongTensor of shape batch, values in
          ``[0, K)``: ``letter_0 ~ P(S_0 | J_0)``,
          ``letter_t ~ P_{J_t}(S_t | S_{t-1})`` (``letter_tables_[J_t]``);
        * ``x_t`` - latent generalized SINR, shape batch + (2,):
          ``N(mean_{S_0}, initial_cov_)``, then ``N(x_{t-1} + U_{S_t}, Q)``;
        * ``z_t`` - observed ``[Gamma_t, dGamma_t]``, shape batch + (2,):
          ``N(x_t, R)``.

        Summing out ``J_t`` (a function of the letter) gives the letter chain
        of :attr:`gdbn_` (``gdbn_.model`` has the same ``letter_t`` / ``x_t``
        / ``z_t`` law).

        Parameters
        ----------
        n_steps : int
            ``T``.
        observations : array-like of shape (T,) or (T, 2), optional
            SINR stream (turned into ``[Gamma, dGamma]``) or generalized
            observations conditioning the ``z_t`` sites; non-finite rows are
            left unobserved.
        n_samples : int, optional
            Independent sequences drawn in parallel.

        Returns
        -------
        dict
            The final ``"J"``, ``"letter"``, ``"x"``, ``"z"``.

        References
        ----------
        Krayani et al., Fig. 4(c) and Section III-B (Dictionary 3).
        """
        check_is_fitted(self, ["gdbn_"])
        check_scalar(n_steps, "n_steps", numbers.Integral, low=1)
        fn = self._unrolled
        if observations is not None:
            z = torch.as_tensor(np.asarray(observations, dtype=np.float64))
            if z.dim() == 1:
                z = torch.from_numpy(signal_features(z.numpy()))
            if z.shape != (n_steps, 2):
                raise ValueError(
                    f"observations must have shape ({n_steps},) or ({n_steps}, 2); got "
                    f"{tuple(z.shape)}"
                )
            data = {f"z_{t}": z[t] for t in range(n_steps) if torch.isfinite(z[t]).all()}
            fn = poutine.condition(fn, data=data)
        return fn(n_steps, n_samples)

    def _unrolled(self, n_steps: int, n_samples: int | None) -> dict[str, torch.Tensor]:
        g = self.gdbn_
        plate = (
            contextlib.nullcontext()
            if n_samples is None
            else pyro.plate("sequences", n_samples, dim=-1)
        )
        with plate:
            J = pyro.sample("J_0", dist.Categorical(probs=g.jammer_initial_))
            letter = pyro.sample("letter_0", dist.Categorical(probs=g.letter_initial_[J]))
            x = pyro.sample("x_0", dist.MultivariateNormal(g.letter_means_[letter], g.initial_cov_))
            z = pyro.sample("z_0", dist.MultivariateNormal(x, g.observation_cov_))
            for t in range(1, n_steps):
                J = pyro.sample(f"J_{t}", dist.Categorical(probs=g.jammer_transition_[J]))
                letter = pyro.sample(
                    f"letter_{t}", dist.Categorical(probs=g.letter_tables_[J, letter])
                )
                x = pyro.sample(
                    f"x_{t}", dist.MultivariateNormal(x + g.drift_[letter], g.process_cov_)
                )
                z = pyro.sample(f"z_{t}", dist.MultivariateNormal(x, g.observation_cov_))
        return {"J": J, "letter": letter, "x": x, "z": z}

    def generate(
        self, n_steps: int, seed: int = 0, n_samples: int | None = None
    ) -> dict[str, torch.Tensor]:
        """Sample :meth:`model` and stack its sites over time.

        Parameters
        ----------
        n_steps : int
        seed : int
            Seed (the global RNG state is restored afterwards).
        n_samples : int, optional

        Returns
        -------
        dict of str to Tensor
            ``"J"`` and ``"letter"`` of shape (T,) or (n_samples, T), ``"x"``
            and ``"z"`` of shape (T, 2) or (n_samples, T, 2).
        """
        return sample_site_families(self.model, n_steps, seed=seed, n_samples=n_samples)

    def __repr__(self) -> str:
        K = getattr(getattr(self, "gdbn_", None), "n_letters_", None)
        return f"{type(self).__name__}(n_letters_={K}, persistence={self.persistence})"


def _split_streams(
    key: np.ndarray, sinr: np.ndarray, jammed: np.ndarray
) -> list[tuple[np.ndarray, np.ndarray]]:
    # Rows are ordered by (mission, hypothesis, step): cut where the key changes.
    cuts = np.flatnonzero(np.diff(key)) + 1
    return list(zip(np.split(sinr, cuts), np.split(jammed, cuts), strict=True))


def _auc(score: np.ndarray, label: np.ndarray) -> float:
    # Mann-Whitney AUC with average ranks for ties; NaN scores rank lowest.
    score = np.where(np.isfinite(score), score, -np.inf)
    n1 = int(label.sum())
    n0 = len(label) - n1
    if not n1 or not n0:
        return float("nan")
    _, inverse, counts = np.unique(score, return_inverse=True, return_counts=True)
    upper = np.cumsum(counts)
    ranks = (upper - 0.5 * (counts - 1))[inverse]
    return float((ranks[label].sum() - n1 * (n1 + 1) / 2.0) / (n1 * n0))


def _pad(streams: list[np.ndarray]) -> np.ndarray:
    T = max(len(s) for s in streams)
    out = np.full((len(streams), T), np.nan)
    for i, s in enumerate(streams):
        out[i, : len(s)] = s
    return out
