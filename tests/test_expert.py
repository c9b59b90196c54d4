"""The expert optimizer: eq. (7) tours, evasive H1 legs, resampling, demonstrations."""

import itertools
import math

import numpy as np
import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st

from gdbn.datasets.channel import Channel
from gdbn.datasets.expert import (
    Demonstration,
    ExpertPlanner,
    expert_demonstrations,
    resample_polyline,
)
from gdbn.datasets.expert.polyline import _segment_samples
from gdbn.datasets.expert.radio import _gated_segment_interference, _RadioField
from gdbn.datasets.generator import random_scenario
from gdbn.datasets.scenario import parse_scenario
from gdbn.datasets.tour import tour_cost


def scenario(targets, jammers=(), start=(500.0, 0.0), channel=None, **extra):
    data = {
        "schema": 1,
        "seed": 3,
        "uav": {"start": list(start)},
        "targets": [t if isinstance(t, dict) else {"position": list(t)} for t in targets],
        "jammers": [dict(j) for j in jammers],
        "channel": dict(channel or {}),
        **extra,
    }
    return parse_scenario(data)


def jammer(x, y, power_w=0.5, radius_m=50.0, **extra):
    return {"position": [x, y], "power_w": power_w, "radius_m": radius_m, **extra}


def truth(sc, path_xy):
    return Channel(sc).evaluate(torch.as_tensor(path_xy))


# Seeded benchmark-like set: N = 10 regions, J = 1..5 jammers on the H0 tour.
SEEDED = [(10, 1 + k % 5, 10_000 + k) for k in range(20)]


@pytest.fixture(scope="module")
def seeded_demos():
    out = []
    for n, j, seed in SEEDED:
        sc = random_scenario(n, j, seed)
        out.append((sc, *expert_demonstrations(sc)))
    return out


# --------------------------------------------------------------------------- resampling


def reference_point(poly, s):
    """Point at arc length s along poly, by walking its segments (independent of the code)."""
    for p, q in zip(poly[:-1], poly[1:], strict=True):
        seg = math.dist(p, q)
        if s <= seg and seg > 0:
            return p + (q - p) * (s / seg)
        s -= seg
    return poly[-1]


polylines = st.lists(
    st.tuples(st.floats(-200, 200), st.floats(-200, 200)), min_size=1, max_size=6
).map(lambda v: np.array(v, dtype=float))


@given(poly=polylines, step=st.floats(0.05, 60.0))
def test_resample_polyline_properties(poly, step):
    out = resample_polyline(poly, step)
    assert out.ndim == 2 and out.shape[1] == 2
    np.testing.assert_array_equal(out[0], poly[0])
    np.testing.assert_array_equal(out[-1], poly[-1])
    # np.hypot, as the code: np.linalg.norm underflows to 0 for denormal gaps
    length = float(np.hypot(*np.diff(poly, axis=0).T).sum()) if len(poly) > 1 else 0.0
    if length == 0.0:
        assert len(out) == 1
        return
    n_inner = sum(
        1 for k in range(int(length / step) + 2) if k == 0 or k * step < length - 1e-9 * step
    )
    assert len(out) == n_inner + 1
    # a tiny step gives thousands of points: check an even subset against the walk
    for k in np.unique(np.linspace(1, len(out) - 2, 60).astype(int)) if len(out) > 2 else ():
        np.testing.assert_allclose(out[k], reference_point(poly, k * step), atol=1e-9)
    # only the last gap is shorter than a step, and it is never a zero-length duplicate
    last_gap = length - (len(out) - 2) * step
    assert 0 < last_gap <= step * (1 + 1e-9)


def test_resample_straight_segment_spacing_is_exact():
    out = resample_polyline(np.array([[0.0, 0.0], [10.5, 0.0]]), 1.0)
    np.testing.assert_allclose(np.diff(out[:, 0])[:-1], 1.0)
    assert out[-1, 0] == 10.5 and len(out) == 12


def test_resample_errors_name_the_parameter():
    with pytest.raises(ValueError, match="step_m: expected a positive finite number"):
        resample_polyline(np.zeros((2, 2)), 0.0)
    with pytest.raises(ValueError, match=r"poly: expected an array of shape \(K, 2\)"):
        resample_polyline(np.zeros((3, 3)), 1.0)
    with pytest.raises(ValueError, match="poly: expected finite coordinates"):
        resample_polyline(np.array([[0.0, np.nan]]), 1.0)


