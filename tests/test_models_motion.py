"""Dictionary 2 (gdbn.models.motion): tokens, words, the Pyro model, transfer and execution."""

from __future__ import annotations

import copy
import json
import math

import numpy as np
import pytest
import torch
from pyro import poutine
from scipy import stats

from gdbn._checks import NotFittedError
from gdbn.bundle import read_bundle, write_bundle
from gdbn.datasets.generate import generate_dataset
from gdbn.datasets.storage import load_dataset
from gdbn.models.motion import (
    CandidatePaths,
    MotionDictionary,
    MotionLetters,
    evasive_legs,
    path_risk,
)
from gdbn.state import SCHEMA
from gdbn.testing import check_gdbn

TRAIN_SEED, HELD_OUT_SEED = 2024, 9090  # disjoint mission seeds


@pytest.fixture(scope="session")
def motion_datasets(tmp_path_factory):
    root = tmp_path_factory.mktemp("motion")
    train = generate_dataset(
        root / "train", missions=40, regions=10, jammers=3, seed=TRAIN_SEED, workers=1
    )
    held = generate_dataset(
        root / "held", missions=20, regions=10, jammers=3, seed=HELD_OUT_SEED, workers=1
    )
    return load_dataset(train), load_dataset(held)


@pytest.fixture(scope="module")
def fitted(motion_datasets):
    return MotionDictionary(random_state=0).fit_dataset(motion_datasets[0])


@pytest.fixture(scope="module")
def held_legs(motion_datasets):
    return evasive_legs(motion_datasets[1])


# ------------------------------------------------------------------ fitting


def test_fit_tables(fitted, motion_datasets):
    md = fitted
    tokens = md.tokens
    assert tokens[0] == (0.0, 0.0) and tokens[1:] == sorted(tokens[1:])
    # The default generator draws radius 50 m and powers {0.2, 0.5, 1.0} W.
    assert {r for r, _ in tokens[1:]} == {50.0} and len(tokens) == 4
    legs = evasive_legs(motion_datasets[0])
    counts = md.token_counts_.numpy()
    assert counts[1:].sum() == len(legs) == md.n_legs_["evasive"]
    for t, key in enumerate(tokens[1:], start=1):
        assert counts[t] == sum((leg.radius_m[0], leg.power_w[0]) == key for leg in legs)
    steps = motion_datasets[0].steps(columns=["mission_id", "leg"], hypothesis=1, as_pandas=True)
    n_legs = steps.groupby(["mission_id", "leg"]).ngroups
    assert counts.sum() == n_legs
    torch.testing.assert_close(md.token_probs_.sum(), torch.tensor(1.0, dtype=torch.float64))
    torch.testing.assert_close(md.word_probs_.sum(-1), torch.ones(md.n_tokens, dtype=torch.float64))
    # Words are grouped by token, the nominal word first.
    assert md.word_token_[0] == 0 and (torch.diff(md.word_token_) >= 0).all()
    for t in range(md.n_tokens):
        words = md.words_of(t)
        assert (md.word_token_[words] == t).all()
        w = md.word_weights_[words]
        torch.testing.assert_close(md.word_probs_[t, : len(words)], w / w.sum())
    # Each single-jammer leg is represented by exactly one word.
    assert md.word_weights_[1:].sum() == md.n_legs_["words_from"]
    # Memory is bounded by the offset grid, whatever the number of legs.
    n_bins = math.ceil(2.4 / md.offset_bin) + 1  # q is clipped to [-1.2, 1.2]
    assert md.n_words <= 1 + (md.n_tokens - 1) * n_bins * md.words_per_bin
    assert md.n_letters <= md.max_letters and md.letter_velocities_.shape == (md.n_letters, 3)
    assert (md.letter_velocities_[:, 2] == 0).all()
    nominal = md.letter_velocities_[md.nominal_letter_]
    assert nominal[0] > 9.5 and abs(nominal[1]) < 0.5  # straight along the leg at 10 m/s


