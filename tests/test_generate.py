"""Datasets D0/D1: determinism, resume, kills, Dask, table contents and storage errors."""

from __future__ import annotations

import errno
import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from gdbn.datasets.generate import generate, generate_dataset, mission_seed
from gdbn.datasets.storage import DatasetError, DatasetWriteError, load_dataset

REPO = Path(__file__).resolve().parents[1]
SMALL = dict(missions=5, regions=4, jammers=2, seed=7, shard_size=2)


def file_hashes(root: Path) -> dict[str, str]:
    """sha256 of every visible file under ``root``, by relative path."""
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file() and not any(part.startswith(".") for part in p.relative_to(root).parts)
    }


@pytest.fixture(scope="module")
def small_dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("small") / "ds"
    generate_dataset(out, workers=1, progress=False, **SMALL)
    return out


# ---------------------------------------------------------------------------- determinism


def test_same_seed_gives_identical_bytes(small_dataset, tmp_path):
    again = generate_dataset(tmp_path / "again", workers=1, progress=False, **SMALL)
    hashes = file_hashes(small_dataset)
    assert hashes == file_hashes(again)
    assert set(hashes) == {
        "manifest.json",
        *(f"{t}/part-0000{i}.parquet" for t in ("missions", "steps") for i in range(3)),
    }


def test_different_seed_differs(small_dataset, tmp_path):
    other = generate_dataset(tmp_path / "other", workers=1, progress=False, **{**SMALL, "seed": 8})
    a = load_dataset(small_dataset).steps(["x", "y", "sinr_db"])
    b = load_dataset(other).steps(["x", "y", "sinr_db"])
    assert not a.equals(b)


@pytest.fixture(scope="module")
def pooled_dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("pooled") / "ds"
    generate_dataset(out, workers=2, progress=False, **SMALL)
    return out


def test_process_pool_equals_sequential(small_dataset, pooled_dataset):
    assert file_hashes(pooled_dataset) == file_hashes(small_dataset)


def test_missions_are_a_prefix_across_dataset_sizes(small_dataset, tmp_path):
    shorter = generate_dataset(
        tmp_path / "short", workers=1, progress=False, **{**SMALL, "missions": 3}
    )
    a = load_dataset(shorter).steps().to_pandas()
    b = load_dataset(small_dataset).steps().to_pandas()
    b = b[b.mission_id < 3].reset_index(drop=True)
    assert a.equals(b)


def test_mission_seed_matches_seedsequence_spawn():
    children = np.random.SeedSequence(7).spawn(4)
    for i, child in enumerate(children):
        assert mission_seed(7, i) == int(child.generate_state(1, dtype=np.uint64)[0] >> 1)


# ---------------------------------------------------------------------------- contents


def test_tables_hold_both_hypotheses_and_documented_columns(small_dataset):
    ds = load_dataset(small_dataset)
    missions = ds.missions().to_pandas()
    steps = ds.steps().to_pandas()
    assert list(missions.mission_id) == list(range(SMALL["missions"]))
    assert set(steps.hypothesis.unique()) == {0, 1}
    # rows ordered by (mission_id, hypothesis, step) and steps consecutive from 0
    key = steps.mission_id.to_numpy() * 2 + steps.hypothesis.to_numpy()
    assert np.all(np.diff(key) >= 0)
    for (_, _), g in steps.groupby(["mission_id", "hypothesis"]):
        assert np.array_equal(g.step.to_numpy(), np.arange(len(g)))
    for h in (0, 1):
        counts = steps[steps.hypothesis == h].groupby("mission_id").size()
        assert np.array_equal(counts.to_numpy(), missions[f"h{h}_steps"].to_numpy())
    # H1 flies the H0 region order (the paper's "region sequence is preserved")
    for a, b in zip(missions.h0_order, missions.h1_order, strict=True):
        assert np.array_equal(a, b) and a[0] == 0 and sorted(a) == list(range(SMALL["regions"] + 1))
    assert (steps.vz == 0).all()
    # nominal rows have no evaded jammer; evasive rows carry its type and frame
    nominal = steps.leg_jammer < 0
    evaded = ["jammer_radius_m", "jammer_power_w", "jammer_dx_m", "jammer_dy_m"]
    assert steps.loc[nominal, evaded].isna().all().all()
    assert steps.loc[~nominal, ["jammer_radius_m", "jammer_power_w"]].notna().all().all()
    assert (steps.loc[steps.hypothesis == 0, "leg_jammer"] == -1).all()
    assert ds.manifest["versions"]["torch"] and ds.manifest["seed_entropy"] == "7"


