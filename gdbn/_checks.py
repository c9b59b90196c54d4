"""Shared argument checks and the fitted-estimator protocol of the GDBN core.

This private module owns the thin layer between gdbn and scikit-learn's
validation (``sklearn.utils.validation``, ``sklearn.utils.check_scalar``,
``sklearn.exceptions.NotFittedError``): scikit-learn does the checking, and
this module only rewords its errors so that every parameter error of the
public modules (:mod:`gdbn.gng`, :mod:`gdbn.transitions`, :mod:`gdbn.mjpf`,
:mod:`gdbn.base`, the dictionaries) has the same shape: it names the
parameter, what was expected and what was given (the design rule of
``docs/design.md``, "Architecture").
"""

from __future__ import annotations

import numbers
from collections.abc import Iterable
from typing import Any

import numpy as np
from sklearn.exceptions import NotFittedError
from sklearn.utils import check_scalar as _sk_check_scalar
from sklearn.utils.validation import check_array as _sk_check_array
from sklearn.utils.validation import check_is_fitted as _sk_check_is_fitted
from sklearn.utils.validation import validate_data as _sk_validate_data

__all__ = [
    "NotFittedError",
    "check_array_2d",
    "check_estimator_input",
    "check_is_fitted",
    "check_option",
    "check_scalar",
]

# scikit-learn's name for each (include_low, include_high) pair.
_BOUNDARIES = {
    (True, True): "both",
    (True, False): "left",
    (False, True): "right",
    (False, False): "neither",
}


def check_is_fitted(estimator: Any, attributes: Iterable[str]) -> None:
    """Raise :class:`NotFittedError` unless every attribute is set on ``estimator``.

    An attribute that exists but is ``None`` (a fitted slot that ``fit``
    resets before it can fail) counts as missing. When something is missing
    and ``estimator`` is a scikit-learn estimator, the error is raised by
    :func:`sklearn.utils.validation.check_is_fitted` (which also refuses
    classes and objects without ``fit``).

    Parameters
    ----------
    estimator : object
        The estimator to check.
    attributes : iterable of str
        Names of learned attributes (ending in ``_``) set by ``fit``.

    Raises
    ------
    sklearn.exceptions.NotFittedError
        Naming the missing attributes.
    """
    names = list(attributes)
    missing = [name for name in names if getattr(estimator, name, None) is None]
    if not missing:
        # Fast path: the level methods call this once per time step, and
        # scikit-learn's check (tag lookup) costs ~3 us a call against 0.2 us;
        # with every attribute set both checks pass.
        return
    # "%(name)s" is filled in with the estimator's class name.
    msg = (
        f"This %(name)s instance is not fitted yet (missing {', '.join(missing)}); "
        "call 'fit' with appropriate arguments first."
    )
    if hasattr(estimator, "__sklearn_tags__"):
        _sk_check_is_fitted(estimator, attributes=names, msg=msg)
    raise NotFittedError(msg % {"name": type(estimator).__name__})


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

    The check is :func:`sklearn.utils.check_scalar`; booleans are refused as
    numbers first (scikit-learn accepts ``True`` as an ``Integral``), and the
    message is reworded as ``"<name> must be in [low, high]; got <value>"``.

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
    type_msg = (
        f"{name} must be of type {' or '.join(k.__name__ for k in kinds)}; "
        f"got {value!r} ({type(value).__name__})"
    )
    if isinstance(value, bool) and bool not in kinds:
        raise TypeError(type_msg)
    # An absent bound's inclusion is irrelevant; scikit-learn refuses "left"
    # without min_val and "right" without max_val, so mirror the present one.
    inc_low = include_low if low is not None else (include_high if high is not None else True)
    inc_high = include_high if high is not None else inc_low
    try:
        return _sk_check_scalar(
            value,
            name,
            kinds,
            min_val=low,
            max_val=high,
            include_boundaries=_BOUNDARIES[inc_low, inc_high],
        )
    except TypeError as exc:
        raise TypeError(type_msg) from exc
    except ValueError as exc:
        left = "[" if include_low else "("
        right = "]" if include_high else ")"
        lo = "-inf" if low is None else low
        hi = "inf" if high is None else high
        raise ValueError(f"{name} must be in {left}{lo}, {hi}{right}; got {value!r}") from exc


