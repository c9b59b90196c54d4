"""Persistence of the plan dictionary on the one state-dict convention.

This module owns :class:`PlanState`, the mixin that tells
:class:`gdbn.state.StateDictMixin` (inherited through :class:`gdbn.GDBN`)
which fitted attributes the plan dictionary adds and rebuilds its derived
caches after a restore (``docs/design.md``, "State dicts"). The config is the
convention's: ``"kind": "PlanDictionary"``, ``"schema"``
(:data:`gdbn.state.SCHEMA`), ``"params"``, ``"fitted"`` and ``"parts"``; the
transition table is stored and rebuilt through its own
:meth:`~gdbn.transitions.TransitionTable.state_dict` /
:meth:`~gdbn.transitions.TransitionTable.from_state_dict` (part ``"table"``,
arrays ``table.*``), so no attribute of the table is set from here.

A bundle written before this convention (config ``{"schema": 1, "class":
"PlanDictionary", ...}``) is refused with a :class:`ValueError` that says so:
refit the dictionary and save it again.
"""

from __future__ import annotations

from typing import Any

from gdbn.models.plan.features import FEATURE_NAMES
from gdbn.models.plan.vocabulary import PlanGDBN

__all__ = ["PlanState"]


class PlanState:
    """State-dict fields and restore hook of the plan dictionary (a mixin before the GDBN).

    Adds to :class:`~gdbn.models.plan.PlanGDBN`'s fields the cost layer's
    arrays ``cost_mean_``, ``cost_var_`` (K,) and the fitted scalars
    ``cost_weight_``, ``reference_cost_``, ``n_missions_``, ``calibration_``.
    """

    state_arrays: tuple[str, ...] = (*PlanGDBN.state_arrays, "cost_mean_", "cost_var_")
    state_scalars: tuple[str, ...] = (
        *PlanGDBN.state_scalars,
        "cost_weight_",
        "reference_cost_",
        "n_missions_",
        "calibration_",
    )

    @classmethod
    def from_state_dict(cls, arrays: dict[str, Any], config: dict[str, Any]) -> Any:
        """Rebuild a fitted dictionary from :meth:`state_dict` output.

        Parameters
        ----------
        arrays : dict of str to Tensor
            As :meth:`state_dict` returns them (level arrays, ``cost_mean``,
            ``cost_var`` and ``table.*``).
        config : dict
            Kind ``"PlanDictionary"``, schema, params, fitted scalars, parts.

        Returns
        -------
        PlanDictionary
            Scores, samples and states identical to the original's.

        Raises
        ------
        ValueError
            If the config predates the convention (it has ``"class"`` and no
            ``"kind"``), or its kind, schema, arrays or shapes do not match.
        """
        if isinstance(config, dict) and "kind" not in config and "class" in config:
            raise ValueError(
                f"config['kind'] must be {cls.__name__!r} (the state-dict convention of "
                f"docs/design.md, 'State dicts'); got a config without 'kind' that has "
                f"class={config.get('class')!r}, schema={config.get('schema')!r}: a bundle "
                f"written before the convention; refit the dictionary and save it again"
            )
        return super().from_state_dict(arrays, config)

    def _state_restored(self) -> None:
        # Check the sizes first: the base's validation and _prepare would fail
        # on mismatched arrays with a less telling error.
        K, d = int(self.n_letters_), len(FEATURE_NAMES)
        shapes = {
            "letter_means_": (K, d),
            "letter_covs_": (K, d, d),
            "vocabulary_nodes_": (K, d),
            "feature_weights_": (d,),
            "cost_mean_": (K,),
            "cost_var_": (K,),
            "observation_cov_": (d, d),
        }
        for name, want in shapes.items():
            given = tuple(getattr(self, name).shape)
            if given != want:
                raise ValueError(
                    f"arrays[{name.removesuffix('_')!r}] must have shape {want} for "
                    f"n_letters={K} and {d} features; got {given}"
                )
        if int(self.n_features_) != d or self.table_.n_letters_ != K:
            raise ValueError(
                f"config must describe {K} letters of {d} features with a {K}-letter table; got "
                f"n_features={self.n_features_}, table n_letters={self.table_.n_letters_}"
            )
        super()._state_restored()
        # JSON has no tuples: reference_cost_ comes back as a list.
        self.reference_cost_ = tuple(float(x) for x in self.reference_cost_)
        self.calibration_ = dict(self.calibration_)
        self._prepare()
