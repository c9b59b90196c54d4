import math

import pyro.distributions as dist
import pytest
import torch

from gdbn.kalman import (
    AttractorKalman,
    KalmanFilter,
    KalmanState,
    as_covariance,
    kalman_filter,
    kalman_update,
)

f64 = torch.float64


def random_model(seed, n=2, m=1, c=1):
    g = torch.Generator().manual_seed(seed)
    F = 0.9 * torch.linalg.qr(torch.randn(n, n, generator=g, dtype=f64))[0]
    H = torch.randn(m, n, generator=g, dtype=f64)
    A = torch.randn(n, n, generator=g, dtype=f64)
    Q = A @ A.T / n + 0.05 * torch.eye(n, dtype=f64)
    R = 0.3 * torch.eye(m, dtype=f64)
    B = torch.randn(n, c, generator=g, dtype=f64)
    return KalmanFilter(F, H, Q, R, control_matrix=B), g


def joint_gaussian(kf, m0, P0, us):
    """Moments of (x_{0:T-1}, z_{0:T-1}) with x_0 ~ N(m0, P0) (no prediction at t=0)."""
    F, H, Q, R, B = (
        kf.transition_matrix,
        kf.observation_matrix,
        kf.process_cov,
        kf.observation_cov,
        kf.control_matrix,
    )
    T, n = us.shape[0], F.shape[0]
    mu = [m0]
    for t in range(1, T):
        mu.append(F @ mu[-1] + B @ us[t])
    mu_x = torch.cat(mu)
    M = torch.zeros(T * n, T * n, dtype=f64)
    for t in range(T):
        for s in range(t + 1):
            M[t * n : (t + 1) * n, s * n : (s + 1) * n] = torch.linalg.matrix_power(F, t - s)
    D = torch.block_diag(P0, *([Q] * (T - 1)))
    cov_x = M @ D @ M.T
    Hb = torch.block_diag(*([H] * T))
    return mu_x, cov_x, Hb @ mu_x, Hb @ cov_x @ Hb.T + torch.block_diag(*([R] * T)), cov_x @ Hb.T


@pytest.mark.statistical
def test_matches_closed_form_gaussian_conditioning():
    # Exact comparison: the filter and batch conditioning of the joint Gaussian
    # are the same linear algebra, so only float64 rounding separates them
    # (tolerance 1e-8, far above the ~1e-13 rounding of these small systems).
    kf, g = random_model(0)
    T, n, m = 8, 2, 1
    m0 = torch.tensor([1.0, -0.5], dtype=f64)
    P0 = torch.tensor([[1.0, 0.2], [0.2, 0.5]], dtype=f64)
    us = torch.randn(T, 1, generator=g, dtype=f64)
    mu_x, cov_x, mu_z, cov_z, cov_xz = joint_gaussian(kf, m0, P0, us)
    zs = torch.distributions.MultivariateNormal(mu_z, cov_z).sample().reshape(T, m)
    run = kalman_filter(zs, kf, m0, P0, controls=us, predict_first=False)
    for t in range(T):
        obs = slice(0, (t + 1) * m)
        xs = slice(t * n, (t + 1) * n)
        gain = torch.linalg.solve(cov_z[obs, obs], cov_xz[xs, obs].T).T
        mean = mu_x[xs] + gain @ (zs.reshape(-1)[obs] - mu_z[obs])
        cov = cov_x[xs, xs] - gain @ cov_xz[xs, obs].T
        torch.testing.assert_close(run.mean[t], mean, rtol=0, atol=1e-8)
        torch.testing.assert_close(run.cov[t], cov, rtol=0, atol=1e-8)
    exact = torch.distributions.MultivariateNormal(mu_z, cov_z).log_prob(zs.reshape(-1))
    assert run.log_likelihood.sum().item() == pytest.approx(exact.item(), abs=1e-8)


@pytest.mark.statistical
def test_matches_pyro_gaussian_hmm_filter():
    # Same model in Pyro's convention (initial state at t = -1, row-vector
    # matrices); exact up to rounding.
    kf, g = random_model(1, n=3, m=2)
    kf.control_matrix = None
    T = 6
    m0, P0 = torch.zeros(3, dtype=f64), torch.eye(3, dtype=f64)
    zs = torch.randn(T, 2, generator=g, dtype=f64)
    hmm = dist.GaussianHMM(
        dist.MultivariateNormal(m0, P0),
        kf.transition_matrix.T,
        dist.MultivariateNormal(torch.zeros(3, dtype=f64), kf.process_cov),
        kf.observation_matrix.T,
        dist.MultivariateNormal(torch.zeros(2, dtype=f64), kf.observation_cov),
    )
    final = hmm.filter(zs)
    run = kalman_filter(zs, kf, m0, P0)
    torch.testing.assert_close(run.mean[-1], final.loc, rtol=0, atol=1e-8)
    torch.testing.assert_close(run.cov[-1], final.covariance_matrix, rtol=0, atol=1e-8)
    assert run.log_likelihood.sum().item() == pytest.approx(hmm.log_prob(zs).item(), abs=1e-8)


