"""The one-to-one matching of estimates to jammers, and the posterior spread and 90% region."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gdbn.inference.matching import encountered_jammers, match_estimates, match_flight, rmse
from gdbn.inference.posterior_region import (
    flight_calibration,
    in_credible_region,
    posterior_spread_m,
    tracker_particles,
)

R = 50.0


def test_two_jammers_cannot_share_one_estimate():
    # both true jammers are 10 m and 20 m from the only estimate
    m = match_estimates([[0.0, 0.0], [30.0, 0.0]], [R, R], [[10.0, 0.0]])
    assert m.matched.sum() == 1 and m.estimate_of.tolist() == [0, -1]
    assert m.error_m[0] == pytest.approx(10.0) and math.isnan(m.error_m[1])
    assert m.n_missed == 1 and m.n_spurious == 0
    assert m.rmse_m == pytest.approx(10.0)


def test_one_to_one_beats_nearest_when_it_matches_more():
    # nearest-estimate matching would give estimate 0 to both jammers; the
    # one-to-one match uses estimate 1 for jammer 1 (within its 2-radius gate)
    m = match_estimates([[0.0, 0.0], [30.0, 0.0]], [R, R], [[20.0, 0.0], [-60.0, 0.0]])
    assert m.estimate_of.tolist() == [1, 0]
    assert m.error_m.tolist() == pytest.approx([60.0, 10.0])
    assert m.n_missed == 0 and m.n_spurious == 0


def test_an_estimate_far_from_every_jammer_is_spurious():
    m = match_estimates([[0.0, 0.0]], [R], [[5.0, 0.0], [500.0, 500.0]])
    assert m.estimate_of.tolist() == [0]
    assert m.spurious.tolist() == [False, True] and m.n_spurious == 1


def test_the_gate_is_two_radii_of_the_true_jammer():
    inside = match_estimates([[0.0, 0.0]], [R], [[2 * R, 0.0]])
    outside = match_estimates([[0.0, 0.0]], [R], [[2 * R + 1e-6, 0.0]])
    assert inside.estimate_of.tolist() == [0] and inside.n_spurious == 0
    assert outside.estimate_of.tolist() == [-1] and outside.n_spurious == 1
    assert outside.n_missed == 1 and math.isnan(outside.rmse_m)


def test_an_encountered_jammer_with_no_estimate_is_missed_and_out_of_the_rmse():
    traj = np.array([[0.0, -100.0], [0.0, 0.0], [0.0, 100.0]])
    jam = [[10.0, 0.0], [400.0, 0.0], [-30.0, 0.0]]
    enc = encountered_jammers(traj, jam, [R, R, R])
    assert enc.tolist() == [True, False, True]
    m = match_estimates(jam, [R, R, R], [[12.0, 0.0]], encountered=enc)
    assert m.n_encountered == 2 and m.n_missed == 1 and m.missed.tolist() == [False, False, True]
    assert m.matched_errors_m.tolist() == pytest.approx([2.0])


def test_a_jammer_not_encountered_is_neither_missed_nor_scored():
    m = match_estimates([[0.0, 0.0]], [R], [[3.0, 4.0]], encountered=[False])
    assert m.n_missed == 0 and m.matched_errors_m.size == 0 and math.isnan(m.rmse_m)
    assert m.n_spurious == 0  # an estimate of a real (unencountered) jammer


def test_a_tie_gives_one_estimate_and_is_deterministic():
    # two estimates at the same distance from the only jammer
    runs = [match_estimates([[0.0, 0.0]], [R], [[10.0, 0.0], [-10.0, 0.0]]) for _ in range(3)]
    for m in runs:
        assert m.matched.sum() == 1 and m.error_m[0] == pytest.approx(10.0)
        assert m.n_spurious == 1
    assert len({int(m.estimate_of[0]) for m in runs}) == 1


def test_empty_sides():
    m = match_estimates(np.zeros((0, 2)), [], [[1.0, 2.0]])
    assert m.n_spurious == 1 and m.estimate_of.size == 0
    m = match_estimates([[0.0, 0.0]], [R], [])
    assert m.n_missed == 1 and m.spurious.size == 0
    assert math.isnan(rmse([]))


def test_match_flight_reads_scenario_jammers():
    class J:
        def __init__(self, xy, r):
            self.position, self.radius_m = xy, r

    m = match_flight([[0.0, 0.0], [1.0, 0.0]], [J((0.0, 30.0), R), J((0.0, 300.0), R)],
                     [[0.0, 28.0]])
    assert m.encountered.tolist() == [True, False] and m.error_m[0] == pytest.approx(2.0)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"true_xy": [[0.0, 0.0, 0.0]]}, "true_xy"),
        ({"radii_m": [0.0]}, "radii_m"),
        ({"radii_m": [R, R]}, "radii_m"),
        ({"estimates_xy": [[math.nan, 0.0]]}, "estimates_xy"),
        ({"gate_radii": 0.0}, "gate_radii"),
        ({"encountered": [True, False]}, "encountered"),
    ],
)
def test_bad_input_names_the_parameter(kwargs, match):
    args = {"true_xy": [[0.0, 0.0]], "radii_m": [R], "estimates_xy": [[1.0, 1.0]], **kwargs}
    with pytest.raises(ValueError, match=match):
        match_estimates(**args)


def _brute_force(true_xy, radii, est, gate=2.0):
    """(pairs, summed distance) of the best matching by enumerating every partial injection."""
    diff = np.asarray(true_xy)[:, None, :] - np.asarray(est)[None, :, :]
    d = np.hypot(diff[..., 0], diff[..., 1])
    ok = d <= gate * np.asarray(radii)[:, None]
    best = (0, 0.0)
    n_t, n_e = d.shape
    for perm in itertools.permutations(range(n_e + n_t), n_t):
        # jammer j takes estimate perm[j] when that is a real estimate within the gate
        pairs = [(j, k) for j, k in enumerate(perm) if k < n_e and ok[j, k]]
        cand = (len(pairs), sum(d[j, k] for j, k in pairs))
        if cand[0] > best[0] or (cand[0] == best[0] and cand[1] < best[1] - 1e-9):
            best = cand
    return best


coords = st.floats(0.0, 200.0, allow_nan=False, allow_infinity=False)
point = st.tuples(coords, coords)


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(point, st.floats(10.0, 60.0)), min_size=0, max_size=4),
       st.lists(point, min_size=0, max_size=4))
def test_matching_is_optimal_against_brute_force(jammers, est):
    true_xy = np.array([j[0] for j in jammers], dtype=float).reshape(-1, 2)
    radii = np.array([j[1] for j in jammers], dtype=float)
    m = match_estimates(true_xy, radii, np.array(est, dtype=float).reshape(-1, 2))
    n_pairs, total = _brute_force(true_xy, radii, np.array(est, dtype=float).reshape(-1, 2))
    assert int(m.matched.sum()) == n_pairs
    # 1e-6 m: the distances are summed in a different order
    assert float(np.nansum(m.error_m)) == pytest.approx(total, abs=1e-6)
    # one-to-one, within the gate, and spurious = unmatched estimates
    used = m.estimate_of[m.matched]
    assert len(set(used.tolist())) == used.size
    assert (m.error_m[m.matched] <= 2.0 * radii[m.matched] + 1e-9).all()
    assert m.n_spurious == len(est) - used.size


def _gaussian_cloud(n=20_000, seed=0):
    """Weighted particles of N(mu, cov): proposal N(mu, 4 cov), importance weights."""
    rng = np.random.default_rng(seed)
    mu = np.array([300.0, 500.0])
    cov = np.array([[16.0, 6.0], [6.0, 9.0]])
    xy = rng.multivariate_normal(mu, 4.0 * cov, size=n)
    d = xy - mu
    # log N(x; mu, cov) - log N(x; mu, 4 cov) up to a constant
    lw = -0.5 * np.einsum("pi,ij,pj->p", d, np.linalg.inv(cov), d) * (1.0 - 0.25)
    return rng, mu, cov, xy, lw


def test_spread_of_a_weighted_gaussian_cloud_is_sqrt_trace():
    _, _, cov, xy, lw = _gaussian_cloud()
    x, w = tracker_particles({"xy": xy.tolist(), "log_weights": lw.tolist()})
    # sqrt(tr cov) = 5 m; with an ESS of ~11 000 the weighted estimate is
    # within ~1% (2 % tolerance is about 3 standard errors)
    assert posterior_spread_m(x, w) == pytest.approx(math.sqrt(np.trace(cov)), rel=0.02)


def test_the_90_region_of_a_weighted_gaussian_covers_90_percent_of_its_draws():
    rng, mu, cov, xy, lw = _gaussian_cloud()
    _, w = tracker_particles({"xy": xy.tolist(), "log_weights": lw.tolist()})
    draws = rng.multivariate_normal(mu, cov, size=2000)
    cover = np.mean([in_credible_region(xy, w, p) for p in draws])
    # binomial sd at 0.9 over 2000 draws is 0.0067; 0.025 is ~3.5 sd plus the
    # quantile's own error from the weighted particles
    assert cover == pytest.approx(0.9, abs=0.025)
    assert not in_credible_region(xy, w, mu + np.array([40.0, 0.0]))
    assert in_credible_region(xy, w, mu)


def test_a_collapsed_cloud_covers_only_its_point():
    xy = np.tile([[10.0, 10.0]], (5, 1))
    w = np.full(5, 0.2)
    assert posterior_spread_m(xy, w) == 0.0
    assert in_credible_region(xy, w, [10.0, 10.0])
    assert not in_credible_region(xy, w, [10.0, 10.1])


def test_flight_calibration_counts_a_missed_jammer_as_uncovered():
    _, mu, _, xy, lw = _gaussian_cloud(n=4000)
    tracker = {"xy": xy.tolist(), "log_weights": lw.tolist()}
    m = match_estimates([mu, mu + 400.0, mu - 400.0], [R, R, R], [mu],
                        encountered=[True, True, False])
    cal = flight_calibration([tracker], m, [mu, mu + 400.0, mu - 400.0])
    assert cal["covered"] == [True, None, None] and cal["n_covered"] == 1
    assert cal["coverage"] == pytest.approx(0.5)  # 1 of 2 encountered, the other missed
    assert cal["spread_rms_m"] == pytest.approx(cal["spread_m"][0])
    assert math.isnan(cal["spread_m"][1])
    with pytest.raises(ValueError, match="trackers"):
        flight_calibration([], m, [mu, mu + 400.0, mu - 400.0])


def test_bad_particles_name_the_parameter():
    with pytest.raises(ValueError, match="xy"):
        posterior_spread_m(np.zeros((3, 3)), np.ones(3))
    with pytest.raises(ValueError, match="w"):
        posterior_spread_m(np.zeros((3, 2)), np.zeros(3))
    with pytest.raises(ValueError, match="level"):
        in_credible_region(np.zeros((3, 2)), np.ones(3), [0.0, 0.0], level=1.0)


class _Jammer:
    def __init__(self, xy, r=R):
        self.position, self.radius_m = tuple(xy), r


def _record(estimates, trackers, trajectory):
    from gdbn.inference.records import RunRecord

    n = len(trajectory)
    return RunRecord(
        policy="bai", scenario="s", seed=0, visited=[0], trajectory=trajectory,
        sinr_db=[30.0] * n, jammed=[False] * n, total_interference_w=0.0, jammed_steps=0,
        path_length_m=0.0, completion_time_s=0.0, wall_time_s=0.0,
        jammer_estimates=[{"position": tuple(e), "radius_m": R, "power_w": 0.5,
                           "position_cov": ((1.0, 0.0), (0.0, 1.0))} for e in estimates],
        extra={"posterior": {"trackers": trackers},
               "jammer_posterior_means": [list(t["mean"]) for t in trackers]},
    )


def _tracker(centre, sd, n=3000, seed=0):
    rng = np.random.default_rng(seed)
    xy = rng.normal(centre, sd, size=(n, 2))
    return {"tracker": 0, "xy": xy.tolist(), "radius_m": [R] * n, "power_w": [0.5] * n,
            "log_weights": np.zeros(n).tolist(), "mean": xy.mean(0).tolist()}


def test_score_flight_reads_the_record_s_trackers_in_estimate_order():
    from gdbn.inference.matching import score_flight

    # estimate 0 is near jammer 1, estimate 1 near jammer 0; a third jammer
    # is encountered but has no estimate; the trajectory passes every jammer
    jammers = [_Jammer((100.0, 0.0)), _Jammer((400.0, 0.0)), _Jammer((700.0, 0.0))]
    trackers = [_tracker((403.0, 0.0), 5.0, seed=1), _tracker((100.0, 30.0), 5.0, seed=2)]
    rec = _record([(403.0, 0.0), (100.0, 30.0)], trackers,
                  [(float(x), 0.0) for x in range(0, 801, 10)])
    score = score_flight(rec, jammers)
    m = score["matching"]
    assert m.estimate_of.tolist() == [1, 0, -1] and m.n_missed == 1 and m.n_spurious == 0
    assert m.rmse_m == pytest.approx(math.sqrt((30.0**2 + 3.0**2) / 2))
    # sd 5 m per axis: sqrt(tr Sigma) = 7.07 m; 3000 draws give it within ~2%
    assert score["spread_m"][:2] == pytest.approx([5.0 * math.sqrt(2)] * 2, rel=0.05)
    # jammer 1 is 3 m (0.6 sd) from its cloud: covered; jammer 0 is 30 m (6 sd): not
    assert score["covered"] == [False, True, None]
    assert score["coverage"] == pytest.approx(1 / 3) and score["n_covered"] == 1
    assert score["error_mean_m"][1] == pytest.approx(3.0, abs=0.5)


def test_localisation_summary_pools_the_matching_over_scenarios():
    from gdbn.inference.evaluation_summary import _localisation_metrics

    rows = [
        {"n_encountered": 2, "n_jammers_missed": 1, "n_spurious": 0,
         "jammer_encountered": [True, True], "jammer_estimate": [0, -1],
         "jammer_error_m": [3.0, math.nan], "jammer_error_mean_m": [4.0, math.nan],
         "jammer_spread_m": [6.0, math.nan], "jammer_covered_90": [True, None],
         "loc_coverage_90": 0.5},
        {"n_encountered": 1, "n_jammers_missed": 0, "n_spurious": 2,
         "jammer_encountered": [True, False], "jammer_estimate": [1, 0],
         "jammer_error_m": [4.0, 1.0], "jammer_error_mean_m": [3.0, 1.0],
         "jammer_spread_m": [8.0, 1.0], "jammer_covered_90": [False, True],
         "loc_coverage_90": 0.0},
    ]
    out = _localisation_metrics(rows, seed=0)
    # the unencountered (but matched) jammer of row 2 is in no pooled figure
    assert out["loc_rmse_m"][0] == pytest.approx(math.sqrt((9.0 + 16.0) / 2))
    assert out["loc_spread_rms_m"][0] == pytest.approx(math.sqrt((36.0 + 64.0) / 2))
    assert out["loc_coverage_90"][0] == pytest.approx(1 / 3)
    assert out["loc_missed_fraction"][0] == pytest.approx(1 / 3)
    assert out["jammers_encountered"][0] == 3 and out["jammers_missed"][0] == 1
    assert out["spurious_estimates"][0] == 2


def test_the_demo_line_reports_missed_and_spurious_beside_the_rmse(capsys):
    from gdbn.cli.demo import _echo_demo_runs

    class Scenario:
        jammers = [_Jammer((100.0, 0.0)), _Jammer((400.0, 0.0)), _Jammer((700.0, 0.0))]

    # estimate 2 is 1 km from every jammer: spurious
    trackers = [_tracker((403.0, 0.0), 5.0), _tracker((100.0, 30.0), 5.0),
                _tracker((400.0, 1000.0), 5.0)]
    rec = _record([(403.0, 0.0), (100.0, 30.0), (400.0, 1000.0)], trackers,
                  [(float(x), 0.0) for x in range(0, 801, 10)])
    _echo_demo_runs({"bai": rec, "expert": rec, "unaware": rec}, Scenario())
    line = capsys.readouterr().out.splitlines()[-1]
    assert "[30.0, 3.0, None]" in line and "encountered missed: 1" in line
    assert f"RMSE over the matched encountered: {math.sqrt((900 + 9) / 2):.1f} m" in line
    assert "spurious estimates: 1" in line and "90% region coverage: 0.33" in line


def test_a_record_without_one_tracker_per_estimate_has_unknown_coverage():
    from gdbn.inference.matching import score_flight

    # two estimates, one recorded tracker (the final flush merged or split)
    rec = _record([(100.0, 0.0), (400.0, 0.0)], [_tracker((100.0, 0.0), 5.0)],
                  [(float(x), 0.0) for x in range(0, 501, 10)])
    score = score_flight(rec, [_Jammer((100.0, 0.0)), _Jammer((400.0, 0.0))])
    assert not score["posterior_paired"] and score["matching"].n_missed == 0
    assert math.isnan(score["coverage"]) and math.isnan(score["spread_rms_m"])
    assert np.isnan(score["error_mean_m"]).all()  # the means are not paired either


def test_a_point_with_every_encountered_jammer_missed_fails_its_rmse_check():
    from gdbn.inference.evaluation_summary import _localisation_metrics

    rows = [{"n_encountered": 1, "n_jammers_missed": 1, "n_spurious": 1,
             "jammer_encountered": [True], "jammer_estimate": [-1],
             "jammer_error_m": [math.nan], "jammer_error_mean_m": [math.nan],
             "jammer_spread_m": [math.nan], "jammer_covered_90": [None],
             "loc_coverage_90": 0.0}]
    out = _localisation_metrics(rows, seed=0)
    # present and NaN: summarise's checks treat a non-finite value as a miss
    assert math.isnan(out["loc_rmse_m"][0]) and out["jammers_missed"][0] == 1
    assert out["loc_missed_fraction"][0] == 1.0 and out["loc_coverage_90"][0] == 0.0
