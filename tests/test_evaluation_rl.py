"""The evaluation flies the deep-RL baselines: ppo/dqn columns, their bundles, ratios, refusals.

Bundles are trained here on tiny budgets (one PPO rollout of 1024 decisions,
300 DQN decisions): the tests check the plumbing of ``gdbn evaluate``, not
that the policies learn (benchmarks/tune_rl.py and bench_rl.py do).
"""

from __future__ import annotations

import json
import math

import pytest
from typer.testing import CliRunner

from gdbn.cli import app
from gdbn.datasets.generate import generate_dataset
from gdbn.inference.evaluation import load_suite
from gdbn.models.world import WorldModel

pytest.importorskip("stable_baselines3")

runner = CliRunner()

SUITE = """
schema = 1
name = "tiny-rl"
policies = ["expert", "bai", "ppo", "dqn"]
seeds_per_point = 2
seed_base = 3_100_000

[agent]
n_particles = 200

[[points]]
name = "J1"
sweep = "jammers"
regions = 4
jammers = 1

[[points]]
name = "J2"
sweep = "jammers"
regions = 4
jammers = 2

[[checks]]
policy = "bai"
metric = "interference_ratio_vs_ppo"
op = "<="
value = 0.3
target = true
"""


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


@pytest.fixture(scope="module")
def bundles(tmp_path_factory):
    root = tmp_path_factory.mktemp("evaluation_rl")
    for algo, steps in (("ppo", 300), ("dqn", 300)):
        r = invoke("rl", "train", "--algo", algo, "--timesteps", steps, "--seed", 1,
                   "--regions", 4, "--jammers", "1-2", "--max-regions", 5,
                   "--out", root / algo, "--no-progress")
        assert r.exit_code == 0, r.output
    generate_dataset(root / "data", missions=30, regions=6, jammers=2, seed=515,
                     workers=1, progress=False)
    WorldModel.fit(root / "data", random_state=0).save(root / "model")
    return root


def test_a_suite_with_ppo_and_dqn_flows_through_evaluate(bundles, tmp_path):
    suite = tmp_path / "tiny.toml"
    # the suite names the dqn bundle; ppo's comes from --rl-model (relative paths: the suite's)
    suite.write_text(SUITE + f'\n[rl]\ndqn = "{bundles / "dqn"}"\n')
    out = tmp_path / "out"
    r = invoke("evaluate", "--suite", suite, "--model", bundles / "model", "--out", out,
               "--rl-model", f"ppo={bundles / 'ppo'}", "--workers", 1, "--no-progress")
    assert r.exit_code == 0, r.output
    summary = json.loads((out / "summary.json").read_text())
    rows = summary["points"]
    for point in ("J1", "J2"):
        for policy in ("ppo", "dqn"):
            got = {x["metric"] for x in rows if x["point"] == point and x["policy"] == policy}
            assert {"total_interference_w", "complete"} <= got
            assert "interference_ratio_vs_ppo" not in got  # learners are not compared
        bai = {x["metric"]: x for x in rows if x["point"] == point and x["policy"] == "bai"}
        for q in ("ppo", "dqn"):
            ratio = bai[f"interference_ratio_vs_{q}"]
            assert ratio["n"] == 2
            # the pooled ratio is sum(bai) / sum(learner) over the point's scenarios
            mine = [x for x in _flights(out, point, "bai")]
            theirs = [x for x in _flights(out, point, q)]
            num = sum(x["total_interference_w"] for x in mine)
            den = sum(x["total_interference_w"] for x in theirs)
            if den > 0:
                assert ratio["mean"] == pytest.approx(num / den, rel=1e-12)
            else:
                assert math.isnan(ratio["mean"]) or math.isinf(ratio["mean"])
    checks = [c for c in summary["checks"] if c["metric"] == "interference_ratio_vs_ppo"]
    assert len(checks) == 2 and all(c["kind"] == "target" for c in checks)
    md = (out / "summary.md").read_text()
    for column in ("I PPO (W)", "I DQN (W)", "bai / PPO", "bai / DQN", "PPO complete",
                   "DQN complete"):
        assert column in md
    state = json.loads((out / "evaluation.json").read_text())
    assert set(state["config"]["rl_manifest_sha256"]) == {"ppo", "dqn"}
    assert (out / "figures" / "jammers_interference_time.png").stat().st_size > 0
    flight = _flights(out, "J1", "ppo")[0]
    assert flight["policy"] == "ppo" and flight["regions"] == 4
    # rerun: everything resumes from disk
    r = invoke("evaluate", "--suite", suite, "--model", bundles / "model", "--out", out,
               "--rl-model", f"ppo={bundles / 'ppo'}", "--workers", 1, "--no-progress")
    assert r.exit_code == 0 and "0 flown" in r.output, r.output
    # a bundle of the other algorithm is refused, naming the option
    r = invoke("evaluate", "--suite", suite, "--model", bundles / "model", "--out", out,
               "--rl-model", f"ppo={bundles / 'dqn'}", "--workers", 1, "--no-progress")
    assert r.exit_code == 2 and "--rl-model" in r.output, r.output


