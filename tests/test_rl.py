"""Deep-RL baselines: the jammer-blind env, safetensors bundles, training, resume and flights.

Training budgets here are tiny (one PPO rollout of 1024 decisions, 1100 DQN
decisions): these tests check the plumbing end to end through the CLI, not
that the policies learn; benchmarks/bench_rl.py trains them for real.
"""

from __future__ import annotations

import json
import math
import shutil

import numpy as np
import pytest
from typer.testing import CliRunner

from gdbn.cli import app
from gdbn.datasets.generator import random_scenario
from gdbn.datasets.scenario import parse_scenario, save_scenario
from gdbn.inference.records import RunRecord
from gdbn.inference.rl.env import MissionEnv, _tour_length, prior_missions

pytest.importorskip("stable_baselines3")

runner = CliRunner()


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


def nearest_heading(obs, n_headings=8):
    """A scripted policy: head for the first target slot if unvisited, else home."""
    rel = obs[10:12] if obs[13] == 0 and obs[14] == 1 else obs[4:6]
    k = int(np.round(math.atan2(rel[1], rel[0]) / (2 * math.pi / n_headings)))
    return k % n_headings


# ------------------------------------------------------------------ the env


def test_observation_never_holds_the_jammers():
    s = random_scenario(6, 3, 11)
    data = s.to_dict()
    data["jammers"] = [{"position": [100.0, 900.0], "power_w": 1.0}]
    other = parse_scenario(data)
    a, b = MissionEnv(s), MissionEnv(other)
    oa, _ = a.reset()
    ob, _ = b.reset()
    assert oa.shape == ob.shape == (10 + 5 * 10,)
    # SINR and its change (entries 7, 8) are the only entries jammers can move
    keep = np.r_[0:7, 9:oa.size]
    for k in (0, 1, 2, 3):
        np.testing.assert_array_equal(oa[keep], ob[keep])
        oa, *_ = a.step(k)
        ob, *_ = b.step(k)


def test_scripted_flight_completes_and_the_return_is_objective_plus_documented_terms():
    s = random_scenario(5, 2, 3)
    # gamma 1: the shaping telescopes to Phi(end) - Phi(start) = lambda_1 * tour0 exactly
    env = MissionEnv(s, gamma=1.0)
    obs, _ = env.reset()
    total, objective, done = 0.0, 0.0, False
    while not done:
        obs, r, terminated, truncated, info = env.step(nearest_heading(obs))
        total += r
        objective += info["objective"]
        done = terminated or truncated
    assert terminated and info["is_success"]
    m = env.mission_env.run_metrics()
    assert m["complete"] and sorted(m["visited"]) == list(range(5))
    assert objective == pytest.approx(m["objective"], rel=1e-12)
    lam, step_m, scale = 1.0, 1.0, 10.0  # the scenario's lambda_1, step_m; macro-step 10 m
    charge = lam * (m["n_steps"] * step_m - m["path_length_m"])
    tour0 = _tour_length(env.mission_env.start_xy, env.mission_env.targets_xy,
                         env.mission_env.start_xy)
    # float64 sums over ~300 decisions: 1e-9 relative is far above rounding
    assert total * scale == pytest.approx(-(m["objective"] + charge) + lam * tour0, rel=1e-9)


def test_prior_missions_are_redrawn_every_episode_and_seeded():
    env = MissionEnv(prior_missions(4, 2))
    env.reset(seed=5)
    first = env.mission_env.scenario
    env.reset()
    second = env.mission_env.scenario
    assert first.seed != second.seed and first.seed >= 10**9
    assert first.targets != second.targets and first.jammers != second.jammers
    env.reset(seed=5)
    assert env.mission_env.scenario == first


