"""Filtering a GDBN: the choice between the exact Kalman path and the general model path.

This module owns :class:`GDBNFiltering`, the part of :class:`gdbn.base.GDBN`
that filters raw sequences and scores them: :meth:`~GDBNFiltering.make_filter`,
:meth:`~GDBNFiltering.filter`, :meth:`~GDBNFiltering.abnormality` and the
diagnostic message of a variant's own observation level,
:meth:`~GDBNFiltering.letter_log_likelihood`. The general filter itself is
:class:`gdbn.model_filter.ModelParticleFilter` (re-exported here); the
Rao-Blackwellised one is :class:`gdbn.mjpf.MarkovJumpParticleFilter`.

References
----------
``docs/design.md``, "The MJPF and its abnormalities" and "Which abnormality
answers which question"; Krayani et al., eqs. (16), (18).
"""

from __future__ import annotations

import math
from typing import Any

import torch

from gdbn._checks import check_is_fitted, check_option
from gdbn.fitting import FITTED
from gdbn.mjpf import MarkovJumpParticleFilter
from gdbn.model_filter import ModelParticleFilter, ModelParticleState
from gdbn.particles import FilterRun
from gdbn.transitions import TransitionTable

__all__ = ["GDBNFiltering", "ModelParticleFilter", "ModelParticleState"]