def test_word_profiles_clear_the_unit_disk(fitted):
    # In the jammer frame the disk is the unit disk: every demonstrated word
    # passes above it, with the expert's 1 m margin (0.02 radii at r = 50 m).
    grid = fitted.grid_
    H = fitted.word_heights_[1:]
    inside = grid.abs() < 1.0
    circle = torch.sqrt(1.0 - grid[inside] ** 2)
    assert (H[:, inside] >= circle + 0.01).all()
    assert torch.isfinite(H).all() and torch.isnan(fitted.word_heights_[0]).all()
    # Flown through the attractor in its own jammer frame, a word stays outside.
    word = int(fitted.words_of(1)[0])
    run = fitted.execute(word)
    radius = fitted.tokens[1][0]
    assert run.positions[: int(run.n_steps) + 1].norm(dim=-1).min() > radius


def test_leg_frame_matches_the_missions_table(motion_datasets):
    ds = motion_datasets[0]
    m = ds.missions(columns=["mission_id", "jammers_x", "jammers_y"]).to_pylist()
    jammers = {row["mission_id"]: np.stack([row["jammers_x"], row["jammers_y"]], -1) for row in m}
    legs = evasive_legs(ds)
    assert legs
    for leg in legs:
        np.testing.assert_allclose(
            leg.jammer_xy, jammers[leg.mission_id][list(leg.jammers)], atol=1e-9
        )
        assert leg.length_m >= leg.straight_length_m - 1e-9


def test_fit_is_deterministic_and_respects_mission_ids(fitted, motion_datasets):
    again = MotionDictionary(random_state=0).fit_dataset(motion_datasets[0])
    a, _ = fitted.state_dict()
    b, _ = again.state_dict()
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(torch.nan_to_num(a[k]), torch.nan_to_num(b[k])), k
    half = MotionDictionary().fit_dataset(motion_datasets[0], mission_ids=range(20))
    assert half.n_legs_["evasive"] == len(evasive_legs(motion_datasets[0], range(20)))
    assert half.n_legs_["evasive"] < fitted.n_legs_["evasive"]


def test_not_fitted_and_parameter_errors(fitted, motion_datasets):
    with pytest.raises(NotFittedError):
        MotionDictionary().candidate_paths(1, [0, 0], [1, 0], [0.5, 0])
    with pytest.raises(ValueError, match="scales"):
        MotionDictionary(scales=(0.5,)).fit_dataset(motion_datasets[0])
    with pytest.raises(ValueError, match=r"token must lie in \[0, 4\); got 7"):
        fitted.candidate_paths(7, [0, 0], [100, 0], [50, 0])
    with pytest.raises(ValueError, match="leg_start_xy must be 2 finite"):
        fitted.candidate_paths(1, [0, np.nan], [100, 0], [50, 0])
    with pytest.raises(ValueError, match="radius_m"):
        fitted.nearest_token(-1.0, 0.5)
    with pytest.raises(
        ValueError, match=r"config\['kind'\] must be 'MotionDictionary'.*got 'plan'"
    ):
        MotionDictionary.from_state_dict({}, {"kind": "plan"})


def test_nearest_token(fitted):
    for t, (r, p) in enumerate(fitted.tokens[1:], start=1):
        assert fitted.nearest_token(r, p) == t
    assert fitted.nearest_token(60.0, 0.45) == fitted.tokens.index((50.0, 0.5))
    assert fitted.nearest_token(50.0, 100.0) == fitted.tokens.index((50.0, 1.0))


# ------------------------------------------------------------------ Pyro model


