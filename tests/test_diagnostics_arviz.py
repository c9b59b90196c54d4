"""The ArviZ export users can trust: equal-weight draws, weights beside, 0.x and 1.x converters."""

import json
import math

import arviz as az
import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from gdbn.cli import app
from gdbn.inference.diagnostics import (
    equal_weight_indices,
    inference_data_groups,
    pareto_khat,
    posterior_summary,
    to_inference_data,
    write_pair_plots,
)
from gdbn.inference.diagnostics.pair_plot import _figure
from gdbn.inference.records import RunRecord


def weighted_run(n=2000, sigmas=(0.5, 1.0), seed=0, equal=()):
    """A record with one tracker per sigma: N(300 + 100 j, 5) positions, lognormal weights."""
    rng = np.random.default_rng(seed)
    trackers = []
    for j, sigma in enumerate(sigmas):
        xy = rng.normal([300.0 + 100 * j, 500.0], 5.0, size=(n, 2))
        lw = np.zeros(n) if j in equal else rng.normal(0, sigma, n)
        trackers.append({
            "tracker": j, "xy": xy.tolist(), "radius_m": [50.0] * n,
            "power_w": rng.choice([0.2, 0.5, 1.0], n).tolist(),
            "log_weights": (lw - np.logaddexp.reduce(lw)).tolist(),
            "history": [{"step": 10, "mean": xy.mean(0).tolist(), "ess": 100.0}],
        })
    return RunRecord(policy="bai", scenario="s", seed=0, visited=[0], trajectory=[(0.0, 0.0)],
                     sinr_db=[30.0], jammed=[False], total_interference_w=0.0, jammed_steps=0,
                     path_length_m=0.0, completion_time_s=0.0, wall_time_s=0.0,
                     extra={"posterior": {"trackers": trackers}})


def test_az_summary_means_are_the_weighted_means():
    rec = weighted_run()
    idata = to_inference_data(rec)
    summary = az.summary(idata, var_names=["jammer_x", "jammer_y", "power_w"], round_to="none",
                         kind="stats")
    rows = posterior_summary(rec)
    for j, row in enumerate(rows):
        for name in ("jammer_x", "jammer_y", "power_w"):
            # Tolerance: 3 standard errors of multinomial resampling, sd / sqrt(N);
            # systematic resampling is stratified, so its error is smaller still.
            tol = 3.0 * row[name]["sd"] / math.sqrt(2000)
            assert summary.loc[f"{name}[{j}]", "mean"] == pytest.approx(row[name]["mean"], abs=tol)
            assert summary.loc[f"{name}[{j}]", "sd"] == pytest.approx(row[name]["sd"], rel=0.05)


def test_az_ess_of_the_draws_is_the_weighted_ess():
    rec = weighted_run()
    idata = to_inference_data(rec)
    ess = az.ess(idata, var_names=["jammer_x", "jammer_y", "power_w"])
    # Rounding N w_i to whole copies keeps N^2 / sum c_i^2 at ~0.88 (sigma 0.5)
    # and ~0.94 (sigma 1) of 1 / sum w^2, and az.ess estimates that from one
    # chain. Measured over 40 seeds x 3 variables at N = 2000: sigma 0.5 gives
    # az.ess / ESS in [0.63, 0.98] (1st-99th percentile), sigma 1 in [0.69, 2.7]:
    # with copies up to ~20 long the single-chain estimate has a long right
    # tail. Tolerances: [0.6, 1.1] and [0.6, 1.5] (this seed: 0.81-0.89, 0.74-1.03).
    bounds = {0: (0.6, 1.1), 1: (0.6, 1.5)}
    for j, row in enumerate(posterior_summary(rec)):
        kish = row["ess"]  # 1 / sum w^2: ~1565 (sigma 0.5) and ~846 (sigma 1) of 2000
        lo, hi = bounds[j]
        for name in ("jammer_x", "jammer_y", "power_w"):
            assert lo * kish < float(ess[name][j]) < hi * kish, (name, j, float(ess[name][j]))
    # A full shuffle would hide the weights: az.ess ~ N whatever they are.
    assert float(ess["jammer_x"][1]) < 0.7 * 2000


def test_draws_copy_particles_in_blocks_with_systematic_counts():
    lw = np.random.default_rng(3).normal(0, 1.0, 500)
    idx = equal_weight_indices(lw, torch.Generator().manual_seed(0))
    w = np.exp(lw - np.logaddexp.reduce(lw))
    counts = np.bincount(idx, minlength=500)
    # systematic resampling: floor or ceil of N w_i copies each
    assert np.all(np.abs(counts - 500 * w) < 1.0 + 1e-9)
    # copies adjacent: the draws change value exactly once per kept particle
    assert int((np.diff(idx) != 0).sum()) + 1 == np.count_nonzero(counts)
    # shuffled: not in particle order
    assert not np.all(np.diff(idx) >= 0)
    again = equal_weight_indices(lw, torch.Generator().manual_seed(0))
    assert np.array_equal(idx, again)


def test_weighted_particles_sit_beside_the_draws():
    rec = weighted_run(n=300)
    idata = to_inference_data(rec, seed=4)
    wp, post, ss = idata.weighted_posterior, idata.posterior, idata.sample_stats
    trackers = rec.posterior_trackers()
    np.testing.assert_allclose(wp["log_weight"].values[0, :, 1], trackers[1]["log_weights"])
    np.testing.assert_allclose(wp["jammer_x"].values[0, :, 0], np.asarray(trackers[0]["xy"])[:, 0])
    # every draw is the particle sample_stats.particle names
    pick = ss["particle"].values[0]
    for j in range(2):
        np.testing.assert_array_equal(post["jammer_y"].values[0, :, j],
                                      wp["jammer_y"].values[0, pick[:, j], j])
    assert post["jammer_x"].dims == ("chain", "draw", "jammer")


