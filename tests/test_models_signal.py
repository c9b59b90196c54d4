"""Dictionary 3 (gdbn.models.signal): vocabulary, tables, Pyro model, detector."""

import inspect
import json
import math

import numpy as np
import pyro.distributions as dist
import pytest
import torch
from pyro import poutine
from scipy import stats

from gdbn._checks import NotFittedError
from gdbn.bundle import read_bundle, write_bundle
from gdbn.datasets.generate import generate_dataset
from gdbn.datasets.storage import load_dataset
from gdbn.divergences import diagnostic_message
from gdbn.models.signal import (
    KIND_NAMES,
    SignalDictionary,
    SignalGDBN,
    calibrate_threshold,
    signal_features,
    transition_kinds,
)
from gdbn.state import SCHEMA
from gdbn.testing import check_gdbn, transition_goodness_of_fit

ALPHA = 1e-3  # level of every goodness-of-fit test: a correct model fails 1 in 1000 seeds


@pytest.fixture(scope="session")
def train_dataset(tmp_path_factory):
    path = tmp_path_factory.mktemp("signal_train") / "d"
    generate_dataset(path, missions=40, regions=10, jammers=3, seed=101, workers=1, progress=False)
    return load_dataset(path)


@pytest.fixture(scope="session")
def heldout_dataset(tmp_path_factory):
    path = tmp_path_factory.mktemp("signal_heldout") / "d"
    generate_dataset(path, missions=12, regions=10, jammers=3, seed=202, workers=1, progress=False)
    return load_dataset(path)


@pytest.fixture(scope="session")
def fitted(train_dataset):
    return SignalDictionary(random_state=0).fit_dataset(train_dataset)


def _streams(dataset, n=None):
    out = []
    for md in dataset.iter_missions(columns=["sinr_db", "jammed"]):
        for h in (0, 1):
            s = md.steps[h]
            out.append(np.stack([s["sinr_db"], s["jammed"].astype(np.float64)], axis=-1))
        if n is not None and len(out) >= n:
            break
    return out


def _jammed_stream(dataset):
    # An H0 stream of the held-out data, which crosses jammers.
    return next(s for s in _streams(dataset) if s[:, 1].any())


# ----------------------------------------------------------------- features


def test_signal_features_follow_the_dataset_convention():
    z = signal_features([30.0, 31.5, 29.0])
    np.testing.assert_array_equal(z, [[30.0, 0.0], [31.5, 1.5], [29.0, -2.5]])
    with pytest.raises(ValueError, match=r"sinr_db must have shape \(T,\)"):
        signal_features(np.zeros((3, 2)))


def test_transition_kinds_pair_consecutive_indicators():
    jammed = [0, 0, 1, 1, 0, 1, 1]
    first = [1, 0, 0, 0, 0, 1, 0]
    # A stream starts in its own state: (J_0, J_0), never in a transition.
    np.testing.assert_array_equal(transition_kinds(jammed, first), [0, 0, 1, 2, 3, 2, 2])
    assert KIND_NAMES == ("nominal", "entry", "jammed", "exit")


# --------------------------------------------------------------- vocabulary


def test_vocabulary_partitions_nominal_and_jamming_letters(fitted):
    g = fitted.gdbn_
    kinds = g.letter_kinds_.numpy()
    mu = g.letter_means_.numpy()
    caps = (12, 3, 8, 3)
    for k, cap in enumerate(caps):
        assert 1 <= (kinds == k).sum() <= cap
    # Letters are stored kind by kind, and J_t is read off the kind.
    assert np.all(np.diff(kinds) >= 0)
    np.testing.assert_array_equal(g.letter_jammed_.numpy(), np.isin(kinds, (1, 2)))
    upsilon_0, upsilon_1 = g.upsilon_
    assert set(upsilon_0.tolist()) | set(upsilon_1.tolist()) == set(range(g.n_letters_))
    # Physical sanity (nominal SINR ~27-43 dB, jammed ~-16..6 dB, 1 dB noise):
    # the kinds' letters sit where the channel puts them.
    assert (mu[kinds == 0, 0] > 20).all() and (np.abs(mu[kinds == 0, 1]) < 5).all()
    assert (mu[kinds == 2, 0] < 10).all() and (np.abs(mu[kinds == 2, 1]) < 5).all()
    assert (mu[kinds == 1, 1] < -20).all()  # entry: the SINR drops by ~40 dB
    assert (mu[kinds == 3, 1] > 20).all()  # exit: it comes back


