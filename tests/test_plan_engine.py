"""The plan dictionary is a GDBN: base model, Pyro's tools, scoring on the base's filter."""

import pathlib

import numpy as np
import pyro
import pyro.distributions as dist
import pytest
import torch
from pyro import poutine
from pyro.infer import Predictive, config_enumerate, infer_discrete
from pyro.infer.inspect import get_dependencies

import gdbn
from gdbn.datasets.generate import generate_dataset
from gdbn.datasets.storage import load_dataset
from gdbn.models.plan import PlanDictionary, PlanGDBN, edge_features, expert_plans


@pytest.fixture(scope="module")
def plan_data(tmp_path_factory):
    root = tmp_path_factory.mktemp("plan_engine")
    train = generate_dataset(
        root / "train", missions=40, regions=9, jammers=2, seed=21, workers=1, progress=False
    )
    test = generate_dataset(
        root / "test", missions=4, regions=9, jammers=2, seed=22, workers=1, progress=False
    )
    return load_dataset(train), expert_plans(load_dataset(test))


@pytest.fixture(scope="module")
def fitted(plan_data):
    return PlanDictionary(random_state=0).fit_dataset(plan_data[0])


@pytest.fixture(scope="module")
def mission(plan_data):
    return plan_data[1][0]


def _orders(samples, M):
    # region_t is the node flown to at step t; the last one returns to 0.
    regions = torch.stack([samples[f"region_{t}"] for t in range(M - 1)], -1)
    return torch.cat([torch.zeros(regions.shape[:-1] + (1,), dtype=torch.int64), regions], -1)


# ------------------------------------------------------------- a GDBN subclass


def test_plan_dictionary_is_a_gdbn_run_by_the_base_model(fitted, mission):
    assert issubclass(PlanDictionary, gdbn.GDBN) and issubclass(PlanGDBN, gdbn.GDBN)
    assert isinstance(fitted, gdbn.GDBN) and fitted.gdbn_ is fitted
    points, _ = mission
    # The base's model plates the steps ("sequences") and runs the plan's hooks.
    trace = poutine.trace(fitted.model).get_trace(context={"points_xy": points}, n_samples=3)
    for t in range(len(points)):
        for name in (f"edge_letter_{t}", f"region_{t}", f"cost_{t}"):
            frames = trace.nodes[name]["cond_indep_stack"]
            assert [f.name for f in frames] == ["sequences"], name
    assert trace.nodes[f"region_{len(points) - 1}"]["value"].eq(0).all()  # the return
    with pytest.raises(ValueError, match="n_steps must equal n_nodes"):
        fitted.model(3, context={"points_xy": points})
    with pytest.raises(ValueError, match="n_steps must be given"):
        fitted.model()


def test_no_plate_or_condition_code_of_its_own():
    # The per-step plate/condition/markov code lives in gdbn/base.py only.
    root = pathlib.Path(gdbn.models.plan.__file__).parent
    for path in sorted(root.glob("*.py")):
        text = path.read_text()
        for call in ("pyro.plate(", "poutine.condition(", "pyro.condition(", "pyro.markov("):
            assert call not in text, f"{path.name} calls {call}"


def test_generate_stacks_the_plan_sites(fitted):
    out = fitted.generate(5, seed=3, n_samples=4)
    assert out["edge_letter"].shape == (4, 5) and out["cost"].shape == (4, 5)
    torch.testing.assert_close(out["cumulative_cost"], out["cost"].cumsum(-1))


# ------------------------------------------------------------------ Pyro's tools


@pytest.mark.parametrize("parallel", [False, True])
@pytest.mark.parametrize("n_samples", [None, 3])
def test_predictive(fitted, mission, parallel, n_samples):
    points, _ = mission
    M = len(points)
    pyro.set_rng_seed(0)
    samples = Predictive(fitted.plan_model, num_samples=4, parallel=parallel)(
        points, n_samples=n_samples
    )
    batch = (4,) if n_samples is None else (4, n_samples)
    orders = _orders(samples, M)
    assert orders.shape == batch + (M,)
    flat = orders.reshape(-1, M)
    assert (flat.sort(-1).values == torch.arange(M)).all()  # permutations from 0
    # The cumulative cost (eq. 12) is the sum of the sampled tour's leg costs.
    z = samples[f"cumulative_cost_{M - 1}"].reshape(-1)
    torch.testing.assert_close(z, edge_features(points, flat).cost.sum(-1))
    letters = torch.stack([samples[f"edge_letter_{t}"] for t in range(M)], -1)
    assert letters.shape == batch + (M,) and (letters < fitted.n_letters_).all()


def test_predictive_parallel_without_regions(fitted):
    samples = Predictive(fitted.model, num_samples=6, parallel=True)(n_steps=5, n_samples=2)
    assert samples["edge_letter_4"].shape == (6, 2) and samples["cost_4"].shape == (6, 2)
    costs = torch.stack([samples[f"cost_{t}"] for t in range(5)], -1)
    torch.testing.assert_close(samples["cumulative_cost_4"], costs.sum(-1))


