import json

import pytest
import torch

from gdbn.bundle import BundleError, read_bundle, write_bundle


def make(tmp_path):
    arrays = {
        "probs": torch.rand(4, 4, dtype=torch.float64),
        "means": torch.arange(6.0).reshape(3, 2),
    }
    path = write_bundle(tmp_path / "b", "demo", arrays, {"seed": 3})
    return path, arrays


def test_round_trip_bit_for_bit(tmp_path):
    path, arrays = make(tmp_path)
    loaded, manifest = read_bundle(path, "demo")
    assert manifest["meta"] == {"seed": 3}
    for k, v in arrays.items():
        assert torch.equal(loaded[k], v) and loaded[k].dtype == v.dtype
    # writing again gives identical bytes
    first = (path / "arrays.safetensors").read_bytes()
    write_bundle(path, "demo", arrays, {"seed": 3})
    assert (path / "arrays.safetensors").read_bytes() == first


def test_tampered_truncated_and_foreign_bundles_are_refused(tmp_path):
    path, _ = make(tmp_path)
    data = bytearray((path / "arrays.safetensors").read_bytes())
    data[-1] ^= 0xFF
    (path / "arrays.safetensors").write_bytes(bytes(data))
    with pytest.raises(BundleError, match="does not match the checksum"):
        read_bundle(path, "demo")
    path, _ = make(tmp_path / "2")
    (path / "arrays.safetensors").write_bytes((path / "arrays.safetensors").read_bytes()[:40])
    with pytest.raises(BundleError, match="checksum"):
        read_bundle(path, "demo")
    path, _ = make(tmp_path / "3")
    with pytest.raises(BundleError, match="not a 'other' bundle"):
        read_bundle(path, "other")
    m = json.loads((path / "manifest.json").read_text())
    m["bundle_schema"] = 99
    (path / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(BundleError, match="bundle_schema 99 is not supported"):
        read_bundle(path, "demo")


def test_manifest_paths_cannot_escape(tmp_path):
    path, _ = make(tmp_path)
    m = json.loads((path / "manifest.json").read_text())
    m["arrays_file"] = "../../etc/passwd"
    (path / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(BundleError, match="outside the bundle"):
        read_bundle(path, "demo")


def test_shape_disagreement_is_refused(tmp_path):
    path, _ = make(tmp_path)
    m = json.loads((path / "manifest.json").read_text())
    m["arrays"]["probs"]["shape"] = [5, 4]
    (path / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(BundleError, match="array 'probs' has shape"):
        read_bundle(path, "demo")


def test_refuses_to_overwrite_a_foreign_directory(tmp_path):
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "precious.txt").write_text("keep")
    with pytest.raises(BundleError, match="refusing to overwrite"):
        write_bundle(tmp_path / "x", "demo", {"a": torch.zeros(1)}, {})
    assert (tmp_path / "x" / "precious.txt").read_text() == "keep"
