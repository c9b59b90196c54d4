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


# ------------------------------------------------- closed-loop pricing of the disks


def _dense(poly, n=600):
    poly = np.asarray(poly, dtype=float)
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(poly, axis=0).T))])
    t = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(t, s, poly[:, 0]), np.interp(t, s, poly[:, 1])], -1)


def _lengths(paths):
    return np.array([np.hypot(*np.diff(p, axis=0).T).sum() for p in paths])


def test_exit_m_is_recorded_and_none_restores_open_loop_pricing(world):
    assert ActiveInferenceAgent(world).get_params()["exit_m"] == 2.0
    assert ActiveInferenceAgent(world, exit_m=None).get_params()["exit_m"] is None
    assert ActiveInferenceAgent(world).get_params()["inside_mass_min"] == 0.5
    assert ActiveInferenceAgent(world, inside_mass_min=None).get_params()["inside_mass_min"] is None


def test_closed_loop_penalty_matches_the_geometry_of_one_known_disk():
    from gdbn.inference.agent.pricing import _closed_loop_penalty

    one = (np.zeros((1, 2)), np.ones(1), np.full(1, 50.0))
    paths = np.stack([
        _dense([[-100.0, 0.0], [100.0, 0.0]]),  # through the centre
        _dense([[-100.0, 60.0], [100.0, 60.0]]),  # clear of the disk
        _dense([[-10.0, 0.0], [-10.0, 100.0], [100.0, 100.0]]),  # starts inside
    ])
    pen, exposure = _closed_loop_penalty(paths, _lengths(paths), *one, per_m=10.0, exit_m=2.0)
    # entered at x = -50: 2 m inside, then round the disk (arc 2 pi / 3 r, tangent
    # sqrt(100^2 - 50^2)) instead of the remaining 150 m
    around = 50.0 * 2.0 * np.pi / 3.0 + np.sqrt(100.0**2 - 50.0**2)
    assert pen[0] == pytest.approx(10.0 * 2.0 + 50.0 + around - 200.0, abs=1.0)
    assert pen[1] == 0.0 and exposure[1] == 0.0
    # from inside: every metre until the first exit is flown and priced
    assert pen[2] == pytest.approx(10.0 * np.sqrt(50.0**2 - 10.0**2), rel=0.02)
    # the open-loop exposure is the chord, as path_risk counts it
    assert exposure[0] == pytest.approx(100.0, abs=1.0)
    assert exposure[2] == pytest.approx(np.sqrt(50.0**2 - 10.0**2), abs=1.0)


def test_closed_loop_exposure_equals_path_risk():
    import torch

    from gdbn.inference.agent.pricing import _closed_loop_penalty
    from gdbn.models.motion import path_risk

    rng = np.random.default_rng(7)
    xy = rng.normal(0.0, 15.0, size=(500, 2))
    w = rng.uniform(0.1, 1.0, 500)
    w /= w.sum()
    r = np.full(500, 50.0)
    ys = np.linspace(-90, 90, 25)
    paths = np.stack([_dense([[-200.0, y], [200.0, y + 10.0]], 300) for y in ys])
    _, exposure = _closed_loop_penalty(paths, _lengths(paths), xy, w, r, per_m=60.0, exit_m=2.0)
    ref = path_risk(torch.from_numpy(paths), torch.from_numpy(xy), torch.from_numpy(w),
                    torch.from_numpy(r)).exposure_m.numpy()
    np.testing.assert_allclose(exposure, ref, rtol=1e-4, atol=1e-3)


def test_an_arc_posterior_is_skimmed_closed_loop_and_cleared_open_loop():
    """After one boundary crossing the jammer sits on an arc: clearing it all is a wide detour."""
    from gdbn.inference.agent.geometry import _arc_path
    from gdbn.inference.agent.pricing import _closed_loop_penalty
    from gdbn.models.motion import path_risk

    r = 50.0
    entry, start, goal = np.array([0.0, 0.0]), np.array([-2.0, 0.0]), np.array([300.0, 0.0])
    phi = np.linspace(-np.pi / 2, np.pi / 2, 181)[1:-1]  # centres ahead of the entry point
    centres = entry + r * np.stack([np.cos(phi), np.sin(phi)], -1)
    w = np.cos(phi) / np.cos(phi).sum()  # the crescent a 1 m step leaves is cos(phi) thick
    radius = np.full(len(phi), r)
    # one family of detours to the left: around the disk of each hypothesis at 1.05 r
    paths = [_arc_path(start, goal, c, 1.05 * r, -1.0) for c in centres]  # passing above
    paths = np.stack([_dense(p, 800) for p in paths if p is not None])
    lengths = _lengths(paths)
    per_m = 62.5  # violation price plus interference of a 0.5 W jammer at 200 m
    pen, exposure = _closed_loop_penalty(paths, lengths, centres, w, radius, per_m, exit_m=2.0)
    closed = int(np.argmin(lengths + pen))
    opened = int(np.argmin(lengths + per_m * exposure))
    hit = path_risk(paths[[closed]], centres, w, radius).p_enter.numpy()[0]
    # open loop: clear (nearly) the whole arc; closed loop: a markedly shorter
    # path that risks one short re-entry where little of the posterior lies
    assert exposure[opened] < 1.0  # of chords up to 100 m
    assert lengths[closed] < lengths[opened] - 50.0
    assert 0.05 < hit < 0.6


