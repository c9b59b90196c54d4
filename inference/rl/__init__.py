"""Deep-RL baselines: Stable-Baselines3 PPO and DQN on the toolkit's Gymnasium environment.

This subpackage owns the learned baselines of issue 15: the jammer-blind
mission environment they observe (:mod:`~gdbn.inference.rl.env`), their
safetensors bundles (:mod:`~gdbn.inference.rl.bundle`), training with
checkpoints (:mod:`~gdbn.inference.rl.training`) and flights that write run
records (:mod:`~gdbn.inference.rl.flight`). Stable-Baselines3 is the
optional ``[rl]`` extra; the environment alone needs only gymnasium.
"""

from gdbn.inference.rl.env import ENV_DEFAULTS, MissionEnv, prior_missions

__all__ = ["ENV_DEFAULTS", "MissionEnv", "prior_missions"]
