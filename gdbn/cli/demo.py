"""``gdbn demo``: the main job end to end on a small problem."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from gdbn.cli._common import (
    MAX_FLIGHT_SEED,
    app,
    check_seed,
    fail,
)


@app.command("demo")
def demo(
    out: Annotated[Path, typer.Option(help="Working directory for the demo's files.")] = Path(
        "out/demo"
    ),
    missions: Annotated[int, typer.Option(help="Training missions to generate.")] = 200,
    seed: Annotated[int, typer.Option(help="Seed (>= 0).")] = 0,
    workers: Annotated[int, typer.Option(help="Worker processes.")] = 2,
) -> None:
    """Run the main job end to end on a small problem.

    Generates a demonstration dataset (N = 10 regions, J = 3 jammers, both
    hypotheses), trains the world model, and flies a new jammed mission (seed
    disjoint from training) with the active-inference agent, the expert and
    the jammer-unaware tour; prints their metrics and writes RUN.json and a
    Fig. 3-style plot.
    """
    if missions < 1:
        fail(f"--missions: expected an integer >= 1, got {missions}")
    check_seed(seed, MAX_FLIGHT_SEED)
    if workers < 1:
        fail(f"--workers: expected an integer >= 1, got {workers}")
    import time

    from gdbn.datasets.generate import generate_dataset
    from gdbn.datasets.generator import random_scenario
    from gdbn.datasets.scenario import save_scenario
    from gdbn.datasets.storage import load_dataset
    from gdbn.inference.agent import ActiveInferenceAgent
    from gdbn.inference.baselines import fly_expert, fly_unaware
    from gdbn.inference.plots import plot_run
    from gdbn.models.world import WorldModel

    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    data_dir, model_dir = out / "data", out / "model"
    typer.echo(f"[1/3] generating {missions} demonstration missions into {data_dir}")
    generate_dataset(
        data_dir, missions=missions, regions=10, jammers=3, seed=seed, workers=workers
    )
    typer.echo(json.dumps(load_dataset(data_dir).summary(), indent=2))
    typer.echo(f"[2/3] training the world model into {model_dir}")
    world = WorldModel.fit(data_dir, random_state=seed)
    world.save(model_dir)
    typer.echo(json.dumps(world.training_["fit_seconds"]))
    # evaluation seeds start at 100000: disjoint from the training missions
    sc = random_scenario(10, 3, 100_000 + seed)
    save_scenario(sc, out / "scenario.json")
    typer.echo(f"[3/3] flying the jammed mission {sc.name} (jammers unknown to the agent)")
    runs = {
        "bai": ActiveInferenceAgent(world, seed=seed).fly(sc),
        "expert": fly_expert(sc),
        "unaware": fly_unaware(sc),
    }
    runs["bai"].save(out / "RUN.json")
    plot_run(runs["bai"], sc, out / "RUN.png")
    _echo_demo_runs(runs, sc)
    typer.echo(f"wrote {out / 'RUN.json'} and {out / 'RUN.png'}")
    typer.echo(f"demo finished in {time.perf_counter() - t0:.1f} s")


def _echo_demo_runs(runs: dict, sc: object) -> None:
    """Print the demo's per-policy metrics (JSON lines) and the agent's localisation.

    The estimates are scored by :func:`gdbn.inference.matching.score_flight`:
    matched one-to-one to the true jammers within 2 radii; the encountered
    jammers missed, the RMSE over the matched ones, the spurious estimates,
    the RMS posterior spread and the 90% region's coverage.

    Parameters
    ----------
    runs : dict of str to RunRecord
        The flights of ``bai``, ``expert`` and ``unaware``.
    sc : Scenario
        The mission flown (its true jammers score the estimates).
    """
    unaware_i = runs["unaware"].total_interference_w
    for name, rec in runs.items():
        line = {
            "policy": name,
            "complete": rec.complete,
            "path_length_m": round(rec.path_length_m, 1),
            "completion_time_s": round(rec.completion_time_s, 1),
            "total_interference_w": rec.total_interference_w,
            "jammed_steps": rec.jammed_steps,
        }
        if unaware_i > 0:
            line["interference_reduction"] = round(1 - rec.total_interference_w / unaware_i, 4)
        typer.echo(json.dumps(line))
    # the one score of localisation (gdbn.inference.matching): one-to-one
    # within 2 radii, missed and spurious counted beside the RMSE
    import math

    from gdbn.inference.matching import score_flight

    def _fmt(value: float, spec: str, unit: str = "") -> str:
        return "n/a" if math.isnan(value) else f"{format(value, spec)}{unit}"

    score = score_flight(runs["bai"], sc.jammers)
    m = score["matching"]
    errors = [None if k < 0 else round(float(e), 1)
              for k, e in zip(m.estimate_of, m.error_m, strict=True)]
    typer.echo(
        f"jammer estimates: {len(m.spurious)} for {len(sc.jammers)} jammers "
        f"({m.n_encountered} encountered); one-to-one match within 2 radii, error of each "
        f"true jammer (m, None = no estimate): {errors}; encountered missed: {m.n_missed}, "
        f"RMSE over the matched encountered: {_fmt(m.rmse_m, '.1f', ' m')}, "
        f"spurious estimates: {m.n_spurious}, "
        f"posterior spread RMS: {_fmt(score['spread_rms_m'], '.1f', ' m')}, "
        f"90% region coverage: {_fmt(score['coverage'], '.2f')}"
    )