@pytest.mark.parametrize("n_samples", [None, 6])
def test_model_sites_and_shapes(fitted, n_samples):
    T = 8
    trace = poutine.trace(fitted.model).get_trace(T, n_samples=n_samples)
    batch = () if n_samples is None else (n_samples,)
    expected = {"j": batch, "word": batch}
    expected.update({f"letter_{t}": batch for t in range(T)})
    expected.update({f"velocity_{t}": batch + (3,) for t in range(T)})
    expected.update({f"x_{t}": batch + (2,) for t in range(T + 1)})
    sites = {
        name: node
        for name, node in trace.nodes.items()
        if node["type"] == "sample" and name != "sequences"  # the base's plate
    }
    assert sorted(sites) == sorted(expected)
    for name, shape in expected.items():
        assert tuple(sites[name]["value"].shape) == shape, name
    j = sites["j"]["value"]
    assert not j.dtype.is_floating_point and ((0 <= j) & (j < fitted.n_tokens)).all()
    letter = sites["letter_0"]["value"]
    assert ((0 <= letter) & (letter < fitted.n_letters)).all()
    assert sites["velocity_0"]["is_observed"]  # deterministic site
    trace.compute_log_prob()  # every site has a finite density at its value
    for name, node in sites.items():
        assert torch.isfinite(node["log_prob"]).all(), name


def test_model_conditioning(fitted):
    out = fitted.generate(5, seed=1, n_samples=30, token=2)
    assert (out["j"] == 2).all()
    assert (fitted.word_token_[out["word"]] == 2).all()
    positions = torch.zeros(6, 2, dtype=torch.float64)
    positions[3] = float("nan")
    trace = poutine.trace(fitted.model).get_trace(5, token=0, positions=positions)
    assert trace.nodes["x_0"]["is_observed"] and not trace.nodes["x_3"]["is_observed"]
    assert torch.equal(trace.nodes["x_2"]["value"], positions[2])
    with pytest.raises(ValueError, match=r"positions must have shape \(6, 2\)"):
        fitted.model(5, positions=torch.zeros(5, 2))


@pytest.mark.statistical
def test_model_samples_match_the_fitted_tables(fitted):
    # Pearson chi-square at alpha = 1e-3 per test (fixed seeds: a correct
    # model fails one of the 1 + n_tokens tests with probability < 0.5%).
    n = 4000
    out = fitted.generate(3, seed=0, n_samples=n)
    freq = torch.bincount(out["j"], minlength=fitted.n_tokens).double()
    _, p = stats.chisquare(freq.numpy(), (n * fitted.token_probs_).numpy())
    assert p > 1e-3
    for t in range(fitted.n_tokens):
        words = fitted.words_of(t)
        probs = fitted.word_probs_[t, : len(words)].numpy()
        got = fitted.generate(3, seed=10 + t, n_samples=n, token=t)
        counts = np.bincount((got["word"] - words[0]).numpy(), minlength=len(words))
        if len(words) > 1:
            big = probs * n >= 5  # pool rare cells (chi-square validity)
            obs = np.append(counts[big], counts[~big].sum())
            exp = np.append(probs[big] * n, probs[~big].sum() * n)
            keep = exp > 0
            _, p = stats.chisquare(obs[keep], exp[keep])
            assert p > 1e-3, t
        else:
            assert counts[0] == n
    # Letters are the word's own (nominal after its end), positions follow eq. (14).
    T = 60
    out = fitted.generate(T, seed=5, n_samples=500, token=1)
    spelled = fitted.word_letters_[out["word"], :T]
    length = fitted.word_lengths_[out["word"]]
    t = torch.arange(T)
    expected = torch.where(t < length[:, None], spelled, fitted.nominal_letter_)
    assert torch.equal(out["letters"], expected)
    step = fitted.letter_velocities_[out["letters"], :2] * fitted.step_duration_s_
    resid = (out["x"][:, 1:] - out["x"][:, :-1] - step).reshape(-1, 2)
    Sigma = fitted.process_cov_
    # 30000 residuals: the mean and every covariance element within 5 standard
    # errors (Gaussian: var(S_ij) = (S_ii S_jj + S_ij^2) / n). A relative
    # tolerance cannot work for a near-zero off-diagonal element.
    n_res = resid.shape[0]
    se = torch.sqrt(torch.diagonal(Sigma) / n_res)
    assert (resid.mean(0).abs() < 5 * se).all()
    d = torch.diagonal(Sigma)
    se_cov = torch.sqrt((d[:, None] * d[None, :] + Sigma**2) / n_res)
    assert ((torch.cov(resid.T) - Sigma).abs() < 5 * se_cov).all(), (torch.cov(resid.T), Sigma)


