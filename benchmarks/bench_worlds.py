"""Beyond the paper's world: `gdbn evaluate --suite worlds`, each point flown by its world's model.

Per world file of the suite (worlds/physical, moving, switching, mixed,
dynamic .toml) the world model is trained the way a user would: ``gdbn
generate --world FILE --missions K`` (K = 1000, N = 10, J = 3, dataset seed
0) then ``gdbn train``. With ``--rl-timesteps T`` (default 0: no learned
deep-RL columns) a PPO and a DQN bundle are trained per world too (``gdbn
rl train --algo ppo|dqn --world FILE --timesteps T``, N = 10, J = 3). Then
``gdbn evaluate --suite worlds --workers 2`` runs in a fresh process with
``--model POINT=DIR`` for every point (the jammer-free point of a world
flies that world's model); expert, active inference (bai), Q-learning on
the jammer prior, the jammer-unaware reference (and PPO, DQN) on 5 points
x 20 seeds, plus the 5 jammer-free points flown by bai. It prints the
per-point table (the suite's checked figures) and the missed checks, like
``benchmarks/bench_evaluate.py``. Outputs stay in ``out/bench/worlds``. A
world whose ``gdbn generate`` or ``gdbn train`` fails is reported with its
error (``worlds_not_flown``) and its points are left out; the others fly.
``--worlds moving,switching`` trains and flies only the worlds named. Every
point flies the scenario seeds it has in the full suite, whichever worlds
are left out.

``python -m benchmarks.bench_worlds --quick`` proves the wiring: K = 30
missions per world (150 for the physical world, whose signal dictionary
cannot calibrate on fewer), 2 seeds per point, 100 particles (about 15
minutes on two busy cores); its figures mean nothing.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import time
import tomllib
from pathlib import Path

from gdbn.inference.evaluation_suite import SEED_STRIDE, SUITE_DIR

OUT = Path("out/bench/worlds")
QUICK_MISSIONS = 30
# The signal dictionary calibrates on held-out H1 streams that never enter a
# jammer's radius; under physical jamming (150 m radii) 2 of 30 are, so 6
# calibration missions of 30 often hold none (`gdbn train` refuses). 150
# missions train (measured: dataset seed 0, 1m45 for generate + train).
QUICK_MISSIONS_BY_WORLD = {"physical": 150}
SUITE = SUITE_DIR / "worlds.toml"
# the figures the table shows: the suite's checked metrics and the interference
TABLE_METRICS = (
    "total_interference_w", "interference_reduction_pooled", "objective_ratio_vs_expert",
    "below_floor_excess_vs_expert", "time_ratio_vs_expert", "complete", "reachable_missed",
    "loc_rmse_m", "loc_missed_fraction", "n_spurious", "false_detections_per_km",
    "interference_ratio_vs_ppo", "interference_ratio_vs_dqn",
)


def _gdbn(*args: str) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "gdbn.cli", *args], check=True, stdout=sys.stderr)
    return time.perf_counter() - t0


class TrainingFailed(RuntimeError):
    """A world whose model could not be trained (its points are left out and reported)."""


def _gdbn_job(*args: str) -> float:
    """Run a generate/train step; raise TrainingFailed with its last error line."""
    t0 = time.perf_counter()
    # the commands' own reports go to stderr: stdout holds this benchmark's report only
    done = subprocess.run([sys.executable, "-m", "gdbn.cli", *args], stdout=sys.stderr,
                          stderr=subprocess.PIPE, text=True)
    sys.stderr.write(done.stderr)
    if done.returncode != 0:
        lines = [ln for ln in done.stderr.splitlines() if ln.strip()]
        raise TrainingFailed(f"gdbn {args[0]} exited {done.returncode}: "
                             f"{lines[-1] if lines else '(no message)'}")
    return time.perf_counter() - t0


def _worlds(suite: dict) -> dict[str, Path]:
    """Map each world's name (its file's stem) to its file, in the suite's order."""
    out: dict[str, Path] = {}
    for point in suite["points"]:
        path = (SUITE.parent / point["world"]).resolve()
        out.setdefault(path.stem, path)
    return out