class GDBNFiltering:
    """Filtering of :class:`~gdbn.base.GDBN` (a mixin; see that class).

    :meth:`make_filter` picks the filter: the Rao-Blackwellised
    :class:`~gdbn.mjpf.MarkovJumpParticleFilter` when the variant keeps the
    base's linear-Gaussian levels (:meth:`~gdbn.base.GDBN.uses_kalman_levels`),
    where it is exact and faster (1.2 vs 3.7 ms per step at 1000 particles
    and 13 letters, measured on a shared 2-core machine), else
    :class:`ModelParticleFilter` over the variant's own levels.
    """

    def make_filter(
        self, table: TransitionTable | None = None, *, method: str = "auto", **kwargs: Any
    ) -> MarkovJumpParticleFilter | ModelParticleFilter:
        """Build a Markov jump particle filter over this GDBN's fitted levels.

        Parameters
        ----------
        table : TransitionTable, optional
            Replaces the fitted table (e.g. a jammed-hypothesis table over the
            same letters); Kalman path only.
        method : {"auto", "kalman", "model"}
            ``"kalman"``: the Rao-Blackwellised filter over the fitted arrays
            (needs the base's levels); ``"model"``: the general filter that runs
            the variant's ``init`` / ``transition`` / ``observe``; ``"auto"``:
            ``"kalman"`` if :meth:`uses_kalman_levels`, else ``"model"``.
        **kwargs
            Passed to the filter (``n_particles``, ``weighting``,
            ``diagnostic_power``, ...; ``context`` on the model path).

        Returns
        -------
        MarkovJumpParticleFilter or ModelParticleFilter
        """
        check_is_fitted(self, FITTED)
        check_option(method, "method", ("auto", "kalman", "model"))
        kalman = self.uses_kalman_levels()
        if method == "kalman" and not kalman:
            raise ValueError(
                f"method='kalman' needs the base's linear-Gaussian levels; got "
                f"{type(self).__name__} overriding {self.overridden_levels()} (use "
                "method='model', or override uses_kalman_levels to return True if those "
                "overrides only add sites)"
            )
        if method == "model" or not kalman:
            if table is not None:
                raise ValueError(
                    "table must be None on the model path (the variant's letter_dist draws "
                    "the letters; override it to read another table); got a TransitionTable"
                )
            return ModelParticleFilter(self, **kwargs)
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
            Particle weighting: the observation's likelihood (exact Bayesian
            filtering), the diagnostic message of the particle's letter (as
            the authors do), or both.
        seed : int
            Seed of the filter's generator.
        **kwargs
            Passed to :meth:`make_filter` (e.g. ``method``, ``context``).

        Returns
        -------
        FilterRun
            Per-step abnormalities, letter posteriors, ... of shape (T, ...).
        """
        mjpf = self.make_filter(n_particles=n_particles, weighting=weighting, **kwargs)
        if isinstance(mjpf, MarkovJumpParticleFilter):
            z = self._features(observations, allow_nan=True)
        else:
            z = self._observation_rows(observations, None)
        return mjpf.run(z, seed=seed)

    def abnormality(
        self, observations: Any, kind: str = "observation", **kwargs: Any
    ) -> torch.Tensor:
        """Per-step abnormality along a raw sequence.

        Each kind answers one question (``docs/design.md``, "Which abnormality
        answers which question"):

        * ``"observation"`` (default) - *does the data leave what the model
          predicts?* Bhattacharyya distance between each particle's predicted
          observation and the observation. It rises on any regime the
          nominal model does not predict (faster turns, other speeds,
          zig-zags, offsets), with likelihood or diagnostic weighting.
        * ``"letter"`` - *is the state off the vocabulary?* Distance between
          the predicted state and its letter's Gaussian: rises when the state
          sits between or beyond the learned letters.
        * ``"kl"`` - *do the letters follow the nominal transition table?*
          The paper's discrete KL abnormality (eqs. 16, 18) between the
          predicted letter distribution and the diagnostic message. It is
          relative: an unseen regime that the diagnostic message spreads over
          many letters can *lower* it, so use it to compare hypotheses' tables
          (as the signal dictionary does), not as a novelty detector.
        * ``"surprise"`` - *how improbable is the observation?*
          ``-log p(z_t | z_{0:t-1})``, in nats (may be negative for densities).

        With ``weighting="likelihood"`` (default) the particles track the
        state given the model, so the distances measure how far the data is
        from the best nominal explanation; ``"diagnostic"`` moves particles
        to the letter nearest the data, which shrinks ``"letter"`` and
        ``"observation"`` and is what the paper's KL abnormality assumes.

        Parameters
        ----------
        observations : array-like
            Raw sequence.
        kind : {"observation", "letter", "kl", "surprise"}
            Which abnormality.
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
        check_option(kind, "kind", ("observation", "letter", "kl", "surprise"))
        run = self.filter(observations, **kwargs)
        if kind == "surprise":
            return torch.where(run.missing, torch.nan, -run.log_evidence)
        return {
            "kl": run.abnormality,
            "observation": run.observation_distance,
            "letter": run.letter_distance,
        }[kind]

    def letter_log_likelihood(self, observation: torch.Tensor) -> torch.Tensor:
        """``log p(z_t | S)`` for every letter: the model's diagnostic message, unnormalised.

        The general filter's ``lambda(S)`` when a variant replaces the
        observation level. The default runs the variant's :meth:`observe`
        (step 0, conditioned on the observation) on 64 fixed draws
        ``x ~ N(mean_S, cov_S)`` of each letter's Gaussian and averages the
        site's likelihood (Monte Carlo, seeded, so it is the same at every
        call); override it with a closed form where one exists (e.g. the
        column of an emission table).

        Parameters
        ----------
        observation : Tensor
            ``z_t`` as the ``z_t`` site takes it.

        Returns
        -------
        Tensor of shape (K,)
        """
        K, d, M = self.n_letters_, self.n_features_, 64
        g = torch.Generator().manual_seed(0)
        eps = torch.randn(M, K, d, 1, generator=g, dtype=torch.float64)
        L = torch.linalg.cholesky(self.letter_covs_ + 1e-9 * torch.eye(d, dtype=torch.float64))
        x = self.letter_means_ + (L @ eps).squeeze(-1)
        letters = torch.arange(K).expand(M, K)
        state = {"letter": letters, "duration": torch.ones_like(letters), "x": x}
        trace = self.trace_level("observe", state, 0, data={"z_0": observation})
        lp = trace.nodes["z_0"]["fn"].log_prob(observation).expand(M, K)
        return torch.logsumexp(lp, 0) - math.log(M)
