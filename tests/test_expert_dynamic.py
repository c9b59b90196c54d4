"""The expert of dynamic missions: re-plans at target events, and its knowledge log."""

import itertools
import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from gdbn.datasets.expert import ExpertPlanner
from gdbn.datasets.expert.knowledge import target_outcomes, visited_targets
from gdbn.datasets.expert.replan import open_tour
from gdbn.datasets.scenario import parse_scenario
from gdbn.inference.baselines import fly_expert, fly_unaware
from gdbn.inference.records import RunRecord

sys.path.insert(0, str(Path(__file__).parent))
import expert_fixture  # noqa: E402


def scenario(targets, jammers=(), **extra):
    return parse_scenario({
        "schema": 1,
        "seed": 5,
        "targets": [t if isinstance(t, dict) else {"position": list(t)} for t in targets],
        "jammers": list(jammers),
        **extra,
    })


# ------------------------------------------------------------------ event-free missions


@pytest.mark.parametrize("key", expert_fixture.FIXTURE_MISSIONS)
def test_missions_without_events_are_byte_identical_to_the_static_expert(key):
    # digests made by the code before re-planning existed (tests/expert_fixture.py)
    reference = json.loads(expert_fixture.FIXTURE.read_text())[key]
    assert expert_fixture.digests(key) == reference


def test_a_mission_without_events_logs_its_one_plan():
    s = expert_fixture.mission("paper-8-3-100003")
    demo = ExpertPlanner(s).demonstrate(1)
    (entry,) = demo.knowledge
    assert entry.step == 0 and entry.events == (("start", None),)
    assert entry.live == tuple(range(8)) and entry.plan == tuple(demo.order[1:] - 1)
    assert demo.vanished == demo.unreachable == ()
    assert fly_expert(s).schema_ == 1


# ------------------------------------------------------------------ appearing targets


def test_a_target_appearing_mid_flight_is_visited_and_the_old_expert_misses_it():
    late = {"position": [850.0, 850.0], "appear_step": 200}
    jam = {"position": [500.0, 420.0], "power_w": 0.5, "radius_m": 50.0}
    s = scenario([(500.0, 300.0), late, (200.0, 500.0)], [jam])
    rec = fly_expert(s)
    assert rec.complete and sorted(rec.visited) == [0, 1, 2] and rec.schema_ == 2
    assert rec.total_interference_w == 0.0  # still evasive after the re-plan
    assert [e.step for e in rec.knowledge] == [0, 200]
    assert rec.knowledge[1].events[0].kind == "appear" and rec.knowledge[1].events[0].target == 1
    assert 1 in rec.knowledge[1].plan and 1 not in rec.knowledge[0].live
    old = fly_expert(s, replan=False)
    assert 1 not in old.visited and not old.complete
    # the unaware tour re-plans on targets too (it is unaware of jammers only)
    assert sorted(fly_unaware(s).visited) == [0, 1, 2]


def test_a_target_appearing_after_the_tour_is_waited_for_at_home():
    s = scenario([(500.0, 100.0), {"position": [600.0, 100.0], "appear_step": 1000}])
    demo = ExpertPlanner(s).demonstrate(0)
    home = np.asarray(s.start)
    at_home = np.flatnonzero(np.all(demo.path_xy == home, axis=1))
    # back home at step 200, hovering until the target appears at step 1000
    assert at_home[1] == 200 and np.all(np.diff(at_home[1:802]) == 1)
    assert demo.knowledge[-1].step == 1000 and demo.knowledge[-1].position == (500.0, 0.0)
    rec = fly_expert(s)
    # the env ends the mission within one step of home: the demonstration's last point is spare
    assert rec.complete and rec.visited == [0, 1] and len(rec.trajectory) == demo.n_steps - 1
    np.testing.assert_allclose(np.array(rec.trajectory), demo.path_xy[:-1], atol=1e-9)


# ------------------------------------------------------------------ vanishing targets


