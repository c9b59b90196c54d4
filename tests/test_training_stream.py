"""Streaming, mergeable training (issue 12): shard maps, sums, configs, bundle bytes."""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from gdbn.cli import app
from gdbn.datasets.generate import generate_dataset
from gdbn.datasets.storage import Dataset, load_dataset
from gdbn.gng import letter_statistics
from gdbn.models.signal import SignalDictionary
from gdbn.models.signal.streaming import (
    _bottom_k,
    dynamics_moments,
    letter_moments,
    merge_sums,
    sample_keys,
    shard_streams,
    step_sums,
)
from gdbn.models.signal.tables import count_tables, nearest_node
from gdbn.models.training import (
    TrainingConfigError,
    check_training_options,
    fold_shards,
    sequential_map,
    shard_map_from_options,
    shard_tasks,
)

runner = CliRunner()
REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def dataset_dir(tmp_path_factory):
    # 8 missions in 3 shards (3, 3, 2): the fewest the three dictionaries train on,
    # split so that every merge is exercised.
    path = tmp_path_factory.mktemp("stream") / "data"
    generate_dataset(path, missions=8, regions=10, jammers=3, seed=1207, shard_size=3,
                     workers=1, progress=False)
    return path


@pytest.fixture(scope="module")
def signal(dataset_dir):
    return SignalDictionary(random_state=0).fit_dataset(load_dataset(dataset_dir))


# ------------------------------------------------------------ the engine


def _square(task):
    return task["shard"] ** 2


def test_sequential_and_pool_maps_return_results_in_task_order():
    tasks = [{"shard": i} for i in range(7)]
    assert sequential_map(_square, tasks) == [i * i for i in range(7)]
    with shard_map_from_options(workers=2, progress=False) as shard_map:
        assert shard_map(_square, tasks) == [i * i for i in range(7)]
        assert shard_map(_square, []) == []


def test_fold_is_in_task_order_whatever_the_batch():
    # Floating-point sums depend on their order: folded left to right these give
    # 1.0 (1e17 + 1 rounds to 1e17, doubles there are 16 apart); reversed, 0.0.
    values = [1e17, 1.0, -1e17, 1.0]
    tasks = [{"shard": i, "x": v} for i, v in enumerate(values)]
    for batch in (1, 2, 3, 64):
        assert fold_shards(None, _value, tasks, lambda a, b: a + b, batch=batch) == 1.0
    assert fold_shards(None, _value, tasks[::-1], lambda a, b: a + b) == 0.0
    assert fold_shards(None, _value, [], lambda a, b: a + b, initial=5.0) == 5.0


def _value(task):
    return task["x"]


def test_shard_tasks_are_small_dicts(dataset_dir):
    tasks = shard_tasks(load_dataset(dataset_dir), k=3)
    path = str(dataset_dir.resolve())
    assert tasks == [{"path": path, "shard": i, "k": 3} for i in range(3)]


# ----------------------------------------------------- sums and samples


