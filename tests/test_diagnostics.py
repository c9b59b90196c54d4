import numpy as np
import pytest
from typer.testing import CliRunner

from gdbn.cli import app
from gdbn.inference.diagnostics import pareto_khat, posterior_summary, to_inference_data
from gdbn.inference.records import RunRecord


def fake_run(tmp_path, n=400, seed=0):
    rng = np.random.default_rng(seed)
    trackers = []
    for j in range(2):
        xy = rng.normal([300.0 + 100 * j, 500.0], 5.0, size=(n, 2))
        trackers.append({
            "tracker": j, "xy": xy.tolist(), "radius_m": [50.0] * n,
            "power_w": rng.choice([0.2, 1.0], n).tolist(),
            "log_weights": (rng.normal(0, 0.5, n) - np.log(n)).tolist(),
            "history": [{"step": 10, "mean": [300.0, 500.0], "ess": 100.0}],
        })
    rec = RunRecord(policy="bai", scenario="s", seed=0, visited=[0], trajectory=[(0.0, 0.0)],
                    sinr_db=[30.0], jammed=[False], total_interference_w=0.0, jammed_steps=0,
                    path_length_m=0.0, completion_time_s=0.0, wall_time_s=0.0,
                    extra={"posterior": {"trackers": trackers}})
    return rec, rec.save(tmp_path / "run.json")


def test_inference_data_has_chain_draw_dims_and_weights(tmp_path):
    rec, _ = fake_run(tmp_path)
    idata = to_inference_data(rec)
    post = idata.posterior
    assert post["jammer_x"].dims == ("chain", "draw", "jammer")
    assert post["jammer_x"].shape == (1, 400, 2)
    # The particles' log-weights sit beside the equal-weight draws (issue 11:
    # in their own group, no longer in sample_stats, which now holds each
    # draw's source particle).
    assert idata.weighted_posterior["log_weight"].shape == (1, 400, 2)
    assert idata.sample_stats["particle"].shape == (1, 400, 2)
    assert "history_mean_x" in idata.constant_data


def test_summary_is_weighted_and_reports_ess_and_k(tmp_path):
    rec, _ = fake_run(tmp_path)
    rows = posterior_summary(rec)
    assert len(rows) == 2
    # lognormal weights with sigma 0.5: ESS = S exp(-sigma^2) ~ 311 of 400; 15% band
    assert 0.85 * 311 < rows[0]["ess"] < 1.15 * 311
    assert rows[0]["pareto_k"] < 0.7
    assert rows[1]["jammer_x"]["mean"] == pytest.approx(400.0, abs=2.0)


def test_pareto_k_orders_tail_heaviness():
    rng = np.random.default_rng(1)
    light, heavy = pareto_khat(rng.normal(0, 0.5, 2000)), pareto_khat(rng.normal(0, 3.0, 2000))
    assert light < 0.5 < 0.7 < heavy
    assert pareto_khat(np.zeros(1000)) == -np.inf


def test_gdbn_diagnose(tmp_path):
    _, path = fake_run(tmp_path)
    r = CliRunner().invoke(app, ["diagnose", str(path), "--plot", str(tmp_path / "pair.png")])
    assert r.exit_code == 0, r.output
    # one pair plot per jammer tracker (fake_run has two)
    assert '"pareto_k"' in r.output
    for k in range(2):
        assert (tmp_path / f"pair_jammer{k}.png").stat().st_size > 5000
    assert not (tmp_path / "pair.png").exists()
    r = CliRunner().invoke(app, ["diagnose", str(tmp_path / "missing.json")])
    assert r.exit_code == 2 and "no such file" in r.output
