"""``gdbn scenario random`` and ``gdbn scenario check``: write and validate scenario files."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from gdbn.cli._common import (
    EXIT_USAGE,
    check_out_file,
    fail,
    scenario_app,
)
from gdbn.cli._world import WORLD_OPTION, load_world_option


@scenario_app.command("random")
def scenario_random(
    regions: Annotated[
        int | None, typer.Option(help="Number of target regions N (1-200; default: the world's).")
    ] = None,
    jammers: Annotated[
        int | None, typer.Option(help="Number of jammers J (0-50; default: the world's).")
    ] = None,
    seed: Annotated[int, typer.Option(help="Seed (>= 0).")] = 0,
    out: Annotated[Path, typer.Option(help="Output file (.json or .toml).")] = Path(
        "scenario.json"
    ),
    world: Annotated[Path | None, WORLD_OPTION] = None,
) -> None:
    """Write a random scenario of a world (default: the paper's setup, Section IV-A)."""
    from gdbn.datasets.generator import scenario_from_world
    from gdbn.datasets.scenario import ScenarioError, save_scenario
    from gdbn.datasets.world import PAPER_WORLD

    check_out_file(out, (".json", ".toml"))
    loaded = load_world_option(world) or PAPER_WORLD
    try:
        scenario = scenario_from_world(loaded, regions, jammers, seed)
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

