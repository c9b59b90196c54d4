"""The velocity-letter level of Dictionary 2: a GDBN over a velocity word's letters.

This module owns :class:`MotionLetters`, the plain GDBN whose growing neural
gas learns the velocity letters ``l^v`` of the expert's words, its table the
letter transitions and its levels the per-letter velocity dynamics; the
motion dictionary holds one as ``letters_`` and runs its filter on velocity
words. See ``docs/design.md``, "Layering".
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from gdbn.base import GDBN

__all__ = ["MotionLetters", "velocity_features"]


def velocity_features(sequence: Any) -> torch.Tensor:
    """Horizontal velocities of a velocity word.

    Parameters
    ----------
    sequence : array-like of shape (T, 2) or (T, 3)
        Velocity letters in m/s.

    Returns
    -------
    Tensor of float64 of shape (T, 2)
        ``[v_x, v_y]`` (``v_z = 0`` at the fixed altitude carries no
        information and would make every covariance singular).
    """
    v = torch.as_tensor(np.asarray(sequence, dtype=np.float64))
    if v.dim() != 2 or v.shape[1] not in (2, 3):
        raise ValueError(
            f"sequence must be a velocity word of shape (T, 2) or (T, 3); got {tuple(v.shape)}"
        )
    return v[:, :2].clone()


class MotionLetters(GDBN):
    """The velocity-letter level of Dictionary 2 as a GDBN.

    A raw sequence is a velocity word in the leg frame, shape (T, 2) or
    (T, 3) ``[v_x, v_y (, v_z)]`` in m/s; its generalized state is the
    horizontal velocity ``[v_x, v_y]`` (``v_z = 0`` at the fixed altitude, so
    it carries no information and would make every covariance singular). The
    growing neural gas learns the letters ``l^v``, the base class the letter
    transition table and the per-letter dynamics.

    Parameters
    ----------
    **kwargs
        :class:`~gdbn.base.GDBN` parameters (``max_letters``, ``reg_covar``,
        ``random_state``, ...).

    References
    ----------
    Krayani et al., Dictionary 2: ``l_i^v = [v_x^i, v_y^i, v_z^i]``.
    """

    def letter_features(self, sequence: Any) -> torch.Tensor:
        """Horizontal velocities of a velocity word (:func:`velocity_features`).

        Parameters
        ----------
        sequence : array-like of shape (T, 2) or (T, 3)
            Velocity letters in m/s.

        Returns
        -------
        Tensor of float64 of shape (T, 2)
        """
        return velocity_features(sequence)