def test_condition_on_a_plan(fitted, mission):
    points, order = mission
    M = len(order)
    regions = torch.as_tensor(np.r_[order[1:], 0], dtype=torch.float64)
    # pyro.condition on the region sites and the base's data= give one model.
    data = {f"region_{t}": regions[t] for t in range(M)}
    with poutine.seed(rng_seed=1):
        conditioned = poutine.trace(pyro.condition(fitted.plan_model, data=data)).get_trace(points)
    with poutine.seed(rng_seed=1):
        state = poutine.trace(fitted.model).get_trace(
            data={"region": regions}, context={"points_xy": points}
        )
    for t in range(M):
        assert conditioned.nodes[f"region_{t}"]["is_observed"]
        assert int(conditioned.nodes[f"region_{t}"]["value"]) == int(regions[t])
    assert torch.equal(conditioned.nodes["_RETURN"]["value"], torch.as_tensor(order))
    lp = conditioned.log_prob_sum()
    assert torch.isfinite(lp)
    torch.testing.assert_close(lp, state.log_prob_sum())
    costs = torch.stack([conditioned.nodes[f"cost_{t}"]["value"] for t in range(M)])
    torch.testing.assert_close(costs, edge_features(points, order).cost[0])


def test_get_dependencies(fitted, mission):
    deps = get_dependencies(fitted.model, (), {"n_steps": 4})["prior_dependencies"]
    # Markov letters (eq. 15), each cost depends on its step's letter only.
    assert set(deps["edge_letter_2"]) == {"edge_letter_2", "edge_letter_1"}
    assert set(deps["cost_3"]) == {"cost_3", "edge_letter_3"}
    points, _ = mission
    deps = get_dependencies(fitted.plan_model, (points,), {})["prior_dependencies"]
    # The next region depends on its letter and on the regions already visited.
    assert set(deps["region_2"]) == {"region_2", "region_1", "region_0", "edge_letter_2"}
    assert set(deps["cost_2"]) == {"cost_2", "edge_letter_2"}


def test_infer_discrete_letters_given_costs_is_viterbi(fitted):
    # Without a region set the letters can be enumerated (time runs under the
    # base's pyro.markov, so 200 steps stay cheap): the MAP letters given
    # observed costs equal a hand-written Viterbi over the table and the
    # per-letter cost Gaussians (exact, no tolerance).
    T = 200
    costs = fitted.generate(T, seed=4)["cost"]
    model = infer_discrete(config_enumerate(fitted.model), first_available_dim=-2, temperature=0)
    trace = poutine.trace(model).get_trace(T, observations=costs)
    found = torch.stack([trace.nodes[f"edge_letter_{t}"]["value"].reshape(()) for t in range(T)])
    emit = dist.Normal(fitted.cost_mean_, fitted.cost_var_.sqrt()).log_prob(costs.unsqueeze(-1))
    log_p = torch.log(fitted.table_.probs_)
    delta, back = torch.log(fitted.table_.initial_probs_) + emit[0], []
    for t in range(1, T):
        best = (delta.unsqueeze(-1) + log_p).max(0)
        back.append(best.indices)
        delta = best.values + emit[t]
    path = [int(delta.argmax())]
    for idx in reversed(back):
        path.append(int(idx[path[-1]]))
    assert found.tolist() == path[::-1]


# ------------------------------------------------- scoring on the base's filter


def test_scoring_filter_is_the_exact_forward_recursion(fitted, mission):
    # Pyro's DiscreteHMM with the letter table and the diagnostic message as
    # the evidence of every step (a Unit emission of log-factor log lambda_t(e)):
    # its filter is the plan scorer's belief and its log-likelihood the sum of
    # the scorer's normalisers. Both are exact; the tolerance is float64
    # rounding over T steps.
    points, order = mission
    t = fitted.abnormality_terms(points, order)
    lam, pred, belief = t["diagnostic"][0], t["prediction"][0], t["belief"][0]
    T, K = lam.shape
    trans = torch.log(fitted.table_.probs_).expand(T, K, K).clone()
    trans[0] = torch.log(fitted.table_.initial_probs_).expand(K, K)  # step 0 draws P(e_0)
    init = torch.zeros(K, dtype=torch.float64)
    evidence = torch.empty(T, 0, dtype=torch.float64)
    hmm = dist.DiscreteHMM(init, trans, dist.Unit(log_factor=torch.log(lam)))
    normalisers = torch.log((pred * lam).sum(-1)).sum()
    torch.testing.assert_close(hmm.log_prob(evidence), normalisers, rtol=1e-12, atol=1e-12)
    for k in range(1, T + 1):
        head = dist.DiscreteHMM(init, trans[:k], dist.Unit(log_factor=torch.log(lam[:k])))
        torch.testing.assert_close(
            head.filter(evidence[:k]).probs, belief[k - 1], rtol=1e-10, atol=1e-12
        )
    # The prediction is the table applied to the previous belief (eq. 15).
    torch.testing.assert_close(pred[1:], belief[:-1] @ fitted.table_.probs_)


@pytest.mark.statistical
def test_scoring_matches_the_base_particle_filter(fitted, mission):
    # The base's Markov jump particle filter on the same tour's legs, weighted
    # by the diagnostic message, approximates the scorer's exact letter
    # belief. Tolerance: 4 binomial standard errors at the step's effective
    # sample size, sqrt(0.25 / ESS) (seeded; the largest error when written
    # was 0.4 of it, at an ESS of 1900 or more).
    points, order = mission
    t = fitted.abnormality_terms(points, order)
    run = fitted.filter(
        points[order],
        n_particles=20_000,
        weighting="diagnostic",
        diagnostic_power=fitted.diagnostic_power,
        seed=0,
    )
    # Same evidence: the filter's message is the scorer's (up to its jitter).
    torch.testing.assert_close(run.diagnostic, t["diagnostic"][0], rtol=0, atol=1e-3)
    error = (run.letter_probs - t["belief"][0]).abs().max(-1).values
    bound = 4.0 * (0.25 / run.ess).sqrt()
    assert (error < bound).all(), (error, bound)
