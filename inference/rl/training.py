"""Training the deep-RL baselines: PPO and DQN across missions of the world's prior.

This module owns :func:`train_policy`: it builds (or resumes) a
Stable-Baselines3 PPO or DQN on :class:`~gdbn.inference.rl.env.MissionEnv`
fed by a mission sampler (fresh targets and jammers every episode), trains
for a budget of timesteps (one timestep = one heading decision), writes a
checkpoint bundle every ``checkpoint_every`` timesteps and the final bundle
at the end (:mod:`gdbn.inference.rl.bundle`), and records the training
curve. Rerun with the same output directory, it continues from the last
checkpoint with the optimizer state and (DQN) the replay buffer; the random
streams restart from a seed derived from ``(seed, timesteps done)``, so a
resumed run is not bit-identical to an uninterrupted one (docs/design.md,
"State dicts").
"""

from __future__ import annotations

import os
import shutil
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from gdbn.executors import limit_threads
from gdbn.inference.rl.bundle import (
    ALGOS,
    RlBundleError,
    build_model,
    load_bundle,
    read_manifest,
    replace_dir,
    save_bundle,
)
from gdbn.inference.rl.env import ENV_DEFAULTS

__all__ = ["DEFAULT_HYPERPARAMS", "DEFAULT_NET_ARCH", "WARM_START_HYPERPARAMS", "train_policy"]

# A baseline in its library's customary settings: SB3's defaults (vf_coef and
# max_grad_norm are SB3's, listed so tuning can vary them), a smaller PPO
# rollout, and DQN's exploration and target-update schedules scaled to budgets
# of 10^5 timesteps. gamma 0.99: under the env's "progress" shaping a decision
# towards the next target nets 0 and every other costs, so the learner needs no
# horizon of a whole mission. benchmarks/tune_rl.py --quick (28 tuning missions,
# N 5..30, J 1..8): from scratch at 30k decisions PPO completes 0% and DQN 4%;
# cloned from 200 demonstrations (gdbn rl train --demonstrations) PPO completes
# 68% before RL and 86% after 30k decisions of it (every mission at N <= 15).
DEFAULT_HYPERPARAMS: dict[str, dict[str, Any]] = {
    "ppo": {
        "learning_rate": 3e-4, "n_steps": 1024, "batch_size": 64, "n_epochs": 10,
        "gamma": 0.99, "gae_lambda": 0.95, "clip_range": 0.2, "ent_coef": 0.01,
        "vf_coef": 0.5, "max_grad_norm": 0.5,
    },
    "dqn": {
        "learning_rate": 1e-4, "buffer_size": 100_000, "learning_starts": 1000,
        "batch_size": 64, "train_freq": 4, "gradient_steps": 1,
        "target_update_interval": 2000, "exploration_initial_eps": 1.0,
        "exploration_fraction": 0.3, "exploration_final_eps": 0.05, "gamma": 0.99,
    },
}
# With a behaviour-cloned start DQN explores little: epsilon-random flights from
# 1.0 would fill the replay buffer with everything but the cloned policy's
# transitions and wash it out before the TD targets catch up (tune_rl.py).
# Applied under the run's explicit overrides, recorded in the manifest.
WARM_START_HYPERPARAMS: dict[str, dict[str, Any]] = {
    "ppo": {},
    "dqn": {"exploration_initial_eps": 0.1, "exploration_fraction": 0.1},
}
DEFAULT_NET_ARCH: dict[str, Any] = {"ppo": {"pi": [64, 64], "vf": [64, 64]}, "dqn": [64, 64]}
_CHECKPOINTS = "checkpoints"


