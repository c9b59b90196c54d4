import posixpath
import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_wheel_holds_only_the_gdbn_package(tmp_path):
    # setuptools builds in ROOT/build and keeps what an earlier build left
    # there (a file since moved would still ship): start from none
    shutil.rmtree(ROOT / "build", ignore_errors=True)
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", str(ROOT), "--no-deps", "--no-build-isolation",
         "-q", "-w", str(tmp_path)],
        check=True,
        capture_output=True,
    )
    (wheel,) = tmp_path.glob("gdbn-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    top = {n.split("/")[0] for n in names}
    assert top == {"gdbn", next(t for t in top if t.endswith(".dist-info"))}
    for sub in ("models", "inference", "datasets"):
        assert any(n.startswith(f"gdbn/{sub}/") for n in names), sub
    assert not any(n.startswith(("models/", "inference/", "datasets/", "tests/")) for n in names)
    # the built-in evaluation suites travel with the package (gdbn evaluate --suite paper)
    assert {"gdbn/inference/suites/paper.toml", "gdbn/inference/suites/smoke.toml"} <= set(names)
    # and the world files the worlds suite names, at the paths it names them by
    suite = tomllib.loads((ROOT / "inference" / "suites" / "worlds.toml").read_text())
    for point in suite["points"]:
        path = posixpath.normpath(posixpath.join("gdbn/inference/suites", point["world"]))
        assert path in names, point["world"]


def test_subpackages_import_as_gdbn_namespaces():
    import gdbn.datasets
    import gdbn.inference
    import gdbn.models

    for mod in (gdbn.datasets, gdbn.inference, gdbn.models):
        assert mod.__name__.startswith("gdbn.")


def test_core_never_imports_the_uav_domain():
    # Layering of docs/design.md: gdbn core <- datasets <- models <- inference <- cli.
    allowed = {
        "gdbn": set(),
        "datasets": {"datasets"},
        "models": {"datasets", "models"},
        "inference": {"datasets", "models", "inference"},
    }
    import re

    pattern = re.compile(r"^\s*(?:from|import)\s+gdbn\.(datasets|models|inference)\b", re.M)
    for layer, ok in allowed.items():
        for path in (ROOT / layer).rglob("*.py"):
            if layer == "gdbn" and "cli" in path.relative_to(ROOT / layer).parts:
                continue  # the command line (gdbn/cli/) sees every layer
            for hit in pattern.findall(path.read_text()):
                assert hit in ok, f"{path.relative_to(ROOT)} imports gdbn.{hit}"


def test_nothing_loads_pickle():
    import re

    bad = re.compile(r"pickle\.load|cloudpickle|torch\.load\(|allow_pickle=True|joblib\.load")
    for layer in ("gdbn", "models", "inference", "datasets"):
        for path in (ROOT / layer).rglob("*.py"):
            assert not bad.search(path.read_text()), path
