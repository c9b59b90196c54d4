"""State dicts: the one serialisation convention of gdbn's fitted objects.

This module owns the convention (``docs/design.md``, "State dicts") and the
helpers that implement it, plus :class:`StateDictMixin`, which gives a fitted
:class:`gdbn.GDBN` its ``state_dict`` / ``from_state_dict``.

Every fitted framework object ``obj`` offers::

    arrays, config = obj.state_dict()
    clone = type(obj).from_state_dict(arrays, config)

- ``arrays`` maps names to contiguous torch tensors: a fitted attribute
  ``foo_`` is stored as ``"foo"``; a nested object's arrays carry its prefix
  (``"table.probs"``).
- Fitted scalars are named the same way (``n_letters_`` as ``"n_letters"``).
- ``config`` is strict JSON (no NaN or infinity) with ``"kind"`` (the class
  name), ``"schema"`` (:data:`SCHEMA`), ``"params"`` (the constructor
  parameters, :meth:`get_params`), ``"fitted"`` (fitted scalars) and, for
  objects that hold others, ``"parts"`` (their configs).
- ``from_state_dict`` checks kind and schema, rebuilds the object through
  its constructor and its own class's code (never another module setting its
  private attributes) and reproduces the original's outputs bit for bit.

Nothing here reads or writes files: the bundle writer (:mod:`gdbn.bundle`)
stores ``arrays`` as safetensors and ``config`` in its JSON manifest.
"""

from __future__ import annotations

import inspect
import json
import numbers
from typing import Any

import numpy as np
import torch

import gdbn

__all__ = [
    "SCHEMA",
    "StateDictMixin",
    "check_arrays",
    "check_config",
    "check_shapes",
    "estimator_params",
    "from_json",
    "make_config",
    "prefixed",
    "to_json",
    "to_tensor",
    "unprefixed",
]

SCHEMA = 1
"""Version of the convention; bumped when a stored layout changes."""

_DTYPE_TAG = "torch.dtype"


