"""The motion dictionary as a GDBN: token, word and letter layers over the attractor.

This module owns :class:`MotionDictionary`, Dictionary 2 as a subclass of
:class:`~gdbn.base.GDBN`. Its level methods express the paper's layers: the
token latent ``j`` of eq. (13) and a word of it (:meth:`MotionDictionary.init`),
the word's spelled velocity letters and the Kalman attractor of eq. (14),
``x_{t+1} = x_t + alpha l_t^v dt + eps_t`` (:meth:`MotionDictionary.transition`);
the base's :meth:`~gdbn.base.GDBN.model` unrolls, plates and conditions them.
Fitting, word transfer, execution and state dicts come from the mixins of
:mod:`~gdbn.models.motion.fitting`, :mod:`~gdbn.models.motion.candidates`,
:mod:`~gdbn.models.motion.execution` and :mod:`~gdbn.models.motion.state`;
see ``docs/design.md``, "The model is the engine" and "Equation numbering".
"""

from __future__ import annotations

import numbers
from collections.abc import Sequence
from typing import Any

import numpy as np
import pyro
import pyro.distributions as dist
import torch
from pyro import poutine

from gdbn._checks import check_is_fitted, check_scalar
from gdbn.base import GDBN
from gdbn.mjpf import MarkovJumpParticleFilter
from gdbn.models.motion.candidates import CandidatesMixin
from gdbn.models.motion.execution import ExecutionMixin
from gdbn.models.motion.fitting import FittingMixin
from gdbn.models.motion.geometry import _F64
from gdbn.models.motion.letters import velocity_features
from gdbn.models.motion.state import StateMixin
from gdbn.models.motion.tokens import TokensMixin
from gdbn.transitions import TransitionTable

__all__ = ["MotionDictionary"]

_FITTED = ("tokens_", "token_probs_", "word_heights_", "word_probs_", "letters_")
_FIX_STD_M = 0.5  # position-fix standard deviation of observation_cov_ (as attractor())


