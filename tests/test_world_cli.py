"""World files through the CLI (issue 12): --world, byte-identical datasets, the mismatch rule."""

import hashlib
import json
import math
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from gdbn.cli import app
from gdbn.datasets.generator import random_scenario
from gdbn.datasets.scenario import save_scenario
from gdbn.datasets.world import PAPER_WORLD, load_world, parse_world, save_world
from gdbn.inference.records import RunRecord
from gdbn.models.world import WorldModel

REPO = Path(__file__).resolve().parents[1]
runner = CliRunner()
TYPES_WORLD = {"schema": 1, "jammers": {"radius_m": [30.0, 70.0], "power_w": [0.3, 0.8]}}
TYPES = {(r, p) for r in (30.0, 70.0) for p in (0.3, 0.8)}


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


def hashes(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*")) if p.is_file()
    }


def test_the_paper_world_file_gives_the_dataset_of_no_world(tmp_path):
    common = ["generate", "--missions", 4, "--regions", 4, "--jammers", 2, "--seed", 5,
              "--shard-size", 2, "--workers", 1, "--no-progress"]
    assert invoke(*common, "--out", tmp_path / "plain").exit_code == 0
    r = invoke(*common, "--out", tmp_path / "paper", "--world", REPO / "worlds" / "paper.toml")
    assert r.exit_code == 0, r.output
    plain, paper = hashes(tmp_path / "plain"), hashes(tmp_path / "paper")
    # every shard of both tables, and the manifest
    assert sorted(plain) == ["manifest.json", "missions/part-00000.parquet",
                             "missions/part-00001.parquet", "steps/part-00000.parquet",
                             "steps/part-00001.parquet"]
    assert plain == paper
    assert "world" not in json.loads((tmp_path / "plain" / "manifest.json").read_text())["config"]


def test_scenario_random_draws_from_the_world(tmp_path):
    w = tmp_path / "w.toml"
    save_world(parse_world({**TYPES_WORLD, "targets": {"count": 4}}), w)
    r = invoke("scenario", "random", "--world", w, "--seed", 3, "--out", tmp_path / "s.json")
    assert r.exit_code == 0, r.output
    s = json.loads((tmp_path / "s.json").read_text())
    assert len(s["targets"]) == 4 and len(s["jammers"]) == 3  # the world's counts
    assert {(j["radius_m"], j["power_w"]) for j in s["jammers"]} <= TYPES
    r = invoke("scenario", "random", "--out", tmp_path / "p.json", "--seed", 3)
    assert json.loads((tmp_path / "p.json").read_text()) == random_scenario(10, 3, 3).to_dict()