def test_tables_are_stochastic_and_respect_their_structure(fitted):
    g = fitted.gdbn_
    one = torch.ones((), dtype=torch.float64)
    J = g.letter_jammed_.long()
    for j in (0, 1):
        assert torch.allclose(g.letter_tables_[j].sum(-1), one)
        assert torch.allclose(g.letter_initial_[j].sum(-1), one)
        # P_j never emits a letter of the other indicator, smoothing included.
        assert (g.letter_tables_[j][:, J != j] == 0).all()
    assert torch.allclose(g.jammer_transition_.sum(-1), one)
    kinds = g.letter_kinds_
    # From a nominal letter no exit letter is reachable, from a jammed one no
    # nominal letter (the kind (J_{t-1}, J_t) of the next letter is forced).
    P = g.table_.probs_
    assert (P[kinds == 0][:, kinds == 3] == 0).all()
    assert (P[kinds == 2][:, kinds == 0] == 0).all()
    # The letter-level table is P(J_t | J_{t-1}) P_{J_t}(S_t | S_{t-1}).
    K = g.n_letters_
    expected = (
        g.jammer_transition_[J[:, None], J[None, :]]
        * g.letter_tables_[J[None, :], torch.arange(K)[:, None], torch.arange(K)[None, :]]
    )
    assert torch.allclose(P, expected, atol=1e-15)
    # About one jammer entry per few hundred steps of nominal flight (three
    # 100 m crossings on a ~2.9 km tour): far from 0 and far from 1.
    assert 1e-4 < float(g.jammer_transition_[0, 1]) < 1e-2
    assert 1e-3 < float(g.jammer_transition_[1, 0]) < 0.1


# ---------------------------------------------------------------- Pyro model


@pytest.mark.parametrize("n_samples", [None, 7])
def test_model_sites_and_shapes(fitted, n_samples):
    T, K = 12, fitted.n_letters_
    batch = () if n_samples is None else (n_samples,)
    with poutine.seed(rng_seed=0):
        trace = poutine.trace(fitted.model).get_trace(T, n_samples=n_samples)
    jammed = fitted.gdbn_.letter_jammed_
    for t in range(T):
        for name, shape in (
            (f"J_{t}", batch),
            (f"letter_{t}", batch),
            (f"x_{t}", batch + (2,)),
            (f"z_{t}", batch + (2,)),
        ):
            site = trace.nodes[name]
            assert site["type"] == "sample" and tuple(site["value"].shape) == shape, name
        J, letter = trace.nodes[f"J_{t}"]["value"], trace.nodes[f"letter_{t}"]["value"]
        assert not J.dtype.is_floating_point and ((J == 0) | (J == 1)).all()
        assert ((letter >= 0) & (letter < K)).all()
        # The letter carries its jammer indicator.
        assert torch.equal(jammed[letter].long(), J)