def test_the_detour_after_an_entry_stays_in_the_area():
    # A disk whose gap to the area's bottom edge is closed (centre 46.55 m up,
    # radius 50 m): a path entering it from the east along the edge cannot
    # turn round the disk's south side (outside the area) but only the far,
    # north way. Priced as if the short south way were open, the path along
    # the edge through the disk looked cheap from just outside it and the UAV
    # dithered there for 400 steps (paper suite J7, scenario 1 012 017).
    from gdbn.inference.agent.pricing import _around_disk_m, _closed_loop_penalty

    c, r = np.array([[548.87, 46.55]]), np.array([50.0])
    x, g = np.array([[567.2, 0.0]]), np.array([[500.0, 0.0]])
    short = _around_disk_m(x, g, c, r)
    kept = _around_disk_m(x, g, c, r, area_m=(1000.0, 1000.0))
    assert short[0] < 80.0  # round the south side, outside the area
    assert kept[0] > 200.0  # round the north side, inside it
    # far from every edge the area changes nothing
    far = np.array([[600.0, 600.0]])
    np.testing.assert_array_equal(
        _around_disk_m(x + 500.0, g + 500.0, far, r),
        _around_disk_m(x + 500.0, g + 500.0, far, r, area_m=(2000.0, 2000.0)))
    # in the penalty: the path along the edge through the disk is priced with the long detour
    path = _dense([[568.0, 0.0], [500.0, 0.0]])[None]
    one = (c, np.ones(1), r)
    open_pen, _ = _closed_loop_penalty(path, _lengths(path), *one, per_m=10.0, exit_m=2.0)
    held_pen, _ = _closed_loop_penalty(path, _lengths(path), *one, per_m=10.0, exit_m=2.0,
                                       area_m=(1000.0, 1000.0))
    assert held_pen[0] > open_pen[0] + 100.0


@pytest.mark.slow
def test_coming_back_into_the_disk_one_started_in_is_priced_in_full():
    # Inside a disk, retracing to the last clear point and then flying back
    # through it must not be priced as a fresh entry (exit_m plus a detour):
    # the UAV knows it is in that disk, so every metre back inside counts.
    # (Priced as a fresh entry, the retrace-and-return word won at every step
    # and the UAV dithered on the spot inside a disk for hundreds of steps.)
    from gdbn.inference.agent.pricing import _closed_loop_penalty

    one = (np.zeros((1, 2)), np.ones(1), np.full(1, 50.0))
    paths = np.stack([
        _dense([[49.0, 0.0], [51.0, 0.0], [-100.0, 0.0]]),  # out, then back through
        _dense([[49.0, 0.0], [51.0, 0.0], [51.0, 100.0]]),  # out and away
    ])
    pen, _ = _closed_loop_penalty(paths, _lengths(paths), *one, per_m=10.0, exit_m=2.0)
    assert pen[0] > 10.0 * 95.0  # ~100 m back inside, each priced
    assert pen[1] < 10.0 * 2.0


def test_closed_loop_pricing_shortens_seeded_flights(world):
    # Seeded regression of the closed-loop price and the graded detours: on
    # these eight missions they cut 298 m of detours in all (20287 -> 19989 m
    # when written) for a few more jammed steps (48 -> 55). Without the
    # consistency with unexplained jams (inside_mass_min=None) it was
    # 20000 m for 97 jammed steps, 45 of them on mission 500_105.
    old_m = new_m = 0.0
    old_jammed = new_jammed = 0
    for seed in range(500_101, 500_109):
        s = random_scenario(6, 3, seed=seed)
        old = ActiveInferenceAgent(world, n_particles=300, seed=0, exit_m=None,
                                   skim_quantiles=()).fly(s)
        new = ActiveInferenceAgent(world, n_particles=300, seed=0).fly(s)
        assert old.complete and new.complete
        old_m, new_m = old_m + old.path_length_m, new_m + new.path_length_m
        old_jammed, new_jammed = old_jammed + old.jammed_steps, new_jammed + new.jammed_steps
    assert new_m < old_m - 200.0
    assert new_jammed <= old_jammed + 15


