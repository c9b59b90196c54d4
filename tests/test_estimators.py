"""scikit-learn's estimator checks on the growing neural gas."""

import numpy as np
import pytest
from sklearn.base import clone
from sklearn.exceptions import NotFittedError as SklearnNotFittedError
from sklearn.utils.estimator_checks import parametrize_with_checks

import gdbn
from gdbn.gng import GrowingNeuralGas
from gdbn.transitions import TransitionTable


def expected_failed_checks(estimator):
    # GNG grows up to max_nodes letters instead of aiming at a number of
    # clusters (it has no n_clusters for the check to set): with the default
    # 30 nodes, the check's 50 points of 3 blobs get 28 letters, adjusted Rand
    # index 0.09 < 0.4. With max_nodes=3 it passes (2 letters, ARI 0.57).
    if estimator.max_nodes > 3:
        return {"check_clustering": "grows up to max_nodes=30 letters on 3 blobs: ARI 0.09 < 0.4"}
    return {}


@parametrize_with_checks(
    [GrowingNeuralGas(), GrowingNeuralGas(max_nodes=3)],
    expected_failed_checks=expected_failed_checks,
    xfail_strict=True,
)
def test_sklearn_estimator_checks(estimator, check):
    check(estimator)


def test_not_fitted_error_is_sklearns():
    with pytest.raises(SklearnNotFittedError, match="not fitted"):
        GrowingNeuralGas().predict(np.zeros((3, 2)))
    with pytest.raises(SklearnNotFittedError, match="not fitted"):
        TransitionTable().predictive(0)
    assert gdbn.NotFittedError is SklearnNotFittedError


@pytest.mark.parametrize(
    "estimator",
    [
        GrowingNeuralGas(max_nodes=7, eps_b=0.1, feature_weights=[1.0, 2.0], random_state=4),
        TransitionTable(n_letters=4, concentration=0.5, durations=True),
    ],
)
def test_get_set_params_and_clone(estimator):
    params = estimator.get_params()
    twin = clone(estimator)
    assert twin is not estimator and twin.get_params().keys() == params.keys()
    for key, value in params.items():
        assert twin.get_params()[key] == value or np.array_equal(twin.get_params()[key], value)
    name = "max_nodes" if isinstance(estimator, GrowingNeuralGas) else "concentration"
    assert twin.set_params(**{name: 3}) is twin and twin.get_params()[name] == 3
    assert estimator.get_params()[name] == params[name]
    with pytest.raises(ValueError, match="Invalid parameter"):
        twin.set_params(no_such_parameter=1)
