import json

import numpy as np
import pytest
from pydantic import ValidationError

from gdbn.datasets.env import UavJammingEnv
from gdbn.datasets.generator import random_scenario
from gdbn.inference.records import RunRecord, RunRecordError, record_from_env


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
        RunRecord(**{**base, "schema": 2})  # schema 2 only with its fields (below)
    with pytest.raises(ValidationError, match="schema"):
        RunRecord(**{**base, "schema": 3})
    with pytest.raises(ValidationError, match="bogus"):
        RunRecord(**{**base, "bogus": 1})


KNOWLEDGE = [
    {"step": 0, "events": [{"kind": "start"}], "position": [0.0, 0.0], "live": [0], "plan": [0]},
    {"step": 5, "events": [{"kind": "appear", "target": 1}], "position": [5.0, 0.0],
     "live": [0, 1], "plan": [1, 0]},
]


def _base(**over):
    base = dict(policy="p", scenario="s", seed=0, visited=[0], trajectory=[(0.0, 0.0)],
                sinr_db=[1.0], jammed=[False], total_interference_w=0.0, jammed_steps=0,
                path_length_m=0.0, completion_time_s=0.0, wall_time_s=0.0)
    return {**base, **over}


def test_schema2_fields_make_a_schema2_record_and_round_trip(tmp_path):
    rec = RunRecord(**_base(knowledge=KNOWLEDGE, vanished=[2], unreachable=[2]))
    assert rec.schema_ == 2
    path = rec.save(tmp_path / "run.json")
    data = json.loads(path.read_text())
    assert data["schema"] == 2 and data["knowledge"][1]["plan"] == [1, 0]
    assert data["knowledge"][0]["events"] == [{"kind": "start", "target": None}]
    assert RunRecord.load(path) == rec
    # without them the record is schema 1 and its document has none of their keys
    plain = RunRecord(**_base())
    assert plain.schema_ == 1 and not {"knowledge", "vanished", "unreachable"} & set(
        plain.to_dict())


def test_an_older_schema1_document_still_loads(tmp_path):
    doc = {**_base(), "schema": 1, "missed": [], "extra": {"order": [0, 1]}}
    (tmp_path / "old.json").write_text(json.dumps(doc))
    rec = RunRecord.load(tmp_path / "old.json")
    assert rec.schema_ == 1 and rec.knowledge == [] and rec.vanished == []


@pytest.mark.parametrize(
    ("over", "match"),
    [
        ({"schema": 1, "knowledge": KNOWLEDGE}, "knowledge need schema 2, got schema 1"),
        ({"schema": 2}, "schema: expected 1 for a record without knowledge"),
        ({"schema": None}, "schema"),
        ({"vanished": [1], "unreachable": [2]}, "unreachable: expected a subset of vanished"),
        ({"vanished": [0]}, r"vanished: targets \[0\] are also in visited"),
        ({"vanished": [3], "missed": [3]}, "missed: a vanished target is not a miss"),
        ({"knowledge": KNOWLEDGE[::-1]}, "knowledge: expected steps increasing from 0"),
        ({"knowledge": [{**KNOWLEDGE[0], "plan": [4]}]}, "plan: expected targets among the live"),
        ({"knowledge": [{**KNOWLEDGE[0], "plan": [0, 0]}]}, "plan: expected each target once"),
        ({"knowledge": [{**KNOWLEDGE[0], "events": [{"kind": "start", "target": 1}]}]},
         "target: expected none for a 'start' event, got 1"),
        ({"knowledge": [{**KNOWLEDGE[0], "events": [{"kind": "appear"}]}]},
         "target: expected a target index for a 'appear' event"),
        ({"knowledge": [{**KNOWLEDGE[0], "events": [{"kind": "explode", "target": 1}]}]},
         "kind"),
    ],
)
def test_schema2_fields_are_checked(over, match):
    with pytest.raises(ValidationError, match=match):
        RunRecord(**_base(**over))


def test_a_bad_knowledge_log_in_a_file_names_its_field(tmp_path):
    doc = {**_base(), "schema": 2, "knowledge": [{**KNOWLEDGE[0], "step": -1}]}
    (tmp_path / "bad.json").write_text(json.dumps(doc))
    with pytest.raises(RunRecordError, match=r"knowledge\[0\]\.step"):
        RunRecord.load(tmp_path / "bad.json")


def test_event_kinds_agree_with_the_experts_and_reading_needs_no_expert():
    import subprocess
    import sys
    from typing import get_args

    from gdbn.datasets.expert.knowledge import EVENT_KINDS
    from gdbn.inference.records import EventKind

    assert get_args(EventKind) == EVENT_KINDS
    code = ("import sys, gdbn.inference.records\n"
            "print('gdbn.datasets.expert' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False"]
