"""The Dictionary 3 GDBN with its jammer latent: ``J_t -> letter_t -> x_t -> z_t``.

This module owns :class:`SignalJammerGDBN`, the Pyro model of Fig. 4(c). It
is a :class:`gdbn.GDBN` whose extra level, the jammer indicator ``J_t``, is
written through the base's level hooks (:meth:`~SignalJammerGDBN.init`,
:meth:`~SignalJammerGDBN.transition`, :meth:`~SignalJammerGDBN.observe` and
their ``*_dist`` helpers); the base's :meth:`gdbn.GDBN.model` unrolls, plates
and conditions it (time under ``pyro.markov``), so Pyro's tools
(``poutine.trace``, ``Predictive``, ``pyro.condition``, ``infer_discrete``,
``TraceEnum_ELBO``, ``get_dependencies``) apply to it as to any variant. The
fitted level parameters are those of a
:class:`~gdbn.models.signal.letters.SignalGDBN` held in ``gdbn_``: summing
``J_t`` out (it is a function of the letter) gives that GDBN's letter chain.

References
----------
Krayani et al., Fig. 4(c) and Section III-B (Dictionary 3);
``docs/design.md``, "The model is the engine".
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pyro
import pyro.distributions as dist
import torch

from gdbn._checks import check_is_fitted
from gdbn.base import GDBN
from gdbn.models.signal.features import signal_features, sinr_features
from gdbn.models.signal.letters import SignalGDBN
from gdbn.models.signal.state import fitted_scalars
from gdbn.state import check_config, make_config, prefixed, unprefixed

__all__ = ["SignalJammerGDBN"]

#: Fitted attributes read through ``gdbn_`` (the letter level's parameters).
LEVEL_ATTRIBUTES = frozenset(
    {
        "n_letters_",
        "n_features_",
        "vocabulary_",
        "letter_means_",
        "letter_covs_",
        "letter_counts_",
        "letter_kinds_",
        "letter_jammed_",
        "letter_tables_",
        "letter_initial_",
        "jammer_transition_",
        "jammer_initial_",
        "table_",
        "transition_matrix_",
        "drift_",
        "process_cov_",
        "observation_matrix_",
        "observation_cov_",
        "initial_cov_",
        "upsilon_",
    }
)


class SignalJammerGDBN(GDBN):
    """The signal GDBN with the jammer indicator ``J_t`` as a level of its own.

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

    With ``context={"collapse_state": True}`` the continuous level is summed
    out onto the letter Gaussians: no ``x_t`` site and
    ``z_t ~ N(mean_{S_t}, cov_{S_t})``. That discrete HMM over ``(J_t, S_t)``
    is the model the jamming detector filters exactly.

    A subclass sets ``gdbn_`` (a fitted
    :class:`~gdbn.models.signal.letters.SignalGDBN`); the fitted level
    attributes (``letter_means_``, ``table_``, ``jammer_transition_``, ...,
    see ``LEVEL_ATTRIBUTES``) are read through it. Its state dict holds that
    GDBN's as part ``"gdbn"`` (arrays under ``"gdbn."``) and the subclass's
    fitted scalars listed in :attr:`state_scalars`.

    References
    ----------
    Krayani et al., Fig. 4(c).
    """

    #: Fitted attributes beside ``gdbn_`` stored in ``config["fitted"]``
    #: (a subclass lists its own).
    state_scalars: tuple[str, ...] = ()

    def __getattr__(self, name: str) -> Any:
        # Only reached when normal lookup fails: the level parameters live on
        # gdbn_, and an unfitted model has none (check_is_fitted sees None).
        if name in LEVEL_ATTRIBUTES:
            g = self.__dict__.get("gdbn_")
            if g is not None:
                return getattr(g, name)
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    def letter_features(self, sequence: Any) -> torch.Tensor:
        """``[Gamma_t, dGamma_t]`` of a (T,) SINR or a (T, 2) ``[sinr_db, jammed]`` array.

        Parameters
        ----------
        sequence : array-like of shape (T,) or (T, 2)

        Returns
        -------
        Tensor of float64 of shape (T, 2)
        """
        return sinr_features(sequence)

    # --------------------------------------------------------- the levels

    def init(self, state: dict[str, torch.Tensor]) -> None:
        """Sample ``J_0``, ``letter_0`` and (unless collapsed) ``x_0``.

        Parameters
        ----------
        state : dict
            Filled with ``"J"``, ``"letter"`` (LongTensor of shape batch) and
            ``"x"`` (shape batch + (2,)).
        """
        state["J"] = pyro.sample("J_0", self.initial_jammer_dist())
        state["letter"] = pyro.sample("letter_0", self.initial_letter_dist(state))
        if not state.get("collapse_state"):
            state["x"] = pyro.sample("x_0", self.initial_state_dist(state))

    def transition(self, state: dict[str, torch.Tensor], t: int) -> None:
        """Sample ``J_t``, then ``letter_t`` given it and ``letter_{t-1}``, then ``x_t``.

        Parameters
        ----------
        state : dict
            Holds the previous ``"J"``, ``"letter"`` and ``"x"``; updated in place.
        t : int
            Time step (``>= 1``).
        """
        state["J"] = pyro.sample(f"J_{t}", self.jammer_dist(state))
        state["letter"] = pyro.sample(f"letter_{t}", self.letter_dist(state))
        if not state.get("collapse_state"):
            state["x"] = pyro.sample(f"x_{t}", self.state_dist(state))

    def observe(self, state: dict[str, torch.Tensor], t: int) -> None:
        """Sample ``z_t`` given ``x_t`` (or given the letter when collapsed).

        Parameters
        ----------
        state : dict
            Holds ``"x"`` (or ``"letter"``); ``"z"`` is added.
        t : int
            Time step.
        """
        if state.get("collapse_state"):
            state["z"] = pyro.sample(f"z_{t}", self.letter_observation_dist(state))
        else:
            super().observe(state, t)

    # ------------------------------------------ the levels' distributions

    def initial_jammer_dist(self) -> dist.Categorical:
        """``P(J_0)``, a Categorical over {0, 1}."""
        check_is_fitted(self, ("jammer_initial_",))
        return dist.Categorical(probs=self.jammer_initial_)

    def jammer_dist(self, state: dict[str, torch.Tensor]) -> dist.Categorical:
        """``P(J_t | J_{t-1})``, batched over ``state["J"]``."""
        check_is_fitted(self, ("jammer_transition_",))
        return dist.Categorical(probs=self.jammer_transition_[state["J"]])

    def initial_letter_dist(self, state: dict[str, torch.Tensor] | None = None) -> dist.Categorical:
        """``P(S_0 | J_0)``, or the letter chain's marginal ``P(S_0)`` without ``state["J"]``."""
        if state is None or "J" not in state:
            return super().initial_letter_dist()
        check_is_fitted(self, ("letter_initial_",))
        return dist.Categorical(probs=self.letter_initial_[state["J"]])

    def letter_dist(self, state: dict[str, torch.Tensor]) -> dist.Categorical:
        """``P_{J_t}(S_t | S_{t-1})``; ``state`` holds ``J_t`` (``"J"``) and ``S_{t-1}``.

        Without ``state["J"]`` (a filter that tracks letters only) this is the
        letter chain's ``P(S_t | S_{t-1}) = sum_j P(j | J(S_{t-1})) P_j(S_t | S_{t-1})``,
        ``table_``: ``J_t`` is a function of ``S_t``, so summing it out is exact.
        """
        if "J" not in state:
            return super().letter_dist(state)
        check_is_fitted(self, ("letter_tables_",))
        return dist.Categorical(probs=self.letter_tables_[state["J"], state["letter"]])

    def letter_observation_dist(self, state: dict[str, torch.Tensor]) -> dist.MultivariateNormal:
        """``p(z_t | S_t) = N(mean_{S_t}, cov_{S_t})``, the collapsed observation level."""
        check_is_fitted(self, ("letter_means_", "letter_covs_"))
        letter = state["letter"]
        return dist.MultivariateNormal(self.letter_means_[letter], self.letter_covs_[letter])

    # ------------------------------------------------------------ the model

    def model(
        self,
        n_steps: int,
        observations: Any = None,
        n_samples: int | None = None,
        *,
        data: dict[str, Any] | None = None,
        context: dict[str, Any] | None = None,
    ) -> dict:
        """Run ``J_t -> letter_t -> x_t -> z_t`` as a Pyro model (the base's :meth:`GDBN.model`).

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
        data : dict of str to array-like, optional
            Further site families to condition (``"J"``, ``"letter"``, ``"x"``),
            each of shape (T, ...).
        context : dict, optional
            ``{"collapse_state": True}`` sums the continuous level out (see the
            class docstring).

        Returns
        -------
        dict
            The final state: ``"J"``, ``"letter"``, ``"x"`` (unless collapsed),
            ``"z"``, ``"duration"``.

        References
        ----------
        Krayani et al., Fig. 4(c) and Section III-B (Dictionary 3).
        """
        check_is_fitted(self, ("gdbn_",))
        z = None
        if observations is not None:
            z = torch.as_tensor(np.asarray(observations, dtype=np.float64))
            if z.dim() == 1:
                z = torch.from_numpy(signal_features(z.numpy()))
            if z.shape != (n_steps, 2):
                raise ValueError(
                    f"observations must have shape ({n_steps},) or ({n_steps}, 2); got "
                    f"{tuple(z.shape)}"
                )
        return super().model(n_steps, z, n_samples, data=data, context=context)

    # --------------------------------------------------------------- state

    def state_dict(self) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
        """Return the fitted letter level and scalars as tensors and a strict-JSON config.

        Returns
        -------
        arrays : dict of str to Tensor
            ``gdbn_``'s arrays (:meth:`SignalGDBN.state_dict`: counts,
            dynamics, ``table.*``, ``vocabularies.<k>.*``) under ``"gdbn."``.
        config : dict
            Kind (the class name), schema, params, the fitted scalars of
            :attr:`state_scalars` (without their trailing ``_``) and part
            ``"gdbn"``.
        """
        check_is_fitted(self, ("gdbn_", *self.state_scalars))
        gdbn_arrays, gdbn_config = self.gdbn_.state_dict()
        fitted = {name.removesuffix("_"): getattr(self, name) for name in self.state_scalars}
        return prefixed(gdbn_arrays, "gdbn"), make_config(self, fitted, {"gdbn": gdbn_config})

    @classmethod
    def from_state_dict(cls, arrays: dict[str, Any], config: dict[str, Any]) -> Any:
        """Rebuild a fitted model from :meth:`state_dict` output.

        Parameters
        ----------
        arrays : dict of str to Tensor
        config : dict

        Returns
        -------
        SignalJammerGDBN
            Of class ``cls``; its level parameters, scores and generated
            sequences equal the original's bit for bit.

        Raises
        ------
        ValueError
            If ``config["kind"]`` is not the class name (e.g. a bundle of the
            former ``"signal_dictionary"`` format), the schema differs, or an
            array, fitted scalar or part is missing.
        """
        self = cls(**check_config(config, cls.__name__))
        scalars = fitted_scalars(config, cls.state_scalars, cls.__name__)
        self.gdbn_ = SignalGDBN.from_state_dict(unprefixed(arrays, "gdbn"), config["parts"]["gdbn"])
        for name, value in scalars.items():
            setattr(self, name, value)
        return self
