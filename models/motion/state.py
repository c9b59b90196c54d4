"""State dicts of Dictionary 2: the fitted arrays and config a bundle stores.

This module owns the motion dictionary's ``state_dict`` convention (kind
``"motion-dictionary"``, schema :data:`STATE_SCHEMA`; arrays without prefix,
the letter GDBN's under ``letters.``) and its inverse, which rebuilds the
fitted attributes exactly (see ``docs/design.md``, "State dicts"). The one
place that restores a :class:`~gdbn.gng.GrowingNeuralGas` through its
private attributes is :func:`_restore_growing_neural_gas`, until the GNG has
a public ``from_state_dict``.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import torch

from gdbn.gng import GrowingNeuralGas
from gdbn.models.motion.geometry import _F64
from gdbn.models.motion.letters import MotionLetters
from gdbn.transitions import TransitionTable

__all__ = ["STATE_KIND", "STATE_SCHEMA", "check_state_config", "motion_state", "restore_fitted"]

STATE_SCHEMA = 1
STATE_KIND = "motion-dictionary"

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
_PARAMS = {
    "max_letters": int,
    "offset_bin": float,
    "words_per_bin": int,
    "window": float,
    "grid_step": float,
    "scales": lambda scales: [float(s) for s in scales],
    "alpha": float,
    "max_training_letters": int,
    "reg_covar": float,
    "random_state": int,
}


def motion_state(md: Any) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """All fitted arrays of a fitted dictionary and a JSON-serialisable config.

    Parameters
    ----------
    md : MotionDictionary
        Fitted.

    Returns
    -------
    arrays : dict of str to Tensor
        Contiguous tensors (names without prefix).
    config : dict
        Kind, schema, constructor parameters, scalars and the letter
        vocabulary's settings.
    """
    arrays = {name: getattr(md, attr) for attr, (name, _) in _ARRAYS.items()}
    arrays.update(_letters_arrays(md.letters_))
    arrays = {k: v.detach().clone().contiguous() for k, v in arrays.items()}
    lt = md.letters_
    config = {
        "schema": STATE_SCHEMA,
        "kind": STATE_KIND,
        "params": {k: kind(getattr(md, k)) for k, kind in _PARAMS.items()},
        "nominal_letter": int(md.nominal_letter_),
        "speed_mps": md.speed_mps_,
        "step_m": md.step_m_,
        "step_duration_s": md.step_duration_s_,
        "n_legs": dict(md.n_legs_),
        "letters": {
            "max_letters": int(lt.max_letters),
            "reg_covar": float(lt.reg_covar),
            "concentration": float(lt.concentration),
            "random_state": int(lt.random_state),
            "n_samples_seen": int(lt.vocabulary_.n_samples_seen_),
        },
    }
    json.dumps(config)  # fail here, not in the bundle writer
    return arrays, config


def _letters_arrays(lt: MotionLetters) -> dict[str, torch.Tensor]:
    vocab = lt.vocabulary_
    return {
        "letters.nodes": torch.as_tensor(vocab.nodes_),
        "letters.edges": torch.as_tensor(vocab.edges_),
        "letters.feature_weights": torch.as_tensor(vocab.feature_weights_),
        "letters.means": torch.as_tensor(vocab.means_),
        "letters.covariances": torch.as_tensor(vocab.covariances_),
        "letters.counts": torch.as_tensor(vocab.counts_),
        "letters.letter_means": lt.letter_means_,
        "letters.letter_covs": lt.letter_covs_,
        "letters.letter_counts": lt.letter_counts_,
        "letters.drift": lt.drift_,
        "letters.process_cov": lt.process_cov_,
        "letters.observation_cov": lt.observation_cov_,
        "letters.initial_cov": lt.initial_cov_,
        "letters.table_counts": lt.table_.counts_,
        "letters.table_initial_counts": lt.table_.initial_counts_,
        "letters.table_probs": lt.table_.probs_,
        "letters.table_initial_probs": lt.table_.initial_probs_,
        "letters.table_jump_probs": lt.table_.jump_probs_,
    }


def check_state_config(config: Any) -> None:
    """Raise unless ``config`` is a motion-dictionary state of the current schema.

    Parameters
    ----------
    config : dict
    """
    if not isinstance(config, dict) or config.get("kind") != STATE_KIND:
        raise ValueError(
            f"config must be a motion-dictionary state (kind 'motion-dictionary'); got "
            f"{config.get('kind') if isinstance(config, dict) else type(config).__name__!r}"
        )
    if config.get("schema") != STATE_SCHEMA:
        raise ValueError(f"config schema must be {STATE_SCHEMA}; got {config.get('schema')!r}")


def restore_fitted(arrays: dict[str, Any], config: dict[str, Any]) -> dict[str, Any]:
    """Rebuild the fitted attributes of a dictionary from :func:`motion_state` output.

    Parameters
    ----------
    arrays : dict of str to Tensor
    config : dict
        Checked by :func:`check_state_config`.

    Returns
    -------
    dict of str to object
        Attribute name (``tokens_``, ..., ``letters_``) to value.
    """
    check_state_config(config)
    a = {k: torch.as_tensor(v) for k, v in arrays.items()}
    fitted: dict[str, Any] = {attr: a[name].to(dtype) for attr, (name, dtype) in _ARRAYS.items()}
    fitted.update(
        nominal_letter_=int(config["nominal_letter"]),
        speed_mps_=float(config["speed_mps"]),
        step_m_=float(config["step_m"]),
        step_duration_s_=float(config["step_duration_s"]),
        n_legs_=dict(config["n_legs"]),
        letters_=_restore_letters(a, config["letters"]),
    )
    return fitted


def _restore_letters(a: dict[str, torch.Tensor], lc: dict[str, Any]) -> MotionLetters:
    """Rebuild the fitted velocity-letter GDBN (its vocabulary, table and levels)."""
    lt = MotionLetters(
        max_letters=lc["max_letters"],
        reg_covar=lc["reg_covar"],
        concentration=lc["concentration"],
        random_state=lc["random_state"],
    )
    vocab = _restore_growing_neural_gas(lt.vocabulary(), a, int(lc["n_samples_seen"]))
    table = TransitionTable.from_probs(
        a["letters.table_probs"].to(_F64),
        a["letters.table_initial_probs"].to(_F64),
        concentration=lc["concentration"],
    )
    table.counts_ = a["letters.table_counts"].to(_F64)
    table.initial_counts_ = a["letters.table_initial_counts"].to(_F64)
    table.probs_ = a["letters.table_probs"].to(_F64)
    table.initial_probs_ = a["letters.table_initial_probs"].to(_F64)
    table.jump_probs_ = a["letters.table_jump_probs"].to(_F64)
    lt.vocabulary_ = vocab
    lt.n_letters_ = vocab.n_letters_
    lt.n_features_ = vocab.nodes_.shape[1]
    lt.letter_means_ = a["letters.letter_means"].to(_F64)
    lt.letter_covs_ = a["letters.letter_covs"].to(_F64)
    lt.letter_counts_ = a["letters.letter_counts"].to(_F64)
    lt.table_ = table
    eye = torch.eye(lt.n_features_, dtype=_F64)
    lt.transition_matrix_ = eye
    lt.observation_matrix_ = eye.clone()
    lt.drift_ = a["letters.drift"].to(_F64)
    lt.process_cov_ = a["letters.process_cov"].to(_F64)
    lt.observation_cov_ = a["letters.observation_cov"].to(_F64)
    lt.initial_cov_ = a["letters.initial_cov"].to(_F64)
    return lt


def _restore_growing_neural_gas(
    vocab: GrowingNeuralGas, a: dict[str, torch.Tensor], n_samples_seen: int
) -> GrowingNeuralGas:
    """Set a fitted GNG's state from the ``letters.*`` arrays.

    The one place that writes a :class:`~gdbn.gng.GrowingNeuralGas`'s private
    ``_scale`` / ``_W``: replace by ``GrowingNeuralGas.from_state_dict`` once
    the GNG has one (the arrays map one to one onto its fitted attributes).
    """
    nodes = a["letters.nodes"].to(_F64).numpy().copy()
    fw = a["letters.feature_weights"].to(_F64).numpy().copy()
    vocab.n_features_in_ = nodes.shape[1]
    vocab.feature_weights_ = fw
    vocab._scale = np.sqrt(fw)
    vocab._W = nodes * vocab._scale
    vocab.nodes_ = nodes
    vocab.edges_ = a["letters.edges"].long().numpy().copy()
    vocab.n_letters_ = nodes.shape[0]
    vocab.means_ = a["letters.means"].to(_F64).numpy().copy()
    vocab.covariances_ = a["letters.covariances"].to(_F64).numpy().copy()
    vocab.counts_ = a["letters.counts"].long().numpy().copy()
    vocab.n_samples_seen_ = n_samples_seen
    return vocab
