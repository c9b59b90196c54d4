"""Discrete compass headings for tabular agents flying :class:`~gdbn.datasets.env.UavJammingEnv`.

This module owns :class:`DiscreteHeadingWrapper`, the Gymnasium action
wrapper that turns the environment's heading vector into a choice among
``n`` compass headings (optionally plus "hold position").
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

__all__ = ["DiscreteHeadingWrapper"]


class DiscreteHeadingWrapper(gym.ActionWrapper, gym.utils.RecordConstructorArgs):
    """Choose among ``n_headings`` compass headings instead of a heading vector.

    Action ``k < n_headings`` is the full step at angle ``2 pi k / n_headings``
    counter-clockwise from +x (with 8 headings: E, NE, N, NW, W, SW, S, SE);
    with ``include_hold`` the extra action ``n_headings`` holds position.
    Components that are zero up to rounding are set to exactly zero, so the
    axis headings move along the grid of ``step_m``.

    Parameters
    ----------
    env : gymnasium.Env
        A :class:`UavJammingEnv` (possibly wrapped).
    n_headings : int
        Number of headings, at least 3.
    include_hold : bool
        Whether to add a "hold position" action.

    Attributes
    ----------
    headings : ndarray of shape (n_actions, 2)
        The heading vector of every action.
    """

    def __init__(self, env: gym.Env, n_headings: int = 8, include_hold: bool = False):
        if isinstance(n_headings, bool) or not isinstance(n_headings, (int, np.integer)):
            raise ValueError(f"n_headings: expected an integer >= 3, got {n_headings!r}")
        if n_headings < 3:
            raise ValueError(f"n_headings: expected an integer >= 3, got {n_headings}")
        gym.utils.RecordConstructorArgs.__init__(
            self, n_headings=int(n_headings), include_hold=bool(include_hold)
        )
        gym.ActionWrapper.__init__(self, env)
        angles = 2.0 * np.pi * np.arange(int(n_headings)) / int(n_headings)
        headings = np.stack([np.cos(angles), np.sin(angles)], axis=-1)
        headings[np.abs(headings) < 1e-12] = 0.0
        if include_hold:
            headings = np.vstack([headings, np.zeros((1, 2))])
        headings.setflags(write=False)
        self.headings = headings
        self.action_space = gym.spaces.Discrete(len(headings))

    def action(self, action: Any) -> np.ndarray:
        """Map a discrete action to its heading vector, shape (2,)."""
        k = int(action)
        if k != action or not 0 <= k < len(self.headings):
            raise ValueError(
                f"action: expected an integer in [0, {len(self.headings) - 1}], got {action!r}"
            )
        return self.headings[k].copy()

