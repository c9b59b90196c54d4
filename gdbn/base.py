"""The ``GDBN`` base class: one abstract class per model family, short variants.

This module owns :class:`GDBN`, the template from which every Generalized
Dynamic Bayesian Network variant is defined (in the spirit of Pyro's
``CompartmentalModel``), and its Pyro model. A GDBN has three levels, each an
explicit Pyro site per time step:

* ``letter_t`` - the discrete superstate (a letter of the vocabulary), drawn
  from the fitted transition table (optionally refined by time-in-letter);
* ``x_t`` - the continuous latent generalized state, with the letter's
  dynamics ``x_t = A x_{t-1} + U_S + w``, ``w ~ N(0, Q)`` (``U_S`` the
  letter's mean derivative);
* ``z_t`` - the observation, ``z_t = H x_t + v``, ``v ~ N(0, R)``.

A variant fills in :meth:`GDBN.letter_features` (what the generalized state of
a raw sequence is) and may override the level methods :meth:`GDBN.init`,
:meth:`GDBN.transition`, :meth:`GDBN.observe`, their ``*_dist`` helpers and
:meth:`GDBN.observation_data`, plus the fit hooks ``fit_dynamics`` /
``fit_observation`` (:mod:`gdbn.fitting`) that learn what its levels need.
The levels are the single source of truth (``docs/design.md``, "The model is
the engine"): :meth:`GDBN.model` / :meth:`GDBN.generate` run them under Pyro,
and ``filter`` / ``abnormality`` (:mod:`gdbn.filtering`) propose from and
weight by them, falling back on the exact Rao-Blackwellised Kalman filter
only while the base's linear-Gaussian levels are in force
(:meth:`GDBN.uses_kalman_levels`). :func:`gdbn.testing.check_gdbn` checks a
variant against this contract.

References
----------
Krayani et al., Section III-B and Fig. 4 (the dictionaries as GDBNs),
eqs. (16), (18) (abnormalities; ``docs/design.md``, "Equation numbering").
"""

from __future__ import annotations

import contextlib
import numbers
import re
from abc import ABC, abstractmethod
from typing import Any

import pyro
import pyro.distributions as dist
import torch
from pyro import poutine
from sklearn.base import BaseEstimator

from gdbn._checks import check_is_fitted, check_option, check_scalar
from gdbn.filtering import GDBNFiltering
from gdbn.fitting import FITTED, GDBNFitting
from gdbn.gng import GrowingNeuralGas
from gdbn.state import StateDictMixin

__all__ = ["GDBN", "LEVEL_METHODS", "generalized_state", "sample_site_families"]

#: The methods that define a GDBN's levels; a variant overriding any of them
#: is filtered by the general model path unless it declares otherwise.
LEVEL_METHODS = (
    "init",
    "transition",
    "observe",
    "initial_letter_dist",
    "letter_dist",
    "initial_state_dist",
    "state_dist",
    "observation_dist",
    "observation_data",
)
_OBSERVATION_METHODS = ("observe", "observation_dist", "observation_data")
_DYNAMICS = ("drift_", "transition_matrix_", "process_cov_", "initial_cov_")
_OBSERVATION = ("observation_matrix_", "observation_cov_")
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


