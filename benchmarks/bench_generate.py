"""Dataset generation throughput: K missions (N = 10, J = 3, both hypotheses) on 2 workers.

Each size K runs ``python -m gdbn.datasets.generate`` in a fresh process into
a fresh directory, so every figure includes what a user pays for one
``gdbn generate`` command: interpreter start, imports, the forkserver and its
two workers, the expert, the channel, Parquet encoding and fsync'd writes.

Figures:

- ``runs``: per K, ``wall_s`` (the whole command), ``seconds`` (inside
  ``generate``: pool start-up to manifest), ``missions_per_s``, bytes on disk,
  the peak resident memory of any one process, and the task time split into
  ``scenario``/``expert``/``channel``/``tables``/``write`` shares (summed
  over both workers, so they add up to about twice the wall time).
- ``linearity``: a least-squares fit ``seconds = fixed_s + per_mission_s * K``
  with its R^2, and ``marginal_ratio``, the per-mission cost between the two
  largest sizes over that between the two smallest (1.0 is exactly linear).
- ``target``: the done-when, K = 1000 in <= 60 s with 2 workers.

Run ``python -m benchmarks.bench_generate [--quick]``; it prints JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REGIONS, JAMMERS, WORKERS, SEED = 10, 3, 2, 2024
TARGET_K, TARGET_S = 1000, 60.0


def _dir_bytes(root: Path) -> int:
    return sum(p.stat().st_size for p in root.rglob("*") if p.is_file())


def generate_once(k: int, workdir: Path) -> dict:
    out = workdir / f"k{k}"
    cmd = [
        sys.executable, "-m", "gdbn.datasets.generate",
        "--missions", str(k), "--regions", str(REGIONS), "--jammers", str(JAMMERS),
        "--seed", str(SEED), "--workers", str(WORKERS), "--out", str(out), "--no-progress",
    ]  # fmt: skip
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    t0 = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        raise RuntimeError(f"generation of K={k} failed:\n{done.stderr}")
    report = json.loads(done.stdout.strip().splitlines()[-1])
    rss_kb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    timings = report["timings"]
    task_s = timings.get("task_s", 0.0) or 1.0
    row = {
        "missions": k,
        "wall_s": round(wall, 3),
        "seconds": report["seconds"],
        "missions_per_s": round(k / report["seconds"], 1),
        "bytes": _dir_bytes(out),
        # ru_maxrss of children is the largest single descendant (KiB on Linux);
        # it only grows, so a later run reports max(earlier, own).
        "max_rss_mb": round(max(rss_kb, before) / 1024, 1),
        "task_s": round(task_s, 3),
        "share": {
            key[:-2]: round(timings.get(key, 0.0) / task_s, 3)
            for key in ("scenario_s", "expert_s", "channel_s", "tables_s", "write_s")
        },
    }
    shutil.rmtree(out)
    return row


def linearity(runs: list[dict]) -> dict:
    k = np.array([r["missions"] for r in runs], dtype=float)
    s = np.array([r["seconds"] for r in runs], dtype=float)
    slope, intercept = np.polyfit(k, s, 1)
    pred = intercept + slope * k
    r2 = 1.0 - float(((s - pred) ** 2).sum() / max(((s - s.mean()) ** 2).sum(), 1e-12))
    low = (s[1] - s[0]) / (k[1] - k[0])
    high = (s[-1] - s[-2]) / (k[-1] - k[-2])
    return {
        "fixed_s": round(float(intercept), 3),
        "per_mission_ms": round(1000 * float(slope), 3),
        "r2": round(r2, 4),
        "marginal_ratio": round(float(high / low), 3) if low > 0 else None,
    }


def run(quick: bool = False, repeats: int | None = None) -> dict:
    sizes = [20, 60, 120] if quick else [100, 300, TARGET_K]
    # The best of a few repeats, as timeit does: on a shared 2-core machine the
    # noise is one-sided (other processes only ever slow a run down).
    repeats = (1 if quick else 2) if repeats is None else repeats
    with tempfile.TemporaryDirectory(prefix="gdbn-bench-generate-") as tmp:
        runs = [
            min((generate_once(k, Path(tmp)) for _ in range(repeats)), key=lambda r: r["seconds"])
            for k in sizes
        ]
    result = {
        "benchmark": "generate",
        "config": {
            "regions": REGIONS,
            "jammers": JAMMERS,
            "workers": WORKERS,
            "seed": SEED,
            "hypotheses": 2,
            "quick": quick,
        },  # fmt: skip
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version()},
        "runs": runs,
        "linearity": linearity(runs),
    }
    big = runs[-1]
    if big["missions"] == TARGET_K:
        result["target"] = {
            "missions": TARGET_K,
            "max_seconds": TARGET_S,
            "seconds": big["seconds"],
            "wall_s": big["wall_s"],
            "met": big["wall_s"] <= TARGET_S,
        }
    else:
        rate = result["linearity"]["per_mission_ms"] / 1000
        result["target"] = {
            "missions": TARGET_K,
            "max_seconds": TARGET_S,
            "projected_seconds": round(result["linearity"]["fixed_s"] + rate * TARGET_K, 1),
        }
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small sizes (20, 60, 120)")
    parser.add_argument("--repeats", type=int, default=None, help="best of this many runs")
    args = parser.parse_args()
    print(json.dumps(run(quick=args.quick, repeats=args.repeats), indent=2))


if __name__ == "__main__":
    main()
