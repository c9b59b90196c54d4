"""The agent's online loop step(state, observation) -> (state, action, info)."""

import dataclasses
import math

import numpy as np
import pytest

from gdbn.datasets.env import UavJammingEnv
from gdbn.datasets.generate import generate_dataset
from gdbn.datasets.generator import random_scenario
from gdbn.inference.agent import (
    ActiveInferenceAgent,
    AgentState,
    Belief,
    FlightLog,
    LegState,
    Mission,
    Observation,
    PlanState,
    Settings,
    StepInfo,
    Watchdog,
    step,
)
from gdbn.inference.agent.belief import nominal_db
from gdbn.inference.agent.loop import action_towards, fly_env, new_state
from gdbn.models.world import WorldModel


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    path = tmp_path_factory.mktemp("loop") / "data"
    generate_dataset(path, missions=40, regions=8, jammers=2, seed=909, workers=1, progress=False)
    return WorldModel.fit(path, random_state=0)


def _start(world, scenario, **params):
    """Return the env, its reset observation, the mission and the settings of one flight."""
    env = UavJammingEnv(scenario)
    obs, _ = env.reset(seed=int(scenario.seed))
    known = scenario.model_copy(update={"jammers": []})
    mission = Mission.from_world(world, known, env.start_xy, env.targets_xy)
    settings = ActiveInferenceAgent(world, n_particles=200, seed=0, **params).flight_settings()
    return env, obs, mission, settings


def test_the_records_are_small_typed_dataclasses():
    records = (Settings, Mission, Belief, PlanState, LegState, Watchdog, FlightLog, AgentState,
               Observation, StepInfo)
    for cls in records:
        assert dataclasses.is_dataclass(cls)
        fields = dataclasses.fields(cls)
        # the old flight object had ~40 attributes; the widest record is the
        # settings (one per estimator parameter), every other holds one concern
        limit = 16 if cls is Settings else 11
        assert 0 < len(fields) <= limit, cls.__name__
        assert all(f.type for f in fields)
    # what the loop only reads cannot be changed by it
    for cls in (Settings, Mission, Observation, StepInfo):
        assert cls.__dataclass_params__.frozen
    obs = Observation(position=np.zeros(2), sinr_db=1.0, step=0, live=(0,))
    with pytest.raises(dataclasses.FrozenInstanceError):
        obs.step = 3


def test_first_step_plans_and_heads_straight_at_the_first_target(world):
    # a jammer-free mission: the first observation plans the tour (eq. 17) and
    # the action is the environment's own straight heading at the plan's
    # first target, as the old loop flew it (queue = [goal] with no threats)
    s = random_scenario(5, 0, seed=100_041)
    env, obs, mission, settings = _start(world, s)
    observation = Observation.from_env(obs)
    state = new_state(mission, settings, observation)
    state, action, info = step(state, observation, mission, settings)
    assert info.trigger == "plan" and not info.jammed and not info.new_jammer
    assert sorted(state.plan.plan) == list(range(5)) and state.log.n_plans == 1
    goal = mission.targets[state.plan.plan[0]]
    np.testing.assert_array_equal(state.plan.goal, goal)
    np.testing.assert_array_equal(action, env.action_towards(goal))
    assert math.hypot(*action) == pytest.approx(1.0)  # the goal is more than a step away
    # the next observation of a clear sky changes nothing: no trigger, same heading
    obs, _, term, trunc, env_info = env.step(action)
    state, again, info = step(state, Observation.from_env(obs, env_info, term or trunc),
                              mission, settings)
    assert info.trigger is None
    np.testing.assert_array_equal(again, env.action_towards(goal))


def test_a_jammed_observation_spawns_a_tracker_and_replans_the_leg(world):
    s = random_scenario(5, 0, seed=100_041)
    env, obs, mission, settings = _start(world, s)
    first = Observation.from_env(obs)
    state, action, _ = step(new_state(mission, settings, first), first, mission, settings)
    # one step on, an SINR 30 dB under the nominal (far past the jamming threshold)
    pos = first.position + action * mission.step_m
    jammed = Observation(position=pos, sinr_db=nominal_db(mission, pos) - 30.0, step=1,
                         live=first.live, visited=())
    state, action, info = step(state, jammed, mission, settings)
    assert info.jammed and info.new_jammer
    # inside a disk every step counts: the leg is re-chosen at once (eq. 21)
    assert info.trigger == "leg"
    assert len(state.belief.localiser.estimates()) == 1
    np.testing.assert_array_equal(state.belief.contacts[0], pos)
    assert state.belief.jammed_run == 1 and state.belief.version > 0
    assert np.hypot(*action) <= 1.0 + 1e-12


def test_a_dropout_is_skipped_and_a_final_observation_ends_the_flight(world):
    s = random_scenario(4, 0, seed=100_042)
    env, obs, mission, settings = _start(world, s)
    first = Observation.from_env(obs)
    state, action, _ = step(new_state(mission, settings, first), first, mission, settings)
    pos = first.position + action * mission.step_m
    lost = Observation(position=pos, sinr_db=math.nan, step=1, live=first.live)
    state, action, info = step(state, lost, mission, settings)
    assert action is not None and not info.jammed and not info.new_jammer
    assert state.log.dropped == 1 and state.log.sinr_db[-1] is None
    assert math.isnan(state.log.abnormality[-1])
    assert not state.belief.localiser.estimates()
    done = Observation(position=pos, sinr_db=10.0, step=2, live=first.live, done=True)
    state, action, info = step(state, done, mission, settings)
    assert action is None and info.target is None and len(state.log.sinr_db) == 3


def test_action_towards_is_the_environments_rule(world):
    s = random_scenario(3, 0, seed=100_043)
    env, _, mission, _ = _start(world, s)
    rng = np.random.default_rng(5)
    pos = np.asarray(env.position)
    for point in [pos, pos + 0.3, *rng.uniform(0, 1000, size=(20, 2))]:
        np.testing.assert_array_equal(action_towards(pos, point, mission.step_m),
                                      env.action_towards(point))


@pytest.mark.slow
def test_stepping_by_hand_flies_the_agents_mission(world):
    # the estimator's fly() is fly_env() over step(): a flight stepped by hand
    # through the public records is the same flight, step for step
    s = random_scenario(5, 2, seed=100_044)
    rec = ActiveInferenceAgent(world, n_particles=200, seed=0).fly(s)
    env, obs, mission, settings = _start(world, s)
    state = fly_env(env, obs, mission, settings)
    assert [list(p) for p in env.trajectory] == [list(p) for p in rec.trajectory]
    assert state.log.sinr_db == rec.sinr_db
    assert state.plan.flown_order == rec.extra["order"]
    assert state.log.n_plans == rec.extra["plans"]
    assert rec.jammed_steps > 0  # the mission meets its jammers: the leg planner ran
