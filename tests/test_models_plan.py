"""Tests of Dictionary 1, the plan dictionary (gdbn.models.plan)."""

import json
import math
import pathlib

import numpy as np
import pyro
import pytest
import torch
from pyro import poutine
from scipy import stats

from gdbn._checks import NotFittedError
from gdbn.datasets.generate import generate_dataset
from gdbn.datasets.storage import load_dataset
from gdbn.datasets.tour import distance_matrix, tour_cost
from gdbn.divergences import diagnostic_message, symmetric_kl_categorical
from gdbn.models.plan import (
    FEATURE_NAMES,
    PlanDictionary,
    PlanGDBN,
    edge_features,
    expert_plans,
    two_opt_neighbours,
)
from gdbn.testing import check_gdbn, transition_goodness_of_fit


@pytest.fixture(scope="session")
def plan_datasets(tmp_path_factory):
    root = tmp_path_factory.mktemp("plan_data")
    # Disjoint seeds: the held-out missions were never seen in training.
    train = generate_dataset(
        root / "train", missions=60, regions=10, jammers=3, seed=11, workers=1, progress=False
    )
    test = generate_dataset(
        root / "test", missions=20, regions=10, jammers=3, seed=12, workers=1, progress=False
    )
    return load_dataset(train), load_dataset(test)


@pytest.fixture(scope="session")
def fitted(plan_datasets):
    return PlanDictionary(random_state=0).fit_dataset(plan_datasets[0])


@pytest.fixture(scope="session")
def held_out(plan_datasets):
    return expert_plans(plan_datasets[1])


def _random_orders(rng, n_nodes, n):
    return np.stack([np.r_[0, rng.permutation(np.arange(1, n_nodes))] for _ in range(n)])


def _lengths(points, orders):
    D = distance_matrix(points)
    o = np.asarray(orders)
    return D[o, np.roll(o, -1, axis=1)].sum(1)


# ----------------------------------------------------------------- features


def test_edge_features_by_hand():
    # Start at the origin, targets on a 10 m square; nearest-neighbour scale
    # = 10 m for every node. Tour 0 -> 1 -> 2 -> 3 -> 0 and a crossing one.
    points = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]])
    f = edge_features(points, [[0, 1, 2, 3], [0, 2, 1, 3]])
    assert f.features.shape == (2, 4, len(FEATURE_NAMES)) and f.cost.shape == (2, 4)
    assert f.scale_m == pytest.approx(10.0)
    good, crossing = f.features.numpy()
    # Leg 0 -> 1: rank 0 of {1 (10 m), 2 (14.1 m), 3 (10 m)} (ties are not
    # "cheaper"), no detour, length 1, turn 45 deg from the centroid direction.
    np.testing.assert_allclose(good[0], [0.0, 0.0, 1.0, 0.25], atol=1e-12)
    # Leg 1 -> 2 turns left by 90 degrees: turn = 0.5 (units of pi).
    np.testing.assert_allclose(good[1], [0.0, 0.0, 1.0, 0.5], atol=1e-12)
    # Last leg returns to the start: one option, rank 0, no detour.
    np.testing.assert_allclose(good[3], [0.0, 0.0, 1.0, 0.5], atol=1e-12)
    # 0 -> 2 is the dearest of three (rank 2 / (3 - 1) = 1), detour log(sqrt 2).
    np.testing.assert_allclose(crossing[0, :3], [1.0, 0.5 * math.log(2.0), math.sqrt(2.0)])
    np.testing.assert_allclose(f.cost.numpy(), f.features[..., 2].numpy())


def test_edge_extra_cost_enters_every_cost_feature():
    points = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]])
    extra = np.zeros((4, 4))
    extra[0, 1] = extra[1, 0] = 100.0  # metres-equivalent on the leg 0-1
    base = edge_features(points, [0, 1, 2, 3])
    jam = edge_features(points, [0, 1, 2, 3], edge_extra_cost=extra)
    assert jam.scale_m == base.scale_m  # the scale is geometric
    assert float(jam.cost[0, 0]) == pytest.approx(11.0)  # (10 + 100) / 10
    assert float(jam.features[0, 0, 0]) == 1.0  # now the dearest option
    assert float(jam.features[0, 0, 1]) == pytest.approx(math.log(110.0 / 10.0))
    with pytest.raises(ValueError, match=r"edge_extra_cost must have shape \(4, 4\)"):
        edge_features(points, [0, 1, 2, 3], edge_extra_cost=np.zeros((3, 3)))
    with pytest.raises(ValueError, match="edge_extra_cost must be finite and non-negative"):
        edge_features(points, [0, 1, 2, 3], edge_extra_cost=-extra)


