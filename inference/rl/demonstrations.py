"""Behaviour-cloning warm start of the deep-RL baselines from the expert's demonstrations.

This module owns what PPO and DQN learn from a demonstration dataset before
reinforcement learning starts (issue 15: the fair opponent of a world model
learned from the same demonstrations, with equal information). Each H1
demonstration of a ``gdbn generate`` dataset is replayed in
:class:`~gdbn.inference.rl.env.MissionEnv` on its own mission
(:func:`demonstration_samples`): at every decision the UAV takes the heading
bin nearest to the direction of the demonstration's point one macro-step
ahead of where the UAV is along it, so the observations are the env's own
(the UAV's positions, its measured SINR, the visited flags; never the
jammers, which only the expert saw) and the label is the heading the
demonstration flies next. :func:`pretrain_policy` then fits the policy
network to the labels (PPO: cross-entropy of the actor's logits; DQN: the
large-margin loss of DQfD on its Q values) and the value head to the replay's discounted returns
(PPO: V; DQN: Q of the demonstrated heading), so RL fine-tuning starts from
the demonstrated behaviour with a critic that agrees with it
(docs/design.md, "Data").
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch

from gdbn.inference.rl.env import MissionEnv

__all__ = ["PRETRAIN_DEFAULTS", "demonstration_samples", "pretrain_policy"]

# Cross-entropy epochs over the replayed decisions; Adam at 1e-3 on batches of
# 256 (a 64x64 MLP: one epoch of 10^5 decisions is a few seconds on one core).
PRETRAIN_DEFAULTS: dict[str, Any] = {"epochs": 5, "learning_rate": 1e-3, "batch_size": 256}
# Points of the demonstration (1 m apart) searched ahead of the last match: the
# UAV moves at most one macro-step per decision, so it never gets further ahead.
_WINDOW = 60
# DQN's imitation margin, in the env's reward units (a free decision costs 1)
_MARGIN = 1.0


def _replay(env: MissionEnv, path_xy: np.ndarray, gamma: float) -> tuple[list, list, list, bool]:
    """Fly ``env`` along ``path_xy``; return observations, heading bins, returns, completion."""
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(path_xy, axis=0).T))])
    obs, _ = env.reset()
    # the demonstration's visits (its points on a target): the look-ahead never cuts past
    # one, or a corner cut by the 8 headings could miss the target's capture range
    targets = env.mission_env.targets_xy
    near = np.hypot(*(path_xy[:, None, :] - targets[None, :, :]).transpose(2, 0, 1))
    visits = {t: int(np.argmin(near[:, t])) for t in range(len(targets))
              if near[:, t].min() <= 1.0}
    observations, labels, rewards = [], [], []
    index, done = 0, False
    while not done:
        here = env.mission_env.position
        # the next visit of a target not yet visited bounds both the match and the look-ahead
        done_ = set(env.mission_env.visited)
        bound = min([v for t, v in visits.items() if t not in done_ and v >= index],
                    default=len(path_xy) - 1)
        window = path_xy[index:min(index + _WINDOW, bound) + 1]
        index += int(np.argmin(np.hypot(*(window - here).T)))
        ahead = min(int(np.searchsorted(arc, arc[index] + env.action_repeat * env.mission_env
                                        .step_m)), bound)
        direction = path_xy[ahead] - here
        if np.hypot(*direction) < 1e-9:  # at the demonstration's end: head home
            direction = env.mission_env.start_xy - here
        action = int(np.argmax(env.headings @ direction))
        observations.append(obs)
        labels.append(action)
        obs, reward, terminated, truncated, _ = env.step(action)
        rewards.append(reward)
        done = terminated or truncated
    returns = np.zeros(len(rewards))
    running = 0.0
    for t in range(len(rewards) - 1, -1, -1):  # discounted return-to-go
        running = rewards[t] + gamma * running
        returns[t] = running
    return observations, labels, list(returns), bool(terminated)


def demonstration_samples(
    dataset: str | os.PathLike[str], env_settings: dict[str, Any], gamma: float,
    max_missions: int | None = None,
) -> dict[str, Any]:
    """Replay a dataset's H1 demonstrations in the env; return the decisions to clone.

    Parameters
    ----------
    dataset : path
        A ``gdbn generate`` dataset (its missions must fit ``max_regions``).
    env_settings : dict
        The :class:`MissionEnv` settings of the policy (its manifest's ``env``).
    gamma : float
        Discount of the returns (the learner's).
    max_missions : int, optional
        Replay only the first missions (tests); None: all.

    Returns
    -------
    dict
        ``observations`` (M, obs_dim) float32, ``actions`` (M,) int64,
        ``returns`` (M,) float32, and ``record``: the dataset's path, its
        config fingerprint, the missions replayed, the decisions and the
        fraction of replays that completed their mission.

    Raises
    ------
    gdbn.datasets.storage.DatasetError
        If ``dataset`` is not a readable dataset of H1 demonstrations whose
        missions fit ``max_regions``.
    """
    from gdbn.datasets.storage import DatasetError, load_dataset

    data = load_dataset(dataset)
    if data.config.get("hypotheses") is not None and 1 not in data.config["hypotheses"]:
        raise DatasetError(f"dataset: expected H1 demonstrations in {str(dataset)!r}, "
                           f"got hypotheses {data.config['hypotheses']}")
    obs, act, ret, complete = [], [], [], []
    for k, demo in enumerate(data.iter_missions(columns=["x", "y"], hypothesis=1)):
        if max_missions is not None and k >= max_missions:
            break
        scenario = demo.scenario()
        if len(scenario.targets) > env_settings.get("max_regions", 10):
            raise DatasetError(f"dataset: mission {demo.mission_id} has {len(scenario.targets)}"
                               f" targets, more than the policy's max_regions="
                               f"{env_settings.get('max_regions', 10)}")
        env = MissionEnv(scenario, gamma=gamma, **env_settings)
        o, a, g, done = _replay(env, demo.path_xy(1), gamma)
        obs += o
        act += a
        ret += g
        complete.append(done)
    fingerprint = data.manifest.get("config_sha256") or hashlib.sha256(
        repr(sorted(data.config.items())).encode()).hexdigest()
    return {
        "observations": np.asarray(obs, dtype=np.float32),
        "actions": np.asarray(act, dtype=np.int64),
        "returns": np.asarray(ret, dtype=np.float32),
        "record": {"dataset": str(Path(dataset).resolve()), "config_sha256": fingerprint,
                   "missions": len(complete), "decisions": len(act),
                   "replays_complete": float(np.mean(complete)) if complete else 0.0},
    }


def _heads(model, obs: torch.Tensor, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Return the logits (n, n_actions) and the value of the demonstrated action (n,)."""
    if hasattr(model.policy, "q_net"):  # DQN: Q values as logits, Q(s, a_demo) as value
        q = model.policy.q_net(obs)
        return q, q.gather(1, actions[:, None])[:, 0]
    features = model.policy.extract_features(obs, model.policy.pi_features_extractor)
    latent_pi, latent_vf = model.policy.mlp_extractor(features)
    return model.policy.action_net(latent_pi), model.policy.value_net(latent_vf)[:, 0]


def _imitation_loss(model, logits: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """Cross-entropy of PPO's logits; DQN: the large-margin loss of DQfD (Hester et al. 2018).

    Q values are returns, not logits: cross-entropy on them fights the value
    regression, so DQN's demonstrated heading is made to beat every other by
    ``_MARGIN`` (one free decision's cost) instead.
    """
    if not hasattr(model.policy, "q_net"):
        return torch.nn.functional.cross_entropy(logits, actions)
    margin = torch.full_like(logits, _MARGIN).scatter(1, actions[:, None], 0.0)
    return ((logits + margin).max(1).values - logits.gather(1, actions[:, None])[:, 0]).mean()


def pretrain_policy(model, samples: dict[str, Any], *, seed: int = 0,
                    **settings: Any) -> dict[str, Any]:
    """Fit ``model``'s network to the demonstrated headings and their returns.

    Parameters
    ----------
    model : stable_baselines3.PPO or stable_baselines3.DQN
        A fresh model; its own optimizer is left untouched (a separate Adam
        is used, so RL starts with clean moments).
    samples : dict
        From :func:`demonstration_samples`.
    seed : int
        Seed of the minibatch order.
    **settings
        Overrides of :data:`PRETRAIN_DEFAULTS`.

    Returns
    -------
    dict
        The settings, the final epoch's imitation loss (``cross_entropy``; DQN:
        the margin loss) and value loss, and the accuracy of the greedy action
        on the demonstrations.
    """
    unknown = set(settings) - set(PRETRAIN_DEFAULTS)
    if unknown:
        raise ValueError(f"settings: unknown pretraining setting(s) {sorted(unknown)}")
    cfg = {**PRETRAIN_DEFAULTS, **settings}
    obs = torch.as_tensor(samples["observations"])
    actions = torch.as_tensor(samples["actions"])
    returns = torch.as_tensor(samples["returns"])
    if len(obs) == 0:
        raise ValueError("samples: expected at least one demonstrated decision, got none")
    params = list(model.policy.parameters())
    optim = torch.optim.Adam(params, lr=float(cfg["learning_rate"]))
    gen = torch.Generator().manual_seed(int(seed))
    model.policy.set_training_mode(True)
    for _ in range(int(cfg["epochs"])):
        ce_sum = v_sum = 0.0
        for batch in torch.randperm(len(obs), generator=gen).split(int(cfg["batch_size"])):
            logits, value = _heads(model, obs[batch], actions[batch])
            ce = _imitation_loss(model, logits, actions[batch])
            # Huber: the returns of a jammed stretch are tens of decisions' cost
            v_loss = torch.nn.functional.smooth_l1_loss(value, returns[batch])
            optim.zero_grad()
            (ce + 0.5 * v_loss).backward()
            torch.nn.utils.clip_grad_norm_(params, 10.0)
            optim.step()
            ce_sum += float(ce.detach()) * len(batch)
            v_sum += float(v_loss.detach()) * len(batch)
    model.policy.set_training_mode(False)
    if hasattr(model.policy, "q_net_target"):  # DQN's target network starts equal
        model.policy.q_net_target.load_state_dict(model.policy.q_net.state_dict())
    with torch.no_grad():
        logits, _ = _heads(model, obs, actions)
        accuracy = float((logits.argmax(1) == actions).float().mean())
    return {**cfg, "cross_entropy": round(ce_sum / len(obs), 4),
            "value_huber": round(v_sum / len(obs), 4), "accuracy": round(accuracy, 4)}
