import json
import time

import networkx as nx
import numpy as np
import pytest
import torch

from gdbn.gng import GrowingNeuralGas, NotFittedError, letter_statistics

CENTRES = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0], [10.0, 10.0], [5.0, 5.0]])


def blobs(n, seed=0, scale=0.5):
    rng = np.random.default_rng(seed)
    labels = rng.integers(0, len(CENTRES), n)
    return CENTRES[labels] + scale * rng.normal(size=(n, 2)), labels


def test_fit_returns_self_and_sets_attributes():
    X, _ = blobs(2000)
    gng = GrowingNeuralGas(max_nodes=10, random_state=0)
    assert gng.fit(X) is gng
    K = gng.n_letters_
    assert 2 <= K <= 10
    assert gng.nodes_.shape == (K, 2)
    assert gng.means_.shape == (K, 2)
    assert gng.covariances_.shape == (K, 2, 2)
    assert gng.counts_.shape == (K,) and gng.counts_.sum() == len(X)
    assert (gng.counts_ > 0).all()
    assert gng.edges_.ndim == 2 and gng.edges_.shape[1] == 2
    assert (gng.edges_[:, 0] < gng.edges_[:, 1]).all() and (gng.edges_ < K).all()
    assert np.all(np.linalg.eigvalsh(gng.covariances_) > 0)
    np.testing.assert_allclose(gng.covariances_, gng.covariances_.transpose(0, 2, 1))


def test_init_stores_arguments_only():
    gng = GrowingNeuralGas(max_nodes=-3, eps_b="bad")
    assert gng.max_nodes == -3 and gng.eps_b == "bad"
    assert not hasattr(gng, "nodes_")


def test_not_fitted_error():
    gng = GrowingNeuralGas()
    with pytest.raises(NotFittedError, match="not fitted"):
        gng.predict(np.zeros((3, 2)))
    assert issubclass(NotFittedError, ValueError) and issubclass(NotFittedError, AttributeError)
    with pytest.raises(NotFittedError):
        gng.transform(np.zeros((3, 2)))


@pytest.mark.parametrize(
    ("X", "match"),
    [
        (np.zeros(5), "2-D"),
        (np.zeros((0, 2)), "at least one sample"),
        (np.array([[0.0, np.nan], [1.0, 1.0]]), "finite"),
        (np.array([[0.0, np.inf], [1.0, 1.0]]), "finite"),
        (np.zeros((1, 2)), "at least 2 samples"),
        ([["a", "b"]], "numeric"),
    ],
)
def test_input_validation(X, match):
    with pytest.raises(ValueError, match=match):
        GrowingNeuralGas().fit(X)


@pytest.mark.parametrize(
    ("params", "exc", "match"),
    [
        ({"max_nodes": 1}, ValueError, r"max_nodes must be in \[2, inf\]; got 1"),
        ({"eps_b": 0.0}, ValueError, "eps_b must be in"),
        ({"lambda_": 2.5}, TypeError, "lambda_ must be of type Integral"),
        ({"utility": "yes"}, ValueError, "utility must be one of"),
        ({"feature_weights": [1.0, -1.0]}, ValueError, "feature_weights must be"),
        ({"feature_weights": "zscore"}, ValueError, "feature_weights must be one of"),
        ({"n_epochs": 0}, ValueError, "n_epochs must be in"),
        ({"max_nodes": True}, TypeError, "max_nodes must be of type"),
    ],
)
def test_parameter_validation(params, exc, match):
    X, _ = blobs(200)
    with pytest.raises(exc, match=match):
        GrowingNeuralGas(**params).fit(X)


def test_predict_checks_n_features():
    X, _ = blobs(500)
    gng = GrowingNeuralGas(max_nodes=5, random_state=0).fit(X)
    with pytest.raises(ValueError, match="must have 2 features, as in fit; got 3"):
        gng.predict(np.zeros((4, 3)))


def test_deterministic_given_random_state():
    X, _ = blobs(3000)
    a = GrowingNeuralGas(max_nodes=8, random_state=3).fit(X)
    b = GrowingNeuralGas(max_nodes=8, random_state=3).fit(X)
    np.testing.assert_array_equal(a.nodes_, b.nodes_)
    np.testing.assert_array_equal(a.edges_, b.edges_)
    np.testing.assert_array_equal(a.predict(X), b.predict(X))


def test_transform_and_predict_agree():
    X, _ = blobs(1000)
    gng = GrowingNeuralGas(max_nodes=6, random_state=0).fit(X)
    D = gng.transform(X[:50])
    assert D.shape == (50, gng.n_letters_) and (D >= 0).all()
    np.testing.assert_array_equal(D.argmin(1), gng.predict(X[:50]))
    np.testing.assert_array_equal(gng.fit_predict(X), gng.predict(X))


def test_accepts_torch_tensors():
    X, _ = blobs(500)
    gng = GrowingNeuralGas(max_nodes=5, random_state=0).fit(torch.as_tensor(X))
    labels = gng.predict(torch.as_tensor(X[:10]))
    assert labels.dtype == np.int64 and labels.shape == (10,)