def test_arviz_1x_converter_builds_the_same_groups():
    arviz_base = pytest.importorskip("arviz_base")  # in the dev extra
    rec = weighted_run(n=300)
    tree = to_inference_data(rec, seed=2, api="1.x")
    idata = to_inference_data(rec, seed=2, api="0.x")
    assert type(tree).__name__ == "DataTree"
    assert sorted(tree.children) == sorted(idata.groups())
    for group in ("posterior", "sample_stats", "weighted_posterior", "constant_data"):
        ds1, ds0 = tree[group].to_dataset(), idata[group]
        assert sorted(ds1.data_vars) == sorted(ds0.data_vars)
        for name in ds0.data_vars:
            assert ds1[name].dims == ds0[name].dims
            np.testing.assert_array_equal(ds1[name].values, ds0[name].values)
    assert tree["posterior"]["jammer_x"].dims == ("chain", "draw", "jammer")
    assert arviz_base.__name__ == "arviz_base"
    with pytest.raises(ValueError, match="api"):
        to_inference_data(rec, api="2.x")


def test_pareto_k_matches_arviz_psislw():
    # Pyro's fit (the one used) and ArviZ's are independent implementations of
    # the same PSIS estimator: they agree to 0.05 (measured: < 0.01).
    rng = np.random.default_rng(5)
    for sigma in (0.3, 1.0, 2.0):
        lw = rng.normal(0, sigma, 3000)
        _, k_arviz = az.psislw(lw.copy())
        assert pareto_khat(lw) == pytest.approx(float(k_arviz), abs=0.05)


def test_gdbn_diagnose_prints_strict_json(tmp_path):
    rec = weighted_run(n=400, equal=(1,))  # tracker 1 resampled: k-hat = -inf
    path = rec.save(tmp_path / "run.json")
    r = CliRunner().invoke(app, ["diagnose", str(path), "--plot", str(tmp_path / "p.png")])
    assert r.exit_code == 0, r.output
    text = r.stdout  # the whole of stdout is one JSON document; "wrote ..." goes to stderr
    assert "wrote" in r.stderr and "p_jammer1.png" in r.stderr

    def refuse(constant):
        raise ValueError(f"non-standard JSON constant {constant}")

    rows = json.loads(text, parse_constant=refuse)
    assert rows[1]["pareto_k"] is None and rows[1]["pareto_k_status"] == "bounded"
    assert rows[0]["pareto_k_status"] == "ok" and rows[0]["pareto_k"] < 0.7
    assert "-Infinity" not in r.output and "NaN" not in r.output


def test_pair_plots_are_per_jammer_and_small(tmp_path):
    import matplotlib.image

    rec = weighted_run(n=400)
    paths = write_pair_plots(rec, tmp_path / "pair.png")
    assert [p.name for p in paths] == ["pair_jammer0.png", "pair_jammer1.png"]
    for p in paths:
        height, width = matplotlib.image.imread(p).shape[:2]
        assert 300 <= width <= 800 and 300 <= height <= 800, (width, height)


@pytest.mark.parametrize("use_arviz", [True, False])
def test_pair_plot_crosses_one_jammers_variables_only(use_arviz):
    import matplotlib.pyplot as plt

    groups, _, _ = inference_data_groups(weighted_run(n=400).posterior_trackers())
    post = groups["posterior"]
    draws = {n: post[n][0, :, 0] for n in ("jammer_x", "jammer_y", "power_w", "radius_m")}
    fig = _figure(draws, "jammer 0", use_arviz=use_arviz)
    try:
        pts = [np.c_[line.get_xdata(), line.get_ydata()] for ax in fig.axes
               for line in ax.get_lines()]
        pts += [np.asarray(c.get_offsets()) for ax in fig.axes for c in ax.collections]
        values = np.concatenate([np.asarray(v, dtype=float).ravel() for v in pts if len(v)])
        # jammer 0 sits at x ~ 300, y ~ 500 (sd 5) and jammer 1 at x ~ 400:
        # no plotted coordinate falls near 400, so nothing of jammer 1 is drawn
        assert values.size >= 3 * 400
        assert not np.any((values > 350.0) & (values < 450.0))
        # radius_m is constant (one prior value): left out, 3 variables -> 2 x 2 grid
        assert len(fig.axes) <= 4
    finally:
        plt.close(fig)


def test_pareto_k_status_names_each_non_finite_case():
    from gdbn.inference.diagnostics import PARETO_K_STATUS, pareto_khat_status

    dominated = np.r_[0.0, np.full(999, -100.0)]  # one weight holds everything
    cases = {
        "too_few_weights": np.zeros(10),
        "bounded": np.zeros(1000),
        "dominated": dominated,
        "ok": np.random.default_rng(0).normal(0, 1.0, 1000),
    }
    for status, lw in cases.items():
        k = pareto_khat(lw)
        assert pareto_khat_status(k) == status, (status, k)
        assert status in PARETO_K_STATUS
    assert math.isnan(pareto_khat(np.zeros(10))) and pareto_khat(dominated) == math.inf
