"""Flying a trained PPO/DQN baseline on one mission and writing its run record.

This module owns :class:`RlPolicy`, a loaded bundle that flies missions
deterministically (greedy actions) in :class:`~gdbn.inference.rl.env.MissionEnv`
and reports a schema-1 run record built by
:func:`~gdbn.inference.records.record_from_env`, like every other policy
(docs/design.md, "Architecture").
"""

from __future__ import annotations

import os
import time
from typing import Any

import numpy as np

from gdbn.datasets.scenario import Scenario
from gdbn.inference.records import RunRecord, record_from_env
from gdbn.inference.rl.bundle import load_bundle
from gdbn.inference.rl.env import MissionEnv

__all__ = ["RlPolicy", "fly_rl"]


class RlPolicy:
    """A trained PPO or DQN policy, restored from its safetensors bundle.

    Parameters
    ----------
    model : stable_baselines3.PPO or stable_baselines3.DQN
    manifest : dict
        The bundle's manifest.
    """

    def __init__(self, model, manifest: dict[str, Any]):
        self.model = model
        self.manifest = manifest
        self.algo = str(manifest["algo"])

    @classmethod
    def load(cls, directory: str | os.PathLike[str], algo: str | None = None) -> RlPolicy:
        """Load a bundle written by ``gdbn rl train`` (``RlBundleError`` names a bad field)."""
        model, manifest = load_bundle(directory, algo)
        return cls(model, manifest)

    @property
    def training_(self) -> dict[str, Any]:
        """The training record in a world model's shape, for the world-mismatch rule.

        ``{"dataset_config": {"world": ...}}`` with the world the policy was
        trained in (None: the paper's world), what
        :func:`gdbn.cli._world.check_model_world` reads of a
        :class:`~gdbn.models.world.WorldModel` (docs/design.md, "Worlds").
        """
        return {"dataset_config": {"world": self.manifest["training"].get("world")}}

    def act(self, observations: np.ndarray) -> np.ndarray:
        """Greedy actions, shape (n,), for observations of shape (n, obs_dim)."""
        actions, _ = self.model.predict(np.asarray(observations, dtype=np.float32),
                                        deterministic=True)
        return np.asarray(actions, dtype=np.int64)

    def fly(self, scenario: Scenario) -> RunRecord:
        """Fly ``scenario`` once, greedily, and return its run record.

        Parameters
        ----------
        scenario : Scenario
            At most ``max_regions`` targets. The SINR noise is seeded by
            ``scenario.seed``, as for the other policies.

        Returns
        -------
        RunRecord
            ``policy`` is ``"ppo"`` or ``"dqn"``; ``complete=False`` when the
            decision budget ran out first. ``extra["rl"]`` holds the
            training budget, seed and wall time from the manifest and the
            number of decisions flown.
        """
        if not isinstance(scenario, Scenario):
            raise TypeError(f"scenario: expected a Scenario, got {type(scenario).__name__}")
        m = self.manifest
        env = MissionEnv(scenario, gamma=float(m["hyperparameters"]["gamma"]), **m["env"])
        t0 = time.perf_counter()
        obs, _ = env.reset()
        decisions, done = 0, False
        while not done:
            obs, _, terminated, truncated, _ = env.step(int(self.act(obs[None, :])[0]))
            decisions += 1
            done = terminated or truncated
        flight_s = time.perf_counter() - t0
        base = env.mission_env
        extra = {"rl": {
            "algo": self.algo,
            "training_timesteps": int(m["timesteps"]),
            "training_seed": m.get("seed"),
            "training_wall_time_s": float(m.get("wall_time_s", 0.0)),
            "training_missions": m["training"],
            "env": m["env"],
            "decisions": decisions,
            "decision_budget": int(env.max_decisions),
            "flight_time_s": float(flight_s),
        }}
        return record_from_env(base, policy=self.algo, sinr_db=[float(v) for v in
                               base.sinr_history], wall_time_s=float(flight_s), extra=extra)


def fly_rl(scenario: Scenario, model_dir: str | os.PathLike[str], algo: str) -> RunRecord:
    """Load the ``algo`` bundle in ``model_dir`` and fly ``scenario`` (the CLI's entry point)."""
    return RlPolicy.load(model_dir, algo).fly(scenario)
