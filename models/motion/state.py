"""State dicts of Dictionary 2: the fitted arrays and config a bundle stores.

This module owns the motion dictionary's ``state_dict`` / ``from_state_dict``
(:class:`StateMixin`, mixed into :class:`~gdbn.models.motion.MotionDictionary`)
on the toolkit's one convention (:mod:`gdbn.state`; ``docs/design.md``,
"State dicts"): kind ``"MotionDictionary"``, schema :data:`STATE_SCHEMA`, the
dictionary's own arrays without prefix, and the velocity-letter GDBN
``letters_`` (with its growing neural gas and transition table) saved and
rebuilt through :class:`~gdbn.models.motion.MotionLetters`'s own state dict,
under the prefix ``letters.`` and the part ``"letters"``. The base level
attributes (``table_``, ``vocabulary_``, ``drift_``, ...) are not stored:
:meth:`~gdbn.models.motion.MotionDictionary._bind_levels` derives them from
``letters_`` and the dictionary's arrays, as after fitting.
"""

from __future__ import annotations

from typing import Any

import torch

from gdbn._checks import check_is_fitted
from gdbn.models.motion.geometry import _F64
from gdbn.models.motion.letters import MotionLetters
from gdbn.state import (
    SCHEMA,
    check_arrays,
    check_config,
    check_shapes,
    from_json,
    make_config,
    prefixed,
    to_tensor,
    unprefixed,
)

__all__ = ["STATE_SCHEMA", "StateMixin"]

STATE_SCHEMA = SCHEMA
"""Schema of the dictionary's config (the convention's, :data:`gdbn.state.SCHEMA`)."""

# Fitted attribute -> (array name, dtype) of the dictionary's own arrays.
_ARRAYS = {
    "tokens_": ("tokens", _F64),
    "token_counts_": ("token_counts", _F64),
    "token_probs_": ("token_probs", _F64),
    "grid_": ("grid", _F64),
    "word_token_": ("word_token", torch.long),
    "token_word_offsets_": ("token_word_offsets", torch.long),
    "word_offset_": ("word_offset", _F64),
    "word_features_": ("word_features", _F64),
    "word_heights_": ("word_heights", _F64),
    "word_weights_": ("word_weights", _F64),
    "word_probs_": ("word_probs", _F64),
    "word_letters_": ("word_letters", torch.long),
    "word_lengths_": ("word_lengths", torch.long),
    "word_start_": ("word_start", _F64),
    "letter_velocities_": ("letter_velocities", _F64),
    "process_cov_": ("process_cov", _F64),
}
# Fitted scalars stored in config["fitted"] (names without the trailing "_").
_SCALARS = ("nominal_letter_", "speed_mps_", "step_m_", "step_duration_s_", "n_legs_")
_FITTED = ("tokens_", "token_probs_", "word_heights_", "word_probs_", "letters_")


def _shapes(sizes: dict[str, int]) -> dict[str, tuple[int, ...]]:
    """Return the shape of every own array, from the sizes in ``config["fitted"]``."""
    n, w, g = sizes["n_tokens"], sizes["n_words"], sizes["n_grid"]
    return {
        "tokens": (n, 2),
        "token_counts": (n,),
        "token_probs": (n,),
        "grid": (g,),
        "word_token": (w,),
        "token_word_offsets": (n + 1,),
        "word_offset": (w,),
        "word_features": (w, 3),
        "word_heights": (w, g),
        "word_weights": (w,),
        "word_probs": (n, sizes["max_words"]),
        "word_letters": (w, sizes["max_word_letters"]),
        "word_lengths": (w,),
        "word_start": (w, 2),
        "letter_velocities": (sizes["n_letters"], 3),
        "process_cov": (2, 2),
    }


def _sizes(md: Any) -> dict[str, int]:
    """Return the sizes :func:`_shapes` checks a stored dictionary against."""
    return {
        "n_tokens": int(md.tokens_.shape[0]),
        "n_words": int(md.word_token_.shape[0]),
        "n_grid": int(md.grid_.shape[0]),
        "max_words": int(md.word_probs_.shape[1]),
        "max_word_letters": int(md.word_letters_.shape[1]),
        "n_letters": int(md.letter_velocities_.shape[0]),
    }