def _streams(rng, n_streams=12):
    cols = {"mission_id": [], "hypothesis": [], "step": [], "sinr_db": [], "jammed": []}
    for s in range(n_streams):
        T = int(rng.integers(5, 60))
        cols["mission_id"].append(np.full(T, s // 2))
        cols["hypothesis"].append(np.full(T, s % 2, dtype=np.int8))
        cols["step"].append(np.arange(T))
        cols["sinr_db"].append(30.0 + rng.normal(0, 3, T).cumsum())
        jam = np.zeros(T, bool)
        a = int(rng.integers(0, T))
        jam[a : a + int(rng.integers(0, 10))] = True
        cols["jammed"].append(jam)
    return {k: np.concatenate(v) for k, v in cols.items()}


@pytest.mark.parametrize("seed", range(5))
def test_streamed_sums_equal_the_whole_array_statistics(seed):
    rng = np.random.default_rng(seed)
    col = _streams(rng)
    missions = np.unique(col["mission_id"])
    whole = shard_streams(col, missions)
    K = 7
    labels = rng.integers(0, K, len(whole["X"]))
    kinds = np.array([0, 0, 0, 1, 1, 1, 1])
    refs = rng.normal(30, 5, (K, 2))
    # shards are runs of whole missions: cut the rows at random mission boundaries
    cuts = np.sort(rng.choice(missions[1:], size=2, replace=False))
    acc = None
    for lo, hi in zip(np.r_[missions[0], cuts], np.r_[cuts, missions[-1] + 1], strict=True):
        rows = (col["mission_id"] >= lo) & (col["mission_id"] < hi)
        part = shard_streams({k: v[rows] for k, v in col.items()}, missions)
        keep = (whole["mission"] >= lo) & (whole["mission"] < hi)
        sums = step_sums(part, labels[keep], refs)
        acc = sums if acc is None else merge_sums(acc, sums)
    # counts are integers: exact; moments are float sums in another order and
    # about another origin: 1e-9 relative is 1e6 ulps, far above their rounding
    # (~1e-13 here) and far below any modelling difference.
    counts = count_tables(labels, whole["jammed"], whole["first"], whole["jammer_rows"], K)
    for name, value in counts.items():
        np.testing.assert_array_equal(acc[name], value, err_msg=name)
    means, covs, n = letter_moments(acc, kinds, refs, 1e-6)
    for kind in (0, 1):
        mine = kinds == kind
        rows = np.isin(labels, np.flatnonzero(mine))
        local = np.searchsorted(np.flatnonzero(mine), labels[rows])
        mu, cov, cnt = letter_statistics(whole["X"][rows], local, int(mine.sum()), 1e-6)
        np.testing.assert_array_equal(n[mine], cnt)
        np.testing.assert_allclose(means[mine], mu, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(covs[mine], cov, rtol=1e-9, atol=1e-9)
    pair = ~whole["first"][1:]
    dx = whole["X"][1:][pair] - whole["X"][:-1][pair]
    S = labels[1:][pair]
    drift = np.stack([np.bincount(S, dx[:, j], K) for j in range(2)], -1)
    drift /= np.maximum(np.bincount(S, minlength=K), 1)[:, None]
    resid = dx - drift[S]
    got_drift, got_q = dynamics_moments(acc)
    np.testing.assert_allclose(got_drift, drift, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(got_q, resid.T @ resid / len(resid), rtol=1e-9, atol=1e-12)


def test_bottom_k_sample_does_not_depend_on_the_sharding():
    rng = np.random.default_rng(3)
    n = 5000
    mission, hyp, step = rng.integers(0, 50, n), rng.integers(0, 2, n), rng.permutation(n)
    X = rng.normal(size=(n, 2))
    keys = sample_keys(7, mission, hyp, step)
    assert len(np.unique(keys)) == n  # distinct steps, distinct keys
    assert not np.array_equal(keys, sample_keys(8, mission, hyp, step))  # the seed matters
    whole = _bottom_k(keys, X, 300)
    acc = None
    for part in np.array_split(np.arange(n), 7):
        got = _bottom_k(keys[part], X[part], 300)
        acc = got if acc is None else _bottom_k(np.r_[acc[0], got[0]], np.r_[acc[1], got[1]], 300)
    np.testing.assert_array_equal(acc[0], whole[0])
    np.testing.assert_array_equal(acc[1], whole[1])


def test_fitted_signal_level_equals_the_whole_array_computation_on_its_letters(
    signal, dataset_dir
):
    # Every step of the training missions, read at once (here only), labelled
    # with the fitted vocabularies: the fitted level must be these steps' statistics.
    dataset = load_dataset(dataset_dir)
    table = dataset.steps(columns=["mission_id", "hypothesis", "step", "sinr_db", "jammed"])
    col = {name: table.column(name).to_numpy() for name in table.column_names}
    s = shard_streams(col, signal.train_missions_)
    g = signal.gdbn_
    labels, offset = np.empty(len(s["X"]), np.int64), 0
    for kind, gng in enumerate(g.vocabularies_):
        idx = np.flatnonzero(s["kinds"] == kind)
        local = nearest_node(gng, s["X"][idx])
        mu, cov, cnt = letter_statistics(s["X"][idx], local, gng.n_letters_, g.reg_covar)
        sl = slice(offset, offset + gng.n_letters_)
        # sums about the nodes vs centred blocks: see the tolerance above
        np.testing.assert_allclose(g.letter_means_[sl].numpy(), mu, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(g.letter_covs_[sl].numpy(), cov, rtol=1e-9, atol=1e-9)
        np.testing.assert_array_equal(g.letter_counts_[sl].numpy(), cnt)
        labels[idx] = local + offset
        offset += gng.n_letters_
    counts = count_tables(labels, s["jammed"], s["first"], s["jammer_rows"], g.n_letters_)
    for name, value in counts.items():
        np.testing.assert_array_equal(getattr(g, f"{name}_").numpy(), value, err_msg=name)
    assert int(g.letter_counts_.sum()) == len(s["X"])


def test_signal_fit_reads_one_shard_at_a_time(dataset_dir, monkeypatch):
    dataset = load_dataset(dataset_dir)
    largest = max(s["steps"]["rows"] for s in dataset.manifest["shards"])
    reads = []
    real = Dataset.read_shard

    def read_shard(self, table, index, columns=None, **kw):
        out = real(self, table, index, columns, **kw)
        reads.append((table, out.num_rows))
        return out

    def whole(self, *args, **kwargs):
        raise AssertionError("fit_dataset read a whole table")

    monkeypatch.setattr(Dataset, "read_shard", read_shard)
    monkeypatch.setattr(Dataset, "steps", whole)
    monkeypatch.setattr(Dataset, "missions", whole)
    SignalDictionary(random_state=0).fit_dataset(dataset)
    steps = [rows for table, rows in reads if table == "steps"]
    assert len(steps) == 2 * dataset.n_shards  # two passes, one read per shard each
    assert max(steps) <= largest


def test_signal_fit_is_the_same_on_a_process_pool(signal, dataset_dir):
    with shard_map_from_options(workers=2, progress=False) as shard_map:
        pooled = SignalDictionary(random_state=0).fit_dataset(
            load_dataset(dataset_dir), shard_map=shard_map
        )
    a, ca = signal.state_dict()
    b, cb = pooled.state_dict()
    assert a.keys() == b.keys() and ca == cb
    for k in a:
        assert torch.equal(a[k], b[k]), k


# --------------------------------------------------------------- configs


def test_training_options_are_checked_by_each_dictionary():
    assert check_training_options({"signal": {"persistence": 3}})["signal"] == {"persistence": 3}
    cases = {
        "bogus": ({"bogus": {}}, "bogus: unknown section"),
        "key": ({"signal": {"persistance": 2}}, "signal.persistance: unknown parameter"),
        "value": ({"signal": {"persistence": 0}}, r"signal.persistence: persistence must be in"),
        "type": ({"plan": {"max_letters": "many"}}, "plan.max_letters: max_letters must be of"),
        "level": ({"signal": {"max_nominal_letters": 0}}, "signal.max_nominal_letters: "),
        "seed": ({"motion": {"random_state": 1}}, "motion.random_state: set by the training"),
        "table": ({"signal": 3}, "signal: expected a table"),
        "gng": ({"signal": {"vocabulary_params": {"eps_b": 2.0}}},
                r"signal.vocabulary_params: eps_b must be in \(0.0, 1.0\]; got 2.0"),
        "gng key": ({"signal": {"vocabulary_params": {"epsilon": 0.1}}},
                    r"signal.vocabulary_params: unknown GrowingNeuralGas parameters "
                    r"\['epsilon'\]"),
    }
    for options, message in cases.values():
        with pytest.raises(TrainingConfigError, match=message):
            check_training_options(options)


@pytest.mark.parametrize(
    "text, message",
    [
        ("[signal]\npersistence = 0\n", "--config: signal.persistence: persistence must be in "
                                        r"\[1, inf\]; got 0"),
        ("[sigma]\npersistence = 2\n", "--config: sigma: unknown section"),
        ("[motion]\nwords = 2\n", "--config: motion.words: unknown parameter"),
        ("[signal\n", "--config: .* is not valid TOML"),
        ("[signal]\npersistence = true\n", "--config: signal.persistence: .*must be of type"),
    ],
)
def test_train_config_errors_exit_2_naming_the_field(dataset_dir, tmp_path, text, message):
    config = tmp_path / "train.toml"
    config.write_text(text)
    out = tmp_path / "m"
    r = runner.invoke(app, ["train", "--data", str(dataset_dir), "--out", str(out),
                            "--config", str(config), "--workers", "1"])
    assert r.exit_code == 2, r.output
    assert "Traceback" not in r.output
    assert re.search(message, r.output), r.output
    assert not out.exists()


def test_train_config_sets_and_records_the_hyperparameters(dataset_dir, tmp_path):
    config = tmp_path / "train.toml"
    config.write_text("[signal]\npersistence = 3\nfalse_alarm_per_km = 0.1\n")
    r = runner.invoke(app, ["train", "--data", str(dataset_dir), "--out", str(tmp_path / "m"),
                            "--config", str(config), "--workers", "1", "--no-progress"])
    assert r.exit_code == 0, r.output
    meta = json.loads((tmp_path / "m" / "manifest.json").read_text())["meta"]
    assert meta["training"]["options"] == {"signal": {"persistence": 3,
                                                      "false_alarm_per_km": 0.1}}
    params = meta["dictionaries"]["signal"]["params"]
    assert params["persistence"] == 3 and params["false_alarm_per_km"] == 0.1


def test_train_job_options_are_checked(dataset_dir, tmp_path):
    r = runner.invoke(app, ["train", "--data", str(dataset_dir), "--out", str(tmp_path / "m"),
                            "--workers", "0"])
    assert r.exit_code == 2 and "--workers: expected an integer >= 1, got 0" in r.output
    r = runner.invoke(app, ["train", "--data", str(dataset_dir), "--out", str(tmp_path / "m"),
                            "--workers", "2", "--scheduler", "tcp://127.0.0.1:1"])
    assert r.exit_code == 2 and "give one or the other" in r.output
    assert not (tmp_path / "m").exists()


# ---------------------------------------------------------- bundle bytes


def _train(dataset_dir, out, *extra):
    env = {**os.environ, "DASK_DISTRIBUTED__COMM__TIMEOUTS__CONNECT": "2s"}
    return subprocess.run(
        [sys.executable, "-m", "gdbn.cli", "train", "--data", str(dataset_dir), "--out", str(out),
         "--no-progress", *extra],
        cwd=REPO, env=env, capture_output=True, text=True, timeout=300,
    )


def _bundle(out):
    manifest = json.loads((out / "manifest.json").read_text())
    manifest["meta"]["training"].pop("fit_seconds")  # wall-clock times
    return (out / "arrays.safetensors").read_bytes(), manifest


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_bundle_bytes_are_the_same_for_1_and_2_workers_and_a_dask_cluster(dataset_dir, tmp_path):
    distributed = pytest.importorskip("distributed")
    one = _train(dataset_dir, tmp_path / "w1", "--workers", "1")
    assert one.returncode == 0, one.stderr
    two = _train(dataset_dir, tmp_path / "w2", "--workers", "2")
    assert two.returncode == 0, two.stderr
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=None) as cluster:
        dask = _train(dataset_dir, tmp_path / "dask", "--scheduler", cluster.scheduler_address)
    assert dask.returncode == 0, dask.stderr
    reference = _bundle(tmp_path / "w1")
    assert _bundle(tmp_path / "w2") == reference
    assert _bundle(tmp_path / "dask") == reference


def test_unreachable_scheduler_exits_2_and_writes_nothing(dataset_dir, tmp_path):
    pytest.importorskip("distributed")
    r = _train(dataset_dir, tmp_path / "m", "--scheduler", "tcp://127.0.0.1:1")
    assert r.returncode == 2, r.stderr
    assert "--scheduler: cannot connect to the Dask scheduler at 'tcp://127.0.0.1:1'" in r.stderr
    assert not (tmp_path / "m").exists()


def test_train_progress_counts_the_signal_shards(dataset_dir, tmp_path):
    r = runner.invoke(app, ["train", "--data", str(dataset_dir), "--out", str(tmp_path / "m"),
                            "--workers", "1", "--progress"])
    assert r.exit_code == 0, r.output
    # the two passes of Dictionary 3 over the 3 shards, beside the stage bar
    assert r.stderr.count("train shards: 100%") >= 2 and "3/3" in r.stderr
    assert "train: 100%" in r.stderr


def test_training_config_files_json_and_unreadable(tmp_path):
    from gdbn.models.training import read_training_config

    path = tmp_path / "train.json"
    path.write_text(json.dumps({"signal": {"persistence": 3}, "plan": {}}))
    assert read_training_config(path) == {"plan": {}, "motion": {}, "signal": {"persistence": 3}}
    path.write_text("[1, 2]")
    with pytest.raises(TrainingConfigError, match="expected a table of sections"):
        read_training_config(path)
    path.write_text("{")
    with pytest.raises(TrainingConfigError, match="is not valid JSON"):
        read_training_config(path)
    with pytest.raises(TrainingConfigError, match="cannot read .*nope.toml"):
        read_training_config(tmp_path / "nope.toml")