def check_option(value: Any, name: str, options: Iterable[Any]) -> Any:
    """Check that ``value`` is one of ``options`` and return it.

    scikit-learn's equivalent (``StrOptions``) is private API, hence this one
    comparison of our own.
    """
    options = tuple(options)
    if value not in options:
        raise ValueError(f"{name} must be one of {options!r}; got {value!r}")
    return value


def _describe(X: Any, name: str, allow_nan: bool, text: str) -> str:
    # Reword scikit-learn's check_array message (kept whole after the colon,
    # since its hints are useful) into "<name> must be <expected>; got <given>".
    try:
        shape = np.shape(X)
    except ValueError:  # ragged nested lists
        shape = "ragged"
    if "sample(s)" in text or "feature(s)" in text:
        expected = "have at least one sample and one feature"
    elif "2D array" in text or "dim " in text:
        expected = "be a 2-D array of shape (n_samples, n_features)"
    elif "NaN" in text or "infinity" in text:
        return f"{name} must hold only finite values{' or NaN' if allow_nan else ''}; got: {text}"
    elif "Sparse" in text:
        expected = "be a dense array of shape (n_samples, n_features)"
    else:
        return (
            f"{name} must be a numeric array of shape (n_samples, n_features); "
            f"got {type(X).__name__}: {text}"
        )
    return f"{name} must {expected}; got shape {shape}: {text}"


def check_array_2d(X: Any, name: str = "X", *, allow_nan: bool = False) -> np.ndarray:
    """Return ``X`` as a C-contiguous float64 array of shape (n_samples, n_features).

    The check is :func:`sklearn.utils.validation.check_array`; its message is
    kept after the reworded one.

    Parameters
    ----------
    X : array-like or Tensor of shape (n_samples, n_features)
        The input; torch tensors are converted without copying when possible.
    name : str
        The parameter's name, used in the error message.
    allow_nan : bool
        Whether NaN entries are accepted (infinities never are).

    Returns
    -------
    ndarray of float64 of shape (n_samples, n_features)

    Raises
    ------
    ValueError
        If ``X`` is not 2-D, is empty, is not numeric or holds non-finite values.
    TypeError
        If ``X`` is sparse or holds objects that are not numbers.
    """
    if hasattr(X, "detach"):  # a torch tensor; avoid importing torch here
        X = X.detach().cpu().numpy()
    try:
        return _sk_check_array(
            X,
            dtype=np.float64,
            order="C",
            ensure_all_finite="allow-nan" if allow_nan else True,
            input_name=name,
        )
    except (TypeError, ValueError) as exc:
        text = str(exc)
        cls = TypeError if isinstance(exc, TypeError) else ValueError
        raise cls(_describe(X, name, allow_nan, text)) from exc


def check_estimator_input(
    estimator: Any, X: Any, *, reset: bool, allow_nan: bool = False
) -> np.ndarray:
    """Validate the ``X`` of a scikit-learn estimator's method and return it.

    The check is :func:`sklearn.utils.validation.validate_data`: the checks
    of :func:`check_array_2d`, and the ``n_features_in_`` (and
    ``feature_names_in_``) bookkeeping: set when ``reset``, compared otherwise.

    Parameters
    ----------
    estimator : sklearn.base.BaseEstimator
        The estimator whose method receives ``X``.
    X : array-like or Tensor of shape (n_samples, n_features)
        The input.
    reset : bool
        True in ``fit`` (record the number of features), False after.
    allow_nan : bool
        Whether NaN entries are accepted.

    Returns
    -------
    ndarray of float64 of shape (n_samples, n_features)

    Raises
    ------
    ValueError
        As :func:`check_array_2d`, or if ``X`` has not the features seen in ``fit``.
    TypeError
        As :func:`check_array_2d`.
    """
    if hasattr(X, "detach"):
        X = X.detach().cpu().numpy()
    try:
        return _sk_validate_data(
            estimator,
            X,
            reset=reset,
            dtype=np.float64,
            order="C",
            ensure_all_finite="allow-nan" if allow_nan else True,
        )
    except (TypeError, ValueError) as exc:
        text = str(exc)
        if "features, but" in text:
            raise ValueError(
                f"X must have {estimator.n_features_in_} features, as in fit; got "
                f"{np.shape(X)[1]}: {text}"
            ) from exc
        cls = TypeError if isinstance(exc, TypeError) else ValueError
        raise cls(_describe(X, "X", allow_nan, text)) from exc