@pytest.mark.statistical
def test_check_gdbn_passes_for_the_letters(held_legs):
    # check_gdbn's goodness-of-fit test has level 1e-3; the seed is fixed.
    words = [leg.velocity_word() for leg in held_legs[:16]]
    report = check_gdbn(
        lambda: MotionLetters(max_letters=10, random_state=0),
        words,
        n_steps=30,
        n_samples=150,
        n_particles=100,
    )
    assert len(report["checks"]) == 12 and report["p_value"] > 1e-3


# ------------------------------------------------------------------ state


def test_state_round_trip_through_a_bundle(fitted, held_legs, tmp_path):
    arrays, config = fitted.state_dict()
    write_bundle(tmp_path / "b", "test-motion", arrays, config)
    loaded, manifest = read_bundle(tmp_path / "b", "test-motion")
    twin = MotionDictionary.from_state_dict(loaded, manifest["meta"])
    leg = held_legs[0]
    token = twin.nearest_token(leg.radius_m[0], leg.power_w[0])
    a = fitted.candidate_paths(token, leg.start_xy, leg.end_xy, leg.jammer_xy[0])
    b = twin.candidate_paths(token, leg.start_xy, leg.end_xy, leg.jammer_xy[0])
    assert all(torch.equal(x, y) for x, y in zip(a, b, strict=True))
    ga, gb = fitted.generate(12, seed=4, n_samples=7), twin.generate(12, seed=4, n_samples=7)
    assert all(torch.equal(ga[k], gb[k]) for k in ga)
    word = leg.velocity_word()
    assert torch.equal(fitted.letters_.encode(word), twin.letters_.encode(word))
    ra = fitted.letters_.abnormality(word, n_particles=50, seed=1)
    rb = twin.letters_.abnormality(word, n_particles=50, seed=1)
    assert torch.equal(ra, rb)
    ea, eb = fitted.execute(a.paths[:2]), twin.execute(b.paths[:2])
    assert all(torch.equal(x, y) for x, y in zip(ea, eb, strict=True))


def _same_arrays(a, b):
    assert a.keys() == b.keys()
    for k in a:
        assert a[k].dtype == b[k].dtype and a[k].shape == b[k].shape, k
        # equal_nan: word_offset is NaN for the nominal word.
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=0, equal_nan=True, msg=k)


def test_state_dict_follows_the_convention_and_round_trips(fitted, held_legs):
    arrays, config = fitted.state_dict()
    assert config["kind"] == "MotionDictionary" and config["schema"] == SCHEMA
    letters = config["parts"]["letters"]
    assert letters["kind"] == "MotionLetters" and letters["schema"] == SCHEMA
    assert letters["parts"]["vocabulary"]["kind"] == "GrowingNeuralGas"
    assert letters["parts"]["table"]["kind"] == "TransitionTable"
    assert "letters.vocabulary.nodes" in arrays and "letters.table.probs" in arrays
    text = json.dumps(config, allow_nan=False)  # strict JSON, as the bundle stores it
    twin = MotionDictionary.from_state_dict(arrays, json.loads(text))
    _same_arrays(arrays, twin.state_dict()[0])
    assert twin.get_params() == {**fitted.get_params(), "scales": list(fitted.scales)}
    # The base levels are bound from the restored letters, as after fitting.
    assert twin.table_ is twin.letters_.table_ and twin.vocabulary_ is twin.letters_.vocabulary_
    for name in ("drift_", "observation_cov_", "initial_cov_", "letter_means_"):
        assert torch.equal(getattr(fitted, name), getattr(twin, name)), name
    leg = next(lg for lg in held_legs if len(lg.jammers) > 1)
    args = (leg.start_xy, leg.end_xy, leg.jammer_xy, leg.radius_m, leg.power_w)
    assert torch.equal(fitted.plan_leg(*args), twin.plan_leg(*args))
    word = leg.velocity_word()
    assert torch.equal(fitted.encode(word), twin.encode(word))
    ra = fitted.abnormality(word, n_particles=50, seed=2)
    assert torch.equal(ra, twin.abnormality(word, n_particles=50, seed=2))
    ga, gb = fitted.generate(9, seed=5, token=1), twin.generate(9, seed=5, token=1)
    assert all(torch.equal(ga[k], gb[k]) for k in ga)
    # The vocabulary's adaptation state is restored too: partial_fit continues alike.
    more = fitted.letters_.letter_features(word).numpy()
    a = copy.deepcopy(fitted.letters_.vocabulary_).partial_fit(more)
    b = twin.letters_.vocabulary_.partial_fit(more)
    np.testing.assert_array_equal(a.nodes_, b.nodes_)


