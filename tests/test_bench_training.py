"""The training benchmark's measurement, fit and comparison functions, and a tiny end-to-end run."""

from __future__ import annotations

import json
import sys

import pytest

from benchmarks import bench_training as bt


def test_linear_fit_recovers_a_line_and_reports_its_fit():
    fit = bt.linear_fit([100, 200, 400], [3.0 + 0.05 * k for k in (100, 200, 400)])
    assert fit == {"fixed_s": 3.0, "per_mission_ms": 50.0, "r2": 1.0}
    bent = bt.linear_fit([100, 200, 400], [1.0, 9.0, 10.0])
    assert bent["r2"] < 0.9
    with pytest.raises(ValueError, match="two distinct sizes"):
        bt.linear_fit([100, 100], [1.0, 2.0])


def test_memory_checks_apply_the_requirement_and_the_target():
    ok = bt.memory_checks([1000.0, 1100.0, 1050.0])
    assert ok["requirement_met"] and ok["flat_target_met"]
    assert ok["max_over_min"] == 1.1 and ok["max_rss_mb"] == 1100.0
    # 1500 MiB is 1.57e9 bytes: over the 1.5 GB requirement, and not flat.
    bad = bt.memory_checks([1000.0, 1500.0])
    assert not bad["requirement_met"] and not bad["flat_target_met"]
    assert bt.memory_checks([1420.0])["requirement_met"]


def _bundle(path, manifest, arrays=b"\x00" * 8):
    path.mkdir()
    (path / "manifest.json").write_text(json.dumps(manifest))
    (path / "arrays.safetensors").write_bytes(arrays)
    return path


def test_bundle_digest_ignores_only_the_volatile_fields(tmp_path):
    meta = {"training": {"dataset": "d", "fit_seconds": {"plan_s": 1.0}}}
    a = _bundle(tmp_path / "a", {"kind": "m", "meta": meta})
    meta_b = {"training": {"dataset": "d", "fit_seconds": {"plan_s": 9.0}}}
    b = _bundle(tmp_path / "b", {"kind": "m", "meta": meta_b})
    c = _bundle(tmp_path / "c", {"kind": "m", "meta": {"training": {"dataset": "e"}}})
    d = _bundle(tmp_path / "d", {"kind": "m", "meta": meta}, arrays=b"\x01" * 8)
    assert bt.bundle_digest(a) == bt.bundle_digest(b)
    assert bt.bundle_digest(a)["manifest"] != bt.bundle_digest(c)["manifest"]
    assert bt.bundle_digest(a)["arrays"] != bt.bundle_digest(d)["arrays"]
    assert bt.bundle_digest(a)["manifest"] == bt.bundle_digest(d)["manifest"]
    assert bt.manifest_differences(a, b) == []
    assert bt.manifest_differences(a, c) == ["meta.training.dataset"]
    # any other run-dependent field is a difference, never hidden
    meta_e = {"training": {**meta["training"], "workers": 2}}
    e = _bundle(tmp_path / "e", {"kind": "m", "meta": meta_e})
    assert bt.manifest_differences(a, e) == ["meta.training.workers"]


def test_measure_reports_the_child_peak_rss_and_failures(tmp_path):
    # 300 MiB touched by the child: its ru_maxrss must show at least that.
    grab = "import time; b = b'x' * (300 * 2**20); time.sleep(0.5)"
    got = bt.measure([sys.executable, "-c", grab], tmp_path)
    assert got["max_rss_mb"] >= 300
    assert got["tree_rss_mb"] is None or got["tree_rss_mb"] >= 250
    assert got["wall_s"] >= 0.5
    with pytest.raises(RuntimeError, match="boom"):
        bt.measure([sys.executable, "-c", "raise SystemExit('boom')"], tmp_path)


def test_missing_engine_options_are_reported_unavailable(tmp_path):
    (tmp_path / "manifest.json").write_text(json.dumps({"config": {"missions": 7}}))
    got = bt.bundle_invariance(tmp_path, {"--data", "--out"}, tmp_path)
    assert got["runs"]["workers_2"] == "unavailable: gdbn train has no --workers"
    assert got["runs"]["dask"] == "unavailable: gdbn train has no --scheduler"
    assert got["compared"] == 0 and got["equal"] is None and got["missions"] == 7
    assert {"--data", "--out", "--seed"} <= bt.train_options()


@pytest.mark.slow
def test_tiny_end_to_end_run(tmp_path):
    got = bt.run(sizes=(6, 10), cache=tmp_path / "cache")
    assert [r["missions"] for r in got["runs"]] == [6, 10]
    assert all(r["wall_s"] > 0 and r["max_rss_mb"] > 100 for r in got["runs"])
    assert all(isinstance(r["fit_seconds"], dict) for r in got["runs"])
    assert set(got["linearity"]) == {"fixed_s", "per_mission_ms", "r2"}
    assert got["memory"]["requirement_met"] in (True, False)
    assert got["bundle"]["missions"] == 6
    if got["bundle"]["compared"] >= 2:
        assert got["bundle"]["equal"] is True
    # The datasets are cached: a second run reuses them (no generation time).
    path, seconds = bt.dataset(6, tmp_path / "cache")
    assert seconds is None and (path / "manifest.json").exists()


def test_bundle_invariance_compares_every_engine(tmp_path, monkeypatch):
    # gdbn train stands in for a fake that writes a bundle from its options,
    # so the comparison and the bench's own LocalCluster are exercised here.
    (tmp_path / "manifest.json").write_text(json.dumps({"config": {"missions": 7}}))
    seen = []

    def fake_train(data, out, extra, workdir, arrays=b"same"):
        seen.append(extra)
        meta = {"training": {"dataset": str(data), "fit_seconds": {"s": len(seen)}}}
        _bundle(out, {"kind": "m", "meta": meta}, arrays=arrays)
        return {"wall_s": 0.1}

    monkeypatch.setattr(bt, "_train", fake_train)
    got = bt.bundle_invariance(tmp_path, {"--workers", "--scheduler"}, tmp_path)
    assert [e[0] for e in seen] == ["--workers", "--workers", "--scheduler"]
    assert seen[2][1].startswith("tcp://")
    assert got["compared"] == 3 and got["equal"] is True
    assert got["manifest_fields_differing"] == []

    def odd_train(data, out, extra, workdir):
        return fake_train(data, out, extra, workdir, arrays=extra[-1].encode())

    monkeypatch.setattr(bt, "_train", odd_train)
    (tmp_path / "again").mkdir()
    got = bt.bundle_invariance(tmp_path, {"--workers"}, tmp_path / "again")
    assert got["compared"] == 2 and got["equal"] is False
    assert got["runs"]["dask"] == "unavailable: gdbn train has no --scheduler"
    assert got["manifest_fields_differing"] == []  # the arrays differ, not the manifest