def test_model_site_densities_are_the_fitted_levels(fitted):
    g = fitted.gdbn_
    T = 30
    with poutine.seed(rng_seed=3):
        trace = poutine.trace(fitted.model).get_trace(T, n_samples=50)
    trace.compute_log_prob()
    prev_J = prev_letter = prev_x = None
    for t in range(T):
        J = trace.nodes[f"J_{t}"]["value"]
        letter = trace.nodes[f"letter_{t}"]["value"]
        x = trace.nodes[f"x_{t}"]["value"]
        if t == 0:
            want_J = torch.log(g.jammer_initial_[J])
            want_letter = torch.log(g.letter_initial_[J, letter])
            want_x = dist.MultivariateNormal(g.letter_means_[letter], g.initial_cov_).log_prob(x)
            composite = torch.log(g.table_.initial_probs_[letter])
        else:
            want_J = torch.log(g.jammer_transition_[prev_J, J])
            want_letter = torch.log(g.letter_tables_[J, prev_letter, letter])
            want_x = dist.MultivariateNormal(prev_x + g.drift_[letter], g.process_cov_).log_prob(x)
            composite = torch.log(g.table_.probs_[prev_letter, letter])
        got = {k: trace.nodes[f"{k}_{t}"]["log_prob"] for k in ("J", "letter", "x")}
        assert torch.allclose(got["J"], want_J)
        assert torch.allclose(got["letter"], want_letter)
        assert torch.allclose(got["x"], want_x)
        # Summing out J (a function of the letter) gives the GDBN's letter chain.
        assert torch.allclose(got["J"] + got["letter"], composite, atol=1e-12)
        want_z = dist.MultivariateNormal(x, g.observation_cov_).log_prob(
            trace.nodes[f"z_{t}"]["value"]
        )
        assert torch.allclose(trace.nodes[f"z_{t}"]["log_prob"], want_z)
        prev_J, prev_letter, prev_x = J, letter, x


def test_model_conditions_on_observations(fitted):
    sinr = np.array([35.0, 34.0, np.nan, 33.0, -5.0, -6.0])
    trace = poutine.trace(fitted.model).get_trace(6, observations=sinr)
    z = signal_features(sinr)
    for t in range(6):
        site = trace.nodes[f"z_{t}"]
        # A NaN sample makes its own step and the next difference missing.
        if t in (2, 3):
            assert not site["is_observed"]
        else:
            assert site["is_observed"]
            np.testing.assert_array_equal(site["value"].numpy(), z[t])
    with pytest.raises(ValueError, match=r"observations must have shape \(6,\) or \(6, 2\)"):
        fitted.model(6, observations=np.zeros(5))


def _pearson(observed, expected, min_expected=5.0):
    # Pearson chi-square over table rows, pooling small cells within a row.
    statistic, dof = 0.0, 0
    for o, e in zip(observed, expected, strict=True):
        big = e >= min_expected
        cells_o = np.append(o[big], o[~big].sum())
        cells_e = np.append(e[big], e[~big].sum())
        keep = cells_e > 0
        assert (cells_o[~keep] == 0).all(), "a transition the table forbids"
        if keep.sum() < 2:
            continue
        statistic += float(((cells_o[keep] - cells_e[keep]) ** 2 / cells_e[keep]).sum())
        dof += int(keep.sum()) - 1
    return statistic, dof, float(stats.chi2.sf(statistic, dof))


@pytest.mark.statistical
def test_generated_samples_fit_the_tables(fitted):
    g = fitted.gdbn_
    K = g.n_letters_
    sample = fitted.generate(80, seed=0, n_samples=500)
    J, letters = sample["J"], sample["letter"]
    assert J.shape == letters.shape == (500, 80) and sample["z"].shape == (500, 80, 2)
    prev_J, nxt_J = J[:, :-1].reshape(-1), J[:, 1:].reshape(-1)
    obs_J = torch.zeros(2, 2, dtype=torch.float64).index_put_(
        (prev_J, nxt_J), torch.ones(len(prev_J), dtype=torch.float64), accumulate=True
    )
    exp_J = obs_J.sum(-1, keepdim=True) * g.jammer_transition_
    _, _, p_J = _pearson(obs_J.numpy(), exp_J.numpy())
    # Letters given (J_t, S_{t-1}): rows of letter_tables_[J_t].
    prev, nxt = letters[:, :-1].reshape(-1), letters[:, 1:].reshape(-1)
    row = nxt_J * K + prev
    obs = torch.zeros(2 * K, K, dtype=torch.float64).index_put_(
        (row, nxt), torch.ones(len(row), dtype=torch.float64), accumulate=True
    )
    exp = obs.sum(-1, keepdim=True) * g.letter_tables_.reshape(2 * K, K)
    _, dof, p_letters = _pearson(obs.numpy(), exp.numpy())
    # The GDBN component's own check on the same letters (its composite table).
    _, _, p_composite = transition_goodness_of_fit(g, letters)
    assert dof > 50
    assert min(p_J, p_letters, p_composite) > ALPHA, (p_J, p_letters, p_composite)
    assert int(J.sum()) > 0  # the jamming hypothesis was exercised


