"""World-model training benchmark: `gdbn train` on K missions, timed and checked.

Generates a K = 1000 mission dataset (N = 10, J = 3) with 2 workers, then
times ``WorldModel.fit`` + ``save`` in a fresh process (as ``gdbn train``
runs), twice, and checks that both bundles are byte-identical (training is
deterministic). Target: <= 60 s for K = 1000 on this 2-core machine.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _train(data: Path, out: Path) -> float:
    t0 = time.perf_counter()
    subprocess.run(
        [sys.executable, "-m", "gdbn.cli", "train", "--data", str(data), "--out", str(out)],
        check=True,
        capture_output=True,
    )
    return time.perf_counter() - t0


def run(quick: bool = False) -> dict:
    from gdbn.datasets.generate import generate_dataset

    missions = 100 if quick else 1000
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        t0 = time.perf_counter()
        generate_dataset(
            root / "data", missions=missions, regions=10, jammers=3, seed=4242,
            workers=2, progress=False,
        )
        gen_s = time.perf_counter() - t0
        first = _train(root / "data", root / "m1")
        second = _train(root / "data", root / "m2")
        same = (root / "m1" / "arrays.safetensors").read_bytes() == (
            root / "m2" / "arrays.safetensors"
        ).read_bytes()
        meta = json.loads((root / "m1" / "manifest.json").read_text())["meta"]
        size = (root / "m1" / "arrays.safetensors").stat().st_size
    return {
        "missions": missions,
        "generate_s": round(gen_s, 2),
        "train_s": round(first, 2),
        "train_s_second_run": round(second, 2),
        "target_train_s": 60.0,
        "fit_seconds": meta["training"]["fit_seconds"],
        "deterministic_bundle": same,
        "bundle_bytes": size,
    }


if __name__ == "__main__":
    print(json.dumps(run(quick="--quick" in sys.argv), indent=2))
