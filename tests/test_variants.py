"""Variants that replace a level are filtered through their own model.

Exact answers: a one-letter GDBN with constant-velocity dynamics is a Kalman
filter (closed form in :func:`gdbn.kalman.kalman_filter`); a GDBN with a
Categorical observation of its letter is an HMM
(``pyro.distributions.DiscreteHMM``). The Rao-Blackwellised Kalman path and
the general model path agree within Monte Carlo error on the base's levels.
"""

import numpy as np
import pyro
import pyro.distributions as dist
import pytest
import torch
from sklearn.base import clone

from gdbn.base import GDBN, generalized_state
from gdbn.filtering import ModelParticleFilter
from gdbn.kalman import KalmanFilter, kalman_filter
from gdbn.mjpf import MarkovJumpParticleFilter
from gdbn.testing import GDBNCheckError, check_gdbn

f64 = torch.float64
CV = torch.tensor([[1.0, 1.0], [0.0, 1.0]], dtype=f64)  # [p, v] -> [p + v, v]


def cv_track(T, rng, accel=0.05, noise=0.1):
    v = 1.0 + np.cumsum(accel * rng.normal(size=T))
    return np.cumsum(v) + noise * rng.normal(size=T)


class CVByTransition(GDBN):
    """Constant velocity written the blunt way: an overridden ``transition``."""

    def letter_features(self, sequence):
        return generalized_state(sequence)

    def fit_dynamics(self, features, letters):
        super().fit_dynamics(features, letters)
        resid = torch.cat([f[1:] - f[:-1] @ CV.T for f in features])
        self.velocity_cov_ = resid.T @ resid / len(resid) + 1e-6 * torch.eye(2, dtype=f64)

    def transition(self, state, t):
        state["letter"] = pyro.sample(f"letter_{t}", self.letter_dist(state))
        loc = state["x"] @ CV.T
        state["x"] = pyro.sample(f"x_{t}", dist.MultivariateNormal(loc, self.velocity_cov_))


class CVByHook(GDBN):
    """Constant velocity the documented way: the fit hook sets ``A``, the base filters it."""

    def letter_features(self, sequence):
        return generalized_state(sequence)

    def fit_dynamics(self, features, letters):
        super().fit_dynamics(features, letters)
        resid = torch.cat([f[1:] - f[:-1] @ CV.T for f in features])
        self.transition_matrix_ = CV.clone()
        self.drift_ = torch.zeros_like(self.drift_)
        self.process_cov_ = resid.T @ resid / len(resid) + 1e-6 * torch.eye(2, dtype=f64)


def fit_cv(cls, seed=0):
    rng = np.random.default_rng(seed)
    train = [cv_track(80, rng) for _ in range(10)]
    model = cls(observation_cov=0.2).fit(train, letters=[np.zeros(80, int)] * 10)
    return model, cv_track(40, np.random.default_rng(seed + 100))


def cv_reference(model, seq):
    Q = getattr(model, "velocity_cov_", model.process_cov_)
    kf = KalmanFilter(CV, torch.eye(2, dtype=f64), Q, model.observation_cov_)
    z = model.letter_features(seq)
    return kalman_filter(z, kf, model.letter_means_[0], model.initial_cov_, predict_first=False)


@pytest.mark.statistical
@pytest.mark.parametrize("cls", [CVByTransition, CVByHook])
def test_constant_velocity_variant_is_the_kalman_filter(cls):
    # One letter: the GDBN is a Kalman filter with A = CV != I. Bootstrap
    # particle filter over the variant's own transition, N = 20000. Measured
    # over filter seeds 0-7: the largest error of a filtered mean over the
    # 40 x 2 entries was 0.062 (posterior sd 0.22-0.33; the worst is step 0,
    # drawn from the wide one-letter prior), the log-likelihood error had sd
    # 0.13 (max 0.18). Tolerances 0.15 and 0.6 are 2.4 and 3.3 times those
    # maxima; the A = I base (what filter did before issue 11) is off by 0.38
    # in the means and by 8.2 nats.
    model, seq = fit_cv(cls)
    ref = cv_reference(model, seq)
    run = model.filter(seq, n_particles=20_000, method="model", seed=0)
    assert (run.state_mean - ref.mean).abs().max() < 0.15
    assert abs(run.log_evidence.sum() - ref.log_likelihood.sum()) < 0.6
    assert torch.isfinite(model.abnormality(seq, n_particles=500)).all()


