"""Dictionary 3's reference: raw SINR or its deviation from the nominal SINR.

Covers :mod:`gdbn.models.signal.reference`, the ``reference`` parameter of
:class:`SignalDictionary` (validation, "auto" by world, the bundle record),
the detectors' ``nominal_db`` input, and that the paper world's arrays do not
move.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from gdbn.datasets.generate import generate_dataset
from gdbn.datasets.storage import load_dataset
from gdbn.datasets.world import load_world
from gdbn.models.signal import SignalDictionary
from gdbn.models.signal.reference import (
    jammer_free_deviations,
    mission_nominal_db,
    scenarios_of,
)
from gdbn.models.signal.streaming import shard_streams
from gdbn.models.training import check_training_options

PHYSICAL = "worlds/physical.toml"


@pytest.fixture(scope="module")
def paper_dataset(tmp_path_factory):
    path = tmp_path_factory.mktemp("paper") / "d"
    generate_dataset(path, missions=16, regions=6, jammers=3, seed=701, workers=1, progress=False)
    return load_dataset(path)


def _physical(tmp_path_factory, name, **kwargs):
    world = load_world(Path(__file__).resolve().parents[1] / PHYSICAL)
    path = tmp_path_factory.mktemp(name) / "d"
    generate_dataset(path, workers=1, progress=False, world=world, **kwargs)
    return load_dataset(path)


@pytest.fixture(scope="module")
def physical_dataset(tmp_path_factory):
    return _physical(tmp_path_factory, "physical", missions=16, seed=702, shard_size=8)


@pytest.fixture(scope="module")
def jammer_free_dataset(tmp_path_factory):
    return _physical(tmp_path_factory, "free", missions=2, seed=705, jammers=0)


@pytest.fixture(scope="module")
def physical_fitted(physical_dataset):
    return SignalDictionary(random_state=703).fit_dataset(physical_dataset)


def test_reference_is_validated_by_the_estimator_and_the_training_config():
    with pytest.raises(ValueError, match="reference must be one of"):
        SignalDictionary(reference="deviation")._validate_params()
    with pytest.raises(ValueError, match="reference"):
        check_training_options({"signal": {"reference": "deviation"}})
    for ok in ("auto", "raw", "nominal"):
        check_training_options({"signal": {"reference": ok}})


def test_paper_world_auto_is_raw_and_its_arrays_do_not_move(paper_dataset):
    auto = SignalDictionary(random_state=7).fit_dataset(paper_dataset)
    raw = SignalDictionary(random_state=7, reference="raw").fit_dataset(paper_dataset)
    assert auto.reference_ == raw.reference_ == "raw"
    a_arrays, a_config = auto.state_dict()
    r_arrays, r_config = raw.state_dict()
    assert sorted(a_arrays) == sorted(r_arrays)
    for name in a_arrays:
        assert a_arrays[name].dtype == r_arrays[name].dtype, name
        assert a_arrays[name].numpy().tobytes() == r_arrays[name].numpy().tobytes(), name
    assert a_config["fitted"] == r_config["fitted"]
    assert auto.detector().reference == "raw"


def _nominal_and_true(dataset):
    steps = dataset.steps(columns=["mission_id", "x", "y", "sinr_true_db"])
    scen = scenarios_of(dataset.missions(columns=["mission_id", "scenario_json"]))
    nominal = mission_nominal_db(steps.column("mission_id").to_numpy(), scen,
                                 steps.column("x").to_numpy(), steps.column("y").to_numpy())
    return nominal, steps.column("sinr_true_db").to_numpy(), scen


def test_the_nominal_sinr_is_the_generators_jammer_free_sinr(
    jammer_free_dataset, physical_dataset
):
    # Without jammers the noise-free SINR the generator wrote (the torch
    # Channel) is the nominal SINR, which the reference computes through
    # PointChannel as the agent does: the two paths of the one physics agree
    # to rounding (1e-9 dB: float64 over a few operations, far below the
    # 1 dB measurement noise).
    nominal, true, _ = _nominal_and_true(jammer_free_dataset)
    np.testing.assert_allclose(true, nominal, atol=1e-9, rtol=0)
    # Under physical jamming every jammer lowers the SINR everywhere.
    nominal, true, scen = _nominal_and_true(physical_dataset)
    n_jammers = physical_dataset.missions(columns=["n_jammers"]).column(0).to_numpy()
    assert (n_jammers > 0).all()
    assert (true < nominal).all()
    with pytest.raises(ValueError, match="scenario_json must hold mission"):
        mission_nominal_db(np.array([10_000]), scen, np.zeros(1), np.zeros(1))


def test_physical_world_auto_trains_on_the_deviation(physical_dataset, physical_fitted):
    assert physical_fitted.reference_ == "nominal"
    from gdbn.models.signal.streaming import _read

    task = {"path": str(physical_dataset.path), "shard": 0}
    raw = _read(task)
    dev = _read({**task, "reference": "nominal"})
    missions = physical_dataset.read_shard("missions", 0, ["mission_id", "scenario_json"])
    steps = physical_dataset.read_shard("steps", 0, columns=["x", "y"])
    expected = raw["sinr_db"] - mission_nominal_db(
        raw["mission_id"], scenarios_of(missions), steps.column("x").to_numpy(),
        steps.column("y").to_numpy())
    np.testing.assert_array_equal(dev["sinr_db"], expected)
    ids = np.unique(raw["mission_id"])
    s = shard_streams(dev, ids)
    np.testing.assert_array_equal(s["X"][:, 0], expected)
    # The letters live where the deviation does (negative dB), not where the
    # raw SINR does: every letter mean within the deviation's range.
    means = np.asarray(physical_fitted.gdbn_.letter_means_)[:, 0]
    assert means.max() <= expected.max() + 1e-9
    assert means.min() >= expected.min() - 1e-9


def test_nominal_detector_scores_the_deviation(physical_dataset, physical_fitted):
    det = physical_fitted.detector()
    assert det.reference == "nominal"
    with pytest.raises(ValueError, match="nominal_db must be given"):
        det.step(10.0)
    with pytest.raises(ValueError, match="nominal_db must be given"):
        physical_fitted.score(np.zeros(5))
    fresh = physical_fitted.detector()
    rng = np.random.default_rng(704)
    z = rng.normal(20.0, 3.0, size=60)
    z[7] = np.nan
    nom = rng.normal(35.0, 2.0, size=60)
    from gdbn.models.signal.detector import SignalDetector

    plain = SignalDetector(physical_fitted.gdbn_, physical_fitted.threshold_,
                           physical_fitted.persistence, physical_fitted.diagnostic_power)
    assert plain.reference == "raw"
    got = [det.step(a, b) for a, b in zip(z, nom, strict=True)]
    want = [plain.step(a - b) for a, b in zip(z, nom, strict=True)]
    for g, w in zip(got, want, strict=True):
        # The same arithmetic on the same numbers: equal bits (NaN at the dropout).
        np.testing.assert_array_equal(g.abnormality, w.abnormality)
        assert g.p_jammed == w.p_jammed and g.onset == w.onset
    block = fresh.step_block(z, nom)
    np.testing.assert_allclose(block.abnormality, [g.abnormality for g in got], atol=1e-9)
    scored = physical_fitted.score(z, nominal_db=nom)
    np.testing.assert_allclose(scored.abnormality, block.abnormality, atol=1e-9)
    with pytest.raises(ValueError, match="nominal_db must have the shape"):
        physical_fitted.score(z, nominal_db=nom[:5])
    with pytest.raises(ValueError, match="reference must be 'raw' or 'nominal'"):
        SignalDetector(physical_fitted.gdbn_, 1.0, reference="auto")


def test_bundle_records_the_reference_and_older_bundles_load_raw(physical_fitted):
    arrays, config = physical_fitted.state_dict()
    assert config["fitted"]["reference"] == "nominal"
    back = SignalDictionary.from_state_dict(arrays, json.loads(json.dumps(config)))
    assert back.reference_ == "nominal" and back.detector().reference == "nominal"
    old = json.loads(json.dumps(config))
    del old["fitted"]["reference"]
    del old["params"]["reference"]
    legacy = SignalDictionary.from_state_dict(arrays, old)
    assert legacy.reference_ == "raw" and legacy.detector().reference == "raw"


def test_evaluate_uses_the_reference(physical_dataset, physical_fitted):
    ids = physical_fitted.calibration_missions_
    ev = physical_fitted.evaluate(physical_dataset, ids)
    assert ev["missions"] == len(ids)
    assert np.isfinite(ev["auc_all_steps"])


def test_jammer_free_deviations_are_the_measurement_noise():
    a = jammer_free_deviations([40_000, 60_000], 1.5, 9)
    b = jammer_free_deviations([40_000, 60_000], 1.5, 9)
    assert [len(x) for x in a] == [40_000, 60_000]
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    x = np.concatenate(a)
    # 1e5 draws: the standard errors of the mean (0.0047) and of the standard
    # deviation (0.0034) are far inside these 5-sigma-plus bounds.
    assert abs(x.mean()) < 0.025 and abs(x.std() / 1.5 - 1.0) < 0.012


def test_nominal_threshold_is_calibrated_on_jammer_free_flight(
    physical_fitted, physical_dataset, jammer_free_dataset
):
    calib = physical_fitted.calibration_
    assert calib["streams"] == "measurement noise"
    mid = physical_dataset.steps(columns=["mission_id"]).column(0).to_numpy()
    rows = int(np.isin(mid, physical_fitted.calibration_missions_).sum())
    # Noise streams of the held-out streams' lengths: the same km.
    assert calib["km"] == pytest.approx(rows * physical_fitted.step_m_ / 1000.0, rel=1e-12)
    # Real jammer-free flights of the physical world (two missions, ~5 km):
    # at the calibrated 0.05 per km the expected count is about 0.25.
    ev = physical_fitted.evaluate(jammer_free_dataset)
    assert ev["jammer_free_km"] > 3.0
    assert ev["false_detections"] == 0


def test_agent_steps_a_bundle_trained_on_the_deviation(physical_dataset):
    """The agent feeds the detector the nominal SINR: a physical-world bundle flies.

    Before the agent passed the nominal, a "nominal"-reference detector raised
    on the first step. Forty steps of the loop on a physical mission must
    each be scored (a finite abnormality) by a detector of that reference.
    (A whole flight there takes minutes: the gated localiser treats every
    interfered step as a contact, docs/design.md "Worlds".)
    """
    from gdbn.datasets.env import UavJammingEnv
    from gdbn.datasets.generator import scenario_from_world
    from gdbn.inference.agent import ActiveInferenceAgent, Mission, Observation, step
    from gdbn.inference.agent.loop import new_state
    from gdbn.models.world import WorldModel

    world = load_world(Path(__file__).resolve().parents[1] / PHYSICAL)
    model = WorldModel.fit(physical_dataset.path, random_state=704)
    scenario = scenario_from_world(world, 5, 2, 706)
    env = UavJammingEnv(scenario)
    obs, _ = env.reset(seed=int(scenario.seed))
    known = scenario.model_copy(update={"jammers": []})
    mission = Mission.from_world(model, known, env.start_xy, env.targets_xy)
    settings = ActiveInferenceAgent(model, n_particles=50, seed=0).flight_settings()
    first = Observation.from_env(obs)
    state = new_state(mission, settings, first)
    assert state.belief.detector.reference == "nominal"
    current = first
    for _ in range(40):
        state, action, _ = step(state, current, mission, settings)
        obs, *_ = env.step(action)
        current = Observation.from_env(obs)
    assert len(state.log.abnormality) == 40
    assert np.isfinite(state.log.abnormality).all()
