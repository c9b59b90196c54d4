"""The jammer model as a Pyro program: bundle priors, pyro.condition, pyro.infer.Importance."""

import math

import numpy as np
import pyro
import pytest
import torch
from pyro.infer import EmpiricalMarginal, Importance

from gdbn.datasets.expert import resample_polyline
from gdbn.datasets.generate import generate_dataset
from gdbn.datasets.scenario import parse_scenario
from gdbn.inference.localisation import (
    JammerLocaliser,
    JammerModel,
    LocalisationError,
    detection_guide,
    importance_posterior,
    priors_from_world,
    simulate_sinr,
)
from gdbn.models.world import WorldModel

TRUTH = [500.3, 520.6]
SCENARIO = parse_scenario(
    {
        "schema": 1,
        "targets": [{"position": [100.0, 100.0]}],
        "jammers": [{"position": TRUTH, "power_w": 0.5, "radius_m": 50.0}],
    }
)
# A trace that enters the disk and turns inside it: the posterior is the
# crescent the entry allows, cut by the turn (wide enough for plain
# importance sampling; a pass that also exits pins the centre to ~1 m, which
# only the resample-move localiser handles).
PATH = resample_polyline(np.array([[400.0, 500.0], [480.0, 500.0], [480.0, 540.0]]), 1.0)
SINR = simulate_sinr(SCENARIO, PATH, np.random.default_rng(0))


@pytest.fixture(scope="module")
def bundle(tmp_path_factory):
    # The smallest world that learns jammer types: about four seconds.
    root = tmp_path_factory.mktemp("pyro_model")
    generate_dataset(root / "data", missions=8, regions=4, jammers=2, seed=909, workers=1,
                     progress=False)
    return WorldModel.fit(root / "data", random_state=0).save(root / "model")


def test_priors_come_from_the_bundle(bundle):
    world = WorldModel.load(bundle)
    radii, powers = priors_from_world(world)
    learned = {(float(r), float(p)) for r, p in world.motion.tokens if r > 0}
    assert set(radii) == {r for r, _ in learned} and set(powers) == {p for _, p in learned}
    model = JammerModel.from_world(world, SCENARIO)
    assert model.radius_prior.values.tolist() == list(radii)
    assert model.power_prior.values.tolist() == list(powers)
    with pytest.raises(LocalisationError, match="world"):
        priors_from_world(object())
    with pytest.raises(LocalisationError, match="power_prior_w"):
        JammerModel.from_world(world, SCENARIO, power_prior_w=[1.0])


def test_condition_and_importance_on_a_users_trace(bundle):
    # What a user writes: condition the site, run Pyro's sampler, read marginals.
    model = JammerModel.from_world(WorldModel.load(bundle), SCENARIO)
    conditioned = pyro.condition(model, data={"sinr_db": torch.as_tensor(SINR)})
    guide = detection_guide(model, PATH, SINR)
    pyro.set_rng_seed(0)
    sampler = Importance(conditioned, guide=guide, num_samples=300).run(torch.as_tensor(PATH))
    power = EmpiricalMarginal(sampler, "power_w")
    # The drop inside the disk identifies the power (0.2 / 0.5 / 1.0 W are
    # ~4 and ~3 dB apart against 1 dB noise on ~60 jammed steps): exact to 1e-6.
    assert float(power.mean) == pytest.approx(0.5, abs=1e-6)
    xy = EmpiricalMarginal(sampler, "jammer_xy")
    # Every centre that jams the first jammed step lies within r of it.
    assert float(torch.linalg.vector_norm(xy.mean - torch.tensor(TRUTH, dtype=xy.mean.dtype))) < 50