def to_json(value: Any, name: str) -> Any:
    """Convert a parameter or fitted scalar to a strict-JSON value.

    Parameters
    ----------
    value : object
        ``None``, bool, int, float, str, numpy scalar or array, tensor,
        ``torch.dtype``, or a list, tuple or str-keyed dict of those.
    name : str
        Where ``value`` comes from, used in the error message.

    Returns
    -------
    object
        JSON-serialisable: arrays become nested lists, a ``torch.dtype``
        becomes ``{"torch.dtype": "float64"}`` (:func:`from_json` reverses it).

    Raises
    ------
    TypeError
        If ``value`` (or an element) has no JSON form, e.g. a random generator.
    ValueError
        If a float is NaN or infinite (strict JSON has neither).
    """
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, torch.dtype):
        return {_DTYPE_TAG: str(value).removeprefix("torch.")}
    if isinstance(value, numbers.Integral):
        return int(value)
    if isinstance(value, numbers.Real):
        if not np.isfinite(value):
            raise ValueError(f"{name} must be finite to be stored as strict JSON; got {value!r}")
        return float(value)
    if isinstance(value, (np.ndarray, torch.Tensor)):
        return to_json(np.asarray(value).tolist(), name)
    if isinstance(value, (list, tuple)):
        return [to_json(v, f"{name}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, dict) and all(isinstance(k, str) for k in value):
        return {k: to_json(v, f"{name}[{k!r}]") for k, v in value.items()}
    raise TypeError(
        f"{name} must be None, a number, a string, an array, a torch.dtype or a list/dict of "
        f"those to be stored in a state dict; got {type(value).__name__}"
    )


def from_json(value: Any) -> Any:
    """Reverse :func:`to_json` (lists stay lists; dtype tags become dtypes)."""
    if isinstance(value, dict):
        if set(value) == {_DTYPE_TAG}:
            dtype = getattr(torch, str(value[_DTYPE_TAG]), None)
            if not isinstance(dtype, torch.dtype):
                raise ValueError(f"config holds an unknown torch dtype; got {value!r}")
            return dtype
        return {k: from_json(v) for k, v in value.items()}
    if isinstance(value, list):
        return [from_json(v) for v in value]
    return value


def estimator_params(obj: Any) -> dict[str, Any]:
    """Return the constructor parameters of ``obj`` (``get_params(deep=False)``).

    Objects that are not yet scikit-learn estimators get the same answer
    from their ``__init__`` signature (scikit-learn's own rule: every
    parameter is stored under its name).
    """
    if hasattr(obj, "get_params"):
        return dict(obj.get_params(deep=False))
    signature = inspect.signature(type(obj).__init__)
    skip = (inspect.Parameter.VAR_POSITIONAL, inspect.Parameter.VAR_KEYWORD)
    return {
        p.name: getattr(obj, p.name)
        for p in signature.parameters.values()
        if p.name != "self" and p.kind not in skip
    }


def make_config(
    obj: Any, fitted: dict[str, Any], parts: dict[str, Any] | None = None
) -> dict[str, Any]:
    """Build the ``config`` half of a state dict, checked to be strict JSON.

    Parameters
    ----------
    obj : object
        The fitted object; its class name is the kind.
    fitted : dict
        Fitted scalars (converted with :func:`to_json`).
    parts : dict, optional
        Configs of nested objects (already strict JSON, or None).

    Returns
    -------
    dict
        ``{"kind", "schema", "params", "fitted"[, "parts"]}``.
    """
    kind = type(obj).__name__
    config = {
        "kind": kind,
        "schema": SCHEMA,
        "params": {
            k: to_json(v, f"{kind} parameter {k!r}") for k, v in estimator_params(obj).items()
        },
        "fitted": {k: to_json(v, f"{kind}.{k}") for k, v in fitted.items()},
    }
    if parts is not None:
        config["parts"] = parts
    json.dumps(config, allow_nan=False)  # fail here, not in the bundle writer
    return config


def check_config(config: Any, kind: str, schema: int = SCHEMA) -> dict[str, Any]:
    """Check a ``config``'s kind and schema and return its constructor parameters.

    Parameters
    ----------
    config : dict
        The ``config`` half of a state dict.
    kind : str
        Expected ``config["kind"]`` (the class name).
    schema : int
        Expected ``config["schema"]``.

    Returns
    -------
    dict
        ``config["params"]`` decoded with :func:`from_json`.

    Raises
    ------
    TypeError
        If ``config`` is not a dict.
    ValueError
        Naming the field (``kind``, ``schema``, ``params``, ``fitted``), the
        expected and the given value.
    """
    if not isinstance(config, dict):
        raise TypeError(f"config must be the dict of {kind}.state_dict(); got {type(config)}")
    for field, expected in (("kind", kind), ("schema", schema)):
        given = config.get(field, "<missing>")
        if given != expected or isinstance(given, bool):
            raise ValueError(
                f"config[{field!r}] must be {expected!r} to rebuild a {kind}; got {given!r}"
            )
    for field in ("params", "fitted"):
        if not isinstance(config.get(field), dict):
            raise ValueError(
                f"config[{field!r}] must be a dict to rebuild a {kind}; got "
                f"{config.get(field, '<missing>')!r}"
            )
    return from_json(config["params"])


def check_arrays(arrays: Any, names: Any, kind: str) -> dict[str, torch.Tensor]:
    """Check that ``arrays`` holds every name and return those as tensors.

    Raises
    ------
    TypeError
        If ``arrays`` is not a dict.
    ValueError
        Naming the missing arrays.
    """
    if not isinstance(arrays, dict):
        raise TypeError(f"arrays must be the dict of {kind}.state_dict(); got {type(arrays)}")
    names = list(names)
    missing = [name for name in names if name not in arrays]
    if missing:
        raise ValueError(f"arrays must hold {names} to rebuild a {kind}; missing {missing}")
    return {name: torch.as_tensor(arrays[name]) for name in names}


def check_shapes(tensors: dict[str, torch.Tensor], shapes: dict[str, tuple[int, ...]]) -> None:
    """Check that each ``tensors[name]`` has shape ``shapes[name]``.

    Raises
    ------
    ValueError
        Naming the array, the expected and the given shape.
    """
    for name, want in shapes.items():
        if tuple(tensors[name].shape) != tuple(want):
            raise ValueError(
                f"arrays[{name!r}] must have shape {tuple(want)} (sizes from config); got "
                f"{tuple(tensors[name].shape)}"
            )


def to_tensor(value: Any) -> torch.Tensor:
    """Return ``value`` as a contiguous tensor that shares no memory with it."""
    if isinstance(value, np.ndarray):
        return torch.from_numpy(np.array(value, copy=True, order="C"))
    return torch.as_tensor(value).detach().clone().contiguous()


def prefixed(arrays: dict[str, Any], prefix: str) -> dict[str, Any]:
    """Return a nested object's arrays under ``prefix + "."``."""
    return {f"{prefix}.{k}": v for k, v in arrays.items()}


def unprefixed(arrays: dict[str, Any], prefix: str) -> dict[str, Any]:
    """Return the arrays stored under ``prefix + "."``, without the prefix."""
    head = f"{prefix}."
    return {k[len(head) :]: v for k, v in arrays.items() if k.startswith(head)}


class StateDictMixin:
    """``state_dict`` / ``from_state_dict`` for a fitted :class:`gdbn.GDBN`.

    Put it first among the bases (``class G(StateDictMixin, GDBN)``). It stores
    the public fitted attributes listed in :attr:`state_arrays` (tensors) and
    :attr:`state_scalars` (JSON scalars), the transition table ``table_`` and
    the vocabulary ``vocabulary_`` (or None) through their own state dicts
    (parts ``"table"`` and ``"vocabulary"``). A variant with more fitted
    attributes extends the two tuples; one with derived caches overrides
    :meth:`_state_restored` to rebuild them.

    Examples
    --------
    >>> arrays, config = model.state_dict()                  # doctest: +SKIP
    >>> again = type(model).from_state_dict(arrays, config)  # doctest: +SKIP
    """

    state_arrays: tuple[str, ...] = (
        "letter_means_",
        "letter_covs_",
        "letter_counts_",
        "drift_",
        "transition_matrix_",
        "process_cov_",
        "observation_matrix_",
        "observation_cov_",
        "initial_cov_",
    )
    state_scalars: tuple[str, ...] = ("n_letters_", "n_features_")

    def state_dict(self) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
        """All fitted attributes: tensors and a strict-JSON config.

        Returns
        -------
        arrays : dict of str to Tensor
            ``letter_means`` (K, d), ``letter_covs`` (K, d, d), ``letter_counts``
            (K,), ``drift`` (K, d), the (d, d) matrices, then ``table.*`` and
            ``vocabulary.*``.
        config : dict
            Kind, schema, params, fitted scalars and the parts' configs.
        """
        from gdbn._checks import check_is_fitted

        check_is_fitted(self, (*self.state_arrays, *self.state_scalars, "table_"))
        arrays = {
            name.removesuffix("_"): to_tensor(getattr(self, name)) for name in self.state_arrays
        }
        table_arrays, table_config = self.table_.state_dict()
        arrays.update(prefixed(table_arrays, "table"))
        parts: dict[str, Any] = {"table": table_config, "vocabulary": None}
        vocabulary = getattr(self, "vocabulary_", None)
        if vocabulary is not None:
            vocab_arrays, parts["vocabulary"] = vocabulary.state_dict()
            arrays.update(prefixed(vocab_arrays, "vocabulary"))
        fitted = {name.removesuffix("_"): getattr(self, name) for name in self.state_scalars}
        return arrays, make_config(self, fitted, parts)

    @classmethod
    def from_state_dict(cls, arrays: dict[str, Any], config: dict[str, Any]) -> Any:
        """Rebuild a fitted model from :meth:`state_dict` output.

        Parameters
        ----------
        arrays : dict of str to Tensor
        config : dict

        Returns
        -------
        GDBN
            Same letters, tables and dynamics, bit for bit, so filtering,
            abnormality and generation reproduce the original's.

        Raises
        ------
        ValueError
            If the kind or schema differ, or an array or part is missing.
        """
        from gdbn.transitions import TransitionTable

        self = cls(**check_config(config, cls.__name__))
        names = [name.removesuffix("_") for name in cls.state_arrays]
        tensors = check_arrays(arrays, names, cls.__name__)
        for name, key in zip(cls.state_arrays, names, strict=True):
            setattr(self, name, tensors[key].clone())
        fitted, parts = config["fitted"], config.get("parts")
        missing = [n for n in cls.state_scalars if n.removesuffix("_") not in fitted]
        if missing or not isinstance(parts, dict) or "table" not in parts:
            raise ValueError(
                f"config must hold fitted {list(cls.state_scalars)} and parts ['table', "
                f"'vocabulary'] to rebuild a {cls.__name__}; missing fitted {missing}, parts "
                f"{sorted(parts) if isinstance(parts, dict) else parts!r}"
            )
        for name in cls.state_scalars:
            setattr(self, name, from_json(fitted[name.removesuffix("_")]))
        self.table_ = TransitionTable.from_state_dict(unprefixed(arrays, "table"), parts["table"])
        self.vocabulary_ = None
        if parts.get("vocabulary") is not None:
            # The model's own factory says which learner class it uses.
            learner = type(self.vocabulary())
            self.vocabulary_ = learner.from_state_dict(
                unprefixed(arrays, "vocabulary"), parts["vocabulary"]
            )
        self._state_restored()
        return self

    def _state_restored(self) -> None:
        """Check the restored model (the hook run at the end of :meth:`from_state_dict`).

        Variants with derived caches override it (calling ``super()``).
        """
        validate = getattr(self, "_validate_fitted", None)
        if validate is not None and gdbn.is_validation_enabled():
            validate()
