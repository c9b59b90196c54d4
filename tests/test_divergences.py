import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from gdbn.divergences import (
    bhattacharyya_categorical,
    bhattacharyya_gaussian,
    diagnostic_message,
    kl_categorical,
    kl_gaussian,
    symmetric_kl,
    symmetric_kl_categorical,
    symmetric_kl_gaussian,
)


def probability_vectors(k_min=2, k_max=6):
    # Non-negative weights with some exact zeros, normalised.
    weights = st.lists(
        st.one_of(st.just(0.0), st.floats(1e-6, 10.0)), min_size=k_min, max_size=k_max
    ).filter(lambda w: sum(w) > 0)
    return weights.map(lambda w: torch.tensor(w, dtype=torch.float64) / sum(w))


def gaussians(seed, d, batch=()):
    g = torch.Generator().manual_seed(seed)
    mean = torch.randn(batch + (d,), generator=g, dtype=torch.float64)
    A = torch.randn(batch + (d, d), generator=g, dtype=torch.float64)
    cov = A @ A.transpose(-1, -2) + 0.1 * torch.eye(d, dtype=torch.float64)
    return mean, cov


@pytest.mark.statistical
@settings(max_examples=60, deadline=None)
@given(probability_vectors())
def test_kl_categorical_of_itself_is_zero(p):
    assert kl_categorical(p, p).item() == pytest.approx(0.0, abs=1e-12)
    assert bhattacharyya_categorical(p, p).item() == pytest.approx(0.0, abs=1e-12)


@pytest.mark.statistical
@settings(max_examples=60, deadline=None)
@given(
    st.integers(2, 6).flatmap(
        lambda k: st.tuples(probability_vectors(k, k), probability_vectors(k, k))
    )
)
def test_kl_categorical_non_negative_and_finite(pq):
    p, q = pq
    for value in (
        kl_categorical(p, q),
        symmetric_kl_categorical(p, q),
        bhattacharyya_categorical(p, q),
    ):
        assert torch.isfinite(value) and value >= 0
    torch.testing.assert_close(symmetric_kl(p, q), symmetric_kl(q, p))


@pytest.mark.statistical
@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000), st.integers(1, 4))
def test_kl_gaussian_zero_on_itself_and_non_negative(seed, d):
    m0, S0 = gaussians(seed, d)
    m1, S1 = gaussians(seed + 1, d)
    assert kl_gaussian(m0, S0, m0, S0).item() == pytest.approx(0.0, abs=1e-9)
    assert bhattacharyya_gaussian(m0, S0, m0, S0).item() == pytest.approx(0.0, abs=1e-9)
    assert kl_gaussian(m0, S0, m1, S1) >= 0
    assert bhattacharyya_gaussian(m0, S0, m1, S1) >= 0
    torch.testing.assert_close(symmetric_kl_gaussian(m0, S0, m1, S1), symmetric_kl(m1, S1, m0, S0))


def test_kl_gaussian_matches_torch_closed_form():
    m0, S0 = gaussians(0, 3, (4,))
    m1, S1 = gaussians(1, 3, (4,))
    mvn = torch.distributions.MultivariateNormal
    expected = torch.distributions.kl_divergence(mvn(m0, S0), mvn(m1, S1))
    torch.testing.assert_close(kl_gaussian(m0, S0, m1, S1), expected)


def test_bhattacharyya_univariate_closed_form():
    mu0, mu1, v0, v1 = 0.3, -1.2, 0.5, 2.0
    expected = (mu0 - mu1) ** 2 / (4 * (v0 + v1)) + 0.5 * math.log(
        (v0 + v1) / (2 * math.sqrt(v0 * v1))
    )

    def t(x):
        return torch.tensor([x], dtype=torch.float64)

    got = bhattacharyya_gaussian(t(mu0), t(v0), t(mu1), t(v1), diagonal=True)
    assert got.item() == pytest.approx(expected, rel=1e-12)


def test_diagonal_matches_full_and_broadcasts():
    g = torch.Generator().manual_seed(0)
    m0 = torch.randn(5, 2, generator=g, dtype=torch.float64)
    m1 = torch.randn(2, dtype=torch.float64, generator=g)
    v0 = torch.rand(5, 2, generator=g, dtype=torch.float64) + 0.1
    v1 = torch.rand(2, generator=g, dtype=torch.float64) + 0.1
    full = kl_gaussian(m0, torch.diag_embed(v0), m1, torch.diag(v1))
    torch.testing.assert_close(kl_gaussian(m0, v0, m1, v1, diagonal=True), full)
    assert full.shape == (5,)
    # one shared full covariance for a batch of means
    shared = bhattacharyya_gaussian(m0, torch.diag(v1), m1, torch.diag(v1))
    torch.testing.assert_close(shared, 0.125 * ((m0 - m1) ** 2 / v1).sum(-1))


def test_zero_probabilities_are_safe():
    p = torch.tensor([0.0, 1.0], dtype=torch.float64)
    q = torch.tensor([1.0, 0.0], dtype=torch.float64)
    assert kl_categorical(p, torch.tensor([0.5, 0.5]).double()).item() == pytest.approx(math.log(2))
    assert torch.isfinite(kl_categorical(p, q)) and kl_categorical(p, q) > 20
    assert torch.isfinite(bhattacharyya_categorical(p, q))
    assert not torch.isnan(symmetric_kl_categorical(p, q))


def test_shape_errors_name_the_parameter():
    m = torch.zeros(2, dtype=torch.float64)
    with pytest.raises(ValueError, match=r"cov1 must have shape \(\.\.\., 2, 2\)"):
        kl_gaussian(m, torch.eye(2).double(), m, torch.ones(3).double())
    with pytest.raises(ValueError, match="cov0 must be symmetric positive definite"):
        kl_gaussian(m, torch.zeros(2, 2).double(), m, torch.eye(2).double())
    with pytest.raises(TypeError, match="takes 2 .* or 4"):
        symmetric_kl(m, m, m)


def test_point_mass_with_jitter_stays_finite():
    m = torch.zeros(2, dtype=torch.float64)
    db = bhattacharyya_gaussian(
        m, torch.zeros(2, 2).double(), m, torch.eye(2).double(), jitter=1e-9
    )
    assert torch.isfinite(db) and db > 0


def test_diagnostic_message():
    means = torch.tensor([[0.0, 0.0], [3.0, 0.0], [0.0, 3.0]], dtype=torch.float64)
    covs = torch.eye(2, dtype=torch.float64).expand(3, 2, 2)
    z = torch.tensor([[0.2, -0.1], [2.9, 0.1]], dtype=torch.float64)
    lam = diagnostic_message(z, 0.5 * torch.eye(2).double(), means, covs, n=3)
    assert lam.shape == (2, 3)
    torch.testing.assert_close(lam.sum(-1), torch.ones(2).double())
    assert lam.argmax(-1).tolist() == [0, 1]
    db = bhattacharyya_gaussian(z[0], 0.5 * torch.eye(2).double(), means, covs)
    expected = db**-3 / (db**-3).sum()
    torch.testing.assert_close(lam[0], expected)
    # D_B = 0 (observation equal to a letter's Gaussian) must not divide by zero
    on_letter = diagnostic_message(means[1], covs[1], means, covs)
    assert not torch.isnan(on_letter).any() and on_letter[1] > 0.999
    # a larger power sharpens the message
    soft = diagnostic_message(z[0], 0.5 * torch.eye(2).double(), means, covs, n=1)
    assert soft[0] < lam[0, 0]
