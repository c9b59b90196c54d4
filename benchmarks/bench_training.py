"""``gdbn train`` at scale: peak memory, time against K, and the same bundle on any engine.

For each size K a dataset (N = 10, J = 3, seed 2024, 25 missions a shard) is
generated once with ``gdbn generate --missions K --workers 2`` into a cache
directory (``$GDBN_BENCH_CACHE``, default ``<tmp>/gdbn-bench-training``) and
reused while its manifest matches. Each ``gdbn train`` runs as a fresh
child of a small wrapper process, so every figure is what a user pays for
one command.

Figures:

- ``runs``: per K, ``wall_s`` of the command, ``max_rss_mb`` (the largest
  single process of the job: ``ru_maxrss`` of the wrapper's children, MiB)
  and ``tree_rss_mb`` (the peak of the summed RSS of the job's process tree,
  polled every 0.1 s with psutil: what the workers add), and the
  per-dictionary ``fit_seconds`` that ``gdbn train`` prints.
- ``linearity``: least squares ``wall_s = fixed_s + per_mission_ms * K`` and R^2.
- ``memory``: the requirement ``max_rss <= 1.5 GB`` (1.5e9 bytes) at every
  K, and the target ``flat within 20%`` (``max_over_min`` of ``max_rss``,
  met when <= 1.2).
- ``bundle``: at the smallest K, ``gdbn train`` with ``--workers 1``,
  ``--workers 2`` and ``--scheduler`` on a Dask ``LocalCluster`` the bench
  starts (two worker processes, no dashboard). Compared: the sha256 of
  ``arrays.safetensors`` and of ``manifest.json`` without the fields that
  legitimately differ between runs (:data:`VOLATILE`: the fit times and how
  the job was run, which engine and how many workers). Each option that
  ``gdbn train --help`` does not list is reported as unavailable.

Run ``python -m benchmarks.bench_training [--quick]``; it prints JSON. The
full run (K = 1000, 4000, 16000) takes about an hour on 2 cores.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

SIZES, QUICK_SIZES = (1000, 4000, 16000), (40, 80, 160)
REGIONS, JAMMERS, SEED, SHARD_SIZE, GEN_WORKERS, TRAIN_WORKERS = 10, 3, 2024, 25, 2, 2
RSS_LIMIT_BYTES = 1.5e9  # the requirement: 1.5 GB at every K
FLAT_TARGET = 1.2  # the target: max / min peak RSS over K
# manifest.json fields (paths into its JSON) that differ between runs of the
# same fit: the wall times only (the manifest records no engine or worker count).
VOLATILE = (("meta", "training", "fit_seconds"),)
# Runs a command, then writes its wall time, exit code and the peak RSS of its
# largest process (ru_maxrss of the waited-for children, KiB on Linux) as JSON.
_WRAPPER = """
import json, resource, subprocess, sys, time
t0 = time.perf_counter()
rc = subprocess.call(sys.argv[2:])
out = {"rc": rc, "wall_s": time.perf_counter() - t0,
       "max_rss_kb": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss}