class GDBN(StateDictMixin, GDBNFitting, GDBNFiltering, BaseEstimator, ABC):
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
        ``A`` (identity unless :meth:`fit_dynamics` learns another).
    drift_ : Tensor of shape (K, d)
        ``U_S``: mean of ``x_t - x_{t-1}`` over steps spent in letter ``S``.
    process_cov_ : Tensor of shape (d, d)
        ``Q``: pooled covariance of the residuals ``x_t - x_{t-1} - U_{S_t}``.
    observation_matrix_ : Tensor of shape (m, d)
        ``H`` (identity by default: the generalized state is observed).
    observation_cov_ : Tensor of shape (m, m)
        ``R``. Both are set by :meth:`fit_observation`; a variant that
        replaces the observation level sets its own attributes there instead.
    initial_cov_ : Tensor of shape (d, d)
        Prior covariance of ``x_0`` around its letter's mean (the pooled
        within-letter covariance).

    Notes
    -----
    To write a variant: fill in :meth:`letter_features`; change a level's
    distribution by overriding its ``*_dist`` helper (or the level method
    itself, which the general filter honours too); learn the parameters it
    needs in the fit hooks :meth:`fit_dynamics` / :meth:`fit_observation`;
    say what ``z_t`` observes with :meth:`observation_data`; and run
    :func:`gdbn.testing.check_gdbn`.

    ``GDBN`` is a scikit-learn estimator: ``__init__`` stores its arguments
    only, so ``get_params`` / ``set_params`` / ``sklearn.base.clone`` work on
    every variant whose ``__init__`` does the same.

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

    def observation_data(self, sequence: Any) -> torch.Tensor:
        """Return what the ``z_t`` sites observe in one raw sequence, time first.

        The default is :meth:`letter_features` (the generalized state is
        observed). Override it together with :meth:`observation_dist` when the
        observation is something else, e.g. a discrete symbol per step.

        Parameters
        ----------
        sequence : array-like
            One raw sequence.

        Returns
        -------
        Tensor of shape (T, ...)
            Row ``t`` conditions the site ``z_t``; a floating row with a NaN is
            missing.
        """
        return self.letter_features(sequence)

    def _observation_rows(self, sequence: Any, features: torch.Tensor | None) -> torch.Tensor:
        # The observations of a raw sequence; the features themselves unless
        # the variant says otherwise (and then checked to be time first).
        if type(self).observation_data is GDBN.observation_data:
            return self._features(sequence, allow_nan=True) if features is None else features
        z = torch.as_tensor(self.observation_data(sequence))
        if z.is_floating_point():
            z = z.to(torch.float64)
        if z.dim() == 0:
            raise ValueError(
                f"{type(self).__name__}.observation_data must return shape (T, ...) with time "
                f"first; got a scalar"
            )
        return z

    def overridden_levels(self) -> list[str]:
        """Names of the level methods (:data:`LEVEL_METHODS`) this variant overrides."""
        return [n for n in LEVEL_METHODS if getattr(type(self), n) is not getattr(GDBN, n)]

    def uses_kalman_levels(self) -> bool:
        """Whether the base's linear-Gaussian levels are in force.

        Then the Rao-Blackwellised Kalman filter over the fitted arrays is the
        exact (and fast) filter of the model. True when no level method is
        overridden; a variant whose overrides only add sites (e.g. a
        deterministic cost layer) and keep drawing ``letter_t`` / ``x_t`` /
        ``z_t`` from the base's ``*_dist`` helpers may override this to return
        True (:func:`gdbn.testing.check_gdbn` then checks that they do).

        Returns
        -------
        bool
        """
        return not self.overridden_levels()

    def uses_base_observation(self) -> bool:
        """Whether the observation level is the base's ``z_t ~ N(H x_t, R)``.

        Returns
        -------
        bool
        """
        overridden = set(self.overridden_levels())
        return self.uses_kalman_levels() or not overridden & set(_OBSERVATION_METHODS)

    def initial_letter_dist(self) -> dist.Categorical:
        """``P(S_0)``, a Categorical over ``K`` letters."""
        check_is_fitted(self, FITTED)
        return dist.Categorical(probs=self.table_.initial_probs_)

    def letter_dist(self, state: dict[str, torch.Tensor]) -> dist.Categorical:
        """``P(S_t | S_{t-1} [, tau])``, batched over ``state["letter"]``.

        References
        ----------
        Krayani et al., eq. (15): ``P(l_t | l_{t-1})``.
        """
        check_is_fitted(self, FITTED)
        prev = state["letter"]
        if self.durations:
            rows = self.table_.transition_probs_given_duration(prev, state["duration"])
            return dist.Categorical(probs=rows)
        return dist.Categorical(probs=self.table_.probs_[prev])

    def initial_state_dist(self, state: dict[str, torch.Tensor]) -> dist.MultivariateNormal:
        """``p(x_0 | S_0) = N(mean_{S_0}, initial_cov_)``."""
        check_is_fitted(self, FITTED + _DYNAMICS)
        return dist.MultivariateNormal(self.letter_means_[state["letter"]], self.initial_cov_)

    def state_dist(self, state: dict[str, torch.Tensor]) -> dist.MultivariateNormal:
        """``p(x_t | x_{t-1}, S_t) = N(A x_{t-1} + U_{S_t}, Q)``."""
        check_is_fitted(self, FITTED + _DYNAMICS)
        loc = state["x"] @ self.transition_matrix_.T + self.drift_[state["letter"]]
        return dist.MultivariateNormal(loc, self.process_cov_)

    def observation_dist(self, state: dict[str, torch.Tensor]) -> dist.MultivariateNormal:
        """``p(z_t | x_t) = N(H x_t, R)``."""
        check_is_fitted(self, FITTED + _OBSERVATION)
        return dist.MultivariateNormal(
            state["x"] @ self.observation_matrix_.T, self.observation_cov_
        )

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
        check_is_fitted(self, FITTED)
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
            if name == "z" and not self.overridden_levels() and v.shape != (
                n_steps,
                self.n_features_,
            ):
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

    def trace_level(
        self,
        level: str,
        state: dict[str, Any],
        t: int,
        *,
        n_particles: int | None = None,
        data: dict[str, Any] | None = None,
    ) -> Any:
        """Run one level method at step ``t`` under Pyro's trace: what the filters call.

        Together with :meth:`model` this is where the per-step sites are
        plated and conditioned; the particle filters step a variant through it
        instead of writing their own plate or condition code.

        Parameters
        ----------
        level : {"init", "transition", "observe"}
        state : dict
            Updated in place by the level method.
        t : int
        n_particles : int, optional
            Runs the level under ``pyro.plate("particles", n_particles)``.
        data : dict of str to Tensor, optional
            Site values to condition (e.g. ``{"z_t": z}``).

        Returns
        -------
        pyro.poutine.Trace
        """
        check_option(level, "level", ("init", "transition", "observe"))
        plate = (
            contextlib.nullcontext()
            if n_particles is None
            else pyro.plate("particles", n_particles, dim=-1)
        )
        with poutine.trace() as tracer, poutine.condition(data=dict(data or {})), plate:
            if level == "init":
                self.init(state)
            else:
                getattr(self, level)(state, t)
        return tracer.trace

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

    def __repr__(self, N_CHAR_MAX: int = 700) -> str:
        # scikit-learn's parameter repr, plus the vocabulary size once fitted.
        text = super().__repr__(N_CHAR_MAX)
        K = getattr(self, "n_letters_", None)
        return text if K is None else f"{text[:-1]}{', ' if text[-2] != '(' else ''}n_letters_={K})"
