"""The UAV domain's physics: eqs. (1)-(4) and (6) and every jamming model, defined once.

This module owns every channel equation of Section II: dB conversions, the
path loss ``|d|^-alpha`` of eqs. (1) and (3), the LoS probability of eq. (2)
(fixed or elevation sigmoid) and the LoS/NLoS-averaged gain, the received CBS
power (numerator of eq. 4), a jammer's interference ``I_j = p_j |d_ju|^-alpha``,
the gate ``beta_j`` of eq. (6), the interference the SINR feels under each
jamming model (``"gated"``: the disks only; ``"physical"``: every jammer,
everywhere), the SINR of eq. (4) and the SINR floor Gamma_min of (5d). The
environment (:mod:`gdbn.datasets.channel`, :mod:`gdbn.datasets.point_channel`),
the expert (:mod:`gdbn.datasets.expert.radio`) and the localiser
(:mod:`gdbn.inference.localisation.likelihood`) call it; ``tests/test_physics.py``
fails if a channel equation is computed anywhere else.

One definition serves three array kinds: every function dispatches on its
inputs to torch (a ``torch.Tensor`` among them: the localiser, batched over
particles), numpy (an ``ndarray``: the expert's grids) or :mod:`math` (Python
and numpy scalars: the step-by-step simulator, where a numpy call per step
costs more than the equation). The operations and their order are the same
in every namespace, so the three agree to the last bit wherever the
underlying elementary functions do (``tests/test_physics.py`` checks them
against each other). torch is used only if the caller already imported it:
the simulator stays numpy-only.

Conventions (docs/design.md, "Decisions on the paper's loose ends"): the
jamming radius is horizontal; beta_LoS and beta_NLoS are losses in dB,
``g = 10^(-beta/10)``; noise power is given in dBm; the interference of the
objective (5) is the interference the SINR feels under the world's jamming
model (:func:`felt_interference_w`).
"""

from __future__ import annotations

import math
import sys
from typing import Any, NamedTuple

import numpy as np

__all__ = [
    "JAMMING_MODELS",
    "db_to_linear",
    "dbm_to_watts",
    "elevation_los_probability",
    "felt_interference_w",
    "gate",
    "gate_sq",
    "interference_w",
    "interference_w_sq",
    "linear_to_db",
    "link_gains",
    "log1p_interference_over_floor",
    "los_gain",
    "los_probability",
    "path_loss",
    "path_loss_sq",
    "received_power_w",
    "sinr_db",
    "sinr_floor_violated",
]

JAMMING_MODELS = ("gated", "physical")

# Beyond this exponent exp() overflows a float; the sigmoid's limit is 0.
_EXP_OVERFLOW = 700.0


class _Namespace(NamedTuple):
    """The elementary functions one array kind needs."""

    sqrt: Any
    log10: Any
    exp: Any
    asin: Any
    degrees: Any
    reciprocal: Any
    full_like: Any


_MATH = _Namespace(
    math.sqrt, math.log10, math.exp, math.asin, math.degrees, lambda x: 1.0 / x,
    lambda x, v: float(v),
)
_NUMPY = _Namespace(
    np.sqrt, np.log10, np.exp, np.arcsin, np.degrees, lambda x: 1.0 / x, np.full_like
)
_TORCH: _Namespace | None = None


def _torch_namespace() -> _Namespace:
    global _TORCH
    if _TORCH is None:
        import torch

        _TORCH = _Namespace(
            torch.sqrt, torch.log10, torch.exp, torch.asin, torch.rad2deg, torch.reciprocal,
            torch.full_like,
        )
    return _TORCH


# Types decided without asking torch: the simulator calls these functions a few
# times per step, and an isinstance check against torch.Tensor costs ~0.3 us.
_SCALAR_TYPES = frozenset({float, int, bool, np.float64, np.float32, np.int64, np.bool_})


def _is_tensor(x) -> bool:
    t = type(x)
    if t in _SCALAR_TYPES or t is np.ndarray:
        return False
    torch = sys.modules.get("torch")  # no tensor can exist before torch is imported
    return torch is not None and isinstance(x, torch.Tensor)


def _xp(*xs) -> _Namespace:
    """Pick the namespace of the inputs: torch for a tensor, numpy for an array, else math."""
    ns = _MATH
    for x in xs:
        t = type(x)
        if t in _SCALAR_TYPES:
            continue
        if t is np.ndarray or isinstance(x, np.ndarray):
            ns = _NUMPY
        elif _is_tensor(x):
            return _torch_namespace()
    return ns


