"""Dictionary 2 is a GDBN: its levels run through the base's model, and Pyro's tools work on it."""

from __future__ import annotations

import inspect
from pathlib import Path

import pyro
import pyro.distributions as dist
import pytest
import torch
from pyro import poutine
from pyro.infer import Predictive
from pyro.infer.inspect import get_dependencies

import gdbn
import gdbn.models.motion as motion_pkg
from gdbn.datasets.generate import generate_dataset
from gdbn.datasets.storage import load_dataset
from gdbn.models.motion import MotionDictionary, evasive_legs

T = 6


@pytest.fixture(scope="module")
def md(tmp_path_factory):
    root = tmp_path_factory.mktemp("motion-pyro")
    ds = load_dataset(
        generate_dataset(root / "d", missions=20, regions=10, jammers=3, seed=77, workers=1)
    )
    return MotionDictionary(random_state=0).fit_dataset(ds), ds


def _spelled(md, word, t):
    spelled = md.word_letters_[word, min(t, md.word_letters_.shape[1] - 1)]
    ok = (t < md.word_lengths_[word]) & (spelled >= 0)
    return torch.where(ok, spelled, torch.full_like(spelled, md.nominal_letter_))


def test_dictionary_is_a_gdbn_without_a_loop_of_its_own(md):
    md, _ = md
    assert issubclass(MotionDictionary, gdbn.GDBN)
    # The base's model is the one place that plates, conditions and runs time.
    for path in Path(motion_pkg.__file__).parent.glob("*.py"):
        text = path.read_text()
        for forbidden in ("pyro.plate(", "poutine.condition(", "pyro.markov("):
            assert forbidden not in text, (path.name, forbidden)
    trace = poutine.trace(md.model).get_trace(T, n_samples=3)
    frames = {f.name for f in trace.nodes["x_2"]["cond_indep_stack"]}
    assert frames == {"sequences"}  # the base's plate
    assert "letter_0" in inspect.getsource(MotionDictionary.init)


def test_trace_density_is_the_levels_closed_form(md):
    # The trace's joint log density equals the paper's factorisation, written
    # out by hand: P(j) P(word | j) N(x_0; start, Sigma) prod_t 1[l_t = spelled]
    # N(x_{t+1}; x_t + l_t^v dt, Sigma). float64 throughout: 1e-9 is rounding.
    md, _ = md
    pyro.set_rng_seed(3)
    trace = poutine.trace(md.model).get_trace(T, n_samples=50)
    v = {name: node["value"] for name, node in trace.nodes.items() if node["type"] == "sample"}
    j, w = v["j"], v["word"]
    word = md.token_word_offsets_[j] + w
    expected = torch.log(md.token_probs_[j]) + torch.log(md.word_probs_[j, w])
    start = md.word_start_[word] * md.tokens_[j, 0].unsqueeze(-1)
    expected = expected + dist.MultivariateNormal(start, md.process_cov_).log_prob(v["x_0"])
    for t in range(T):
        assert torch.equal(v[f"letter_{t}"], _spelled(md, word, t))
        step = md.letter_velocities_[v[f"letter_{t}"], :2] * md.step_duration_s_
        mvn = dist.MultivariateNormal(v[f"x_{t}"] + step, md.process_cov_)
        expected = expected + mvn.log_prob(v[f"x_{t + 1}"])
    trace.compute_log_prob()
    got = sum(
        node["log_prob"]
        for name, node in trace.nodes.items()
        if node["type"] == "sample" and name != "sequences"
    )
    torch.testing.assert_close(got, expected, rtol=0.0, atol=1e-9)


def test_base_style_data_and_context_equal_the_dictionary_arguments(md):
    md, _ = md
    positions = torch.randn(T + 1, 2, generator=torch.Generator().manual_seed(0)).double()
    positions[2] = float("nan")
    with poutine.seed(rng_seed=5):
        a = poutine.trace(md.model).get_trace(T, token=1, positions=positions, n_samples=4)
    with poutine.seed(rng_seed=5):
        b = poutine.trace(md.model).get_trace(
            T, n_samples=4, data={"x": positions}, context={"token": 1}
        )
    for name, node in a.nodes.items():
        if node["type"] == "sample":
            assert torch.equal(node["value"], b.nodes[name]["value"]), name
            assert node["is_observed"] == b.nodes[name]["is_observed"], name
    assert a.nodes["x_3"]["is_observed"] and not a.nodes["x_2"]["is_observed"]
    # The returned positions broadcast the observed rows over the batch.
    x = a.nodes["_RETURN"]["value"]["x"]
    assert x.shape == (4, T + 1, 2)
    assert torch.equal(x[:, 3], positions[3].expand(4, 2))