class _TrainingMonitor(BaseCallback):
    """Progress reports, the training curve and periodic checkpoints (an SB3 callback)."""

    def __init__(self, save: Callable[[str], None], every: int, report: Callable | None,
                 curve: dict[str, list]):
        super().__init__()
        self.save, self.every, self.report, self.curve = save, every, report, curve
        self.last_saved = 0
        self.objective = 0.0

    def _on_training_start(self) -> None:
        self.last_saved = self.num_timesteps

    def _on_step(self) -> bool:
        info = self.locals["infos"][0]
        self.objective += float(info.get("objective", 0.0))
        if self.locals["dones"][0]:
            episode = info.get("episode", {})
            for key, value in (("timestep", self.num_timesteps),
                               ("return", round(float(episode.get("r", 0.0)), 4)),
                               ("objective", round(self.objective, 4)),
                               ("complete", bool(info.get("is_success", False)))):
                self.curve[key].append(value)
            self.objective = 0.0
        if self.report is not None:
            self.report(self.num_timesteps)
        if self.num_timesteps - self.last_saved >= self.every:
            self.save("checkpoint")
            self.last_saved = self.num_timesteps
        return True


def _latest(out: Path) -> Path | None:
    """Return the bundle to resume from: the final one or the newest checkpoint, the later."""
    candidates = []
    if (out / "manifest.json").exists():
        candidates.append(out)
    root = out / _CHECKPOINTS
    if root.is_dir():
        candidates += [p for p in root.iterdir() if (p / "manifest.json").exists()]
    if not candidates:
        return None
    # a checkpoint and the final bundle can share a step count (PPO checkpoints before the
    # rollout's update): the final bundle is the later one then
    return max(candidates, key=lambda p: (read_manifest(p)["timesteps"], p == out))


def _check_same_run(manifest: dict, wanted: dict) -> None:
    """Refuse to resume another run's checkpoint; the message names the option that differs."""
    pairs = [("algo", manifest["algo"], wanted["algo"]), ("seed", manifest.get("seed"),
             wanted["seed"])]
    pairs += [(k, manifest["training"].get(k), v) for k, v in wanted["training"].items()]
    pairs += [(k, manifest["env"].get(k), v) for k, v in wanted["env"].items()]
    for name, have, want in pairs:
        if have != want:
            raise RlBundleError(
                f"{name}: the output directory holds a run with {name}={have!r}, "
                f"asked for {want!r}; use another output directory"
            )


def _versions() -> dict[str, str]:
    import stable_baselines3
    import torch

    import gdbn

    return {"gdbn": gdbn.__version__, "stable_baselines3": stable_baselines3.__version__,
            "torch": torch.__version__}