def test_velocity_letters_and_leg_frame(small_dataset):
    ds = load_dataset(small_dataset)
    for demo in ds.iter_missions():
        scenario = demo.scenario()
        dt = scenario.step_duration_s
        targets = np.array([t.position for t in scenario.targets])
        nodes = np.concatenate([np.array(scenario.start)[None], targets])
        for h, s in demo.steps.items():
            xy = demo.path_xy(h)
            v = np.stack([s["vx"], s["vy"]], -1)
            np.testing.assert_allclose(v[:-1], np.diff(xy, axis=0) / dt)
            np.testing.assert_array_equal(v[-1], v[-2])  # last repeats the previous
            np.testing.assert_array_equal(xy[0], xy[-1])
            at = s["target_at"] >= 0
            np.testing.assert_allclose(xy[at], targets[s["target_at"][at]])
            order = demo.mission[f"h{h}_order"]
            for i in np.flatnonzero(s["leg_jammer"] >= 0)[:50]:
                leg, j = s["leg"][i], s["leg_jammer"][i]
                a, b = nodes[order[leg]], nodes[order[(leg + 1) % len(order)]]
                u = (b - a) / np.linalg.norm(b - a)
                jxy = np.array(scenario.jammers[j].position)
                rel = jxy - a
                assert s["jammer_dx_m"][i] == pytest.approx(rel @ u)
                assert s["jammer_dy_m"][i] == pytest.approx(u[0] * rel[1] - u[1] * rel[0])
                assert s["jammer_radius_m"][i] == scenario.jammers[j].radius_m


def test_channel_columns_match_the_channel(small_dataset):
    import torch

    from gdbn.datasets.channel import Channel, scenario_generator, sinr_derivative_db

    demo = next(load_dataset(small_dataset).iter_missions())
    scenario = demo.scenario()
    ch = Channel(scenario)
    for h, s in demo.steps.items():
        tr = ch.evaluate(torch.as_tensor(demo.path_xy(h)))
        measured = ch.measure(tr.sinr_db, scenario_generator(scenario, stream=h))
        np.testing.assert_array_equal(s["sinr_true_db"], tr.sinr_db.numpy())
        np.testing.assert_array_equal(s["sinr_db"], measured.numpy())
        np.testing.assert_array_equal(s["dsinr_db"], sinr_derivative_db(measured).numpy())
        np.testing.assert_array_equal(s["jammed"], tr.any_jammed.numpy())
        assert demo.mission[f"h{h}_interference_w"] == pytest.approx(float(tr.total_interference_w))


def test_summary(small_dataset):
    summary = load_dataset(small_dataset).summary()
    assert summary["missions"] == SMALL["missions"] and summary["shards"] == 3
    for h in ("h0", "h1"):
        assert summary[h]["steps"] > 0 and summary[h]["mean_length_m"] > 0
        assert 0 <= summary[h]["fraction_jammed_steps"] <= 1
    # the jammed-world expert evades: it collects no more interference than the nominal plan
    assert summary["h1"]["mean_interference_w"] <= summary["h0"]["mean_interference_w"]
    json.dumps(summary)


def test_steps_filters_and_pandas(small_dataset):
    ds = load_dataset(small_dataset)
    h1 = ds.steps(["mission_id", "sinr_db"], hypothesis=1, as_pandas=True)
    assert list(h1.columns) == ["mission_id", "sinr_db"]
    assert len(h1) == ds.summary()["h1"]["steps"]
    with pytest.raises(ValueError, match="hypothesis must be 0, 1 or None"):
        ds.steps(hypothesis=2)
    assert len(ds) == SMALL["missions"]


# ---------------------------------------------------------------------------- resume


def test_resume_after_losing_a_shard_and_the_manifest(small_dataset, tmp_path):
    out = tmp_path / "resume"
    generate_dataset(out, workers=1, progress=False, **SMALL)
    (out / "steps" / "part-00001.parquet").unlink()
    (out / "manifest.json").unlink()
    (out / "missions" / ".part-00002.parquet.stale.tmp").write_bytes(b"half a shard")
    report = generate(out, workers=1, progress=False, **SMALL)
    assert (report.written, report.skipped) == (1, 2)
    assert file_hashes(out) == file_hashes(small_dataset)
    assert not list(out.rglob(".part-*.tmp"))


