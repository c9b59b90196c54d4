import json

import numpy as np
from typer.testing import CliRunner

from gdbn.cli import app
from gdbn.datasets.generator import random_scenario
from gdbn.datasets.scenario import save_scenario
from gdbn.inference.baselines import fly_expert, fly_unaware
from gdbn.inference.records import RunRecord


def test_expert_avoids_what_the_unaware_tour_meets():
    s = random_scenario(8, 3, seed=100_003)
    expert, unaware = fly_expert(s), fly_unaware(s)
    for rec in (expert, unaware):
        assert rec.complete and sorted(rec.visited) == list(range(8))
        assert rec.trajectory[0] == s.start
    # the generator drops jammers on the nominal tour, which the expert evades
    assert unaware.total_interference_w > 0 and unaware.jammed_steps > 0
    assert expert.total_interference_w == 0.0 and expert.jammed_steps == 0
    assert 1.0 <= expert.path_length_m / unaware.path_length_m < 1.1
    assert expert.extra["order"] == unaware.extra["order"]


def test_gdbn_fly_writes_a_schema1_record_and_plot(tmp_path):
    s = random_scenario(5, 2, seed=100_004)
    sc = save_scenario(s, tmp_path / "s.json")
    runner = CliRunner()
    for policy in ("expert", "unaware", "qlearning", "qlearning_insitu"):
        out, fig = tmp_path / f"{policy}.json", tmp_path / f"{policy}.png"
        r = runner.invoke(app, ["fly", "--scenario", str(sc), "--policy", policy,
                                "--out", str(out), "--plot", str(fig)])
        assert r.exit_code == 0, r.output
        rec = RunRecord.load(out)
        assert rec.policy == policy and json.loads(out.read_text())["schema"] == 1
        assert len(rec.trajectory) == len(rec.sinr_db) == len(rec.jammed)
        assert np.isfinite(rec.path_length_m) and fig.stat().st_size > 10_000
        if policy.startswith("qlearning"):
            expected = "in_situ" if policy == "qlearning_insitu" else "prior"
            assert rec.extra["qlearning"]["training"] == expected
    r = runner.invoke(app, ["fly", "--scenario", str(sc), "--policy", "magic",
                            "--out", str(tmp_path / "x.json")])
    assert r.exit_code == 2 and "--policy" in r.output
    assert not (tmp_path / "x.json").exists()
