"""``gdbn generate``: the demonstration datasets D0/D1 of the paper's expert."""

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
)
from gdbn.cli._world import WORLD_OPTION, load_world_option


@app.command("generate")
def generate(
    missions: Annotated[int, typer.Option(help="Number of missions K (>= 1).")],
    out: Annotated[Path, typer.Option(help="Output dataset directory.")],
    regions: Annotated[
        int | None, typer.Option(help="Regions per mission N (1-200; default: the world's, 10).")
    ] = None,
    jammers: Annotated[
        int | None, typer.Option(help="Jammers per mission J (0-50; default: the world's, 3).")
    ] = None,
    seed: Annotated[int, typer.Option(help="Seed (>= 0).")] = 0,
    shard_size: Annotated[int, typer.Option(help="Missions per shard (>= 1).")] = 25,
    workers: Annotated[int | None, WORKERS_OPTION] = None,
    scheduler: Annotated[str | None, SCHEDULER_OPTION] = None,
    progress: Annotated[bool | None, PROGRESS_OPTION] = None,
    world: Annotated[Path | None, WORLD_OPTION] = None,
) -> None:
    """Generate demonstration datasets D0/D1 (both hypotheses per mission)."""
    if missions < 1:
        fail(f"--missions: expected an integer >= 1, got {missions}")
    if regions is not None and not 1 <= regions <= 200:
        fail(f"--regions: expected an integer in [1, 200], got {regions}")
    if jammers is not None and not 0 <= jammers <= 50:
        fail(f"--jammers: expected an integer in [0, 50], got {jammers}")
    check_seed(seed)
    if shard_size < 1:
        fail(f"--shard-size: expected an integer >= 1, got {shard_size}")
    check_job_options(workers, scheduler, out)
    loaded = load_world_option(world)

    from gdbn.datasets.generate import DatasetError, generate_dataset
    from gdbn.datasets.storage import DatasetWriteError, load_dataset

    with batch_job_errors(out, scheduler):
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
                progress=progress,
                world=loaded,
            )
        except (DatasetError, ValueError, DatasetWriteError) as exc:
            fail(str(exc))
    summary = load_dataset(path).summary()
    typer.echo(json.dumps(summary, indent=2))