def test_rerun_of_a_finished_dataset_does_nothing(small_dataset, tmp_path):
    out = tmp_path / "again"
    generate_dataset(out, workers=1, progress=False, **SMALL)
    report = generate(out, workers=1, progress=False, **SMALL)
    assert (report.written, report.skipped) == (0, 3)
    assert file_hashes(out) == file_hashes(small_dataset)


def test_rerun_with_another_config_is_refused(tmp_path):
    out = tmp_path / "ds"
    generate_dataset(out, workers=1, progress=False, **SMALL)
    with pytest.raises(DatasetError, match=r"different configuration \(missions=5.*seed=7"):
        generate_dataset(out, workers=1, progress=False, **{**SMALL, "seed": 8})
    (out / "manifest.json").unlink()  # an unfinished dataset is protected too
    with pytest.raises(DatasetError, match="different configuration"):
        generate_dataset(out, workers=1, progress=False, **{**SMALL, "missions": 6})


def _cli(out: Path, config: dict, *extra: str) -> list[str]:
    """The ``gdbn generate`` command line for ``config``."""
    cmd = [sys.executable, "-m", "gdbn.cli", "generate", "--out", str(out), *extra]
    for key in ("missions", "regions", "jammers", "seed", "shard_size"):
        cmd += [f"--{key.replace('_', '-')}", str(config[key])]
    return cmd


@pytest.mark.slow
@pytest.mark.timeout(300)
@pytest.mark.parametrize("kill_after", [1, 4, 12])
def test_sigkilled_job_resumes_to_the_uninterrupted_tables(kill_after, tmp_path):
    # Killed at several points: right after the first shard, early, and past a third.
    config = dict(missions=60, regions=5, jammers=2, seed=3, shard_size=2)
    out = tmp_path / "killed"
    cmd = _cli(out, config, "--workers", "2")
    # The job (CLI process, forkserver, workers) is one session, killed as a whole.
    proc = subprocess.Popen(
        cmd, cwd=REPO, start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    try:
        deadline = time.monotonic() + 60
        while len(list((out / "missions").glob("part-*.parquet"))) < kill_after:
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "the job wrote no shards within 60 s"
            time.sleep(0.005)
        os.killpg(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()
    assert proc.returncode == -signal.SIGKILL
    assert not (out / "manifest.json").exists(), "killed too late: the job had finished"
    for path in out.rglob("part-*.parquet"):
        pq.read_metadata(path)  # every visible shard is whole (atomic rename)
    done = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    reference = generate_dataset(tmp_path / "reference", workers=1, progress=False, **config)
    assert file_hashes(out) == file_hashes(reference)
    load_dataset(out)


@pytest.mark.slow
def test_dask_local_cluster_run_equals_process_pool(pooled_dataset, tmp_path):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(
        n_workers=2,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address=None,
    ) as cluster:
        out = tmp_path / "dask"
        cmd = _cli(out, SMALL, "--scheduler", cluster.scheduler_address)
        done = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert file_hashes(out) == file_hashes(pooled_dataset)


# ---------------------------------------------------------------------------- storage errors


def test_missing_manifest_says_the_generation_did_not_finish(small_dataset, tmp_path):
    out = tmp_path / "unfinished"
    generate_dataset(out, workers=1, progress=False, **SMALL)
    (out / "manifest.json").unlink()
    with pytest.raises(DatasetError, match="did not finish; rerun the same `gdbn generate`"):
        load_dataset(out)
    with pytest.raises(DatasetError, match="does not exist"):
        load_dataset(tmp_path / "nowhere")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match="not a gdbn dataset"):
        load_dataset(tmp_path / "empty")


@pytest.fixture
def copy_of(small_dataset, tmp_path):
    import shutil

    out = tmp_path / "copy"
    shutil.copytree(small_dataset, out)
    return out


def test_missing_shard_is_named(copy_of):
    (copy_of / "steps" / "part-00001.parquet").unlink()
    with pytest.raises(
        DatasetError, match=r"shard steps/part-00001\.parquet listed in manifest\.json is missing"
    ):
        load_dataset(copy_of)


def test_tampered_shard_fails_its_checksum(copy_of):
    path = copy_of / "steps" / "part-00002.parquet"
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF  # same size, one byte flipped
    path.write_bytes(bytes(data))
    with pytest.raises(DatasetError, match=r"shard steps/part-00002\.parquet does not match"):
        load_dataset(copy_of)
    load_dataset(copy_of, verify=False)  # size still matches: only the checksum catches it
    path.write_bytes(bytes(data[:-10]))
    with pytest.raises(DatasetError, match=r"part-00002\.parquet has \d+ bytes"):
        load_dataset(copy_of, verify=False)


def test_wrong_schema_or_kind_is_refused(copy_of):
    manifest = copy_of / "manifest.json"
    data = json.loads(manifest.read_text())
    manifest.write_text(json.dumps({**data, "schema": 2}))
    with pytest.raises(DatasetError, match="dataset schema 2; this gdbn reads schema 1"):
        load_dataset(copy_of)
    manifest.write_text(json.dumps({**data, "kind": "bundle"}))
    with pytest.raises(DatasetError, match="kind 'bundle'"):
        load_dataset(copy_of)
    manifest.write_text("{not json")
    with pytest.raises(DatasetError, match="cannot read manifest.json"):
        load_dataset(copy_of)
    bad = {
        **data,
        "shards": [
            {
                **data["shards"][0],
                "steps": {**data["shards"][0]["steps"], "path": "../../etc/passwd"},
            }
        ],
    }
    manifest.write_text(json.dumps(bad))
    with pytest.raises(DatasetError, match="must be a relative path inside the dataset"):
        load_dataset(copy_of)


# ---------------------------------------------------------------------------- write errors


def test_parameter_errors_name_the_parameter(tmp_path):
    with pytest.raises(ValueError, match=r"missions must be in \[1"):
        generate_dataset(tmp_path / "x", **{**SMALL, "missions": 0})
    with pytest.raises(ValueError, match="scenario_options: unknown option"):
        generate_dataset(tmp_path / "x", scenario_options={"bogus": 1}, **SMALL)
    (tmp_path / "file").write_text("")
    with pytest.raises(DatasetWriteError, match="is not a directory"):
        generate_dataset(tmp_path / "file", **SMALL)


def _mount_tmpfs(path: Path, options: str) -> bool:
    path.mkdir()
    if os.geteuid() != 0:
        return False
    done = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(path)], capture_output=True
    )
    return done.returncode == 0