@pytest.mark.statistical
def test_recovers_well_separated_clusters_fast():
    # 1e5 samples from 5 blobs whose centres are >= 7 standard deviations
    # apart: every centre must get its own node, within 0.05 (about 30 times
    # the standard error 0.5 / sqrt(20000) of a cluster mean, so only a wrong
    # clustering can fail), and labels must be pure up to relabelling.
    X, truth = blobs(100_000, seed=1)
    start = time.perf_counter()
    gng = GrowingNeuralGas(max_nodes=5, random_state=0).fit(X)
    elapsed = time.perf_counter() - start
    assert elapsed < 10.0
    assert gng.n_letters_ == 5
    dist = np.linalg.norm(gng.means_[:, None, :] - CENTRES[None], axis=-1)
    match = dist.argmin(1)
    assert sorted(match) == list(range(5))
    assert dist.min(1).max() < 0.05
    purity = (match[gng.predict(X)] == truth).mean()
    assert purity > 0.999
    np.testing.assert_allclose(
        gng.covariances_, np.broadcast_to(0.25 * np.eye(2), (5, 2, 2)), atol=0.02
    )


def test_inverse_variance_weights_handle_scales():
    # Feature 1 in units 1000 times larger: unweighted distances would ignore
    # feature 0; standardising restores the four clusters.
    rng = np.random.default_rng(0)
    centres = np.array([[0.0, 0.0], [4.0, 0.0], [0.0, 4000.0], [4.0, 4000.0]])
    X = centres[rng.integers(0, 4, 4000)] + rng.normal(size=(4000, 2)) * [0.2, 200.0]
    gng = GrowingNeuralGas(max_nodes=4, feature_weights="inverse_variance", random_state=0).fit(X)
    dist = np.abs((gng.means_[:, None, :] - centres[None]) / [4.0, 4000.0]).max(-1)
    assert sorted(dist.argmin(1)) == [0, 1, 2, 3]
    np.testing.assert_allclose(gng.feature_weights_, 1.0 / X.var(0))


def test_utility_variant_and_max_nodes():
    X, _ = blobs(5000)
    gng = GrowingNeuralGas(max_nodes=7, utility=True, k=2.0, random_state=0).fit(X)
    assert 2 <= gng.n_letters_ <= 7


def test_partial_fit_grows_over_chunks():
    X, _ = blobs(6000)
    gng = GrowingNeuralGas(max_nodes=6, lambda_=50, random_state=0)
    for chunk in np.array_split(X, 6):
        assert gng.partial_fit(chunk) is gng
    assert gng.n_letters_ == 6
    assert gng.n_samples_seen_ == 6000
    assert gng.means_.shape == (6, 2) and gng.counts_.sum() == 1000


def test_max_iter_caps_presentations():
    X, _ = blobs(5000)
    gng = GrowingNeuralGas(max_nodes=20, lambda_=100, max_iter=300, n_refine=0, random_state=0).fit(
        X
    )
    assert gng.n_samples_seen_ == 300
    assert gng.n_letters_ <= 2 + 3


def test_letter_statistics_fallbacks():
    X = np.array([[0.0, 0.0], [2.0, 0.0], [0.0, 2.0], [5.0, 5.0]])
    labels = np.array([0, 0, 0, 1])
    means, covs, counts = letter_statistics(X, labels, 3, reg_covar=1e-3)
    np.testing.assert_array_equal(counts, [3, 1, 0])
    np.testing.assert_allclose(means[0], [2 / 3, 2 / 3])
    np.testing.assert_allclose(means[1], [5.0, 5.0])
    np.testing.assert_allclose(means[2], X.mean(0))  # no sample: overall mean
    pooled = (covs[0] - 1e-3 * np.eye(2)) * 3 / 4
    np.testing.assert_allclose(covs[1], pooled + 1e-3 * np.eye(2))
    np.testing.assert_allclose(covs[2], covs[1])
    with pytest.raises(ValueError, match=r"labels must lie in \[0, 3\)"):
        letter_statistics(X, np.array([0, 1, 2, 3]), 3)
    with pytest.raises(ValueError, match="labels must be an integer array of shape"):
        letter_statistics(X, np.zeros(3, dtype=int), 3)


def _pinned_data():
    rng = np.random.default_rng(0)
    labels = rng.integers(0, len(CENTRES), 2000)
    return CENTRES[labels] + 0.5 * rng.normal(size=(2000, 2))


