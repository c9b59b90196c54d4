"""Sweep of the agent's ``epistemic_weight``: localisation error vs interference vs time.

Flies bench_agent-like scenarios (N = 10 regions, J = 1..5 jammers) on
TUNING seeds 500_000 + i, disjoint from bench_agent's 200_000+ / 300_000+
and from the suites', with the active-inference agent at every weight of the
sweep (``n_particles=1000``, ``seed=0``, every other setting at its default),
the full-knowledge expert and the jammer-unaware tour. Per weight it reports
theta*'s RMSE over the matched encountered jammers (one-to-one within 2
radii, :func:`gdbn.inference.matching.score_flight`), the posterior spread
RMS and 90% coverage, the pooled interference reduction vs the unaware tour,
the completion time over the expert's (mean and max) and the online cost per
step; and draws the curve (RMSE against interference reduction and time
ratio, one point per weight) as a PNG.

Usage::

    python -m benchmarks.sweep_efe [--quick] [--model DIR] [--weights 0,5,10]
        [--scenarios N] [--png docs/efe_sweep.png] [--chosen W] [--replot A.json,B.json]

Without ``--model`` a world model is trained first (K = 1000 missions, seed 0;
200 with ``--quick``). ``--quick`` flies 10 scenarios at weights 0, 10.
``--replot`` merges the tables of earlier runs (same scenarios) and only draws.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

_WORLD = None
TUNING_SEED0 = 500_000


def _init(model_dir: str) -> None:
    global _WORLD
    import torch

    torch.set_num_threads(1)
    from gdbn.models.world import WorldModel

    _WORLD = WorldModel.load(model_dir)


def _fly(task: tuple[int, int, float | None]) -> dict:
    """Fly one scenario with the agent at one weight (``None``: the expert and unaware tours)."""
    from gdbn.datasets.generator import random_scenario
    from gdbn.inference.agent import ActiveInferenceAgent
    from gdbn.inference.baselines import fly_expert, fly_unaware
    from gdbn.inference.matching import score_flight

    seed, n_jammers, weight = task
    s = random_scenario(10, n_jammers, seed)
    if weight is None:
        return {"seed": seed, "expert_time": fly_expert(s).completion_time_s,
                "unaware_i": fly_unaware(s).total_interference_w}
    rec = ActiveInferenceAgent(_WORLD, n_particles=1000, seed=0, epistemic_weight=weight).fly(s)
    score = score_flight(rec, s.jammers)
    m = score["matching"]
    scored = m.encountered & m.matched
    return {
        "seed": seed, "weight": weight, "complete": rec.complete,
        "agent_i": rec.total_interference_w, "agent_time": rec.completion_time_s,
        "ms_per_step": 1000.0 * rec.wall_time_s / max(len(rec.trajectory) - 1, 1),
        "errors_m": m.error_m[scored].tolist(), "spread_m": score["spread_m"][scored].tolist(),
        "encountered": m.n_encountered, "missed": m.n_missed, "covered": score["n_covered"],
        "paired": score["posterior_paired"],
    }


def _rms(x: list[float]) -> float | None:
    return float(np.sqrt(np.mean(np.square(x)))) if x else None


def summarise(rows: list[dict], base: dict[int, dict]) -> dict:
    """Return the sweep's figures at one weight from its flights and the per-seed baselines."""
    errors = [e for r in rows for e in r["errors_m"]]
    spread = [e for r in rows for e in r["spread_m"]]
    n_enc_paired = sum(r["encountered"] for r in rows if r["paired"])
    i_agent = sum(r["agent_i"] for r in rows)
    i_unaware = sum(base[r["seed"]]["unaware_i"] for r in rows)
    ratio = np.array([r["agent_time"] / base[r["seed"]]["expert_time"] for r in rows])
    return {
        "weight": rows[0]["weight"],
        "flights": len(rows),
        "complete_rate": float(np.mean([r["complete"] for r in rows])),
        "matched_encountered": len(errors),
        "missed_encountered": int(sum(r["missed"] for r in rows)),
        "rmse_m": _rms(errors),
        "median_error_m": float(np.median(errors)) if errors else None,
        "posterior_spread_rms_m": _rms(spread),
        "coverage_90": float(sum(r["covered"] for r in rows) / n_enc_paired)
        if n_enc_paired else None,
        "interference_reduction_pooled": float(1 - i_agent / i_unaware) if i_unaware else None,
        "time_ratio_mean": float(ratio.mean()),
        "time_ratio_max": float(ratio.max()),
        "ms_per_step_mean": float(np.mean([r["ms_per_step"] for r in rows])),
    }


