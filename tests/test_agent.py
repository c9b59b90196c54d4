"""End-to-end flights of the active-inference agent on a small trained world model."""

import json

import numpy as np
import pytest

from gdbn.datasets.generate import generate_dataset
from gdbn.datasets.generator import random_scenario
from gdbn.datasets.scenario import parse_scenario
from gdbn.inference.agent import ActiveInferenceAgent
from gdbn.inference.baselines import fly_unaware
from gdbn.inference.records import RunRecord
from gdbn.models.world import WorldModel


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    path = tmp_path_factory.mktemp("agent") / "data"
    generate_dataset(path, missions=40, regions=8, jammers=2, seed=909, workers=1, progress=False)
    return WorldModel.fit(path, random_state=0)


@pytest.mark.slow
def test_agent_completes_a_jammed_mission_and_evades(world, tmp_path):
    s = random_scenario(6, 2, seed=100_021)
    rec = ActiveInferenceAgent(world, n_particles=300, seed=0).fly(s)
    assert rec.policy == "bai" and rec.complete
    assert sorted(rec.visited) == list(range(6))
    assert len(rec.trajectory) == len(rec.sinr_db) == len(rec.jammed)
    # a run record of schema 1 round-trips
    again = RunRecord.load(rec.save(tmp_path / "run.json"))
    assert again == rec and json.loads((tmp_path / "run.json").read_text())["schema"] == 1
    unaware = fly_unaware(s)
    assert unaware.total_interference_w > 0
    # the agent is jammed far less than the jammer-unaware tour (loose: a smoke
    # bound, the benchmark measures the reduction)
    assert rec.total_interference_w < 0.5 * unaware.total_interference_w
    if rec.jammed_steps:
        # the localiser spawns on the first jammed sample (the detector of eq. 18
        # needs two in a row, which a UAV that backs straight out never gives it)
        assert rec.jammer_estimates
        for est in rec.jammer_estimates:
            d = min(np.hypot(*np.subtract(est.position, j.position)) for j in s.jammers)
            assert d < 60.0


def test_plan_is_a_permutation_of_exactly_the_live_targets(world):
    rng = np.random.default_rng(3)
    pts = rng.uniform(50, 950, size=(9, 2))
    pts[0] = (500.0, 0.0)
    sel = world.plan.select_plan(pts, n_samples=8, max_rounds=1, seed=0)
    order = sel.order.tolist()
    assert order[0] == 0 and sorted(order) == list(range(9))
    flown = [0, 4, 2]
    sel = world.plan.select_plan(pts, n_samples=8, prefix=flown, max_rounds=1, seed=0)
    assert sel.order.tolist()[:3] == flown and sorted(sel.order.tolist()) == list(range(9))


@pytest.mark.slow
def test_a_target_added_mid_flight_is_visited(world):
    data = random_scenario(4, 0, seed=100_022).to_dict()
    data["targets"].append({"position": [900.0, 900.0], "appear_step": 300})
    s = parse_scenario(data)
    rec = ActiveInferenceAgent(world, n_particles=200, seed=0).fly(s)
    assert rec.complete and sorted(rec.visited) == list(range(5))
    assert rec.total_interference_w == 0.0 and not rec.detections
