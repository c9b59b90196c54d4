"""Q-learning baseline: completes jammer-free missions, is deterministic, never sees jammers."""

import json
import math

import gymnasium as gym
import numpy as np
import pytest

from gdbn._checks import NotFittedError
from gdbn.datasets.env import DiscreteHeadingWrapper, UavJammingEnv
from gdbn.datasets.generator import random_scenario
from gdbn.datasets.scenario import parse_scenario
from gdbn.inference.qlearning import (
    DEFAULT_HYPERPARAMS,
    QLearningAgent,
    fly_qlearning,
    tune,
)
from gdbn.inference.qlearning_env import _heading_metric
from gdbn.inference.records import RunRecord


def agent(random_state=0, **overrides):
    return QLearningAgent(**{**DEFAULT_HYPERPARAMS, **overrides}, random_state=random_state)


def assert_complete_tour(rec, scenario):
    n = len(scenario.targets)
    assert rec.complete, f"incomplete: visited {rec.visited}, missed {rec.missed}"
    assert sorted(rec.visited) == list(range(n))
    assert rec.missed == []
    end = rec.trajectory[-1]
    assert math.dist(end, scenario.start) <= scenario.uav.step_m + 1e-9


# ----------------------------------------------------------------- done-when


@pytest.mark.parametrize("training", ["prior", "in_situ"])
@pytest.mark.parametrize(("n_regions", "seed"), [(3, 0), (5, 1), (5, 2), (10, 3), (10, 4)])
def test_jammer_free_missions_visit_all_targets_and_return(n_regions, seed, training):
    # The done-when: on jammer-free scenarios with N <= 10 the trained
    # agent (default hyper-parameters, the ones the evaluation uses, with
    # either training) visits every target and comes home.
    scenario = random_scenario(n_regions, 0, seed=seed)
    a = agent(random_state=seed, training=training).fit(scenario)
    rec = a.fly(scenario)
    assert_complete_tour(rec, scenario)
    assert rec.total_interference_w == 0.0 and rec.jammed_steps == 0
    assert rec.extra["qlearning"]["training"] == training
    assert a.free_tour_m_ - 1e-6 <= rec.path_length_m
    if training == "in_situ":
        # Its training world is jammer-free too, so it flies the nearest-
        # neighbour tour: compass headings cost at most 1 / cos(22.5 deg)
        # over its straight legs. (Trained on the prior it also steers clear
        # of where jammers usually are, which lengthens the tour.)
        assert rec.path_length_m <= a.free_tour_m_ / math.cos(math.pi / 8)
        assert a.episode_complete_.all()
        assert not a.episode_interference_.any()
    else:
        # its training worlds had jammers: it met them there, never here
        assert a.episode_interference_.sum() > 0


def test_frozen_greedy_policy_also_completes_jammer_free():
    # Trained where it flies. (A table trained on the prior's jammers and
    # then frozen can cycle where its training worlds were jammed; that is
    # why fly() keeps learning by default.)
    scenario = random_scenario(10, 0, seed=5)
    a = agent(random_state=5, training="in_situ").fit(scenario)
    assert_complete_tour(a.fly(scenario, learn=False), scenario)


@pytest.mark.parametrize("seed", [0, 1])
def test_learns_to_complete_with_jammers(seed):
    scenario = random_scenario(5, 2, seed=seed)
    assert scenario.jammers
    a = agent(random_state=seed).fit(scenario)
    rec = a.fly(scenario)
    assert_complete_tour(rec, scenario)
    # Learning pays: the greedy flight costs less than the first, exploring episode.
    lam1 = scenario.objective.lambda_distance
    lam2 = scenario.objective.lambda_interference
    assert lam1 * rec.path_length_m + lam2 * rec.total_interference_w < a.episode_objective_[0]


# --------------------------------------------------------------- no peeking