# ------------------------------------------------------------------ units


def db_to_linear(db):
    """``10^(db/10)``, same shape as ``db`` (float, ndarray or Tensor)."""
    if _is_tensor(db):
        import torch

        return torch.pow(10.0, db / 10.0)
    return 10.0 ** (db / 10.0)


def linear_to_db(x):
    """``10 log10(x)``, same shape as ``x``."""
    return 10.0 * _xp(x).log10(x)


def dbm_to_watts(dbm):
    """Power in dBm to watts, same shape as ``dbm``."""
    return 1e-3 * db_to_linear(dbm)


# ------------------------------------------------------------- eqs. (1)-(3)


def path_loss(distance_m, exponent: float):
    """Distance-dependent factor ``|d|^-alpha`` of eqs. (1) and (3), same shape as ``distance_m``.

    Parameters
    ----------
    distance_m : float, ndarray or Tensor of shape (...)
        3-D distance.
    exponent : float
        Path-loss exponent alpha.
    """
    t = type(distance_m)
    if t is not np.ndarray and t not in _SCALAR_TYPES and _is_tensor(distance_m):
        import torch

        return torch.pow(distance_m, -float(exponent))
    return distance_m ** (-exponent)


def path_loss_sq(distance_sq_m2, exponent: float, *, reciprocal_at_2: bool = True):
    """``|d|^-alpha`` from the squared 3-D distance, ``(d^2)^(-alpha/2)``.

    Parameters
    ----------
    distance_sq_m2 : float, ndarray or Tensor of shape (...)
    exponent : float
    reciprocal_at_2 : bool
        Evaluate alpha = 2 (the paper's) as ``1 / d^2``, ~5x cheaper than a
        general power on the expert's and the localiser's hot paths (equal to
        the power up to rounding in the last bit).
    """
    if reciprocal_at_2 and exponent == 2.0:
        return _xp(distance_sq_m2).reciprocal(distance_sq_m2)
    return distance_sq_m2 ** (-0.5 * exponent)


def elevation_los_probability(distance_m, altitude_m: float, a: float, b: float):
    """Eq. (2): ``P_LoS = 1 / (1 + a exp(-b (theta - a)))``, theta the elevation in degrees.

    Parameters
    ----------
    distance_m : float, ndarray or Tensor of shape (...)
        3-D distance between the UAV and the CBS.
    altitude_m, a, b : float

    Returns
    -------
    Same type and shape as ``distance_m``.
    """
    xp = _xp(distance_m)
    theta_deg = xp.degrees(xp.asin(float(altitude_m) / distance_m))
    arg = -b * (theta_deg - a)
    if xp is _MATH and arg >= _EXP_OVERFLOW:
        # The paper's (a, b) = (150, 15) overflow exp(); the limit is P_LoS = 0.
        return 0.0
    return 1.0 / (1.0 + a * xp.exp(arg))


def los_probability(distance_m, altitude_m: float, model: str = "fixed", p_los: float = 0.9,
                    a: float = 9.61, b: float = 0.16):
    """LoS probability of the CBS-UAV link under ``model`` (``"fixed"`` or ``"elevation"``).

    ``"fixed"`` is ``p_los`` everywhere (the paper's setup), ``"elevation"``
    eq. (2). Same type and shape as ``distance_m``.
    """
    if model == "fixed":
        return _xp(distance_m).full_like(distance_m, float(p_los))
    if model == "elevation":
        return elevation_los_probability(distance_m, altitude_m, a, b)
    raise ValueError(f"model: expected 'fixed' or 'elevation', got {model!r}")


def link_gains(beta_los_db: float, beta_nlos_db: float) -> tuple[float, float]:
    """Linear gains ``(g_LoS, g_NLoS) = 10^(-beta/10)`` of the two link states."""
    return db_to_linear(-beta_los_db), db_to_linear(-beta_nlos_db)


def los_gain(p_los, g_los: float, g_nlos: float):
    """LoS/NLoS-averaged gain ``P_LoS g_LoS + (1 - P_LoS) g_NLoS``, same shape as ``p_los``."""
    return p_los * g_los + (1.0 - p_los) * g_nlos