def test_segment_samples_match_resample_polyline():
    rng = np.random.default_rng(0)
    p0 = rng.uniform(0, 100, (20, 2))
    p1 = rng.uniform(0, 100, (20, 2))
    p1[3] = p0[3]  # zero-length edge
    pts, seg = _segment_samples(p0, p1, 1.7)
    for e in range(20):
        np.testing.assert_allclose(pts[seg == e], resample_polyline(np.stack([p0[e], p1[e]]), 1.7))


@pytest.mark.parametrize("step", [1.0, 0.7, 3.0])
def test_gated_segment_interference_equals_the_full_sweep(step):
    jams = [jammer(400, 400, 1.0), jammer(600, 500, 0.2, 80.0), jammer(420, 470, 0.5, 30.0)]
    sc = scenario([(300.0, 300.0)], jams, uav={"step_m": step})
    f = _RadioField(sc)
    rng = np.random.default_rng(2)
    p0 = rng.uniform(250, 750, (200, 2))
    p1 = rng.uniform(250, 750, (200, 2))
    p1[:5] = p0[:5]  # zero-length edges
    p0[5], p1[5] = [300.0, 450.0], [500.0, 450.0]  # grazes the first disk at 50 m
    pts, seg = _segment_samples(p0, p1, step)
    full = np.bincount(seg, weights=f.interference_w(pts).sum(-1), minlength=200)
    fast = _gated_segment_interference(p0, p1, step, f)
    np.testing.assert_allclose(fast, full, rtol=1e-12, atol=0)
    assert (full > 0).sum() > 20


# --------------------------------------------------------------------------- channel twin