def test_fitted_means_pinned_for_seed():
    # Regression pin: these values were printed by the GNG of commit a06a725
    # (before it became a scikit-learn estimator); the dictionaries' bundles
    # depend on fits staying bit-identical for a given random_state.
    X = _pinned_data()
    gng = GrowingNeuralGas(max_nodes=6, random_state=7).fit(X)
    np.testing.assert_array_equal(
        gng.means_,
        [
            [-0.013541836975760061, 0.022436837914538627],
            [10.025515259125221, 10.031370978773664],
            [5.140358246185439, 4.6932240376996415],
            [4.74462856134207, 5.393968037575433],
            [0.009778577176677227, 10.004321656380009],
            [10.013939304870771, -0.025410628574176832],
        ],
    )
    assert gng.edges_.tolist() == [[0, 2], [0, 3], [1, 2], [1, 3], [2, 3], [2, 4], [3, 5]]
    assert gng.counts_.tolist() == [381, 405, 246, 173, 416, 379]
    gng_u = GrowingNeuralGas(
        max_nodes=5, utility=True, k=2.0, feature_weights="inverse_variance", random_state=1
    ).fit(X)
    np.testing.assert_array_equal(gng_u.means_[4], [4.97696627607111, 4.9825527059061105])
    assert gng_u.edges_.tolist() == [[0, 3], [2, 4], [3, 4]]
    online = GrowingNeuralGas(max_nodes=4, lambda_=50, random_state=3)
    for chunk in np.array_split(X, 3):
        online.partial_fit(chunk)
    np.testing.assert_array_equal(
        online.nodes_,
        [
            [0.5144742808036211, 2.3494603075163103],
            [9.455845235667006, 4.910462912877276],
            [0.5108342620208015, 8.02237144586733],
            [4.903489960944931, 4.804157518901391],
        ],
    )


def test_labels_and_graph():
    X, _ = blobs(1500)
    gng = GrowingNeuralGas(max_nodes=6, max_age=30, random_state=0).fit(X)
    np.testing.assert_array_equal(gng.labels_, gng.predict(X))
    np.testing.assert_array_equal(
        GrowingNeuralGas(max_nodes=6, max_age=30, random_state=0).fit_predict(X), gng.labels_
    )
    g = gng.graph_
    assert isinstance(g, nx.Graph) and not g.is_directed()
    assert sorted(g.nodes) == list(range(gng.n_letters_))
    assert sorted(tuple(sorted(e)) for e in g.edges) == [tuple(e) for e in gng.edges_.tolist()]
    for k in g.nodes:
        np.testing.assert_array_equal(g.nodes[k]["mean"], gng.means_[k])
        np.testing.assert_array_equal(g.nodes[k]["position"], gng.nodes_[k])
        assert g.nodes[k]["count"] == gng.counts_[k]
    ages = [a for _, _, a in g.edges(data="age")]
    assert ages and all(isinstance(a, int) and 0 <= a <= 30 for a in ages)
    assert gng.n_iter_ >= 1 and gng.get_feature_names_out().tolist()[0] == "growingneuralgas0"


@pytest.mark.parametrize("utility", [False, True])
def test_state_dict_round_trip(utility):
    X, _ = blobs(3000)
    gng = GrowingNeuralGas(
        max_nodes=7, lambda_=60, utility=utility, feature_weights="inverse_variance", random_state=2
    )
    gng.partial_fit(X[:1500])
    arrays, config = gng.state_dict()
    text = json.dumps(config, allow_nan=False)  # strict JSON
    assert config["kind"] == "GrowingNeuralGas" and config["schema"] == 1
    assert all(isinstance(v, torch.Tensor) and v.is_contiguous() for v in arrays.values())
    again = GrowingNeuralGas.from_state_dict(arrays, json.loads(text))
    assert again.get_params() == gng.get_params()
    for name in ("nodes_", "means_", "covariances_", "counts_", "feature_weights_", "edges_"):
        np.testing.assert_array_equal(getattr(again, name), getattr(gng, name))
    np.testing.assert_array_equal(again.predict(X), gng.predict(X))
    np.testing.assert_array_equal(again.transform(X[:100]), gng.transform(X[:100]))
    assert sorted(again.graph_.edges(data="age")) == sorted(gng.graph_.edges(data="age"))
    # The adaptation state is stored too: both continue identically.
    gng.partial_fit(X[1500:])
    again.partial_fit(X[1500:])
    np.testing.assert_array_equal(again.nodes_, gng.nodes_)
    assert again.n_samples_seen_ == gng.n_samples_seen_ == 3000


def test_from_state_dict_checks_its_input():
    X, _ = blobs(500)
    arrays, config = GrowingNeuralGas(max_nodes=4, random_state=0).fit(X).state_dict()
    with pytest.raises(ValueError, match=r"config\['kind'\] must be 'GrowingNeuralGas'.*got 'Foo'"):
        GrowingNeuralGas.from_state_dict(arrays, {**config, "kind": "Foo"})
    with pytest.raises(ValueError, match=r"config\['schema'\] must be 1.*got 2"):
        GrowingNeuralGas.from_state_dict(arrays, {**config, "schema": 2})
    with pytest.raises(ValueError, match=r"missing \['ages'\]"):
        GrowingNeuralGas.from_state_dict({k: v for k, v in arrays.items() if k != "ages"}, config)
    bad = {**arrays, "means": arrays["means"][:-1]}
    with pytest.raises(ValueError, match=r"arrays\['means'\] must have shape \(\d+, 2\)"):
        GrowingNeuralGas.from_state_dict(bad, config)
    with pytest.raises(NotFittedError):
        GrowingNeuralGas().state_dict()
    seeded = GrowingNeuralGas(max_nodes=3, random_state=np.random.default_rng(0)).fit(X)
    with pytest.raises(TypeError, match="random_state.*Generator"):
        seeded.state_dict()