def test_filter_path_follows_the_overrides():
    by_transition, seq = fit_cv(CVByTransition)
    by_hook, _ = fit_cv(CVByHook)
    assert by_transition.overridden_levels() == ["transition"]
    assert isinstance(by_transition.make_filter(), ModelParticleFilter)
    # The hook keeps the base's levels: the Kalman path is exact.
    assert by_hook.uses_kalman_levels()
    assert isinstance(by_hook.make_filter(), MarkovJumpParticleFilter)
    ref = cv_reference(by_hook, seq)
    run = by_hook.filter(seq, n_particles=5)
    torch.testing.assert_close(run.state_mean, ref.mean)
    torch.testing.assert_close(run.log_evidence, ref.log_likelihood)
    with pytest.raises(ValueError, match="method='kalman' needs the base's linear-Gaussian"):
        by_transition.make_filter(method="kalman")
    with pytest.raises(ValueError, match="table must be None on the model path"):
        by_transition.make_filter(table=by_transition.table_)


# ---------------------------------------------------------------- an HMM variant

P = np.array([[0.85, 0.10, 0.05], [0.10, 0.80, 0.10], [0.05, 0.15, 0.80]])
E = np.array([[0.7, 0.2, 0.05, 0.05], [0.1, 0.6, 0.2, 0.1], [0.05, 0.05, 0.3, 0.6]])


def hmm_sample(T, rng):
    s, letters, symbols = rng.integers(3), [], []
    for _ in range(T):
        letters.append(s)
        symbols.append(rng.choice(4, p=E[s]))
        s = rng.choice(3, p=P[s])
    return np.array(letters), np.array(symbols)


class SymbolGDBN(GDBN):
    """Letters emit one of ``n_symbols`` symbols: a Categorical observation."""

    def __init__(self, *, n_symbols=4, max_letters=20, concentration=1.0, random_state=0):
        super().__init__(
            max_letters=max_letters, concentration=concentration, random_state=random_state
        )
        self.n_symbols = n_symbols

    def letter_features(self, sequence):
        return torch.as_tensor(np.asarray(sequence, dtype=np.float64)).reshape(-1, 1)

    def observation_data(self, sequence):
        return torch.as_tensor(np.asarray(sequence)).long()

    def fit_observation(self, features, letters, observations):
        counts = torch.ones(self.n_letters_, self.n_symbols, dtype=f64)  # Laplace prior
        for s, z in zip(letters, observations, strict=True):
            counts.index_put_((s, z), torch.ones(len(s), dtype=f64), accumulate=True)
        self.emission_ = counts / counts.sum(-1, keepdim=True)

    def observation_dist(self, state):
        return dist.Categorical(probs=self.emission_[state["letter"]])


class SymbolByObserve(SymbolGDBN):
    """The same HMM written the blunt way: an overridden ``observe``."""

    observation_dist = GDBN.observation_dist  # keep the base helper

    def observe(self, state, t):
        emission = dist.Categorical(probs=self.emission_[state["letter"]])
        state["z"] = pyro.sample(f"z_{t}", emission)


def fit_symbols(cls=SymbolGDBN):
    rng = np.random.default_rng(0)
    data = [hmm_sample(150, rng) for _ in range(20)]
    model = cls().fit([z for _, z in data], letters=[s for s, _ in data])
    return model, hmm_sample(30, np.random.default_rng(7))[1]


