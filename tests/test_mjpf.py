import math

import pyro.distributions as dist
import pytest
import torch

from gdbn.divergences import diagnostic_message, symmetric_kl_categorical
from gdbn.kalman import KalmanFilter, kalman_filter
from gdbn.mjpf import MarkovJumpParticleFilter, systematic_resample
from gdbn.transitions import TransitionTable

f64 = torch.float64
P = torch.tensor([[0.80, 0.15, 0.05], [0.10, 0.70, 0.20], [0.30, 0.30, 0.40]], dtype=f64)
PI = torch.tensor([0.5, 0.3, 0.2], dtype=f64)
MU = torch.tensor([[0.0], [1.0], [2.5]], dtype=f64)
R = torch.tensor([[0.5]], dtype=f64)


def hmm_filter(n_particles=1000, **kwargs):
    """A GDBN whose continuous state is a point mass at its letter's mean: an HMM."""
    zero = torch.zeros(1, 1, dtype=f64)
    return MarkovJumpParticleFilter(
        TransitionTable.from_probs(P, PI),
        MU,
        0.2 * torch.eye(1, dtype=f64).expand(3, 1, 1),
        drift=MU,
        transition_matrix=zero,
        process_cov=0.0,
        observation_cov=R,
        initial_cov=zero,
        n_particles=n_particles,
        **kwargs,
    )


def hmm_data(T, seed):
    g = torch.Generator().manual_seed(seed)
    letters = TransitionTable.from_probs(P, PI).sample(T, generator=g)
    return MU[letters] + R.sqrt() * torch.randn(T, 1, generator=g, dtype=f64)


@pytest.mark.statistical
def test_point_mass_gdbn_matches_discrete_hmm_forward_algorithm():
    # Bootstrap filter, N = 20000 particles. Measured over 20 seeds on this
    # data: the largest filtered-probability error over all 75 entries was
    # 0.019 (mean 0.0095), and the log-evidence error had standard deviation
    # 0.039. The tolerances, 0.05 and 0.25, are 2.6 times the worst of those
    # maxima and 6 standard deviations: a false failure is very unlikely, while
    # a filter that ignored the transition table (uniform rows) would be off by
    # 0.34 on this data. The seed is fixed.
    T = 25
    zs = hmm_data(T, seed=4)
    run = hmm_filter(20_000, weighting="likelihood").run(zs, seed=0)
    # DiscreteHMM's initial state is at t = -1; a first transition whose rows
    # all equal PI makes S_0 ~ PI, as in the GDBN.
    trans = torch.log(P).expand(T, 3, 3).clone()
    trans[0] = torch.log(PI).expand(3, 3)
    obs = dist.Normal(MU.squeeze(-1), R.sqrt().squeeze())
    for t in range(1, T + 1):
        exact = dist.DiscreteHMM(torch.zeros(3, dtype=f64), trans[:t], obs).filter(zs[:t, 0])
        assert (run.letter_probs[t - 1] - exact.probs).abs().max() < 0.05
    log_z = dist.DiscreteHMM(torch.zeros(3, dtype=f64), trans, obs).log_prob(zs[:, 0])
    assert abs(run.log_evidence.sum().item() - log_z.item()) < 0.25


def test_one_letter_gdbn_is_a_kalman_filter():
    F = torch.tensor([[1.0, 1.0], [0.0, 1.0]], dtype=f64)
    H = torch.tensor([[1.0, 0.0]], dtype=f64)
    Q, Rm = 0.01 * torch.eye(2, dtype=f64), torch.tensor([[0.2]], dtype=f64)
    b = torch.tensor([[0.0, 0.05]], dtype=f64)
    m0, P0 = torch.tensor([0.0, 1.0], dtype=f64), torch.eye(2, dtype=f64)
    mjpf = MarkovJumpParticleFilter(
        TransitionTable.from_probs([[1.0]]),
        m0[None],
        P0[None],
        drift=b,
        transition_matrix=F,
        process_cov=Q,
        observation_matrix=H,
        observation_cov=Rm,
        initial_mean=m0,
        initial_cov=P0,
        n_particles=7,
    )
    zs = torch.cumsum(torch.ones(12, 1, dtype=f64), 0) + 0.1 * torch.randn(12, 1, dtype=f64)
    zs[5] = math.nan
    run = mjpf.run(zs, seed=0)
    kf = KalmanFilter(F, H, Q, Rm)
    ref = kalman_filter(zs, kf, m0, P0, controls=b.expand(12, 2), predict_first=False)
    torch.testing.assert_close(run.state_mean, ref.mean)
    torch.testing.assert_close(run.log_evidence, ref.log_likelihood)
    torch.testing.assert_close(run.final_state.cov, ref.cov[-1])
    assert run.n_missing == 1