open(sys.argv[1], "w").write(json.dumps(out))
"""


def gdbn_command(*args: str) -> list[str]:
    """Return the command line of ``gdbn ARGS`` run by this interpreter."""
    return [sys.executable, "-m", "gdbn.cli", *args]


def train_options() -> set[str]:
    """Return the ``--options`` that ``gdbn train --help`` lists."""
    done = subprocess.run(
        gdbn_command("train", "--help"), capture_output=True, text=True, check=True
    )
    return {w.strip(",.[]") for w in done.stdout.split() if w.startswith("--")}


def _tree_rss(pid: int) -> int:
    import psutil

    try:
        root = psutil.Process(pid)
        procs = [root, *root.children(recursive=True)]
    except psutil.NoSuchProcess:
        return 0
    total = 0
    for p in procs:
        try:
            total += p.memory_info().rss
        except psutil.NoSuchProcess:
            continue
    return total


def measure(cmd: list[str], workdir: Path) -> dict[str, Any]:
    """Run ``cmd`` in a fresh wrapper process and measure it.

    Returns
    -------
    dict
        ``wall_s``, ``max_rss_mb`` (largest single process, MiB),
        ``tree_rss_mb`` (peak summed RSS of the process tree, MiB; None
        without psutil) and ``stdout``.

    Raises
    ------
    RuntimeError
        If the command fails (with its stderr).
    """
    report = workdir / "measure.json"
    with (workdir / "stdout").open("w") as out, (workdir / "stderr").open("w") as err:
        proc = subprocess.Popen(
            [sys.executable, "-c", _WRAPPER, str(report), *cmd], stdout=out, stderr=err
        )
        peak = 0
        try:
            import psutil  # noqa: F401

            polled = True
        except ImportError:
            polled = False
        while proc.poll() is None:
            if polled:
                peak = max(peak, _tree_rss(proc.pid))
            time.sleep(0.1)
    got = json.loads(report.read_text()) if report.exists() else {"rc": proc.returncode}
    if got["rc"] != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{(workdir / 'stderr').read_text()[-3000:]}")
    return {
        "wall_s": round(got["wall_s"], 2),
        "max_rss_mb": round(got["max_rss_kb"] / 1024, 1),
        "tree_rss_mb": round(peak / 2**20, 1) if polled else None,
        "stdout": (workdir / "stdout").read_text(),
    }


def _matches(path: Path, k: int) -> bool:
    try:
        config = json.loads((path / "manifest.json").read_text())["config"]
    except (OSError, ValueError, KeyError):
        return False
    want = {
        "missions": k,
        "regions": REGIONS,
        "jammers": JAMMERS,
        "seed": SEED,
        "shard_size": SHARD_SIZE,
    }
    return all(config.get(key) == value for key, value in want.items())


def dataset(k: int, cache: Path) -> tuple[Path, float | None]:
    """Return the cached dataset of size ``k`` (generated if absent) and the generation time."""
    path = cache / f"k{k}-n{REGIONS}-j{JAMMERS}-s{SEED}"
    if _matches(path, k):
        return path, None
    shutil.rmtree(path, ignore_errors=True)
    cache.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    cmd = gdbn_command(
        "generate", "--missions", str(k), "--regions", str(REGIONS), "--jammers", str(JAMMERS),
        "--seed", str(SEED), "--shard-size", str(SHARD_SIZE), "--workers", str(GEN_WORKERS),
        "--out", str(path), "--no-progress",
    )  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise RuntimeError(f"gdbn generate K={k} failed:\n{done.stderr[-3000:]}")
    return path, round(time.perf_counter() - t0, 1)


def linear_fit(k: list[float], seconds: list[float]) -> dict[str, float]:
    """Fit ``seconds = fixed_s + per_mission_ms * K / 1000`` by least squares, with its R^2.

    Parameters
    ----------
    k, seconds : list of float
        At least two distinct sizes and their times.

    Returns
    -------
    dict
        ``fixed_s``, ``per_mission_ms``, ``r2``.
    """
    k_arr, s = np.asarray(k, dtype=float), np.asarray(seconds, dtype=float)
    if len(np.unique(k_arr)) < 2 or len(k_arr) != len(s):
        raise ValueError(f"k: need at least two distinct sizes, one time each; got {k}, {seconds}")
    slope, intercept = np.polyfit(k_arr, s, 1)
    pred = intercept + slope * k_arr
    ss = float(((s - s.mean()) ** 2).sum())
    r2 = 1.0 - float(((s - pred) ** 2).sum()) / ss if ss > 0 else 1.0
    return {
        "fixed_s": round(float(intercept), 3),
        "per_mission_ms": round(1000 * slope, 4),
        "r2": round(r2, 4),
    }


def memory_checks(rss_mb: list[float]) -> dict[str, Any]:
    """Check peak RSS (MiB, one per K) against the 1.5 GB requirement and the 20% target."""
    worst = max(rss_mb)
    ratio = worst / min(rss_mb)
    return {
        "limit_mb": round(RSS_LIMIT_BYTES / 2**20, 1),
        "max_rss_mb": worst,
        "requirement_met": bool(worst * 2**20 <= RSS_LIMIT_BYTES),
        "max_over_min": round(ratio, 3),
        "flat_target": FLAT_TARGET,
        "flat_target_met": bool(ratio <= FLAT_TARGET),
    }


def _stable_manifest(bundle: Path) -> dict[str, Any]:
    manifest = json.loads((bundle / "manifest.json").read_text())
    for path in VOLATILE:
        node = manifest
        for key in path[:-1]:
            node = node.get(key, {}) if isinstance(node, dict) else {}
        if isinstance(node, dict):
            node.pop(path[-1], None)
    return manifest


def bundle_digest(bundle: Path) -> dict[str, str]:
    """Return the sha256 of a bundle's arrays and of its manifest without :data:`VOLATILE`."""
    text = json.dumps(_stable_manifest(bundle), sort_keys=True)
    arrays = hashlib.sha256((bundle / "arrays.safetensors").read_bytes()).hexdigest()
    return {"arrays": arrays, "manifest": hashlib.sha256(text.encode()).hexdigest()}


