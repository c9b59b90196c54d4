"""Tokens of Dictionary 2: the jammer-type token sets ``T_j`` and their words.

This module owns the read-only accessors of a fitted motion dictionary's
token tables (:class:`TokensMixin`, mixed into
:class:`~gdbn.models.motion.MotionDictionary`): the token keys
``(radius_m, power_w)`` with ``T_0`` for nominal legs, the nearest token to
a jammer type and the words of a token. See ``docs/design.md``, "Decisions
on the paper's loose ends".
"""

from __future__ import annotations

import numbers
from typing import Any

import torch

from gdbn._checks import check_is_fitted, check_scalar
from gdbn.models.motion.fitting import _token_distance

__all__ = ["TokensMixin"]

_FITTED = ("tokens_", "token_probs_", "word_heights_", "word_probs_", "letters_")


class TokensMixin:
    """Token tables of :class:`~gdbn.models.motion.MotionDictionary` (``tokens_``, words)."""

    @property
    def tokens(self) -> list[tuple[float, float]]:
        """Token keys ``(radius_m, power_w)``; index 0 is ``T_0`` (nominal, ``(0, 0)``)."""
        check_is_fitted(self, _FITTED)
        return [(float(r), float(p)) for r, p in self.tokens_.tolist()]

    @property
    def n_tokens(self) -> int:
        """Number of tokens, ``T_0`` included."""
        check_is_fitted(self, _FITTED)
        return int(self.tokens_.shape[0])

    @property
    def n_words(self) -> int:
        """Number of words, the nominal word included."""
        check_is_fitted(self, _FITTED)
        return int(self.word_token_.shape[0])

    @property
    def n_letters(self) -> int:
        """Number of velocity letters."""
        check_is_fitted(self, _FITTED)
        return int(self.letters_.n_letters_)

    def nearest_token(self, radius_m: float, power_w: float) -> int:
        """Index of the jammer-type token closest to ``(radius_m, power_w)``.

        Distance is relative in radius and logarithmic in power; ``T_0`` is
        never returned.

        Parameters
        ----------
        radius_m : float
            Jamming radius (> 0).
        power_w : float
            Jammer power (> 0).

        Returns
        -------
        int
            Token index in ``[1, n_tokens)``.
        """
        check_is_fitted(self, _FITTED)
        check_scalar(radius_m, "radius_m", numbers.Real, low=0.0, include_low=False)
        check_scalar(power_w, "power_w", numbers.Real, low=0.0, include_low=False)
        keys = self.tokens[1:]
        return 1 + min(
            range(len(keys)), key=lambda i: _token_distance(keys[i], (radius_m, power_w))
        )

    def words_of(self, token: int) -> torch.Tensor:
        """Global word indices of a token, sorted by lateral offset.

        Parameters
        ----------
        token : int

        Returns
        -------
        LongTensor of shape (n_words_of_token,)
        """
        t = self._check_token(token)
        lo, hi = self.token_word_offsets_[t : t + 2].tolist()
        return torch.arange(lo, hi)

    def _check_token(self, token: Any) -> int:
        check_is_fitted(self, _FITTED)
        if isinstance(token, bool) or not isinstance(token, (numbers.Integral,)):
            raise TypeError(f"token must be an integer token index; got {token!r}")
        if not 0 <= int(token) < self.n_tokens:
            raise ValueError(f"token must lie in [0, {self.n_tokens}); got {token}")
        return int(token)
