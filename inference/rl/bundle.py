"""RL policy bundles: SB3 PPO/DQN weights as safetensors beside a JSON manifest.

This module owns the on-disk form of a trained deep-RL baseline and of its
training checkpoints: ``manifest.json`` (algorithm, environment settings,
observation and action spaces, network architecture, hyper-parameters,
timesteps, seed, wall time, versions, the training curve) and safetensors
files for the policy's ``state_dict``, the optimizer's tensors and, for DQN,
the filled part of the replay buffer. Stable-Baselines3's own zip format is
pickled, so it is never written or read: a bundle is loaded by rebuilding the
SB3 model from the manifest (``PPO("MlpPolicy", env, policy_kwargs=...)``) and
loading the tensors into it (docs/design.md, "State dicts").
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.numpy import load_file as load_numpy
from safetensors.numpy import save_file as save_numpy
from safetensors.torch import load_file, save_file

from gdbn.inference.rl.env import ENV_DEFAULTS, MissionEnv, prior_missions

__all__ = [
    "ALGOS", "BUNDLE_FORMAT", "RlBundleError", "build_model", "load_bundle", "save_bundle",
    "training_world",
]

BUNDLE_FORMAT = "gdbn-rl-policy"
BUNDLE_VERSION = 1
ALGOS = ("ppo", "dqn")
_POLICY_FILE = "policy.safetensors"
_OPTIM_FILE = "optimizer.safetensors"
_BUFFER_FILE = "replay_buffer.safetensors"
_BUFFER_ARRAYS = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")


class RlBundleError(ValueError):
    """A directory that is not a readable RL policy bundle; the message names the field."""


def _sb3():
    try:
        import stable_baselines3
    except ImportError as exc:  # the optional [rl] extra
        raise ImportError(
            "the PPO/DQN baselines need Stable-Baselines3: pip install 'gdbn[rl]'"
        ) from exc
    return stable_baselines3


def build_model(manifest: dict[str, Any], seed: int | None = None):
    """Rebuild an untrained SB3 model from a manifest's algorithm, settings and hyper-parameters.

    Parameters
    ----------
    manifest : dict
        Needs ``algo``, ``env``, ``training`` (``regions``, ``jammers``, an
        optional ``world``), ``net_arch`` and ``hyperparameters``.
    seed : int, optional
        Seed of the model (network init, exploration, the env's missions).

    Returns
    -------
    stable_baselines3.PPO or stable_baselines3.DQN
    """
    sb3 = _sb3()
    hyper = dict(manifest["hyperparameters"])
    training = manifest["training"]
    env = MissionEnv(
        prior_missions(training["regions"], training["jammers"], training_world(manifest)),
        gamma=float(hyper["gamma"]),
        **manifest["env"],
    )
    cls = sb3.PPO if manifest["algo"] == "ppo" else sb3.DQN
    return cls(
        "MlpPolicy", env, policy_kwargs={"net_arch": manifest["net_arch"]}, seed=seed,
        device="cpu", verbose=0, **hyper,
    )


def training_world(manifest: dict[str, Any]):
    """Return the world a bundle was trained in (None: the paper's world).

    Raises
    ------
    RlBundleError
        If ``training.world`` is not a world of schema 1.
    """
    recorded = manifest["training"].get("world")
    if recorded is None:
        return None
    from gdbn.datasets.world import WorldError, parse_world

    try:
        return parse_world(recorded, source="manifest.json training.world")
    except WorldError as exc:
        raise RlBundleError(f"training.world: {exc}") from None


def _optimizer_tensors(optimizer: torch.optim.Optimizer) -> tuple[dict, dict]:
    """Split an optimizer's state into tensors (for safetensors) and JSON (param groups)."""
    state = optimizer.state_dict()
    tensors, scalars = {}, {}
    for index, entries in state["state"].items():
        for key, value in entries.items():
            name = f"state.{index}.{key}"
            if torch.is_tensor(value):
                tensors[name] = value.detach().clone().contiguous()
            else:
                scalars[name] = value
    return tensors, {"param_groups": state["param_groups"], "scalars": scalars}


def _restore_optimizer(optimizer: torch.optim.Optimizer, tensors: dict, meta: dict) -> None:
    state: dict[int, dict[str, Any]] = {}
    for name, value in [*tensors.items(), *meta["scalars"].items()]:
        _, index, key = name.split(".", 2)
        state.setdefault(int(index), {})[key] = value
    optimizer.load_state_dict({"state": state, "param_groups": meta["param_groups"]})


def _write_json(path: Path, data: dict) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    os.replace(tmp, path)


def save_bundle(model, directory: str | os.PathLike[str], manifest: dict[str, Any]) -> Path:
    """Write ``model``'s tensors and ``manifest`` into ``directory`` (manifest last).

    Parameters
    ----------
    model : stable_baselines3.PPO or stable_baselines3.DQN
    directory : path
        Created if missing; files are replaced one by one, the manifest last,
        so a bundle whose manifest reads is complete.
    manifest : dict
        JSON-compatible; ``format``, ``format_version``, the spaces and the
        optimizer/buffer entries are added here.

    Returns
    -------
    Path
        The directory.
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    policy = {k: v.detach().clone().contiguous() for k, v in model.policy.state_dict().items()}
    save_file(policy, str(directory / (_POLICY_FILE + ".tmp")))
    os.replace(directory / (_POLICY_FILE + ".tmp"), directory / _POLICY_FILE)
    tensors, optim_meta = _optimizer_tensors(model.policy.optimizer)
    save_file(tensors, str(directory / (_OPTIM_FILE + ".tmp")))
    os.replace(directory / (_OPTIM_FILE + ".tmp"), directory / _OPTIM_FILE)
    out = dict(manifest)
    out.update(
        format=BUNDLE_FORMAT,
        format_version=BUNDLE_VERSION,
        observation_space={"shape": list(model.observation_space.shape), "dtype": "float32"},
        action_space={"n": int(model.action_space.n)},
        optimizer=optim_meta,
        files={"policy": _POLICY_FILE, "optimizer": _OPTIM_FILE},
    )
    buffer = getattr(model, "replay_buffer", None)
    if buffer is not None:
        filled = buffer.buffer_size if buffer.full else buffer.pos
        arrays = {k: np.ascontiguousarray(getattr(buffer, k)[:filled]) for k in _BUFFER_ARRAYS}
        save_numpy(arrays, str(directory / (_BUFFER_FILE + ".tmp")))
        os.replace(directory / (_BUFFER_FILE + ".tmp"), directory / _BUFFER_FILE)
        out["replay_buffer"] = {"pos": int(buffer.pos), "full": bool(buffer.full)}
        out["files"]["replay_buffer"] = _BUFFER_FILE
    _write_json(directory / "manifest.json", out)
    return directory


def read_manifest(directory: str | os.PathLike[str], algo: str | None = None) -> dict[str, Any]:
    """Read and check a bundle's manifest.

    Parameters
    ----------
    directory : path
    algo : {"ppo", "dqn"}, optional
        The algorithm the caller expects.

    Raises
    ------
    RlBundleError
        Missing directory or manifest, not an RL bundle, another algorithm,
        or a manifest field of the wrong kind; the message names the field.
    """
    directory = Path(directory)
    if not directory.is_dir():
        raise RlBundleError(f"{str(directory)!r} is not a directory (an RL policy bundle)")
    path = directory / "manifest.json"
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise RlBundleError(f"manifest.json: missing in {str(directory)!r}") from None
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise RlBundleError(f"manifest.json: not readable JSON ({exc})") from None
    if not isinstance(manifest, dict) or manifest.get("format") != BUNDLE_FORMAT:
        got = manifest.get("format") if isinstance(manifest, dict) else type(manifest).__name__
        raise RlBundleError(
            f"format: expected {BUNDLE_FORMAT!r} (a bundle written by `gdbn rl train`), got {got!r}"
        )
    if manifest.get("format_version") != BUNDLE_VERSION:
        raise RlBundleError(
            f"format_version: expected {BUNDLE_VERSION}, got {manifest.get('format_version')!r}"
        )
    if manifest.get("algo") not in ALGOS:
        raise RlBundleError(f"algo: expected one of {ALGOS}, got {manifest.get('algo')!r}")
    if algo is not None and manifest["algo"] != algo:
        raise RlBundleError(
            f"algo: the bundle holds a {manifest['algo']!r} policy, expected {algo!r}"
        )
    for key, kind in (("env", dict), ("training", dict), ("hyperparameters", dict),
                      ("net_arch", (list, dict)), ("optimizer", dict), ("timesteps", int)):
        if not isinstance(manifest.get(key), kind):
            raise RlBundleError(f"{key}: missing or of the wrong kind, got {manifest.get(key)!r}")
    unknown = set(manifest["env"]) - set(ENV_DEFAULTS)
    if unknown:
        raise RlBundleError(f"env: unknown setting(s) {sorted(unknown)}")
    return manifest


def load_bundle(
    directory: str | os.PathLike[str], algo: str | None = None, seed: int | None = None
):
    """Rebuild a saved PPO/DQN model: architecture from the manifest, tensors from safetensors.

    Parameters
    ----------
    directory : path
        A bundle (or checkpoint) written by :func:`save_bundle`.
    algo : {"ppo", "dqn"}, optional
        Refuse a bundle of the other algorithm.
    seed : int, optional
        Seed of the rebuilt model (matters only for further training).

    Returns
    -------
    model : stable_baselines3.PPO or stable_baselines3.DQN
        Weights, optimizer state, ``num_timesteps`` and (DQN) the replay
        buffer restored.
    manifest : dict
    """
    directory = Path(directory)
    manifest = read_manifest(directory, algo)
    try:
        model = build_model(manifest, seed)
    except (TypeError, ValueError, KeyError) as exc:
        raise RlBundleError(f"hyperparameters: cannot rebuild the {manifest['algo']} model: {exc}")
    shape = manifest.get("observation_space", {}).get("shape")
    if shape != list(model.observation_space.shape):
        raise RlBundleError(
            f"observation_space.shape: expected {list(model.observation_space.shape)} "
            f"for env {manifest['env']}, got {shape!r}"
        )
    try:
        model.policy.load_state_dict(load_file(str(directory / _POLICY_FILE)))
        _restore_optimizer(
            model.policy.optimizer, load_file(str(directory / _OPTIM_FILE)), manifest["optimizer"]
        )
    except FileNotFoundError as exc:
        raise RlBundleError(f"files: missing {Path(exc.filename).name} in {str(directory)!r}")
    except (RuntimeError, KeyError, ValueError) as exc:
        raise RlBundleError(f"{_POLICY_FILE}: tensors do not fit the manifest's net_arch: {exc}")
    if manifest.get("replay_buffer") and hasattr(model, "replay_buffer"):
        _restore_buffer(model.replay_buffer, directory, manifest["replay_buffer"])
    model.num_timesteps = int(manifest["timesteps"])
    return model, manifest


def _restore_buffer(buffer, directory: Path, meta: dict) -> None:
    arrays = load_numpy(str(directory / _BUFFER_FILE))
    filled = len(arrays["observations"])
    if filled > buffer.buffer_size:
        raise RlBundleError(
            f"replay_buffer: {filled} transitions do not fit buffer_size {buffer.buffer_size}"
        )
    for key in _BUFFER_ARRAYS:
        getattr(buffer, key)[:filled] = arrays[key]
    buffer.pos = int(meta["pos"]) % buffer.buffer_size
    buffer.full = bool(meta["full"])


def replace_dir(src: Path, dst: Path) -> None:
    """Move the finished directory ``src`` to ``dst``, replacing an older ``dst``."""
    if dst.exists():
        shutil.rmtree(dst)
    os.replace(src, dst)