def test_batched_and_shared_covariance():
    kf, g = random_model(2)
    means = torch.randn(4, 2, generator=g, dtype=f64)
    cov = torch.eye(2, dtype=f64)
    z = torch.randn(4, 1, generator=g, dtype=f64)
    pred = kf.predict(means, cov, torch.ones(1, dtype=f64))
    assert pred.mean.shape == (4, 2) and pred.cov.shape == (2, 2)  # shared stays shared
    state, info = kf.update(pred.mean, pred.cov, z)
    assert state.cov.shape == (2, 2) and info.log_likelihood.shape == (4,)
    for i in range(4):
        single, single_info = kf.update(pred.mean[i], pred.cov, z[i])
        torch.testing.assert_close(state.mean[i], single.mean)
        torch.testing.assert_close(info.log_likelihood[i], single_info.log_likelihood)
    assert isinstance(state, KalmanState)


def test_missing_observation_skips_update():
    kf, g = random_model(3)
    means = torch.randn(3, 2, generator=g, dtype=f64)
    cov = torch.eye(2, dtype=f64)
    z = torch.tensor([[0.5], [math.nan], [1.0]], dtype=f64)
    state, info = kf.update(means, cov, z)
    assert info.missing.tolist() == [False, True, False]
    torch.testing.assert_close(state.mean[1], means[1])
    torch.testing.assert_close(state.cov[1], cov)
    assert info.log_likelihood[1] == 0 and torch.isfinite(info.log_likelihood).all()
    run = kalman_filter(
        torch.tensor([[0.1], [math.nan], [0.3]], dtype=f64), kf, torch.zeros(2, dtype=f64), cov
    )
    assert run.missing.tolist() == [False, True, False]
    torch.testing.assert_close(run.mean[1], run.predicted_mean[1])


def test_update_rejects_singular_innovation():
    with pytest.raises(ValueError, match="positive definite"):
        kalman_update(
            torch.zeros(2, dtype=f64),
            torch.zeros(2, 2, dtype=f64),
            torch.zeros(2, dtype=f64),
            torch.eye(2, dtype=f64),
            torch.zeros(2, 2, dtype=f64),
        )


def test_constructor_validation():
    with pytest.raises(ValueError, match=r"observation_matrix must have shape \(m, 2\)"):
        KalmanFilter(torch.eye(2), torch.eye(3), 1.0, 1.0)
    with pytest.raises(ValueError, match="process_cov must be a scalar"):
        KalmanFilter(torch.eye(2), torch.eye(2), torch.ones(3), 1.0)
    with pytest.raises(ValueError, match="observation must have shape"):
        KalmanFilter(torch.eye(2), torch.eye(2), 1.0, 1.0).update(
            torch.zeros(2), torch.eye(2), torch.zeros(3)
        )
    torch.testing.assert_close(
        as_covariance([1.0, 2.0], 2, "c"), torch.diag(torch.tensor([1.0, 2.0])).double()
    )


def test_attractor_dynamics_eq14():
    att = AttractorKalman(gain=1.0, dt=0.5, process_cov=0.0, observation_cov=0.1, dim=2)
    assert att.alpha == pytest.approx(0.5)
    x = torch.tensor([1.0, 2.0], dtype=f64)
    v = torch.tensor([2.0, -4.0], dtype=f64)
    pred = att.predict(x, torch.zeros(2, 2, dtype=f64), v)
    torch.testing.assert_close(pred.mean, x + 0.5 * v * 0.5)
    word = torch.tensor([[1.0, 0.0]] * 4 + [[0.0, 1.0]] * 4, dtype=f64)
    run = att.execute(word, torch.zeros(2, dtype=f64), torch.zeros(2, 2, dtype=f64))
    torch.testing.assert_close(run.mean, torch.cumsum(att.alpha * word * att.dt, 0))
    assert run.missing.all()


def test_attractor_messages_and_abnormality():
    att = AttractorKalman(alpha=0.8, process_cov=0.01, observation_cov=0.04, dim=2)
    x, P = torch.zeros(2, dtype=f64), 0.01 * torch.eye(2, dtype=f64)
    v = torch.tensor([1.0, 0.0], dtype=f64)
    msg = att.predictive_message(x, P, v)
    torch.testing.assert_close(msg.loc, torch.tensor([0.8, 0.0], dtype=f64))
    torch.testing.assert_close(msg.covariance_matrix, 0.02 * torch.eye(2, dtype=f64))
    z = torch.tensor([[0.8, 0.0], [1.3, 0.0], [math.nan, 0.0]], dtype=f64)
    diag = att.diagnostic_message(z[:2])
    torch.testing.assert_close(diag.loc, z[:2])
    pred = att.predict(x, P, v)
    a = att.abnormality(pred, z)
    assert a[0] < a[1] and torch.isnan(a[2])
    assert a[0] > 0  # covariances differ, so D_B > 0 even at the predicted mean


def test_attractor_validation():
    with pytest.raises(ValueError, match="exactly one of gain"):
        AttractorKalman(gain=1.0, alpha=0.5)
    with pytest.raises(ValueError, match=r"alpha must be in \(0, 1\); got 1.5"):
        AttractorKalman(alpha=1.5)
    with pytest.raises(ValueError, match="gain must be > 0"):
        AttractorKalman(gain=-1.0)