@pytest.mark.statistical
@pytest.mark.parametrize("cls", [SymbolGDBN, SymbolByObserve])
def test_categorical_observation_variant_is_the_discrete_hmm(cls):
    # Bootstrap filter over the variant's letters, N = 20000, weighted by its
    # Categorical log_prob. Measured over filter seeds 0-5: the largest error
    # of a filtered letter probability over the 90 entries was 0.020, the
    # log-evidence error had sd 0.027 (max 0.046). Tolerances 0.05 and 0.15
    # are 2.5 and 3.3 times those maxima; ignoring the emission table (uniform
    # emissions) would be off by 0.62 in the probabilities.
    model, symbols = fit_symbols(cls)
    T = len(symbols)
    run = model.filter(symbols, n_particles=20_000, seed=0)
    probs, pi = model.table_.probs_, model.table_.initial_probs_
    trans = torch.log(probs).expand(T, 3, 3).clone()
    trans[0] = torch.log(pi).expand(3, 3)  # S_0 ~ pi (DiscreteHMM starts at t = -1)
    obs = dist.Categorical(probs=model.emission_)
    z = torch.as_tensor(symbols)
    for t in range(1, T + 1):
        exact = dist.DiscreteHMM(torch.zeros(3, dtype=f64), trans[:t], obs).filter(z[:t])
        assert (run.letter_probs[t - 1] - exact.probs).abs().max() < 0.05
    log_z = dist.DiscreteHMM(torch.zeros(3, dtype=f64), trans, obs).log_prob(z)
    assert abs(run.log_evidence.sum().item() - log_z.item()) < 0.15
    # The diagnostic message is the emission column (the observation does not
    # depend on x, so the default Monte Carlo average is exact).
    torch.testing.assert_close(
        model.letter_log_likelihood(z[0]), torch.log(model.emission_[:, z[0]])
    )
    torch.testing.assert_close(run.diagnostic[0], model.emission_[:, z[0]] / model.emission_[
        :, z[0]].sum())


@pytest.mark.statistical
def test_check_gdbn_passes_for_a_discrete_observation():
    # goodness-of-fit level alpha = 1e-3, seed fixed.
    rng = np.random.default_rng(1)
    data = [hmm_sample(100, rng) for _ in range(10)]

    class Known(SymbolGDBN):
        def fit(self, sequences, letters=None):
            return super().fit(sequences, letters=[s for s, _ in data])

    report = check_gdbn(Known(), [z for _, z in data], n_steps=20, n_samples=100,
                        n_particles=200)
    assert "dropout" not in report["checks"] and "site_densities" in report["checks"]


def test_check_gdbn_names_the_fix():
    class Blunt(CVByTransition):
        pass

    rng = np.random.default_rng(2)
    train = [cv_track(60, rng) for _ in range(6)]

    class Known(Blunt):
        def fit(self, sequences, letters=None):
            return super().fit(sequences, letters=[np.zeros(60, int)] * 6)

    with pytest.raises(GDBNCheckError, match=r"site 'x_1'.*override state_dist"):
        check_gdbn(Known(), train, n_steps=5, n_samples=20, n_particles=50)

    rng = np.random.default_rng(1)
    data = [hmm_sample(60, rng) for _ in range(6)]

    class KnownSymbols(SymbolByObserve):
        def fit(self, sequences, letters=None):
            return super().fit(sequences, letters=[s for s, _ in data])

    with pytest.raises(GDBNCheckError, match=r"site 'z_0'.*override observation_dist"):
        check_gdbn(KnownSymbols(), [z for _, z in data], n_steps=5, n_samples=20,
                   n_particles=50)


# ---------------------------------------------------- fast path == general path


class LevelGDBN(GDBN):
    def letter_features(self, sequence):
        return generalized_state(sequence)


def level_sequence(T, rng):
    level, x = rng.integers(3), []
    for _ in range(T):
        if rng.random() < 0.05:
            level = (level + rng.integers(1, 3)) % 3
        x.append(3.0 * level + 0.1 * rng.normal())
    return np.array(x)


@pytest.mark.statistical
def test_kalman_path_equals_the_general_path():
    # Same model, two filters: Rao-Blackwellised (N = 2000) and bootstrap over
    # the model's own levels (N = 20000), 60 steps. Measured over seeds 0-5:
    # letter probabilities differed by at most 0.091 (over 60 x K entries),
    # the total log evidence by sd 0.15 (max 0.34), the mean KL abnormality
    # by at most 12%. Tolerances 0.2, 1.0 and 30% are 2.2, 2.9 and 2.5 times
    # those maxima.
    rng = np.random.default_rng(0)
    model = LevelGDBN(max_letters=6).fit([level_sequence(120, rng) for _ in range(12)])
    seq = level_sequence(60, np.random.default_rng(9))
    fast = model.filter(seq, n_particles=2000, seed=0)
    slow = model.filter(seq, n_particles=20_000, method="model", seed=0)
    assert (fast.letter_probs - slow.letter_probs).abs().max() < 0.2
    assert abs(fast.log_evidence.sum() - slow.log_evidence.sum()) < 1.0
    assert abs(fast.abnormality.mean() / slow.abnormality.mean() - 1) < 0.3