@pytest.mark.statistical
def test_check_gdbn_passes(train_dataset):
    seqs = _streams(train_dataset, n=12)
    crossing = next(s for s in seqs if s[:, 1].any())
    start = max(0, int(np.flatnonzero(crossing[:, 1])[0]) - 100)
    report = check_gdbn(
        lambda: SignalGDBN(random_state=0),
        seqs,
        observations=crossing[start : start + 300],
        n_steps=40,
        n_samples=200,
        n_particles=100,
        alpha=ALPHA,
    )
    assert "goodness_of_fit" in report["checks"] and len(report["checks"]) == 12


# ------------------------------------------------------------ state, errors


def test_fit_is_deterministic(train_dataset, fitted):
    twin = SignalDictionary(random_state=0).fit_dataset(train_dataset)
    a, ca = fitted.state_dict()
    b, cb = twin.state_dict()
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    assert ca == cb


def test_state_dict_round_trip_through_a_bundle(fitted, heldout_dataset, tmp_path):
    arrays, config = fitted.state_dict()
    write_bundle(tmp_path / "b", "SignalDictionary", arrays, config)
    arrays2, manifest = read_bundle(tmp_path / "b", "SignalDictionary")
    copy = SignalDictionary.from_state_dict(arrays2, manifest["meta"])
    assert copy.threshold_ == fitted.threshold_
    g, h = fitted.gdbn_, copy.gdbn_
    for name in (
        "letter_means_",
        "letter_covs_",
        "letter_tables_",
        "letter_initial_",
        "jammer_transition_",
        "drift_",
        "process_cov_",
        "observation_cov_",
        "initial_cov_",
    ):
        assert torch.equal(getattr(g, name), getattr(h, name)), name
    assert torch.equal(g.table_.probs_, h.table_.probs_)
    sinr = _jammed_stream(heldout_dataset)[:, 0]
    a, b = fitted.score(sinr), copy.score(sinr)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    assert torch.equal(fitted.generate(20, seed=4)["z"], copy.generate(20, seed=4)["z"])


def test_errors_name_the_parameter(train_dataset):
    with pytest.raises(NotFittedError):
        SignalDictionary().detector()
    with pytest.raises(ValueError, match="mission_ids must be missions of the dataset"):
        SignalDictionary().fit_dataset(train_dataset, mission_ids=[0, 10_000])
    with pytest.raises(ValueError, match="false_alarm_per_km must be in"):
        SignalDictionary(false_alarm_per_km=0.0).fit_dataset(train_dataset)
    with pytest.raises(ValueError, match=r"sequences\[0\] must have shape \(T, 2\)"):
        SignalGDBN().fit([np.zeros(10)])
    nominal_only = [np.stack([30 + np.arange(50.0) % 3, np.zeros(50)], -1)]
    with pytest.raises(ValueError, match="every kind.*entry=0"):
        SignalGDBN().fit(nominal_only)


# ------------------------------------------------------------------ detector


def test_diagnostic_message_is_the_frameworks(fitted):
    g = fitted.gdbn_
    z = torch.tensor([[35.0, 0.3], [-6.0, -40.0], [30.0, 38.0], [-8.0, 0.5]], dtype=torch.float64)
    lam = fitted.diagnostic_message(z)
    want = diagnostic_message(
        z, g.observation_cov_, g.letter_means_, g.letter_covs_, n=3.0, jitter=1e-9
    )
    assert torch.allclose(lam, want, rtol=1e-9, atol=1e-12)
    mjpf = g.make_filter(n_particles=10)
    assert torch.allclose(lam[1], mjpf.diagnostic_message(z[1]), rtol=1e-9, atol=1e-12)
    # The jammed observation's message sits on jamming letters.
    assert float(lam[1][g.letter_kinds_ == 1].sum()) > 0.99
    assert float(lam[3][g.letter_kinds_ == 2].sum()) > 0.99


