"""What a signal dictionary saves beside its letter level.

This module owns the names behind :class:`SignalDictionary`'s state dict
(``docs/design.md``, "State dicts"): the constructor parameters it hands to
its :class:`~gdbn.models.signal.letters.SignalGDBN` (:data:`GDBN_PARAMS`) and
the fitted scalars its config holds (:data:`FITTED_SCALARS`, read back by
:func:`fitted_scalars`). The state dict follows the one convention of
:mod:`gdbn.state`: ``config = {"kind": "SignalDictionary", "schema", "params",
"fitted", "parts": {"gdbn": <the SignalGDBN's config>}}`` and the letter
level's arrays under ``"gdbn."``; every object (the GDBN, its transition
table, its four growing neural gases) is rebuilt by its own
``from_state_dict``.
"""

from __future__ import annotations

from typing import Any

from gdbn.state import from_json

__all__ = ["FITTED_SCALARS", "GDBN_PARAMS", "fitted_scalars"]

#: Constructor parameters of SignalDictionary that SignalGDBN takes.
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

#: Fitted attributes of SignalDictionary stored in ``config["fitted"]``
#: (its ``state_scalars``)
#: (without the trailing underscore). The fit timings are not: they differ
#: between identical fits.
FITTED_SCALARS = (
    "sinr_noise_db_",
    "step_m_",
    "threshold_",
    "calibration_",
    "train_missions_",
    "calibration_missions_",
    "reference_",
)


def fitted_scalars(config: dict[str, Any], names: tuple[str, ...], kind: str) -> dict[str, Any]:
    """Return the fitted scalars of a checked config, keyed by attribute name.

    Parameters
    ----------
    config : dict
        A config already checked by :func:`gdbn.state.check_config`.
    names : tuple of str
        The fitted attributes (``"threshold_"``, ...) stored without their ``_``.
    kind : str
        The class rebuilt, named in the error.

    Returns
    -------
    dict
        ``{name: value}`` (e.g. ``{"threshold_": float, ...}``).

    Raises
    ------
    ValueError
        Naming the missing fitted scalars and parts.
    """
    fitted, parts = config["fitted"], config.get("parts")
    stored = [n.removesuffix("_") for n in names]
    missing = [n for n in stored if n not in fitted]
    if missing or not isinstance(parts, dict) or not isinstance(parts.get("gdbn"), dict):
        raise ValueError(
            f"config must hold fitted {stored} and the "
            f"part 'gdbn' to rebuild a {kind}; missing fitted {missing}, parts "
            f"{sorted(parts) if isinstance(parts, dict) else parts!r}"
        )
    return {n: from_json(fitted[n.removesuffix("_")]) for n in names}
