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
        str, typer.Option(help="Built-in suite (paper, smoke, worlds) or a suite .toml file.")
    ],
    out: Annotated[Path, typer.Option(help="Output directory (rerun to resume).")],
    model: Annotated[
        list[str] | None,
        typer.Option(help="World-model bundle flying bai: DIR for every point, or POINT=DIR "
                          "for one point (repeatable; over the suite's [models] table)."),
    ] = None,
    workers: Annotated[int | None, WORKERS_OPTION] = None,
    scheduler: Annotated[str | None, SCHEDULER_OPTION] = None,
    progress: Annotated[bool | None, PROGRESS_OPTION] = None,
    allow_world_mismatch: Annotated[bool, ALLOW_MISMATCH_OPTION] = False,
    rl_model: Annotated[
        list[str] | None,
        typer.Option("--rl-model", help="[POINT:]POLICY=DIR: the `gdbn rl train` bundle "
                                        "flying ppo or dqn (at POINT only; repeatable; over "
                                        "the suite's [rl] and [rl_points] tables)."),
    ] = None,
) -> None:
    """Fly an evaluation suite (expert, bai, Q-learning, PPO, DQN); write results, summary, figures.

    Before any flight, what each point flies with bai (its world file's
    missions, the paper's world for a generator point without one, or its
    scenario files) is compared with the world that point's model was
    trained in (``--model POINT=DIR``, the suite's ``[models]``, else
    ``--model DIR``); a difference in the channel or the jammer model exits 2
    naming the point and each field, unless ``--allow-world-mismatch``: then
    the flights run and OUT/world_mismatch.json lists the differences. The
    same holds for the world each PPO/DQN bundle was trained in; a suite that
    flies ppo or dqn without a bundle (``--rl-model ppo=DIR``, ``[rl] ppo =
    "DIR"`` or ``[rl_points.POINT]``) exits 2.
    """
    check_job_options(workers, scheduler, out)

    from gdbn.inference.evaluation import EvaluationError, format_checks, load_suite

    try:
        loaded = load_suite(suite)
    except EvaluationError as exc:
        message = str(exc)
        fail(message if exc.source else f"--suite: {message.removeprefix('suite: ')}")
    plain, per_point = _model_option(model, loaded)
    rl_models = _rl_model_option(rl_model)
    warnings = _check_suite_worlds(loaded, plain, per_point, allow_world_mismatch)
    warnings += _check_rl_worlds(loaded, rl_models, allow_world_mismatch)

    from gdbn.inference.evaluation import evaluate as run_evaluation

    with batch_job_errors(out, scheduler):
        try:
            report = run_evaluation(loaded, out, model_dir=plain, workers=workers,
                                    scheduler=scheduler, progress=progress,
                                    rl_models=rl_models, point_models=per_point)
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
    """Parse ``--rl-model [POINT:]POLICY=DIR`` (repeatable); exit 2 naming the option.

    Returns ``{"ppo": DIR, "POINT:dqn": DIR, ...}``: a ``POINT:`` key flies
    that point only (:func:`gdbn.inference.evaluation_models.resolve_rl`).
    """
    out: dict[str, str] = {}
    for text in values or []:
        key, sep, directory = text.partition("=")
        point, colon, policy = key.rpartition(":")
        if not sep or policy not in ("ppo", "dqn") or not directory or (colon and not point):
            fail(f"--rl-model: expected POLICY=DIR or POINT:POLICY=DIR with POLICY ppo or "
                 f"dqn, got {text!r}")
        if key in out:
            fail(f"--rl-model: {key} given twice")
        out[key] = directory
    return out


def _model_option(values: list[str] | None, suite) -> tuple[Path | None, dict[str, Path]]:
    """Parse ``--model DIR`` / ``--model POINT=DIR`` (repeatable); exit 2 naming the option.

    A value is per point when the text before its first ``=`` names a point
    of the suite (a directory whose name holds ``=`` stays a directory).
    """
    names = {p.name for p in suite.points}
    plain: Path | None = None
    per_point: dict[str, Path] = {}
    for text in values or []:
        point, sep, directory = text.partition("=")
        if sep and point in names:
            if point in per_point:
                fail(f"--model: point {point!r} given twice")
            per_point[point] = path = Path(directory)
        elif sep and point and not Path(text).exists() and "/" not in point:
            fail(f"--model: POINT=DIR names unknown point {point!r}; expected one of "
                 f"{sorted(names)}")
        else:
            if plain is not None:
                fail(f"--model: one DIR for every point, got {str(plain)!r} and {text!r} "
                     "(use POINT=DIR for one point)")
            plain = path = Path(text)
        if not path.is_dir():
            fail(f"--model: expected a model bundle directory, got {str(path)!r}")
    return plain, per_point


def _check_suite_worlds(suite, plain: Path | None, per_point: dict[str, Path],
                        allow: bool) -> list[str]:
    """Compare each point's model's training world with what the point flies with bai."""
    from gdbn.inference.evaluation import EvaluationError
    from gdbn.inference.evaluation_models import resolve_models, world_model

    try:
        models = resolve_models(suite, plain, per_point)
    except EvaluationError as exc:
        fail(str(exc))
    warnings = []
    for point in suite.points:
        model = models[point.name]
        if model is None or "bai" not in suite.flown_policies(point):
            continue
        warnings += check_model_world(world_model(str(model.dir)), _point_flown(suite, point),
                                      allow, what="suite")
    return warnings


def _check_rl_worlds(suite, rl_models: dict[str, str], allow: bool) -> list[str]:
    """Apply the world-mismatch rule to each PPO/DQN bundle, at each point it flies."""
    from types import SimpleNamespace

    from gdbn.inference.evaluation import EvaluationError
    from gdbn.inference.evaluation_models import resolve_rl

    try:
        wide, per_point = resolve_rl(suite, rl_models)
    except EvaluationError as exc:
        fail(str(exc))
    warnings = []
    for point in suite.points:
        for policy in ("ppo", "dqn"):
            if policy not in suite.flown_policies(point):
                continue
            bundle = per_point.get(point.name, {}).get(policy) or wide[policy]
            # the shape of a world model's training record that check_model_world reads
            trained = SimpleNamespace(
                training_={"dataset_config": {"world": bundle["training"].get("world")}})
            warnings += check_model_world(trained, _point_flown(suite, point), allow,
                                          what="suite")
    return warnings


def _point_flown(suite, point) -> list:
    """Return what a point flies as check_model_world reads it: (label, World or Scenario)."""
    from gdbn.datasets.scenario import ScenarioError, load_scenario
    from gdbn.datasets.world import PAPER_WORLD, load_world

    if point.files is None:
        world = suite.world_path(point)
        # a generator point without a world file draws from the paper's world
        return [(f"point {point.name}", PAPER_WORLD if world is None else load_world(world))]
    flown = []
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