def received_power_w(power_w, gain, path_gain):
    """CBS power received at the UAV, the numerator of eq. (4): ``p_b gain |d_bu|^-alpha``.

    ``path_gain`` is :func:`path_loss` (or :func:`path_loss_sq`) of the
    CBS-UAV distance; the result broadcasts the three inputs.
    """
    return power_w * gain * path_gain


def interference_w(power_w, distance_m, exponent: float):
    """Eq. (3): ``I_j = p_j |d_ju|^-alpha`` from the 3-D distance, broadcast shape."""
    return power_w * path_loss(distance_m, exponent)


def interference_w_sq(power_w, distance_sq_m2, exponent: float, *, reciprocal_at_2: bool = True):
    """Eq. (3) from the squared 3-D distance (see :func:`path_loss_sq`), broadcast shape."""
    return power_w * path_loss_sq(distance_sq_m2, exponent, reciprocal_at_2=reciprocal_at_2)


# ------------------------------------------------------ eq. (6), (4), (5d)


def gate(horizontal_m, radius_m):
    """beta_j of eq. (6): whether the UAV is within a jammer's horizontal radius (bool)."""
    return horizontal_m <= radius_m


def gate_sq(horizontal_sq_m2, radius_m):
    """beta_j of eq. (6) from the squared horizontal distance (bool)."""
    return horizontal_sq_m2 <= radius_m * radius_m


def felt_interference_w(interference, jammed, jamming: str):
    """Interference the SINR feels, summed over jammers (the last axis).

    Under ``"gated"`` jamming only the jammers whose disk holds the UAV count
    (``sum_j I_j beta_j``); under ``"physical"`` every jammer does
    (``sum_j I_j``). This is also the summand of objective (5)
    (docs/design.md, "Decisions on the paper's loose ends").

    Parameters
    ----------
    interference : ndarray or Tensor of shape (..., J)
        I_j of eq. (3) (zero for inactive jammers).
    jammed : bool ndarray or BoolTensor of shape (..., J)
        beta_j of eq. (6).
    jamming : {"gated", "physical"}

    Returns
    -------
    ndarray or Tensor of shape (...); a float for a 1-D numpy input.
    """
    one_point = type(interference) is np.ndarray and interference.ndim == 1
    if jamming == "physical":
        felt = interference.sum(-1)
    elif jamming == "gated":
        # one point (the simulator's step): a dot product, as it always was
        felt = interference @ jammed if one_point else (interference * jammed).sum(-1)
    else:
        raise ValueError(f"jamming: expected one of {JAMMING_MODELS}, got {jamming!r}")
    return float(felt) if one_point else felt


def sinr_db(signal_w, interference_w, noise_w):
    """Eq. (4) in dB: ``10 log10(S / (I + N))``, broadcast shape.

    ``interference_w`` is the felt interference (:func:`felt_interference_w`);
    ``noise_w`` may include interference already known (a floor).
    """
    ratio = signal_w / (interference_w + noise_w)
    if type(ratio) is float:  # the simulator's step: skip the dispatch
        return 10.0 * math.log10(ratio)
    return 10.0 * _xp(ratio).log10(ratio)


def sinr_floor_violated(sinr_db_value, sinr_min_db: float):
    """Whether constraint (5d) fails, ``Gamma < Gamma_min`` (bool, same shape)."""
    return sinr_db_value < sinr_min_db


# ----------------------------------------------- the localiser's hot path


def log1p_interference_over_floor(jammer_xy, radius_m, power_w, path_xy, base_w, altitude_m: float,
                                  exponent: float, gated: bool, dt):
    """``log(1 + beta I / floor)`` for every particle and step, shape (P, T), dtype ``dt``.

    Eqs. (3) and (6) for one hypothetical jammer per particle, the
    localiser's inner loop (torch only): the squared 3-D distances are one
    matrix product, so the expression is written out here rather than
    composed from :func:`interference_w_sq` and :func:`gate_sq` (it equals
    them up to rounding; ``tests/test_physics.py`` checks it).

    Parameters
    ----------
    jammer_xy : Tensor of shape (P, 2)
    radius_m, power_w : Tensor of shape (P,)
    path_xy : Tensor of shape (T, 2)
    base_w : Tensor of shape (T,)
        The interference-free floor.
    altitude_m, exponent : float
    gated : bool
        The world's jamming model is ``"gated"``.
    dt : torch.dtype
        Precision of the (P, T) buffers.
    """
    import torch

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