def test_env_refuses_bad_input_naming_the_parameter():
    with pytest.raises(ValueError, match="max_regions"):
        MissionEnv(random_scenario(12, 1, 0))
    with pytest.raises(ValueError, match="shaping"):
        MissionEnv(random_scenario(3, 1, 0), shaping="bonus")
    with pytest.raises(TypeError, match="missions"):
        MissionEnv(3)
    env = MissionEnv(random_scenario(3, 1, 0))
    env.reset()
    with pytest.raises(ValueError, match="action"):
        env.step(8)


# ------------------------------------------------ training, bundles, flights


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    import stable_baselines3
    from stable_baselines3.common import save_util

    def refuse(*args, **kwargs):
        raise AssertionError("SB3's zip format was used")

    mp = pytest.MonkeyPatch()
    for owner, name in ((save_util, "load_from_zip_file"), (save_util, "save_to_zip_file"),
                        (stable_baselines3.PPO, "load"), (stable_baselines3.DQN, "load"),
                        (stable_baselines3.PPO, "save"), (stable_baselines3.DQN, "save")):
        mp.setattr(owner, name, refuse)
    root = tmp_path_factory.mktemp("rl")
    runs = {}
    for algo, steps in (("ppo", 300), ("dqn", 1100)):
        out = root / algo
        r = invoke("rl", "train", "--algo", algo, "--timesteps", steps, "--seed", 3, "--out", out,
                   "--regions", 6, "--jammers", 2, "--checkpoint-every", 500, "--no-progress")
        assert r.exit_code == 0, r.output
        runs[algo] = (out, json.loads(r.output))
    yield root, runs, mp
    mp.undo()


def test_train_writes_safetensors_and_a_manifest_never_a_zip(trained):
    root, runs, _ = trained
    assert not list(root.rglob("*.zip"))
    for algo, (out, summary) in runs.items():
        manifest = json.loads((out / "manifest.json").read_text())
        assert manifest["algo"] == algo and manifest["seed"] == 3
        assert manifest["training"] == {"regions": 6, "jammers": 2}
        assert manifest["observation_space"]["shape"] == [60]
        assert manifest["action_space"] == {"n": 8}
        for key in ("net_arch", "hyperparameters", "wall_time_s", "versions", "env", "curve"):
            assert key in manifest
        assert (out / "policy.safetensors").is_file()
        assert (out / "optimizer.safetensors").is_file()
        # PPO trains whole rollouts: 300 asked, one rollout of n_steps = 1024 flown
        assert summary["timesteps"] == manifest["timesteps"] == (1024 if algo == "ppo" else 1100)
    assert (runs["dqn"][0] / "replay_buffer.safetensors").is_file()


def test_save_then_load_gives_identical_actions_and_optimizer(trained):
    import torch

    from gdbn.inference.rl.bundle import load_bundle, save_bundle

    root, runs, _ = trained
    obs = np.random.default_rng(0).normal(size=(64, 60)).astype(np.float32)
    for algo, (out, _) in runs.items():
        model, manifest = load_bundle(out, algo)
        copy = save_bundle(model, root / f"{algo}-copy", manifest)
        again, _ = load_bundle(copy, algo)
        a1, _ = model.predict(obs, deterministic=True)
        a2, _ = again.predict(obs, deterministic=True)
        np.testing.assert_array_equal(a1, a2)
        for k, v in model.policy.state_dict().items():
            assert torch.equal(v, again.policy.state_dict()[k]), k
        s1, s2 = model.policy.optimizer.state_dict(), again.policy.optimizer.state_dict()
        assert s1["state"].keys() == s2["state"].keys() and s1["state"]
        for i in s1["state"]:
            for k, v in s1["state"][i].items():
                assert torch.equal(v, s2["state"][i][k]), (i, k)
    # the trained weights differ from a fresh init: training did update them
    from gdbn.inference.rl.bundle import build_model

    fresh = build_model(manifest, seed=3)
    trained_sd = model.policy.state_dict()
    assert any(not torch.equal(v, trained_sd[k]) for k, v in fresh.policy.state_dict().items())


