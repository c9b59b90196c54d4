"""Evaluation suites: a tiny suite end to end, output schemas, resume, kills and bad suites."""

import errno
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from gdbn.cli import app
from gdbn.datasets.generate import generate_dataset, mission_seed
from gdbn.inference.evaluation import (
    BUILTIN_SUITES,
    SUMMARY_COLUMNS,
    EvaluationError,
    evaluate,
    load_suite,
    plan_tasks,
    result_schema,
)
from gdbn.inference.records import RunRecord
from gdbn.models.world import WorldModel

REPO = Path(__file__).resolve().parents[1]
runner = CliRunner()
TRAIN_SEED = 909
WALL_CLOCK = ("wall_time_s",)  # the only columns allowed to differ between equal runs

TINY = """
schema = 1
name = "tiny"
policies = ["expert", "bai"]
seeds_per_point = 2
seed_base = 3_000_000

[agent]
n_particles = 200

[episode]
point = "J2"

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
metric = "interference_reduction_pooled"
op = ">="
value = 0.5
"""


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("evaluation")
    generate_dataset(root / "data", missions=40, regions=8, jammers=2, seed=TRAIN_SEED,
                     workers=1, progress=False)
    WorldModel.fit(root / "data", random_state=0).save(root / "model")
    return root / "model"


@pytest.fixture
def tiny(tmp_path):
    path = tmp_path / "tiny.toml"
    path.write_text(TINY)
    return path


@pytest.fixture(scope="module")
def tiny_run(model_dir, tmp_path_factory):
    root = tmp_path_factory.mktemp("tiny_run")
    (root / "tiny.toml").write_text(TINY)
    out = root / "out"
    r = runner.invoke(app, ["evaluate", "--suite", str(root / "tiny.toml"), "--model",
                            str(model_dir), "--out", str(out), "--workers", "1"])
    assert r.exit_code == 0, r.output
    return out, r.output


def _nan_equal(value):
    # NaN (no reference interference, no jammer encountered) must compare equal to itself.
    if isinstance(value, float) and math.isnan(value):
        return "nan"
    if isinstance(value, list):
        return [_nan_equal(v) for v in value]
    return value


def _table(out):
    rows = pq.read_table(out / "results.parquet").drop_columns(list(WALL_CLOCK)).to_pylist()
    return [{k: _nan_equal(v) for k, v in r.items()} for r in rows]