def test_a_vanishing_target_is_dropped_from_the_plan_and_not_missed():
    # reachable (985 m from the start, 1000 steps), but the tour gets there later
    far = {"position": [900.0, 900.0], "vanish_step": 1000}
    s = scenario([(300.0, 300.0), far, (700.0, 300.0)])
    rec = fly_expert(s)
    assert rec.complete and sorted(rec.visited) == [0, 2]
    assert rec.vanished == [1] and rec.missed == [] and rec.unreachable == []
    (drop,) = [e for e in rec.knowledge if e.step == 1000]
    assert [(ev.kind, ev.target) for ev in drop.events] == [("vanish", 1)]
    assert 1 in rec.knowledge[0].plan and 1 not in drop.live and 1 not in drop.plan
    # from step 1000 on, the UAV flies straight for the first target of the new plan
    traj = np.array(rec.trajectory)
    goal = np.asarray(s.targets[drop.plan[0]].position)
    closer = np.hypot(*(traj[1000] - goal)) - np.hypot(*(traj[1010] - goal))
    assert closer == pytest.approx(10.0)


# ------------------------------------------------------------------ the knowledge log


def test_knowledge_log_on_a_hand_made_scenario():
    # A at (500, 300) and C at (100, 100) live at 0 (C vanishes at 700); B at
    # (500, 600) appears at 100; D at (900, 900) is live for 10 steps from 650.
    targets = [(500.0, 300.0), {"position": [500.0, 600.0], "appear_step": 100},
               {"position": [100.0, 100.0], "vanish_step": 700},
               {"position": [900.0, 900.0], "appear_step": 650, "vanish_step": 660}]
    s = scenario(targets)
    xy = np.array([[500.0, 300.0], [500.0, 600.0], [100.0, 100.0], [900.0, 900.0]])
    home = np.array([500.0, 0.0])

    def best(pos, live):  # exhaustive open path: pos -> permutation -> home
        def length(perm):
            pts = [pos, *xy[list(perm)], home]
            return sum(math.dist(p, q) for p, q in itertools.pairwise(pts))
        return min(itertools.permutations(live), key=length)

    demo = ExpertPlanner(s).demonstrate(1)
    log = demo.knowledge
    assert [e.step for e in log] == [0, 100, 650, 660, 700]
    assert [e.events for e in log] == [(("start", None),), (("appear", 1),), (("appear", 3),),
                                       (("vanish", 3),), (("vanish", 2),)]
    # step 0: nearest first (A), then C; the UAV is 100 m up the leg to A at step 100
    assert log[0].live == (0, 2) and log[0].plan == (0, 2)
    np.testing.assert_allclose(log[1].position, (500.0, 100.0), atol=1e-9)
    assert log[1].live == (0, 1, 2) and log[1].plan == best(log[1].position, (0, 1, 2))
    assert log[1].plan == (0, 1, 2)
    # A reached at 300, B at 600; at 650 the UAV is 50 m along B -> C
    u = (xy[2] - xy[1]) / np.linalg.norm(xy[2] - xy[1])
    np.testing.assert_allclose(log[2].position, xy[1] + 50.0 * u, atol=1e-6)
    assert log[2].live == (2, 3) and log[2].plan == best(log[2].position, (2, 3))
    goal = xy[log[2].plan[0]]
    v = (goal - log[2].position) / np.linalg.norm(goal - log[2].position)
    np.testing.assert_allclose(log[3].position, log[2].position + 10.0 * v, atol=1e-6)
    assert log[3].live == (2,) and log[3].plan == (2,)
    w = (xy[2] - log[3].position) / np.linalg.norm(xy[2] - log[3].position)
    np.testing.assert_allclose(log[4].position, log[3].position + 40.0 * w, atol=1e-6)
    assert log[4].live == () and log[4].plan == ()
    # C was reachable (412 m in 700 steps), D was not (far more than 10 m away)
    assert demo.vanished == (2, 3) and demo.unreachable == (3,)
    assert demo.order.tolist() == [0, 1, 2]
    rec = fly_expert(s)
    assert [e.model_dump(mode="json") for e in rec.knowledge] == [
        e.to_dict() for e in log
    ]
    assert rec.vanished == [2, 3] and rec.unreachable == [3] and rec.missed == []
    assert RunRecord.model_validate(rec.to_dict()) == rec


