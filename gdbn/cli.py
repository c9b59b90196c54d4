"""The ``gdbn`` command line: the one face of the toolkit that sees every layer.

Commands import their heavy dependencies (torch, pyro, pyarrow) inside the
command body, so that ``gdbn scenario check`` rejects a bad file before torch
is loaded. Every user error exits with code 2 and one message naming the
field or option; nothing half-written is left on disk.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated

import typer

app = typer.Typer(
    name="gdbn",
    help="Bayesian active inference with Generalized Dynamic Bayesian Networks.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
scenario_app = typer.Typer(help="Create and validate scenario files.", no_args_is_help=True)
app.add_typer(scenario_app, name="scenario")

EXIT_USAGE = 2


def fail(message: str) -> None:
    """Print ``message`` to stderr and exit with code 2 (bad input)."""
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(EXIT_USAGE)


def _check_out_file(out: Path, suffixes: tuple[str, ...]) -> None:
    if out.suffix.lower() not in suffixes:
        fail(f"--out: expected a file ending in {' or '.join(suffixes)}, got {str(out)!r}")
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.is_dir():
        fail(f"--out: directory {str(parent)!r} does not exist")


@scenario_app.command("random")
def scenario_random(
    regions: Annotated[int, typer.Option(help="Number of target regions N (1-200).")] = 10,
    jammers: Annotated[int, typer.Option(help="Number of jammers J (0-50).")] = 3,
    seed: Annotated[int, typer.Option(help="Seed (>= 0).")] = 0,
    out: Annotated[Path, typer.Option(help="Output file (.json or .toml).")] = Path(
        "scenario.json"
    ),
) -> None:
    """Write a random scenario of the paper's setup (Section IV-A)."""
    from gdbn.datasets.generator import random_scenario
    from gdbn.datasets.scenario import ScenarioError, save_scenario

    _check_out_file(out, (".json", ".toml"))
    try:
        scenario = random_scenario(regions, jammers, seed)
    except (ValueError, ScenarioError) as exc:
        fail(str(exc))
    try:
        save_scenario(scenario, out)
    except OSError as exc:
        fail(f"--out: cannot write {str(out)!r}: {exc.strerror or exc}")
    typer.echo(
        f"wrote {out}: {len(scenario.targets)} targets, {len(scenario.jammers)} jammers, "
        f"seed {scenario.seed}"
    )


@scenario_app.command("check")
def scenario_check(
    file: Annotated[Path, typer.Argument(help="Scenario file (.json or .toml).")],
) -> None:
    """Validate a scenario file; exit 0 if valid, 2 listing every problem otherwise."""
    from gdbn.datasets.scenario import ScenarioError, load_scenario

    try:
        scenario = load_scenario(file)
    except ScenarioError as exc:
        typer.echo(str(exc), err=True)
        raise typer.Exit(EXIT_USAGE) from None
    typer.echo(
        f"{file}: valid scenario {scenario.name!r} (schema 1): {len(scenario.targets)} targets, "
        f"{len(scenario.jammers)} jammers"
    )


@app.command("generate")
def generate(
    missions: Annotated[int, typer.Option(help="Number of missions K (>= 1).")],
    out: Annotated[Path, typer.Option(help="Output dataset directory.")],
    regions: Annotated[int, typer.Option(help="Regions per mission N (1-200).")] = 10,
    jammers: Annotated[int, typer.Option(help="Jammers per mission J (0-50).")] = 3,
    seed: Annotated[int, typer.Option(help="Seed (>= 0).")] = 0,
    shard_size: Annotated[int, typer.Option(help="Missions per shard (>= 1).")] = 25,
    workers: Annotated[
        int | None, typer.Option(help="Worker processes (default: all cores; 1 = inline).")
    ] = None,
    scheduler: Annotated[
        str | None, typer.Option(help="Dask scheduler address (needs the [dask] extra).")
    ] = None,
) -> None:
    """Generate demonstration datasets D0/D1 (both hypotheses per mission)."""
    if missions < 1:
        fail(f"--missions: expected an integer >= 1, got {missions}")
    if not 1 <= regions <= 200:
        fail(f"--regions: expected an integer in [1, 200], got {regions}")
    if not 0 <= jammers <= 50:
        fail(f"--jammers: expected an integer in [0, 50], got {jammers}")
    if seed < 0:
        fail(f"--seed: expected an integer >= 0, got {seed}")
    if shard_size < 1:
        fail(f"--shard-size: expected an integer >= 1, got {shard_size}")
    if workers is not None and workers < 1:
        fail(f"--workers: expected an integer >= 1, got {workers}")
    if workers is not None and scheduler is not None:
        fail("--workers and --scheduler: give one or the other, not both")
    if out.exists() and not out.is_dir():
        fail(f"--out: {str(out)!r} exists and is not a directory")

    from gdbn.datasets.generate import DatasetError, generate_dataset
    from gdbn.datasets.storage import DatasetWriteError, load_dataset
    from gdbn.executors import TaskFailed

    try:
        path = generate_dataset(
            out,
            missions=missions,
            regions=regions,
            jammers=jammers,
            seed=seed,
            shard_size=shard_size,
            workers=workers,
            scheduler=scheduler,
        )
    except (DatasetError, ValueError) as exc:
        fail(str(exc))
    except ImportError as exc:
        fail(f"--scheduler: {exc}")
    except ConnectionError as exc:
        fail(f"--scheduler: cannot reach the Dask scheduler at {scheduler!r}: {exc}")
    except TaskFailed as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(1) from None
    except DatasetWriteError as exc:
        fail(str(exc))
    except OSError as exc:
        fail(f"--out: cannot write to {str(out)!r}: {exc.strerror or exc}")
    summary = load_dataset(path).summary()
    typer.echo(json.dumps(summary, indent=2))