class MotionDictionary(
    StateMixin, TokensMixin, FittingMixin, CandidatesMixin, ExecutionMixin, GDBN
):
    """Dictionary 2: velocity words in jammer-type tokens, with the attractor that flies them.

    Parameters
    ----------
    max_letters : int
        Largest velocity-letter vocabulary the growing neural gas may learn.
    offset_bin : float
        Width, in radii, of the grid of lateral offsets ``q`` on which a
        token keeps representative words.
    words_per_bin : int
        Representative words kept per token and offset bin (farthest-point
        sampling over the approach features), bounding memory whatever the
        number of demonstrations.
    window : float
        Half-width, in radii, of the word profile grid along the leg.
    grid_step : float
        Spacing, in radii, of the profile grid.
    scales : sequence of float
        Default profile scalings of :meth:`candidate_paths` (each >= 1).
    alpha : float
        Attraction strength of eq. (14), ``alpha = K_v / (1 + K_v)`` in (0, 1).
        The demonstrations fix only the flown step ``alpha * l^v * dt``, so a
        letter (a flown velocity) is commanded as ``l^v / alpha``.
    max_training_letters : int
        Cap on the velocity letters the vocabulary is learned from (legs are
        subsampled beyond it, deterministically given ``random_state``).
    reg_covar : float
        Diagonal regularisation of fitted covariances.
    random_state : int
        Seed of the subsampling and of the vocabulary.

    Attributes
    ----------
    tokens_ : Tensor of shape (n_tokens, 2)
        Token keys ``(radius_m, power_w)``; row 0 is ``T_0`` (nominal, key
        ``(0, 0)``), the others are sorted.
    token_counts_ : Tensor of shape (n_tokens,)
        Demonstrated H1 legs per token (a multi-jammer leg counts for the
        type of the first jammer it meets).
    token_probs_ : Tensor of shape (n_tokens,)
        ``P(j)``, the prior of the token latent (eq. 13).
    grid_ : Tensor of shape (G,)
        Profile abscissae ``xi`` (radii, jammer frame).
    word_token_ : LongTensor of shape (W,)
        Token of every word; words are grouped by token, word 0 is the
        nominal straight word.
    token_word_offsets_ : LongTensor of shape (n_tokens + 1,)
        Words of token ``j`` are ``token_word_offsets_[j] : [j + 1]``.
    word_offset_ : Tensor of shape (W,)
        Lateral offset ``q = s dy / r`` of the jammer that made each word
        (NaN for the nominal word).
    word_features_ : Tensor of shape (W, 3)
        Index features ``(q, 1/|xi_a|, 1/|xi_b|)`` (leg ends in radii).
    word_heights_ : Tensor of shape (W, G)
        Word profiles ``eta = w(xi)`` in the jammer frame (NaN row for word 0).
    word_weights_ : Tensor of shape (W,)
        Number of demonstrated legs each representative word stands for.
    word_probs_ : Tensor of shape (n_tokens, max_words)
        ``P(word | j)`` over the token's words (zero padded).
    word_letters_ : LongTensor of shape (W, L)
        Letter sequence of each word (``-1`` padded); word 0 has none.
    word_lengths_ : LongTensor of shape (W,)
    word_start_ : Tensor of shape (W, 2)
        Start of each word's letter sequence, jammer frame, in radii.
    letters_ : MotionLetters
        The fitted velocity-letter GDBN (vocabulary, transition table).
    letter_velocities_ : Tensor of shape (K, 3)
        Letter means ``[v_x, v_y, 0]`` in m/s (canonical leg frame).
    nominal_letter_ : int
        Letter of straight flight along the leg.
    process_cov_ : Tensor of shape (2, 2)
        ``Sigma`` of eq. (14): covariance (m^2) of the flown step around
        ``alpha * l^v * dt`` (the letters' quantisation error).
    speed_mps_, step_m_, step_duration_s_ : float
        The demonstrations' speed and sampling.
    n_legs_ : dict
        Counts of the legs seen (evasive, single_jammer, multi_jammer,
        nominal, words_from, non_monotone).

    As a :class:`~gdbn.base.GDBN` the dictionary's continuous state ``x_t``
    is the position (jammer frame of the word, metres) and its letters are
    the velocity letters: :meth:`init`, :meth:`transition` and
    :meth:`observe` add the token and word layers on top, and the base's
    :meth:`~gdbn.base.GDBN.model` unrolls them (see :meth:`model`). The base
    level attributes it sets after fitting:

    vocabulary_, n_letters_, table_, letter_means_, letter_covs_, letter_counts_
        Those of ``letters_`` (the velocity letters' vocabulary, transition
        table and Gaussians over ``[v_x, v_y]``); :meth:`make_filter`, hence
        :meth:`filter`, :meth:`abnormality` and :meth:`encode`, run on a
        velocity word like ``letters_``'s.
    n_features_ : int
        2.
    transition_matrix_, observation_matrix_ : Tensor of shape (2, 2)
        Identity.
    drift_ : Tensor of shape (K, 2)
        ``U_S = l^v dt``: the step flown under each letter (eq. 14 with the
        letter commanded at ``l^v / alpha``).
    observation_cov_ : Tensor of shape (2, 2)
        Covariance of a position fix (``0.5^2 I`` m^2, as :meth:`attractor`).
    initial_cov_ : Tensor of shape (2, 2)
        ``process_cov_``: ``x_0`` around the word's start.

    References
    ----------
    Krayani et al., Section III-A (Dictionary 2), eqs. (13), (14), (21).
    """

    def __init__(
        self,
        *,
        max_letters: int = 16,
        offset_bin: float = 0.1,
        words_per_bin: int = 4,
        window: float = 3.0,
        grid_step: float = 0.05,
        scales: Sequence[float] = (1.0, 1.15, 1.3),
        alpha: float = 0.5,
        max_training_letters: int = 60_000,
        reg_covar: float = 1e-6,
        random_state: int = 0,
    ):
        super().__init__(max_letters=max_letters, reg_covar=reg_covar, random_state=random_state)
        self.offset_bin = offset_bin
        self.words_per_bin = words_per_bin
        self.window = window
        self.grid_step = grid_step
        self.scales = scales
        self.alpha = alpha
        self.max_training_letters = max_training_letters

    def fit(
        self, dataset: Any, mission_ids: Any = None, *, shard_map: Any = None
    ) -> MotionDictionary:
        """Learn the dictionary from a dataset's H1 flights (:meth:`fit_dataset`).

        Parameters
        ----------
        dataset : gdbn.datasets.storage.Dataset
        mission_ids : iterable of int, optional
        shard_map : callable, optional
            See :meth:`fit_dataset`.

        Returns
        -------
        MotionDictionary
            ``self``, fitted.
        """
        return self.fit_dataset(dataset, mission_ids, shard_map=shard_map)

    def _bind_levels(self) -> None:
        """Set the base GDBN's level attributes (on ``self`` only) from the fitted dictionary.

        Run after fitting and by :meth:`from_state_dict`: ``table_`` and
        ``vocabulary_`` are ``letters_``'s own objects (shared, not copied).
        """
        lt = self.letters_
        eye = torch.eye(2, dtype=_F64)
        self.vocabulary_ = lt.vocabulary_
        self.n_letters_ = lt.n_letters_
        self.n_features_ = 2
        self.table_ = lt.table_
        self.letter_means_ = lt.letter_means_
        self.letter_covs_ = lt.letter_covs_
        self.letter_counts_ = lt.letter_counts_
        self.transition_matrix_ = eye
        self.observation_matrix_ = eye.clone()
        self.drift_ = self.letter_velocities_[:, :2] * self.step_duration_s_
        self.observation_cov_ = _FIX_STD_M**2 * eye
        self.initial_cov_ = self.process_cov_

    def letter_features(self, sequence: Any) -> torch.Tensor:
        """Horizontal velocities of a velocity word (the letters' generalized state).

        Parameters
        ----------
        sequence : array-like of shape (T, 2) or (T, 3)
            Velocity letters in m/s.

        Returns
        -------
        Tensor of float64 of shape (T, 2)
        """
        return velocity_features(sequence)

    def make_filter(
        self, table: TransitionTable | None = None, **kwargs: Any
    ) -> MarkovJumpParticleFilter:
        """Markov jump particle filter of the velocity letters (``letters_``'s).

        A velocity word, not a position track, is what the letters describe,
        so :meth:`filter` and :meth:`abnormality` run on velocity words with
        the letter GDBN's levels.

        Parameters
        ----------
        table : TransitionTable, optional
        **kwargs
            As in :meth:`gdbn.base.GDBN.make_filter`.

        Returns
        -------
        MarkovJumpParticleFilter
        """
        check_is_fitted(self, _FITTED)
        return self.letters_.make_filter(table, **kwargs)

    def filter(self, observations: Any, *args: Any, **kwargs: Any) -> Any:
        """Filter a velocity word with the letter GDBN (``letters_.filter``).

        Parameters
        ----------
        observations : array-like of shape (T, 2) or (T, 3)
            A velocity word in m/s; NaN rows are dropouts.
        *args, **kwargs
            As in :meth:`gdbn.base.GDBN.filter`.

        Returns
        -------
        FilterRun
        """
        check_is_fitted(self, _FITTED)
        return self.letters_.filter(observations, *args, **kwargs)

    # ------------------------------------------------------------ levels

    def token_dist(self) -> dist.Categorical:
        """``P(j)``, the token prior of eq. (13)."""
        check_is_fitted(self, _FITTED)
        return dist.Categorical(probs=self.token_probs_)

    def word_dist(self, state: dict[str, Any]) -> dist.Categorical:
        """``P(word | j)`` over the token's words (index within the token)."""
        return dist.Categorical(probs=self.word_probs_[state["j"]])

    def initial_state_dist(self, state: dict[str, Any]) -> dist.MultivariateNormal:
        """``p(x_0 | word) = N(start_word * r_j, Sigma)``, jammer frame in metres."""
        start = self.word_start_[state["word"]] * self.tokens_[:, 0][state["j"]].unsqueeze(-1)
        return dist.MultivariateNormal(start, self.process_cov_)

    def letter_dist(self, state: dict[str, Any]) -> dist.Categorical:
        """``P(l_t | word)``: a point mass on the word's letter ``t = state["step"]``.

        After the word's last letter (and for the nominal word) the letter is
        the nominal one, straight flight.
        """
        t, word = state["step"], state["word"]
        L = self.word_letters_.shape[1]
        spelled = self.word_letters_[word, min(t, L - 1)]
        letter = torch.where(
            (t < self.word_lengths_[word]) & (spelled >= 0),
            spelled,
            torch.full_like(spelled, self.nominal_letter_),
        )
        onehot = torch.nn.functional.one_hot(letter, self.n_letters).to(_F64)
        return dist.Categorical(probs=onehot)

    def state_dist(self, state: dict[str, Any]) -> dist.MultivariateNormal:
        """``p(x_{t+1} | x_t, l_t)``: the attractor of eq. (14) under the letter.

        The letter's velocity ``state["velocity"]`` is commanded at
        ``1 / alpha`` so that the flown step is the demonstrated one.
        """
        att = state.get("attractor")
        if att is None:
            att = self.attractor()
        command = state["velocity"][..., :2] / att.alpha
        return att.predictive_message(state["x"], torch.zeros(2, 2, dtype=_F64), command)

    def observation_dist(self, state: dict[str, Any]) -> dist.MultivariateNormal:
        """``p(z_t | x_t) = N(x_t, observation_cov_)``, a position fix (no site in the model)."""
        return dist.MultivariateNormal(state["x"], self.observation_cov_)

    def init(self, state: dict[str, Any]) -> None:
        """Sample the token ``j``, its ``word``, ``x_0`` and ``letter_0``.

        Parameters
        ----------
        state : dict
            May hold ``"token"`` (observed ``j``) and ``"horizon"`` (number
            of letters); filled with ``"j"``, ``"word"`` (global index),
            ``"x"``, ``"letter"``, ``"velocity"`` and the histories
            ``"letters"`` / ``"positions"``.
        """
        token = state.get("token")
        obs = None if token is None else torch.as_tensor(token, dtype=torch.long)
        state["j"] = pyro.sample("j", self.token_dist(), obs=obs)
        word_in = pyro.sample("word", self.word_dist(state))
        state["word"] = self.token_word_offsets_[state["j"]] + word_in
        state["attractor"] = self.attractor()
        state["x"] = pyro.sample("x_0", self.initial_state_dist(state))
        state["positions"], state["letters"] = [state["x"]], []
        self._spell(state, 0)

    def transition(self, state: dict[str, Any], t: int) -> None:
        """Fly ``x_t`` under ``letter_{t-1}`` (eq. 14), then spell ``letter_t``.

        Parameters
        ----------
        state : dict
            As left by :meth:`init`; updated in place.
        t : int
            Position index (``>= 1``); no letter is spelled at the horizon.
        """
        state["x"] = pyro.sample(f"x_{t}", self.state_dist(state))
        state["positions"].append(state["x"])
        self._spell(state, t)

    def observe(self, state: dict[str, Any], t: int) -> None:
        """No site: the positions ``x_t`` are the observed level.

        Condition them with ``positions`` (``data={"x": ...}``);
        :meth:`observation_dist` gives a noisy position fix for a variant
        that wants one.

        Parameters
        ----------
        state : dict
        t : int
        """

    def _spell(self, state: dict[str, Any], t: int) -> None:
        horizon = state.get("horizon")
        if horizon is not None and t >= horizon:
            return
        state["step"] = t
        state["letter"] = pyro.sample(f"letter_{t}", self.letter_dist(state))
        state["velocity"] = pyro.deterministic(
            f"velocity_{t}", self.letter_velocities_[state["letter"]], event_dim=1
        )
        state["letters"].append(state["letter"])

    # ------------------------------------------------------------ Pyro model

    def model(
        self,
        n_steps: int,
        token: int | None = None,
        positions: Any = None,
        n_samples: int | None = None,
        *,
        data: dict[str, Any] | None = None,
        context: dict[str, Any] | None = None,
    ) -> dict[str, torch.Tensor]:
        """Run Dictionary 2 as a Pyro generative model: token, word, letters, positions.

        ``j ~ Categorical(token_probs_)`` picks the token (eq. 13), ``word ~
        Categorical(word_probs_[j])`` a word of it; the word spells its
        velocity letters (after its last letter, and for ``T_0``, the nominal
        letter: straight flight), and the attractor of eq. (14) moves the
        position by ``alpha * l_t^v * dt`` with ``l_t^v`` the letter's velocity
        commanded at ``1 / alpha`` (so the step is the demonstrated one) plus
        ``eps_t ~ N(0, process_cov_)``. Positions are in the word's jammer
        frame in metres (jammer at the origin, leg along ``+x``, the detour to
        ``+y``; a nominal word starts at the origin). The base's
        :meth:`~gdbn.base.GDBN.model` unrolls, plates and conditions the
        ``n_steps + 1`` positions through :meth:`init`, :meth:`transition`
        and :meth:`observe`; ``token`` and the horizon reach them through
        ``context``.

        Sites (batch is ``()`` or ``(n_samples,)``, plate ``"sequences"``):

        - ``j``: LongTensor of shape batch, token index in ``[0, n_tokens)``;
        - ``word``: LongTensor of shape batch, word index within the token;
        - ``letter_t`` for ``t`` in ``0 .. n_steps - 1``: LongTensor of shape
          batch, velocity letter in ``[0, n_letters)`` (a point mass given
          the word);
        - ``velocity_t``: deterministic, shape batch + (3,), the letter's
          velocity ``[v_x, v_y, 0]`` in m/s;
        - ``x_t`` for ``t`` in ``0 .. n_steps``: shape batch + (2,), position
          before letter ``t`` (``x_0`` around the word's start).

        Parameters
        ----------
        n_steps : int
            Number of letters ``T`` (``T + 1`` positions).
        token : int, optional
            Condition on this token (``j`` observed).
        positions : Tensor of shape (n_steps + 1, 2), optional
            Observed positions conditioning the ``x_t`` sites (NaN rows are
            left latent).
        n_samples : int, optional
            Independent draws in parallel.
        data : dict of str to array-like, optional
            Site families to condition, ``n_steps + 1`` rows each, as in
            :meth:`~gdbn.base.GDBN.model` (``{"x": positions}`` is ``positions``).
        context : dict, optional
            Per-call values copied into the state (``"token"`` is ``token``).

        Returns
        -------
        dict
            ``"j"``, ``"word"`` (global index), ``"letters"`` (batch + (T,)),
            ``"x"`` (batch + (T + 1, 2)).

        References
        ----------
        Krayani et al., eqs. (13), (14).
        """
        check_is_fitted(self, _FITTED)
        check_scalar(n_steps, "n_steps", numbers.Integral, low=1)
        families, ctx = self._call_inputs(n_steps, token, positions, n_samples, data, context)
        state = super().model(int(n_steps) + 1, None, n_samples, data=families, context=ctx)
        return {
            "j": state["j"],
            "word": state["word"],
            # Observed sites hold their (unbatched) data: broadcast to the batch.
            "letters": torch.stack(torch.broadcast_tensors(*state["letters"]), -1),
            "x": torch.stack(torch.broadcast_tensors(*state["positions"]), -2),
        }

    def _call_inputs(self, n_steps, token, positions, n_samples, data, context) -> tuple:
        """Build the base model's ``data`` and ``context`` for one call of :meth:`model`."""
        ctx = dict(context or {})
        token = ctx.get("token") if token is None else token
        if token is not None:
            batch = () if n_samples is None else (int(n_samples),)
            ctx["token"] = torch.full(batch, self._check_token(token), dtype=torch.long)
        ctx["horizon"] = int(n_steps)
        families = dict(data or {})
        if positions is not None:
            z = torch.as_tensor(np.asarray(positions, dtype=np.float64))
            if z.shape != (n_steps + 1, 2):
                raise ValueError(
                    f"positions must have shape ({n_steps + 1}, 2); got {tuple(z.shape)}"
                )
            families["x"] = z
        return families, ctx

    def generate(
        self, n_steps: int, seed: int = 0, n_samples: int | None = None, token: int | None = None
    ) -> dict[str, torch.Tensor]:
        """Sample :meth:`model` under a seed.

        Parameters
        ----------
        n_steps : int
        seed : int
            Random seed (Pyro's global RNG state is restored afterwards).
        n_samples : int, optional
        token : int, optional

        Returns
        -------
        dict
            As :meth:`model`.
        """
        check_scalar(seed, "seed", numbers.Integral, low=0)
        # block(): a handler on the stack, so an observed token is not
        # "observed outside of inference" (Pyro's warning); it hides nothing here.
        with poutine.seed(rng_seed=int(seed)), poutine.block():
            return self.model(n_steps, token=token, n_samples=n_samples)

    def __repr__(self) -> str:
        if getattr(self, "tokens_", None) is None:
            return f"{type(self).__name__}(random_state={self.random_state})"
        return (
            f"{type(self).__name__}(n_tokens={self.n_tokens}, n_words={self.n_words}, "
            f"n_letters={self.n_letters})"
        )