class JammerBlind(gym.Wrapper):
    """Shows the agent a scenario without jammers and poisons every jammer-bearing channel."""

    def __init__(self, env):
        super().__init__(env)
        self._blind = env.unwrapped.scenario.model_copy(update={"jammers": []})

    @property
    def scenario(self):
        return self._blind

    @property
    def point_channel(self):
        raise RuntimeError("the agent read the channel")

    @property
    def jammed_history(self):
        raise RuntimeError("the agent read the jammed history")

    def step(self, action):
        obs, reward, terminated, truncated, _ = self.env.step(action)
        return obs, reward, terminated, truncated, _PoisonInfo()


class _PoisonInfo(dict):
    def __getitem__(self, key):
        raise RuntimeError(f"the agent read info[{key!r}]")

    get = __getitem__


@pytest.mark.parametrize("training", ["in_situ", "prior"])
def test_agent_learns_only_from_observations_and_rewards(training):
    # Trained through a wrapper that hides the jammers from everything but the
    # dynamics (rewards and SINR), the agent learns exactly the same table.
    scenario = random_scenario(4, 2, seed=11)
    assert scenario.jammers
    plain = agent(random_state=3, episodes=4, training=training).fit(scenario)
    blind = agent(random_state=3, episodes=4, training=training).fit(
        JammerBlind(UavJammingEnv(scenario))
    )
    np.testing.assert_array_equal(plain.q_table_, blind.q_table_)
    np.testing.assert_array_equal(plain.episode_objective_, blind.episode_objective_)
    assert np.any(plain.q_table_ != 0.0)  # it did learn something from the jammers


def test_prior_training_never_meets_the_mission_jammers():
    # Trained on the prior, the table does not depend on the mission's own
    # jammers at all: the same mission without them gives the same table,
    # while the simulated jammers were met (interference in training).
    scenario = random_scenario(5, 3, seed=12)
    assert scenario.jammers
    free = scenario.model_copy(update={"jammers": []})
    a = agent(random_state=4, episodes=5, training="prior").fit(scenario)
    b = agent(random_state=4, episodes=5, training="prior").fit(free)
    np.testing.assert_array_equal(a.q_table_, b.q_table_)
    np.testing.assert_array_equal(a.episode_interference_, b.episode_interference_)
    assert a.episode_interference_.sum() > 0
    # in situ, the mission's jammers are what it learns from
    c = agent(random_state=4, episodes=5, training="in_situ").fit(scenario)
    d = agent(random_state=4, episodes=5, training="in_situ").fit(free)
    assert np.any(c.q_table_ != d.q_table_) and not d.episode_interference_.any()


# ------------------------------------------------------ records, determinism


def test_record_validates_and_carries_the_run():
    scenario = random_scenario(4, 1, seed=2)
    rec = fly_qlearning(scenario, random_state=1, episodes=3)
    assert isinstance(rec, RunRecord) and rec.policy == "qlearning"
    again = RunRecord.model_validate(json.loads(json.dumps(rec.to_dict())))
    assert again == rec
    assert len(rec.trajectory) == len(rec.sinr_db) == len(rec.jammed)
    assert rec.trajectory[0] == scenario.start
    info = rec.extra["qlearning"]
    assert info["hyperparams"]["episodes"] == 3
    assert info["hyperparams"]["random_state"] == 1
    assert rec.wall_time_s == pytest.approx(info["training_time_s"] + info["flight_time_s"])
    assert rec.seed == scenario.seed and rec.scenario == scenario.name


def test_same_random_state_same_table_and_flight():
    scenario = random_scenario(4, 2, seed=7)
    a = agent(random_state=5, episodes=4).fit(scenario)
    b = agent(random_state=5, episodes=4).fit(scenario)
    np.testing.assert_array_equal(a.q_table_, b.q_table_)
    ra, rb = a.fly(scenario), b.fly(scenario)
    assert ra.trajectory == rb.trajectory and ra.sinr_db == rb.sinr_db
    c = agent(random_state=6, episodes=4).fit(scenario)
    assert not np.array_equal(a.q_table_, c.q_table_)


