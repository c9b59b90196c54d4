"""gdbn._checks: scikit-learn's validation under gdbn's messages."""

import numbers

import numpy as np
import pytest
import scipy.sparse as sp
import sklearn.exceptions

from gdbn._checks import (
    NotFittedError,
    check_array_2d,
    check_is_fitted,
    check_option,
    check_scalar,
)
from gdbn.gng import GrowingNeuralGas


@pytest.mark.parametrize(
    ("value", "kwargs", "message"),
    [
        (0.0, {"low": 0.0, "include_low": False}, r"x must be in \(0.0, inf\]; got 0.0"),
        (1.0, {"high": 1.0, "include_high": False}, r"x must be in \[-inf, 1.0\); got 1.0"),
        (-1, {"low": 0, "high": 5}, r"x must be in \[0, 5\]; got -1"),
        (5, {"low": 0, "high": 5, "include_high": False}, r"x must be in \[0, 5\); got 5"),
        (0, {"low": 0, "high": 5, "include_low": False}, r"x must be in \(0, 5\]; got 0"),
    ],
)
def test_check_scalar_range_messages(value, kwargs, message):
    with pytest.raises(ValueError, match=message):
        check_scalar(value, "x", numbers.Real, **kwargs)


def test_check_scalar_accepts_in_range_and_refuses_types():
    assert check_scalar(0.5, "x", numbers.Real, low=0.0, high=1.0, include_low=False) == 0.5
    assert check_scalar(3, "n", numbers.Integral, low=3) == 3
    assert check_scalar(7, "n", numbers.Integral) == 7  # no bounds at all
    with pytest.raises(TypeError, match=r"n must be of type Integral; got 2.5 \(float\)"):
        check_scalar(2.5, "n", numbers.Integral)
    with pytest.raises(TypeError, match=r"n must be of type Integral; got True \(bool\)"):
        check_scalar(True, "n", numbers.Integral)  # sklearn alone would accept it
    assert check_scalar(True, "flag", (bool,)) is True


def test_check_option():
    assert check_option("a", "mode", ("a", "b")) == "a"
    with pytest.raises(ValueError, match=r"mode must be one of \('a', 'b'\); got 'c'"):
        check_option("c", "mode", ("a", "b"))


@pytest.mark.parametrize(
    ("X", "exc", "match"),
    [
        (np.zeros(3), ValueError, r"(?s)X must be a 2-D array.*shape \(3,\).*Reshape your data"),
        (np.zeros((2, 2, 2)), ValueError, "X must be a 2-D array"),
        (np.zeros((3, 0)), ValueError, r"at least one sample and one feature; got shape \(3, 0\)"),
        (np.array([[1.0, np.inf]]), ValueError, "X must hold only finite values; got: .*infinity"),
        ([["a", "b"]], ValueError, "X must be a numeric array.*could not convert"),
        (sp.csr_matrix(np.eye(2)), TypeError, "X must be a dense array.*Sparse data"),
        (np.array([[{"a": 1}, 1.0]], dtype=object), TypeError, "numeric.*real number"),
    ],
)
def test_check_array_2d_messages(X, exc, match):
    with pytest.raises(exc, match=match):
        check_array_2d(X)


def test_check_array_2d_allows_nan_on_request():
    X = check_array_2d([[1, np.nan]], allow_nan=True)
    assert X.dtype == np.float64 and X.flags.c_contiguous and np.isnan(X[0, 1])
    with pytest.raises(ValueError, match="finite values or NaN; got: .*infinity"):
        check_array_2d([[1.0, np.inf]], allow_nan=True)


def test_check_is_fitted_counts_none_as_missing():
    class Plain:  # not a scikit-learn estimator: no tags
        def fit(self):
            return self

    obj = Plain()
    obj.a_ = 1
    obj.b_ = None
    check_is_fitted(obj, ["a_"])
    with pytest.raises(NotFittedError, match=r"This Plain instance is not fitted yet \(missing b_"):
        check_is_fitted(obj, ["a_", "b_"])
    with pytest.raises(sklearn.exceptions.NotFittedError, match="missing nodes_"):
        check_is_fitted(GrowingNeuralGas(), ["nodes_"])
    with pytest.raises(TypeError, match="is a class"):
        check_is_fitted(GrowingNeuralGas, ["nodes_"])  # scikit-learn's check