def test_importance_posterior_agrees_with_the_particle_localiser(bundle):
    world = WorldModel.load(bundle)
    post = importance_posterior(JammerModel.from_world(world, SCENARIO), PATH, SINR,
                                num_samples=2000, seed=0)
    loc = JammerLocaliser.from_world(world, SCENARIO, 1000, seed=0)
    for t in range(len(PATH)):
        loc.observe(PATH[t], SINR[t], t)
    (est,) = loc.estimates(flush=True)
    particles, lw = loc.posterior(0)
    w = torch.exp(lw)
    m_smc = (w[:, None] * particles["jammer_xy"]).sum(0)
    var_smc = (w[:, None] * (particles["jammer_xy"] - m_smc) ** 2).sum(0)
    m_is = post.mean("jammer_xy")
    wi = torch.exp(post.log_weights)
    var_is = (wi[:, None] * (post.samples["jammer_xy"] - m_is) ** 2).sum(0)
    # Tolerance: 4 standard errors of the difference of two Monte Carlo means,
    # sd^2 / ESS each. The SMC term is optimistic (moved particles are
    # correlated, so its real ESS is below 1 / sum w^2), hence 4 and not 2;
    # over seeds 0-2 the largest difference was 2.6 such errors.
    se = torch.sqrt(var_is / post.ess + var_smc / est["ess"])
    assert torch.all((m_is - m_smc).abs() < 4.0 * se), (m_is, m_smc, se)
    # The two spreads agree to 25% (crescent ~10 x 15 m; measured within 8%).
    torch.testing.assert_close(var_is.sqrt(), var_smc.sqrt(), rtol=0.25, atol=0.0)
    assert float(post.mean("power_w")) == pytest.approx(0.5, abs=1e-6)
    assert est["power_probs"][0.5] > 0.999
    assert post.ess > 100 and math.isfinite(post.log_evidence)
    assert post.pareto_k() < 0.7  # the detection guide is a good proposal here


def test_importance_posterior_is_seeded_and_leaves_the_global_rng_alone():
    model = JammerModel(SCENARIO, radius_prior_m=[50.0], power_prior_w=[0.2, 0.5, 1.0])
    torch.manual_seed(123)
    before = torch.rand(())
    torch.manual_seed(123)
    a = importance_posterior(model, PATH, SINR, num_samples=50, seed=7)
    assert torch.rand(()) == before
    b = importance_posterior(model, PATH, SINR, num_samples=50, seed=7)
    torch.testing.assert_close(a.samples["jammer_xy"], b.samples["jammer_xy"], rtol=0, atol=0)
    torch.testing.assert_close(a.log_weights, b.log_weights, rtol=0, atol=0)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"path_xy": np.zeros((3, 3))}, "path_xy"),
        ({"sinr_db": np.zeros(2)}, "sinr_db"),
        ({"sinr_db": np.full(len(PATH), 40.0)}, "no observation"),
        ({"num_samples": 0}, "num_samples"),
    ],
)
def test_bad_trace_names_the_parameter(kwargs, name):
    model = JammerModel(SCENARIO)
    args = {"path_xy": PATH, "sinr_db": SINR, **kwargs}
    with pytest.raises(LocalisationError, match=name):
        importance_posterior(model, args.pop("path_xy"), args.pop("sinr_db"), **args)


# The README's "localise a jammer from your own SINR trace" example, run as written.
README_SNIPPET = """
import arviz as az
import numpy as np
from gdbn.datasets.expert import resample_polyline
from gdbn.datasets.generate import generate_dataset
from gdbn.datasets.scenario import parse_scenario
from gdbn.inference.localisation import JammerModel, importance_posterior, simulate_sinr
from gdbn.models.world import WorldModel

generate_dataset("data", missions=8, regions=4, jammers=2, seed=909, workers=1, progress=False)
WorldModel.fit("data", random_state=0).save("model")  # a small bundle, a few seconds

scenario = parse_scenario({"schema": 1, "targets": [{"position": [100.0, 100.0]}],
                           "jammers": [{"position": [500.3, 520.6], "power_w": 0.5}]})
path_xy = resample_polyline(np.array([[400.0, 500.0], [480.0, 500.0], [480.0, 540.0]]), 1.0)
sinr_db = simulate_sinr(scenario, path_xy, np.random.default_rng(0))  # or your own trace

model = JammerModel.from_world(WorldModel.load("model"), scenario)  # priors from the bundle
post = importance_posterior(model, path_xy, sinr_db, num_samples=1000, seed=0)
print(post.mean("jammer_xy"), post.mean("power_w"), post.ess, post.pareto_k())
print(az.summary(post.to_inference_data(), var_names=["jammer_x", "jammer_y"]))
"""


def test_readme_snippet_runs(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    exec(compile(README_SNIPPET, "README", "exec"), namespace)
    post = namespace["post"]
    assert float(post.mean("power_w")) == pytest.approx(0.5, abs=1e-6)
    # within the jamming radius of the truth (the crescent's mean lies ~5 m off)
    assert math.dist(post.mean("jammer_xy").tolist(), TRUTH) < 20.0
    assert "jammer_x[0]" in capsys.readouterr().out


def test_docstring_examples_run():
    import doctest

    import gdbn.inference.localisation as package
    import gdbn.inference.localisation.posterior as posterior

    for module in (package, posterior):
        result = doctest.testmod(module, raise_on_error=False)
        assert result.attempted > 0 and result.failed == 0, module.__name__