@app.command("train")
def train(
    data: Annotated[Path, typer.Option(help="Dataset directory written by `gdbn generate`.")],
    out: Annotated[Path, typer.Option(help="Model bundle directory to write.")],
    seed: Annotated[int, typer.Option(help="Seed of every dictionary (>= 0).")] = 0,
) -> None:
    """Fit the world model (Dictionaries 1-3) and write a model bundle."""
    if seed < 0:
        fail(f"--seed: expected an integer >= 0, got {seed}")
    if not data.is_dir():
        fail(f"--data: {str(data)!r} is not a dataset directory")
    if out.exists() and not out.is_dir():
        fail(f"--out: {str(out)!r} exists and is not a directory")
    import time

    from gdbn.bundle import BundleError
    from gdbn.datasets.storage import DatasetError
    from gdbn.models.world import WorldModel

    t0 = time.perf_counter()
    try:
        model = WorldModel.fit(
            data, random_state=seed, progress=lambda m: typer.echo(f"  {m}", err=True)
        )
        path = model.save(out)
    except DatasetError as exc:
        fail(f"--data: {exc}")
    except BundleError as exc:
        fail(f"--out: {exc}")
    except OSError as exc:
        fail(f"--out: cannot write {str(out)!r}: {exc.strerror or exc}")
    typer.echo(
        json.dumps(
            {"model": str(path), "seconds": round(time.perf_counter() - t0, 2),
             "fit_seconds": model.training_["fit_seconds"]},
            indent=2,
        )
    )


POLICIES = ("expert", "unaware", "qlearning")


@app.command("fly")
def fly(
    scenario: Annotated[Path, typer.Option(help="Scenario file (.json or .toml).")],
    out: Annotated[Path, typer.Option(help="Run record to write (.json).")],
    policy: Annotated[str, typer.Option(help=f"One of {', '.join(POLICIES)}.")] = "expert",
    plot: Annotated[Path | None, typer.Option(help="Fig. 3-style plot (.png).")] = None,
    seed: Annotated[int, typer.Option(help="Seed of stochastic policies (>= 0).")] = 0,
) -> None:
    """Fly one mission with a policy and write its run record (schema 1)."""
    from gdbn.datasets.scenario import ScenarioError, load_scenario

    if policy not in POLICIES:
        fail(f"--policy: expected one of {', '.join(POLICIES)}, got {policy!r}")
    if seed < 0:
        fail(f"--seed: expected an integer >= 0, got {seed}")
    _check_out_file(out, (".json",))
    if plot is not None:
        _check_out_file(plot, (".png",))
    try:
        sc = load_scenario(scenario)
    except ScenarioError as exc:
        typer.echo(str(exc), err=True)
        raise typer.Exit(EXIT_USAGE) from None
    if policy == "qlearning":
        from gdbn.inference.qlearning import fly_qlearning

        record = fly_qlearning(sc, random_state=seed)
    else:
        from gdbn.inference.baselines import fly_expert, fly_unaware

        record = fly_expert(sc) if policy == "expert" else fly_unaware(sc)
    record.save(out)
    if plot is not None:
        from gdbn.inference.plots import plot_run

        plot_run(record, sc, plot)
    summary = {
        k: getattr(record, k)
        for k in ("policy", "scenario", "complete", "path_length_m", "completion_time_s",
                  "total_interference_w", "jammed_steps", "wall_time_s")
    }
    typer.echo(json.dumps(summary, indent=2))


@app.command("demo")
def demo(
    out: Annotated[Path, typer.Option(help="Working directory for the demo's files.")] = Path(
        "out/demo"
    ),
    missions: Annotated[int, typer.Option(help="Training missions to generate.")] = 40,
    seed: Annotated[int, typer.Option(help="Seed (>= 0).")] = 0,
    workers: Annotated[int, typer.Option(help="Worker processes.")] = 2,
) -> None:
    """Run the main job end to end on a small problem.

    Generates a demonstration dataset (N = 10 regions, J = 3 jammers, both
    hypotheses) and prints its summary.
    """
    if missions < 1:
        fail(f"--missions: expected an integer >= 1, got {missions}")
    if seed < 0:
        fail(f"--seed: expected an integer >= 0, got {seed}")
    if workers < 1:
        fail(f"--workers: expected an integer >= 1, got {workers}")
    import time

    from gdbn.datasets.generate import generate_dataset
    from gdbn.datasets.storage import load_dataset

    out.mkdir(parents=True, exist_ok=True)
    data_dir = out / "data"
    t0 = time.perf_counter()
    typer.echo(f"[1/1] generating {missions} demonstration missions into {data_dir}")
    generate_dataset(
        data_dir, missions=missions, regions=10, jammers=3, seed=seed, workers=workers
    )
    summary = load_dataset(data_dir).summary()
    typer.echo(json.dumps(summary, indent=2))
    typer.echo(f"demo finished in {time.perf_counter() - t0:.1f} s")


def main() -> None:
    """Console-script entry point."""
    app(prog_name="gdbn")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