def test_read_only_output_directory_gives_a_clear_error(tmp_path):
    ro = tmp_path / "ro"
    mounted = _mount_tmpfs(ro, "ro,size=1m")
    try:
        if not mounted:
            if os.geteuid() == 0:
                pytest.skip("running as root without mount: cannot make a read-only directory")
            ro.chmod(0o555)
        with pytest.raises(DatasetWriteError, match=r"cannot write a dataset to .*ro/ds") as info:
            generate_dataset(ro / "ds", workers=1, progress=False, **SMALL)
        assert info.value.errno in (errno.EROFS, errno.EACCES)
        assert "choose a writable --out" in str(info.value)
    finally:
        if mounted:
            subprocess.run(["umount", str(ro)], check=True)
        ro.chmod(0o755)


def test_full_disk_gives_a_clear_error(tmp_path, monkeypatch):
    import gdbn.datasets.generate as gen

    real = os.fdopen

    def full_disk(fd, *args, **kwargs):
        fh = real(fd, *args, **kwargs)

        def write(_data):
            raise OSError(errno.ENOSPC, "No space left on device")

        fh.write = write
        return fh

    monkeypatch.setattr(gen.os, "fdopen", full_disk)
    out = tmp_path / "full"
    with pytest.raises(
        DatasetWriteError,
        match=r"cannot write '.*steps/part-00000\.parquet'.*"
        r"No space left on device; free some space",
    ):
        generate_dataset(out, workers=1, progress=False, **SMALL)
    assert not list(out.rglob("*.tmp")) and not list(out.rglob("*.parquet"))


@pytest.mark.slow
def test_full_tmpfs_in_a_worker_process(tmp_path):
    small = tmp_path / "small"
    mounted = _mount_tmpfs(small, "size=64k")
    if not mounted:
        pytest.skip("needs root and mount to create a tiny filesystem")
    try:
        with pytest.raises(DatasetWriteError, match="No space left on device") as info:
            generate_dataset(small / "ds", workers=2, progress=False, **SMALL)
        assert info.value.errno == errno.ENOSPC
    finally:
        subprocess.run(["umount", str(small)], check=True)