def test_fly_leaves_the_fitted_table_alone_and_repeats():
    scenario = random_scenario(4, 2, seed=8)
    a = agent(random_state=0, episodes=3).fit(scenario)
    before = a.q_table_.copy()
    r1, r2 = a.fly(scenario), a.fly(scenario)
    np.testing.assert_array_equal(a.q_table_, before)
    assert r1.trajectory == r2.trajectory


def test_q_table_shape_and_learned_attributes():
    scenario = random_scenario(3, 0, seed=0)
    a = agent(episodes=2, cell_m=100.0, sinr_edges_db=(0.0,), n_headings=6).fit(scenario)
    assert a.q_table_.shape == (10, 10, 4, 2, 6)
    assert a.episode_objective_.shape == a.episode_complete_.shape == a.episode_steps_.shape == (2,)
    assert sorted(a.tour_order_.tolist()) == [0, 1, 2]
    assert a.training_time_s_ > 0


def test_zero_episodes_flies_the_prior_policy():
    # With no training the greedy policy is the shaping potential's: it still
    # completes a jammer-free mission (the potential encodes no jammer).
    scenario = random_scenario(5, 0, seed=9)
    assert_complete_tour(agent(episodes=0).fit(scenario).fly(scenario), scenario)


def test_late_target_is_waited_for_at_home():
    data = {
        "schema": 1,
        "seed": 1,
        "targets": [
            {"position": [500.0, 100.0]},
            {"position": [450.0, 60.0], "appear_step": 400},
        ],
    }
    scenario = parse_scenario(data)
    rec = agent(episodes=2).fit(scenario).fly(scenario)
    assert_complete_tour(rec, scenario)
    assert len(rec.trajectory) > 400


# ------------------------------------------------------------------ errors


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"n_headings": 2}, "n_headings"),
        ({"cell_m": 0.0}, "cell_m"),
        ({"sinr_edges_db": (5.0, 1.0)}, "sinr_edges_db"),
        ({"action_repeat": 0}, "action_repeat"),
        ({"alpha": 0.0}, "alpha"),
        ({"gamma": 1.5}, "gamma"),
        ({"epsilon": (0.5,)}, "epsilon"),
        ({"epsilon": (0.2, 0.0)}, "epsilon"),
        ({"epsilon_decay": "cosine"}, "epsilon_decay"),
        ({"shaping": "magic"}, "shaping"),
        ({"max_steps_factor": 0.5}, "max_steps_factor"),
    ],
)
def test_bad_parameters_are_named(kwargs, name):
    with pytest.raises(ValueError, match=name):
        agent(**kwargs).fit(random_scenario(2, 0, seed=0))


def test_fly_before_fit_and_on_another_mission():
    s1, s2 = random_scenario(3, 0, seed=0), random_scenario(3, 0, seed=1)
    with pytest.raises(NotFittedError):
        agent().fly(s1)
    a = agent(episodes=1).fit(s1)
    with pytest.raises(ValueError, match="scenario"):
        a.fly(s2)


def test_rejects_wrong_inputs():
    s = random_scenario(2, 0, seed=0)
    with pytest.raises(TypeError, match="scenario"):
        agent().fit("not a scenario")
    with pytest.raises(ValueError, match="action space"):
        agent().fit(DiscreteHeadingWrapper(UavJammingEnv(s)))
    with pytest.raises(ValueError, match="unknown hyper-parameter"):
        fly_qlearning(s, learning_rate=0.1)
    with pytest.raises(ValueError, match="seeds"):
        tune([{}], seeds=[100_000])


# ----------------------------------------------------------------- helpers


def test_heading_metric_is_octile_and_manhattan():
    rng = np.random.default_rng(0)
    dx, dy = rng.normal(size=(2, 100)) * 100
    octile = np.maximum(abs(dx), abs(dy)) + (math.sqrt(2) - 1) * np.minimum(abs(dx), abs(dy))
    np.testing.assert_allclose(_heading_metric(dx, dy, 8), octile, rtol=1e-12)
    np.testing.assert_allclose(_heading_metric(dx, dy, 4), abs(dx) + abs(dy), rtol=1e-12)
    # never shorter than the straight line, at most 1 / cos(pi / n) longer
    for n in (3, 6, 16):
        m = _heading_metric(dx, dy, n)
        r = np.hypot(dx, dy)
        assert np.all(m >= r * (1 - 1e-12)) and np.all(m <= r / math.cos(math.pi / n) + 1e-9)


