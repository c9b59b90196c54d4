import json

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from gdbn.bundle import BundleError
from gdbn.cli import app
from gdbn.datasets.generate import generate_dataset
from gdbn.models.world import WorldModel


@pytest.fixture(scope="module")
def dataset_dir(tmp_path_factory):
    path = tmp_path_factory.mktemp("world") / "data"
    generate_dataset(path, missions=30, regions=8, jammers=2, seed=303, workers=1, progress=False)
    return path


@pytest.fixture(scope="module")
def fitted(dataset_dir):
    return WorldModel.fit(dataset_dir, random_state=0)


def test_training_is_deterministic_and_bundles_round_trip_bit_for_bit(
    fitted, dataset_dir, tmp_path
):
    a = fitted.save(tmp_path / "a")
    again = WorldModel.fit(dataset_dir, random_state=0).save(tmp_path / "b")
    assert (a / "arrays.safetensors").read_bytes() == (again / "arrays.safetensors").read_bytes()
    loaded = WorldModel.load(a)
    c = loaded.save(tmp_path / "c")
    assert (a / "arrays.safetensors").read_bytes() == (c / "arrays.safetensors").read_bytes()
    manifest = json.loads((a / "manifest.json").read_text())
    assert manifest["kind"] == "gdbn-world-model" and manifest["bundle_schema"] == 1
    meta = manifest["meta"]
    assert len(meta["training"]["dataset_manifest_sha256"]) == 64
    assert meta["training"]["dataset_config"]["missions"] == 30
    assert sorted(meta["dictionaries"]) == ["motion", "plan", "signal"]


def test_loaded_model_behaves_like_the_fitted_one(fitted, tmp_path):
    loaded = WorldModel.load(fitted.save(tmp_path / "m"))
    rng = np.random.default_rng(0)
    pts = rng.uniform(0, 1000, size=(7, 2))
    orders = torch.stack([torch.cat([torch.zeros(1, dtype=torch.long),
                                     torch.from_numpy(rng.permutation(6) + 1)]) for _ in range(5)])
    assert torch.equal(fitted.plan.abnormality(pts, orders), loaded.plan.abnormality(pts, orders))
    sinr = np.r_[np.full(50, 35.0), np.full(20, -5.0)] + rng.normal(0, 1, 70)
    a = fitted.signal.detector(seed=1).step_block(sinr)
    b = loaded.signal.detector(seed=1).step_block(sinr)
    assert np.array_equal(np.asarray(a.abnormality), np.asarray(b.abnormality))
    assert fitted.motion.tokens == loaded.motion.tokens


def test_tampered_and_foreign_bundles_fail_clearly(fitted, tmp_path):
    path = fitted.save(tmp_path / "m")
    raw = bytearray((path / "arrays.safetensors").read_bytes())
    raw[len(raw) // 2] ^= 0x01
    (path / "arrays.safetensors").write_bytes(bytes(raw))
    with pytest.raises(BundleError, match="checksum"):
        WorldModel.load(path)
    path = fitted.save(tmp_path / "m2")
    m = json.loads((path / "manifest.json").read_text())
    m["kind"] = "something-else"
    (path / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(BundleError, match="not a 'gdbn-world-model' bundle"):
        WorldModel.load(path)
    with pytest.raises(BundleError, match="manifest.json is missing"):
        WorldModel.load(tmp_path)


def test_gdbn_train_cli(dataset_dir, tmp_path):
    runner = CliRunner()
    r = runner.invoke(app, ["train", "--data", str(dataset_dir), "--out", str(tmp_path / "m")])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "m" / "arrays.safetensors").is_file()
    bad = ["train", "--data", str(tmp_path / "nope"), "--out", str(tmp_path / "x")]
    r = runner.invoke(app, bad)
    assert r.exit_code == 2 and "--data" in r.output
    assert not (tmp_path / "x").exists()