def test_a_bad_world_exits_2_naming_the_field_and_writes_nothing(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("schema = 1\n[jammers]\nradius_m = [30, -70]\nmood = 'grumpy'\n")
    for args in (["generate", "--missions", 2, "--out", tmp_path / "data"],
                 ["scenario", "random", "--out", tmp_path / "s.json"]):
        r = invoke(*args, "--world", bad)
        assert r.exit_code == 2, r.output
        assert "--world: invalid world" in r.output
        assert "jammers.radius_m[1]: Input should be greater than 0, got -70" in r.output
        assert "jammers.mood: unknown key" in r.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.toml"]
    r = invoke("generate", "--missions", 2, "--out", tmp_path / "d",
               "--world", tmp_path / "no.toml")
    assert r.exit_code == 2 and "no such file" in r.output


@pytest.fixture(scope="module")
def typed(tmp_path_factory):
    """A dataset of the two-radius, two-power world and the model `gdbn train` fits on it."""
    root = tmp_path_factory.mktemp("typed")
    save_world(parse_world(TYPES_WORLD), root / "world.toml")
    t0 = time.perf_counter()
    r = invoke("generate", "--world", root / "world.toml", "--missions", 48, "--regions", 6,
               "--jammers", 2, "--seed", 77, "--shard-size", 12, "--workers", 1,
               "--no-progress", "--out", root / "data")
    assert r.exit_code == 0, r.output
    t1 = time.perf_counter()
    r = invoke("train", "--data", root / "data", "--out", root / "model", "--no-progress")
    assert r.exit_code == 0, r.output
    print(f"typed world: generate {t1 - t0:.1f} s, train {time.perf_counter() - t1:.1f} s")
    return root


def test_a_worlds_dataset_holds_only_its_jammer_types(typed):
    missions = pq.read_table(typed / "data" / "missions").to_pylist()
    types = {(j["radius_m"], j["power_w"])
             for m in missions for j in json.loads(m["scenario_json"])["jammers"]}
    assert types == TYPES  # all four types drawn in 48 missions of 2 jammers, and no other
    steps = pq.read_table(typed / "data" / "steps", columns=["jammer_radius_m", "jammer_power_w"])
    # NaN on the steps of legs no jammer threatens
    radii = {v for v in steps.column("jammer_radius_m").to_pylist() if not math.isnan(v)}
    powers = {v for v in steps.column("jammer_power_w").to_pylist() if not math.isnan(v)}
    assert radii == {30.0, 70.0} and powers == {0.3, 0.8}
    manifest = json.loads((typed / "data" / "manifest.json").read_text())
    expected = load_world(typed / "world.toml").with_counts(6, 2).to_dict()
    assert manifest["config"]["world"] == expected


def test_the_model_trained_in_a_world_carries_its_types_and_its_world(typed):
    model = WorldModel.load(typed / "model")
    tokens = set(model.motion.tokens[1:])  # index 0 is T_0, the nominal legs
    assert tokens == TYPES, model.motion.tokens
    recorded = model.training_["dataset_config"]["world"]
    assert parse_world(recorded).jammers.radius_m == [30.0, 70.0]


def _paper_scenario(tmp_path: Path, **channel) -> Path:
    data = random_scenario(3, 1, 100_003).to_dict()
    data["channel"].update(channel)
    from gdbn.datasets.scenario import parse_scenario

    return save_scenario(parse_scenario(data), tmp_path / "s.json")


def test_fly_refuses_a_scenario_outside_the_models_world(typed, tmp_path):
    scenario = _paper_scenario(tmp_path, jamming="physical")
    out = tmp_path / "run.json"
    r = invoke("fly", "--policy", "bai", "--model", typed / "model", "--scenario", scenario,
               "--out", out)
    assert r.exit_code == 2, r.output
    assert "differs from the world the model was trained in" in r.output
    assert "channel.jamming: trained 'gated', scenario 'physical'" in r.output
    assert "jammers.radius_m: trained [30.0, 70.0], scenario [50.0]" in r.output
    assert "--allow-world-mismatch" in r.output
    assert not out.exists()


def test_allow_world_mismatch_flies_with_a_warning_in_the_record(typed, tmp_path):
    scenario = _paper_scenario(tmp_path)
    out = tmp_path / "run.json"
    r = invoke("fly", "--policy", "bai", "--model", typed / "model", "--scenario", scenario,
               "--out", out, "--allow-world-mismatch")
    assert r.exit_code == 0, r.output
    assert "warning: world mismatch: jammers.radius_m" in r.output
    warnings = RunRecord.load(out).extra["warnings"]
    assert any(w.startswith("world mismatch: jammers.radius_m: trained [30.0, 70.0]")
               for w in warnings), warnings
    assert not any("channel" in w for w in warnings)  # only what differs


SUITE = """
schema = 1
name = "paper-world"
policies = ["bai"]
seeds_per_point = 1
seed_base = 5_000_000

[[points]]
name = "J1"
regions = 3
jammers = 1
"""


def test_evaluate_refuses_before_any_flight_and_allows_on_request(typed, tmp_path):
    suite = tmp_path / "suite.toml"
    suite.write_text(SUITE)
    out = tmp_path / "out"
    r = invoke("evaluate", "--suite", suite, "--model", typed / "model", "--out", out,
               "--workers", 1)
    assert r.exit_code == 2, r.output
    assert "point J1:" in r.output
    assert "jammers.radius_m: trained [30.0, 70.0], suite [50.0]" in r.output
    assert not out.exists()  # nothing flown, nothing written
    r = invoke("evaluate", "--suite", suite, "--model", typed / "model", "--out", out,
               "--workers", 1, "--allow-world-mismatch", "--no-progress")
    assert r.exit_code == 0, r.output
    document = json.loads((out / "world_mismatch.json").read_text())
    assert document["allow_world_mismatch"] is True
    assert any("jammers.power_w" in w for w in document["warnings"])


def test_a_model_of_the_papers_world_flies_paper_scenarios_without_a_word(tmp_path):
    # no world recorded means the paper's: nothing to refuse
    from gdbn.cli._world import check_model_world

    class Bundle:
        training_ = {"dataset_config": {"missions": 1}}

    assert check_model_world(Bundle(), [random_scenario(3, 1, 0)], allow=False) == []
    assert check_model_world(Bundle(), [("p", PAPER_WORLD)], allow=False) == []


def test_a_dynamic_worlds_dataset_carries_its_dynamics(tmp_path):
    w = tmp_path / "dyn.toml"
    save_world(parse_world({
        "schema": 1, "targets": {"count": 6, "appear_fraction": 0.5},
        "jammers": {"count": 2, "placement": "uniform", "speed_mps": [0.5, 1.5],
                    "active_from_fraction": [0.1, 0.4]},
    }), w)
    r = invoke("generate", "--world", w, "--missions", 2, "--workers", 1, "--no-progress",
               "--out", tmp_path / "data")
    assert r.exit_code == 0, r.output
    for m in pq.read_table(tmp_path / "data" / "missions").to_pylist():
        s = json.loads(m["scenario_json"])
        assert sum(t["appear_step"] > 0 for t in s["targets"]) == 3
        for j in s["jammers"]:
            assert 0.5 - 1e-9 <= math.hypot(*j["velocity_mps"]) <= 1.5 + 1e-9
            assert j["active_from_step"] > 0
