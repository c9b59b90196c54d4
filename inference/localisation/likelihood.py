"""The channel seen by a jammer hypothesis: predicted SINR and its hot-path likelihood terms.

This module owns the deterministic part of the measurement model of
:class:`~gdbn.inference.localisation.JammerModel`: the SINR of eq. (4) with
the gate of eq. (6) for one hypothetical jammer
(:func:`_single_jammer_sinr_db`) or a batch of several
(:func:`predicted_sinr_db`), and re-exports :func:`_log1p_felt`, the
(particles x steps) ``log(1 + I / floor)`` matrix of the resample-move
sweeps. The equations are :mod:`gdbn.datasets.physics`'s, on tensors
batched over particles.

References
----------
Eqs. (3), (4) and (6); equation numbers as in docs/design.md, "Equation
numbering"; the gated jamming model of "Decisions on the paper's loose ends".
"""

from __future__ import annotations

import torch
from torch import Tensor

from gdbn.datasets import physics
from gdbn.datasets.channel import Channel
from gdbn.inference.localisation._common import DTYPE

__all__ = ["predicted_sinr_db"]


def _single_jammer_sinr_db(
    path_xy: Tensor,
    jammer_xy: Tensor,
    radius_m: Tensor,
    power_w: Tensor,
    signal_w: Tensor,
    base_w: Tensor,
    altitude_m: float,
    exponent: float,
    gated: bool,
) -> Tensor:
    """SINR in dB along a path with one hypothetical jammer on top of a known floor.

    Broadcasting follows Pyro's plate convention: the path's step dimension is
    the rightmost batch dimension, so ``jammer_xy`` of shape (P, 1, 2) (or
    (2,)) against ``path_xy`` of shape (T, 2) gives (P, T) (or (T,)).

    Parameters
    ----------
    path_xy : Tensor of shape (T, 2)
    jammer_xy : Tensor of shape (..., 2)
    radius_m, power_w : Tensor of shape (...)
    signal_w, base_w : Tensor of shape (T,)
        Received CBS power and the interference-free floor (noise plus the
        other jammers' interference) at each step.

    References
    ----------
    Eqs. (3), (4) and (6).
    """
    dx = path_xy[..., 0] - jammer_xy[..., 0]
    dy = path_xy[..., 1] - jammer_xy[..., 1]
    d2 = dx * dx + dy * dy
    inter = physics.interference_w_sq(power_w, d2 + altitude_m * altitude_m, exponent)
    if gated:
        inter = torch.where(physics.gate_sq(d2, radius_m), inter, 0.0)
    return physics.sinr_db(signal_w, inter, base_w)


def predicted_sinr_db(
    channel: Channel,
    path_xy: Tensor,
    jammer_xy: Tensor,
    radius_m: Tensor,
    power_w: Tensor,
    *,
    signal_w: Tensor | None = None,
    extra_interference_w: Tensor | None = None,
) -> Tensor:
    """Predicted SINR along a path for batches of jammer hypotheses, in one torch expression.

    Parameters
    ----------
    channel : Channel
        Mission channel (CBS, altitude, path loss, noise, jamming model); its
        own jammers are ignored.
    path_xy : Tensor of shape (T, 2)
        UAV positions.
    jammer_xy : Tensor of shape (..., J, 2)
        J hypothetical jammers per leading index (e.g. particles ``(P, J, 2)``).
    radius_m, power_w : Tensor of shape (..., J)
    signal_w : Tensor of shape (T,), optional
        Received CBS power at the path points (computed when omitted).
    extra_interference_w : Tensor of shape (T,), optional
        Interference already known to be felt (added to the noise floor).

    Returns
    -------
    Tensor of shape (..., T)
        SINR in dB.

    References
    ----------
    Eqs. (3), (4) and (6); the gate follows ``channel.gated``.
    """
    path_xy = torch.as_tensor(path_xy, dtype=DTYPE)
    jammer_xy = torch.as_tensor(jammer_xy, dtype=DTYPE)
    radius_m = torch.as_tensor(radius_m, dtype=DTYPE)
    power_w = torch.as_tensor(power_w, dtype=DTYPE)
    if signal_w is None:
        signal_w = channel.signal_w(path_xy)
    uav = path_xy[:, None, :]  # (T, 1, 2) against jammers (..., 1, J, 2)
    diff = uav - jammer_xy[..., None, :, :]
    d2 = (diff * diff).sum(-1)  # (..., T, J)
    h2 = channel.altitude_m * channel.altitude_m
    inter = physics.interference_w_sq(power_w[..., None, :], d2 + h2, channel.exponent)
    if channel.gated:
        inter = torch.where(physics.gate_sq(d2, radius_m[..., None, :]), inter, 0.0)
    floor = torch.as_tensor(channel.noise_w, dtype=DTYPE)
    if extra_interference_w is not None:
        floor = floor + torch.as_tensor(extra_interference_w, dtype=DTYPE)
    return physics.sinr_db(signal_w, inter.sum(-1), floor)


# The localiser's inner loop lives with the other channel equations.
_log1p_felt = physics.log1p_interference_over_floor
