"""Execution: flying paths through the Kalman attractor of eq. (14), closed loop.

This module owns :class:`Execution` (a flown path's positions, estimates and
velocity letters) and the closed-loop flight of Dictionary 2
(:class:`ExecutionMixin`, mixed into
:class:`~gdbn.models.motion.MotionDictionary`): pure pursuit along the path
picks the attractor's target at every step, the velocity letter points at
it and :class:`~gdbn.kalman.AttractorKalman` moves (and, with noise, filters)
the position. Equation numbers as in ``docs/design.md``, "Equation
numbering".
"""

from __future__ import annotations

import math
import numbers
from typing import Any, NamedTuple

import numpy as np
import torch

from gdbn._checks import check_is_fitted, check_scalar
from gdbn.kalman import AttractorKalman
from gdbn.models.motion.candidates import CandidatePaths
from gdbn.models.motion.geometry import _F64, _numpy

__all__ = ["Execution", "ExecutionMixin"]

_FITTED = ("tokens_", "token_probs_", "word_heights_", "word_probs_", "letters_")


class Execution(NamedTuple):
    """A path flown through the Kalman attractor (eq. 14).

    Attributes
    ----------
    positions : Tensor of shape (..., T + 1, 2)
        Flown positions, the start included; after arriving a path repeats
        its last position.
    estimates : Tensor of shape (..., T + 1, 2)
        Filtered position estimates (equal to ``positions`` without noise).
    velocity_letters : Tensor of shape (..., T, 3)
        Flown velocities ``[v_x, v_y, v_z]`` in m/s (``v_z = 0``).
    commands : Tensor of shape (..., T, 3)
        Attractor letters ``l_t^v``, the flown velocity divided by ``alpha``.
    n_steps : LongTensor of shape (...)
        Steps taken until arrival.
    """

    positions: torch.Tensor
    estimates: torch.Tensor
    velocity_letters: torch.Tensor
    commands: torch.Tensor
    n_steps: torch.Tensor


class ExecutionMixin:
    """Closed-loop execution of :class:`~gdbn.models.motion.MotionDictionary`.

    Reads the dictionary's ``alpha``, ``process_cov_``, ``step_m_`` and
    ``step_duration_s_``; ``word_path`` comes from the dictionary.
    """

    def attractor(
        self, process_std_m: float = 0.0, observation_std_m: float = 0.5
    ) -> AttractorKalman:
        """Build the Kalman attractor of eq. (14) at the demonstrations' step duration.

        Parameters
        ----------
        process_std_m : float
            Standard deviation of ``eps_t`` per axis (0: the fitted
            ``process_cov_``).
        observation_std_m : float
            Standard deviation of a position fix per axis.

        Returns
        -------
        AttractorKalman
        """
        check_is_fitted(self, _FITTED)
        Q = self.process_cov_ if process_std_m <= 0 else process_std_m**2
        return AttractorKalman(
            alpha=float(self.alpha),
            dt=self.step_duration_s_,
            process_cov=Q,
            observation_cov=max(observation_std_m, 1e-6) ** 2,
            dim=2,
        )

    def execute(
        self,
        path: Any,
        start_xy: Any = None,
        *,
        step_m: float | None = None,
        lookahead_m: float | None = None,
        process_std_m: float = 0.0,
        observation_std_m: float = 0.5,
        seed: int = 0,
        max_steps: int | None = None,
    ) -> Execution:
        """Fly polylines through the Kalman attractor, closed loop.

        At every step the attractor's target is the path's next waypoint: the
        point ``lookahead_m`` ahead of the projection of the current position
        estimate on the path (pure pursuit). The velocity letter points at it,
        ``l_t = (step / (alpha dt)) * unit(target - x_hat_t)``, so the flown
        step ``alpha l_t dt`` has length ``step_m`` (shorter only on arrival).
        Aiming at the path itself rather than integrating the word's letters
        open loop keeps quantisation and noise errors from accumulating; the
        corners of the path are cut by at most about ``lookahead_m``
        (``lookahead_m^2 / (8 R)`` on an arc of radius ``R``). With ``process_std_m > 0`` the true
        position gets ``eps_t ~ N(0, process_std_m^2 I)`` and a position fix
        of standard deviation ``observation_std_m`` at every step, which the
        Kalman filter fuses into the estimate that steers.

        Parameters
        ----------
        path : Tensor of shape (P, 2) or (n, P, 2), a list of (P_i, 2), or int
            Waypoints (world frame), e.g. :attr:`CandidatePaths.paths` (a
            list is padded with its last points); an int is a word, flown
            along its profile in its jammer frame (:meth:`word_path`).
        start_xy : Tensor of shape (2,) or (n, 2), optional
            Start (the first waypoint by default).
        step_m : float, optional
            Flown step (the demonstrations' by default).
        lookahead_m : float, optional
            Pure-pursuit lookahead along the path (``2 * step_m`` by default).
        process_std_m : float
            Process noise of the flown position (0: deterministic).
        observation_std_m : float
            Position-fix noise when ``process_std_m > 0``.
        seed : int
            Seed of the noise.
        max_steps : int, optional
            Step cap (1.5 times the longest path in steps by default).

        Returns
        -------
        Execution

        References
        ----------
        Krayani et al., eq. (14).
        """
        check_is_fitted(self, _FITTED)
        if isinstance(path, numbers.Integral) and not isinstance(path, bool):
            path = self.word_path(int(path))
        W, single = _as_waypoints(path)
        n = W.shape[0]
        step = self.step_m_ if step_m is None else float(step_m)
        check_scalar(step, "step_m", numbers.Real, low=0.0, include_low=False)
        look = 2.0 * step if lookahead_m is None else float(lookahead_m)
        check_scalar(look, "lookahead_m", numbers.Real, low=0.0)
        check_scalar(process_std_m, "process_std_m", numbers.Real, low=0.0)
        start = W[:, 0] if start_xy is None else torch.from_numpy(_numpy(start_xy))
        x = start.expand(n, 2).clone()
        seg = torch.linalg.vector_norm(W[:, 1:] - W[:, :-1], dim=-1)
        if max_steps is None:
            far = torch.linalg.vector_norm(W[:, 0] - x, dim=-1)
            max_steps = int(math.ceil(1.5 * float((seg.sum(-1) + far).max()) / step)) + 10
        att = self.attractor(process_std_m, observation_std_m)
        noise = (process_std_m, observation_std_m, torch.Generator().manual_seed(int(seed)))
        out = _fly(_Pursuit(W, seg, look), att, x, step, int(max_steps), noise)
        if single:
            out = Execution(*(v[0] for v in out))
        return out


