"""Deep-RL baselines: Stable-Baselines3 PPO and DQN on the toolkit's Gymnasium environment.

This subpackage owns the learned baselines of issue 15: the jammer-blind
mission environment they observe (:mod:`~gdbn.inference.rl.env`), their
safetensors bundles (:mod:`~gdbn.inference.rl.bundle`), training with
checkpoints (:mod:`~gdbn.inference.rl.training`), the behaviour-cloning warm
start from expert demonstrations (:mod:`~gdbn.inference.rl.demonstrations`)
and flights that write run records (:mod:`~gdbn.inference.rl.flight`).
Stable-Baselines3 is the optional ``[rl]`` extra; the environment alone needs
only gymnasium.
"""

from importlib import import_module

from gdbn.inference.rl.env import ENV_DEFAULTS, MissionEnv, prior_missions

# These need Stable-Baselines3 (the [rl] extra): imported on first use, so the
# environment works without it.
_LAZY = {
    "RlBundleError": "bundle", "load_bundle": "bundle", "save_bundle": "bundle",
    "DEFAULT_HYPERPARAMS": "training", "train_policy": "training",
    "RlPolicy": "flight", "fly_rl": "flight",
    "demonstration_samples": "demonstrations", "pretrain_policy": "demonstrations",
}

__all__ = ["ENV_DEFAULTS", "MissionEnv", "prior_missions", *_LAZY]


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(import_module(f"gdbn.inference.rl.{_LAZY[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