def test_detector_is_the_exact_letter_filter(fitted, heldout_dataset):
    # Exact answer: the letter level is a discrete HMM with the letter
    # Gaussians as emissions; pyro's DiscreteHMM.filter gives the posterior
    # of the last letter. Pyro's first emission follows one transition, so
    # step 0 uses the identity.
    g = fitted.gdbn_
    stream = _jammed_stream(heldout_dataset)
    entry = int(np.flatnonzero(stream[:, 1])[0])
    sinr = stream[entry - 40 : entry + 5, 0]
    det = fitted.detector()
    for v in sinr:
        info = det.step(v)
    K, T = g.n_letters_, len(sinr)
    logP = torch.log(g.table_.probs_)
    trans = torch.cat(
        [torch.log(torch.eye(K, dtype=torch.float64))[None], logP.expand(T - 1, K, K)]
    )
    hmm = dist.DiscreteHMM(
        torch.log(g.table_.initial_probs_),
        trans,
        dist.MultivariateNormal(g.letter_means_, g.letter_covs_),
    )
    posterior = hmm.filter(torch.from_numpy(signal_features(sinr))).probs
    assert math.isclose(info.p_jammed, float(posterior[g.letter_jammed_].sum()), abs_tol=1e-9)
    np.testing.assert_allclose(det.letter_probs, (posterior @ g.table_.probs_).numpy(), atol=1e-9)
    assert info.p_jammed > 0.999 and info.detected


def test_abnormality_is_eq18_of_the_mjpf(fitted):
    # A_t^sig = sum_i h_{t-1}(i) symKL(P_0(.|i), lambda_t), written as the MJPF
    # writes its KL abnormality (clamped log P_0, exact log lambda).
    g = fitted.gdbn_
    sinr = [35.0, 35.5, 34.8, -6.0]
    det = fitted.detector()
    h = g.table_.initial_probs_
    P0 = g.letter_tables_[0]
    logP0 = torch.log(P0.clamp_min(1e-12))
    prev = None
    for i, v in enumerate(sinr):
        z = torch.tensor([v, 0.0 if prev is None else v - prev], dtype=torch.float64)
        lam = fitted.diagnostic_message(z)
        rows, log_rows = (
            (g.letter_initial_[0][None], torch.log(g.letter_initial_[0].clamp_min(1e-12))[None])
            if i == 0
            else (P0, logP0)
        )
        weights = torch.ones(1, dtype=torch.float64) if i == 0 else h
        want = weights @ ((rows - lam) * (log_rows - torch.log(lam))).sum(-1)
        info = det.step(v)
        assert math.isclose(info.abnormality, float(want), rel_tol=1e-8), i
        like = dist.MultivariateNormal(g.letter_means_, g.letter_covs_).log_prob(z).exp()
        prior = g.table_.initial_probs_ if i == 0 else h @ g.table_.probs_
        h = prior * like / (prior * like).sum()
        prev = v
    assert info.abnormality > fitted.threshold_  # the jammed sample is abnormal


def test_step_block_and_score_agree_and_skip_dropouts(fitted, heldout_dataset):
    full = _jammed_stream(heldout_dataset)
    start = max(0, int(np.flatnonzero(full[:, 1])[0]) - 700)
    stream = full[start : start + 1500, 0].copy()
    entry = int(np.flatnonzero(full[start : start + 1500, 1])[0])
    dropped = [10, 11, 300, entry + 3, 1499]
    stream[dropped[:3]] = np.nan
    stream[dropped[3]] = np.inf
    stream[dropped[4]] = -np.inf
    det = fitted.detector()
    one = [det.step(v) for v in stream]
    assert det.n_missing == len(dropped) and det.n_steps == len(stream)
    det2 = fitted.detector()
    parts = [det2.step_block(stream[a : a + 97]) for a in range(0, len(stream), 97)]
    block = type(parts[0])(*(np.concatenate(f) for f in zip(*parts, strict=True)))
    batch = fitted.score(np.stack([stream, stream]))
    assert det2.n_missing == len(dropped)
    a = np.array([i.abnormality for i in one])
    for other in (block.abnormality, batch.abnormality[1]):
        np.testing.assert_allclose(other, a, rtol=1e-9, atol=1e-9)
    np.testing.assert_array_equal(block.detected, [i.detected for i in one])
    np.testing.assert_array_equal(batch.onset[0], [i.onset for i in one])
    np.testing.assert_array_equal(block.missing, np.isin(np.arange(len(stream)), dropped))
    # Dropouts are skipped, not propagated: every valid step stays finite,
    # and a dropout inside the disk does not interrupt the detection.
    assert np.isnan(a[dropped]).all() and np.isfinite(np.delete(a, dropped)).all()
    assert np.isfinite(block.p_jammed).all()
    assert block.detected[entry + 1 : entry + 20].all()
    det.reset()
    assert det.n_missing == 0 and det.n_steps == 0


