"""``gdbn train`` and ``gdbn inspect``: fit a world model, and look inside one."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from gdbn.cli._common import (
    PROGRESS_OPTION,
    SCHEDULER_OPTION,
    WORKERS_OPTION,
    app,
    batch_job_errors,
    check_job_options,
    check_seed,
    fail,
    stage_progress,
)


@app.command("train")
def train(
    data: Annotated[Path, typer.Option(help="Dataset directory written by `gdbn generate`.")],
    out: Annotated[Path, typer.Option(help="Model bundle directory to write.")],
    seed: Annotated[int, typer.Option(help="Seed of every dictionary (>= 0).")] = 0,
    workers: Annotated[int | None, WORKERS_OPTION] = None,
    scheduler: Annotated[str | None, SCHEDULER_OPTION] = None,
    config: Annotated[
        Path | None,
        typer.Option(help="Hyperparameters: a TOML (or .json) file of [plan], [motion] and "
                          "[signal] tables."),
    ] = None,
    progress: Annotated[bool | None, PROGRESS_OPTION] = None,
) -> None:
    """Fit the world model (Dictionaries 1-3) shard by shard and write a model bundle.

    The bundle is the same for any --workers or --scheduler.
    """
    check_seed(seed)
    check_job_options(workers, scheduler, out)
    if not data.is_dir():
        fail(f"--data: {str(data)!r} is not a dataset directory")
    if out.is_dir() and any(out.iterdir()) and not (out / "manifest.json").exists():
        # the bundle writer refuses it too, but only after the fit
        fail(f"--out: {str(out)!r} is a non-empty directory that is not a model bundle")
    import time

    from gdbn.datasets.storage import DatasetError, load_dataset

    try:
        # the manifest and shard sizes, before torch loads; fit verifies checksums
        load_dataset(data, verify=False)
    except DatasetError as exc:
        fail(f"--data: {exc}")
    except RecursionError:
        fail(f"--data: manifest.json in {str(data)!r} is nested too deep")
    options = _read_config(config)

    t0 = time.perf_counter()
    with batch_job_errors(out, scheduler):
        model, path = _fit_and_save(data, out, seed, options, workers, scheduler, progress)
    typer.echo(
        json.dumps(
            {"model": str(path), "seconds": round(time.perf_counter() - t0, 2),
             "fit_seconds": model.training_["fit_seconds"]},
            indent=2,
        )
    )


def _read_config(config: Path | None) -> dict:
    # Every dictionary's hyperparameters, checked before any fit.
    if config is None:
        return {}
    from gdbn.models.training import TrainingConfigError, read_training_config

    try:
        checked = read_training_config(config)
    except TrainingConfigError as exc:
        fail(f"--config: {exc}")
    return {name: section for name, section in checked.items() if section}


def _fit_and_save(data, out, seed, options, workers, scheduler, progress):
    from gdbn.bundle import BundleError
    from gdbn.datasets.storage import DatasetError
    from gdbn.models.training import DICTIONARIES, shard_map_from_options
    from gdbn.models.world import WorldModel

    try:
        with (
            shard_map_from_options(workers, scheduler, progress) as shard_map,
            stage_progress(progress, len(DICTIONARIES) + 1) as say,
        ):
            model = WorldModel.fit(data, random_state=seed, options=options, progress=say,
                                   shard_map=shard_map)
            say("writing the model bundle")
            return model, model.save(out)
    except DatasetError as exc:
        fail(f"--data: {exc}")
    except BundleError as exc:
        fail(f"--out: {exc}")
    except ConnectionError:
        raise  # batch_job_errors names the scheduler
    except ValueError as exc:  # a dataset too small for a dictionary (no evasive leg, ...)
        fail(f"--data: {exc}")
    except OSError as exc:
        fail(f"--out: cannot write {str(out)!r}: {exc.strerror or exc}")


@app.command("inspect")
def inspect_command(
    model: Annotated[
        Path, typer.Argument(metavar="MODEL", help="World-model bundle written by `gdbn train`.")
    ],
    as_json: Annotated[bool, typer.Option("--json", help="Print strict JSON.")] = False,
    plot: Annotated[
        Path | None, typer.Option(help="Directory for PNGs of the learned vocabularies.")
    ] = None,
) -> None:
    """Print what a world model holds: training data, vocabularies, tokens, thresholds."""
    from gdbn.inference import inspection
    from gdbn.models.world import WorldModel

    if plot is not None:  # before the model loads: a bad --plot leaves nothing behind
        try:
            inspection.check_plot_dir(plot)
        except ValueError as exc:
            fail(f"--plot: {exc}")
    try:
        world = WorldModel.load(model)
        summary = {"model": str(model), **inspection.summarise_model(world)}
    except (ValueError, TypeError) as exc:  # BundleError, and a tampered manifest's meta too
        fail(f"MODEL: {exc}")
    except RecursionError:
        fail(f"MODEL: manifest.json in {str(model)!r} is nested too deep")
    typer.echo(json.dumps(summary, indent=2, allow_nan=False) if as_json
               else inspection.format_summary(summary))
    if plot is not None:
        try:
            written = inspection.plot_model(world, plot)
        except OSError as exc:
            fail(f"--plot: cannot write {str(plot)!r}: {exc.strerror or exc}")
        for path in written:  # on stderr: with --json, stdout is the JSON document alone
            typer.echo(f"wrote {path}", err=True)