class _Pursuit:
    """Pure pursuit along a batch of polylines: where the attractor aims next.

    Parameters
    ----------
    W : Tensor of shape (n, P, 2)
        Waypoints (lists padded with their last point).
    seg : Tensor of shape (n, P - 1)
        Segment lengths.
    look : float
        Lookahead along the path, in metres.
    """

    def __init__(self, W: torch.Tensor, seg: torch.Tensor, look: float):
        n, P, _ = W.shape
        self.W, self.P, self.look = W, P, look
        self.rows = torch.arange(n)
        self.seg_len = seg if P > 1 else torch.zeros(n, 1, dtype=_F64)
        self.cum = torch.cat([torch.zeros(n, 1, dtype=_F64), self.seg_len.cumsum(-1)], -1)
        self.total = self.cum[:, -1]
        # Rows shifted past each other: one searchsorted serves the whole batch.
        self.shift = (torch.arange(n, dtype=_F64) * (float(self.total.max()) + look + 1.0))[:, None]
        self.flat_cum = (self.cum + self.shift).reshape(-1).contiguous()
        self.k = torch.zeros(n, dtype=torch.long)  # current segment
        # The last segment of positive length of each row (lists are padded).
        idx = torch.arange(max(P - 1, 1)).expand(n, -1)
        self.last_k = torch.where(self.seg_len > 0, idx, torch.zeros_like(idx)).max(-1).values
        self.last_seg = max(P - 2, 0)

    def aim(self, est: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Target point and whether it is the path's end, for estimates ``est`` (n, 2)."""
        W, rows, P = self.W, self.rows, self.P
        if P == 1:
            return W[:, 0], torch.ones(len(rows), dtype=torch.bool)
        k, last_k = self.k, self.last_k
        # Project the estimate on the path (segments only move forward).
        for _ in range(P):
            t, d_here = _project(W, rows, k, est)
            ahead = torch.minimum(k + 1, last_k)
            _, d_next = _project(W, rows, ahead, est)
            # Move on past a segment's end, or when the next segment is
            # nearer (a corner already cut).
            adv = (k < last_k) & ((t >= 1.0) | (d_next < d_here))
            if not adv.any():
                break
            k = k + adv.long()
        self.k = k
        seg_len, cum, total = self.seg_len, self.cum, self.total
        s_proj = cum[rows, k] + t.clamp(0.0, 1.0) * seg_len[rows, k]
        # Aim at the path point lookahead_m ahead of the projection.
        s_aim = torch.minimum(s_proj + self.look, total)
        at_end = s_aim >= total - 1e-12
        j = torch.searchsorted(self.flat_cum, (s_aim + self.shift[:, 0]).contiguous(), right=True)
        j = (j - 1 - rows * P).clamp(0, self.last_seg)
        sl = seg_len[rows, j]
        frac = torch.where(
            sl > 0, (s_aim - cum[rows, j]) / sl.clamp_min(1e-300), torch.zeros_like(sl)
        ).clamp(0.0, 1.0)
        aim = W[rows, j] + frac[:, None] * (W[rows, j + 1] - W[rows, j])
        return torch.where(at_end[:, None], W[:, -1], aim), at_end


def _fly(
    pursuit: _Pursuit,
    att: AttractorKalman,
    x: torch.Tensor,
    step: float,
    max_steps: int,
    noise: tuple[float, float, torch.Generator],
) -> Execution:
    """Closed-loop flight of eq. (14) toward the pursuit's aim, batched over n paths.

    ``x`` (n, 2) is the start; ``noise`` is ``(process_std_m,
    observation_std_m, generator)`` (no noise when ``process_std_m == 0``).
    """
    process_std_m, observation_std_m, gen = noise
    n = x.shape[0]
    alpha_dt = att.alpha * att.dt
    est, cov = x.clone(), torch.zeros(2, 2, dtype=_F64)
    done = torch.zeros(n, dtype=torch.bool)
    hist: dict[str, list] = {"pos": [x.clone()], "est": [est.clone()], "vel": [], "cmd": []}
    n_steps = torch.zeros(n, dtype=torch.long)
    zero = torch.zeros(n, 1, dtype=_F64)
    for _ in range(max_steps):
        aim, at_end = pursuit.aim(est)
        delta = aim - est
        dist_t = torch.linalg.vector_norm(delta, dim=-1)
        moving = (dist_t > 1e-9) & ~done
        if not moving.any():
            break
        # Full steps, except the one that lands on the end.
        arriving = at_end & (dist_t <= step)
        length = torch.where(arriving, dist_t, torch.full_like(dist_t, step))
        direction = delta / dist_t.clamp_min(1e-12)[:, None]
        command = torch.where(
            moving[:, None], direction * (length / alpha_dt)[:, None], torch.zeros_like(delta)
        )
        pred = att.predict(est, cov, command)
        if process_std_m > 0:
            eps = torch.randn(n, 2, generator=gen, dtype=_F64) * process_std_m
            x = x + alpha_dt * command + eps * moving[:, None]
            z = x + torch.randn(n, 2, generator=gen, dtype=_F64) * observation_std_m
            state, _ = att.update(pred.mean, pred.cov, z)
            est = torch.where(moving[:, None], state.mean, est)
            cov = state.cov
        else:
            x = pred.mean
            est = pred.mean
        n_steps = n_steps + moving.long()
        done = done | (arriving & moving)
        hist["pos"].append(x.clone())
        hist["est"].append(est.clone())
        hist["vel"].append(torch.cat([alpha_dt * command / att.dt, zero], -1))
        hist["cmd"].append(torch.cat([command, zero], -1))
    if hist["vel"]:
        velocity, commands = torch.stack(hist["vel"], 1), torch.stack(hist["cmd"], 1)
    else:
        velocity = commands = torch.zeros(n, 0, 3, dtype=_F64)
    positions, estimates = torch.stack(hist["pos"], 1), torch.stack(hist["est"], 1)
    return Execution(positions, estimates, velocity, commands, n_steps)


def _project(
    W: torch.Tensor, rows: torch.Tensor, k: torch.Tensor, p: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Projection parameter and distance of points ``p`` (n, 2) on segments ``k`` of ``W``."""
    a, ab = W[rows, k], W[rows, k + 1] - W[rows, k]
    L2 = (ab * ab).sum(-1)
    t = torch.where(L2 > 0, ((p - a) * ab).sum(-1) / L2.clamp_min(1e-300), torch.ones_like(L2))
    foot = a + t.clamp(0.0, 1.0)[:, None] * ab
    return t, torch.linalg.vector_norm(p - foot, dim=-1)


def _as_waypoints(path: Any) -> tuple[torch.Tensor, bool]:
    if isinstance(path, CandidatePaths):
        path = path.paths
    if isinstance(path, (list, tuple)):
        items = [torch.as_tensor(np.asarray(p, dtype=np.float64)) for p in path]
        if not items or any(p.dim() != 2 or p.shape[-1] != 2 or p.shape[0] < 1 for p in items):
            raise ValueError("path: a list of waypoint arrays, each of shape (P_i, 2)")
        P = max(p.shape[0] for p in items)
        W = torch.stack([torch.cat([p, p[-1:].expand(P - p.shape[0], 2)]) for p in items])
        return W, False
    W = torch.as_tensor(np.asarray(path, dtype=np.float64))
    if W.dim() == 2:
        W, single = W.unsqueeze(0), True
    else:
        single = False
    if W.dim() != 3 or W.shape[-1] != 2 or W.shape[1] < 1 or not torch.isfinite(W).all():
        raise ValueError(
            f"path must be finite waypoints of shape (P, 2) or (n, P, 2); got {tuple(W.shape)}"
        )
    return W, single