def test_calibrate_threshold_bounds_the_rate():
    # Independent Exp(1) scores with k = 1: the onset rate at level c is
    # exactly e^-c (1 - e^-c) per step (an upcrossing), so the calibrated
    # threshold can be checked against the truth. 1 km = 1000 steps.
    rng = np.random.default_rng(0)
    steps_per_km = 1000
    for km, method in ((400.0, "empirical"), (40.0, "tail")):
        a = rng.exponential(size=(10, int(km * steps_per_km / 10)))
        out = calibrate_threshold(a, 1, 0.05, km)
        assert out["method"] == method
        c = out["threshold"]
        rate = steps_per_km * math.exp(-c) * (1 - math.exp(-c))
        # Upper 90% bounds make the true rate at most the target (in 9 of 10
        # seeds; seed 0 is fixed), and not absurdly below it.
        assert 0.05 / 5 < rate <= 0.05, (method, rate, out)
        assert out["onsets_at_threshold"] <= 0.05 * km


@pytest.mark.statistical
def test_detection_on_heldout_missions(fitted, heldout_dataset):
    report = fitted.evaluate(heldout_dataset)
    # Done-when: AUC >= 0.99 on the H1 legs (per-step A_sig against the true
    # jammed label; see SignalDictionary.evaluate). In this data the jammed
    # SINR (-16..6 dB) and the nominal one (27..43 dB) do not overlap, so the
    # AUC is 1 up to a handful of steps.
    assert report["auc_h1_legs"] >= 0.99 and report["auc_h1_legs_p_jammed"] >= 0.99
    assert report["jammed_steps_h1_legs"] > 1000
    # Persistence 2: a crossing is detected at its second jammed step.
    assert report["missed_crossings"] == 0 and report["crossings"] >= 20
    assert report["delay_max_steps"] <= 2
    # ~36 km of held-out jammer-free (H1) flight; the calibrated rate bound
    # is 0.05 / km (~1.8 expected at most); 6 would be a 3-sigma excess.
    assert report["jammer_free_km"] > 25
    assert report["false_detections"] <= 6
    cal = fitted.calibration_
    assert cal["n_streams"] >= 8 and cal["method"] in ("empirical", "tail")
    assert math.isfinite(fitted.threshold_)


def test_auc_is_sklearns_roc_auc_with_missing_scores_lowest():
    from gdbn.models.signal.evaluation import auc

    rng = np.random.default_rng(0)
    for trial in range(20):
        n = int(rng.integers(20, 400))
        # Rounded scores make ties; NaN / inf are missing steps (ranked lowest).
        score = np.round(rng.normal(size=n), 1)
        label = rng.random(n) < rng.uniform(0.1, 0.9)
        score[rng.random(n) < 0.1] = np.nan
        score[rng.random(n) < 0.02] = np.inf
        # The Mann-Whitney statistic with average ranks (the former hand-written
        # _auc): U / (n1 n0), missing scores at -inf.
        ranked = np.where(np.isfinite(score), score, -np.inf)
        u = stats.mannwhitneyu(ranked[label], ranked[~label]).statistic
        want = u / (label.sum() * (~label).sum())
        # Rounding only: both sum the same ranks in a different order.
        assert abs(auc(score, label) - want) < 1e-12, trial
    assert math.isnan(auc(np.arange(5.0), np.ones(5, dtype=bool)))


