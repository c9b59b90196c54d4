"""The trivial baselines the benchmarks report beside their headline figures (issue 15, item 4)."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.bench_motion_dictionary import jittered
from benchmarks.bench_plan_dictionary import evaluate
from benchmarks.bench_signal_dictionary import _persistence_rule
from gdbn.datasets.generate import generate_dataset
from gdbn.datasets.storage import load_dataset
from gdbn.models.plan import PlanDictionary, expert_plans
from gdbn.models.signal.calibration import _onset_counts, _run_statistic


@pytest.mark.parametrize("k", [1, 2, 3])
def test_persistence_rule_counts_the_calibrations_onsets(k):
    # The SINR baseline's detector must count onsets exactly as the
    # calibration does, or its threshold would not bound its false alarms.
    rng = np.random.default_rng(k)
    score = rng.normal(size=(6, 200))
    score[1, 150:] = np.nan  # padding
    score[2, ::17] = np.nan  # dropouts are skipped, as the detector does
    runs = _run_statistic(score, k)
    for thr in (-0.5, 0.0, 0.7, 1.5):
        detected, onset = _persistence_rule(score, thr, k)
        assert int(onset.sum()) == int(_onset_counts(runs, np.array([thr]))[0])
        assert not detected[1, 150:].any()


def test_persistence_rule_needs_k_consecutive_steps():
    score = np.array([[0.0, 2.0, 0.0, 2.0, 2.0, 2.0, 0.0]])
    detected, onset = _persistence_rule(score, 1.0, 2)
    assert detected[0].tolist() == [False, False, False, False, True, True, False]
    assert onset[0].tolist() == [False, False, False, False, True, False, False]


class _Leg:
    def __init__(self, xy):
        self.jammer_xy = xy


def test_jitter_has_the_stated_rmse_and_is_seeded():
    rng = np.random.default_rng(0)
    legs = [_Leg(rng.uniform(0, 1000, size=(int(rng.integers(1, 4)), 2))) for _ in range(1500)]
    est = jittered(legs, 10.3)
    err = np.concatenate([np.hypot(*(e - lg.jammer_xy).T) for e, lg in zip(est, legs)])
    # ~3000 draws of a 2-D Gaussian: the RMS has a relative standard error of
    # about 1/sqrt(2 * 3000) = 1.3 %; 5 % is ~4 standard errors.
    assert abs(np.sqrt(np.mean(err**2)) / 10.3 - 1) < 0.05
    again = jittered(legs, 10.3)
    assert all(np.array_equal(a, b) for a, b in zip(est, again))
    assert all(e.shape == lg.jammer_xy.shape for e, lg in zip(est, legs))
    zero = jittered(legs, 0.0)
    assert all(np.array_equal(a, lg.jammer_xy) for a, lg in zip(zero, legs))


@pytest.fixture(scope="module")
def plan_and_missions(tmp_path_factory):
    root = tmp_path_factory.mktemp("trivial_plan")
    train = generate_dataset(root / "train", missions=40, regions=8, jammers=2, seed=21,
                             workers=1, progress=False)
    test = generate_dataset(root / "test", missions=4, regions=8, jammers=2, seed=22,
                            workers=1, progress=False)
    plan = PlanDictionary(random_state=0).fit_dataset(load_dataset(train))
    return plan, expert_plans(load_dataset(test))


def test_plan_length_only_baseline_beside_the_dictionary(plan_and_missions):
    plan, missions = plan_and_missions
    out = evaluate(plan, missions, n_random=40, n_samples=8, rounds=2)
    tb = out["trivial_baseline"]
    # the old figures are kept beside the new block
    assert {"expert_vs_random", "learned_terms_only", "argmin_ratio_mean"} <= set(out)
    assert tb["how"]
    for key in ("mean_fraction_beaten", "min_fraction_beaten", "missions_at_least_95pct"):
        assert 0.0 <= tb[key] <= 1.0
    # the shortest candidate of a pool is never longer than the one A picks
    # from that same pool: the length-only argmin bounds the dictionary's
    assert tb["argmin_ratio_mean"] <= out["argmin_ratio_mean"] + 1e-12
    assert tb["argmin_ratio_no_expert_max"] <= out["argmin_ratio_no_expert_max"] + 1e-12
    # the pool holds the expert's own tour: its shortest is at most 1x it
    assert tb["argmin_ratio_max"] <= 1.0 + 1e-12


def test_sinr_threshold_baseline_is_calibrated_like_the_dictionary(tmp_path):
    from benchmarks.bench_signal_dictionary import _streams, sinr_threshold_baseline
    from gdbn.models.signal import SignalDictionary
    from gdbn.models.signal.evaluation import pad_streams

    def data(name, k, jammers, seed):
        return load_dataset(generate_dataset(tmp_path / name, missions=k, regions=6,
                                             jammers=jammers, seed=seed, workers=1,
                                             progress=False), verify=False)

    train, held, free = data("train", 30, 2, 31), data("held", 6, 2, 32), data("free", 6, 0, 33)
    signal = SignalDictionary(random_state=0).fit_dataset(train)
    out = sinr_threshold_baseline(signal, train, held, free)
    assert out["how"] and np.isfinite(out["threshold_db"])
    # the baseline's rule on its own calibration streams gives the onsets the
    # calibration counted at its threshold
    sinr, jammed = _streams(train, signal.calibration_missions_)
    nominal = pad_streams([-s for s, j in zip(sinr, jammed) if not j.any()])
    _, onset = _persistence_rule(nominal, -out["threshold_db"], signal.persistence)
    assert int(onset.sum()) == out["calibration"]["onsets_at_threshold"]
    assert 0.0 <= out["heldout"]["auc_h1_legs"] <= 1.0
    assert out["jammer_free"]["jammer_free_km"] > 0