def test_unexplained_jam_is_not_hugged(world):
    # Mission 500_105: after a few boundary crossings the posterior of one
    # jammer is a compact patch ~23 m beside the true disk and the jams along
    # its rim are left as outliers. Priced by that posterior alone, the path
    # hugging the patch looked clear and the UAV flew 34 steps along the
    # inside of the true disk (45 jammed steps in all, against 7 open loop).
    # Grown to contain the jams it has seen, the disk is left (8 jammed steps,
    # 2255 m when written).
    s = random_scenario(6, 3, seed=500_105)
    new = ActiveInferenceAgent(world, n_particles=300, seed=0).fly(s)
    assert new.complete
    assert new.jammed_steps <= 14
    assert new.path_length_m < 2300.0  # the closed-loop time gain is kept (open loop: 2304 m)


# ------------------------------------------------- the agent as a scikit-learn estimator


def test_agent_is_a_scikit_learn_estimator_whose_clone_shares_the_world(world):
    import inspect

    from sklearn.base import BaseEstimator, clone

    agent = ActiveInferenceAgent(world, n_particles=300, scales=[1.1, 1.3], seed=4)
    assert isinstance(agent, BaseEstimator)
    params = agent.get_params(deep=False)
    assert set(params) == set(inspect.signature(ActiveInferenceAgent).parameters)
    # the constructor stores its arguments as given (no conversion, no checks)
    assert params["scales"] == [1.1, 1.3] and params["world_model"] is world
    twin = clone(agent)
    assert twin is not agent and twin.world_model is world  # the fitted world is shared
    assert twin.get_params(deep=False) == params
    assert agent.set_params(exit_m=None, seed=5) is agent
    assert agent.get_params()["exit_m"] is None and agent.seed == 5
    assert twin.get_params()["exit_m"] == 2.0  # the clone's settings are its own


def test_settings_record_is_unchanged_by_the_estimator_api(world):
    rec = ActiveInferenceAgent(world, n_particles=50, seed=2, scales=[1.05]).fly(
        random_scenario(3, 0, seed=100_031)
    )
    assert rec.extra["agent"] == {
        "seed": 2, "n_particles": 50, "n_plan_samples": 16, "plan_rounds": 2,
        "scales": [1.05], "replan_every": 4, "violation_cost_m": 50.0,
        "switch_margin_m": 10.0, "rescue_after_steps": 10, "rescue_exposure_m": 2.0,
        "exit_m": 2.0, "skim_quantiles": [0.1, 0.3, 0.5, 0.7, 0.9], "inside_mass_min": 0.5,
        "epistemic_weight": 60.0, "probe_angle_deg": 5.0,
    }


@pytest.mark.slow
def test_set_params_then_fly_is_the_agent_built_with_those_settings(world):
    from sklearn.base import clone

    # mission 500_101 of the closed-loop regression above: open-loop pricing
    # flies it differently, so the setting visibly reaches the flight
    s = random_scenario(6, 3, seed=500_101)
    agent = ActiveInferenceAgent(world, n_particles=300, seed=0)
    closed = agent.fly(s)
    assert clone(agent).fly(s).trajectory == closed.trajectory  # a clone flies the same
    agent.set_params(exit_m=None, skim_quantiles=())
    opened = agent.fly(s)
    fresh = ActiveInferenceAgent(world, n_particles=300, seed=0, exit_m=None,
                                 skim_quantiles=()).fly(s)
    assert opened.trajectory == fresh.trajectory and opened.extra["agent"] == fresh.extra["agent"]
    assert opened.trajectory != closed.trajectory
    assert opened.extra["agent"]["exit_m"] is None


@pytest.mark.parametrize(
    ("field", "value", "error"),
    [
        ("n_particles", 0, ValueError),
        ("n_particles", 1.5, TypeError),
        ("n_plan_samples", 0, ValueError),
        ("plan_rounds", -1, ValueError),
        ("replan_every", 0, ValueError),
        ("violation_cost_m", -1.0, ValueError),
        ("switch_margin_m", "10", TypeError),
        ("rescue_after_steps", -2, ValueError),
        ("rescue_exposure_m", -0.5, ValueError),
        ("exit_m", -1.0, ValueError),
        ("inside_mass_min", 1.5, ValueError),
        ("scales", (), ValueError),
        ("scales", (1.2, 0.0), ValueError),
        ("scales", "1.2", TypeError),
        ("skim_quantiles", (0.5, 1.2), ValueError),
        ("skim_quantiles", 0.5, TypeError),
        ("seed", -1, ValueError),
        ("world_model", object(), TypeError),
    ],
)
def test_bad_settings_are_stored_and_rejected_naming_the_field_at_fly(world, field, value, error):
    agent = ActiveInferenceAgent(world)
    agent.set_params(**{field: value})  # stored as given, as scikit-learn expects
    assert getattr(agent, field) is value
    with pytest.raises(error, match=field):
        agent.fly(random_scenario(3, 0, seed=100_031))
