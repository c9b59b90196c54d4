"""The ``gdbn`` command line: the one face of the toolkit that sees every layer.

Each submodule owns one job's commands and registers them on the shared
Typer app of :mod:`gdbn.cli._common`; importing this package registers them
all, in the order ``gdbn --help`` lists them. See docs/design.md, "Architecture".
"""

from __future__ import annotations

import importlib

from gdbn.cli._common import EXIT_USAGE, MAX_FLIGHT_SEED, MAX_SEED, app

# Each module registers its commands on `app` when imported, in the order
# `gdbn --help` lists them.
COMMAND_MODULES = ("scenario", "data", "training", "flight", "evaluation", "demo", "rl")
for _module in COMMAND_MODULES:
    importlib.import_module(f"gdbn.cli.{_module}")

from gdbn.cli.flight import POLICIES  # noqa: E402  (after the commands are registered)

__all__ = ["EXIT_USAGE", "MAX_FLIGHT_SEED", "MAX_SEED", "POLICIES", "app", "main"]


def main() -> None:
    """Console-script entry point."""
    app(prog_name="gdbn")
