"""The channel seen by a jammer hypothesis: predicted SINR and its hot-path likelihood terms.

This module owns the deterministic part of the measurement model of
:class:`~gdbn.inference.localisation.JammerModel`: the path gain of eq. (3),
the SINR of eq. (4) with the gate of eq. (6) for one hypothetical jammer
(:func:`_single_jammer_sinr_db`) or a batch of several
(:func:`predicted_sinr_db`), and :func:`_log1p_felt`, the (particles x steps)
``log(1 + I / floor)`` matrix of the resample-move sweeps, written as matrix
products because it is the localiser's inner loop.

References
----------
Eqs. (3), (4) and (6); equation numbers as in docs/design.md, "Equation
numbering"; the gated jamming model of "Decisions on the paper's loose ends".
"""

from __future__ import annotations

import torch
from torch import Tensor

from gdbn.datasets.channel import Channel
from gdbn.inference.localisation._common import DTYPE

__all__ = ["predicted_sinr_db"]


def _path_gain(d2: Tensor, altitude_m: float, exponent: float) -> Tensor:
    """``(d_h^2 + H^2)^(-alpha/2)`` of eq. (3), with the common alpha = 2 as a reciprocal."""
    s = d2 + altitude_m * altitude_m
    if exponent == 2.0:
        return torch.reciprocal(s)
    return torch.pow(s, -0.5 * exponent)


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
    inter = power_w * _path_gain(d2, altitude_m, exponent)
    if gated:
        inter = torch.where(d2 <= radius_m * radius_m, inter, 0.0)
    return 10.0 * torch.log10(signal_w / (base_w + inter))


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
    inter = power_w[..., None, :] * _path_gain(d2, channel.altitude_m, channel.exponent)
    if channel.gated:
        inter = torch.where(d2 <= (radius_m * radius_m)[..., None, :], inter, 0.0)
    floor = torch.as_tensor(channel.noise_w, dtype=DTYPE)
    if extra_interference_w is not None:
        floor = floor + torch.as_tensor(extra_interference_w, dtype=DTYPE)
    return 10.0 * torch.log10(signal_w / (inter.sum(-1) + floor))


def _log1p_felt(
    jammer_xy: Tensor,
    radius_m: Tensor,
    power_w: Tensor,
    path_xy: Tensor,
    base_w: Tensor,
    altitude_m: float,
    exponent: float,
    gated: bool,
    dt: torch.dtype,
) -> Tensor:
    """``log(1 + beta I / floor)`` for every particle and step, shape (P, T), dtype ``dt``.

    Parameters
    ----------
    jammer_xy : Tensor of shape (P, 2)
    radius_m, power_w : Tensor of shape (P,)
    path_xy : Tensor of shape (T, 2)
    base_w : Tensor of shape (T,)
        The interference-free floor.
    altitude_m, exponent, gated
        The channel's (see :func:`_single_jammer_sinr_db`).
    dt : torch.dtype
        Precision of the (P, T) buffers.

    References
    ----------
    Eqs. (3), (4) and (6).
    """
    n_steps = path_xy.shape[0]
    # Squared 3-D distances as one matrix product, in coordinates centred on
    # the block (so float32 loses nothing to cancellation):
    # d^2 + H^2 = [jx, jy, |j|^2 + H^2, 1] . [-2 px, -2 py, 1, |p|^2].
    origin = path_xy.mean(0)
    pc = path_xy - origin
    jc = jammer_xy - origin
    h2 = altitude_m * altitude_m
    ones_p = torch.ones(jc.shape[0], 1, dtype=jc.dtype)
    right = torch.cat(
        [-2.0 * pc.T, torch.ones(1, n_steps, dtype=pc.dtype), (pc * pc).sum(-1)[None]]
    )
    j2 = (jc * jc).sum(-1, keepdim=True)
    if exponent == 2.0:
        # I / floor = p / ((d^2 + H^2) floor): fold p and the floor into the product.
        left = torch.cat([jc, j2 + h2, ones_p], -1) / power_w[:, None]
        felt = (left.to(dt) @ (right * base_w).to(dt)).reciprocal_()
    else:
        left = torch.cat([jc, j2 + h2, ones_p], -1)
        felt = (left.to(dt) @ right.to(dt)).pow_(-0.5 * exponent)
        felt.mul_(power_w.to(dt)[:, None]).div_(base_w.to(dt))
    if gated:
        # beta_j = [d^2 <= r^2] as arithmetic (boolean where/masked_fill are
        # several times slower on CPU): outside = sign(max(d^2 - r^2, 0)).
        gate_left = torch.cat([jc, j2 - (radius_m * radius_m)[:, None], ones_p], -1)
        outside = (gate_left.to(dt) @ right.to(dt)).clamp_(min=0.0).sign_()
        felt.addcmul_(felt, outside, value=-1.0)
    return felt.log1p_()
