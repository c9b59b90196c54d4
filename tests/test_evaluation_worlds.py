"""The worlds suite: per-point worlds and models, their errors, and the metrics it checks."""

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from gdbn.cli import app
from gdbn.datasets.generate import generate_dataset
from gdbn.datasets.scenario import parse_scenario
from gdbn.datasets.world import load_world
from gdbn.inference.evaluation import EvaluationError, load_suite, plan_tasks
from gdbn.inference.records import RunRecord
from gdbn.models.world import WorldModel

REPO = Path(__file__).resolve().parents[1]
WORLDS = REPO / "worlds"
runner = CliRunner()


def _suite(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "s.toml"
    path.write_text(text)
    return path


HEAD = """
schema = 1
name = "w"
policies = ["expert", "bai"]
seeds_per_point = 2
seed_base = 5_000_000
"""


def _point(name, world=None, jammers=1, extra=""):
    w = f'world = "{world}"\n' if world else ""
    return (f'\n[[points]]\nname = "{name}"\nsweep = "worlds"\n{w}regions = 4\n'
            f'jammers = {jammers}\n{extra}')


# ------------------------------------------------------------------ parsing


def test_the_builtin_worlds_suite_has_one_point_per_world_and_a_jammer_free_twin():
    suite = load_suite("worlds")
    worlds = {"physical", "moving", "switching", "mixed", "dynamic"}
    gated = {p.name: p for p in suite.points if p.jammers == 3}
    assert set(gated) == worlds
    assert {p.name for p in suite.points if p.jammers == 0} == {f"{w}-free" for w in worlds}
    for p in suite.points:
        assert p.regions == 10 and suite.n_scenarios(p) == 20
        assert suite.world_path(p).resolve() == (WORLDS / f"{p.name.split('-')[0]}.toml")
        load_world(suite.world_path(p))  # every world file is valid
    assert {"expert", "bai", "qlearning"} <= set(suite.policies)
    by_metric = {(c.metric, c.value, c.target): c for c in suite.checks}
    assert by_metric[("interference_reduction_pooled", 0.9, False)].points == [
        "moving", "switching", "mixed", "dynamic"]
    assert by_metric[("objective_ratio_vs_expert", 1.10, False)].points == ["physical"]
    assert by_metric[("below_floor_excess_vs_expert", 0.01, False)].points == ["physical"]
    for metric in ("false_detections_per_km", "n_spurious", "loc_missed_fraction",
                   "time_ratio_vs_expert", "loc_rmse_m", "reachable_missed", "complete"):
        assert any(c.metric == metric for c in suite.checks), metric
    # the jammer-free twins fly bai (and the reference) only
    assert load_suite("worlds").flown_policies(suite.points[-1]) == ["bai", "unaware"]


@pytest.mark.parametrize(
    "points, tail, field",
    [
        (_point("a", "nowhere.toml"), "", "points[0].world: no such world file"),
        (_point("a", "bad.toml"), "", "points[0].world:"),
        (_point("a", "moving.toml"), '\n[models]\nzz = "m"\n', "models: unknown point(s) ['zz']"),
        (_point("a", "moving.toml"), '\n[rl_points.zz]\nppo = "m"\n', "rl_points: unknown point"),
        (_point("a", "moving.toml", extra='policies = ["qlearning"]\n'), "",
         "points[0].policies: ['qlearning'] not in the suite's policies"),
        ('\n[[points]]\nname = "a"\nfiles = ["x.json"]\nworld = "moving.toml"\n', "",
         "not both"),
        (_point("a", "moving.toml"),
         '\n[[checks]]\npolicy = "bai"\nmetric = "complete"\nop = ">="\nvalue = 1.0\n'
         'points = ["b"]\n', "checks[0].points: unknown point(s) ['b']"),
    ],
)
def test_bad_world_points_are_refused_naming_the_field(points, tail, field, tmp_path):
    shutil.copy(WORLDS / "moving.toml", tmp_path / "moving.toml")
    (tmp_path / "bad.toml").write_text("schema = 1\n[jammers]\nspeed_mps = [3.0, 1.0]\n")
    with pytest.raises(EvaluationError) as err:
        load_suite(_suite(tmp_path, HEAD + points + tail))
    assert field in str(err.value)


def test_world_points_plan_their_world_and_paper_points_keep_their_tasks(tmp_path):
    shutil.copy(WORLDS / "moving.toml", tmp_path / "moving.toml")
    suite = load_suite(_suite(tmp_path, HEAD + _point("a", "moving.toml")
                              + _point("p") + _point("f", "moving.toml", 0,
                                                     'policies = ["bai"]\n')))
    tasks = plan_tasks(suite)
    assert {t["world"] for t in tasks if t["point"] in ("a", "f")} == {
        str((tmp_path / "moving.toml").resolve())}
    assert all("world" not in t for t in tasks if t["point"] == "p")
    assert sorted({t["policy"] for t in tasks if t["point"] == "f"}) == ["bai", "unaware"]
    # the task's scenario is the world's mission of that seed
    from gdbn.datasets.generator import scenario_from_world
    from gdbn.inference.evaluation_models import scenario_of

    t = next(t for t in tasks if t["point"] == "a")
    want = scenario_from_world(load_world(tmp_path / "moving.toml"), 4, 1, t["scenario_seed"])
    assert scenario_of(t) == want and any(j.velocity_mps != (0.0, 0.0) for j in want.jammers)


def test_the_paper_suite_fingerprint_has_none_of_the_new_keys():
    from gdbn.inference.evaluation import _suite_config

    config = _suite_config(load_suite("paper"))
    assert "models" not in config and "rl_points" not in config
    assert all("world" not in p and "policies" not in p for p in config["points"])
    assert all("points" not in c for c in config["checks"])


# ------------------------------------------------------------------ metrics on hand-made flights


def _scenario(jammers, targets=None, jamming="gated", sinr_min_db=10.0):
    return parse_scenario({
        "schema": 1, "name": "hand", "seed": 1,
        "base_station": {"position": [500.0, 0.0], "power_w": 1.0},
        "channel": {"jamming": jamming, "sinr_min_db": sinr_min_db},
        "targets": targets or [{"position": [900.0, 500.0]}],
        "jammers": jammers,
    })


def _record(traj, visited=(0,), estimates=(), interference=0.0):
    n = len(traj)
    return RunRecord(
        policy="bai", scenario="hand", seed=1, visited=list(visited),
        trajectory=[tuple(map(float, p)) for p in traj], sinr_db=[0.0] * n,
        jammed=[False] * n, total_interference_w=interference, jammed_steps=0,
        path_length_m=float(np.abs(np.diff(np.asarray(traj, float), axis=0)).sum()),
        completion_time_s=1.0, wall_time_s=0.0,
        jammer_estimates=[{"position": tuple(e), "radius_m": 50.0, "power_w": 0.5,
                           "position_cov": ((1.0, 0.0), (0.0, 1.0))} for e in estimates],
    )


LINE = [(float(x), 500.0) for x in range(0, 1001, 1)]  # one step a metre, along y = 500


def test_a_moving_jammer_is_scored_at_its_end_position():
    from gdbn.inference.matching import flight_encounters, score_flight

    # 1.2 m/s along +y from (500, 470); steps of 0.1 s (1 m at 10 m/s): the UAV
    # passes x = 500 at step 500 (50 s), 30 m from the jammer then, inside its
    # 50 m disk; the 1000-step flight ends at 100 s with the jammer at (500, 590).
    sc = _scenario([{"position": [500.0, 470.0], "power_w": 0.5, "velocity_mps": [0.0, 1.2]}])
    enc, end = flight_encounters(LINE, sc)
    assert enc.tolist() == [True]
    np.testing.assert_allclose(end, [[500.0, 590.0]])
    near_end = score_flight(_record(LINE, estimates=[(503.0, 594.0)]), sc)
    assert near_end["matching"].rmse_m == pytest.approx(5.0)
    # an estimate at the start position is 120 m off the end one: beyond the 2-radius gate
    at_start = score_flight(_record(LINE, estimates=[(500.0, 470.0)]), sc)
    assert at_start["matching"].n_missed == 1 and at_start["matching"].n_spurious == 1


def test_a_jammer_switched_on_after_the_uav_passed_is_not_encountered():
    from gdbn.inference.matching import flight_encounters

    # the UAV is inside the disk at steps 450-550 (x = 450..550 at 1 m a step)
    late = _scenario([{"position": [500.0, 500.0], "power_w": 0.5, "active_from_step": 600}])
    early = _scenario([{"position": [500.0, 500.0], "power_w": 0.5, "active_from_step": 540}])
    assert flight_encounters(LINE, late)[0].tolist() == [False]
    assert flight_encounters(LINE, early)[0].tolist() == [True]


def test_physical_jamming_encounters_a_jammer_that_raised_the_felt_interference_by_3_db():
    from gdbn.datasets.point_channel import PointChannel
    from gdbn.inference.matching import flight_encounters

    jammers = [{"position": [500.0, 560.0], "power_w": 1e-3},   # near the line
               {"position": [950.0, 50.0], "power_w": 1e-4}]    # far and weak
    sc = _scenario(jammers, jamming="physical")
    enc, _ = flight_encounters(LINE, sc)
    # the rule by hand: some step where I_j >= noise + the other jammer's
    ch = PointChannel(sc)
    samples = [ch.at(x, y, t) for t, (x, y) in enumerate(LINE)]
    by_hand = [any(s.interference_w[j] >= ch.noise_w + s.interference_w[1 - j]
                   for s in samples) for j in (0, 1)]
    assert enc.tolist() == by_hand == [True, False]


def test_world_metrics_of_a_hand_made_flight():
    from gdbn.inference.evaluation_results import _world_metrics

    targets = [{"position": [900.0, 500.0]},
               # appears at step 800 and vanishes at 900: from (800, 500), 300 m away,
               # it is out of reach in 100 steps of 1 m
               {"position": [800.0, 800.0], "appear_step": 800, "vanish_step": 900},
               # live 300 steps from step 100, 50 m from the UAV then: reachable
               {"position": [100.0, 550.0], "appear_step": 100, "vanish_step": 400}]
    # a 1 W jammer right on the line: the SINR falls below 10 dB near it
    sc = _scenario([{"position": [500.0, 500.0], "power_w": 1.0}], targets=targets)
    rec = _record(LINE, visited=[0], interference=2e-6)
    out = _world_metrics(sc, rec)
    assert out["objective"] == pytest.approx(1.0 * 1000.0 + 1e6 * 2e-6)
    assert out["steps"] == 1000
    assert out["reachable_missed"] == 1  # the third target; the second was out of reach
    from gdbn.datasets.point_channel import PointChannel

    ch = PointChannel(sc)
    below = sum(ch.at(x, y, t).sinr_db < 10.0 for t, (x, y) in enumerate(LINE) if t >= 1)
    assert out["below_floor_steps"] == below and 0 < below < 1000


def test_world_summary_metrics_pool_over_scenarios():
    from gdbn.inference.evaluation_summary import _world_point_metrics

    def row(objective, below, steps, det=0, length=1000.0, jammers=3):
        return {"objective": objective, "reachable_missed": 0, "below_floor_steps": below,
                "steps": steps, "detections": det, "path_length_m": length,
                "jammers": jammers}

    bai = [row(110.0, 30, 1000), row(90.0, 10, 1000)]
    expert = [row(100.0, 10, 1000), row(100.0, 10, 1000)]
    out = _world_point_metrics(bai, expert, seed=0)
    assert out["objective_ratio_vs_expert"][0] == pytest.approx(1.0)   # 200 / 200
    assert out["below_floor_share"][0] == pytest.approx(0.02)          # 40 / 2000
    assert out["below_floor_excess_vs_expert"][0] == pytest.approx(0.01)
    assert "false_detections_per_km" not in out                         # no jammer-free flight
    free = [row(1.0, 0, 100, det=1, length=2000.0, jammers=0),
            row(1.0, 0, 100, det=0, length=3000.0, jammers=0)]
    fd = _world_point_metrics(free, None, seed=0)
    assert fd["false_detections_per_km"][0] == pytest.approx(0.2)       # 1 over 5 km
    assert "objective_ratio_vs_expert" not in fd                        # no expert flown


# ------------------------------------------------------------------ end to end


@pytest.fixture(scope="module")
def world_models(tmp_path_factory):
    """One tiny model per world (moving, switching), trained here on a few missions."""
    root = tmp_path_factory.mktemp("world_models")
    models = {}
    for i, world in enumerate(("moving", "switching")):
        generate_dataset(root / f"{world}-data", missions=16, regions=4, jammers=1,
                         seed=700 + i, workers=1, progress=False,
                         world=load_world(WORLDS / f"{world}.toml"))
        WorldModel.fit(root / f"{world}-data", random_state=0).save(root / world)
        models[world] = root / world
    return models


TINY_WORLDS = HEAD + """
[agent]
n_particles = 100
""" + _point("moving", "moving.toml") + _point("switching", "switching.toml") + _point(
    "moving-free", "moving.toml", 0, 'policies = ["bai"]\n') + """
[[checks]]
policy = "bai"
metric = "objective_ratio_vs_expert"
op = "<="
value = 1000.0
points = ["switching"]

[[checks]]
policy = "bai"
metric = "false_detections_per_km"
op = "<="
value = 1000.0
"""


def _world_suite(tmp_path: Path) -> Path:
    for w in ("moving", "switching"):
        shutil.copy(WORLDS / f"{w}.toml", tmp_path / f"{w}.toml")
    return _suite(tmp_path, TINY_WORLDS)


def test_a_world_point_flown_by_another_world_s_model_exits_2_naming_it(world_models,
                                                                      tmp_path):
    path = _world_suite(tmp_path)
    # the switching model at the moving points: the jammers' speeds differ there
    r = runner.invoke(app, ["evaluate", "--suite", str(path), "--model",
                            str(world_models["switching"]), "--out", str(tmp_path / "o")])
    assert r.exit_code == 2, r.output
    assert "point moving" in r.output and "jammers.speed_mps" in r.output
    assert "point switching:" not in r.output  # its own world: no difference
    assert not (tmp_path / "o").exists()
    r = runner.invoke(app, ["evaluate", "--suite", str(path), "--model",
                            f"nowhere={world_models['moving']}", "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and "--model" in r.output and "unknown point" in r.output
    r = runner.invoke(app, ["evaluate", "--suite", str(path), "--model",
                            f"moving={world_models['moving']}", "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and "--model: required, point 'switching'" in r.output


def test_a_tiny_worlds_suite_flies_each_point_with_its_own_model(world_models, tmp_path):
    path = _world_suite(tmp_path)
    out = tmp_path / "out"
    args = ["evaluate", "--suite", str(path), "--out", str(out), "--workers", "1",
            "--model", str(world_models["moving"]),  # moving and moving-free
            "--model", f"switching={world_models['switching']}"]
    r = runner.invoke(app, args)
    assert r.exit_code == 0, r.output
    rows = pq.read_table(out / "results.parquet").to_pylist()
    assert {(r["point"], r["policy"]) for r in rows if r["point"] == "moving-free"} == {
        ("moving-free", "bai"), ("moving-free", "unaware")}
    assert all(r["jammers"] == 0 for r in rows if r["point"] == "moving-free")
    for r in rows:
        assert r["steps"] > 0 and r["objective"] >= r["path_length_m"]  # lambda_1 = 1
        assert math.isfinite(r["objective"]) and 0 <= r["below_floor_steps"] <= r["steps"]
    summary = json.loads((out / "summary.json").read_text())
    metrics = {(p["point"], p["policy"], p["metric"]) for p in summary["points"]}
    assert ("switching", "bai", "objective_ratio_vs_expert") in metrics
    assert ("moving-free", "bai", "false_detections_per_km") in metrics
    assert ("moving", "bai", "false_detections_per_km") not in metrics  # it has jammers
    checked = [(c["point"], c["metric"]) for c in summary["checks"]]
    assert checked.count(("switching", "objective_ratio_vs_expert")) == 1
    assert ("moving", "objective_ratio_vs_expert") not in checked  # not one of its points
    assert ("moving-free", "false_detections_per_km") in checked
    state = json.loads((out / "evaluation.json").read_text())
    assert set(state["model_dir"]) == {"moving", "switching", "moving-free"}
    assert state["model_dir"]["switching"] == str(world_models["switching"].resolve())
    assert "obj. (5) bai / expert" in (out / "summary.md").read_text()
    assert (out / "figures" / "worlds_checks.png").stat().st_size > 0
    # rerun: everything resumes from disk; another model at one point is another evaluation
    r = runner.invoke(app, args)
    assert r.exit_code == 0 and "0 flown" in r.output, r.output
    r = runner.invoke(app, ["evaluate", "--suite", str(path), "--out", str(out),
                            "--workers", "1", "--model", str(world_models["moving"]),
                            "--model", f"switching={world_models['moving']}",
                            "--allow-world-mismatch"])
    assert r.exit_code == 2 and "another configuration" in r.output


def test_each_point_flies_its_own_ppo_bundle(tmp_path):
    pytest.importorskip("stable_baselines3")
    from gdbn.inference.evaluation_models import resolve_rl

    for seed in (1, 2):  # two tiny bundles: the plumbing, not the learning
        r = runner.invoke(app, ["rl", "train", "--algo", "ppo", "--timesteps", "300", "--seed",
                                str(seed), "--regions", "4", "--jammers", "1", "--max-regions",
                                "5", "--out", str(tmp_path / f"ppo{seed}"), "--no-progress"])
        assert r.exit_code == 0, r.output
    text = HEAD.replace('["expert", "bai"]', '["expert", "ppo"]') + _point("a") + _point("b")
    # point b without a bundle of its own, and no [rl] nor --rl-model: refused
    lone = _suite(tmp_path, text + f'\n[rl_points.a]\nppo = "{tmp_path / "ppo1"}"\n')
    with pytest.raises(EvaluationError, match="--rl-model: required"):
        resolve_rl(load_suite(lone))
    path = _suite(tmp_path, text + f'\n[rl_points.a]\nppo = "{tmp_path / "ppo1"}"\n'
                  f'\n[rl_points.b]\nppo = "{tmp_path / "ppo2"}"\n')
    wide, per_point = resolve_rl(load_suite(path))
    assert wide == {} and {k: v["ppo"]["dir"] for k, v in per_point.items()} == {
        "a": str((tmp_path / "ppo1").resolve()), "b": str((tmp_path / "ppo2").resolve())}
    # --rl-model POINT:POLICY=DIR gives point b its bundle instead of the table
    wide, by_cli = resolve_rl(load_suite(lone), {"b:ppo": str(tmp_path / "ppo2")})
    assert wide == {} and {k: v["ppo"]["dir"] for k, v in by_cli.items()} == {
        k: v["ppo"]["dir"] for k, v in per_point.items()}
    with pytest.raises(EvaluationError, match="unknown point 'zz'"):
        resolve_rl(load_suite(lone), {"zz:ppo": str(tmp_path / "ppo2")})
    out = tmp_path / "out"
    r = runner.invoke(app, ["evaluate", "--suite", str(lone), "--out", str(out),
                            "--workers", "1", "--no-progress",
                            "--rl-model", f"b:ppo={tmp_path / 'ppo2'}"])
    assert r.exit_code == 0, r.output
    state = json.loads((out / "evaluation.json").read_text())
    assert {k: v["ppo"]["dir"] for k, v in state["rl_point_models"].items()} == {
        k: v["ppo"]["dir"] for k, v in per_point.items()}
    assert set(state["config"]["rl_points_manifest_sha256"]) == {"a", "b"}
    rows = pq.read_table(out / "results.parquet").to_pylist()
    assert sum(r["policy"] == "ppo" for r in rows) == 4


def test_the_benchmark_s_suite_leaves_out_the_worlds_it_could_not_train(tmp_path):
    import tomllib

    from benchmarks.bench_worlds import SUITE, _derived_suite

    suite = tomllib.loads(SUITE.read_text())
    path = _derived_suite(suite, tmp_path, True, {"moving": {"ppo": "/m/ppo", "dqn": "/m/dqn"}},
                          failed={"physical"})
    derived = load_suite(path)
    names = [p.name for p in derived.points]
    assert "physical" not in names and "physical-free" not in names and len(names) == 8
    assert all(suite_world.is_absolute() for suite_world in map(derived.world_path,
                                                                derived.points))
    assert derived.seeds_per_point == 2 and derived.agent.n_particles == 100
    # the physical-only checks went with their point; the others stay
    assert not any(c.metric == "objective_ratio_vs_expert" for c in derived.checks)
    assert len(derived.checks) == len(suite["checks"]) - 3
    # the PPO/DQN columns fly where a world has bundles (not at its jammer-free twin)
    assert derived.policies[-2:] == ["ppo", "dqn"] and set(derived.rl_points) == {"moving"}
    no_rl = load_suite(_derived_suite(suite, tmp_path, False, {"moving": {}}, failed=set()))
    assert "ppo" not in no_rl.policies and no_rl.seeds_per_point == 20


def test_leaving_a_world_out_keeps_the_other_points_seeds(tmp_path):
    import tomllib

    from benchmarks.bench_worlds import SUITE, _derived_suite
    from gdbn.inference.evaluation_suite import plan_tasks

    suite = tomllib.loads(SUITE.read_text())

    def seeds(failed):
        root = tmp_path / str(len(failed))
        root.mkdir()
        path = _derived_suite(suite, root, False, {}, failed, seeds=3)
        tasks = plan_tasks(load_suite(path))
        return {(t["point"], t["seed_index"]): t["scenario_seed"] for t in tasks}

    full, without = seeds(set()), seeds({"physical", "switching"})
    assert full[("moving", 0)] == suite["seed_base"] + 1000 * 1  # the suite's own rule
    assert without and all(full[key] == seed for key, seed in without.items())
    assert {point for point, _ in without} == {p for p, _ in full} - {
        "physical", "physical-free", "switching", "switching-free"}


@pytest.mark.parametrize("arg", ["", "moving,nowhere", ","])
def test_the_benchmark_refuses_unknown_worlds(arg, capsys):
    from benchmarks.bench_worlds import main

    with pytest.raises(SystemExit) as exc:
        main(["--worlds", arg])
    assert exc.value.code == 2
    assert "--worlds: expected names among physical, moving" in capsys.readouterr().err