def _flights(out, point, policy):
    return [json.loads(p.read_text()) for p in sorted((out / "runs" / point).glob(
        f"*-{policy}.json"))]


@pytest.mark.parametrize("extra, field", [
    ([], "--rl-model: required, the suite flies 'ppo'"),
    (["--rl-model", "ppo"], "--rl-model: expected POLICY=DIR"),
    (["--rl-model", "sac=/x"], "--rl-model: expected POLICY=DIR"),
    (["--rl-model", "ppo=/nonexistent", "--rl-model", "dqn=/nonexistent"], "--rl-model: ppo"),
])
def test_a_suite_flying_ppo_without_a_bundle_exits_2_naming_the_option(
    bundles, tmp_path, extra, field
):
    suite = tmp_path / "tiny.toml"
    suite.write_text(SUITE)
    out = tmp_path / "out"
    r = invoke("evaluate", "--suite", suite, "--model", bundles / "model", "--out", out,
               *extra, "--no-progress")
    assert r.exit_code == 2, r.output
    assert field in r.output and "Traceback" not in r.output
    assert not out.exists()


def test_the_paper_suite_flies_ppo_and_dqn_and_refuses_without_bundles(bundles, tmp_path):
    paper = load_suite("paper")
    assert {"ppo", "dqn"} <= set(paper.policies)
    targets = {c.metric for c in paper.checks if c.target}
    assert {"interference_ratio_vs_ppo", "interference_ratio_vs_dqn"} <= targets
    # the original Q-learning comparison stays a requirement
    required = {c.metric for c in paper.checks if not c.target}
    assert "interference_ratio_vs_qlearning_insitu" in required
    r = invoke("evaluate", "--suite", "paper", "--model", bundles / "model",
               "--out", tmp_path / "out", "--no-progress")
    assert r.exit_code == 2 and "--rl-model: required" in r.output, r.output


def test_a_bundle_of_another_world_is_refused_unless_allowed(bundles, tmp_path):
    from pathlib import Path

    physical = Path(__file__).resolve().parents[1] / "worlds" / "physical.toml"
    other = tmp_path / "dqn-physical"
    r = invoke("rl", "train", "--algo", "dqn", "--timesteps", 100, "--world", physical,
               "--regions", 4, "--jammers", 1, "--max-regions", 5, "--out", other,
               "--no-progress")
    assert r.exit_code == 0, r.output
    suite = tmp_path / "tiny.toml"
    suite.write_text(SUITE.replace('"bai", "ppo", "dqn"', '"dqn"').split("[[checks]]")[0]
                     .replace("[agent]\nn_particles = 200\n", ""))
    args = ["evaluate", "--suite", suite, "--out", tmp_path / "out", "--rl-model",
            f"dqn={other}", "--workers", 1, "--no-progress"]
    r = invoke(*args)
    assert r.exit_code == 2 and "channel.jamming" in r.output, r.output
    r = invoke(*args, "--allow-world-mismatch")
    assert r.exit_code == 0, r.output