@pytest.mark.parametrize(
    ("orders", "message"),
    [
        ([[1, 0, 2, 3]], "orders must start at node 0"),
        ([[0, 1, 1, 3]], r"orders must be permutations of range\(4\); row 0"),
        ([[0, 1, 2]], r"orders must have shape \(n_candidates, 4\)"),
        ([[0.0, 1.0, 2.0, 3.0]], "orders must hold integer node ids"),
    ],
)
def test_orders_are_validated(orders, message):
    points = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]])
    with pytest.raises((ValueError, TypeError), match=message):
        edge_features(points, orders)


def test_two_opt_neighbours():
    order = torch.arange(7)
    nb = two_opt_neighbours(order)
    # Reversals of positions i..j, 1 <= i < j <= 6: C(6, 2) = 15, all distinct.
    assert nb.shape == (15, 7)
    assert (nb[:, 0] == 0).all() and (nb.sort(-1).values == order).all()
    kept = two_opt_neighbours(order, fixed=3)
    assert kept.shape == (6, 7) and (kept[:, :3] == order[:3]).all()
    both = two_opt_neighbours(order, relocations=True)
    assert both.shape[0] > nb.shape[0] and not (both == order).all(-1).any()
    assert torch.equal(
        two_opt_neighbours(order, k=5, seed=3), two_opt_neighbours(order, k=5, seed=3)
    )
    assert two_opt_neighbours(order, k=5).shape == (5, 7)


def test_plan_gdbn_letter_features_mark_dropped_nodes():
    rng = np.random.default_rng(0)
    tour = rng.uniform(0, 1000, size=(8, 2))
    g = PlanGDBN()
    full = g.letter_features(tour)
    assert full.shape == (8, 4) and torch.isfinite(full).all()
    dropped = tour.copy()
    dropped[4] = np.nan
    f = g.letter_features(dropped)
    # The legs into (3 -> 4) and out of (4 -> 5) the dropped node are missing.
    assert torch.isnan(f[3]).all() and torch.isnan(f[4]).all()
    assert torch.isfinite(f[[0, 1, 2, 5, 6, 7]]).all()


# ---------------------------------------------------------------- fitting


def test_fit_is_deterministic_and_round_trips(plan_datasets, fitted, held_out):
    twin = PlanDictionary(random_state=0).fit_dataset(plan_datasets[0])
    a, config = fitted.state_dict()
    b, config_b = twin.state_dict()
    assert a.keys() == b.keys() and config == config_b
    for key in a:
        assert torch.equal(a[key], b[key]), key  # bit for bit
    json.dumps(config)  # JSON-serialisable
    loaded = PlanDictionary.from_state_dict(a, json.loads(json.dumps(config)))
    points, order = held_out[0]
    W = np.concatenate([order[None], two_opt_neighbours(order).numpy()])
    assert torch.equal(loaded.abnormality(points, W), fitted.abnormality(points, W))
    assert torch.equal(
        loaded.sample_orders(points, 5, seed=1), fitted.sample_orders(points, 5, seed=1)
    )
    assert loaded.cost_weight_ == fitted.cost_weight_ > 0