def _leaves(node: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(node, dict):
        out: dict[str, Any] = {}
        for key, value in node.items():
            out.update(_leaves(value, f"{prefix}.{key}" if prefix else str(key)))
        return out
    return {prefix: node}


def manifest_differences(a: Path, b: Path) -> list[str]:
    """Return the dotted manifest fields (outside :data:`VOLATILE`) where two bundles differ."""
    x, y = _leaves(_stable_manifest(a)), _leaves(_stable_manifest(b))
    return sorted(k for k in set(x) | set(y) if x.get(k, None) != y.get(k, None))


def _train(data: Path, out: Path, extra: list[str], workdir: Path) -> dict[str, Any]:
    shutil.rmtree(out, ignore_errors=True)
    cmd = gdbn_command("train", "--data", str(data), "--out", str(out), "--no-progress", *extra)
    row = measure(cmd, workdir)
    try:  # gdbn train prints one JSON object; keep its per-dictionary fit times
        row["fit_seconds"] = json.loads(row.pop("stdout")).get("fit_seconds")
    except ValueError:
        row["fit_seconds"] = None
    return row


def _local_cluster():
    from dask.distributed import LocalCluster

    with warnings.catch_warnings():
        # Without a dashboard the scheduler still serves HTTP (health, metrics)
        # on 8787 and moves to a free port if another cluster holds it.
        warnings.filterwarnings("ignore", message="Port .* is already in use")
        return LocalCluster(
            n_workers=TRAIN_WORKERS, threads_per_worker=1, processes=True, dashboard_address=None
        )


def bundle_invariance(data: Path, options: set[str], workdir: Path) -> dict[str, Any]:
    """Train the same dataset with 1 worker, 2 workers and a Dask cluster; compare the bundles."""
    runs: dict[str, Any] = {}
    if "--workers" not in options:
        runs["workers_1"] = runs["workers_2"] = "unavailable: gdbn train has no --workers"
    else:
        for n in (1, TRAIN_WORKERS):
            out = workdir / f"bundle-w{n}"
            runs[f"workers_{n}"] = _train(data, out, ["--workers", str(n)], workdir)
            runs[f"workers_{n}"]["digest"] = bundle_digest(out)
    if "--scheduler" not in options:
        runs["dask"] = "unavailable: gdbn train has no --scheduler"
    else:
        try:
            cluster = _local_cluster()
        except ImportError as exc:
            runs["dask"] = f"unavailable: dask.distributed not installed ({exc})"
        else:
            with cluster:
                out = workdir / "bundle-dask"
                runs["dask"] = _train(
                    data, out, ["--scheduler", cluster.scheduler_address], workdir
                )
                runs["dask"]["digest"] = bundle_digest(out)
    digests = [r["digest"] for r in runs.values() if isinstance(r, dict)]
    trained = sorted(workdir.glob("bundle-[wd]*"))
    # Which fields differ, so that a new run-dependent field is seen, not hidden.
    diff = sorted({f for other in trained[1:] for f in manifest_differences(trained[0], other)})
    return {
        "missions": int(json.loads((data / "manifest.json").read_text())["config"]["missions"]),
        "volatile_fields": [".".join(p) for p in VOLATILE],
        "runs": runs,
        "compared": len(digests),
        "manifest_fields_differing": diff,
        "equal": (all(d == digests[0] for d in digests) if len(digests) >= 2 else None),
    }


def run(
    quick: bool = False, sizes: tuple[int, ...] | None = None, cache: Path | None = None
) -> dict:
    """Run the benchmark and return its figures (see the module docstring)."""
    sizes = tuple(sizes or (QUICK_SIZES if quick else SIZES))
    cache = Path(
        cache
        or os.environ.get("GDBN_BENCH_CACHE")
        or Path(tempfile.gettempdir()) / "gdbn-bench-training"
    )
    options = train_options()
    # Warm the page cache and the bytecode of the heavy imports, so that the
    # first timed run does not pay what the later ones do not.
    subprocess.run(gdbn_command("--help"), capture_output=True, check=False)
    subprocess.run([sys.executable, "-c", "import gdbn.models.world, torch, pyro"], check=False)
    extra = ["--workers", str(TRAIN_WORKERS)] if "--workers" in options else []
    runs = []
    with tempfile.TemporaryDirectory(prefix="gdbn-bench-training-") as tmp:
        work = Path(tmp)
        data = {}
        for k in sizes:
            data[k], gen_s = dataset(k, cache)
            row = {
                "missions": k,
                "generate_s": gen_s,
                **_train(data[k], work / f"bundle-k{k}", extra, work),
            }
            runs.append(row)
        bundle = bundle_invariance(data[min(sizes)], options, work)
    return {
        "benchmark": "training",
        "config": {
            "regions": REGIONS,
            "jammers": JAMMERS,
            "seed": SEED,
            "shard_size": SHARD_SIZE,
            "train_options": extra,
            "quick": quick,
            "cache": str(cache),
        },
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version()},
        "runs": runs,
        "linearity": (
            linear_fit([r["missions"] for r in runs], [r["wall_s"] for r in runs])
            if len(runs) >= 2
            else "unavailable: one size only"
        ),
        "memory": memory_checks([r["max_rss_mb"] for r in runs]),
        "bundle": bundle,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help=f"small sizes {QUICK_SIZES}")
    parser.add_argument("--sizes", type=int, nargs="+", default=None, help="sizes K to run")
    args = parser.parse_args()
    sizes = tuple(args.sizes) if args.sizes else None
    print(json.dumps(run(quick=args.quick, sizes=sizes), indent=2))


if __name__ == "__main__":
    main()
