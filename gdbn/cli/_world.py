"""What the commands that read or check a world share: ``--world`` files and the mismatch rule.

``gdbn generate`` and ``gdbn scenario random`` read a world file; ``gdbn fly``
and ``gdbn evaluate`` refuse a scenario whose world differs from the one a
model was trained in, unless ``--allow-world-mismatch`` (see
``docs/design.md``, "Worlds"). Both exit 2 naming the field.
"""

from __future__ import annotations

from pathlib import Path

import typer

from gdbn.cli._common import fail

__all__ = ["ALLOW_MISMATCH_OPTION", "WORLD_OPTION", "check_model_world", "load_world_option"]

WORLD_OPTION = typer.Option(
    "--world", help="World file (.toml or .json; default: the paper's world)."
)
ALLOW_MISMATCH_OPTION = typer.Option(
    "--allow-world-mismatch",
    help="Fly a scenario whose world differs from the model's; the run records a warning.",
)


def load_world_option(path: Path | None, option: str = "--world"):
    """Load the world file of ``--world`` (None: None, the paper's world); exit 2 if it is bad.

    The message names the option and lists every problem of the file with its
    field path.
    """
    if path is None:
        return None
    from gdbn.datasets.world import WorldError, load_world

    try:
        return load_world(path)
    except WorldError as exc:
        fail(f"{option}: {exc}")


def check_model_world(model, flown: list, allow: bool, what: str = "scenario") -> list[str]:
    """Compare a model's training world with what it is about to fly; exit 2 on a mismatch.

    Parameters
    ----------
    model : WorldModel
        Its ``training_["dataset_config"]`` may record a ``world`` (none: the
        paper's world).
    flown : list of Scenario or (label, Scenario or World)
        What will be flown; a label names it in the message.
    allow : bool
        ``--allow-world-mismatch``: warn instead of exiting.

    Returns
    -------
    list of str
        One warning per difference (empty when the worlds agree), each
        ``"world mismatch: FIELD: trained OLD, scenario NEW"``.
    """
    from gdbn.datasets.world import WorldError
    from gdbn.datasets.world_check import format_differences, world_differences

    training = model.training_ if isinstance(model.training_, dict) else {}
    config = training.get("dataset_config") or {}
    recorded = config.get("world") if isinstance(config, dict) else None
    warnings, blocks = [], []
    for item in flown:
        label, target = item if isinstance(item, tuple) else (None, item)
        try:
            diffs = world_differences(recorded, target)
        except WorldError as exc:
            fail(f"--model: {exc}")
        if not diffs:
            continue
        where = f" ({label})" if label else ""
        warnings += [f"world mismatch{where}: {f}: trained {o!r}, {what} {n!r}"
                     for f, o, n in diffs]
        blocks.append(f"{label or what}:\n{format_differences(diffs, what)}")
    if blocks and not allow:
        fail(
            f"--model: the {what} differs from the world the model was trained in "
            "(pass --allow-world-mismatch to fly anyway):\n" + "\n".join(blocks)
        )
    for line in warnings:
        typer.echo(f"warning: {line}", err=True)
    return warnings