def test_bundle_round_trip(fitted, held_out, tmp_path):
    from gdbn.bundle import read_bundle, write_bundle

    arrays, config = fitted.state_dict()
    write_bundle(tmp_path / "plan", "gdbn-test-plan", arrays, {"plan": config})
    loaded_arrays, manifest = read_bundle(tmp_path / "plan", "gdbn-test-plan")
    loaded = PlanDictionary.from_state_dict(loaded_arrays, manifest["meta"]["plan"])
    points, order = held_out[1]
    W = two_opt_neighbours(order, relocations=True)
    assert torch.equal(loaded.abnormality(points, W), fitted.abnormality(points, W))
    with pytest.raises(ValueError, match="arrays must hold"):
        PlanDictionary.from_state_dict({}, config)
    with pytest.raises(ValueError, match=r"config\['schema'\] must be 1 .*; got 99"):
        PlanDictionary.from_state_dict(arrays, {**config, "schema": 99})
    with pytest.raises(ValueError, match=r"config\['kind'\] must be 'PlanDictionary' .*'PlanGDBN'"):
        PlanDictionary.from_state_dict(arrays, {**config, "kind": "PlanGDBN"})
    short = {**arrays, "cost_mean": arrays["cost_mean"][:-1]}
    with pytest.raises(ValueError, match=r"arrays\['cost_mean'\] must have shape"):
        PlanDictionary.from_state_dict(short, config)


def test_state_dict_follows_the_convention(fitted, held_out):
    # gdbn.state: kind + schema, strict JSON, the table as its own part, and
    # a reloaded dictionary whose every seeded output equals the fitted one's.
    from gdbn.state import SCHEMA
    from gdbn.transitions import TransitionTable

    arrays, config = fitted.state_dict()
    assert config["kind"] == "PlanDictionary" and config["schema"] == SCHEMA
    text = json.dumps(config, allow_nan=False)  # strict JSON: no NaN, no infinity
    assert config["parts"]["table"]["kind"] == "TransitionTable"
    assert config["parts"]["vocabulary"] is None  # the prototypes are arrays of the GDBN
    assert {"cost_mean", "cost_var", "vocabulary_nodes", "table.probs"} <= arrays.keys()
    loaded = PlanDictionary.from_state_dict(
        {k: v.clone() for k, v in arrays.items()}, json.loads(text)
    )
    again, config_again = loaded.state_dict()
    assert config_again == json.loads(text) and again.keys() == arrays.keys()
    for key in arrays:
        assert torch.equal(again[key], arrays[key]) and again[key].dtype == arrays[key].dtype, key
    assert isinstance(loaded.table_, TransitionTable) and loaded.table_ is not fitted.table_
    assert loaded.reference_cost_ == fitted.reference_cost_
    assert loaded.calibration_ == fitted.calibration_ and loaded.n_missions_ == fitted.n_missions_
    points, order = held_out[2]
    W = two_opt_neighbours(order, relocations=True)
    for name, value in fitted.abnormality_terms(points, W).items():
        assert torch.equal(loaded.abnormality_terms(points, W)[name], value), name
    assert torch.equal(
        loaded.sample_orders(points, 6, seed=2, prefix=order[:3]),
        fitted.sample_orders(points, 6, seed=2, prefix=order[:3]),
    )
    a = fitted.select_plan(points, n_samples=8, max_rounds=1, seed=3)
    b = loaded.select_plan(points, n_samples=8, max_rounds=1, seed=3)
    assert torch.equal(a.order, b.order) and torch.equal(a.candidates, b.candidates)
    assert torch.equal(a.scores, b.scores) and a.abnormality == b.abnormality
    ga, gb = fitted.generate(8, seed=4, n_samples=3), loaded.generate(8, seed=4, n_samples=3)
    assert ga.keys() == gb.keys()
    for name in ga:
        assert torch.equal(torch.as_tensor(ga[name]), torch.as_tensor(gb[name])), name
    # The base's particle filter over the expert tour's legs.
    sequence = torch.as_tensor(np.asarray(points))[torch.as_tensor(order)].numpy()
    fa = fitted.filter(sequence, n_particles=50, seed=5)
    fb = loaded.filter(sequence, n_particles=50, seed=5)
    for name in ("abnormality", "letter_probs", "state_mean", "log_evidence"):
        assert torch.equal(getattr(fa, name), getattr(fb, name)), name