# ------------------------------------------------------------- scikit-learn


def test_gdbn_is_a_scikit_learn_estimator():
    model = SymbolGDBN(n_symbols=5, concentration=0.5)
    params = model.get_params()
    assert params == {"n_symbols": 5, "max_letters": 20, "concentration": 0.5,
                      "random_state": 0}
    twin = clone(model)
    assert twin is not model and twin.get_params() == params
    assert model.set_params(n_symbols=3) is model and model.n_symbols == 3
    level = LevelGDBN(max_letters=6, durations=True)
    assert clone(level).get_params() == level.get_params()
    assert repr(level) == "LevelGDBN(durations=True, max_letters=6)"
    fitted, _ = fit_cv(CVByHook)
    assert repr(fitted) == "CVByHook(observation_cov=0.2, n_letters_=1)"
    assert not hasattr(clone(fitted), "table_")  # clone is unfitted


class CostLayer(LevelGDBN):
    """Adds a deterministic site and declares the base's levels unchanged."""

    def transition(self, state, t):
        super().transition(state, t)
        pyro.deterministic(f"cost_{t}", state["x"].sum(-1))

    def uses_kalman_levels(self):
        return True


class Liar(CVByTransition):
    """Declares the base's levels but draws x_t from other dynamics."""

    def uses_kalman_levels(self):
        return True


def test_declared_kalman_levels_are_checked():
    rng = np.random.default_rng(3)
    train = [level_sequence(80, rng) for _ in range(6)]
    cost = CostLayer(max_letters=4).fit(train)
    assert cost.overridden_levels() == ["transition"]
    assert isinstance(cost.make_filter(), MarkovJumpParticleFilter)
    report = check_gdbn(CostLayer(max_letters=4), train, n_steps=8, n_samples=60,
                        n_particles=50)
    assert "site_densities" in report["checks"]
    with pytest.raises(GDBNCheckError, match=r"\[site_densities\] site 'x_1'"):
        check_gdbn(Liar(max_letters=4), train, n_steps=5, n_samples=20, n_particles=50)


def test_abnormality_kinds_read_the_filter_run():
    rng = np.random.default_rng(4)
    model = LevelGDBN(max_letters=4).fit([level_sequence(80, rng) for _ in range(6)])
    seq = level_sequence(40, np.random.default_rng(5))
    seq[10] = np.nan
    run = model.filter(seq, n_particles=100, seed=0)
    torch.testing.assert_close(model.abnormality(seq, n_particles=100), run.observation_distance,
                               equal_nan=True)
    surprise = model.abnormality(seq, kind="surprise", n_particles=100)
    assert torch.isnan(surprise[10]) and torch.equal(surprise[:10], -run.log_evidence[:10])
    with pytest.raises(ValueError, match="kind must be one of"):
        model.abnormality(seq, kind="entropy")


class Pushed(CVByHook):
    """Constant velocity plus a per-call push read from the context."""

    def state_dist(self, state):
        base = super().state_dist(state)
        return dist.MultivariateNormal(base.loc + state["push"], base.covariance_matrix)


def test_model_path_reads_per_call_context():
    model, seq = fit_cv(Pushed)
    push = torch.tensor([0.0, 0.5], dtype=f64)
    pushed = model.filter(seq, n_particles=2000, context={"push": push})
    still = model.filter(seq, n_particles=20_000, context={"push": torch.zeros(2, dtype=f64)})
    ref = cv_reference(model, seq)  # push = 0: the constant-velocity Kalman filter
    # Tolerance as in test_constant_velocity_variant_is_the_kalman_filter.
    assert (still.state_mean - ref.mean).abs().max() < 0.15
    # A push of 0.5 per step on the velocity, which the data does not have:
    # the log likelihood of the run falls (by 94 nats with seed 0; the bound
    # 10 is far outside the Monte Carlo error of either run, sd ~0.2-0.6).
    assert pushed.log_evidence.sum() < still.log_evidence.sum() - 10
    with pytest.raises(KeyError, match="push"):
        model.filter(seq, n_particles=10)