def test_tiny_suite_writes_every_output_with_its_schema(tiny_run):
    out, output = tiny_run
    assert "12 flights (12 flown" in output and "2 of 2 checks hold" in output
    table = pq.read_table(out / "results.parquet")
    assert table.schema.equals(result_schema(), check_metadata=False)
    rows = table.to_pylist()
    # 2 points x 2 seeds x (expert, bai and the unaware reference), in plan order
    assert [(r["point"], r["seed_index"], r["policy"]) for r in rows] == [
        (p, i, pol) for p in ("J1", "J2") for i in (0, 1) for pol in ("expert", "bai", "unaware")
    ]
    assert {r["scenario_seed"] for r in rows} == {3_000_000, 3_000_001, 3_001_000, 3_001_001}
    for r in rows:
        assert r["complete"] and r["regions"] == 4 and r["jammers"] == int(r["point"][1])
        assert len(r["jammer_true_x"]) == len(r["jammer_error_m"]) == r["jammers"]
        if r["policy"] == "expert":
            assert r["total_interference_w"] == 0.0 and r["time_ratio_vs_expert"] == 1.0
            assert r["interference_reduction"] in (1.0, None) or math.isnan(
                r["interference_reduction"])
        if r["policy"] == "bai":
            assert r["n_estimates"] >= r["n_encountered"] >= 0
            # one-to-one: no estimate serves two jammers; the RMSE is over the
            # matched encountered jammers, the missed ones are counted beside it
            used = [k for k in r["jammer_estimate"] if k >= 0]
            assert len(set(used)) == len(used) and r["n_spurious"] == r["n_estimates"] - len(used)
            assert r["n_jammers_missed"] == sum(
                hit and k < 0 for hit, k in zip(r["jammer_encountered"], r["jammer_estimate"],
                                                strict=True))
            errors = [e for e, hit, k in zip(r["jammer_error_m"], r["jammer_encountered"],
                                             r["jammer_estimate"], strict=True) if hit and k >= 0]
            if errors:
                assert r["loc_rmse_m"] == pytest.approx(math.sqrt(np.mean(np.square(errors))))
                assert r["loc_spread_rms_m"] > 0 and 0 <= r["loc_coverage_90"] <= 1
    # the reduction column is 1 - I / I_unaware of the same scenario
    by = {(r["point"], r["seed_index"], r["policy"]): r for r in rows}
    b, u = by[("J2", 0, "bai")], by[("J2", 0, "unaware")]
    assert b["interference_reduction"] == pytest.approx(
        1 - b["total_interference_w"] / u["total_interference_w"])

    lines = (out / "summary.csv").read_text().splitlines()
    assert lines[0].split(",") == list(SUMMARY_COLUMNS)
    summary = [dict(zip(SUMMARY_COLUMNS, line.split(","), strict=True)) for line in lines[1:]]
    keys = {(s["point"], s["policy"], s["metric"]) for s in summary}
    for point in ("J1", "J2"):
        for metric in ("total_interference_w", "completion_time_s", "interference_reduction_pooled",
                       "time_ratio_vs_expert"):
            assert (point, "bai", metric) in keys
        assert (point, "expert", "total_interference_w") in keys
    mean_i = [s for s in summary if s["point"] == "J2" and s["policy"] == "bai"
              and s["metric"] == "total_interference_w"][0]
    values = [by[("J2", i, "bai")]["total_interference_w"] for i in (0, 1)]
    assert float(mean_i["mean"]) == pytest.approx(np.mean(values))
    assert float(mean_i["ci_low"]) <= float(mean_i["mean"]) <= float(mean_i["ci_high"])

    table_md = (out / "summary.md").read_text().splitlines()
    assert table_md[0].startswith("| point | N | J |") and len(table_md) == 2 + 2
    checks = json.loads((out / "summary.json").read_text())["checks"]
    assert [c["point"] for c in checks] == ["J1", "J2"] and all(c["passed"] for c in checks)
    state = json.loads((out / "evaluation.json").read_text())
    assert state["status"] == "complete" and "torch" in state["versions"]
    assert "disjoint from the 40 training missions" in state["seeding"]
    record = RunRecord.load(out / "episode" / "RUN.json")
    assert record.policy == "bai" and record.seed == 3_001_000
    for name in ("jammers_interference_time.png", "jammers_localisation.png", "episode.png"):
        data = (out / "figures" / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000


def test_rerun_resumes_and_a_lost_flight_is_flown_again(tiny_run, model_dir, tmp_path):
    out, _ = tiny_run
    reference = _table(out)
    report = evaluate(out / ".." / "tiny.toml", out, model_dir=model_dir, workers=1,
                      figures=False)
    assert (report.flown, report.skipped) == (0, 12)
    (out / "runs" / "J1" / "0001-bai.json").unlink()
    report = evaluate(out / ".." / "tiny.toml", out, model_dir=model_dir, workers=1,
                      figures=False)
    assert (report.flown, report.skipped) == (1, 11)
    assert _table(out) == reference


def test_another_configuration_in_the_same_directory_is_refused(tiny_run, model_dir, tmp_path):
    out, _ = tiny_run
    other = tmp_path / "other.toml"
    other.write_text(TINY.replace("seeds_per_point = 2", "seeds_per_point = 3"))
    r = runner.invoke(app, ["evaluate", "--suite", str(other), "--model", str(model_dir),
                            "--out", str(out)])
    assert r.exit_code == 2 and "holds an evaluation of another configuration" in r.output
    assert "Traceback" not in r.output


def test_seeds_of_training_missions_are_refused(model_dir, tmp_path):
    suite = tmp_path / "leak.toml"
    seed = mission_seed(TRAIN_SEED, 7)
    suite.write_text(TINY.replace('jammers = 1\n', f'jammers = 1\nseeds = [{seed}, 5]\n', 1))
    with pytest.raises(EvaluationError, match=f"{seed}.*disjoint from training"):
        evaluate(suite, tmp_path / "out", model_dir=model_dir, workers=1)
    assert not (tmp_path / "out").exists()


def test_scenario_file_points_fly_the_files(tmp_path):
    for i, ext in enumerate(("json", "toml")):
        r = runner.invoke(app, ["scenario", "random", "--regions", "3", "--jammers", "1",
                                "--seed", str(4_000_000 + i), "--out",
                                str(tmp_path / f"s{i}.{ext}")])
        assert r.exit_code == 0, r.output
    suite = tmp_path / "files.toml"
    suite.write_text('schema = 1\nname = "files"\npolicies = ["expert"]\n'
                     '[[points]]\nname = "mine"\nfiles = ["s0.json", "s1.toml"]\n')
    report = evaluate(suite, tmp_path / "out", workers=1)
    rows = pq.read_table(tmp_path / "out" / "results.parquet").to_pylist()
    assert report.flights == 4 and [r["scenario_seed"] for r in rows] == [
        4_000_000, 4_000_000, 4_000_001, 4_000_001]
    assert (tmp_path / "out" / "figures" / "custom_interference_time.png").exists()


def test_both_q_learning_policies_fly_with_their_training(tmp_path):
    # qlearning trains on the prior (no cost of learning in the real world),
    # qlearning_insitu among the real jammers (its learning flights count).
    suite = tmp_path / "q.toml"
    suite.write_text('schema = 1\nname = "q"\npolicies = ["qlearning", "qlearning_insitu"]\n'
                     'seeds_per_point = 2\nseed_base = 3_000_000\n'
                     '[qlearning]\nepisodes = 3\n'
                     '[[points]]\nname = "J2"\nregions = 4\njammers = 2\n')
    evaluate(suite, tmp_path / "out", workers=1, figures=False)
    rows = pq.read_table(tmp_path / "out" / "results.parquet").to_pylist()
    by = {p: [r for r in rows if r["policy"] == p] for p in ("qlearning", "qlearning_insitu")}
    assert all(math.isnan(r["learning_interference_w"]) for r in by["qlearning"])
    assert all(r["training_episodes"] == 3 for r in rows if r["policy"] != "unaware")
    assert all(r["learning_interference_w"] >= 0 for r in by["qlearning_insitu"])
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    metrics = {r["metric"] for r in summary["points"] if r["policy"] == "unaware"}
    assert {"interference_ratio_vs_qlearning", "interference_ratio_vs_qlearning_insitu",
            "interference_ratio_vs_qlearning_insitu_learning"} <= metrics
    assert "interference_ratio_vs_qlearning_learning" not in metrics


def test_the_builtin_suites_load_and_the_paper_suite_has_the_issue_grid():
    assert {"paper", "smoke"} <= set(BUILTIN_SUITES)
    paper = load_suite("paper")
    assert paper.seeds_per_point >= 20
    assert set(paper.policies) == {"expert", "bai", "qlearning", "qlearning_insitu", "ppo", "dqn"}
    grid = {(p.sweep, p.regions, p.jammers) for p in paper.points}
    assert {("regions", n, 3) for n in (5, 10, 15, 20, 25, 30)} <= grid
    assert {("jammers", 10, j) for j in range(1, 9)} <= grid
    seeds = [t["scenario_seed"] for t in plan_tasks(paper) if t["policy"] == "bai"]
    assert len(seeds) == len(set(seeds)) == 14 * paper.seeds_per_point
    assert min(seeds) >= 1_000_000


@pytest.mark.parametrize(
    "mutation, field",
    [
        (lambda s: s.replace('name = "tiny"', 'name = "tiny"\ncolour = 3'), "colour: unknown key"),
        (lambda s: s.replace('policies = ["expert", "bai"]', 'policies = ["expert", "a2c"]'),
         "policies[1]"),
        (lambda s: s.replace("seeds_per_point = 2", "seeds_per_point = 0"), "seeds_per_point"),
        (lambda s: s.replace('point = "J2"', 'point = "J9"'), "episode.point"),
        (lambda s: s.replace("regions = 4\njammers = 1", "jammers = 1"), "points[0]"),
        (lambda s: s.replace('metric = "interference_reduction_pooled"', 'metric = "speed"'),
         "checks[0].metric"),
        (lambda s: s.replace("n_particles = 200", "n_particles = -1"), "agent.n_particles"),
        (lambda s: s + "\n[qlearning]\nepisodez = 3\n", "episodez"),
        (lambda s: s + "\n[qlearning]\nepisodes = -3\n", "episodes must be in"),
        (lambda s: s + '\n[qlearning]\ntraining = "dream"\n', "training must be one of"),
        (lambda s: s.replace("schema = 1", "schema = 2"), "schema"),
        (lambda s: s.replace("[[points]]", "[[points]", 1), "invalid TOML"),
    ],
)
def test_bad_suites_exit_2_naming_the_field(mutation, field, model_dir, tmp_path):
    suite = tmp_path / "bad.toml"
    suite.write_text(mutation(TINY))
    out = tmp_path / "out"
    r = runner.invoke(app, ["evaluate", "--suite", str(suite), "--model", str(model_dir),
                            "--out", str(out)])
    assert r.exit_code == 2, r.output
    assert field in r.output and "Traceback" not in r.output
    assert not out.exists()


@pytest.mark.parametrize(
    "args, field",
    [
        (["--suite", "nonsense"], "--suite"),
        (["--suite", "paper"], "--model: required"),
        (["--suite", "smoke", "--model", "/nonexistent"], "--model"),
        (["--suite", "smoke", "--workers", "0"], "--workers"),
    ],
)
def test_bad_evaluate_arguments(args, field, tmp_path):
    r = runner.invoke(app, ["evaluate", *args, "--out", str(tmp_path / "out")])
    assert r.exit_code == 2 and field in r.output, r.output
    assert not (tmp_path / "out").exists()


def test_unwritable_output_directory_is_a_clear_error(tmp_path, monkeypatch):
    # Simulated (tests may run as root, which ignores permission bits).
    import gdbn.inference.evaluation as ev

    def refuse(*args, **kwargs):
        raise OSError(errno.EROFS, "Read-only file system")

    monkeypatch.setattr(ev.tempfile, "mkstemp", refuse)
    suite = tmp_path / "s.toml"
    suite.write_text('schema = 1\nname = "s"\npolicies = ["expert"]\n'
                     '[[points]]\nname = "a"\nregions = 3\njammers = 1\n')
    with pytest.raises(EvaluationError, match="cannot write to .*Read-only file system"):
        evaluate(suite, tmp_path / "out", workers=1)


def _cli(suite, model, out, *extra):
    return [sys.executable, "-m", "gdbn.cli", "evaluate", "--suite", str(suite), "--model",
            str(model), "--out", str(out), "--no-progress", *extra]


@pytest.mark.slow
@pytest.mark.timeout(300)
@pytest.mark.parametrize("kill_after", [1, 6])
def test_sigkilled_evaluation_resumes_to_the_uninterrupted_results(
    kill_after, tiny_run, model_dir, tmp_path
):
    reference, _ = tiny_run
    suite = tmp_path / "tiny.toml"
    suite.write_text(TINY)
    out = tmp_path / "killed"
    cmd = _cli(suite, model_dir, out, "--workers", "2")
    proc = subprocess.Popen(cmd, cwd=REPO, start_new_session=True, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 120
        while len(list((out / "runs").glob("*/*.json"))) < kill_after:
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "no flight finished within 120 s"
            time.sleep(0.005)
        os.killpg(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()
    assert proc.returncode == -signal.SIGKILL
    assert not (out / "results.parquet").exists(), "killed too late: the job had finished"
    for part in (out / "runs").glob("*/*.json"):
        json.loads(part.read_text())  # every visible part is whole (atomic rename)
    done = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stderr
    assert "resumed from disk" in done.stdout
    assert _table(out) == _table(reference)


class DyingFlightPool:
    """Executor factory: two-worker pools where the first attempt at one flight kills its worker."""

    def __init__(self, hooks, victim_id: str, marker: Path):
        import multiprocessing

        from gdbn.executors import DEFAULT_START_METHOD

        self.context = multiprocessing.get_context(DEFAULT_START_METHOD)
        self.hooks, self.victim_id, self.marker = hooks, victim_id, str(marker)
        self.max_workers = 2
        self.pools_made = 0

    def __call__(self):
        from concurrent.futures import ProcessPoolExecutor

        self.pools_made += 1
        return ProcessPoolExecutor(2, mp_context=self.context, initializer=self.hooks.die_flying,
                                   initargs=(self.victim_id, self.marker))


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_a_worker_dying_mid_flight_is_retried_and_reported(tiny_run, model_dir, tmp_path,
                                                          monkeypatch, caplog):
    import importlib

    monkeypatch.syspath_prepend(str(Path(__file__).parent))  # workers import the hook by name
    hooks = importlib.import_module("gdbn_fault_hooks")
    reference, _ = tiny_run
    suite = tmp_path / "tiny.toml"
    suite.write_text(TINY)
    marker = tmp_path / "died"
    pool = DyingFlightPool(hooks, "J2/0001-bai", marker)
    out = tmp_path / "out"
    with caplog.at_level("WARNING", logger="gdbn.inference.evaluation"):
        report = evaluate(suite, out, model_dir=model_dir, executor=pool, figures=False)
    assert marker.exists(), "the fault did not fire"
    assert report.worker_deaths == 1 and report.retried >= 1 and pool.pools_made == 2
    assert "1 worker death(s)" in caplog.text
    state = json.loads((out / "evaluation.json").read_text())
    assert state["worker_deaths"] == 1 and state["retried"] == report.retried
    assert _table(out) == _table(reference)


def test_a_full_disk_while_writing_results_is_a_clear_error(tmp_path, monkeypatch):
    import gdbn.inference.evaluation as ev

    real = ev.atomic_write_text

    def full(path, text):
        if Path(path).name == "results.parquet" or "runs" in Path(path).parts:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(path, text)

    monkeypatch.setattr(ev, "atomic_write_text", full)
    suite = tmp_path / "s.toml"
    suite.write_text('schema = 1\nname = "s"\npolicies = ["expert"]\n'
                     '[[points]]\nname = "a"\nregions = 3\njammers = 1\n')
    r = runner.invoke(app, ["evaluate", "--suite", str(suite), "--out", str(tmp_path / "out"),
                            "--workers", "1"])
    assert r.exit_code == 2 and "No space left on device" in r.output, r.output
    assert "Traceback" not in r.output
    assert not list((tmp_path / "out" / "runs").rglob("*.json"))
    assert not (tmp_path / "out" / "results.parquet").exists()


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_dask_cluster_evaluation_equals_the_inline_run(tiny_run, model_dir, tmp_path):
    distributed = pytest.importorskip("distributed")
    reference, _ = tiny_run
    suite = tmp_path / "tiny.toml"
    suite.write_text(TINY)
    out = tmp_path / "dask"
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=None) as cluster:
        cmd = _cli(suite, model_dir, out, "--scheduler", cluster.scheduler_address)
        done = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stderr
    assert _table(out) == _table(reference)


def test_public_names_keep_their_old_import_path():
    # evaluation.py was split by responsibility; users and the CLI still import from it
    import gdbn.inference.evaluation as ev
    from gdbn.inference import evaluation_results, evaluation_suite, evaluation_summary

    for module, names in (
        (evaluation_suite, ("BUILTIN_SUITES", "POLICIES", "Q_POLICIES", "REFERENCE_POLICY",
                            "SUITE_SCHEMA", "SEED_STRIDE", "AgentOptions", "Check",
                            "EpisodeSpec", "PointSpec", "Suite", "EvaluationError",
                            "load_suite", "parse_suite", "plan_tasks")),
        (evaluation_results, ("result_schema",)),
        (evaluation_summary, ("SUMMARY_COLUMNS", "N_BOOTSTRAP", "format_checks", "summarise",
                              "summary_markdown")),
    ):
        for name in names:
            assert getattr(ev, name) is getattr(module, name), name
    assert set(ev.__all__) <= set(dir(ev))