def test_rerun_resumes_from_the_last_checkpoint(trained):
    root, runs, _ = trained
    out = root / "dqn-resume"
    shutil.copytree(runs["dqn"][0], out)
    assert [p.name for p in (out / "checkpoints").iterdir()] == ["step-000000001000"]
    for name in ("manifest.json", "policy.safetensors", "optimizer.safetensors"):
        (out / name).unlink()  # as if interrupted after the checkpoint at 1000
    r = invoke("rl", "train", "--algo", "dqn", "--timesteps", 1200, "--seed", 3, "--out", out,
               "--regions", 6, "--jammers", 2, "--checkpoint-every", 500, "--no-progress")
    assert r.exit_code == 0, r.output
    summary = json.loads(r.output)
    assert summary["resumed_from"] == 1000 and summary["timesteps"] == 1200
    from gdbn.inference.rl.bundle import load_bundle

    model, manifest = load_bundle(out, "dqn")
    # SB3 calls the callback before it stores the step's transition, so the checkpoint at
    # 1000 holds 999 transitions; the resumed run added its 200
    assert model.num_timesteps == 1200 and manifest["replay_buffer"]["pos"] == 999 + 200
    # another seed (or algo) is another run: refused, naming the option
    r = invoke("rl", "train", "--algo", "dqn", "--timesteps", 1300, "--seed", 4, "--out", out,
               "--regions", 6, "--jammers", 2, "--no-progress")
    assert r.exit_code == 2 and "seed" in r.output


def test_fly_writes_a_deterministic_schema_1_record(trained, tmp_path):
    _, runs, _ = trained
    s = random_scenario(6, 2, 200_001)
    path = save_scenario(s, tmp_path / "s.json")
    for algo, (out, _) in runs.items():
        records = []
        for k in (1, 2):
            r = invoke("fly", "--policy", algo, "--model", out, "--scenario", path,
                       "--out", tmp_path / f"{algo}{k}.json")
            assert r.exit_code == 0, r.output
            records.append(RunRecord.load(tmp_path / f"{algo}{k}.json"))
        rec = records[0]
        assert rec.policy == algo and rec.seed == 200_001
        assert rec.trajectory == records[1].trajectory
        assert len(rec.sinr_db) == len(rec.trajectory) > 1
        assert rec.extra["rl"]["training_timesteps"] == (1024 if algo == "ppo" else 1100)
        assert rec.extra["rl"]["decisions"] <= rec.extra["rl"]["decision_budget"]


@pytest.mark.parametrize("case, field", [
    ("missing", "--model"), ("empty", "manifest.json"), ("wrong_algo", "algo"),
    ("not_rl", "format"), ("none", "--model"), ("too_many_targets", "--scenario"),
])
def test_fly_refuses_a_bad_model_naming_the_field(trained, tmp_path, case, field):
    _, runs, _ = trained
    sc = random_scenario(12 if case == "too_many_targets" else 4, 1, 5)
    path = save_scenario(sc, tmp_path / "s.json")
    model = runs["ppo"][0]
    policy = "ppo"
    if case == "missing":
        model = tmp_path / "nope"
    elif case == "empty":
        model = tmp_path / "empty"
        model.mkdir()
    elif case == "wrong_algo":
        policy = "dqn"
    elif case == "not_rl":
        model = tmp_path / "bundle"
        model.mkdir()
        (model / "manifest.json").write_text(json.dumps({"format": "gdbn-world-model"}))
    args = ["fly", "--policy", policy, "--scenario", path, "--out", tmp_path / "r.json"]
    if case != "none":
        args += ["--model", model]
    r = invoke(*args)
    assert r.exit_code == 2, r.output
    assert field in r.output and "Traceback" not in r.output
    assert not (tmp_path / "r.json").exists()


