"""``gdbn evaluate``: fly an evaluation suite and write its results, summary and figures."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from gdbn.cli._common import (
    PROGRESS_OPTION,
    app,
    batch_job_errors,
    check_job_options,
    fail,
)


@app.command("evaluate")
def evaluate(
    suite: Annotated[
        str, typer.Option(help="Built-in suite (paper, smoke) or a suite .toml file.")
    ],
    out: Annotated[Path, typer.Option(help="Output directory (rerun to resume).")],
    model: Annotated[
        Path | None, typer.Option(help="World-model bundle (required if the suite flies bai).")
    ] = None,
    workers: Annotated[
        int | None, typer.Option(help="Worker processes (default: all cores; 1 = inline).")
    ] = None,
    scheduler: Annotated[
        str | None, typer.Option(help="Dask scheduler address (needs the [dask] extra).")
    ] = None,
    progress: Annotated[bool | None, PROGRESS_OPTION] = None,
) -> None:
    """Fly an evaluation suite (expert, bai, Q-learning) and write results, summary, figures."""
    check_job_options(workers, scheduler, out)
    if model is not None and not model.is_dir():
        fail(f"--model: expected a model bundle directory, got {str(model)!r}")

    from gdbn.inference.evaluation import EvaluationError, format_checks, load_suite

    try:
        loaded = load_suite(suite)
    except EvaluationError as exc:
        message = str(exc)
        fail(message if exc.source else f"--suite: {message.removeprefix('suite: ')}")
    if "bai" in loaded.policies and model is None:
        fail("--model: required, the suite flies 'bai' (a bundle written by `gdbn train`)")

    from gdbn.inference.evaluation import evaluate as run_evaluation

    with batch_job_errors(out, scheduler):
        try:
            report = run_evaluation(loaded, out, model_dir=model, workers=workers,
                                    scheduler=scheduler, progress=progress)
        except EvaluationError as exc:
            fail(str(exc))
    typer.echo(
        f"{report.flights} flights ({report.flown} flown, {report.skipped} resumed from disk) "
        f"in {report.seconds:.1f} s -> {report.out_dir}"
    )
    if report.checks:
        typer.echo(format_checks(report.checks))
        missed = sum(not c["passed"] for c in report.checks)
        typer.echo(f"{len(report.checks) - missed} of {len(report.checks)} checks hold")

