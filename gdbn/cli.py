"""The ``gdbn`` command line: the one face of the toolkit that sees every layer.

Commands import their heavy dependencies (torch, pyro, pyarrow) inside the
command body, so that ``gdbn scenario check`` rejects a bad file before torch
is loaded. Every user error exits with code 2 and one message naming the
field or option; nothing half-written is left on disk.
"""

from __future__ import annotations

import contextlib
import json
import math
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated

import typer

app = typer.Typer(
    name="gdbn",
    help="Bayesian active inference with Generalized Dynamic Bayesian Networks.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    # Help texts are plain text, never rich markup: markup would eat "[dask]".
    rich_markup_mode=None,
)
scenario_app = typer.Typer(
    help="Create and validate scenario files.", no_args_is_help=True, rich_markup_mode=None
)
app.add_typer(scenario_app, name="scenario")

EXIT_USAGE = 2
# The scenario schema's and the dataset's seed range.
MAX_SEED = 2**63 - 1
# Flights seed NumPy's legacy 32-bit generator (through pyro) with seed + plan count.
MAX_FLIGHT_SEED = 2**31 - 1
# Shared by the batch jobs; unset, a bar is drawn only when stderr is a terminal.
PROGRESS_OPTION = typer.Option(
    "--progress/--no-progress", help="Progress bar on stderr (default: on a terminal)."
)


def fail(message: str) -> None:
    """Print ``message`` to stderr and exit with code 2 (bad input)."""
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(EXIT_USAGE)


def _check_seed(seed: int, high: int = MAX_SEED) -> None:
    if not 0 <= seed <= high:
        fail(f"--seed: expected an integer in [0, {high}], got {seed}")


def _check_out_file(out: Path, suffixes: tuple[str, ...], option: str = "--out") -> None:
    if out.suffix.lower() not in suffixes:
        fail(f"{option}: expected a file ending in {' or '.join(suffixes)}, got {str(out)!r}")
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.is_dir():
        fail(f"{option}: directory {str(parent)!r} does not exist")
    if out.is_dir():
        fail(f"{option}: {str(out)!r} is a directory, expected a file")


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


def _check_job_options(workers: int | None, scheduler: str | None, out: Path) -> None:
    """Check the options every batch job shares (generate, evaluate)."""
    if workers is not None and workers < 1:
        fail(f"--workers: expected an integer >= 1, got {workers}")
    if workers is not None and scheduler is not None:
        fail("--workers and --scheduler: give one or the other, not both")
    if out.exists() and not out.is_dir():
        fail(f"--out: {str(out)!r} exists and is not a directory")


@contextlib.contextmanager
def _batch_job_errors(out: Path, scheduler: str | None) -> Iterator[None]:
    """Map the failures every batch job shares (generate, evaluate) to messages and exit codes.

    A missing Dask, an unreachable scheduler or an unwritable ``--out`` exit 2;
    a task whose worker kept dying exits 1 (the input was fine).
    """
    from gdbn.executors import TaskFailed

    try:
        yield
    except ImportError as exc:
        fail(f"--scheduler: {exc}")
    except ConnectionError as exc:
        # the executor's message already names the address
        fail(f"--scheduler: {exc}")
    except TaskFailed as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(1) from None
    except OSError as exc:
        fail(f"--out: cannot write to {str(out)!r}: {exc.strerror or exc}")