def test_open_tour_ends_at_home_and_matches_exhaustive_search():
    rng = np.random.default_rng(0)
    for _ in range(20):
        pts = rng.uniform(0, 1000, size=(5, 2))
        pos, home = rng.uniform(0, 1000, size=2), np.array([500.0, 0.0])
        order = open_tour(pos, home, pts)
        assert sorted(order.tolist()) == list(range(5))

        def length(perm):
            chain = [pos, *pts[list(perm)], home]
            return sum(math.dist(p, q) for p, q in itertools.pairwise(chain))

        optimum = min(length(p) for p in itertools.permutations(range(5)))
        # 2-opt + Or-opt on 5 targets: within 5 % of the optimum (a local search)
        assert length(order) <= 1.05 * optimum
    assert open_tour((1.0, 2.0), (0.0, 0.0), np.zeros((0, 2))).tolist() == []


def test_visited_targets_follows_the_env_rule():
    s = scenario([(500.0, 100.0), {"position": [500.0, 50.0], "appear_step": 80}])
    path = np.stack([np.full(101, 500.0), np.arange(101.0)], axis=1)
    # (500, 50) is passed at step 50, before it appears: visited only on a later pass
    assert visited_targets(s, path) == [0]
    assert visited_targets(s, np.vstack([path, path[::-1]])) == [0, 1]


def test_moving_jammers_are_known_through_the_scenarios_motion():
    jam = {"position": [500.0, 400.0], "power_w": 0.5, "velocity_mps": [1.0, 0.0]}
    s = scenario([(500.0, 800.0), {"position": [300.0, 800.0], "appear_step": 100}], [jam])
    planner = ExpertPlanner(s)
    assert planner.planner_at_step(0) is planner
    moved = planner.planner_at_step(100)  # 100 steps of 0.1 s at 1 m/s: 10 m east
    np.testing.assert_allclose(moved.field.jammer_xy, [[510.0, 400.0]])
    still = scenario([(500.0, 800.0)], [{**jam, "velocity_mps": [0.0, 0.0]}])
    assert ExpertPlanner(still).planner_at_step(100).field.jammer_xy.tolist() == [[500.0, 400.0]]
    assert sorted(fly_expert(s).visited) == [0, 1]


# ------------------------------------------------------------------ bad inputs


def test_bad_inputs_raise_clear_errors():
    s = scenario([(500.0, 100.0), {"position": [500.0, 50.0], "appear_step": 80}])
    with pytest.raises(TypeError, match="replan: expected True or False, got 'yes'"):
        ExpertPlanner(s, replan="yes")
    with pytest.raises(ValueError, match="step: expected an integer >= 0, got -1"):
        ExpertPlanner(s).planner_at_step(-1)
    with pytest.raises(ValueError, match=r"trajectory_xy: expected an array of shape \(T, 2\)"):
        target_outcomes(s, np.zeros((3, 3)), [])
    with pytest.raises(ValueError, match=r"visited: expected target indices in \[0, 2\)"):
        target_outcomes(s, np.zeros((3, 2)), [5])
    with pytest.raises(TypeError, match="scenario: expected a Scenario, got dict"):
        visited_targets(s.to_dict(), np.zeros((3, 2)))
    with pytest.raises(ValueError, match="open_tour: expected finite coordinates"):
        open_tour((np.nan, 0.0), (0.0, 0.0), np.ones((2, 2)))
    with pytest.raises(TypeError, match="scenario: expected a Scenario, got dict"):
        fly_expert(s.to_dict())


