import json

import numpy as np
import pytest
from pydantic import ValidationError

from gdbn.datasets.env import UavJammingEnv
from gdbn.datasets.generator import random_scenario
from gdbn.inference.records import RunRecord, record_from_env


def fly_straight(scenario):
    env = UavJammingEnv(scenario)
    env.reset()
    order = list(range(len(scenario.targets))) + [None]
    for idx in order:
        goal = env.start_xy if idx is None else env.targets_xy[idx]
        while np.hypot(*(env.position - goal)) > 1e-9:
            _, _, term, trunc, _ = env.step(env.action_towards(goal))
            if term or trunc:
                break
    return env


def test_record_from_env_validates_and_round_trips(tmp_path):
    s = random_scenario(4, 2, seed=3)
    env = fly_straight(s)
    rec = record_from_env(env, policy="straight", sinr_db=list(env.sinr_history), wall_time_s=0.1)
    assert rec.complete and sorted(rec.visited) == [0, 1, 2, 3]
    assert len(rec.trajectory) == len(rec.sinr_db) == len(rec.jammed)
    assert rec.trajectory[0] == s.start
    assert np.hypot(*np.subtract(rec.trajectory[-1], s.start)) <= s.uav.step_m
    assert rec.path_length_m == pytest.approx(rec.completion_time_s * s.uav.speed_mps)
    path = rec.save(tmp_path / "run.json")
    again = RunRecord.load(path)
    assert again == rec
    assert json.loads(path.read_text())["schema"] == 1


def test_record_rejects_inconsistent_fields():
    base = dict(policy="p", scenario="s", seed=0, visited=[0], trajectory=[(0.0, 0.0)],
                sinr_db=[1.0], jammed=[False], total_interference_w=0.0, jammed_steps=0,
                path_length_m=0.0, completion_time_s=0.0, wall_time_s=0.0)
    RunRecord(**base)
    with pytest.raises(ValidationError, match="sinr_db"):
        RunRecord(**{**base, "sinr_db": [1.0, 2.0]})
    with pytest.raises(ValidationError, match="total_interference_w"):
        RunRecord(**{**base, "total_interference_w": -1.0})
    with pytest.raises(ValidationError, match="schema"):
        RunRecord(**{**base, "schema": 2})
    with pytest.raises(ValidationError, match="bogus"):
        RunRecord(**{**base, "bogus": 1})
