"""``gdbn evaluate``: fly an evaluation suite and write its results, summary and figures."""

from __future__ import annotations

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
    fail,
)
from gdbn.cli._world import ALLOW_MISMATCH_OPTION, check_model_world


@app.command("evaluate")
def evaluate(
    suite: Annotated[
        str, typer.Option(help="Built-in suite (paper, smoke) or a suite .toml file.")
    ],
    out: Annotated[Path, typer.Option(help="Output directory (rerun to resume).")],
    model: Annotated[
        Path | None, typer.Option(help="World-model bundle (required if the suite flies bai).")
    ] = None,
    workers: Annotated[int | None, WORKERS_OPTION] = None,
    scheduler: Annotated[str | None, SCHEDULER_OPTION] = None,
    progress: Annotated[bool | None, PROGRESS_OPTION] = None,
    allow_world_mismatch: Annotated[bool, ALLOW_MISMATCH_OPTION] = False,
    rl_model: Annotated[
        list[str] | None,
        typer.Option("--rl-model", help="POLICY=DIR: the `gdbn rl train` bundle flying ppo "
                                        "or dqn (repeatable; over the suite's [rl] table)."),
    ] = None,
) -> None:
    """Fly an evaluation suite (expert, bai, Q-learning, PPO, DQN); write results, summary, figures.

    Before any flight, every scenario the suite flies with bai (its generator
    points draw from the paper's world) is compared with the world the model
    was trained in; a difference in the channel or the jammer model exits 2
    naming each field, unless ``--allow-world-mismatch``: then the flights run
    and OUT/world_mismatch.json lists the differences. The same holds for the
    world each PPO/DQN bundle was trained in; a suite that flies ppo or dqn
    without a bundle (``--rl-model ppo=DIR`` or ``[rl] ppo = "DIR"``) exits 2.
    """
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

    rl_models = _rl_model_option(rl_model)
    warnings = []
    if "bai" in loaded.policies and model is not None:
        warnings = _check_suite_world(loaded, model, allow_world_mismatch)
    warnings += _check_rl_worlds(loaded, rl_models, allow_world_mismatch)

    from gdbn.inference.evaluation import evaluate as run_evaluation

    with batch_job_errors(out, scheduler):
        try:
            report = run_evaluation(loaded, out, model_dir=model, workers=workers,
                                    scheduler=scheduler, progress=progress,
                                    rl_models=rl_models)
        except EvaluationError as exc:
            fail(str(exc))
    if warnings:
        _write_world_warnings(report.out_dir, warnings)
    typer.echo(
        f"{report.flights} flights ({report.flown} flown, {report.skipped} resumed from disk) "
        f"in {report.seconds:.1f} s -> {report.out_dir}"
    )
    if report.checks:
        typer.echo(format_checks(report.checks))
        missed = sum(not c["passed"] for c in report.checks)
        typer.echo(f"{len(report.checks) - missed} of {len(report.checks)} checks hold")



def _rl_model_option(values: list[str] | None) -> dict[str, str]:
    """Parse ``--rl-model POLICY=DIR`` (repeatable); exit 2 naming the option."""
    out: dict[str, str] = {}
    for text in values or []:
        policy, sep, directory = text.partition("=")
        if not sep or policy not in ("ppo", "dqn") or not directory:
            fail(f"--rl-model: expected POLICY=DIR with POLICY ppo or dqn, got {text!r}")
        if policy in out:
            fail(f"--rl-model: {policy} given twice")
        out[policy] = directory
    return out


def _check_rl_worlds(suite, rl_models: dict[str, str], allow: bool) -> list[str]:
    """Apply the world-mismatch rule to each PPO/DQN bundle the suite flies."""
    from types import SimpleNamespace

    from gdbn.inference.evaluation import EvaluationError

    if not rl_models and not {"ppo", "dqn"} & set(suite.policies):
        return []
    from gdbn.inference.rl.suite import resolve_rl_bundles

    try:
        bundles = resolve_rl_bundles(suite, rl_models)
    except EvaluationError as exc:
        fail(str(exc))
    warnings = []
    for policy, bundle in bundles.items():
        # the shape of a world model's training record that check_model_world reads
        trained = SimpleNamespace(
            training_={"dataset_config": {"world": bundle["training"].get("world")}})
        warnings += check_model_world(trained, _suite_flown(suite), allow, what="suite")
    return warnings


def _check_suite_world(suite, model: Path, allow: bool) -> list[str]:
    """Compare the model's training world with every scenario the suite flies bai on."""
    from gdbn.bundle import BundleError
    from gdbn.models.world import WorldModel

    try:
        world_model = WorldModel.load(model)
    except BundleError as exc:
        fail(f"--model: {exc}")
    return check_model_world(world_model, _suite_flown(suite), allow, what="suite")


def _suite_flown(suite) -> list:
    """Return what a suite flies as check_model_world reads it: (label, World or Scenario)."""
    from gdbn.datasets.scenario import ScenarioError, load_scenario
    from gdbn.datasets.world import PAPER_WORLD

    flown = []
    for point in suite.points:
        if point.files is None:
            # the suite's generator points draw from the paper's world
            flown.append((f"point {point.name}", PAPER_WORLD))
            continue
        for name in point.files:
            try:
                scenario = load_scenario(Path(suite.base_dir) / name)
            except ScenarioError:
                continue  # the evaluation reports the bad file itself
            flown.append((f"point {point.name}, {name}", scenario))
    return flown


def _write_world_warnings(out: Path, warnings: list[str]) -> None:
    """Record the differences an --allow-world-mismatch evaluation flew through."""
    import json

    from gdbn.datasets.scenario import atomic_write_text

    document = {"allow_world_mismatch": True, "warnings": warnings}
    atomic_write_text(out / "world_mismatch.json", json.dumps(document, indent=2) + "\n")