def test_kl_abnormality_formula():
    mjpf = hmm_filter(50)
    state = mjpf.init(generator=torch.Generator().manual_seed(0))
    z = torch.tensor([0.7], dtype=f64)
    lam = diagnostic_message(z, R, MU, mjpf.letter_covs, n=3, jitter=mjpf.jitter)
    state, info = mjpf.step(state, z)
    torch.testing.assert_close(info.diagnostic, lam)
    # t = 0: the prediction is P(S_0)
    torch.testing.assert_close(info.abnormality, symmetric_kl_categorical(PI, lam))
    # later: sum_i h_i symKL(P(.|i), lambda) with h the particles' letter shares
    h = torch.bincount(state.letter, weights=state.log_weight.exp(), minlength=3)
    z2 = torch.tensor([2.0], dtype=f64)
    lam2 = diagnostic_message(z2, R, MU, mjpf.letter_covs, n=3, jitter=mjpf.jitter)
    _, info2 = mjpf.step(state, z2)
    torch.testing.assert_close(info2.abnormality, h @ symmetric_kl_categorical(P, lam2))


def test_weighting_modes():
    zs = hmm_data(20, seed=1)
    runs = {
        w: hmm_filter(300, weighting=w).run(zs, seed=0)
        for w in ("likelihood", "diagnostic", "both")
    }
    for run in runs.values():
        torch.testing.assert_close(run.letter_probs.sum(-1), torch.ones(20, dtype=f64))
        assert torch.isfinite(run.abnormality).all()
    # Diagnostic weights favour the letter nearest to the observation.
    nearest = (zs - MU.T).abs().argmin(-1)
    agree = (runs["diagnostic"].letter_probs.argmax(-1) == nearest).double().mean()
    assert agree > 0.8
    # The discrete abnormality does not depend on how particles are weighted
    # at t = 0 (all clouds start equal).
    assert runs["likelihood"].abnormality[0] == runs["diagnostic"].abnormality[0]


def test_sensor_dropout_is_skipped_and_counted():
    zs = hmm_data(15, seed=2)
    zs[[3, 4, 9]] = math.nan
    mjpf = hmm_filter(200)
    run = mjpf.run(zs, seed=0)
    assert run.n_missing == 3
    assert run.missing.nonzero().squeeze(-1).tolist() == [3, 4, 9]
    assert torch.isnan(run.abnormality[run.missing]).all()
    assert torch.isfinite(run.abnormality[~run.missing]).all()
    assert (run.log_evidence[run.missing] == 0).all()
    torch.testing.assert_close(run.letter_probs.sum(-1), torch.ones(15, dtype=f64))


def test_deterministic_under_seed():
    zs = hmm_data(10, seed=3)
    a = hmm_filter(100).run(zs, seed=5)
    b = hmm_filter(100).run(zs, seed=5)
    c = hmm_filter(100).run(zs, seed=6)
    torch.testing.assert_close(a.letter_probs, b.letter_probs, rtol=0, atol=0)
    assert not torch.equal(a.letter_probs, c.letter_probs)


