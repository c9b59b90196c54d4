"""``gdbn rl train``: train the PPO/DQN baselines on missions drawn from the world's prior."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated

import typer

from gdbn.cli._common import PROGRESS_OPTION, app, check_seed, fail
from gdbn.cli._world import WORLD_OPTION, load_world_option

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


def _count_option(option: str, text: str | None, default: int, lo: int, hi: int):
    """Parse ``N`` or ``LO-HI`` (a range drawn per mission); exit 2 naming the option."""
    if text is None:
        return default
    parts = text.split("-")
    try:
        values = [int(p) for p in parts]
    except ValueError:
        values = []
    if len(values) not in (1, 2) or not all(lo <= v <= hi for v in values) or (
        len(values) == 2 and values[0] > values[1]
    ):
        fail(f"{option}: expected an integer in [{lo}, {hi}] or a range LO-HI with LO <= HI, "
             f"got {text!r}")
    return values[0] if len(values) == 1 else (values[0], values[1])


def _mission_counts(world, regions: str | None, jammers: str | None, max_regions: int):
    """Return N and J of the training missions (ints or ranges); exit 2 naming the option."""
    from gdbn.datasets.world import PAPER_WORLD

    base = world or PAPER_WORLD
    regions_n = _count_option("--regions", regions, base.targets.count, 1, 200)
    jammers_n = _count_option("--jammers", jammers, base.jammers.count, 0, 50)
    if not 1 <= max_regions <= 200:
        fail(f"--max-regions: expected an integer in [1, 200], got {max_regions}")
    if max(regions_n if isinstance(regions_n, tuple) else (regions_n,)) > max_regions:
        fail(f"--regions: expected at most --max-regions={max_regions} (the observation's "
             f"target slots), got {regions or regions_n}")
    return regions_n, jammers_n


def _demonstrations_option(path: Path | None, missions: int | None) -> dict | None:
    """Check --demonstrations and --demonstration-missions; exit 2 naming the option."""
    if missions is not None and missions < 1:
        fail(f"--demonstration-missions: expected an integer >= 1, got {missions}")
    if path is None:
        if missions is not None:
            fail("--demonstration-missions: needs --demonstrations DATA")
        return None
    if not (path / "manifest.json").is_file():
        fail(f"--demonstrations: expected a `gdbn generate` dataset directory (with "
             f"manifest.json), got {str(path)!r}")
    return {"dataset": str(path), "missions": missions}


@rl_app.command("train")
def train(
    out: Annotated[Path, typer.Option(help="Run directory: bundle and checkpoints.")],
    algo: Annotated[str, typer.Option(help="ppo or dqn.")] = "ppo",
    timesteps: Annotated[int, typer.Option(help="Budget in heading decisions (>= 1).")] = 500_000,
    seed: Annotated[int, typer.Option(help="Seed of networks, exploration, missions.")] = 0,
    regions: Annotated[str | None, typer.Option(
        help="Targets N per mission or a range LO-HI (default: the world's).")] = None,
    jammers: Annotated[str | None, typer.Option(
        help="Jammers J per mission or a range LO-HI (default: the world's).")] = None,
    max_regions: Annotated[
        int, typer.Option(help="The most targets N of a mission (10 nearest observed).")
    ] = 10,
    world: Annotated[Path | None, WORLD_OPTION] = None,
    checkpoint_every: Annotated[
        int, typer.Option(help="Write a checkpoint every this many timesteps.")
    ] = 10_000,
    demonstrations: Annotated[Path | None, typer.Option(
        help="A `gdbn generate` dataset whose expert demonstrations warm-start the policy "
             "(behaviour cloning before RL).")] = None,
    demonstration_missions: Annotated[int | None, typer.Option(
        help="Clone only the first K missions of --demonstrations (default: all).")] = None,
    progress: Annotated[bool | None, PROGRESS_OPTION] = None,
) -> None:
    """Train a PPO or DQN policy (or resume the run in --out) and write its bundle.

    Every episode is a fresh mission drawn from the world's prior (--world;
    default the paper's world): new targets and jammers. The manifest records
    the world, and `gdbn fly --policy ppo|dqn` refuses a scenario of another
    world unless --allow-world-mismatch. Rerun with the same --out to resume
    from the last checkpoint (optimizer and DQN replay buffer included); a
    larger --timesteps extends a finished run. Weights are safetensors beside
    manifest.json. A timestep is one heading decision (PPO: whole rollouts).
    With --demonstrations, a fresh run first clones the dataset's H1 expert
    flights replayed in the policy's own observation (positions, SINR,
    visited flags; never the jammers); the manifest records the dataset.
    """
    if algo not in ALGOS:
        fail(f"--algo: expected one of {', '.join(ALGOS)}, got {algo!r}")
    for option, value in (("--timesteps", timesteps), ("--checkpoint-every", checkpoint_every)):
        if value < 1:
            fail(f"{option}: expected an integer >= 1, got {value}")
    check_seed(seed, 2**31 - 1)  # SB3 seeds torch, numpy and the env with it
    loaded = load_world_option(world)
    regions_n, jammers_n = _mission_counts(loaded, regions, jammers, max_regions)
    _check_out(out)
    demos = _demonstrations_option(demonstrations, demonstration_missions)
    try:
        from gdbn.datasets.storage import DatasetError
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
            algo, out, timesteps=timesteps, seed=seed, regions=regions_n, jammers=jammers_n,
            world=loaded, checkpoint_every=checkpoint_every,
            progress=report if bar is not None else None,
            env_settings={"max_regions": max_regions}, demonstrations=demos,
        )
    except RlBundleError as exc:
        fail(f"--out: {exc}")
    except DatasetError as exc:
        fail(f"--demonstrations: {exc}")
    except OSError as exc:
        fail(f"--out: cannot write {str(out)!r}: {exc.strerror or exc}")
    finally:
        if bar is not None:
            bar.close()
    _echo_result(out, algo, result)


def _echo_result(out: Path, algo: str, result: dict) -> None:
    """Print the run's summary (budget, wall time, the last episodes, the warm start) as JSON."""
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
        "pretraining": result.get("pretraining"),
    }, indent=2))
