"""Persistence of the plan dictionary: ``state_dict`` / ``from_state_dict``.

This module owns :class:`PlanState`, the mixin that turns a fitted plan
dictionary into named arrays plus a JSON-serialisable configuration and back
(``docs/design.md``, "State dicts"). The on-disk format is unchanged since
schema 1 (a bundle written before the dictionary became a GDBN loads as is).
Restoring the transition table goes through :func:`restore_transition_table`,
the one place that fills a :class:`~gdbn.transitions.TransitionTable`'s fitted
attributes from arrays, until the table has its own ``from_state_dict``.
"""

from __future__ import annotations

from typing import Any

import torch

import gdbn
from gdbn.models.plan.features import DTYPE, FEATURE_NAMES
from gdbn.transitions import TransitionTable

__all__ = ["PlanState", "restore_transition_table"]

_STATE_SCHEMA = 1

#: Array name in the state dict -> fitted attribute of the dictionary.
_LEVEL_ARRAYS = {
    "letter_means": "letter_means_",
    "letter_covs": "letter_covs_",
    "letter_counts": "letter_counts_",
    "vocabulary_nodes": "vocabulary_nodes_",
    "feature_weights": "feature_weights_",
    "process_cov": "process_cov_",
    "initial_cov": "initial_cov_",
    "observation_cov": "observation_cov_",
    "cost_mean": "cost_mean_",
    "cost_var": "cost_var_",
}
#: Array name in the state dict -> fitted attribute of the transition table.
_TABLE_ARRAYS = {
    "transition_probs": "probs_",
    "initial_probs": "initial_probs_",
    "jump_probs": "jump_probs_",
    "transition_counts": "counts_",
    "initial_counts": "initial_counts_",
}
_ARRAYS = (
    "letter_means",
    "letter_covs",
    "letter_counts",
    "vocabulary_nodes",
    "feature_weights",
    "transition_probs",
    "initial_probs",
    "jump_probs",
    "transition_counts",
    "initial_counts",
    "process_cov",
    "initial_cov",
    "observation_cov",
    "cost_mean",
    "cost_var",
)
_PARAMS = (
    "max_letters",
    "concentration",
    "observation_noise",
    "diagnostic_power",
    "cost_divergence",
    "cost_weight",
    "cost_quantile",
    "max_missions",
    "max_calibration_missions",
    "temperature",
    "random_state",
)


def restore_transition_table(
    arrays: dict[str, torch.Tensor], n_letters: int, concentration: float
) -> TransitionTable:
    """Rebuild a fitted (duration-free) transition table from its stored arrays, bit for bit.

    :meth:`TransitionTable.from_probs` renormalises the rows and drops the
    counts, so it would not restore the table exactly; this sets the fitted
    attributes instead (to be replaced by ``TransitionTable.from_state_dict``).

    Parameters
    ----------
    arrays : dict of str to Tensor
        ``transition_probs`` (K, K), ``initial_probs`` (K,), ``jump_probs``
        (K, K), ``transition_counts`` (K, K), ``initial_counts`` (K,).
    n_letters : int
        ``K``.
    concentration : float
        The table's Dirichlet prior.

    Returns
    -------
    TransitionTable
    """
    table = TransitionTable(n_letters=n_letters, concentration=concentration)
    table.n_letters_ = n_letters
    for key, attr in _TABLE_ARRAYS.items():
        setattr(table, attr, arrays[key])
    return table


class PlanState:
    """``state_dict`` / ``from_state_dict`` of the plan dictionary (a mixin)."""

    def state_dict(self) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
        """All fitted arrays and the JSON-serialisable configuration.

        Returns
        -------
        arrays : dict of str to Tensor
            The :data:`_ARRAYS` (letter Gaussians, vocabulary, table, ``Q``,
            ``R``, cost Gaussians).
        config : dict
            ``schema``, ``class``, ``params`` and the fitted scalars.
        """
        self._check_fitted()
        values = {k: getattr(self, a) for k, a in _LEVEL_ARRAYS.items()}
        values.update({k: getattr(self.table_, a) for k, a in _TABLE_ARRAYS.items()})
        arrays = {k: values[k].detach().clone().contiguous() for k in _ARRAYS}
        config = {
            "schema": _STATE_SCHEMA,
            "class": "PlanDictionary",
            "params": {k: getattr(self, k) for k in _PARAMS},
            "features": list(FEATURE_NAMES),
            "n_letters": self.n_letters_,
            "n_missions": self.n_missions_,
            "cost_weight": self.cost_weight_,
            "reference_cost": list(self.reference_cost_),
            "calibration": self.calibration_,
        }
        return arrays, config

    @classmethod
    def from_state_dict(cls, arrays: dict[str, Any], config: dict[str, Any]) -> Any:
        """Rebuild a fitted dictionary from :meth:`state_dict` output.

        Parameters
        ----------
        arrays : dict of str to Tensor
        config : dict

        Returns
        -------
        PlanDictionary
            Scores, samples and states identical to the original's.
        """
        if config.get("schema") != _STATE_SCHEMA or config.get("class") != "PlanDictionary":
            raise ValueError(
                f"config must be a PlanDictionary state of schema {_STATE_SCHEMA}; got class "
                f"{config.get('class')!r}, schema {config.get('schema')!r}"
            )
        missing = [k for k in _ARRAYS if k not in arrays]
        if missing:
            raise ValueError(f"arrays must hold {list(_ARRAYS)}; missing {missing}")
        a = {k: torch.as_tensor(arrays[k]).to(DTYPE) for k in _ARRAYS}
        K, d = int(config["n_letters"]), len(FEATURE_NAMES)
        if a["letter_means"].shape != (K, d) or a["transition_probs"].shape != (K, K):
            raise ValueError(
                f"arrays must describe {K} letters of {d} features; got letter_means "
                f"{tuple(a['letter_means'].shape)}, transition_probs "
                f"{tuple(a['transition_probs'].shape)}"
            )
        self = cls(**config["params"])
        self.table_ = restore_transition_table(a, K, self.concentration)
        for key, attr in _LEVEL_ARRAYS.items():
            setattr(self, attr, a[key])
        # Legs are exchangeable given their letter (as PlanGDBN.fit leaves them).
        self.vocabulary_ = None
        self.n_letters_, self.n_features_ = K, d
        self.transition_matrix_ = torch.zeros(d, d, dtype=DTYPE)
        self.observation_matrix_ = torch.eye(d, dtype=DTYPE)
        self.drift_ = a["letter_means"].clone()
        if gdbn.is_validation_enabled():
            self._validate_fitted()
        self.cost_weight_ = float(config["cost_weight"])
        self.reference_cost_ = tuple(float(x) for x in config["reference_cost"])
        self.n_missions_ = int(config["n_missions"])
        self.calibration_ = dict(config["calibration"])
        self._prepare()
        return self
