"""The ``GDBN`` base class: one abstract class per model family, short variants.

This module owns :class:`GDBN`, the template from which every Generalized
Dynamic Bayesian Network variant is defined (in the spirit of Pyro's
``CompartmentalModel``). A GDBN has three levels, each an explicit Pyro site
per time step:

* ``letter_t`` - the discrete superstate (a letter of the vocabulary), drawn
  from the fitted transition table (optionally refined by time-in-letter);
* ``x_t`` - the continuous latent generalized state, with the letter's
  dynamics ``x_t = A x_{t-1} + U_S + w``, ``w ~ N(0, Q)`` (``U_S`` the
  letter's mean derivative);
* ``z_t`` - the observation, ``z_t = H x_t + v``, ``v ~ N(0, R)``.

A variant fills in :meth:`GDBN.letter_features` (what the generalized state of
a raw sequence is) and may override the level methods :meth:`GDBN.init`,
:meth:`GDBN.transition` and :meth:`GDBN.observe` (for instance to add a
deterministic cost layer). The base supplies the rest: :meth:`GDBN.fit`
(vocabulary -> letters -> transition table -> per-letter dynamics),
:meth:`GDBN.model` / :meth:`GDBN.generate`, and Markov jump particle
filtering with :meth:`GDBN.filter` / :meth:`GDBN.abnormality`. The filter
uses the fitted parameters directly, so overridden level methods must keep
the documented ``letter_t`` / ``x_t`` / ``z_t`` distributions (use the
``*_dist`` helpers); :func:`gdbn.testing.check_gdbn` checks that they do.

References
----------
Krayani et al., Section III-B and Fig. 4 (the dictionaries as GDBNs),
eqs. (16), (18) (abnormalities; numbered as in DESIGN.md).
"""

from __future__ import annotations

import contextlib
import numbers
import re
from abc import ABC, abstractmethod
from typing import Any

import numpy as np
import pyro
import pyro.distributions as dist
import torch
from pyro import poutine

import gdbn
from gdbn._checks import check_is_fitted, check_option, check_scalar
from gdbn.gng import GrowingNeuralGas, letter_statistics
from gdbn.kalman import as_covariance
from gdbn.mjpf import FilterRun, MarkovJumpParticleFilter
from gdbn.transitions import TransitionTable, as_letter_sequences

__all__ = ["GDBN", "generalized_state", "sample_site_families"]

_FITTED = ("table_", "letter_means_", "letter_covs_", "drift_", "process_cov_", "observation_cov_")
_SITE = re.compile(r"^(?P<name>.+)_(?P<t>\d+)$")


def sample_site_families(
    model: Any, n_steps: int, *, seed: int = 0, n_samples: int | None = None
) -> dict[str, torch.Tensor]:
    """Run a per-step Pyro model once, seeded, and stack its ``<name>_<t>`` sites over time.

    Parameters
    ----------
    model : callable
        ``model(n_steps, n_samples=...)`` with sample sites named ``<name>_<t>``.
    n_steps : int
    seed : int
    n_samples : int, optional

    Returns
    -------
    dict of str to Tensor
        One entry per site family, the steps stacked before the event dims.
    """
    check_scalar(seed, "seed", numbers.Integral, low=0)
    with poutine.seed(rng_seed=int(seed)):
        trace = poutine.trace(model).get_trace(n_steps, n_samples=n_samples)
    families: dict[str, dict[int, torch.Tensor]] = {}
    event_dims: dict[str, int] = {}
    for name, site in trace.nodes.items():
        match = _SITE.match(name)
        if site["type"] != "sample" or match is None:
            continue
        families.setdefault(match["name"], {})[int(match["t"])] = site["value"]
        event_dims[match["name"]] = site["fn"].event_dim
    out = {}
    for name, values in families.items():
        stacked = [values[t] for t in sorted(values)]
        out[name] = torch.stack(stacked, dim=stacked[0].dim() - event_dims[name])
    return out


