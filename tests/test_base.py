import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyro
import pytest
import torch
from pyro import poutine

import gdbn
from gdbn._checks import NotFittedError
from gdbn.base import GDBN, generalized_state
from gdbn.transitions import TransitionTable

f64 = torch.float64


class LevelGDBN(GDBN):
    """A sensor that sits at one of three levels and jumps between them."""

    def letter_features(self, sequence):
        return generalized_state(sequence)


class CostGDBN(GDBN):
    """Known letters (like regions of a plan) with a deterministic cost layer."""

    def letter_features(self, sequence):
        return torch.as_tensor(sequence, dtype=f64).reshape(-1, 1)

    def transition(self, state, t):
        super().transition(state, t)
        pyro.deterministic(f"cost_{t}", state["x"].sum(-1))


def level_sequences(n, T=120, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        level, x = rng.integers(3), []
        for _ in range(T):
            if rng.random() < 0.05:
                level = (level + rng.integers(1, 3)) % 3
            x.append(3.0 * level + 0.1 * rng.normal())
        out.append(np.array(x))
    return out


@pytest.fixture(scope="module")
def fitted():
    gdbn.enable_validation(True)
    model = LevelGDBN(max_letters=6, random_state=0).fit(level_sequences(12))
    gdbn.enable_validation(False)
    return model


def test_abstract_and_not_fitted():
    with pytest.raises(TypeError, match="abstract"):
        GDBN()
    model = LevelGDBN()
    for call in (
        lambda: model.generate(3),
        lambda: model.filter(np.zeros(5)),
        lambda: model.make_filter(),
        lambda: model.encode(np.zeros(4)),
    ):
        with pytest.raises(NotFittedError):
            call()


def test_fit_sets_documented_attributes(fitted):
    K, d = fitted.n_letters_, fitted.n_features_
    assert d == 2 and 3 <= K <= 6
    assert fitted.letter_means_.shape == (K, d) and fitted.letter_covs_.shape == (K, d, d)
    assert fitted.drift_.shape == (K, d) and fitted.process_cov_.shape == (d, d)
    assert fitted.table_.probs_.shape == (K, K)
    torch.testing.assert_close(fitted.transition_matrix_, torch.eye(2, dtype=f64))
    torch.testing.assert_close(fitted.observation_cov_, fitted.process_cov_)
    assert isinstance(fitted.table_, TransitionTable)
    assert fitted.vocabulary_.n_letters_ == K
    # the three levels are letters with near-zero mean derivative
    flat = fitted.letter_means_[:, 1].abs() < 0.5
    levels = sorted(round(v) for v in fitted.letter_means_[flat, 0].tolist())
    assert {0, 3, 6} <= set(levels)


def test_model_sites_and_shapes(fitted):
    d = fitted.n_features_
    trace = poutine.trace(fitted.model).get_trace(5)
    for t in range(5):
        assert trace.nodes[f"letter_{t}"]["value"].shape == ()
        assert trace.nodes[f"x_{t}"]["value"].shape == (d,)
        assert trace.nodes[f"z_{t}"]["value"].shape == (d,)
    trace = poutine.trace(fitted.model).get_trace(4, n_samples=7)
    assert trace.nodes["letter_3"]["value"].shape == (7,)
    assert trace.nodes["z_3"]["value"].shape == (7, d)
    assert "sequences" in trace.nodes
    assert math.isfinite(trace.log_prob_sum().item())


def test_model_conditions_on_observations(fitted):
    z = fitted.letter_features(level_sequences(1, T=6, seed=5)[0])
    z[2] = math.nan
    trace = poutine.trace(fitted.model).get_trace(6, observations=z)
    assert trace.nodes["z_0"]["is_observed"] and not trace.nodes["z_2"]["is_observed"]
    torch.testing.assert_close(trace.nodes["z_4"]["value"], z[4])


def test_generate_is_seeded_and_restores_rng(fitted):
    torch.manual_seed(123)
    expected_next = torch.rand(1)
    torch.manual_seed(123)
    a = fitted.generate(30, seed=1)
    assert torch.equal(torch.rand(1), expected_next)  # global RNG state untouched
    b = fitted.generate(30, seed=1)
    c = fitted.generate(30, seed=2)
    assert a["letter"].shape == (30,) and a["x"].shape == (30, 2) and a["z"].shape == (30, 2)
    assert torch.equal(a["z"], b["z"]) and not torch.equal(a["z"], c["z"])
    batch = fitted.generate(10, seed=0, n_samples=4)
    assert batch["letter"].shape == (4, 10) and batch["z"].shape == (4, 10, 2)


def test_filter_and_abnormality(fitted):
    run = fitted.filter(level_sequences(1, seed=9)[0], n_particles=300, seed=0)
    T, K = 120, fitted.n_letters_
    assert run.abnormality.shape == (T,) and run.letter_probs.shape == (T, K)
    assert torch.isfinite(run.abnormality).all() and run.n_missing == 0
    kinds = {
        k: fitted.abnormality(level_sequences(1, seed=9)[0], kind=k, n_particles=300)
        for k in ("kl", "observation", "letter")
    }
    torch.testing.assert_close(kinds["kl"], run.abnormality)
    torch.testing.assert_close(kinds["observation"], run.observation_distance)
    with pytest.raises(ValueError, match="kind must be one of"):
        fitted.abnormality(np.zeros(5), kind="entropy")


def test_abnormality_rises_off_the_vocabulary(fitted):
    nominal = level_sequences(1, seed=11)[0]
    odd = nominal.copy()
    odd[60:90] = 1.5 + 0.1 * np.random.default_rng(0).normal(size=30)  # between two levels
    # The discrete KL abnormality this test was written for (the default is
    # now "observation"; see GDBN.abnormality).
    a = fitted.abnormality(nominal, kind="kl", n_particles=300)
    b = fitted.abnormality(odd, kind="kl", n_particles=300)
    assert b[62:90].mean() > 2 * a[62:90].mean()


def test_make_filter_with_another_table(fitted):
    K = fitted.n_letters_
    other = TransitionTable.from_probs(torch.full((K, K), 1.0 / K))
    mjpf = fitted.make_filter(table=other, n_particles=50, weighting="diagnostic")
    assert mjpf.table is other and mjpf.n_particles == 50
    with pytest.raises(ValueError, match=f"table must have {K} letters"):
        fitted.make_filter(table=TransitionTable.from_probs(torch.eye(K + 1)))


def test_encode_returns_letters(fitted):
    seq = level_sequences(1, seed=3)[0]
    letters = fitted.encode(seq)
    assert letters.shape == (120,) and letters.dtype == torch.int64
    assert ((letters >= 0) & (letters < fitted.n_letters_)).all()


def test_fit_with_known_letters_and_extra_sites():
    rng = np.random.default_rng(0)
    letters = [rng.integers(0, 3, 40) for _ in range(5)]
    costs = [np.cumsum(1.0 + s + 0.05 * rng.normal(size=40)) for s in letters]
    model = CostGDBN(observation_cov=0.01).fit(costs, letters=letters)
    assert model.vocabulary_ is None and model.n_letters_ == 3
    # U_S is the mean cost increment of the letter: 1, 2, 3
    torch.testing.assert_close(
        model.drift_[:, 0], torch.tensor([1.0, 2.0, 3.0], dtype=f64), atol=0.05, rtol=0
    )
    torch.testing.assert_close(model.observation_cov_, torch.tensor([[0.01]], dtype=f64))
    sample = model.generate(6, seed=0)
    assert sample["cost"].shape == (5,)  # the cost layer exists from t = 1
    with pytest.raises(ValueError, match="letters must match the sequences' lengths"):
        CostGDBN().fit(costs, letters=[s[:-1] for s in letters])


def test_durations_variant_uses_time_in_letter_rows():
    model = LevelGDBN(max_letters=6, durations=True).fit(level_sequences(6))
    state = {"letter": torch.tensor([0, 0]), "duration": torch.tensor([1, 10_000])}
    rows = model.letter_dist(state).probs
    assert rows[1, 0] == 0  # past the longest stay seen: must leave
    assert model.make_filter().use_durations


def test_letter_features_are_validated():
    class Broken(GDBN):
        def letter_features(self, sequence):
            return torch.zeros(3, 2, 2)

    with pytest.raises(ValueError, match=r"letter_features must return shape \(T, d\)"):
        Broken().fit([np.zeros(3)])
    with pytest.raises(ValueError, match="training sequences must be finite"):
        LevelGDBN().fit([np.array([0.0, np.nan, 1.0])])
    with pytest.raises(ValueError, match="non-empty list"):
        LevelGDBN().fit([])


def test_generalized_state():
    f = generalized_state([0.0, 1.0, 3.0], dt=0.5)
    torch.testing.assert_close(f, torch.tensor([[0.0, 2.0], [1.0, 2.0], [3.0, 4.0]], dtype=f64))
    assert generalized_state(np.zeros((4, 2))).shape == (4, 4)
    with pytest.raises(ValueError, match="T >= 2"):
        generalized_state([1.0])


def test_import_gdbn_stays_light_and_exports_lazily():
    code = (
        "import sys, gdbn\n"
        "assert 'torch' not in sys.modules, 'import gdbn must not import torch'\n"
        "from gdbn.base import GDBN\n"
        "assert gdbn.GDBN is GDBN and 'check_gdbn' in dir(gdbn)\n"
    )
    root = Path(__file__).resolve().parents[1]
    subprocess.run([sys.executable, "-c", code], check=True, cwd=root)
    assert gdbn.MarkovJumpParticleFilter.__name__ == "MarkovJumpParticleFilter"
    with pytest.raises(AttributeError, match="no attribute 'Nope'"):
        gdbn.Nope
