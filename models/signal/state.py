"""What a signal dictionary saves, and how it is restored.

This module owns the state-dict convention of Dictionary 3 (see
``docs/design.md``, "State dicts"): the arrays are the letter level's counts
and dynamics (:meth:`SignalGDBN.fitted_arrays`) plus the calibrated
threshold, the config is ``{"kind": "signal_dictionary", "params": ...}``
with the fitted scalars, the calibration record and the mission split. The
tables are rebuilt from the counts, so a bundle restores bit for bit.
"""

from __future__ import annotations

from typing import Any

import torch

from gdbn.models.signal.letters import STATE_ARRAYS, SignalGDBN

__all__ = ["DICT_PARAMS", "GDBN_PARAMS", "KIND", "restore_gdbn", "state_arrays"]

KIND = "signal_dictionary"

#: Constructor parameters of SignalDictionary, saved in the config.
DICT_PARAMS = (
    "max_nominal_letters",
    "max_jammed_letters",
    "max_transition_letters",
    "vocabulary_params",
    "concentration",
    "jammer_concentration",
    "max_vocabulary_samples",
    "sinr_noise_db",
    "false_alarm_per_km",
    "persistence",
    "calibration_fraction",
    "max_calibration_missions",
    "diagnostic_power",
    "reg_covar",
    "random_state",
)
#: Those of them that SignalGDBN takes.
GDBN_PARAMS = (
    "max_nominal_letters",
    "max_jammed_letters",
    "max_transition_letters",
    "vocabulary_params",
    "concentration",
    "jammer_concentration",
    "max_vocabulary_samples",
    "reg_covar",
    "random_state",
)


def state_arrays(g: SignalGDBN, threshold: float) -> dict[str, torch.Tensor]:
    """Return the arrays of a signal dictionary's state dict.

    Parameters
    ----------
    g : SignalGDBN
        The fitted letter level.
    threshold : float
        The calibrated threshold.

    Returns
    -------
    dict of str to Tensor
        :meth:`SignalGDBN.fitted_arrays` and ``threshold`` of shape (1,).
    """
    arrays = g.fitted_arrays()
    arrays["threshold"] = torch.tensor([threshold], dtype=torch.float64)
    return arrays


def restore_gdbn(
    arrays: dict[str, Any], config: dict[str, Any], sinr_noise_db: float
) -> SignalGDBN:
    """Check a state dict and rebuild its letter level.

    Parameters
    ----------
    arrays : dict of str to Tensor
        From :func:`state_arrays`.
    config : dict
        The config of the state dict.
    sinr_noise_db : float
        The fitted measurement noise.

    Returns
    -------
    SignalGDBN

    Raises
    ------
    ValueError
        When arrays or config do not come from ``SignalDictionary.state_dict``.
    """
    missing = [k for k in (*STATE_ARRAYS, "threshold") if k not in arrays]
    if missing or config.get("kind") != KIND:
        raise ValueError(
            f"arrays and config must come from SignalDictionary.state_dict; missing arrays "
            f"{missing}, config kind {config.get('kind')!r}"
        )
    params = {k: config["params"][k] for k in GDBN_PARAMS}
    return SignalGDBN.from_fitted(arrays, {"sinr_noise_db": sinr_noise_db, **params})