@pytest.mark.statistical
@pytest.mark.parametrize("parallel", [False, True])
def test_predictive_draws_follow_the_model(md, parallel):
    md, _ = md
    n = 400
    pyro.set_rng_seed(11)
    s = Predictive(md.model, num_samples=n, parallel=parallel)(T, token=2)
    assert s["x_0"].shape == (n, 2) and s["letter_0"].shape == (n,)
    word = md.token_word_offsets_[2] + s["word"]
    assert (md.word_token_[word] == 2).all()
    resid = []
    for t in range(T):
        assert torch.equal(s[f"letter_{t}"], _spelled(md, word, t))
        torch.testing.assert_close(s[f"velocity_{t}"], md.letter_velocities_[s[f"letter_{t}"]])
        step = s[f"velocity_{t}"][:, :2] * md.step_duration_s_
        resid.append(s[f"x_{t + 1}"] - s[f"x_{t}"] - step)
    resid = torch.cat(resid)
    # 2400 residuals per axis ~ N(0, Sigma): the mean within 5 standard errors,
    # each variance within 5 standard errors (sqrt(2 / n) relative, Gaussian).
    d = torch.diagonal(md.process_cov_)
    assert (resid.mean(0).abs() < 5 * torch.sqrt(d / len(resid))).all()
    rel = resid.var(0) / d - 1.0
    assert (rel.abs() < 5 * (2.0 / len(resid)) ** 0.5).all(), rel
    # parallel=True also vectorises over the model's own plate.
    batched = Predictive(md.model, num_samples=5, parallel=parallel)(T, n_samples=3)
    assert batched["x_2"].shape == (5, 3, 2) and batched["letter_1"].shape == (5, 3)


def test_pyro_condition_on_token_and_word(md):
    md, _ = md
    data = {"j": torch.tensor(1), "word": torch.tensor(0), "x_0": torch.zeros(2).double()}
    conditioned = pyro.condition(md.model, data=data)
    with poutine.seed(rng_seed=2):
        out = conditioned(T)
    word = int(md.token_word_offsets_[1])
    assert int(out["j"]) == 1 and int(out["word"]) == word
    assert torch.equal(out["x"][0], torch.zeros(2).double())
    spelled = torch.stack([_spelled(md, torch.tensor(word), t) for t in range(T)])
    assert torch.equal(out["letters"], spelled)
    # Observing j by pyro.condition is the model's own token argument: an
    # observed site draws nothing, so the seeded rest of the trace is the same.
    with poutine.seed(rng_seed=2):
        a = pyro.condition(md.model, data={"j": torch.tensor(3)})(T)
    b = md.generate(T, seed=2, token=3)
    assert all(torch.equal(a[k], b[k]) for k in ("j", "word", "letters", "x"))


def test_get_dependencies_is_the_papers_graph(md):
    md, _ = md
    n = 3
    deps = get_dependencies(md.model, (n,))["prior_dependencies"]
    expected = {
        "j": {"j"},
        "word": {"word", "j"},
        "x_0": {"x_0", "j", "word"},
    }
    for t in range(n):
        expected[f"letter_{t}"] = {f"letter_{t}", "j", "word"}
        expected[f"x_{t + 1}"] = {f"x_{t + 1}", f"x_{t}", f"letter_{t}"}
    assert {k: set(v) for k, v in deps.items()} == expected


def test_filter_and_abnormality_run_on_the_velocity_letters(md):
    md, ds = md
    word = evasive_legs(ds)[0].velocity_word()
    assert torch.equal(md.encode(word), md.letters_.encode(word))
    a = md.abnormality(word, n_particles=50, seed=1)
    b = md.letters_.abnormality(word, n_particles=50, seed=1)
    assert torch.equal(a, b)
    with pytest.raises(ValueError, match="velocity word of shape"):
        md.abnormality(torch.zeros(5, 4))


def test_base_site_families_match_the_dictionary_draws(md):
    # The base's per-step stacking (GDBN.generate's helper) reads the same
    # seeded draws as the dictionary's own generate().
    from gdbn.base import sample_site_families

    md, _ = md
    fam = sample_site_families(md.model, T, seed=4, n_samples=5)
    out = md.generate(T, seed=4, n_samples=5)
    assert set(fam) == {"letter", "velocity", "x"}
    assert torch.equal(fam["letter"], out["letters"]) and torch.equal(fam["x"], out["x"])
    torch.testing.assert_close(fam["velocity"], md.letter_velocities_[out["letters"]])


@pytest.mark.statistical
def test_enumeration_marginalises_token_and_word(md):
    # Time runs under the base's pyro.markov, so the letters enumerate with
    # recycled dims: infer_discrete and TraceEnum_ELBO work on the model.
    from pyro.infer import TraceEnum_ELBO, config_enumerate, infer_discrete

    md, _ = md
    n = 20
    model = config_enumerate(md.model, default="parallel")
    # MAP (temperature 0) token and word of seeded flights: a flown word's
    # positions identify it (fixed seeds; words differ by far more than the
    # per-step noise Sigma).
    for token, seed in ((1, 0), (2, 1), (3, 2)):
        truth = md.generate(n, seed=seed, token=token)
        decoded = infer_discrete(model, first_available_dim=-1, temperature=0)
        out = decoded(n, positions=truth["x"])
        assert int(out["j"]) == token and int(out["word"]) == int(truth["word"])
    # The enumerated evidence log p(x_{0:n}) equals the sum over every
    # (token, word) pair of the conditioned trace's joint density (exact up
    # to float64 rounding).
    truth = md.generate(n, seed=8, token=2)
    loss = TraceEnum_ELBO(max_plate_nesting=0).loss(
        model, lambda *a, **k: None, n, positions=truth["x"]
    )
    terms = []
    for j in range(md.n_tokens):
        for w in range(len(md.words_of(j))):
            data = {"j": torch.tensor(j), "word": torch.tensor(w)}
            tr = poutine.trace(poutine.condition(md.model, data=data)).get_trace(
                n, positions=truth["x"]
            )
            terms.append(tr.log_prob_sum())
    torch.testing.assert_close(
        torch.tensor(-loss, dtype=torch.float64), torch.logsumexp(torch.stack(terms), 0)
    )