def test_tune_scores_settings_on_training_seeds():
    rows = tune([{"episodes": 1}, {"episodes": 2}], seeds=[0], n_regions=[2], n_jammers=[0])
    assert len(rows) == 2
    for row in rows:
        assert set(row) >= {"params", "complete_rate", "mean_objective_ratio", "mean_wall_time_s"}
        assert row["complete_rate"] == 1.0


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_ten_targets_three_jammers_complete(seed):
    scenario = random_scenario(10, 3, seed=seed)
    rec = agent(random_state=seed).fit(scenario).fly(scenario)
    assert_complete_tour(rec, scenario)


# ------------------------------------------------- the agent as a scikit-learn estimator


def test_agent_is_a_scikit_learn_estimator_and_clone_is_unfitted():
    import inspect

    from sklearn.base import BaseEstimator, clone

    scenario = random_scenario(4, 2, seed=7)
    a = agent(random_state=5, episodes=4, epsilon=[0.2, 0.02])
    assert isinstance(a, BaseEstimator)
    params = a.get_params()
    assert set(params) == set(inspect.signature(QLearningAgent).parameters)
    assert params["epsilon"] == [0.2, 0.02]  # stored as given
    a.fit(scenario)
    twin = clone(a)
    assert twin.get_params() == params and not hasattr(twin, "q_table_")
    twin.fit(scenario)
    np.testing.assert_array_equal(twin.q_table_, a.q_table_)
    assert twin.fly(scenario).trajectory == a.fly(scenario).trajectory


def test_set_params_then_fit_is_the_agent_built_with_those_settings():
    scenario = random_scenario(4, 2, seed=7)
    a = agent(random_state=5, episodes=4).fit(scenario)
    eight = a.fly(scenario)
    assert a.set_params(n_headings=4, episodes=3) is a
    four = a.fit(scenario).fly(scenario)
    fresh = agent(random_state=5, episodes=3, n_headings=4).fit(scenario)
    assert a.q_table_.shape[-1] == 4  # four compass headings now
    np.testing.assert_array_equal(a.q_table_, fresh.q_table_)
    assert four.trajectory == fresh.fly(scenario).trajectory != eight.trajectory
    assert four.extra["qlearning"]["hyperparams"]["n_headings"] == 4


def test_the_record_of_hyper_parameters_is_json_as_before():
    rec = fly_qlearning(random_scenario(3, 0, seed=0), random_state=1, episodes=1)
    assert rec.extra["qlearning"]["hyperparams"] == {
        "n_headings": 8, "cell_m": 25.0, "sinr_edges_db": [0.0, 10.0], "action_repeat": 10,
        "episodes": 1, "alpha": 0.5, "gamma": 1.0, "epsilon": [0.1, 0.01],
        "epsilon_decay": "exponential", "shaping": "lookahead", "capture_m": None,
        "max_steps_factor": 3.0, "replay_sweeps": 1, "training": "prior", "prior_jammers": 3,
        "random_state": 1,
    }


@pytest.mark.parametrize(
    ("field", "value"),
    [("alpha", 1.5), ("n_headings", 2), ("epsilon", (0.1,)), ("training", "offline"),
     ("sinr_edges_db", (10.0, 0.0))],
)
def test_set_params_stores_and_fit_rejects_naming_the_field(field, value):
    a = agent().set_params(**{field: value})
    assert a.get_params()[field] == value
    with pytest.raises((TypeError, ValueError), match=field):
        a.fit(random_scenario(3, 0, seed=0))


def test_the_tuning_command_line_still_runs_as_a_module():
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "gdbn.inference.qlearning", "--help"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "--tune" in r.stdout, r.stderr