def test_state_dict_refuses_old_and_broken_states_clearly(fitted):
    arrays, config = fitted.state_dict()
    old = {"kind": "motion-dictionary", "schema": 1, "params": config["params"]}
    with pytest.raises(
        ValueError,
        match=r"config\['kind'\] must be 'MotionDictionary' to rebuild a MotionDictionary; "
        r"got 'motion-dictionary'",
    ):
        MotionDictionary.from_state_dict(arrays, old)
    with pytest.raises(ValueError, match=r"config\['schema'\] must be 1.*got 2"):
        MotionDictionary.from_state_dict(arrays, {**config, "schema": 2})
    no_letters = {**config, "parts": {}}
    with pytest.raises(ValueError, match=r"parts \['letters'\].*parts \[\]"):
        MotionDictionary.from_state_dict(arrays, no_letters)
    fitted_less = {**config, "fitted": {k: v for k, v in config["fitted"].items() if k != "step_m"}}
    with pytest.raises(ValueError, match=r"missing fitted \['step_m'\]"):
        MotionDictionary.from_state_dict(arrays, fitted_less)
    with pytest.raises(ValueError, match=r"missing \['grid'\]"):
        MotionDictionary.from_state_dict({k: v for k, v in arrays.items() if k != "grid"}, config)
    short = {**arrays, "word_heights": arrays["word_heights"][:, 1:]}
    with pytest.raises(ValueError, match=r"arrays\['word_heights'\] must have shape"):
        MotionDictionary.from_state_dict(short, config)
    with pytest.raises(ValueError, match=r"arrays must hold .*MotionLetters"):
        MotionDictionary.from_state_dict(
            {k: v for k, v in arrays.items() if k != "letters.drift"}, config
        )
    with pytest.raises(NotFittedError):
        MotionDictionary().state_dict()


