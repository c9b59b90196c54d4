"""Expected free energy of the agent's motion: information gain, probes, and the run record."""

import math

import numpy as np
import pytest
from scipy.special import softmax

from gdbn.datasets.generate import generate_dataset
from gdbn.datasets.generator import random_scenario
from gdbn.inference.agent import ActiveInferenceAgent, information
from gdbn.inference.agent.information import expected_information_gain, probe_paths
from gdbn.models.world import WorldModel


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    path = tmp_path_factory.mktemp("efe") / "data"
    generate_dataset(path, missions=40, regions=8, jammers=2, seed=909, workers=1, progress=False)
    return WorldModel.fit(path, random_state=0)


def _line(a, b, n=121):
    t = np.linspace(0.0, 1.0, n)[:, None]
    return (1 - t) * np.asarray(a, float) + t * np.asarray(b, float)


def test_gain_is_the_entropy_of_the_predicted_pattern():
    # two equally likely disks 20 m apart: a path through one only tells
    # which (log 2), a path clear of both tells nothing, and a path through
    # both enters them at different steps (log 2 again)
    xy = np.array([[0.0, 10.0], [0.0, -10.0]])
    r = np.array([5.0, 5.0])
    paths = np.stack([_line([-30, 10], [30, 10]), _line([-30, 50], [30, 50]),
                      _line([0, -30], [0, 30])])
    gain = expected_information_gain(paths, xy, np.array([0.5, 0.5]), r, 1.0)
    np.testing.assert_allclose(gain, [math.log(2), 0.0, math.log(2)], atol=1e-12)
    # unequal weights: the binary entropy of the weights
    g = expected_information_gain(paths[:1], xy, np.array([0.25, 0.75]), r, 1.0)
    np.testing.assert_allclose(g, [-(0.25 * math.log(0.25) + 0.75 * math.log(0.75))])


def test_gain_counts_entry_steps_and_ignores_what_every_particle_agrees_on():
    # eight disks along a line, entered by the path at eight distinct steps:
    # the pattern names the particle, so the gain is log 8
    xs = np.arange(8) * 10.0
    xy = np.stack([xs, np.full(8, 6.0)], -1)
    r = np.full(8, 4.0)
    along = _line([-20, 0], [100, 0], 241)
    gain = expected_information_gain(along[None], xy, np.full(8, 1 / 8), r, 1.0)
    assert gain[0] == pytest.approx(0.0)  # passes 2 m below every disk: all clear
    through = _line([-20, 6], [100, 6], 241)
    gain = expected_information_gain(through[None], xy, np.full(8, 1 / 8), r, 1.0)
    assert gain[0] == pytest.approx(math.log(8))
    # a compact posterior (all particles in one 2 m cell) predicts one pattern
    tight = np.array([[40.0, 6.0], [40.5, 6.2], [40.2, 5.9]])
    g = expected_information_gain(through[None], tight, np.ones(3), np.full(3, 4.0), 1.0)
    assert g[0] == pytest.approx(0.0)


def test_gain_rejects_bad_input_naming_it():
    with pytest.raises(ValueError, match="paths"):
        expected_information_gain(np.zeros((3, 2)), np.zeros((1, 2)), np.ones(1), np.ones(1), 1.0)
    with pytest.raises(ValueError, match="step_m"):
        expected_information_gain(np.zeros((1, 3, 2)), np.zeros((1, 2)), np.ones(1),
                                  np.ones(1), 0.0)


def test_probes_skim_just_outside_and_touch_at_the_angle():
    c, r = np.array([100.0, 100.0]), 30.0
    pos, goal = np.array([40.0, 100.0]), np.array([160.0, 100.0])
    contact = c + r * np.array([-1.0, 0.0])
    paths = probe_paths(pos, goal, c, r, contact, 5.0, 1.0, 1.0)
    assert len(paths) == 4  # two skims, two aimed touches
    for skim in paths[:2]:
        d = np.hypot(*(skim - c).T)
        assert d.min() == pytest.approx(r + 1.0)  # one margin outside, no closer
    for touch, sign in zip(paths[2:], (1.0, -1.0), strict=True):
        aim = touch[1] - c
        assert np.hypot(*aim) == pytest.approx(r - 1.0)
        ang = math.degrees(math.atan2(aim[1], aim[0])) % 360.0
        assert ang == pytest.approx(180.0 + sign * 5.0)
    assert len(probe_paths(pos, goal, c, r, None, 5.0, 1.0, 1.0)) == 2  # no contact: skims only


@pytest.mark.slow
def test_zero_weight_never_calls_the_information_code(world, monkeypatch):
    # at weight 0 the flight runs none of the new code (no probes, no gain):
    # the planner's candidates and costs are those of before, so seeded
    # flights are the same byte for byte (the only other change, the list of
    # contacts, is read by the probes alone)
    s = random_scenario(6, 3, seed=500_101)

    def boom(*args, **kwargs):
        raise AssertionError("information code called at epistemic_weight 0")

    monkeypatch.setattr(information, "probes", boom)
    monkeypatch.setattr(information, "information", boom)
    zero = ActiveInferenceAgent(world, n_particles=300, seed=0, epistemic_weight=0.0).fly(s)
    assert zero.extra["agent"]["epistemic_weight"] == 0.0
    assert zero.jammed_steps > 0  # the mission meets its jammers: the planner ran on threats
    monkeypatch.undo()
    # a positive weight reaches the flight: probes and gains change the path
    seeking = ActiveInferenceAgent(world, n_particles=300, seed=0, epistemic_weight=20.0).fly(s)
    assert seeking.trajectory != zero.trajectory
    assert seeking.extra["agent"]["epistemic_weight"] == 20.0


@pytest.mark.slow
def test_record_trackers_correspond_to_the_estimates(world):
    s = random_scenario(8, 4, seed=500_107)
    rec = ActiveInferenceAgent(world, n_particles=300, seed=0).fly(s)
    trackers = rec.extra["posterior"]["trackers"]
    assert trackers and len(trackers) == len(rec.jammer_estimates)
    means = rec.extra["jammer_posterior_means"]
    for tr, est, mean in zip(trackers, rec.jammer_estimates, means, strict=True):
        xy = np.asarray(tr["xy"])
        w = softmax(np.asarray(tr["log_weights"]))
        # the posterior mean recorded beside the estimate is this tracker's
        np.testing.assert_allclose(w @ xy, mean, atol=1e-4)  # float32 particles
        # theta* (eq. 20) is the medoid of this tracker's particles: one of them
        est_xy = np.asarray(est.position)
        assert np.hypot(*(xy - est_xy).T).min() < 1e-3


def test_bad_epistemic_settings_are_rejected_naming_the_field(world):
    for field, value in (("epistemic_weight", -1.0), ("probe_angle_deg", "5")):
        agent = ActiveInferenceAgent(world, **{field: value})
        with pytest.raises((ValueError, TypeError), match=field):
            agent.fly(random_scenario(3, 0, seed=100_031))