def _dynamic_world(**targets):
    from gdbn.datasets.world import PAPER_WORLD, parse_world

    data = PAPER_WORLD.to_dict()
    data["targets"].update({"count": 6, "appear_fraction": 0.3, **targets})
    return parse_world(data)


def test_dynamic_demonstrations_keep_the_leg_convention_and_go_into_datasets(tmp_path):
    import pyarrow.parquet as pq

    from gdbn.datasets.expert import expert_demonstrations
    from gdbn.datasets.generate import generate
    from gdbn.datasets.generator import scenario_from_world

    world = _dynamic_world()
    for seed in (1, 2, 3):
        s = scenario_from_world(world, None, None, seed)
        nodes = np.array([s.start] + [t.position for t in s.targets])
        for demo in expert_demonstrations(s):
            order, n, step = demo.order, len(demo.order), s.uav.step_m
            assert order[0] == 0 and np.all(np.diff(demo.leg) >= 0) and demo.leg[-1] == n - 1
            assert len(demo.waypoints) == len(demo.leg_evasive) == len(demo.leg_jammers) == n
            # leg k runs from node order[k] to node order[k + 1] (the datasets' leg frames)
            for k, wp in enumerate(demo.waypoints):
                np.testing.assert_allclose(wp[0], nodes[order[k]], atol=step + 1e-9)
                np.testing.assert_allclose(wp[-1], nodes[order[(k + 1) % n]], atol=step + 1e-9)
            assert demo.leg_evasive[demo.leg[demo.leg_jammer >= 0]].all()
            assert sorted(set(order[order > 0] - 1)) == sorted(range(len(s.targets)))
            # the polyline length and the flown steps agree (arcs resampled every 1 m)
            chords = np.hypot(*np.diff(demo.path_xy, axis=0).T).sum()
            assert chords == pytest.approx(demo.length_m, rel=1e-4)
            assert np.all(np.hypot(*np.diff(demo.path_xy, axis=0).T) <= step + 1e-9)
    report = generate(tmp_path / "ds", missions=2, seed=4, world=world, workers=1,
                      progress=False)
    assert report.written == 1
    steps = pq.read_table(tmp_path / "ds" / "steps" / "part-00000.parquet")
    assert steps.num_rows > 0 and np.isfinite(steps.column("x").to_numpy()).all()


def test_the_plan_dictionary_learns_first_arrivals_of_a_dynamic_order(tmp_path):
    """A re-planned order may pass home twice; Dictionary 1 fits on first arrivals.

    Before, the repeated home made the relabelled order start at node 1 and
    `gdbn train` refused the dynamic world's 1000-mission dataset (dataset
    seed 0 holds such orders, e.g. mission 950: [0, 3, 6, 7, 1, 4, 8, 10, 9,
    2, 0, 5]); the small dataset here checks the fit end to end.
    """
    from gdbn.datasets.generate import generate
    from gdbn.models.plan import PlanDictionary
    from gdbn.models.plan.data import _first_visits

    np.testing.assert_array_equal(_first_visits(np.array([0, 3, 1, 0, 2])), [0, 3, 1, 2])
    np.testing.assert_array_equal(
        _first_visits(np.array([0, 3, 6, 7, 1, 4, 8, 10, 9, 2, 0, 5])),
        [0, 3, 6, 7, 1, 4, 8, 10, 9, 2, 5])
    static = np.array([0, 2, 3, 1])
    assert _first_visits(static) is static  # a permutation is kept as it is
    from gdbn.datasets.storage import load_dataset
    from gdbn.models.plan.data import expert_plans

    generate(tmp_path / "ds", missions=6, seed=4, world=_dynamic_world(), workers=1,
             progress=False)
    dataset = load_dataset(tmp_path / "ds")
    plans = expert_plans(dataset)
    assert all(o[0] == 0 and sorted(o.tolist()) == list(range(len(o))) for _, o in plans)
    assert PlanDictionary().fit_dataset(dataset).n_missions_ == len(plans) > 0