@pytest.mark.parametrize("args, field", [
    (("--algo", "sac"), "--algo"), (("--timesteps", 0), "--timesteps"),
    (("--regions", 0), "--regions"), (("--seed", -1), "--seed"),
])
def test_rl_train_refuses_bad_options(tmp_path, args, field):
    r = invoke("rl", "train", "--out", tmp_path / "run", *args, "--no-progress")
    assert r.exit_code == 2 and field in r.output
    assert not (tmp_path / "run").exists()


def test_a_tampered_manifest_is_refused_naming_the_field(trained, tmp_path):
    from gdbn.inference.rl.bundle import RlBundleError, load_bundle

    _, runs, _ = trained
    bundle = tmp_path / "b"
    shutil.copytree(runs["ppo"][0], bundle, ignore=shutil.ignore_patterns("checkpoints"))
    manifest = json.loads((bundle / "manifest.json").read_text())
    manifest["env"]["max_regions"] = 5  # an observation of 35 entries, not the weights' 60
    (bundle / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(RlBundleError, match=r"observation_space\.shape"):
        load_bundle(bundle, "ppo")
    manifest["env"]["max_regions"] = 10
    manifest["net_arch"] = {"pi": [32], "vf": [32]}
    (bundle / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(RlBundleError, match="policy.safetensors"):
        load_bundle(bundle, "ppo")


def test_train_policy_refuses_unknown_settings(tmp_path):
    from gdbn.inference.rl.training import train_policy

    with pytest.raises(ValueError, match="hyperparameters"):
        train_policy("ppo", tmp_path, timesteps=10, hyperparameters={"n_step": 8})
    with pytest.raises(ValueError, match="timesteps"):
        train_policy("dqn", tmp_path, timesteps=0)


# ------------------------------------------------------- worlds and mission counts


def test_prior_missions_of_a_world_and_count_ranges():
    from pathlib import Path

    from gdbn.datasets.generator import scenario_from_world
    from gdbn.datasets.world import load_world

    world = load_world(Path(__file__).resolve().parents[1] / "worlds" / "physical.toml")
    rng = np.random.default_rng(0)
    drawn = [prior_missions((3, 5), (1, 2), world)(rng) for _ in range(40)]
    # 40 draws of uniform counts on 3 and 2 values: each value seen (miss chance < 1e-6)
    assert {len(s.targets) for s in drawn} == {3, 4, 5}
    # the generator drops a jammer it cannot place feasibly (physical world's 150 m radii)
    assert {1, 2} <= {len(s.jammers) for s in drawn} <= {0, 1, 2}
    assert all(s.channel == world.channel for s in drawn)
    one = drawn[0]
    assert one == scenario_from_world(world, len(one.targets), len(one.jammers), one.seed)
    # a fixed count draws nothing extra: the paper's missions are random_scenario's
    a, b = np.random.default_rng(4), np.random.default_rng(4)
    s = prior_missions(4, 2)(a)
    assert s == random_scenario(4, 2, int(b.integers(10**9, 2**62)))
    with pytest.raises(ValueError, match="n_regions"):
        prior_missions((5, 3), 1)


def test_rl_train_world_is_recorded_and_fly_applies_the_mismatch_rule(tmp_path):
    from pathlib import Path

    physical = Path(__file__).resolve().parents[1] / "worlds" / "physical.toml"
    out = tmp_path / "dqn"
    r = invoke("rl", "train", "--algo", "dqn", "--timesteps", 200, "--world", physical,
               "--regions", "3-4", "--jammers", 1, "--max-regions", 5, "--out", out,
               "--no-progress")
    assert r.exit_code == 0, r.output
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["training"]["regions"] == [3, 4]
    assert manifest["training"]["world"]["channel"]["jamming"] == "physical"
    assert manifest["env"]["max_regions"] == 5
    paper = tmp_path / "paper.json"
    own = tmp_path / "own.json"
    assert invoke("scenario", "random", "--regions", 4, "--jammers", 1, "--seed", 3,
                  "--out", paper).exit_code == 0
    assert invoke("scenario", "random", "--regions", 4, "--jammers", 1, "--seed", 3,
                  "--world", physical, "--out", own).exit_code == 0
    args = ["fly", "--policy", "dqn", "--model", out, "--out", tmp_path / "r.json"]
    r = invoke(*args, "--scenario", paper)
    assert r.exit_code == 2 and "channel.jamming" in r.output, r.output
    assert not (tmp_path / "r.json").exists()
    r = invoke(*args, "--scenario", paper, "--allow-world-mismatch")
    assert r.exit_code == 0, r.output
    record = json.loads((tmp_path / "r.json").read_text())
    assert any("channel.jamming" in w for w in record["extra"]["warnings"])
    r = invoke(*args, "--scenario", own)
    assert r.exit_code == 0, r.output
    assert "warnings" not in json.loads((tmp_path / "r.json").read_text())["extra"]


@pytest.mark.parametrize("args, field", [
    (("--regions", "5-3"), "--regions"), (("--regions", 12), "--regions"),
    (("--jammers", "x"), "--jammers"), (("--max-regions", 0), "--max-regions"),
    (("--world", "/nonexistent.toml"), "--world"),
])
def test_rl_train_refuses_bad_mission_options(tmp_path, args, field):
    r = invoke("rl", "train", "--out", tmp_path / "run", *args, "--no-progress")
    assert r.exit_code == 2 and field in r.output, r.output
    assert not (tmp_path / "run").exists()


def test_reward_scale_multiplies_the_reward_and_not_the_objective():
    s = random_scenario(4, 1, 11)
    envs = [MissionEnv(s, reward_scale=k) for k in (1.0, 0.05)]
    for env in envs:
        env.reset()
    for _ in range(5):
        (_, r1, *_, i1), (_, r2, *_, i2) = (env.step(2) for env in envs)
        assert r2 == pytest.approx(0.05 * r1, rel=1e-12) and i1["objective"] == i2["objective"]
    with pytest.raises(ValueError, match="reward_scale"):
        MissionEnv(s, reward_scale=0.0)


# ------------------------------------------------------------ shaping


def test_progress_shaping_telescopes_without_discount_whatever_the_learners_gamma():
    s = random_scenario(5, 2, 3)
    totals = []
    for gamma in (1.0, 0.99):
        env = MissionEnv(s, gamma=gamma)  # shaping "progress", the default
        obs, _ = env.reset()
        total, done = 0.0, False
        while not done:
            obs, r, terminated, truncated, _ = env.step(nearest_heading(obs))
            total += r
            done = terminated or truncated
        assert terminated
        totals.append(total)
    # the same flight, so the same sum: Phi' - Phi does not depend on gamma (1e-12: rounding)
    assert totals[1] == pytest.approx(totals[0], rel=1e-12)


@pytest.mark.parametrize("shaping, pays", [("progress", False), ("tour", True)])
def test_standing_still_pays_only_under_discounted_tour_shaping(shaping, pays):
    # no jammers, so a decision's cost is its distance and the time charge alone
    s = random_scenario(10, 0, 21)
    env = MissionEnv(s, gamma=0.99, shaping=shaping)
    env.reset()
    stuck = []
    for _ in range(150):  # heading east until the UAV pushes on the area's east edge
        before = env.mission_env.position.copy()
        _, r, terminated, truncated, _ = env.step(0)
        assert not (terminated or truncated)
        if np.array_equal(before, env.mission_env.position):
            stuck.append(r)
    assert len(stuck) > 10, "the flight never reached the area's edge"
    if pays:
        # gamma Phi - Phi = 0.01 |Phi| > the charge of 1: loitering far from completion pays
        assert min(stuck) > 0.0
    else:
        # progress shaping: a decision that moves nothing costs exactly its time charge
        np.testing.assert_allclose(stuck, -1.0, rtol=0, atol=1e-12)


# ------------------------------------------------- demonstrations (warm start)


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    out = tmp_path_factory.mktemp("demos") / "data"
    r = invoke("generate", "--missions", 3, "--regions", 4, "--jammers", 2, "--seed", 0,
               "--shard-size", 2, "--workers", 1, "--out", out, "--no-progress")
    assert r.exit_code == 0, r.output
    return out


def test_a_replayed_demonstration_follows_the_expert_and_completes(demos):
    from gdbn.datasets.storage import load_dataset
    from gdbn.inference.rl.demonstrations import _replay

    for demo in load_dataset(demos).iter_missions(columns=["x", "y"], hypothesis=1):
        env = MissionEnv(demo.scenario())
        path = demo.path_xy(1)
        obs, actions, returns, complete = _replay(env, path, 0.99)
        assert complete and len(obs) == len(actions) == len(returns) > 10
        assert set(actions) <= set(range(8))
        flown = env.mission_env.trajectory
        gap = np.min(np.hypot(*(flown[:, None, :] - path[None, :, :]).transpose(2, 0, 1)),
                     axis=1)
        # 8 headings aimed one macro-step (10 m) ahead: never further than that off the path
        assert gap.max() <= 10.0


def test_cloning_fits_the_demonstrated_headings(demos):
    from gdbn.inference.rl.bundle import build_model
    from gdbn.inference.rl.demonstrations import demonstration_samples, pretrain_policy
    from gdbn.inference.rl.training import _wanted_run

    samples = demonstration_samples(demos, {"max_regions": 10}, 0.99)
    rec = samples["record"]
    assert rec["missions"] == 3 and rec["replays_complete"] == 1.0
    assert samples["observations"].shape == (rec["decisions"], 60)
    manifest = json.loads((demos / "manifest.json").read_text())
    assert rec["config_sha256"] == manifest["config_sha256"]
    for algo in ("ppo", "dqn"):
        model = build_model(_wanted_run(algo, 10, 0, 4, 2, 10, {}, {}), seed=0)
        obs = samples["observations"]
        before = np.mean(model.predict(obs, deterministic=True)[0] == samples["actions"])
        fit = pretrain_policy(model, samples, seed=0, epochs=20)
        after = np.mean(model.predict(obs, deterministic=True)[0] == samples["actions"])
        assert fit["accuracy"] == pytest.approx(after, abs=1e-4)  # rounded to 4 digits
        # 8 headings: chance is 1/8; 20 epochs over ~900 decisions of 3 missions reach
        # well above it (measured ~0.7-0.8), a fresh network does not
        assert after >= 0.5 and after > before + 0.25, (algo, before, after)
    with pytest.raises(ValueError, match="settings"):
        pretrain_policy(model, samples, epoch=3)


def test_rl_train_with_demonstrations_records_them_and_refuses_another_dataset(demos,
                                                                               tmp_path):
    out = tmp_path / "ppo"
    args = ["rl", "train", "--algo", "ppo", "--timesteps", 100, "--regions", 4,
            "--jammers", 2, "--out", out, "--no-progress"]
    r = invoke(*args, "--demonstrations", demos, "--demonstration-missions", 2)
    assert r.exit_code == 0, r.output
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["training"]["demonstrations"] == {"dataset": str(demos.resolve()),
                                                      "missions": 2}
    assert manifest["pretraining"]["missions"] == 2
    assert json.loads(r.output)["pretraining"]["accuracy"] == manifest["pretraining"]["accuracy"]
    # resuming with other demonstrations is another run: refused, naming the entry
    r = invoke(*args[:5], 2000, *args[6:], "--demonstrations", demos)
    assert r.exit_code == 2 and "demonstrations" in r.output, r.output
    # resuming without them (the dataset is not needed again) keeps the record
    r = invoke(*args[:5], 1100, *args[6:])
    assert r.exit_code == 0, r.output
    resumed = json.loads((out / "manifest.json").read_text())
    assert resumed["timesteps"] == 2048 and resumed["pretraining"] == manifest["pretraining"]
    assert resumed["training"] == manifest["training"]
    r = invoke(*args[:-3], "--out", tmp_path / "other", "--no-progress", "--demonstrations",
               tmp_path / "nope")
    assert r.exit_code == 2 and "--demonstrations" in r.output
    r = invoke(*args[:-3], "--out", tmp_path / "other", "--no-progress",
               "--demonstration-missions", 2)
    assert r.exit_code == 2 and "--demonstration-missions" in r.output
    # demonstrations of 4 targets do not fit a policy of at most 3
    r = invoke("rl", "train", "--algo", "ppo", "--timesteps", 10, "--regions", 3,
               "--max-regions", 3, "--out", tmp_path / "small", "--no-progress",
               "--demonstrations", demos)
    assert r.exit_code == 2 and "--demonstrations" in r.output and "max_regions" in r.output


# ------------------------------------------------------------ tuning script


def test_tune_rl_scores_on_the_suites_points_with_seeds_it_never_uses():
    from benchmarks import tune_rl
    from gdbn.inference.evaluation_suite import load_suite, plan_tasks

    tasks = plan_tasks(load_suite("paper"))
    points = list(dict.fromkeys((t["point"], t["regions"], t["jammers"]) for t in tasks))
    assert [(n, j) for _, n, j in points] == tune_rl.POINTS
    scenarios = tune_rl.tuning_scenarios(tune_rl.FULL_SEEDS)
    seeds = {s for *_, s in scenarios}
    assert len(seeds) == len(scenarios) == len(tune_rl.POINTS) * tune_rl.FULL_SEEDS
    assert not seeds & {t["scenario_seed"] for t in tasks}
    # bench_agent's seeds start at 200_000, the agent's tuning uses 500_000..599_999
    assert all(600_000 <= s < 1_000_000 for s in seeds)


def test_tune_rl_candidates_are_valid_training_settings():
    from benchmarks import tune_rl
    from gdbn.inference.rl.training import _wanted_run

    for name, algo, hyper, env, *extra in tune_rl.CANDIDATES:
        kwargs = {**tune_rl.SUITE_MISSIONS, **(extra[0] if extra else {})}
        demos = {"dataset": "d", "missions": kwargs["demonstrations"]} if (
            "demonstrations" in kwargs) else None
        wanted = _wanted_run(algo, kwargs.get("timesteps", 10), 0, kwargs["regions"],
                             kwargs["jammers"], 10, hyper, {**tune_rl.SUITE_ENV, **env},
                             demonstrations=demos)
        assert wanted["env"]["max_regions"] == 30, name


def test_the_observation_holds_the_nearest_target_slots_only():
    s = random_scenario(30, 3, 5)
    env = MissionEnv(s, max_regions=30, target_slots=10)
    full = MissionEnv(s, max_regions=30)  # no target_slots (older bundles): all 30
    obs, _ = env.reset()
    all_slots, _ = full.reset()
    assert obs.shape == (10 + 5 * 10,) and all_slots.shape == (10 + 5 * 30,)
    assert env.settings()["target_slots"] == 10 and full.settings()["target_slots"] == 30
    # the kept slots are the first ten of the full list: the nearest unvisited targets
    np.testing.assert_array_equal(obs, all_slots[:60])
    dist = all_slots[10:].reshape(30, 5)[:, 2]
    assert np.all(np.diff(dist) >= 0) and obs[10:].reshape(10, 5)[:, 2].max() <= dist[10]
    assert MissionEnv(random_scenario(4, 1, 0), max_regions=5).observation_space.shape == (35,)
    with pytest.raises(ValueError, match="target_slots"):
        MissionEnv(s, max_regions=30, target_slots=0)