def test_plan_gdbn_round_trips_through_its_own_state_dict(held_out):
    # The generic face keeps the base's fields plus the stored prototypes.
    sequences = [np.asarray(points)[np.asarray(order)] for points, order in held_out]
    model = PlanGDBN(max_letters=6, random_state=0).fit(sequences)
    arrays, config = model.state_dict()
    assert config["kind"] == "PlanGDBN" and {"vocabulary_nodes", "feature_weights"} <= set(arrays)
    loaded = PlanGDBN.from_state_dict(arrays, json.loads(json.dumps(config, allow_nan=False)))
    assert torch.equal(loaded.encode(sequences[0]), model.encode(sequences[0]))
    fa = model.filter(sequences[1], n_particles=40, seed=7)
    fb = loaded.filter(sequences[1], n_particles=40, seed=7)
    assert torch.equal(fa.abnormality, fb.abnormality)
    assert torch.equal(fa.letter_probs, fb.letter_probs)
    with pytest.raises(ValueError, match=r"config\['kind'\] must be 'PlanDictionary'"):
        PlanDictionary.from_state_dict(arrays, config)


def test_bundle_from_before_the_convention_is_refused(fitted, tmp_path):
    # tests/data/plan_bundle_schema1 was written by the single-module
    # PlanDictionary (config {"schema": 1, "class": "PlanDictionary"}, no
    # "kind"): its layout is not the gdbn.state convention, so it is refused
    # with an error that names what was expected and what was found, directly
    # and through WorldModel.load.
    from gdbn.bundle import BundleError, read_bundle, write_bundle
    from gdbn.models.world import WORLD_MODEL_KIND, WorldModel

    root = pathlib.Path(__file__).parent / "data" / "plan_bundle_schema1"
    arrays, manifest = read_bundle(root, "gdbn-plan-dictionary")
    old = manifest["meta"]["plan"]
    assert "kind" not in old and old["class"] == "PlanDictionary"
    expected = r"config\['kind'\] must be 'PlanDictionary'.*class='PlanDictionary', schema=1"
    with pytest.raises(ValueError, match=expected):
        PlanDictionary.from_state_dict(arrays, old)
    # A world bundle whose plan part is the old one: the plan part is rebuilt
    # first, so its refusal is the load's error.
    meta = {
        "random_state": 0,
        "training": {},
        "dictionaries": {"plan": old, "motion": {}, "signal": {}},
    }
    path = write_bundle(
        tmp_path / "world", WORLD_MODEL_KIND, {f"plan.{k}": v for k, v in arrays.items()}, meta
    )
    with pytest.raises(BundleError, match="the plan dictionary cannot be rebuilt: " + expected):
        WorldModel.load(path)


def test_fit_uses_the_mission_subset(plan_datasets):
    ids = list(range(0, 60, 2))
    plan = PlanDictionary(random_state=0).fit_dataset(plan_datasets[0], mission_ids=ids)
    assert plan.n_missions_ == 30
    with pytest.raises(ValueError, match="mission_ids must be missions of the dataset"):
        PlanDictionary().fit_dataset(plan_datasets[0], mission_ids=[10_000])


def test_parameters_are_checked(plan_datasets):
    with pytest.raises(ValueError, match="cost_weight"):
        PlanDictionary(cost_weight="sometimes").fit_dataset(plan_datasets[0])
    with pytest.raises(ValueError, match="cost_divergence"):
        PlanDictionary(cost_divergence="sideways").fit_dataset(plan_datasets[0])
    with pytest.raises(NotFittedError):
        PlanDictionary().abnormality(np.zeros((3, 2)), [0, 1, 2])


def test_given_cost_weight_is_used(plan_datasets, held_out):
    plan = PlanDictionary(cost_weight=2.5).fit_dataset(plan_datasets[0])
    assert plan.cost_weight_ == 2.5 and plan.calibration_["method"] == "given"
    points, order = held_out[0]
    t = plan.abnormality_terms(points, order)
    total = t["letter"] + t["cost"] + 2.5 * t["cumulative_cost"]
    torch.testing.assert_close(t["total"], total)


@pytest.mark.statistical
def test_check_gdbn_passes(held_out):
    # check_gdbn's goodness-of-fit test has level 1e-3; the seed is fixed.
    sequences = [points[order] for points, order in held_out]
    report = check_gdbn(
        PlanGDBN(max_letters=8, random_state=0),
        sequences,
        n_steps=20,
        n_samples=150,
        n_particles=100,
    )
    assert "goodness_of_fit" in report["checks"] and report["p_value"] > 1e-3


