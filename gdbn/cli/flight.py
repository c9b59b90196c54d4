"""``gdbn fly`` and ``gdbn diagnose``: fly one mission, and read its jammer posterior."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from gdbn.cli._common import (
    EXIT_USAGE,
    MAX_FLIGHT_SEED,
    app,
    check_out_file,
    check_seed,
    fail,
    strict_json,
)
from gdbn.cli._world import ALLOW_MISMATCH_OPTION, check_model_world

POLICIES = ("bai", "expert", "unaware", "qlearning", "qlearning_insitu", "ppo", "dqn")


@app.command("fly")
def fly(
    scenario: Annotated[Path, typer.Option(help="Scenario file (.json or .toml).")],
    out: Annotated[Path, typer.Option(help="Run record to write (.json).")],
    policy: Annotated[str, typer.Option(help=f"One of {', '.join(POLICIES)}.")] = "expert",
    plot: Annotated[Path | None, typer.Option(help="Fig. 3-style plot (.png).")] = None,
    seed: Annotated[int, typer.Option(help="Seed of stochastic policies (>= 0).")] = 0,
    model: Annotated[
        Path | None,
        typer.Option(help="World-model bundle (--policy bai) or RL bundle (--policy ppo|dqn)."),
    ] = None,
    allow_world_mismatch: Annotated[bool, ALLOW_MISMATCH_OPTION] = False,
) -> None:
    """Fly one mission with a policy and write its run record (schema 1).

    With ``--policy bai``, ``ppo`` or ``dqn`` a scenario whose channel or jammer model differs
    from the world the model was trained in is refused (exit 2, every
    differing field named with its trained and scenario values);
    ``--allow-world-mismatch`` flies it anyway and the run record carries the
    differences in ``extra["warnings"]``.
    """
    from gdbn.datasets.scenario import ScenarioError, load_scenario

    if policy not in POLICIES:
        fail(f"--policy: expected one of {', '.join(POLICIES)}, got {policy!r}")
    check_seed(seed, MAX_FLIGHT_SEED)
    check_out_file(out, (".json",))
    if plot is not None:
        check_out_file(plot, (".png",), "--plot")
    if policy == "bai" and model is None:
        fail("--model: required with --policy bai (a bundle written by `gdbn train`)")
    if policy == "bai" and not model.is_dir():
        fail(f"--model: {str(model)!r} is not a model bundle directory")
    if policy in ("ppo", "dqn") and model is None:
        fail(f"--model: required with --policy {policy} (a bundle written by `gdbn rl train`)")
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
        warnings = check_model_world(world, [sc], allow_world_mismatch)
        record = ActiveInferenceAgent(world, seed=seed).fly(sc)
        if warnings:
            record.extra["warnings"] = warnings
    elif policy in ("qlearning", "qlearning_insitu"):
        from gdbn.inference.qlearning import fly_qlearning

        # trained on the jammer prior, or by rehearsing the mission among its jammers
        training = "in_situ" if policy == "qlearning_insitu" else "prior"
        record = fly_qlearning(sc, random_state=seed, training=training)
    elif policy in ("ppo", "dqn"):
        record = _fly_rl(sc, model, policy, allow_world_mismatch)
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



def _fly_rl(sc, model: Path, policy: str, allow_world_mismatch: bool = False):
    """Fly a trained PPO/DQN bundle; a bad --model or a world mismatch exits 2 naming the field."""
    try:
        from gdbn.inference.rl.bundle import RlBundleError
        from gdbn.inference.rl.flight import RlPolicy
    except ImportError as exc:
        fail(f"--policy: {exc}")
    try:
        loaded = RlPolicy.load(model, policy)
        warnings = check_model_world(loaded, [sc], allow_world_mismatch)
        record = loaded.fly(sc)
        if warnings:
            record.extra["warnings"] = warnings
        return record
    except RlBundleError as exc:
        fail(f"--model: {exc}")
    except ValueError as exc:  # more targets than the policy's observation holds
        fail(f"--scenario: {exc}")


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
        check_out_file(plot, (".png",), "--plot")
    try:
        record = RunRecord.load(run)
        n_trackers = len(record.posterior_trackers())
    except RunRecordError as exc:
        fail(f"RUN: {exc}")
    if plot is None:
        # RUN is a readable file here, so it has a name
        plot = run.with_name(run.stem + "_pair.png")
        check_out_file(plot, (".png",), "--plot")
    for k in range(n_trackers):
        if pair_plot_path(plot, k).is_dir():
            fail(f"--plot: {str(pair_plot_path(plot, k))!r} is a directory, expected a file")
    try:
        summary = posterior_summary(record)
    except ValueError as exc:
        fail(f"RUN: {exc}")
    typer.echo(json.dumps(strict_json(summary), indent=2, allow_nan=False))
    try:
        written = write_pair_plots(record, plot)
    except OSError as exc:
        fail(f"--plot: cannot write {str(plot)!r}: {exc.strerror or exc}")
    for path in written:
        # on stderr: stdout is the JSON document alone, for `| jq` and json.loads
        typer.echo(f"wrote {path}", err=True)