def test_state_dict_follows_the_one_convention(fitted):
    # The names of gdbn.state's convention (issue 11, item 2; this replaces the
    # pin of the former "signal_dictionary" format): the dictionary's config
    # holds its kind, schema, params, fitted scalars and the letter level's
    # config as part "gdbn"; that GDBN's own parts are its transition table
    # and the four kinds' growing neural gases, each under its prefix.
    arrays, config = fitted.state_dict()
    assert sorted(config) == ["fitted", "kind", "params", "parts", "schema"]
    assert config["kind"] == "SignalDictionary" and config["schema"] == SCHEMA
    assert sorted(config["fitted"]) == sorted(
        [
            "sinr_noise_db",
            "step_m",
            "threshold",
            "calibration",
            "train_missions",
            "calibration_missions",
            "reference",
        ]
    )
    init = inspect.signature(SignalDictionary.__init__).parameters
    assert sorted(config["params"]) == sorted(k for k in init if k != "self")
    assert sorted(config["parts"]) == ["gdbn"]
    inner = config["parts"]["gdbn"]
    assert inner["kind"] == "SignalGDBN" and inner["schema"] == SCHEMA
    assert sorted(inner["parts"]) == ["table", "vocabularies", "vocabulary"]
    assert inner["parts"]["vocabulary"] is None
    assert inner["parts"]["table"]["kind"] == "TransitionTable"
    assert [c["kind"] for c in inner["parts"]["vocabularies"]] == ["GrowingNeuralGas"] * 4
    assert all(k.startswith("gdbn.") for k in arrays)
    own = sorted(k[len("gdbn.") :] for k in arrays if k.count(".") == 1)
    assert own == sorted(
        [
            "letter_means",
            "letter_covs",
            "letter_counts",
            "letter_kinds",
            "transition_counts",
            "initial_counts",
            "jammer_counts",
            "jammer_initial_counts",
            "drift",
            "transition_matrix",
            "process_cov",
            "observation_matrix",
            "observation_cov",
            "initial_cov",
        ]
    )
    assert "gdbn.table.probs" in arrays
    assert all(f"gdbn.vocabularies.{k}.nodes" in arrays for k in range(4))


def test_state_dict_round_trip_reproduces_outputs(fitted, heldout_dataset):
    arrays, config = fitted.state_dict()
    text = json.dumps(config, allow_nan=False)  # strict JSON: no NaN, no infinity
    copy = SignalDictionary.from_state_dict(arrays, json.loads(text))
    assert copy.get_params() == fitted.get_params()
    again, config2 = copy.state_dict()
    assert config2 == json.loads(text)
    assert again.keys() == arrays.keys()
    for k in arrays:
        assert again[k].dtype == arrays[k].dtype and torch.equal(again[k], arrays[k]), k
    g, h = fitted.gdbn_, copy.gdbn_
    for name in (
        "letter_tables_",
        "letter_initial_",
        "jammer_transition_",
        "jammer_initial_",
        "letter_jammed_",
        "initial_cov_",
    ):
        assert torch.equal(getattr(g, name), getattr(h, name)), name
    assert torch.equal(g.table_.jump_probs_, h.table_.jump_probs_)
    sinr = _jammed_stream(heldout_dataset)[:, 0]
    feats = signal_features(sinr)
    for a, b in zip(g.vocabularies_, h.vocabularies_, strict=True):
        np.testing.assert_array_equal(a.predict(feats), b.predict(feats))
    for x, y in zip(fitted.score(sinr), copy.score(sinr), strict=True):
        np.testing.assert_array_equal(x, y)
    a = fitted.detector(seed=1).step_block(sinr[:80])
    b = copy.detector(seed=1).step_block(sinr[:80])
    np.testing.assert_array_equal(np.asarray(a.abnormality), np.asarray(b.abnormality))
    ga, gb = fitted.generate(15, seed=2, n_samples=3), copy.generate(15, seed=2, n_samples=3)
    assert ga.keys() == gb.keys() and all(torch.equal(ga[k], gb[k]) for k in ga)
    assert torch.equal(
        fitted.abnormality(sinr[:60], n_particles=64, seed=3),
        copy.abnormality(sinr[:60], n_particles=64, seed=3),
    )


