"""Shared argument checks and the fitted-estimator protocol of the GDBN core.

This private module owns the exceptions and the small validators that the
public modules (:mod:`gdbn.gng`, :mod:`gdbn.transitions`, :mod:`gdbn.mjpf`,
:mod:`gdbn.base`) share, so that every parameter error has the same shape:
it names the parameter, what was expected and what was given.
"""

from __future__ import annotations

import numbers
from collections.abc import Iterable
from typing import Any

import numpy as np


class NotFittedError(ValueError, AttributeError):
    """Raised when a method that needs fitted attributes runs before ``fit``.

    It subclasses both :class:`ValueError` and :class:`AttributeError`, like
    scikit-learn's exception of the same name, so callers that catch either
    keep working.
    """


def check_is_fitted(estimator: Any, attributes: Iterable[str]) -> None:
    """Raise :class:`NotFittedError` unless every attribute exists on ``estimator``.

    Parameters
    ----------
    estimator : object
        The estimator to check.
    attributes : iterable of str
        Names of learned attributes (ending in ``_``) set by ``fit``.
    """
    missing = [name for name in attributes if getattr(estimator, name, None) is None]
    if missing:
        raise NotFittedError(
            f"This {type(estimator).__name__} instance is not fitted yet "
            f"(missing {', '.join(missing)}); call 'fit' with appropriate arguments first."
        )


def check_scalar(
    value: Any,
    name: str,
    kind: type | tuple[type, ...] = numbers.Real,
    *,
    low: float | None = None,
    high: float | None = None,
    include_low: bool = True,
    include_high: bool = True,
) -> Any:
    """Check a scalar parameter's type and range and return it.

    Parameters
    ----------
    value : object
        The value to check.
    name : str
        The parameter's name, used in the error message.
    kind : type or tuple of type
        Accepted types (``numbers.Integral``, ``numbers.Real``, ...).
    low, high : float, optional
        Bounds of the accepted interval.
    include_low, include_high : bool
        Whether the bounds themselves are accepted.

    Returns
    -------
    object
        ``value`` unchanged.

    Raises
    ------
    TypeError
        If ``value`` is not of type ``kind`` (booleans are never numbers here).
    ValueError
        If ``value`` lies outside the interval.
    """
    kinds = kind if isinstance(kind, tuple) else (kind,)
    if isinstance(value, bool) and bool not in kinds or not isinstance(value, kinds):
        expected = " or ".join(k.__name__ for k in kinds)
        raise TypeError(
            f"{name} must be of type {expected}; got {value!r} ({type(value).__name__})"
        )
    bad_low = low is not None and (value < low if include_low else value <= low)
    bad_high = high is not None and (value > high if include_high else value >= high)
    if bad_low or bad_high:
        left = "[" if include_low else "("
        right = "]" if include_high else ")"
        lo = "-inf" if low is None else low
        hi = "inf" if high is None else high
        raise ValueError(f"{name} must be in {left}{lo}, {hi}{right}; got {value!r}")
    return value


def check_option(value: Any, name: str, options: Iterable[Any]) -> Any:
    """Check that ``value`` is one of ``options`` and return it."""
    options = tuple(options)
    if value not in options:
        raise ValueError(f"{name} must be one of {options!r}; got {value!r}")
    return value


def check_array_2d(X: Any, name: str = "X", *, allow_nan: bool = False) -> np.ndarray:
    """Return ``X`` as a C-contiguous float64 array of shape (n_samples, n_features).

    Parameters
    ----------
    X : array-like or Tensor of shape (n_samples, n_features)
        The input; torch tensors are converted without copying when possible.
    name : str
        The parameter's name, used in the error message.
    allow_nan : bool
        Whether NaN entries are accepted (infinities never are).

    Raises
    ------
    ValueError
        If ``X`` is not 2-D, is empty or holds non-finite values.
    """
    if hasattr(X, "detach"):  # a torch tensor; avoid importing torch here
        X = X.detach().cpu().numpy()
    try:
        arr = np.asarray(X, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(
            f"{name} must be a numeric array of shape (n_samples, n_features); "
            f"got {type(X).__name__}"
        ) from exc
    if arr.ndim != 2:
        raise ValueError(
            f"{name} must be a 2-D array of shape (n_samples, n_features); got shape {arr.shape}"
        )
    if arr.shape[0] == 0 or arr.shape[1] == 0:
        raise ValueError(
            f"{name} must have at least one sample and one feature; got shape {arr.shape}"
        )
    bad = np.isinf(arr) if allow_nan else ~np.isfinite(arr)
    if bad.any():
        what = "infinite" if allow_nan else "NaN or infinite"
        raise ValueError(
            f"{name} must hold only finite values; got {int(bad.sum())} {what} entries"
        )
    return np.ascontiguousarray(arr)
