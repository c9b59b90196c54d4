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

    Works on numpy arrays: :func:`_fly` calls :meth:`aim` at every step of
    every candidate path the agent prices (the hot path of planning), on
    batches of a few dozen rows, where a numpy operation costs a fraction of
    a torch dispatch. The tables are built with torch and handed over once,
    and the arithmetic is the same elementwise IEEE operations, so the flown
    paths equal the torch version's bit for bit.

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
        self.P, self.look = P, look
        seg_len = seg if P > 1 else torch.zeros(n, 1, dtype=_F64)
        cum = torch.cat([torch.zeros(n, 1, dtype=_F64), seg_len.cumsum(-1)], -1)
        # Rows shifted past each other: one searchsorted serves the whole batch.
        shift = (torch.arange(n, dtype=_F64) * (float(cum[:, -1].max()) + look + 1.0))[:, None]
        # The last segment of positive length of each row (lists are padded).
        idx = torch.arange(max(P - 1, 1)).expand(n, -1)
        last_k = torch.where(seg_len > 0, idx, torch.zeros_like(idx)).max(-1).values
        self.W, self.seg_len, self.cum = W.numpy(), seg_len.numpy(), cum.numpy()
        self.total = self.cum[:, -1]
        self.shift = shift.numpy()[:, 0]
        self.flat_cum = (cum + shift).reshape(-1).numpy()
        self.rows = np.arange(n)
        self.k = np.zeros(n, dtype=np.int64)  # current segment
        self.last_k = last_k.numpy()
        self.last_seg = max(P - 2, 0)
        # Each segment's start, direction and squared length, once.
        self.seg_a = self.W[:, :-1]
        self.seg_ab = self.W[:, 1:] - self.W[:, :-1]
        self.seg_l2 = (self.seg_ab * self.seg_ab).sum(-1)

    def aim(self, est: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Target point and whether it is the path's end, for estimates ``est`` (n, 2)."""
        W, rows, P = self.W, self.rows, self.P
        if P == 1:
            return W[:, 0], np.ones(len(rows), dtype=bool)
        k, last_k = self.k, self.last_k
        segs = (self.seg_a, self.seg_ab, self.seg_l2)
        # Project the estimate on the path (segments only move forward).
        for _ in range(P):
            t, d_here = _project(segs, rows, k, est)
            ahead = np.minimum(k + 1, last_k)
            _, d_next = _project(segs, rows, ahead, est)
            # Move on past a segment's end, or when the next segment is
            # nearer (a corner already cut).
            adv = (k < last_k) & ((t >= 1.0) | (d_next < d_here))
            if not adv.any():
                break
            k = k + adv
        self.k = k
        seg_len, cum, total = self.seg_len, self.cum, self.total
        s_proj = cum[rows, k] + np.clip(t, 0.0, 1.0) * seg_len[rows, k]
        # Aim at the path point lookahead_m ahead of the projection.
        s_aim = np.minimum(s_proj + self.look, total)
        at_end = s_aim >= total - 1e-12
        j = np.searchsorted(self.flat_cum, s_aim + self.shift, side="right")
        j = np.clip(j - 1 - rows * P, 0, self.last_seg)
        sl = seg_len[rows, j]
        with np.errstate(divide="ignore", invalid="ignore"):
            frac = np.where(sl > 0, (s_aim - cum[rows, j]) / np.maximum(sl, 1e-300), 0.0)
        frac = np.clip(frac, 0.0, 1.0)
        aim = W[rows, j] + frac[:, None] * (W[rows, j + 1] - W[rows, j])
        return np.where(at_end[:, None], W[:, -1], aim), at_end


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
    Without noise the attractor's prediction is ``x + alpha dt l`` exactly
    (its transition is the identity), computed in numpy like the pursuit;
    with noise the Kalman filter fuses the fixes.
    """
    process_std_m, observation_std_m, gen = noise
    x = x.numpy().copy()
    n = x.shape[0]
    alpha_dt = att.alpha * att.dt
    est, cov = x.copy(), torch.zeros(2, 2, dtype=_F64)
    done = np.zeros(n, dtype=bool)
    pos, ests, cmds = [x.copy()], [est.copy()], []
    n_steps = np.zeros(n, dtype=np.int64)
    for _ in range(max_steps):
        aim, at_end = pursuit.aim(est)
        delta = aim - est
        dist_t = _norm(delta)
        moving = (dist_t > 1e-9) & ~done
        if not moving.any():
            break
        # Full steps, except the one that lands on the end.
        arriving = at_end & (dist_t <= step)
        length = np.where(arriving, dist_t, step)
        direction = delta / np.maximum(dist_t, 1e-12)[:, None]
        command = np.where(moving[:, None], direction * (length / alpha_dt)[:, None], 0.0)
        if process_std_m > 0:
            x, est, cov = _noisy_step(att, x, est, cov, command, moving, noise)
        else:
            x = est + alpha_dt * command
            est = x
        n_steps = n_steps + moving
        done = done | (arriving & moving)
        pos.append(x.copy())
        ests.append(est.copy())
        cmds.append(command)
    if cmds:
        command3 = np.concatenate([np.stack(cmds, 1), np.zeros((n, len(cmds), 1))], -1)
        commands = torch.from_numpy(command3)
        velocity = torch.from_numpy(alpha_dt * command3 / att.dt)
    else:
        velocity = commands = torch.zeros(n, 0, 3, dtype=_F64)
    positions, estimates = torch.from_numpy(np.stack(pos, 1)), torch.from_numpy(np.stack(ests, 1))
    return Execution(positions, estimates, velocity, commands, torch.from_numpy(n_steps))


def _noisy_step(att, x, est, cov, command, moving, noise):
    """One noisy step: the flown position, the Kalman estimate from its fix, the covariance."""
    process_std_m, observation_std_m, gen = noise
    n = x.shape[0]
    cmd = torch.from_numpy(command)
    pred = att.predict(torch.from_numpy(est), cov, cmd)
    eps = torch.randn(n, 2, generator=gen, dtype=_F64) * process_std_m
    x_t = torch.from_numpy(x) + att.alpha * att.dt * cmd + eps * torch.from_numpy(moving)[:, None]
    z = x_t + torch.randn(n, 2, generator=gen, dtype=_F64) * observation_std_m
    state, _ = att.update(pred.mean, pred.cov, z)
    est = np.where(moving[:, None], state.mean.numpy(), est)
    return x_t.numpy(), est, state.cov


def _project(
    segs: tuple[np.ndarray, np.ndarray, np.ndarray],
    rows: np.ndarray,
    k: np.ndarray,
    p: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Projection parameter and distance of points ``p`` (n, 2) on segments ``k``.

    ``segs`` holds each segment's start, direction ``b - a`` and squared
    length, shaped (n, P - 1, 2), (n, P - 1, 2) and (n, P - 1).
    """
    seg_a, seg_ab, seg_l2 = segs
    a, ab, L2 = seg_a[rows, k], seg_ab[rows, k], seg_l2[rows, k]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(L2 > 0, ((p - a) * ab).sum(-1) / np.maximum(L2, 1e-300), 1.0)
    foot = a + np.clip(t, 0.0, 1.0)[:, None] * ab
    return t, _norm(p - foot)


def _norm(d: np.ndarray) -> np.ndarray:
    """Euclidean norm over the last axis, rounded as torch rounds it.

    torch's kernel fuses the multiply-adds, so ``sqrt((d * d).sum(-1))``
    differs from it in the last bit for about 8% of vectors; one torch call on
    a shared buffer keeps the flown paths equal to those of the torch pursuit
    (and the seeded flights unchanged).
    """
    return torch.linalg.vector_norm(torch.from_numpy(d), dim=-1).numpy()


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