def generalized_state(sequence: Any, dt: float = 1.0) -> torch.Tensor:
    """Stack a signal with its time derivative: ``[x_t, (x_t - x_{t-1}) / dt]``.

    Parameters
    ----------
    sequence : array-like of shape (T,) or (T, m)
        Raw signal; NaN entries propagate to the derivative.
    dt : float
        Sampling period.

    Returns
    -------
    Tensor of float64 of shape (T, 2 m)
        The first derivative repeats the second, so step 0 is not an artificial
        "no motion" state.

    References
    ----------
    Krayani et al., Dictionary 3: ``gamma_t = [Gamma_t, dGamma_t]``.
    """
    x = torch.as_tensor(sequence, dtype=torch.float64)
    if x.dim() == 1:
        x = x.unsqueeze(-1)
    if x.dim() != 2 or x.shape[0] < 2:
        raise ValueError(
            f"sequence must have shape (T,) or (T, m) with T >= 2; got {tuple(x.shape)}"
        )
    dx = torch.diff(x, dim=0) / dt
    return torch.cat([x, torch.cat([dx[:1], dx], dim=0)], dim=-1)


class GDBN(ABC):
    """Abstract Generalized Dynamic Bayesian Network.

    Parameters
    ----------
    max_letters : int
        Largest vocabulary the growing neural gas may learn.
    vocabulary_params : dict, optional
        Extra :class:`~gdbn.gng.GrowingNeuralGas` parameters.
    concentration : float
        Symmetric Dirichlet prior of the transition table.
    durations : bool
        Fit and use the time-in-letter refinement.
    observation_cov : float, array-like of shape (d,) or (d, d), optional
        ``R``; the fitted process covariance ``Q`` if omitted.
    reg_covar : float
        Diagonal regularisation of every fitted covariance.
    random_state : int
        Seed of the vocabulary learner.

    Attributes
    ----------
    vocabulary_ : GrowingNeuralGas or None
        The fitted vocabulary (None when letters were given to :meth:`fit`).
    n_letters_ : int
        ``K``.
    n_features_ : int
        ``d``, dimension of the generalized state.
    letter_means_ : Tensor of shape (K, d)
    letter_covs_ : Tensor of shape (K, d, d)
        Per-letter Gaussians ``N(mean_S, cov_S)``.
    letter_counts_ : Tensor of shape (K,)
        Training samples per letter.
    table_ : TransitionTable
        ``P(S_t | S_{t-1})`` (with ``hazard_`` if ``durations``).
    transition_matrix_ : Tensor of shape (d, d)
        ``A`` (identity).
    drift_ : Tensor of shape (K, d)
        ``U_S``: mean of ``x_t - x_{t-1}`` over steps spent in letter ``S``.
    process_cov_ : Tensor of shape (d, d)
        ``Q``: pooled covariance of the residuals ``x_t - x_{t-1} - U_{S_t}``.
    observation_matrix_ : Tensor of shape (d, d)
        ``H`` (identity: the generalized state is observed).
    observation_cov_ : Tensor of shape (d, d)
        ``R``.
    initial_cov_ : Tensor of shape (d, d)
        Prior covariance of ``x_0`` around its letter's mean (the pooled
        within-letter covariance).

    References
    ----------
    Krayani et al., Section III-B.
    """

    def __init__(
        self,
        *,
        max_letters: int = 20,
        vocabulary_params: dict[str, Any] | None = None,
        concentration: float = 1.0,
        durations: bool = False,
        observation_cov: Any = None,
        reg_covar: float = 1e-6,
        random_state: int = 0,
    ):
        self.max_letters = max_letters
        self.vocabulary_params = vocabulary_params
        self.concentration = concentration
        self.durations = durations
        self.observation_cov = observation_cov
        self.reg_covar = reg_covar
        self.random_state = random_state

    # ------------------------------------------------------- to fill in

    @abstractmethod
    def letter_features(self, sequence: Any) -> torch.Tensor:
        """Turn one raw sequence into generalized states.

        Parameters
        ----------
        sequence : array-like
            One raw sequence (e.g. a signal of shape (T,)).

        Returns
        -------
        Tensor of float64 of shape (T, d)
            Generalized states; NaN rows mark missing observations.
        """

    def vocabulary(self) -> GrowingNeuralGas:
        """Return the unfitted vocabulary learner (a growing neural gas by default).

        Features are standardised (``feature_weights="inverse_variance"``)
        unless ``vocabulary_params`` says otherwise.

        Returns
        -------
        GrowingNeuralGas
        """
        params: dict[str, Any] = {
            "max_nodes": self.max_letters,
            "random_state": self.random_state,
            "feature_weights": "inverse_variance",
        }
        params.update(self.vocabulary_params or {})
        return GrowingNeuralGas(**params)

    def init(self, state: dict[str, torch.Tensor]) -> None:
        """Sample the first letter and state: sites ``letter_0`` and ``x_0``.

        Parameters
        ----------
        state : dict
            Filled with ``"letter"`` (LongTensor of shape batch) and ``"x"``
            (Tensor of shape batch + (d,)).
        """
        state["letter"] = pyro.sample("letter_0", self.initial_letter_dist())
        state["x"] = pyro.sample("x_0", self.initial_state_dist(state))

    def transition(self, state: dict[str, torch.Tensor], t: int) -> None:
        """Sample ``letter_t`` then ``x_t`` given the previous step.

        Parameters
        ----------
        state : dict
            Holds the previous ``"letter"``, ``"duration"`` (steps spent in
            it) and ``"x"``; updated in place.
        t : int
            Time step (``>= 1``).
        """
        state["letter"] = pyro.sample(f"letter_{t}", self.letter_dist(state))
        state["x"] = pyro.sample(f"x_{t}", self.state_dist(state))

    def observe(self, state: dict[str, torch.Tensor], t: int) -> None:
        """Sample the observation ``z_t`` given ``x_t``.

        Parameters
        ----------
        state : dict
            Holds ``"x"``; ``"z"`` is added.
        t : int
            Time step.
        """
        state["z"] = pyro.sample(f"z_{t}", self.observation_dist(state))

    # ------------------------------------------- the levels' distributions

    def initial_letter_dist(self) -> dist.Categorical:
        """``P(S_0)``, a Categorical over ``K`` letters."""
        check_is_fitted(self, _FITTED)
        return dist.Categorical(probs=self.table_.initial_probs_)

    def letter_dist(self, state: dict[str, torch.Tensor]) -> dist.Categorical:
        """``P(S_t | S_{t-1} [, tau])``, batched over ``state["letter"]``.

        References
        ----------
        Krayani et al., eq. (15): ``P(l_t | l_{t-1})``.
        """
        check_is_fitted(self, _FITTED)
        prev = state["letter"]
        if self.durations:
            rows = self.table_.transition_probs_given_duration(prev, state["duration"])
            return dist.Categorical(probs=rows)
        return dist.Categorical(probs=self.table_.probs_[prev])

    def initial_state_dist(self, state: dict[str, torch.Tensor]) -> dist.MultivariateNormal:
        """``p(x_0 | S_0) = N(mean_{S_0}, initial_cov_)``."""
        check_is_fitted(self, _FITTED)
        return dist.MultivariateNormal(self.letter_means_[state["letter"]], self.initial_cov_)

    def state_dist(self, state: dict[str, torch.Tensor]) -> dist.MultivariateNormal:
        """``p(x_t | x_{t-1}, S_t) = N(A x_{t-1} + U_{S_t}, Q)``."""
        check_is_fitted(self, _FITTED)
        loc = state["x"] @ self.transition_matrix_.T + self.drift_[state["letter"]]
        return dist.MultivariateNormal(loc, self.process_cov_)

    def observation_dist(self, state: dict[str, torch.Tensor]) -> dist.MultivariateNormal:
        """``p(z_t | x_t) = N(H x_t, R)``."""
        check_is_fitted(self, _FITTED)
        return dist.MultivariateNormal(
            state["x"] @ self.observation_matrix_.T, self.observation_cov_
        )

    # ----------------------------------------------------------- fitting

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

    def fit(self, sequences: Any, letters: Any = None) -> GDBN:
        """Learn vocabulary, transition table and per-letter dynamics.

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
        if letters is None:
            vocab = self.vocabulary().fit(X)
            labels = vocab.predict(X)
            K = vocab.n_letters_
            means, covs, counts = vocab.means_, vocab.covariances_, vocab.counts_
        else:
            vocab = None
            seqs = as_letter_sequences(list(letters))
            if [len(s) for s in seqs] != [len(f) for f in feats]:
                raise ValueError(
                    f"letters must match the sequences' lengths "
                    f"{[len(f) for f in feats]}; got {[len(s) for s in seqs]}"
                )
            labels = np.concatenate(seqs)
            K = int(labels.max()) + 1
            means, covs, counts = letter_statistics(X, labels, K, self.reg_covar)
        splits = np.cumsum([len(f) for f in feats])[:-1]
        letter_seqs = np.split(labels, splits)

        self.vocabulary_ = vocab
        self.n_letters_ = K
        self.n_features_ = X.shape[1]
        self.letter_means_ = torch.as_tensor(means, dtype=torch.float64)
        self.letter_covs_ = torch.as_tensor(covs, dtype=torch.float64)
        self.letter_counts_ = torch.as_tensor(counts, dtype=torch.float64)
        self.table_ = TransitionTable(
            n_letters=K, concentration=self.concentration, durations=self.durations
        ).fit(letter_seqs)
        self._fit_dynamics(feats, letter_seqs)
        if gdbn.is_validation_enabled():
            self._validate_fitted()
        return self

    def _fit_dynamics(self, feats: list[torch.Tensor], letter_seqs: list[np.ndarray]) -> None:
        d, K = self.n_features_, self.n_letters_
        eye = torch.eye(d, dtype=torch.float64)
        steps = [f[1:] - f[:-1] for f in feats if len(f) > 1]
        to = [torch.as_tensor(s[1:]) for s in letter_seqs if len(s) > 1]
        self.transition_matrix_ = eye
        self.observation_matrix_ = eye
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
        if self.observation_cov is None:
            self.observation_cov_ = self.process_cov_.clone()
        else:
            self.observation_cov_ = as_covariance(self.observation_cov, d, "observation_cov")

    def _validate_fitted(self) -> None:
        K, d = self.n_letters_, self.n_features_
        expected = {
            "letter_means_": (K, d),
            "letter_covs_": (K, d, d),
            "drift_": (K, d),
            "process_cov_": (d, d),
            "observation_cov_": (d, d),
            "initial_cov_": (d, d),
        }
        for name, shape in expected.items():
            value = getattr(self, name)
            if tuple(value.shape) != shape or not torch.isfinite(value).all():
                raise ValueError(
                    f"{name} must be finite with shape {shape}; got {tuple(value.shape)}"
                )
        for name in ("letter_covs_", "process_cov_", "observation_cov_", "initial_cov_"):
            if (torch.linalg.cholesky_ex(getattr(self, name))[1] > 0).any():
                raise ValueError(f"{name} must be positive definite; got {getattr(self, name)}")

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
        check_is_fitted(self, _FITTED)
        f = self._features(sequence, allow_nan=False)
        if self.vocabulary_ is not None:
            return torch.as_tensor(self.vocabulary_.predict(f.numpy()))
        # Known letters: Mahalanobis-nearest letter Gaussian.
        L = torch.linalg.cholesky(self.letter_covs_)
        diff = (f.unsqueeze(-2) - self.letter_means_).unsqueeze(-1)
        white = torch.linalg.solve_triangular(L, diff, upper=False).squeeze(-1)
        return white.pow(2).sum(-1).argmin(-1)

    # -------------------------------------------------------- generation

    def model(
        self,
        n_steps: int,
        observations: Any = None,
        n_samples: int | None = None,
        *,
        data: dict[str, Any] | None = None,
        context: dict[str, Any] | None = None,
    ) -> dict:
        """Run the GDBN as a Pyro model over ``n_steps`` steps.

        Sites, for ``t`` in ``0 .. n_steps - 1``: ``letter_t`` (shape
        batch), ``x_t`` and ``z_t`` (shape batch + (d,)), where batch is
        ``()`` or ``(n_samples,)`` (plate ``"sequences"``). This is the one
        place where the per-step sites are unrolled, plated and conditioned;
        a variant changes what a step samples through :meth:`init`,
        :meth:`transition` and :meth:`observe` (see ``docs/design.md``,
        "The model is the engine").

        Parameters
        ----------
        n_steps : int
            Number of steps ``T``.
        observations : Tensor of shape (T, d), optional
            Generalized observations conditioning the ``z_t`` sites (NaN rows
            are left unobserved).
        n_samples : int, optional
            Independent sequences drawn in parallel.
        data : dict of str to array-like, optional
            Further site families to condition, each of shape (T, ...) with time
            first: entry ``name`` conditions the sites ``name_t`` (rows with a
            non-finite value are left unobserved). ``"z"`` here is the same as
            ``observations``.
        context : dict, optional
            Values the level methods read from ``state`` (e.g. a mission's
            points); copied into the state before :meth:`init`.

        Returns
        -------
        dict
            The final state (``"letter"``, ``"duration"``, ``"x"``, ``"z"`` and
            whatever the variant's level methods keep there).
        """
        check_is_fitted(self, _FITTED)
        check_scalar(n_steps, "n_steps", numbers.Integral, low=1)
        families = dict(data or {})
        if observations is not None:
            families["z"] = observations
        sites = self._conditioned_sites(n_steps, families)
        fn = poutine.condition(self._unrolled, data=sites) if sites else self._unrolled
        return fn(n_steps, n_samples, dict(context or {}))

    def _conditioned_sites(self, n_steps: int, families: dict[str, Any]) -> dict[str, Any]:
        sites: dict[str, torch.Tensor] = {}
        for name, values in families.items():
            v = torch.as_tensor(values)
            if v.is_floating_point():
                v = v.to(torch.float64)
            if name == "z" and v.shape != (n_steps, self.n_features_):
                raise ValueError(
                    f"observations must have shape ({n_steps}, {self.n_features_}); "
                    f"got {tuple(v.shape)}"
                )
            if v.dim() == 0 or v.shape[0] != n_steps:
                raise ValueError(
                    f"data[{name!r}] must have shape ({n_steps}, ...) with time first; got "
                    f"{tuple(v.shape)}"
                )
            for t in range(n_steps):
                if not v.is_floating_point() or torch.isfinite(v[t]).all():
                    sites[f"{name}_{t}"] = v[t]
        return sites

    def _unrolled(self, n_steps: int, n_samples: int | None, context: dict[str, Any]) -> dict:
        state: dict[str, Any] = dict(context)
        plate = (
            contextlib.nullcontext()
            if n_samples is None
            else pyro.plate("sequences", n_samples, dim=-1)
        )
        with plate:
            self.init(state)
            state["duration"] = torch.ones_like(state["letter"])
            self.observe(state, 0)
            # pyro.markov: step t depends on step t - 1 only, so enumeration
            # (infer_discrete, TraceEnum_ELBO) recycles dims and stays linear in T.
            for t in pyro.markov(range(1, n_steps)):
                prev = state["letter"]
                self.transition(state, t)
                state["duration"] = torch.where(
                    state["letter"] == prev,
                    state["duration"] + 1,
                    torch.ones_like(state["duration"]),
                )
                self.observe(state, t)
        return state

    def generate(self, n_steps: int, seed: int = 0, n_samples: int | None = None) -> dict:
        """Sample the model and stack every per-step site over time.

        Parameters
        ----------
        n_steps : int
            Number of steps ``T``.
        seed : int
            Random seed (the global RNG state is restored afterwards).
        n_samples : int, optional
            Number of sequences drawn in parallel.

        Returns
        -------
        dict of str to Tensor
            One entry per site family ``<name>_<t>``: ``"letter"`` of shape
            (T,) or (n_samples, T), ``"x"`` and ``"z"`` of shape (T, d) or
            (n_samples, T, d), and any site family a variant adds (stacked over
            the steps at which it exists, in time order).
        """
        return sample_site_families(self.model, n_steps, seed=seed, n_samples=n_samples)

    # --------------------------------------------------------- filtering

    def make_filter(
        self, table: TransitionTable | None = None, **kwargs: Any
    ) -> MarkovJumpParticleFilter:
        """Build a Markov jump particle filter over this GDBN's fitted levels.

        Parameters
        ----------
        table : TransitionTable, optional
            Replaces the fitted table (e.g. a jammed-hypothesis table over the
            same letters).
        **kwargs
            Passed to :class:`~gdbn.mjpf.MarkovJumpParticleFilter`
            (``n_particles``, ``weighting``, ``diagnostic_power``, ...).

        Returns
        -------
        MarkovJumpParticleFilter
        """
        check_is_fitted(self, _FITTED)
        table = self.table_ if table is None else table
        if table.n_letters_ != self.n_letters_:
            raise ValueError(
                f"table must have {self.n_letters_} letters like the vocabulary; got "
                f"{table.n_letters_}"
            )
        params: dict[str, Any] = {"use_durations": self.durations}
        params.update(kwargs)
        return MarkovJumpParticleFilter(
            table,
            self.letter_means_,
            self.letter_covs_,
            drift=self.drift_,
            transition_matrix=self.transition_matrix_,
            process_cov=self.process_cov_,
            observation_matrix=self.observation_matrix_,
            observation_cov=self.observation_cov_,
            initial_cov=self.initial_cov_,
            **params,
        )

    def filter(
        self,
        observations: Any,
        n_particles: int = 1000,
        weighting: str = "likelihood",
        seed: int = 0,
        **kwargs: Any,
    ) -> FilterRun:
        """Run the Markov jump particle filter over a raw sequence.

        Parameters
        ----------
        observations : array-like
            Raw sequence (like the training ones); NaN samples are dropouts.
        n_particles : int
            Number of particles.
        weighting : {"likelihood", "diagnostic", "both"}
            Particle weighting (see :class:`~gdbn.mjpf.MarkovJumpParticleFilter`).
        seed : int
            Seed of the filter's generator.
        **kwargs
            Passed to :meth:`make_filter`.

        Returns
        -------
        FilterRun
            Per-step abnormalities, letter posteriors, ... of shape (T, ...).
        """
        z = self._features(observations, allow_nan=True)
        mjpf = self.make_filter(n_particles=n_particles, weighting=weighting, **kwargs)
        return mjpf.run(z, seed=seed)

    def abnormality(self, observations: Any, kind: str = "kl", **kwargs: Any) -> torch.Tensor:
        """Per-step abnormality along a raw sequence.

        Parameters
        ----------
        observations : array-like
            Raw sequence.
        kind : {"kl", "observation", "letter"}
            ``"kl"``: discrete KL abnormality between predicted letters and the
            diagnostic message (eq. 18); ``"observation"``: Bhattacharyya
            distance between the predicted and observed state; ``"letter"``:
            between the prediction and the particle's letter Gaussian.
        **kwargs
            Passed to :meth:`filter`.

        Returns
        -------
        Tensor of shape (T,)
            NaN at missing observations.

        References
        ----------
        Krayani et al., eqs. (16), (18).
        """
        check_option(kind, "kind", ("kl", "observation", "letter"))
        run = self.filter(observations, **kwargs)
        return {
            "kl": run.abnormality,
            "observation": run.observation_distance,
            "letter": run.letter_distance,
        }[kind]

    def __repr__(self) -> str:
        K = getattr(self, "n_letters_", None)
        return f"{type(self).__name__}(max_letters={self.max_letters}, n_letters_={K})"