def plot(table: list[dict], png: Path, chosen: float | None) -> None:
    """Draw RMSE against interference reduction and time ratio, one labelled point per weight."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6), sharey=True)
    rmse = [t["rmse_m"] for t in table]
    for ax, key, label in ((axes[0], "interference_reduction_pooled",
                            "interference reduction vs unaware tour"),
                           (axes[1], "time_ratio_mean", "completion time / expert's (mean)")):
        xs = [t[key] for t in table]
        ax.plot(xs, rmse, "-o", color="tab:blue")
        for t, x, y in zip(table, xs, rmse, strict=True):
            mark = t["weight"] == chosen
            ax.annotate(f"{t['weight']:g}" + (" (default)" if mark else ""), (x, y),
                        textcoords="offset points", xytext=(4, 4), fontsize=8,
                        color="tab:red" if mark else "black")
            if mark:
                ax.plot([x], [y], "o", color="tab:red", ms=9, mfc="none")
        ax.set_xlabel(label)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("theta* RMSE, matched encountered (m)")
    fig.suptitle("epistemic_weight sweep (m per nat), tuning seeds 500000+", fontsize=10)
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=120)
    plt.close(fig)


def run(quick: bool, model: str | None, weights: list[float], n_scen: int) -> dict:
    """Fly the sweep and return its table (one summary per weight)."""
    with tempfile.TemporaryDirectory() as tmp:
        if model is None:
            from gdbn.datasets.generate import generate_dataset
            from gdbn.models.world import WorldModel

            root = Path(tmp)
            generate_dataset(root / "data", missions=200 if quick else 1000, regions=10,
                             jammers=3, seed=0, workers=2, progress=False)
            WorldModel.fit(root / "data", random_state=0).save(root / "model")
            model = str(root / "model")
        scen = [(TUNING_SEED0 + i, 1 + i % 5) for i in range(n_scen)]
        tasks = [(s, j, None) for s, j in scen] + [(s, j, w) for w in weights for s, j in scen]
        t0 = time.perf_counter()
        with ProcessPoolExecutor(2, initializer=_init, initargs=(model,)) as ex:
            rows = list(ex.map(_fly, tasks))
    base = {r["seed"]: r for r in rows if "weight" not in r}
    table = [summarise([r for r in rows if r.get("weight") == w], base) for w in weights]
    return {"scenarios": n_scen, "tuning_seeds": f"{TUNING_SEED0}+", "table": table,
            "fly_seconds": round(time.perf_counter() - t0, 1)}


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--model", default=None, help="a saved WorldModel directory")
    ap.add_argument("--weights", default=None, help="comma-separated, metres per nat")
    ap.add_argument("--scenarios", type=int, default=None)
    ap.add_argument("--png", default="docs/efe_sweep.png")
    ap.add_argument("--chosen", type=float, default=None, help="weight marked as the default")
    ap.add_argument("--replot", default=None,
                    help="comma-separated JSON of earlier sweeps: merge and plot, no flights")
    args = ap.parse_args(argv)
    if args.replot:
        parts = [json.loads(Path(f).read_text()) for f in args.replot.split(",")]
        table = sorted((t for p in parts for t in p["table"]), key=lambda t: t["weight"])
        out = {"scenarios": parts[0]["scenarios"], "tuning_seeds": parts[0]["tuning_seeds"],
               "table": table}
        plot(table, Path(args.png), args.chosen)
        print(json.dumps(out, indent=2))
        return out
    default_w = "0,10" if args.quick else "0,2,5,10,20,40"
    weights = [float(w) for w in (args.weights or default_w).split(",")]
    if any(w < 0 for w in weights):
        raise ValueError(f"--weights: expected non-negative weights; got {weights}")
    n_scen = args.scenarios or (10 if args.quick else 30)
    out = run(args.quick, args.model, weights, n_scen)
    plot(out["table"], Path(args.png), args.chosen)
    print(json.dumps(out, indent=2))
    return out


if __name__ == "__main__":
    main()