@pytest.mark.parametrize(
    "channel",
    [{}, {"jamming": "physical"}, {"los": {"model": "elevation"}, "path_loss_exponent": 2.3}],
)
def test_radio_field_matches_channel(channel):
    jams = [jammer(400, 400, 1.0), jammer(100, 700, 0.2, 80.0)]
    sc = scenario([(300.0, 300.0)], jams, channel=channel)
    xy = np.random.default_rng(1).uniform(0, 1000, (500, 2))
    xy[:3] = [[400, 400], [430, 440], [100, 780]]
    trace = truth(sc, xy)
    f = _RadioField(sc)
    inter, viol = f.evaluate(xy)
    # the objective's summand is the interference the SINR feels (issue 13):
    # the disks' under gated jamming, every jammer's under physical jamming
    np.testing.assert_allclose(inter, trace.effective_interference_w.numpy(), rtol=1e-12)
    np.testing.assert_allclose(f.interference_w(xy, gated=f.gated).sum(-1), inter, rtol=1e-12)
    sinr = 10 * np.log10(f.signal_w(xy) / (inter + f.noise_w))
    np.testing.assert_allclose(sinr, trace.sinr_db.numpy(), rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(viol, trace.sinr_db.numpy() < sc.channel.sinr_min_db)


# --------------------------------------------------------------------------- tours and costs


def test_edge_costs_of_eq7():
    sc = random_scenario(8, 3, seed=42)
    planner = ExpertPlanner(sc)
    nodes = planner.nodes_xy
    c0, c1 = planner.edge_costs(0), planner.edge_costs(1)
    for c in (c0, c1):
        np.testing.assert_allclose(c, c.T)
        assert np.all(np.diag(c) == 0)
    np.testing.assert_allclose(c0, np.linalg.norm(nodes[:, None] - nodes[None], axis=-1))
    lam1, lam2 = sc.objective.lambda_distance, sc.objective.lambda_interference
    assert (c1 > c0 * lam1 + 1e-9).any()  # jammers sit on H0 legs
    for i, j in [(0, 1), (2, 5), (3, 7), (4, 6)] + [tuple(np.argwhere(c1 > c0 + 1e-6)[0])]:
        samples = resample_polyline(nodes[[min(i, j), max(i, j)]], sc.uav.step_m)
        felt = truth(sc, samples).total_interference_w.item()
        assert c1[i, j] == pytest.approx(lam1 * c0[i, j] + lam2 * felt, rel=1e-12)


def test_h1_tour_costs_no_more_than_h0_order_under_h1_costs():
    for seed in range(30, 45):
        planner = ExpertPlanner(random_scenario(10, 4, seed))
        c1 = planner.edge_costs(1)
        t0, t1 = planner.tour(0), planner.tour(1)
        assert t1[0] == 0 and sorted(t1.tolist()) == list(range(11))
        assert tour_cost(t1, c1) <= tour_cost(t0, c1) + 1e-9


def test_tour_uses_only_targets_live_at_step_zero():
    sc = scenario(
        [(200.0, 200.0), {"position": [800.0, 800.0], "appear_step": 50}, (700.0, 300.0)]
    )
    planner = ExpertPlanner(sc, replan=False)
    for h in (0, 1):
        assert sorted(planner.tour(h).tolist()) == [0, 1, 3]
    demo = planner.demonstrate(1)
    assert sorted(demo.target_at[demo.target_at >= 0].tolist()) == [0, 2]
    # re-planning (the default) keeps the step-0 tour and visits the late target too
    replanned = ExpertPlanner(sc)
    assert sorted(replanned.tour(1).tolist()) == [0, 1, 3]
    assert sorted(replanned.demonstrate(1).target_at[replanned.demonstrate(1).target_at >= 0]
                  .tolist()) == [0, 1, 2]


# --------------------------------------------------------------------------- demonstrations


def check_structure(sc, demo: Demonstration):
    order = demo.order
    n_legs = len(order)
    start = np.asarray(sc.start)
    assert order[0] == 0
    np.testing.assert_array_equal(demo.path_xy[0], start)
    np.testing.assert_array_equal(demo.path_xy[-1], start)
    t = demo.n_steps
    for name in ("leg", "leg_jammer", "target_at", "sinr_db", "interference_w"):
        assert getattr(demo, name).shape == (t,), name
    assert demo.path_xy.dtype == np.float64 and demo.leg.dtype == np.int64
    assert np.all(np.diff(demo.leg) >= 0) and demo.leg[0] == 0 and demo.leg[-1] == n_legs - 1
    # every live target is reached once, exactly at its position, at the end of its leg
    reached = demo.target_at[demo.target_at >= 0]
    assert sorted(reached.tolist()) == sorted((order[1:] - 1).tolist())
    for idx in np.flatnonzero(demo.target_at >= 0):
        np.testing.assert_array_equal(demo.path_xy[idx], sc.targets[demo.target_at[idx]].position)
        k = demo.leg[idx]
        assert order[(k + 1) % n_legs] == demo.target_at[idx] + 1
        assert idx == np.flatnonzero(demo.leg == k)[-1]
    # points are step_m apart (Euclidean <= along-path), each leg's last gap shorter
    gaps = np.linalg.norm(np.diff(demo.path_xy, axis=0), axis=1)
    assert np.all(gaps <= sc.uav.step_m * (1 + 1e-9))
    length = sum(
        np.linalg.norm(np.diff(w, axis=0), axis=1).sum() for w in demo.waypoints
    )
    assert demo.length_m == pytest.approx(length)
    # H0 is measured in the nominal (jammer-free) world, H1 in the true one
    world = sc if demo.hypothesis == 1 else sc.model_copy(update={"jammers": []})
    trace = truth(world, demo.path_xy)
    np.testing.assert_allclose(demo.sinr_db, trace.sinr_db.numpy())
    assert demo.feasible == bool((trace.sinr_db >= sc.channel.sinr_min_db).all())
    if demo.hypothesis == 0:
        assert demo.total_interference_w == 0.0


def test_h0_flies_straight_legs_of_its_tour(seeded_demos):
    for sc, d0, _ in seeded_demos:
        check_structure(sc, d0)
        assert d0.hypothesis == 0
        np.testing.assert_array_equal(d0.order, d0.tour)
        assert not d0.leg_evasive.any() and np.all(d0.leg_jammer == -1)
        # straight legs: exactly step_m apart, restarting at every region
        ends = [0] + [int(np.flatnonzero(d0.leg == k)[-1]) for k in range(len(d0.order))]
        for lo, hi in itertools.pairwise(ends):
            gaps = np.linalg.norm(np.diff(d0.path_xy[lo : hi + 1], axis=0), axis=1)
            np.testing.assert_allclose(gaps[:-1], sc.uav.step_m, rtol=1e-9)
            assert 0 < gaps[-1] <= sc.uav.step_m * (1 + 1e-9)


def test_h1_keeps_h0_order_and_visits_every_target(seeded_demos):
    for sc, d0, d1 in seeded_demos:
        check_structure(sc, d1)
        assert d1.hypothesis == 1
        np.testing.assert_array_equal(d1.order, d0.order)
        assert len(d1.tour) == len(d0.order)


def test_h1_has_zero_interference_and_keeps_sinr_floor(seeded_demos):
    # random_scenario keeps regions and the start out of every disk (+10 m) and
    # the disks apart, so a disk-free path always exists.
    for sc, d0, d1 in seeded_demos:
        trace = truth(sc, d1.path_xy)
        assert trace.total_interference_w.item() == 0.0
        assert not trace.any_jammed.any()
        assert bool((trace.sinr_db >= sc.channel.sinr_min_db).all())
        assert d1.feasible and d1.total_interference_w == 0.0
        assert d0.feasible  # H0 is the nominal world
        # the generator drops jammers on H0 legs: the straight H0 path is jammed
        assert truth(sc, d0.path_xy).any_jammed.any()


def test_h1_length_within_three_percent_of_h0(seeded_demos):
    ratios = [d1.length_m / d0.length_m for _, d0, d1 in seeded_demos]
    assert min(ratios) >= 1.0 - 1e-9
    assert np.mean(ratios) <= 1.03


def test_leg_jammer_labels_evasive_legs(seeded_demos):
    for sc, _, d1 in seeded_demos:
        for k, evasive in enumerate(d1.leg_evasive):
            labels = d1.leg_jammer[d1.leg == k]
            if not evasive:
                assert np.all(labels == -1)
                continue
            crossed = d1.leg_jammers[k]
            assert crossed and set(labels.tolist()) <= set(crossed)
            # the straight leg really crosses those disks
            a, b = d1.waypoints[k][0], d1.waypoints[k][-1]
            straight = resample_polyline(np.stack([a, b]), sc.uav.step_m)
            jammed = truth(sc, straight).jammed.numpy().any(0)
            assert set(np.flatnonzero(jammed).tolist()) == set(crossed)


def test_no_jammers_h1_equals_h0():
    sc = random_scenario(7, 0, seed=9)
    d0, d1 = expert_demonstrations(sc)
    np.testing.assert_array_equal(d0.path_xy, d1.path_xy)
    np.testing.assert_array_equal(d0.tour, d1.tour)
    assert d0.feasible and d1.feasible and not d1.leg_evasive.any()


def test_overlapping_disks_are_circumvented_as_a_union():
    # three overlapping disks straddle the only leg pair's straight line
    sc = scenario(
        [(500.0, 700.0)],
        [jammer(500, 300, radius_m=60.0), jammer(560, 340, radius_m=60.0), jammer(470, 380)],
    )
    d0, d1 = expert_demonstrations(sc)
    assert truth(sc, d0.path_xy).any_jammed.any()
    trace = truth(sc, d1.path_xy)
    assert trace.total_interference_w.item() == 0.0 and d1.feasible
    check_structure(sc, d1)
    # shorter than going around a box that holds all three disks
    assert d1.length_m < d0.length_m + 4 * 120.0


def test_endpoint_inside_a_disk_is_flagged_and_completes():
    sc = scenario([(300.0, 400.0), (700.0, 500.0)], [jammer(310.0, 390.0, power_w=1.0)])
    d0, d1 = expert_demonstrations(sc)
    assert not d1.feasible
    check_structure(sc, d1)
    bad = np.flatnonzero(d1.sinr_db < sc.channel.sinr_min_db)
    # only the exposure around the region inside the disk: in, and back out (radially)
    r = sc.jammers[0].radius_m
    assert len(bad) <= 2 * (r + 2) / sc.uav.step_m
    assert np.all(np.linalg.norm(d1.path_xy[bad] - [310.0, 390.0], axis=1) <= r)
    assert d1.total_interference_w <= truth(sc, d0.path_xy).total_interference_w.item()


def test_enclosed_region_falls_back_to_fewest_violations():
    # eight overlapping disks ring a region: no disk-free path exists, so the grid
    # planner crosses the ring where it is thinnest (a 77 m chord between two disks).
    ang = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    ring = np.array([500.0, 500.0]) + 120.0 * np.stack([np.cos(ang), np.sin(ang)], 1)
    sc = scenario(
        [(500.0, 500.0), (800.0, 800.0)],
        [jammer(float(x), float(y), power_w=1.0, radius_m=60.0) for x, y in ring],
    )
    d0, d1 = expert_demonstrations(sc)
    check_structure(sc, d1)
    assert not d1.feasible
    chord = 2 * math.sqrt(60.0**2 - (120.0 * math.sin(math.pi / 8)) ** 2)
    assert (d1.sinr_db < sc.channel.sinr_min_db).sum() <= 2 * (chord + 2 * 4.0) / sc.uav.step_m
    straight = truth(sc, d0.path_xy).sinr_db.numpy()
    assert (d1.sinr_db < sc.channel.sinr_min_db).sum() < (straight < sc.channel.sinr_min_db).sum()


def test_tangent_paths_are_disk_free_and_no_longer_than_grid_paths():
    # Seeded random layouts of 2-6 possibly overlapping disks: the tangent-graph path
    # never enters a (margin-grown) disk and is never longer than the grid's path.
    rng = np.random.default_rng(0)
    for _ in range(6):
        m = int(rng.integers(2, 7))
        cs, rs = rng.uniform(300, 700, (m, 2)), rng.uniform(30, 90, m)
        sc = scenario(
            [(500.0, 500.0)],
            [jammer(float(c[0]), float(c[1]), 1.0, float(r)) for c, r in zip(cs, rs, strict=True)],
        )
        planner = ExpertPlanner(sc, grid_m=2.0)
        while True:
            a, b = rng.uniform(100, 900, (2, 2))
            clear = np.linalg.norm(np.stack([a, b])[:, None] - cs, axis=-1) > rs + 3
            if clear.all():
                break
        tangent = planner._tangent_path(a, b, np.arange(m))
        pts = resample_polyline(tangent, 1.0)
        gap = np.linalg.norm(pts[:, None] - cs, axis=-1) - rs
        assert gap.min() >= planner.margin_m - 2 * planner.arc_tol_m
        grid = planner._grid_path(a, b)
        assert planner._score(grid)[0] == 0
        length = np.linalg.norm(np.diff(tangent, axis=0), axis=1).sum()
        assert length <= np.linalg.norm(np.diff(grid, axis=0), axis=1).sum() + 1e-6


def test_evasive_leg_endpoints_and_clear_leg_stays_straight():
    sc = scenario([(500.0, 800.0)], [jammer(505.0, 400.0)])
    planner = ExpertPlanner(sc)
    a, b = np.array([500.0, 0.0]), np.array([500.0, 800.0])
    poly = planner.evasive_leg(a, b)
    np.testing.assert_array_equal(poly[0], a)
    np.testing.assert_array_equal(poly[-1], b)
    assert len(poly) > 2
    d = np.linalg.norm(resample_polyline(poly, 1.0) - [505.0, 400.0], axis=1)
    assert d.min() >= 50.0 + planner.margin_m - 2 * planner.arc_tol_m
    # exact shortest path around one disk of radius R (a, b outside, symmetric-ish):
    # two tangents and an arc; the planner's length is at most that (it is that).
    rr = 50.0 + planner.margin_m
    def around(p):
        dist = np.linalg.norm(p - [505.0, 400.0])
        return math.sqrt(dist**2 - rr**2), math.acos(rr / dist)
    (ta, ba), (tb, bb) = around(a), around(b)
    angle_ab = math.pi - math.atan2(5, 400) - math.atan2(5, 400)  # angle a-c-b seen from c
    exact = ta + tb + rr * (angle_ab - ba - bb)
    length = np.linalg.norm(np.diff(poly, axis=0), axis=1).sum()
    assert length == pytest.approx(exact, rel=1e-4)
    clear = planner.evasive_leg([100.0, 100.0], [100.0, 900.0])
    assert clear.shape == (2, 2)
    with pytest.raises(ValueError, match="a_xy: expected 2 finite coordinates"):
        planner.evasive_leg([1.0, 2.0, 3.0], [0.0, 0.0])


def test_weak_jammer_may_be_crossed_when_cheaper():
    # A 1 mW jammer leaves SINR above Gamma_min inside its disk; with a small
    # lambda_interference crossing costs less than a detour.
    sc = scenario(
        [(500.0, 800.0)], [jammer(500.0, 400.0, power_w=0.001)],
        objective={"lambda_interference": 1.0},
    )
    d0, d1 = expert_demonstrations(sc)
    assert d1.feasible and not d1.leg_evasive.any()
    np.testing.assert_array_equal(d1.path_xy, d0.path_xy)
    sc2 = scenario(
        [(500.0, 800.0)], [jammer(500.0, 400.0, power_w=0.001)],
        objective={"lambda_interference": 1e9},
    )
    d1b = ExpertPlanner(sc2).demonstrate(1)
    assert d1b.feasible and d1b.total_interference_w == 0.0 and d1b.leg_evasive.any()


def test_physical_model_never_worse_than_straight():
    data = random_scenario(6, 2, seed=5).to_dict()
    data["channel"] = {"jamming": "physical", "sinr_min_db": -20.0}
    data["objective"] = {"lambda_interference": 2e5}
    sc = parse_scenario(data)
    d0, d1 = expert_demonstrations(sc)
    check_structure(sc, d1)
    np.testing.assert_array_equal(d1.order, d0.order)
    tr = truth(sc, d0.path_xy)
    straight = sc.objective.lambda_distance * d0.length_m + (
        sc.objective.lambda_interference * tr.total_interference_w.item()
    )
    assert d1.objective <= straight * (1 + 1e-9)


def test_moving_and_late_jammers_are_planned_at_step_zero():
    sc = scenario(
        [(500.0, 800.0)],
        [jammer(505.0, 400.0, velocity_mps=(0.5, 0.0), active_from_step=300)],
    )
    d1 = ExpertPlanner(sc).demonstrate(1)
    assert d1.leg_evasive[0]
    check_structure(sc, d1)
    assert np.linalg.norm(d1.path_xy - [505.0, 400.0], axis=1).min() > 50.0


def test_parameter_errors():
    sc = random_scenario(3, 1, seed=1)
    with pytest.raises(ValueError, match="hypothesis: expected 0 or 1, got 2"):
        ExpertPlanner(sc).tour(2)
    with pytest.raises(ValueError, match="hypothesis: expected 0 or 1, got True"):
        ExpertPlanner(sc).demonstrate(True)
    with pytest.raises(ValueError, match="grid_m: expected a positive finite number, got -1"):
        ExpertPlanner(sc, grid_m=-1)
    with pytest.raises(ValueError, match="margin_m: expected a finite number >= 0"):
        ExpertPlanner(sc, margin_m=float("nan"))
    with pytest.raises(ValueError, match="arc_tol_m: expected less than margin_m"):
        ExpertPlanner(sc, margin_m=0.5, arc_tol_m=0.6)
    with pytest.raises(ValueError, match="scenario: expected a Scenario, got dict"):
        ExpertPlanner(sc.to_dict())


def test_a_disk_at_the_border_is_passed_on_the_inside_of_the_area():
    # The leg from the CBS (500, 0) to (200, 60) cuts a disk whose lower side
    # lies outside the area; the tangent path around that side would be clipped
    # by the env into the disk, so the expert must go round the inner side.
    from gdbn.datasets.scenario import parse_scenario
    from gdbn.inference.baselines import fly_expert

    s = parse_scenario({
        "schema": 1,
        "targets": [{"position": [200.0, 60.0]}, {"position": [800.0, 400.0]}],
        "jammers": [{"position": [420.0, 30.0], "power_w": 1.0, "radius_m": 50.0}],
    })
    demo = ExpertPlanner(s).demonstrate(1)
    assert (demo.path_xy >= -1e-6).all() and (demo.path_xy <= 1000 + 1e-6).all()
    record = fly_expert(s)
    assert record.complete and record.total_interference_w == 0.0 and record.jammed_steps == 0