def _wanted_run(algo, timesteps, seed, regions, jammers, checkpoint_every, hyperparameters,
                env_settings, world=None, demonstrations=None) -> dict[str, Any]:
    """Check :func:`train_policy`'s arguments; return the run's manifest entries."""
    if algo not in ALGOS:
        raise ValueError(f"algo: expected one of {ALGOS}, got {algo!r}")
    for name, value, low in (("timesteps", timesteps, 1), ("seed", seed, 0),
                             ("checkpoint_every", checkpoint_every, 1)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
            raise ValueError(f"{name}: expected an integer >= {low}, got {value!r}")
    unknown = set(hyperparameters or {}) - set(DEFAULT_HYPERPARAMS[algo])
    unknown |= set(env_settings or {}) - set(ENV_DEFAULTS)
    if unknown:
        raise ValueError(f"hyperparameters: unknown setting(s) {sorted(unknown)}")
    env = {**ENV_DEFAULTS, **(env_settings or {})}
    if env["target_slots"] is not None:  # as MissionEnv reads it: never more than max_regions
        env["target_slots"] = min(env["target_slots"], env["max_regions"])
    most = max(np.atleast_1d(regions))
    if most > env["max_regions"]:
        raise ValueError(f"regions: expected at most max_regions={env['max_regions']} "
                         f"(the observation's target slots), got {regions!r}")
    return {
        "algo": algo, "seed": int(seed),
        # "world" only when given: a bundle without one was trained in the paper's world
        "training": {"regions": _count(regions), "jammers": _count(jammers),
                     **({} if world is None else {"world": world.to_dict()}),
                     # only when given: a bundle without one started from random weights
                     **_demonstrations_entry(demonstrations)},
        "env": env,
        "net_arch": DEFAULT_NET_ARCH[algo],
        "hyperparameters": {**DEFAULT_HYPERPARAMS[algo],
                            **(WARM_START_HYPERPARAMS[algo] if demonstrations else {}),
                            **(hyperparameters or {})},
    }


def _demonstrations_entry(demonstrations) -> dict[str, Any]:
    """Return the manifest's ``training.demonstrations`` entry (empty without a dataset)."""
    if demonstrations is None:
        return {}
    if isinstance(demonstrations, (str, os.PathLike)):
        demonstrations = {"dataset": demonstrations}
    unknown = set(demonstrations) - {"dataset", "missions"}
    if "dataset" not in demonstrations or unknown:
        raise ValueError(f"demonstrations: expected a dataset path or {{'dataset': PATH, "
                         f"'missions': int}}, got {demonstrations!r}")
    missions = demonstrations.get("missions")
    if missions is not None and (isinstance(missions, bool) or not isinstance(
            missions, (int, np.integer)) or missions < 1):
        raise ValueError(f"demonstrations: 'missions' expected an integer >= 1 or None, "
                         f"got {missions!r}")
    return {"demonstrations": {"dataset": str(Path(demonstrations["dataset"]).resolve()),
                               "missions": None if missions is None else int(missions)}}


def _warm_start(model, wanted: dict[str, Any]) -> dict[str, Any] | None:
    """Behaviour-clone ``model`` on the run's demonstrations; return the pretraining record."""
    entry = wanted["training"].get("demonstrations")
    if entry is None:
        return None
    from gdbn.inference.rl.demonstrations import demonstration_samples, pretrain_policy

    t0 = time.perf_counter()
    samples = demonstration_samples(entry["dataset"], wanted["env"],
                                    float(wanted["hyperparameters"]["gamma"]), entry["missions"])
    with limit_threads(1):
        fit = pretrain_policy(model, samples, seed=wanted["seed"])
    return {**samples["record"], **fit, "wall_time_s": round(time.perf_counter() - t0, 3)}


def _count(value) -> int | list[int]:
    """Return a mission count for the manifest: an integer, or an inclusive range ``[lo, hi]``."""
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        return int(value)
    lo, hi = value  # prior_missions checks the values when the model is built
    return [int(lo), int(hi)]


def _start(out: Path, wanted: dict[str, Any]) -> tuple[Any, int, float, dict[str, list]]:
    """Build a fresh model (warm-started from demonstrations if any), or resume ``out``'s.

    Returns the model, the timesteps already done, the wall time already
    spent and the training curve so far; ``wanted`` takes the resumed run's
    network, hyper-parameters and pretraining record.
    """
    latest = _latest(out)
    if latest is None:
        curve: dict[str, list] = {"timestep": [], "return": [], "objective": [], "complete": []}
        t0 = time.perf_counter()
        model = build_model(wanted, wanted["seed"])
        pretraining = _warm_start(model, wanted)
        if pretraining is not None:
            wanted["pretraining"] = pretraining
        return model, 0, time.perf_counter() - t0, curve
    previous = read_manifest(latest, wanted["algo"])
    _check_same_run(previous, wanted)
    done = int(previous["timesteps"])
    # fresh random streams for the rest of the run, derived from the seed and progress
    resume_seed = int(np.random.SeedSequence([wanted["seed"], done]).generate_state(1)[0] >> 1)
    model, previous = load_bundle(latest, wanted["algo"], seed=resume_seed)
    wanted.update(net_arch=previous["net_arch"], hyperparameters=previous["hyperparameters"])
    if "pretraining" in previous:  # a resumed warm-started run keeps its record
        wanted["pretraining"] = previous["pretraining"]
        wanted["training"]["demonstrations"] = previous["training"]["demonstrations"]
    return model, done, float(previous["wall_time_s"]), previous["curve"]


def _save_checkpoint(model, root: Path, manifest: dict[str, Any]) -> None:
    """Write ``root/step-<n>`` (via a temporary name) and drop the older checkpoints."""
    name = f"step-{model.num_timesteps:012d}"
    tmp = root / f".{name}.tmp"
    save_bundle(model, tmp, manifest)
    replace_dir(tmp, root / name)
    for old in root.glob("step-*"):  # keep only the newest complete checkpoint
        if old.name != name:
            shutil.rmtree(old)


def train_policy(
    algo: str,
    out: str | Path,
    *,
    timesteps: int,
    seed: int = 0,
    regions: int | tuple[int, int] = 10,
    jammers: int | tuple[int, int] = 3,
    world=None,
    checkpoint_every: int = 10_000,
    progress: Callable[[int, int], None] | None = None,
    hyperparameters: dict[str, Any] | None = None,
    env_settings: dict[str, Any] | None = None,
    demonstrations: str | os.PathLike[str] | dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Train (or resume) a PPO/DQN baseline on missions of the prior and write its bundle.

    Parameters
    ----------
    algo : {"ppo", "dqn"}
    out : path
        Output directory: the final bundle, and ``checkpoints/step-<n>/``.
    timesteps : int
        Total budget in decisions (a rerun with a larger budget continues).
    seed : int
        Seed of the networks, the exploration and the mission stream.
    regions, jammers : int or (int, int)
        N and J of the missions, or inclusive ranges drawn per mission
        (``regions`` at most ``env_settings["max_regions"]``).
    world : gdbn.datasets.world.World, optional
        The world of the missions' prior (None: the paper's); recorded as
        ``training.world`` for ``gdbn fly``'s world-mismatch rule.
    checkpoint_every : int
        Write a checkpoint every this many timesteps.
    progress : callable, optional
        ``progress(done, total)`` after every timestep.
    hyperparameters, env_settings : dict, optional
        Overrides of :data:`DEFAULT_HYPERPARAMS` and
        :data:`~gdbn.inference.rl.env.ENV_DEFAULTS`.
    demonstrations : path or dict, optional
        A ``gdbn generate`` dataset (or ``{"dataset": PATH, "missions": K}``
        for its first K missions) whose H1 demonstrations warm-start a fresh
        run by behaviour cloning (:mod:`gdbn.inference.rl.demonstrations`);
        recorded as ``training.demonstrations``, the fit as ``pretraining``.

    Returns
    -------
    dict
        The final manifest (``timesteps``, ``wall_time_s``, ``curve``, ...)
        and ``resumed_from`` (timesteps of the checkpoint used, or 0).
    """
    out = Path(out)
    wanted = _wanted_run(algo, timesteps, seed, regions, jammers, checkpoint_every,
                         hyperparameters, env_settings, world, demonstrations)
    model, done, wall0, curve = _start(out, wanted)
    t0 = time.perf_counter()

    def manifest() -> dict[str, Any]:
        return {**wanted, "timesteps": int(model.num_timesteps),
                "wall_time_s": round(wall0 + time.perf_counter() - t0, 3),
                "versions": _versions(), "curve": curve,
                "timestep_unit": "one heading decision (action_repeat env steps at most)"}

    def save(kind: str) -> None:
        if kind == "final":
            save_bundle(model, out, manifest())
        else:
            _save_checkpoint(model, out / _CHECKPOINTS, manifest())

    report = None if progress is None else (lambda n: progress(n, int(timesteps)))
    if done < timesteps:
        callback = _TrainingMonitor(save, int(checkpoint_every), report, curve)
        # 64-unit networks on batches of 64: a second torch thread only adds contention
        with limit_threads(1):
            model.learn(total_timesteps=int(timesteps) - done, callback=callback,
                        reset_num_timesteps=False)
    save("final")
    return {**manifest(), "resumed_from": done}
