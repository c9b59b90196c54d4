"""``gdbn rl train``: train the PPO/DQN baselines on missions drawn from the world's prior."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated

import typer

from gdbn.cli._common import PROGRESS_OPTION, app, check_seed, fail

rl_app = typer.Typer(
    help="Deep-RL baselines (PPO, DQN; the [rl] extra).", no_args_is_help=True,
    rich_markup_mode=None,
)
app.add_typer(rl_app, name="rl")

ALGOS = ("ppo", "dqn")


def _check_out(out: Path) -> None:
    if out.exists() and not out.is_dir():
        fail(f"--out: {str(out)!r} exists and is not a directory")
    if out.is_dir() and any(out.iterdir()) and not (
        (out / "manifest.json").exists() or (out / "checkpoints").is_dir()
    ):
        fail(f"--out: {str(out)!r} is a non-empty directory that is not an RL training run")


@rl_app.command("train")
def train(
    out: Annotated[Path, typer.Option(help="Run directory: bundle and checkpoints.")],
    algo: Annotated[str, typer.Option(help="ppo or dqn.")] = "ppo",
    timesteps: Annotated[int, typer.Option(help="Budget in heading decisions (>= 1).")] = 500_000,
    seed: Annotated[int, typer.Option(help="Seed of networks, exploration, missions.")] = 0,
    regions: Annotated[int, typer.Option(help="Targets N per training mission.")] = 10,
    jammers: Annotated[int, typer.Option(help="Jammers J per training mission.")] = 3,
    checkpoint_every: Annotated[
        int, typer.Option(help="Write a checkpoint every this many timesteps.")
    ] = 10_000,
    progress: Annotated[bool | None, PROGRESS_OPTION] = None,
) -> None:
    """Train a PPO or DQN policy (or resume the run in --out) and write its bundle.

    Every episode is a fresh mission from random_scenario (new targets and
    jammers). Rerun with the same --out to continue from the last checkpoint
    (optimizer state and DQN replay buffer included); a larger --timesteps
    extends a finished run. Weights are safetensors beside manifest.json.
    A timestep is one heading decision; PPO trains whole rollouts of 1024
    decisions, so its budget rounds up to one.
    """
    # TODO(issue 15): `--world FILE` (missions from a world file's prior) once the world
    # loader of datasets/world.py lands; today missions come from random_scenario.
    if algo not in ALGOS:
        fail(f"--algo: expected one of {', '.join(ALGOS)}, got {algo!r}")
    if timesteps < 1:
        fail(f"--timesteps: expected an integer >= 1, got {timesteps}")
    if checkpoint_every < 1:
        fail(f"--checkpoint-every: expected an integer >= 1, got {checkpoint_every}")
    check_seed(seed, 2**31 - 1)  # SB3 seeds torch, numpy and the env with it
    if not 1 <= regions <= 200:
        fail(f"--regions: expected an integer in [1, 200], got {regions}")
    if not 0 <= jammers <= 50:
        fail(f"--jammers: expected an integer in [0, 50], got {jammers}")
    _check_out(out)
    try:
        from gdbn.inference.rl.bundle import RlBundleError
        from gdbn.inference.rl.training import train_policy
    except ImportError as exc:
        fail(f"--algo: {exc}; the RL baselines need the [rl] extra (pip install 'gdbn[rl]')")
    if progress is None:
        progress = sys.stderr.isatty()
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=timesteps, desc=f"rl {algo}", unit="step", file=sys.stderr)

    def report(done: int, total: int) -> None:
        bar.update(done - bar.n)

    try:
        result = train_policy(
            algo, out, timesteps=timesteps, seed=seed, regions=regions, jammers=jammers,
            checkpoint_every=checkpoint_every, progress=report if bar is not None else None,
        )
    except RlBundleError as exc:
        fail(f"--out: {exc}")
    except OSError as exc:
        fail(f"--out: cannot write {str(out)!r}: {exc.strerror or exc}")
    finally:
        if bar is not None:
            bar.close()
    curve = result["curve"]
    tail = curve["objective"][-20:]
    typer.echo(json.dumps({
        "model": str(out), "algo": algo, "timesteps": result["timesteps"],
        "resumed_from": result["resumed_from"], "wall_time_s": result["wall_time_s"],
        "episodes": len(curve["timestep"]),
        "last_episodes_objective_mean": sum(tail) / len(tail) if tail else None,
        "last_episodes_complete_rate": (
            sum(curve["complete"][-20:]) / len(tail) if tail else None
        ),
    }, indent=2))