# ------------------------------------------------------------ the Pyro model


@pytest.mark.parametrize("n_samples", [None, 4])
def test_model_sites_without_regions(fitted, n_samples):
    T = 6
    batch = () if n_samples is None else (n_samples,)
    trace = poutine.trace(fitted.model).get_trace(n_steps=T, n_samples=n_samples)
    z = torch.zeros(batch, dtype=torch.float64)
    for t in range(T):
        letter = trace.nodes[f"edge_letter_{t}"]["value"]
        cost = trace.nodes[f"cost_{t}"]["value"]
        cum = trace.nodes[f"cumulative_cost_{t}"]["value"]
        assert letter.shape == batch and cost.shape == batch and cum.shape == batch
        assert not letter.dtype.is_floating_point and (letter >= 0).all()
        assert (letter < fitted.n_letters_).all()
        z = z + cost
        torch.testing.assert_close(cum, z)  # eq. (12)
    assert "region_0" not in trace.nodes
    with pytest.raises(ValueError, match="n_steps must be given"):
        fitted.model()


@pytest.mark.parametrize("n_samples", [None, 3])
def test_model_sites_with_regions(fitted, held_out, n_samples):
    points, _ = held_out[1]
    M = len(points)
    batch = () if n_samples is None else (n_samples,)
    with poutine.seed(rng_seed=0):
        trace = poutine.trace(fitted.plan_model).get_trace(points, n_samples=n_samples)
    order = trace.nodes["_RETURN"]["value"]
    assert order.shape == batch + (M,)
    orders = order.reshape(-1, M)
    assert (orders.sort(-1).values == torch.arange(M)).all()  # permutations
    feats = edge_features(points, orders)
    for t in range(M):
        region = trace.nodes[f"region_{t}"]["value"].reshape(-1)
        assert trace.nodes[f"region_{t}"]["value"].shape == batch
        nxt = orders[:, (t + 1) % M]
        assert torch.equal(region, nxt)
        cost = trace.nodes[f"cost_{t}"]
        assert cost["is_observed"] and cost["value"].shape == batch
        # the observed cost is the chosen leg's cost (the features agree)
        torch.testing.assert_close(cost["value"].reshape(-1), feats.cost[:, t])
        assert trace.nodes[f"edge_letter_{t}"]["value"].shape == batch
    z = trace.nodes[f"cumulative_cost_{M - 1}"]["value"].reshape(-1)
    torch.testing.assert_close(z, feats.cost.sum(-1))


def test_prefix_is_kept(fitted, held_out):
    points, order = held_out[2]
    prefix = order[:4]
    samples = fitted.sample_orders(points, 20, seed=3, prefix=prefix)
    assert (samples[:, :4] == torch.as_tensor(prefix)).all()
    assert (samples.sort(-1).values == torch.arange(len(points))).all()
    trace = poutine.trace(fitted.plan_model).get_trace(points, n_samples=2, prefix=prefix)
    assert trace.nodes["region_0"]["is_observed"] and trace.nodes["edge_letter_2"]["is_observed"]
    assert not trace.nodes["region_3"]["is_observed"]
    with pytest.raises(ValueError, match="prefix must be distinct node ids"):
        fitted.sample_orders(points, 2, prefix=[1, 2])


def test_sampling_is_seeded_and_restores_the_rng(fitted, held_out):
    points, _ = held_out[3]
    torch.manual_seed(123)
    before = torch.rand(1)
    torch.manual_seed(123)
    a = fitted.sample_orders(points, 8, seed=5)
    after = torch.rand(1)
    assert torch.equal(before, after)
    assert torch.equal(a, fitted.sample_orders(points, 8, seed=5))
    greedy = fitted.sample_orders(points, 4, seed=5, temperature=0.0)
    assert (greedy.sort(-1).values == torch.arange(len(points))).all()


