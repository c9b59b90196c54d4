"""Moving and switching jammers in the particle state, and the jammer type a tracker believes.

This module owns the opt-in extensions of issue 13 to the localiser's
hypothesis ``theta_j = (q_j, r_j, p_j)``:

- **motion**: with a speed prior ``(lo, hi) != (0, 0)`` every particle also
  carries a ground velocity ``v`` (m/s; speed uniform in ``[lo, hi]``,
  heading uniform, as :class:`gdbn.datasets.world.JammerPrior` draws them).
  A particle's ``jammer_xy`` is the jammer's position at its tracker's
  reference step; an observation at step ``s`` sees the jammer at
  ``q + v (s - s_ref) dt`` (constant velocity, ``dt`` the scenario's
  ``step_duration_s``). Between blocks the particles are propagated to the
  block's last step with a small Gaussian process noise (the SMC's
  propagate step), so the estimate is the position now;
- **switch-on time**: with ``switching=True`` a jammer first felt at step
  ``S`` (its tracker's spawn step) switched on at an unknown step
  ``a ~ Uniform[0, S]``; observations before ``a`` see no jammer. The
  likelihood marginalises ``a`` exactly: it is piecewise constant between
  the pre-``S`` observation steps, so it is a ``logsumexp`` over the splits
  of the sorted pre-``S`` observations into "not yet on" and "on", weighted
  by the gap lengths. A clear pass at a spot before the jammer switched on
  therefore does not count against a hypothesis there;
- **type report**: the posterior over the prior's radius and power classes,
  and the most probable ``(radius, power)`` type with its probability.

The general likelihood here is written directly on (particles x steps)
tensors in float64 (the jammer's position differs per step, which the
matrix-product form of :func:`gdbn.datasets.physics.log1p_interference_over_floor`
cannot express); with the options off the localiser never calls it.

References
----------
Eqs. (3), (4), (6) and (19), numbered as in docs/design.md, "Equation
numbering"; moving and switching jammers in docs/design.md, "Worlds".
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch
from torch import Tensor

from gdbn.datasets import physics
from gdbn.inference.localisation._common import DTYPE, LocalisationError

__all__: list[str] = []


def check_speed_prior(speed_prior_mps: Any) -> tuple[float, float]:
    """Validate a speed range ``(lo, hi)`` in m/s, ``0 <= lo <= hi < inf``."""
    try:
        lo, hi = (float(v) for v in speed_prior_mps)
    except (TypeError, ValueError):
        raise LocalisationError(
            f"speed_prior_mps: expected a pair (lo, hi) of speeds in m/s, got {speed_prior_mps!r}"
        ) from None
    if not (math.isfinite(hi) and 0.0 <= lo <= hi):
        raise LocalisationError(
            f"speed_prior_mps: expected 0 <= lo <= hi < inf, got {speed_prior_mps!r}"
        )
    return lo, hi


def sample_velocity(n: int, speed: tuple[float, float], generator: torch.Generator) -> Tensor:
    """Draw ``n`` velocities, shape (n, 2): speed uniform in ``speed``, heading uniform."""
    lo, hi = speed
    s = lo + (hi - lo) * torch.rand(n, generator=generator, dtype=DTYPE)
    heading = 2.0 * math.pi * torch.rand(n, generator=generator, dtype=DTYPE)
    return torch.stack([s * torch.cos(heading), s * torch.sin(heading)], -1)


def log_prior_velocity(v: Tensor, speed: tuple[float, float]) -> Tensor:
    """Log density of velocities (P, 2) -> (P,) under :func:`sample_velocity`'s prior.

    A uniform speed on ``[lo, hi]`` with a uniform heading has the planar
    density ``1 / (2 pi |v| (hi - lo))`` on the annulus; a degenerate range
    (``lo == hi``) is a ring, on which the walk's proposals never land, so it
    is treated as the thin annulus ``[lo - 0.05, lo + 0.05]`` m/s.
    """
    lo, hi = speed
    if hi - lo < 0.1:
        mid = 0.5 * (lo + hi)
        lo, hi = max(mid - 0.05, 0.0), mid + 0.05
    s = torch.linalg.vector_norm(v, dim=-1)
    inside = (s >= lo) & (s <= hi)
    dens = -torch.log(2.0 * math.pi * (hi - lo) * s.clamp_min(1e-9))
    return torch.where(inside, dens, -math.inf)


def switch_split_log_weights(pre_steps: np.ndarray, spawn_step: int) -> Tensor:
    """Log prior mass of each split of the sorted pre-spawn steps, shape (m + 1,).

    Split ``k`` (``k`` observations not yet jammed, the rest jammed) holds the
    switch-on steps ``a`` in ``(s_k, s_{k+1}]`` (``s_0 = 0``,
    ``s_{m+1} = spawn_step``) under ``a ~ Uniform[0, spawn_step]``.
    """
    edges = np.concatenate([[0.0], np.sort(pre_steps).astype(float), [float(spawn_step)]])
    gaps = np.clip(np.diff(edges), 0.0, None)
    total = float(gaps.sum())
    if total <= 0.0:
        out = np.full(len(gaps), -np.inf)
        out[0] = 0.0
        return torch.from_numpy(out)
    with np.errstate(divide="ignore"):
        return torch.from_numpy(np.log(gaps / total))


def dynamic_log_likelihood(
    model,
    jammer_xy: Tensor,
    radius_m: Tensor,
    power_w: Tensor,
    velocity: Tensor | None,
    path_xy: Tensor,
    sinr_db: Tensor,
    signal_w: Tensor,
    base_w: Tensor,
    steps: np.ndarray,
    ref_step: int,
    dt_s: float,
    spawn_step: int | None,
) -> Tensor:
    """Log-likelihood (P,) of observations for moving and/or switching jammer particles.

    Parameters
    ----------
    model : JammerModel
    jammer_xy : Tensor of shape (P, 2)
        Positions at ``ref_step``.
    radius_m, power_w : Tensor of shape (P,)
    velocity : Tensor of shape (P, 2) or None
        m/s; None for static jammers.
    path_xy : Tensor of shape (T, 2)
    sinr_db, signal_w, base_w : Tensor of shape (T,)
    steps : ndarray of shape (T,)
        The observations' time steps.
    ref_step : int
    dt_s : float
        Duration of one step in seconds.
    spawn_step : int or None
        The tracker's first jammed contact: the switch-on time is
        marginalised over ``[0, spawn_step]`` (None: always on).

    Returns
    -------
    Tensor of shape (P,), float64
    """
    steps = np.asarray(steps)
    if velocity is None:
        pos = jammer_xy[:, None, :]  # (P, 1, 2)
    else:
        offs = torch.from_numpy((steps - ref_step).astype(float) * dt_s)  # (T,)
        pos = jammer_xy[:, None, :] + velocity[:, None, :] * offs[:, None]  # (P, T, 2)
    mu = model.sinr_db(path_xy, pos, radius_m[:, None], power_w[:, None], signal_w, base_w)
    terms = model.log_likelihood_terms(sinr_db, mu)  # (P, T)
    if spawn_step is None:
        return terms.sum(-1)
    pre = np.flatnonzero(steps < spawn_step)
    if pre.size == 0:
        return terms.sum(-1)
    post = np.flatnonzero(steps >= spawn_step)
    order = pre[np.argsort(steps[pre], kind="stable")]
    nominal = model.log_likelihood_terms(
        sinr_db[order], physics.sinr_db(signal_w[order], torch.zeros(()), base_w[order])
    )  # (m,)
    on = terms[:, order]  # (P, m)
    zero = torch.zeros(on.shape[0], 1, dtype=DTYPE)
    off_cum = torch.cat([torch.zeros(1, dtype=DTYPE), torch.cumsum(nominal, 0)])  # (m + 1,)
    on_cum = torch.cat([zero, torch.cumsum(on, 1)], 1)  # (P, m + 1)
    # split k: the first k pre-spawn observations off, the others on
    split = off_cum[None, :] + (on_cum[:, -1:] - on_cum)
    lw = switch_split_log_weights(steps[pre], spawn_step)
    return terms[:, post].sum(-1) + torch.logsumexp(split + lw[None, :], -1)


def type_summary(weights: Tensor, radius_m: Tensor, power_w: Tensor, model) -> dict:
    """Posterior over the jammer types of the prior, for one tracker's estimate.

    Parameters
    ----------
    weights : Tensor of shape (P,)
        Normalised particle weights.
    radius_m, power_w : Tensor of shape (P,)
    model : JammerModel
        Its ``radius_prior`` and ``power_prior`` define the type set.

    Returns
    -------
    dict
        ``power_probs`` and ``radius_probs`` {value: probability} for discrete
        priors (``power_mean_w`` / ``radius_mean_m`` otherwise), and ``type``:
        ``radius_m``, ``power_w`` (the most probable class of each discrete
        prior, the posterior mean of a continuous one) and ``probability``
        (the joint posterior probability of that discrete class pair; 1.0
        for an axis whose prior is continuous).
    """
    out: dict[str, Any] = {}
    match = {}
    best = {}
    for name, prior, vals, unit in (
        ("power", model.power_prior, power_w, "w"),
        ("radius", model.radius_prior, radius_m, "m"),
    ):
        if prior.kind == "discrete":
            m = torch.isclose(vals[:, None], prior.values)  # (P, K)
            probs = (weights[:, None] * m).sum(0)
            out[f"{name}_probs"] = {
                float(v): float(q) for v, q in zip(prior.values, probs, strict=True)
            }
            j = int(torch.argmax(probs))
            best[name] = float(prior.values[j])
            match[name] = m[:, j]
        else:
            mean = float((weights * vals).sum())
            out[f"{name}_mean_{unit}"] = mean
            best[name] = mean
            match[name] = torch.ones_like(vals, dtype=torch.bool)
    joint = float((weights * (match["power"] & match["radius"])).sum())
    out["type"] = {"radius_m": best["radius"], "power_w": best["power"], "probability": joint}
    return out