class StateMixin:
    """``state_dict`` / ``from_state_dict`` of :class:`~gdbn.models.motion.MotionDictionary`.

    Put it before :class:`~gdbn.base.GDBN` among the bases: it replaces the
    base's :class:`~gdbn.state.StateDictMixin`, whose parts (``table``,
    ``vocabulary``) the dictionary holds inside ``letters_`` instead.
    """

    def state_dict(self) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
        """All fitted arrays and a strict-JSON config (kind ``"MotionDictionary"``).

        Returns
        -------
        arrays : dict of str to Tensor
            The dictionary's own arrays (``tokens`` (n_tokens, 2), ...,
            ``word_heights`` (W, G), ``letter_velocities`` (K, 3),
            ``process_cov`` (2, 2)) and the letter GDBN's under ``letters.``
            (its levels, ``letters.table.*`` and ``letters.vocabulary.*``).
        config : dict
            ``kind``, ``schema``, ``params`` (constructor parameters),
            ``fitted`` (scalars and array sizes) and ``parts["letters"]``
            (:meth:`MotionLetters.state_dict`'s config).
        """
        check_is_fitted(self, _FITTED)
        arrays = {name: to_tensor(getattr(self, attr)) for attr, (name, _) in _ARRAYS.items()}
        letter_arrays, letter_config = self.letters_.state_dict()
        arrays.update(prefixed(letter_arrays, "letters"))
        fitted = {name.removesuffix("_"): getattr(self, name) for name in _SCALARS}
        fitted.update(_sizes(self))
        return arrays, make_config(self, fitted, {"letters": letter_config})

    @classmethod
    def from_state_dict(cls, arrays: dict[str, Any], config: dict[str, Any]) -> Any:
        """Rebuild a fitted dictionary from :meth:`state_dict` output.

        Parameters
        ----------
        arrays : dict of str to Tensor
        config : dict

        Returns
        -------
        MotionDictionary
            The same arrays bit for bit, so candidate paths, execution,
            generation and the letters' filter reproduce the original's.

        Raises
        ------
        ValueError
            If the kind or schema differ (e.g. a ``"motion-dictionary"``
            config of an older bundle), or a fitted scalar, an array or the
            ``letters`` part is missing or misshapen.
        """
        self = cls(**check_config(config, cls.__name__))
        fitted, parts = config["fitted"], config.get("parts")
        sizes = ("n_tokens", "n_words", "n_grid", "max_words", "max_word_letters", "n_letters")
        need = [n.removesuffix("_") for n in _SCALARS] + list(sizes)
        missing = [n for n in need if n not in fitted]
        if missing or not isinstance(parts, dict) or not isinstance(parts.get("letters"), dict):
            raise ValueError(
                f"config must hold fitted {need} and parts ['letters'] to rebuild a "
                f"{cls.__name__}; missing fitted {missing}, parts "
                f"{sorted(parts) if isinstance(parts, dict) else parts!r}"
            )
        shapes = _shapes({n: int(fitted[n]) for n in sizes})
        tensors = check_arrays(arrays, shapes, cls.__name__)
        check_shapes(tensors, shapes)
        for attr, (name, dtype) in _ARRAYS.items():
            setattr(self, attr, tensors[name].to(dtype).clone())
        for attr in _SCALARS:
            setattr(self, attr, from_json(fitted[attr.removesuffix("_")]))
        self.letters_ = MotionLetters.from_state_dict(
            unprefixed(arrays, "letters"), parts["letters"]
        )
        if self.letters_.n_letters_ != shapes["letter_velocities"][0]:
            raise ValueError(
                f"parts['letters'] must hold fitted['n_letters'] = "
                f"{shapes['letter_velocities'][0]} letters to rebuild a {cls.__name__}; got "
                f"{self.letters_.n_letters_}"
            )
        self._bind_levels()
        self._state_restored()
        return self