@pytest.mark.statistical
def test_model_samples_match_the_fitted_tables(fitted):
    # Letters: Pearson chi-square of the sampled transitions against the
    # fitted table; costs: Kolmogorov-Smirnov of the standardised costs
    # against N(0, 1). Both at level 1e-3 (a correct model fails one in a
    # thousand seeds); the seed is fixed.
    n, T = 400, 12
    with poutine.seed(rng_seed=7):
        trace = poutine.trace(fitted.model).get_trace(n_steps=T, n_samples=n)
    letters = torch.stack([trace.nodes[f"edge_letter_{t}"]["value"] for t in range(T)], -1)
    _, _, p_letters = transition_goodness_of_fit(fitted.gdbn_, letters)
    assert p_letters > 1e-3
    costs = torch.stack([trace.nodes[f"cost_{t}"]["value"] for t in range(T)], -1)
    standard = (costs - fitted.cost_mean_[letters]) / fitted.cost_var_[letters].sqrt()
    assert stats.kstest(standard.reshape(-1).numpy(), "norm").pvalue > 1e-3
    # With a region set the letters still follow the table.
    points = np.random.default_rng(0).uniform(0, 1000, size=(13, 2))
    with poutine.seed(rng_seed=8):
        trace = poutine.trace(fitted.plan_model).get_trace(points, n_samples=n)
    letters = torch.stack([trace.nodes[f"edge_letter_{t}"]["value"] for t in range(13)], -1)
    assert transition_goodness_of_fit(fitted.gdbn_, letters)[2] > 1e-3


# -------------------------------------------------------------- abnormality


def test_abnormality_pieces_match_the_framework(fitted, held_out):
    points, order = held_out[4]
    W = np.concatenate([order[None], _random_orders(np.random.default_rng(1), len(order), 7)])
    f = edge_features(points, W).features
    g = fitted.gdbn_
    lam = diagnostic_message(f, g.observation_cov_, g.letter_means_, g.letter_covs_, n=3.0)
    torch.testing.assert_close(fitted.diagnostic(f), lam, rtol=1e-9, atol=1e-12)
    t = fitted.abnormality_terms(points, W)
    torch.testing.assert_close(t["diagnostic"], lam, rtol=1e-9, atol=1e-12)
    expected = symmetric_kl_categorical(t["prediction"], t["diagnostic"])
    torch.testing.assert_close(t["letter_steps"], expected, rtol=1e-7, atol=1e-9)
    # the first prediction is the table's initial distribution, the next
    # ones the table applied to the filtered belief
    torch.testing.assert_close(t["prediction"][:, 0], g.table_.initial_probs_.expand(8, -1))
    belief = t["prediction"][:, 0] * t["diagnostic"][:, 0]
    belief = belief / belief.sum(-1, keepdim=True)
    torch.testing.assert_close(t["prediction"][:, 1], belief @ g.table_.probs_)
    torch.testing.assert_close(t["letter"], t["letter_steps"].sum(-1))
    later = fitted.abnormality_terms(points, W, from_step=3)
    torch.testing.assert_close(later["cost"], t["cost_steps"][:, 3:].sum(-1))
    assert t["total"].shape == (8,) and torch.equal(fitted.abnormality(points, W), t["total"])


@pytest.mark.statistical
def test_expert_tour_is_less_abnormal_than_random_permutations(fitted, held_out):
    # Acceptance: on held-out missions the expert's 2-opt tour is less
    # abnormal than at least 95% of random permutations of its regions. When
    # this was written every held-out mission had 100% (seeds 11/12); the
    # bound leaves room for an unlucky permutation or two per mission.
    # The letter and cost layers alone (without the cumulative-cost term)
    # pass the same bar: the learned GDBN, not only the tour length, tells
    # the expert from a random order.
    rng = np.random.default_rng(0)
    fractions, learned = [], []
    for points, order in held_out:
        W = np.concatenate([order[None], _random_orders(rng, len(order), 200)])
        t = fitted.abnormality_terms(points, W)
        fractions.append(float((t["total"][1:] > t["total"][0]).double().mean()))
        alone = t["letter"] + t["cost"]
        learned.append(float((alone[1:] > alone[0]).double().mean()))
    assert min(fractions) >= 0.95, fractions
    assert min(learned) >= 0.95, learned