@contextlib.contextmanager
def _stage_progress(progress: bool | None, stages: int) -> Iterator:
    """Yield a ``say(message)`` callback announcing each of ``stages`` stages, on stderr.

    With a bar (``progress``, or None and stderr a terminal) each message
    closes the stage before it; without one each message is printed.
    """
    if progress is None:
        progress = sys.stderr.isatty()
    if not progress:
        yield lambda message: typer.echo(f"  {message}", err=True)
        return
    from tqdm.auto import tqdm

    with tqdm(total=stages, desc="train", unit="stage", file=sys.stderr) as bar:
        def say(message: str) -> None:
            if bar.postfix:  # a stage was running: it is done
                bar.update(1)
            bar.set_postfix_str(message)

        yield say
        bar.update(stages - bar.n)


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
    progress: Annotated[bool | None, PROGRESS_OPTION] = None,
) -> None:
    """Generate demonstration datasets D0/D1 (both hypotheses per mission)."""
    if missions < 1:
        fail(f"--missions: expected an integer >= 1, got {missions}")
    if not 1 <= regions <= 200:
        fail(f"--regions: expected an integer in [1, 200], got {regions}")
    if not 0 <= jammers <= 50:
        fail(f"--jammers: expected an integer in [0, 50], got {jammers}")
    _check_seed(seed)
    if shard_size < 1:
        fail(f"--shard-size: expected an integer >= 1, got {shard_size}")
    _check_job_options(workers, scheduler, out)

    from gdbn.datasets.generate import DatasetError, generate_dataset
    from gdbn.datasets.storage import DatasetWriteError, load_dataset

    with _batch_job_errors(out, scheduler):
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
            )
        except (DatasetError, ValueError, DatasetWriteError) as exc:
            fail(str(exc))
    summary = load_dataset(path).summary()
    typer.echo(json.dumps(summary, indent=2))


@app.command("train")
def train(
    data: Annotated[Path, typer.Option(help="Dataset directory written by `gdbn generate`.")],
    out: Annotated[Path, typer.Option(help="Model bundle directory to write.")],
    seed: Annotated[int, typer.Option(help="Seed of every dictionary (>= 0).")] = 0,
    progress: Annotated[bool | None, PROGRESS_OPTION] = None,
) -> None:
    """Fit the world model (Dictionaries 1-3) and write a model bundle."""
    _check_seed(seed)
    if not data.is_dir():
        fail(f"--data: {str(data)!r} is not a dataset directory")
    if out.exists() and not out.is_dir():
        fail(f"--out: {str(out)!r} exists and is not a directory")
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

    from gdbn.bundle import BundleError
    from gdbn.models.world import DICTIONARIES, WorldModel

    t0 = time.perf_counter()
    try:
        with _stage_progress(progress, len(DICTIONARIES) + 1) as say:
            model = WorldModel.fit(data, random_state=seed, progress=say)
            say("writing the model bundle")
            path = model.save(out)
    except DatasetError as exc:
        fail(f"--data: {exc}")
    except BundleError as exc:
        fail(f"--out: {exc}")
    except ValueError as exc:  # a dataset too small for a dictionary (no evasive leg, ...)
        fail(f"--data: {exc}")
    except OSError as exc:
        fail(f"--out: cannot write {str(out)!r}: {exc.strerror or exc}")
    typer.echo(
        json.dumps(
            {"model": str(path), "seconds": round(time.perf_counter() - t0, 2),
             "fit_seconds": model.training_["fit_seconds"]},
            indent=2,
        )
    )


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


POLICIES = ("bai", "expert", "unaware", "qlearning", "qlearning_insitu")


@app.command("fly")
def fly(
    scenario: Annotated[Path, typer.Option(help="Scenario file (.json or .toml).")],
    out: Annotated[Path, typer.Option(help="Run record to write (.json).")],
    policy: Annotated[str, typer.Option(help=f"One of {', '.join(POLICIES)}.")] = "expert",
    plot: Annotated[Path | None, typer.Option(help="Fig. 3-style plot (.png).")] = None,
    seed: Annotated[int, typer.Option(help="Seed of stochastic policies (>= 0).")] = 0,
    model: Annotated[
        Path | None, typer.Option(help="World-model bundle (required for --policy bai).")
    ] = None,
) -> None:
    """Fly one mission with a policy and write its run record (schema 1)."""
    from gdbn.datasets.scenario import ScenarioError, load_scenario

    if policy not in POLICIES:
        fail(f"--policy: expected one of {', '.join(POLICIES)}, got {policy!r}")
    _check_seed(seed, MAX_FLIGHT_SEED)
    _check_out_file(out, (".json",))
    if plot is not None:
        _check_out_file(plot, (".png",), "--plot")
    if policy == "bai" and model is None:
        fail("--model: required with --policy bai (a bundle written by `gdbn train`)")
    if policy == "bai" and not model.is_dir():
        fail(f"--model: {str(model)!r} is not a model bundle directory")
    try:
        sc = load_scenario(scenario)
    except ScenarioError as exc:
        typer.echo(str(exc), err=True)
        raise typer.Exit(EXIT_USAGE) from None
    if policy == "bai":
        from gdbn.bundle import BundleError
        from gdbn.inference.agent import ActiveInferenceAgent
        from gdbn.models.world import WorldModel

        try:
            world = WorldModel.load(model)
        except BundleError as exc:
            fail(f"--model: {exc}")
        except RecursionError:
            fail(f"--model: manifest.json in {str(model)!r} is nested too deep")
        record = ActiveInferenceAgent(world, seed=seed).fly(sc)
    elif policy in ("qlearning", "qlearning_insitu"):
        from gdbn.inference.qlearning import fly_qlearning

        # trained on the jammer prior, or by rehearsing the mission among its jammers
        training = "in_situ" if policy == "qlearning_insitu" else "prior"
        record = fly_qlearning(sc, random_state=seed, training=training)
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