def test_shared_and_per_particle_covariance_paths_agree():
    # Same letters and covariances, so the fast (one shared covariance) and the
    # general (one covariance per particle) paths must give the same numbers.
    table = TransitionTable.from_probs(P, PI)
    covs = 0.3 * torch.eye(2, dtype=f64).expand(3, 2, 2)
    means = torch.tensor([[0.0, 0.0], [1.0, 0.5], [2.0, -1.0]], dtype=f64)
    common = dict(drift=0.1 * means, process_cov=0.05, observation_cov=0.2, n_particles=64)
    fast = MarkovJumpParticleFilter(table, means, covs, initial_cov=covs[0], **common)
    slow = MarkovJumpParticleFilter(table, means, covs, **common)
    zs = torch.randn(12, 2, generator=torch.Generator().manual_seed(0), dtype=f64)
    a, b = fast.run(zs, seed=1), slow.run(zs, seed=1)
    assert a.final_state.cov.shape == (2, 2) and b.final_state.cov.shape == (64, 2, 2)
    for name in (
        "abnormality",
        "observation_distance",
        "letter_distance",
        "letter_probs",
        "state_mean",
        "log_evidence",
    ):
        torch.testing.assert_close(getattr(a, name), getattr(b, name))


def test_time_in_letter_prediction():
    table = TransitionTable(durations=True).fit([[0, 0, 1, 1, 1, 2, 2, 0, 0, 1, 1, 1, 2, 0]])
    mjpf = MarkovJumpParticleFilter(
        table,
        MU,
        0.2 * torch.eye(1, dtype=f64).expand(3, 1, 1),
        drift=MU,
        transition_matrix=torch.zeros(1, 1, dtype=f64),
        observation_cov=R,
        initial_cov=torch.zeros(1, 1, dtype=f64),
        use_durations=True,
        n_particles=300,
        weighting="diagnostic",
        resample_threshold=1.0,
    )
    state = mjpf.init(generator=torch.Generator().manual_seed(0))
    g = torch.Generator().manual_seed(1)
    for _ in range(12):
        state, info = mjpf.step(state, torch.tensor([0.0], dtype=f64), generator=g)
        assert torch.isfinite(info.abnormality)
        assert (state.duration <= table.max_stay_[state.letter]).all()
    with pytest.raises(ValueError, match="needs a table fitted with durations=True"):
        MarkovJumpParticleFilter(
            TransitionTable.from_probs(P), MU, 0.2, observation_cov=R, use_durations=True
        )


def test_control_replaces_letter_drift():
    mjpf = MarkovJumpParticleFilter(
        TransitionTable.from_probs([[1.0]]),
        torch.zeros(1, 2, dtype=f64),
        torch.eye(2)[None],
        drift=torch.ones(1, 2, dtype=f64),
        process_cov=0.0,
        observation_cov=1.0,
        control_matrix=2.0 * torch.eye(2, dtype=f64),
        initial_cov=torch.zeros(2, 2),
        n_particles=3,
    )
    nan = torch.full((2,), math.nan, dtype=f64)
    state, _ = mjpf.step(mjpf.init(), nan)
    state, _ = mjpf.step(state, nan)
    torch.testing.assert_close(state.mean, torch.ones(3, 2, dtype=f64))
    state, _ = mjpf.step(state, nan, control=torch.tensor([0.5, -1.0], dtype=f64))
    torch.testing.assert_close(state.mean, torch.tensor([[2.0, -1.0]] * 3, dtype=f64))


def test_systematic_resampling_is_proportional():
    w = torch.tensor([0.5, 0.25, 0.25, 0.0], dtype=f64)
    idx = systematic_resample(w, torch.Generator().manual_seed(0))
    assert torch.bincount(idx, minlength=4).tolist() == [2, 1, 1, 0]


def test_input_validation():
    with pytest.raises(ValueError, match="weighting must be one of"):
        hmm_filter(weighting="bayes")
    with pytest.raises(ValueError, match=r"letter_means must have shape \(3, n\)"):
        MarkovJumpParticleFilter(TransitionTable.from_probs(P), torch.zeros(2, 1), 1.0)
    with pytest.raises(TypeError, match="table must be a fitted TransitionTable"):
        MarkovJumpParticleFilter(TransitionTable(), MU, 1.0)
    mjpf = hmm_filter(10)
    with pytest.raises(ValueError, match=r"observation must have shape \(1,\)"):
        mjpf.step(mjpf.init(), torch.zeros(2, dtype=f64))
    with pytest.raises(ValueError, match=r"observations must have shape \(T, 1\)"):
        mjpf.run(torch.zeros(4, 2, dtype=f64))
