"""The signal GDBN: the union vocabulary of Dictionary 3, its tables and dynamics.

This module owns :class:`SignalGDBN`, the letter level of Dictionary 3. Every
training step has a *kind* ``(J_{t-1}, J_t)`` (see
:mod:`gdbn.models.signal.features`); a growing neural gas per kind learns its
letters, so ``Upsilon_0`` (letters of nominal conditions) is the nominal
kind's and ``Upsilon_1`` (letters of jamming) the union of the entry, jammed
and exit kinds'. Each letter is therefore emitted under one value of ``J_t``
only (exit letters under ``J_t = 0``), which makes the hierarchy exact: the
letter table is ``P(S_t | S_{t-1}) = P(J_t | J_{t-1}) P_{J_t}(S_t | S_{t-1})``
with ``J`` read off the letters, so the framework (``check_gdbn``, the Markov
jump particle filter) applies to it unchanged. The jammer latent itself is a
level of :class:`~gdbn.models.signal.model.SignalJammerGDBN`.

References
----------
Krayani et al., Section III-A (Dictionary 3, ``Upsilon_0``, ``Upsilon_1``),
Section III-B and Fig. 4(c); ``docs/design.md``, "The model is the engine".
"""

from __future__ import annotations

import numbers
from typing import Any

import numpy as np
import torch

import gdbn
from gdbn._checks import check_is_fitted, check_scalar
from gdbn.base import GDBN
from gdbn.gng import GrowingNeuralGas, letter_statistics
from gdbn.kalman import as_covariance
from gdbn.models.signal.features import (
    KIND_J,
    KIND_NAMES,
    signal_features,
    sinr_features,
    transition_kinds,
)
from gdbn.models.signal.filtering import Core, core_arrays, log_diagnostic
from gdbn.models.signal.tables import (
    check_training_arrays,
    count_tables,
    nearest_node,
    signal_tables,
)
from gdbn.state import prefixed, unprefixed
from gdbn.transitions import TransitionTable

__all__ = ["SignalGDBN"]