def _derived_suite(suite: dict, root: Path, quick: bool, rl: dict[str, dict[str, str]],
                   failed: set[str], seeds: int | None = None) -> Path:
    """Write the suite actually flown: absolute world paths, quick sizes, the RL bundles.

    The points of a world in ``failed`` (no model, or not asked for) are left
    out, with their checks and the episode if it was one of them. Every point
    keeps the scenario seeds it has in the full suite (``seed_base + 1000 k +
    i`` for its index ``k`` there), written out, so leaving a world out does
    not move the others' seeds.
    """
    import tomli_w

    data = json.loads(json.dumps(suite))  # a deep copy
    n_seeds = seeds or (2 if quick else int(data["seeds_per_point"]))
    base = int(data.get("seed_base", 1_000_000))
    for k, point in enumerate(data["points"]):
        point.setdefault("seeds", [base + SEED_STRIDE * k + i for i in range(n_seeds)])
    data["points"] = [p for p in data["points"] if Path(p["world"]).stem not in failed]
    kept = {p["name"] for p in data["points"]}
    if data.get("episode", {}).get("point") not in kept:
        data.pop("episode", None)
    checks = []
    for check in data.get("checks", []):
        if "points" in check:
            check["points"] = [p for p in check["points"] if p in kept]
            if not check["points"]:
                continue
        checks.append(check)
    data["checks"] = checks
    for point in data["points"]:
        point["world"] = str((SUITE.parent / point["world"]).resolve())
        world = Path(point["world"]).stem
        if rl.get(world) and "policies" not in point:
            data.setdefault("rl_points", {})[point["name"]] = rl[world]
    if any(rl.values()):  # bundles were trained (--rl-timesteps > 0)
        data["policies"] = [*data["policies"], "ppo", "dqn"]
    if quick:
        data["seeds_per_point"] = 2
        data["agent"]["n_particles"] = 100
    if seeds is not None:  # a stated smaller run: the first `seeds` of each point
        data["seeds_per_point"] = seeds
    path = root / "worlds.toml"
    path.write_text(tomli_w.dumps(data))
    return path


def _train(world: str, path: Path, root: Path, missions: int, rl_timesteps: int) -> dict:
    """Generate and train one world's model (and its PPO/DQN); return paths and seconds."""
    wdir = root / world
    gen_s = _gdbn_job("generate", "--world", str(path), "--missions", str(missions),
                  "--regions", "10", "--jammers", "3", "--seed", "0", "--workers", "2",
                  "--no-progress", "--out", str(wdir / "data"))
    train_s = _gdbn_job("train", "--data", str(wdir / "data"), "--out", str(wdir / "model"),
                    "--no-progress")
    shutil.rmtree(wdir / "data")  # the demonstrations; the model stays
    out = {"model": str(wdir / "model"), "missions": missions,
           "generate_seconds": round(gen_s, 1),
           "train_seconds": round(train_s, 1), "rl": {}}
    if rl_timesteps > 0:
        t0 = time.perf_counter()
        jobs = {algo: subprocess.Popen(
            [sys.executable, "-m", "gdbn.cli", "rl", "train", "--algo", algo, "--world",
             str(path), "--timesteps", str(rl_timesteps), "--seed", "0", "--regions", "10",
             "--jammers", "3", "--out", str(wdir / f"rl-{algo}"), "--no-progress"],
            stdout=sys.stderr)
            for algo in ("ppo", "dqn")}
        for algo, job in jobs.items():
            if job.wait() != 0:
                raise RuntimeError(f"gdbn rl train failed: {job.args}")
            out["rl"][algo] = str(wdir / f"rl-{algo}")
        out["rl_train_seconds"] = round(time.perf_counter() - t0, 1)
    return out


