"""What every ``gdbn`` command shares: the Typer app, the exit codes, the option checks.

Commands live in the sibling modules, one per job (scenario files, data,
training, flights, evaluation, the demo); each imports its heavy dependencies
(torch, pyro, pyarrow) inside the command body, so that a bad input is refused
before torch is loaded. Every user error exits with code 2 and one message
naming the field or option; nothing half-written is left on disk.
"""

from __future__ import annotations

import contextlib
import math
import sys
from collections.abc import Iterator
from pathlib import Path

import typer

__all__ = [
    "EXIT_USAGE", "MAX_FLIGHT_SEED", "MAX_SEED", "PROGRESS_OPTION", "SCHEDULER_OPTION",
    "WORKERS_OPTION", "app", "batch_job_errors",
    "check_job_options", "check_out_file", "check_seed", "fail", "scenario_app",
    "stage_progress", "strict_json",
]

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
# Shared by the batch jobs that fan out (generate, train, evaluate).
WORKERS_OPTION = typer.Option(help="Worker processes (default: all cores; 1 = inline).")
SCHEDULER_OPTION = typer.Option(help="Dask scheduler address (needs the [dask] extra).")


def fail(message: str) -> None:
    """Print ``message`` to stderr and exit with code 2 (bad input)."""
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(EXIT_USAGE)


def check_seed(seed: int, high: int = MAX_SEED) -> None:
    if not 0 <= seed <= high:
        fail(f"--seed: expected an integer in [0, {high}], got {seed}")


def check_out_file(out: Path, suffixes: tuple[str, ...], option: str = "--out") -> None:
    if out.suffix.lower() not in suffixes:
        fail(f"{option}: expected a file ending in {' or '.join(suffixes)}, got {str(out)!r}")
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.is_dir():
        fail(f"{option}: directory {str(parent)!r} does not exist")
    if out.is_dir():
        fail(f"{option}: {str(out)!r} is a directory, expected a file")


def check_job_options(workers: int | None, scheduler: str | None, out: Path) -> None:
    """Check the options every batch job shares (generate, evaluate)."""
    if workers is not None and workers < 1:
        fail(f"--workers: expected an integer >= 1, got {workers}")
    if workers is not None and scheduler is not None:
        fail("--workers and --scheduler: give one or the other, not both")
    if out.exists() and not out.is_dir():
        fail(f"--out: {str(out)!r} exists and is not a directory")


@contextlib.contextmanager
def batch_job_errors(out: Path, scheduler: str | None) -> Iterator[None]:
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
def stage_progress(progress: bool | None, stages: int) -> Iterator:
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


def strict_json(value):
    """Replace every non-finite float in ``value`` by None, so it prints as strict JSON."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: strict_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [strict_json(v) for v in value]
    return value