FITTED = ("table_", "letter_means_", "letter_tables_", "jammer_transition_")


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
    vocabularies_ : list of GrowingNeuralGas
        The four learners (nominal, entry, jammed, exit), saved and restored
        through their own state dicts (parts ``"vocabularies"``).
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
        return sinr_features(sequence)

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
        return self.fit_arrays(np.concatenate(feats), np.concatenate(jams), np.concatenate(firsts))

    def fit_arrays(
        self,
        features: np.ndarray,
        jammed: np.ndarray,
        first: np.ndarray,
        jammer_rows: np.ndarray | None = None,
    ) -> SignalGDBN:
        """Fit on concatenated streams (what :meth:`fit` and ``fit_dataset`` call).

        The whole fit is a handful of vectorised passes instead of one Python
        iteration per stream, which keeps K = 1000 missions (6.6 M steps)
        within seconds.

        Parameters
        ----------
        features : ndarray of shape (n, 2)
            ``[Gamma_t, dGamma_t]`` of every step, finite.
        jammed : ndarray of bool of shape (n,)
            ``J_t``.
        first : ndarray of bool of shape (n,)
            True at the first step of every stream (``first[0]`` must be).
        jammer_rows : ndarray of bool of shape (n,), optional
            Steps whose transitions count in ``P(J_t | J_{t-1})`` and ``P(J_0)``
            (every step by default).

        Returns
        -------
        SignalGDBN
            ``self``, fitted.
        """
        self._validate_params()
        X, jammed, first = check_training_arrays(features, jammed, first)
        kinds = transition_kinds(jammed, first)
        per_kind = np.bincount(kinds, minlength=4)
        if (per_kind < 2).any():
            got = ", ".join(f"{k}={c}" for k, c in zip(KIND_NAMES, per_kind, strict=True))
            raise ValueError(
                "Dictionary 3 needs at least 2 training steps of every kind (streams that "
                f"enter and leave jamming); got {got}"
            )
        labels, letters, vocabs = self._kind_vocabularies(X, kinds)
        counts = count_tables(labels, jammed, first, jammer_rows, letters["kinds"].shape[0])
        self.vocabulary_ = None
        self.vocabularies_ = vocabs
        self._set_fitted(
            letter_means=letters["means"],
            letter_covs=letters["covs"],
            letter_counts=letters["counts"],
            letter_kinds=letters["kinds"],
            **counts,
        )
        self._fit_signal_dynamics(X, labels, ~first[1:])
        if gdbn.is_validation_enabled():
            self._validate_fitted()
        return self

    def _kind_vocabularies(
        self, X: np.ndarray, kinds: np.ndarray
    ) -> tuple[np.ndarray, dict[str, np.ndarray], list[GrowingNeuralGas]]:
        # One growing neural gas per kind on a seeded subsample; every sample
        # is then assigned to its letter. Letters are stored kind by kind.
        labels = np.empty(X.shape[0], dtype=np.int64)
        parts: dict[str, list[np.ndarray]] = {"means": [], "covs": [], "counts": [], "kinds": []}
        vocabs, offset = [], 0
        for kind in range(4):
            idx = np.flatnonzero(kinds == kind)
            Xk = X[idx]
            rng = np.random.default_rng([int(self.random_state), kind])
            m = min(len(idx), int(self.max_vocabulary_samples))
            sub = np.sort(rng.choice(len(idx), size=m, replace=False)) if m < len(idx) else None
            gng = self.fit_vocabulary(kind, Xk if sub is None else Xk[sub])
            local = nearest_node(gng, Xk)
            Kk = gng.n_letters_
            mu, cov, cnt = letter_statistics(Xk, local, Kk, self.reg_covar)
            labels[idx] = local + offset
            for name, value in zip(
                ("means", "covs", "counts", "kinds"),
                (mu, cov, cnt, np.full(Kk, kind, dtype=np.int64)),
                strict=True,
            ):
                parts[name].append(value)
            vocabs.append(gng)
            offset += Kk
        return labels, {k: np.concatenate(v) for k, v in parts.items()}, vocabs

    def fit_vocabulary(self, kind: int, samples: np.ndarray) -> GrowingNeuralGas:
        """Grow the vocabulary of one kind on its samples (at most ``max_vocabulary_samples``).

        Parameters
        ----------
        kind : int
            Index into :data:`KIND_NAMES`.
        samples : ndarray of shape (m, 2)
            ``[Gamma, dGamma]`` of steps of that kind.

        Returns
        -------
        GrowingNeuralGas
            Fitted; its nodes are the kind's letters.
        """
        caps = (
            self.max_nominal_letters,
            self.max_transition_letters,
            self.max_jammed_letters,
            self.max_transition_letters,
        )
        params: dict[str, Any] = {
            "max_nodes": caps[kind],
            "random_state": int(self.random_state) + kind,
            "feature_weights": "inverse_variance",
            "reg_covar": self.reg_covar,
        }
        params.update(self.vocabulary_params or {})
        return GrowingNeuralGas(**params).fit(samples)

    def fit_statistics(
        self, vocabularies: list[GrowingNeuralGas], sums: dict[str, np.ndarray]
    ) -> SignalGDBN:
        """Fit from the four vocabularies and the merged sums of a streaming pass.

        What :meth:`fit_arrays` computes from the steps, computed from
        :func:`~gdbn.models.signal.streaming.step_sums` merged over shards
        (``docs/design.md``, "Scale").

        Parameters
        ----------
        vocabularies : list of GrowingNeuralGas
            One per kind, fitted (:meth:`fit_vocabulary`).
        sums : dict of ndarray
            Merged sums, letters numbered kind by kind and referred to the nodes.

        Returns
        -------
        SignalGDBN
            ``self``, fitted.
        """
        from gdbn.models.signal.streaming import dynamics_moments, letter_moments

        self._validate_params()
        kinds = np.concatenate(
            [np.full(g.n_letters_, k, dtype=np.int64) for k, g in enumerate(vocabularies)]
        )
        refs = np.concatenate([g.nodes_ for g in vocabularies])
        means, covs, counts = letter_moments(sums, kinds, refs, self.reg_covar)
        self.vocabulary_ = None
        self.vocabularies_ = list(vocabularies)
        tables = ("transition_counts", "initial_counts", "jammer_counts", "jammer_initial_counts")
        self._set_fitted(letter_means=means, letter_covs=covs, letter_counts=counts,
                         letter_kinds=kinds, **{name: sums[name] for name in tables})
        drift, Q = dynamics_moments(sums)
        eye = torch.eye(2, dtype=torch.float64)
        Q = torch.from_numpy(Q)
        self._set_dynamics(torch.from_numpy(drift), 0.5 * (Q + Q.T) + self.reg_covar * eye)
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
        # The counts are what is fitted; the smoothed tables follow from them
        # (_build_tables, shared with from_state_dict).
        f64 = torch.float64
        kinds = torch.as_tensor(np.asarray(letter_kinds), dtype=torch.int64)
        self.n_letters_ = kinds.shape[0]
        self.n_features_ = 2
        self.letter_means_ = torch.as_tensor(np.asarray(letter_means), dtype=f64)
        self.letter_covs_ = torch.as_tensor(np.asarray(letter_covs), dtype=f64)
        self.letter_counts_ = torch.as_tensor(np.asarray(letter_counts), dtype=f64)
        self.letter_kinds_ = kinds
        self.transition_counts_ = torch.as_tensor(np.asarray(transition_counts), dtype=f64)
        self.initial_counts_ = torch.as_tensor(np.asarray(initial_counts), dtype=f64)
        self.jammer_counts_ = torch.as_tensor(np.asarray(jammer_counts), dtype=f64)
        self.jammer_initial_counts_ = torch.as_tensor(np.asarray(jammer_initial_counts), dtype=f64)
        tables = self._build_tables()
        self.table_ = TransitionTable.from_probs(
            tables["composite"],
            tables["composite_initial"],
            counts=self.transition_counts_.sum(0),
            initial_counts=self.initial_counts_.sum(0),
        )

    def _build_tables(self) -> dict[str, torch.Tensor]:
        # Tables from the counts plus their structural support: the single
        # place where they are made, so fit and from_state_dict agree bit for bit.
        tables = signal_tables(
            self.letter_kinds_,
            self.transition_counts_,
            self.initial_counts_,
            self.jammer_counts_,
            self.jammer_initial_counts_,
            self.concentration,
            self.jammer_concentration,
        )
        self.letter_jammed_ = torch.as_tensor(KIND_J)[self.letter_kinds_].bool()
        self.letter_tables_ = tables["letter"]
        self.letter_initial_ = tables["letter_initial"]
        self.jammer_transition_ = tables["jammer"]
        self.jammer_initial_ = tables["jammer_initial"]
        self._cores: dict[float, Core] = {}
        return tables

    def _core(self, diagnostic_power: float) -> Core:
        # The detector's precomputed arrays, built once per fitted model.
        key = float(diagnostic_power)
        cores = self.__dict__.setdefault("_cores", {})
        if key not in cores:
            cores[key] = core_arrays(self, key)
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
        check_is_fitted(self, FITTED)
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
        check_is_fitted(self, FITTED)
        z = torch.as_tensor(observations, dtype=torch.float64)
        if z.shape[-1:] != (2,):
            raise ValueError(f"observations must have shape (..., 2); got {tuple(z.shape)}")
        log_lam = log_diagnostic(self._core(diagnostic_power), z.reshape(-1, 2).numpy())
        return torch.from_numpy(log_lam).exp().reshape(z.shape[:-1] + (self.n_letters_,))

    # --------------------------------------------------------------- state

    #: The base's fitted tensors plus the counts the tables are smoothed from
    #: (the tables themselves are rebuilt by :meth:`_state_restored`).
    state_arrays = (
        *GDBN.state_arrays,
        "letter_kinds_",
        "transition_counts_",
        "initial_counts_",
        "jammer_counts_",
        "jammer_initial_counts_",
    )

    def state_dict(self) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
        """All fitted attributes: tensors and a strict-JSON config (``gdbn.state``).

        Returns
        -------
        arrays : dict of str to Tensor
            The base's (``letter_means`` (K, 2), ``letter_covs`` (K, 2, 2),
            ``drift`` (K, 2), the (2, 2) matrices, ``table.*``), the counts
            ``letter_kinds`` (K,), ``transition_counts`` (2, K, K),
            ``initial_counts`` (2, K), ``jammer_counts`` (2, 2),
            ``jammer_initial_counts`` (2,), and each kind's growing neural gas
            under ``vocabularies.<kind>.``.
        config : dict
            Kind ``"SignalGDBN"``, schema, params, fitted scalars and parts
            ``"table"``, ``"vocabulary"`` (None) and ``"vocabularies"`` (the
            four learners' configs, in kind order).
        """
        check_is_fitted(self, ("vocabularies_",))
        arrays, config = super().state_dict()
        configs = []
        for kind, gng in enumerate(self.vocabularies_):
            gng_arrays, gng_config = gng.state_dict()
            arrays.update(prefixed(gng_arrays, f"vocabularies.{kind}"))
            configs.append(gng_config)
        config["parts"]["vocabularies"] = configs
        return arrays, config

    @classmethod
    def from_state_dict(cls, arrays: dict[str, Any], config: dict[str, Any]) -> SignalGDBN:
        """Rebuild a fitted signal GDBN from :meth:`state_dict` output.

        Parameters
        ----------
        arrays : dict of str to Tensor
        config : dict

        Returns
        -------
        SignalGDBN
            Same counts, tables, dynamics and vocabularies, bit for bit.

        Raises
        ------
        ValueError
            If the kind or schema differ, or an array or part is missing.
        """
        self = super().from_state_dict(arrays, config)
        configs = config["parts"].get("vocabularies")
        if not isinstance(configs, list) or len(configs) != len(KIND_NAMES):
            got = f"{len(configs)} configs" if isinstance(configs, list) else repr(configs)[:80]
            raise ValueError(
                f"config['parts']['vocabularies'] must list the {len(KIND_NAMES)} kinds' "
                f"GrowingNeuralGas configs to rebuild a {cls.__name__}; got {got}"
            )
        self.vocabularies_ = [
            GrowingNeuralGas.from_state_dict(unprefixed(arrays, f"vocabularies.{kind}"), c)
            for kind, c in enumerate(configs)
        ]
        return self

    def _state_restored(self) -> None:
        # The smoothed tables are derived from the restored counts.
        self._build_tables()
        super()._state_restored()