@pytest.mark.statistical
def test_abnormality_ranks_candidates_by_length(fitted, held_out):
    # Lower abnormality must mean a shorter tour: Spearman between A and the
    # length over random permutations, the expert's 2-opt neighbours and
    # model samples (0.99+ when written, bound 0.9), and the argmin of A over
    # the expert's tour, its neighbours and samples within 2% of the expert on
    # average (1.000-1.001 when written).
    rng = np.random.default_rng(1)
    rho, ratio = [], []
    for k, (points, order) in enumerate(held_out):
        nb = two_opt_neighbours(order).numpy()
        samples = fitted.sample_orders(points, 16, seed=k).numpy()
        cands = np.concatenate([_random_orders(rng, len(order), 30), nb, samples])
        a = fitted.abnormality(points, cands).numpy()
        rho.append(stats.spearmanr(a, _lengths(points, cands)).statistic)
        pool = np.concatenate([order[None], nb, samples])
        best = pool[int(fitted.abnormality(points, pool).argmin())]
        ratio.append(
            tour_cost(best, distance_matrix(points)) / tour_cost(order, distance_matrix(points))
        )
    assert np.mean(rho) > 0.9 and min(rho) > 0.8, rho
    assert np.mean(ratio) < 1.02 and max(ratio) < 1.1, ratio


def test_extra_cost_makes_a_leg_abnormal(fitted, held_out):
    points, order = held_out[5]
    M = len(order)
    a, b = int(order[2]), int(order[3])
    extra = np.zeros((M, M))
    extra[a, b] = extra[b, a] = 500.0  # a suspected jammer on the expert's leg a-b
    plain = fitted.abnormality(points, order)
    jammed = fitted.abnormality(points, order, edge_extra_cost=extra)
    scale = edge_features(points, order).scale_m
    assert float(jammed - plain) > fitted.cost_weight_ * 500.0 / scale * 0.99
    choice = fitted.select_plan(
        points, current=order, n_samples=16, edge_extra_cost=extra, max_rounds=10
    )
    legs = set(zip(choice.order.tolist(), np.roll(choice.order.numpy(), -1).tolist()))
    assert (a, b) not in legs and (b, a) not in legs


def test_select_plan_takes_the_argmin_and_keeps_the_prefix(fitted, held_out):
    points, order = held_out[6]
    M = len(order)
    cands = _random_orders(np.random.default_rng(2), M, 10)
    sel = fitted.select_plan(points, candidates=cands, n_samples=0)
    scores = fitted.abnormality(points, torch.unique(torch.as_tensor(cands), dim=0))
    assert sel.abnormality == pytest.approx(float(scores.min()))
    assert sel.n_scored == sel.candidates.shape[0] <= 10
    prefix = order[:5]
    sel = fitted.select_plan(points, n_samples=8, current=order, prefix=prefix, max_rounds=3)
    assert (sel.order[:5] == torch.as_tensor(prefix)).all()
    assert (sel.candidates[:, :5] == torch.as_tensor(prefix)).all()
    # bounded: 8 samples + the current plan and its (M-5)(M-6)/2 reversals,
    # then from each of 3 starts at most 3 rounds of (M-5)(M-6)/2 reversals +
    # (M-5)(M-6) relocations
    free = M - 5
    bound = 8 + 1 + free * (free - 1) // 2 + 3 * 3 * (3 * free * (free - 1) // 2)
    assert sel.n_scored <= bound
    one = fitted.select_plan(
        points, n_samples=8, current=order, prefix=prefix, max_rounds=3, n_starts=1
    )
    assert one.abnormality >= sel.abnormality
    with pytest.raises(ValueError, match="select_plan needs candidates"):
        fitted.select_plan(points, n_samples=0)


def test_pyro_global_state_is_left_alone(fitted, held_out):
    # The model declares no parameters: tracing it leaves the param store empty.
    pyro.clear_param_store()
    points, _ = held_out[0]
    poutine.trace(fitted.plan_model).get_trace(points, n_samples=2)
    assert len(pyro.get_param_store()) == 0