def test_world_bundle_of_the_old_motion_format_is_refused_clearly(motion_datasets, tmp_path):
    from gdbn.bundle import BundleError
    from gdbn.models.world import WorldModel

    path = WorldModel.fit(motion_datasets[0].path, random_state=0).save(tmp_path / "m")
    manifest = json.loads((path / "manifest.json").read_text())
    motion = manifest["meta"]["dictionaries"]["motion"]
    # The layout before the convention: kind "motion-dictionary", no parts.
    manifest["meta"]["dictionaries"]["motion"] = {
        "schema": 1,
        "kind": "motion-dictionary",
        "params": motion["params"],
        "letters": {"max_letters": 16},
    }
    (path / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(
        BundleError,
        match=r"the motion dictionary cannot be rebuilt: config\['kind'\] must be "
        r"'MotionDictionary' to rebuild a MotionDictionary; got 'motion-dictionary'",
    ):
        WorldModel.load(path)


# ------------------------------------------------------------------ transfer


def test_candidate_paths_shapes_and_geometry(fitted, held_legs):
    leg = next(lg for lg in held_legs if len(lg.jammers) == 1)
    token = fitted.nearest_token(leg.radius_m[0], leg.power_w[0])
    r = fitted.tokens[token][0]
    cand = fitted.candidate_paths(token, leg.start_xy, leg.end_xy, leg.jammer_xy[0], n_max=24)
    assert isinstance(cand, CandidatePaths)
    n, P, _ = cand.paths.shape
    assert 1 <= n <= 24 and P >= 2
    assert set(cand.side.tolist()) == {1.0, -1.0}  # both mirror orientations
    assert set(cand.scale.tolist()) == set(fitted.scales)
    assert (fitted.word_token_[cand.word] == token).all()
    torch.testing.assert_close(cand.paths[:, 0], torch.as_tensor(leg.start_xy).expand(n, 2))
    torch.testing.assert_close(cand.paths[:, -1], torch.as_tensor(leg.end_xy).expand(n, 2))
    seg = torch.linalg.vector_norm(torch.diff(cand.paths, dim=1), dim=-1)
    torch.testing.assert_close(seg.sum(-1), cand.lengths_m)
    assert (seg <= 2.0 + 1e-9).all()  # spacing_m
    # Every candidate clears the disk it was built for, scaled by its scale
    # (the word keeps the expert's clearance; resampling cuts < 1 cm).
    assert (cand.clearance_m >= cand.scale * r).all()
    straight = fitted.candidate_paths(0, leg.start_xy, leg.end_xy, leg.jammer_xy[0])
    assert straight.paths.shape[0] == 1 and straight.word.tolist() == [0]
    torch.testing.assert_close(
        straight.lengths_m[0], torch.tensor(leg.straight_length_m, dtype=torch.float64)
    )
    with_nominal = fitted.candidate_paths(
        token, leg.start_xy, leg.end_xy, leg.jammer_xy[0], n_max=24, include_nominal=True
    )
    assert with_nominal.word[0] == 0 and with_nominal.paths.shape[0] <= 24


def test_candidate_paths_mid_leg_at_the_disk_boundary(fitted, held_legs):
    # The gated UAV learns of a jammer when it crosses its disk's boundary.
    # From there, one mirror leaves the disk at once and never re-enters.
    leg = next(lg for lg in held_legs if len(lg.jammers) == 1)
    token = fitted.nearest_token(leg.radius_m[0], leg.power_w[0])
    r = float(leg.radius_m[0])
    a, b, c = leg.start_xy, leg.end_xy, leg.jammer_xy[0]
    u = (b - a) / np.linalg.norm(b - a)
    t = (c - a) @ u
    off = np.sqrt((c - a) @ (c - a) - t * t)
    entry = a + (t - np.sqrt(r * r - off * off) - 0.5) * u  # on the straight leg, 0.5 m short
    entry = entry + 1.0 * u  # now just inside the disk
    cand = fitted.candidate_paths(token, a, b, np.stack([c, c]), from_xy=entry)
    torch.testing.assert_close(cand.paths[:, 0], torch.as_tensor(entry).expand(len(cand.word), 2))
    risk = path_risk(cand.paths, c[None], None, r, resolution_m=0.0)
    assert float(risk.exposure_m.min()) < 3.0  # metres still inside before leaving
    best = int(torch.argmin(risk.exposure_m + 1e-3 * cand.lengths_m))
    assert cand.clearance_m[best] > r


def test_path_risk_exact_cases():
    path = torch.stack([torch.linspace(-100, 100, 401), torch.zeros(401)], -1).double()
    on = path_risk(path, torch.tensor([[0.0, 0.0]]), radius_m=50.0, resolution_m=0.0)
    assert abs(float(on.exposure_m) - 100.0) <= 0.5 and float(on.p_enter) == 1.0
    off = path_risk(path, torch.tensor([[0.0, 60.0]]), radius_m=50.0, resolution_m=0.0)
    assert float(off.exposure_m) == 0.0 and float(off.p_enter) == 0.0
    # Half the mass on each: the expectation is linear in the weights.
    both = path_risk(path[None], torch.tensor([[0.0, 0.0], [0.0, 60.0]]), torch.tensor([3.0, 1.0]))
    assert abs(float(both.exposure_m[0]) - 75.0) <= 0.5 and float(both.p_enter[0]) == 0.75
    # Merging particles in 2 m cells changes the exposure by under a metre here.
    rng = np.random.default_rng(0)
    cloud = rng.normal([0.0, 30.0], 5.0, size=(1000, 2))
    exact = path_risk(path, cloud, resolution_m=0.0)
    merged = path_risk(path, cloud, resolution_m=2.0)
    assert abs(float(exact.exposure_m) - float(merged.exposure_m)) < 1.0
    assert abs(float(exact.p_enter) - float(merged.p_enter)) < 0.02


# ------------------------------------------------------------------ execution


def test_execute_follows_eq14_and_arrives(fitted):
    wp = torch.tensor([[0.0, 0.0], [30.0, 0.0], [30.0, 30.0], [60.0, 60.0]], dtype=torch.float64)
    run = fitted.execute(wp)
    n = int(run.n_steps)
    pos = run.positions[: n + 1]
    torch.testing.assert_close(pos[-1], wp[-1])
    steps = torch.linalg.vector_norm(torch.diff(pos, dim=0), dim=-1)
    assert (steps <= fitted.step_m_ + 1e-9).all() and (steps[:-1] > fitted.step_m_ - 1e-9).all()
    # eq. (14): the flown step is alpha * l^v * dt.
    flown = torch.diff(pos, dim=0)
    torch.testing.assert_close(flown, fitted.alpha * run.commands[:n, :2] * fitted.step_duration_s_)
    torch.testing.assert_close(run.velocity_letters[:n], fitted.alpha * run.commands[:n])
    assert (run.velocity_letters[:, 2] == 0).all()
    # Pure pursuit cuts a corner by less than its lookahead (two steps).
    corner = torch.linalg.vector_norm(pos - wp[1], dim=-1).min()
    assert corner <= 2 * fitted.step_m_


@pytest.mark.statistical
def test_execute_closed_loop_does_not_accumulate_noise(fitted):
    # 0.3 m process noise per step over a 400 m path with waypoints 100 m
    # apart: open loop the lateral error would grow like 0.3 * sqrt(400) = 6 m;
    # pure pursuit on the filtered 0.5 m position fixes keeps it at a fraction
    # of a metre (bound 2 m, several times the largest excursion over seeds).
    wp = torch.stack([torch.linspace(0, 400, 5), torch.zeros(5)], -1).double()
    run = fitted.execute(wp, process_std_m=0.3, observation_std_m=0.5, seed=3)
    n = int(run.n_steps)
    lateral = run.positions[: n + 1, 1].abs()
    assert float(lateral.max()) < 2.0
    assert float(lateral[n // 2 :].mean()) < 2.0 * float(lateral[: n // 2].mean()) + 0.2
    # Arrival: the last step lands the estimate on the end; the flown position
    # is off by that step's noise only.
    assert n < 420 and torch.linalg.vector_norm(run.estimates[n] - wp[-1]) < 1.0


def test_heldout_reconstruction_stays_outside_the_disks(fitted, held_legs):
    # Done-when: every held-out evasive leg, reconstructed from the dictionary
    # (word chosen from its jammer's token, transformed to the leg, executed
    # through the attractor), keeps the horizontal distance to each of its
    # jammers above the radius at every executed point.
    assert len(held_legs) >= 20
    plans = [
        fitted.plan_leg(lg.start_xy, lg.end_xy, lg.jammer_xy, lg.radius_m, lg.power_w)
        for lg in held_legs
    ]
    run = fitted.execute(plans)
    overhead = []
    for i, lg in enumerate(held_legs):
        pos = run.positions[i, : int(run.n_steps[i]) + 1].numpy()
        d = np.hypot(*(pos[:, None, :] - lg.jammer_xy[None]).transpose(2, 0, 1))
        assert (d > lg.radius_m).all(), (lg.mission_id, lg.leg)
        np.testing.assert_allclose(pos[-1], lg.end_xy, atol=1e-6)
        length = np.hypot(*np.diff(pos, axis=0).T).sum()
        overhead.append(length / lg.length_m - 1.0)
    # Measured with 40 training missions: mean ~0.3%, max ~3-10% (multi-jammer
    # legs and jammers next to a leg end); the bounds leave room for seeds.
    assert np.mean(overhead) < 0.02 and np.max(overhead) < 0.15