def _strict_json(value):
    """Replace every non-finite float in ``value`` by None, so it prints as strict JSON."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _strict_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_strict_json(v) for v in value]
    return value


@app.command("diagnose")
def diagnose(
    run: Annotated[Path, typer.Argument(help="Run record (.json) of a bai flight.")],
    plot: Annotated[
        Path | None,
        typer.Option(help="Pair plot name (.png); jammer k goes to <stem>_jammer<k>.png."),
    ] = None,
) -> None:
    """Summarise a run's jammer posterior (weighted ESS, Pareto k) and write its pair plots.

    Prints strict JSON, one object per jammer tracker. A number that is not
    finite prints as null: ``pareto_k`` is null when k-hat is -inf (the
    largest weights are equal, e.g. a resampled set: reliable), +inf (one
    weight dominates) or undefined (fewer than 25 finite weights), and
    ``pareto_k_status`` says which ("bounded", "dominated",
    "too_few_weights"; "ok" for a finite k-hat). One small pair plot per
    tracker is written beside ``--plot`` (default: beside RUN); their names
    go to stderr, so stdout is the JSON document alone.
    """
    from gdbn.inference.diagnostics import (
        pair_plot_path,
        posterior_summary,
        write_pair_plots,
    )
    from gdbn.inference.records import RunRecord, RunRecordError

    if plot is not None:
        _check_out_file(plot, (".png",), "--plot")
    try:
        record = RunRecord.load(run)
        n_trackers = len(record.posterior_trackers())
    except RunRecordError as exc:
        fail(f"RUN: {exc}")
    if plot is None:
        # RUN is a readable file here, so it has a name
        plot = run.with_name(run.stem + "_pair.png")
        _check_out_file(plot, (".png",), "--plot")
    for k in range(n_trackers):
        if pair_plot_path(plot, k).is_dir():
            fail(f"--plot: {str(pair_plot_path(plot, k))!r} is a directory, expected a file")
    try:
        summary = posterior_summary(record)
    except ValueError as exc:
        fail(f"RUN: {exc}")
    typer.echo(json.dumps(_strict_json(summary), indent=2, allow_nan=False))
    try:
        written = write_pair_plots(record, plot)
    except OSError as exc:
        fail(f"--plot: cannot write {str(plot)!r}: {exc.strerror or exc}")
    for path in written:
        # on stderr: stdout is the JSON document alone, for `| jq` and json.loads
        typer.echo(f"wrote {path}", err=True)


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
    _check_job_options(workers, scheduler, out)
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

    with _batch_job_errors(out, scheduler):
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
    _check_seed(seed, MAX_FLIGHT_SEED)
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
    """Print the demo's per-policy metrics and the agent's jammer estimates (JSON lines).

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
    errors = [
        min(
            ((e.position[0] - j.position[0]) ** 2 + (e.position[1] - j.position[1]) ** 2) ** 0.5
            for e in runs["bai"].jammer_estimates
        )
        for j in sc.jammers
        if runs["bai"].jammer_estimates
    ]
    typer.echo(
        f"jammer estimates: {len(runs['bai'].jammer_estimates)} of {len(sc.jammers)} jammers, "
        f"distance of each true jammer to its nearest estimate (m): "
        f"{[round(e, 1) for e in errors]}"
    )


def main() -> None:
    """Console-script entry point."""
    app(prog_name="gdbn")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