def test_from_state_dict_refuses_the_former_format_and_names_what_is_missing(fitted):
    arrays, config = fitted.state_dict()
    g = fitted.gdbn_
    # The layout saved before the one convention: flat arrays, no schema.
    old_arrays = {
        name: getattr(g, f"{name}_")
        for name in (
            "letter_means",
            "letter_covs",
            "letter_counts",
            "letter_kinds",
            "transition_counts",
            "initial_counts",
            "jammer_counts",
            "jammer_initial_counts",
            "drift",
            "process_cov",
            "observation_cov",
        )
    }
    old_arrays["threshold"] = torch.tensor([fitted.threshold_], dtype=torch.float64)
    old_config = {"kind": "signal_dictionary", "params": config["params"]}
    with pytest.raises(
        ValueError,
        match=r"config\['kind'\] must be 'SignalDictionary' to rebuild a SignalDictionary; "
        r"got 'signal_dictionary'",
    ):
        SignalDictionary.from_state_dict(old_arrays, old_config)
    with pytest.raises(ValueError, match=r"config\['schema'\] must be 1.*got 99"):
        SignalDictionary.from_state_dict(arrays, {**config, "schema": 99})
    fitted_part = {k: v for k, v in config["fitted"].items() if k != "threshold"}
    with pytest.raises(ValueError, match=r"missing fitted \['threshold'\]"):
        SignalDictionary.from_state_dict(arrays, {**config, "fitted": fitted_part})
    with pytest.raises(ValueError, match=r"to rebuild a SignalGDBN; missing \['jammer_counts'\]"):
        SignalDictionary.from_state_dict(
            {k: v for k, v in arrays.items() if k != "gdbn.jammer_counts"}, config
        )
    with pytest.raises(ValueError, match=r"GrowingNeuralGas; missing \['nodes'\]"):
        SignalDictionary.from_state_dict(
            {k: v for k, v in arrays.items() if k != "gdbn.vocabularies.2.nodes"}, config
        )
    inner = config["parts"]["gdbn"]
    no_vocab = {**inner, "parts": {k: v for k, v in inner["parts"].items() if k != "vocabularies"}}
    with pytest.raises(ValueError, match=r"config\['parts'\]\['vocabularies'\] must list the 4"):
        SignalDictionary.from_state_dict(arrays, {**config, "parts": {"gdbn": no_vocab}})
    with pytest.raises(NotFittedError):
        SignalDictionary().state_dict()


def test_signal_gdbn_round_trip_on_its_own(train_dataset):
    # The letter level fitted directly (SignalGDBN.fit), restored through its
    # own from_state_dict: its table and four vocabularies come back through
    # theirs, the smoothed tables are rebuilt from the counts bit for bit.
    seqs = _streams(train_dataset, n=8)
    g = SignalGDBN(random_state=0).fit(seqs)
    arrays, config = g.state_dict()
    h = SignalGDBN.from_state_dict(arrays, json.loads(json.dumps(config, allow_nan=False)))
    assert config["kind"] == "SignalGDBN" and config["schema"] == SCHEMA
    for name in (
        "letter_tables_",
        "letter_initial_",
        "jammer_transition_",
        "jammer_initial_",
        "letter_kinds_",
        "letter_jammed_",
        "transition_counts_",
        "observation_cov_",
    ):
        assert torch.equal(getattr(g, name), getattr(h, name)), name
    for name in ("probs_", "initial_probs_", "counts_", "initial_counts_", "jump_probs_"):
        assert torch.equal(getattr(g.table_, name), getattr(h.table_, name)), name
    crossing = next(s for s in seqs if s[:, 1].any())[:120]
    assert torch.equal(
        g.diagnostic_message(signal_features(crossing[:, 0])),
        h.diagnostic_message(signal_features(crossing[:, 0])),
    )
    assert torch.equal(
        g.abnormality(crossing, n_particles=50, seed=0),
        h.abnormality(crossing, n_particles=50, seed=0),
    )
    ga, gb = g.generate(12, seed=5), h.generate(12, seed=5)
    assert ga.keys() == gb.keys() and all(torch.equal(ga[k], gb[k]) for k in ga)