def run(quick: bool = False, rl_timesteps: int = 0, seeds: int | None = None,
        worlds: list[str] | None = None) -> dict:
    """Train every world's model, fly the worlds suite, return its table and missed checks.

    ``worlds`` names the worlds to train and fly (default: all); the others
    are reported in ``worlds_not_flown`` as not requested.
    """
    suite = tomllib.loads(SUITE.read_text(encoding="utf-8"))
    missions = QUICK_MISSIONS if quick else 1000
    root = OUT / ("quick" if quick else "full")
    shutil.rmtree(root, ignore_errors=True)
    root.mkdir(parents=True)
    trained: dict[str, dict] = {}
    for world, path in _worlds(suite).items():
        if worlds is not None and world not in worlds:
            trained[world] = {"error": "not requested (--worlds)", "rl": {}}
            continue
        try:
            k = QUICK_MISSIONS_BY_WORLD.get(world, missions) if quick else missions
            trained[world] = _train(world, path, root, k, rl_timesteps)
        except TrainingFailed as exc:  # reported; the other worlds still fly
            trained[world] = {"error": str(exc), "rl": {}}
    failed = {w for w, t in trained.items() if "error" in t}
    suite_file = _derived_suite(suite, root, quick, {w: t["rl"] for w, t in trained.items()},
                                failed, seeds)
    model_args = []
    for point in suite["points"]:
        world = Path(point["world"]).stem
        if world not in failed:
            model_args += ["--model", f"{point['name']}={trained[world]['model']}"]
    eval_s = _gdbn("evaluate", "--suite", str(suite_file), *model_args, "--out",
                   str(root / "results"), "--workers", "2", "--no-progress")
    summary = json.loads((root / "results" / "summary.json").read_text())
    table: dict[str, dict] = {}
    for r in summary["points"]:
        if r["metric"] in TABLE_METRICS:
            table.setdefault(r["point"], {})[f"{r['policy']}.{r['metric']}"] = r["mean"]
    missed = [c for c in summary["checks"] if not c["passed"]]
    return {
        "suite": "worlds",
        "quick": quick,
        "seeds_per_point": seeds or (2 if quick else suite["seeds_per_point"]),
        "train_missions": missions,
        "training": trained,
        "worlds_not_flown": {w: trained[w]["error"] for w in sorted(failed)},
        "evaluate_seconds": round(eval_s, 1),
        "checks_passed": len(summary["checks"]) - len(missed),
        "checks_total": len(summary["checks"]),
        "missed_checks": [
            f"{c['point']} {c['policy']} {c['metric']} {c['op']} {c['target']}"
            f"{' (target)' if c['kind'] == 'target' else ''}: {c['value']:.4g}" for c in missed
        ],
        "per_point": table,
        "summary_md": str(root / "results" / "summary.md"),
        "outputs": str(root / "results"),
    }


def suite_seeds() -> int:
    """Return the built-in worlds suite's seeds per point."""
    return int(tomllib.loads(SUITE.read_text(encoding="utf-8"))["seeds_per_point"])


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print its JSON report."""
    import argparse

    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true",
                        help="30 missions per world, 2 seeds per point: the wiring only")
    parser.add_argument("--rl-timesteps", type=int, default=0,
                        help="train PPO and DQN per world with this budget (0: no RL columns)")
    parser.add_argument("--seeds", type=int, default=None,
                        help="seeds per point (default: the suite's 20); a smaller run is stated")
    parser.add_argument("--worlds", default=None,
                        help="comma-separated worlds to fly (default: every world of the suite)")
    args = parser.parse_args(argv)
    if args.seeds is not None and not 1 <= args.seeds <= suite_seeds():
        parser.error(f"--seeds: expected 1..{suite_seeds()}, got {args.seeds}")
    worlds = None
    if args.worlds is not None:
        known = list(_worlds(tomllib.loads(SUITE.read_text(encoding="utf-8"))))
        worlds = [w.strip() for w in args.worlds.split(",") if w.strip()]
        unknown = sorted(set(worlds) - set(known))
        if not worlds or unknown:
            parser.error(f"--worlds: expected names among {', '.join(known)}; "
                         f"got {args.worlds!r}")
    print(json.dumps(run(args.quick, args.rl_timesteps, args.seeds, worlds), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
