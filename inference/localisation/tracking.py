"""The localiser's side of moving and switching jammers: settings, propagation, positions now.

This module owns the mixin :class:`_Dynamics` of
:class:`~gdbn.inference.localisation.JammerLocaliser`: it stores the opt-in
settings (``speed_prior_mps``, ``switching``, ``motion_noise_m``), chooses
the likelihood a tracker's particles are weighed with (the hot path of
:meth:`JammerModel.log_likelihood` when both options are off, so the default
localiser is draw for draw the static one; the general one of
:mod:`~gdbn.inference.localisation.dynamics` otherwise), attaches velocities
to a new tracker's particles and reweights them, propagates particles to the
latest step (constant velocity plus process noise), and moves the routing
disk and the reported positions with the jammer.

References
----------
docs/design.md, "Worlds" (moving and switching jammers); eq. (19) for the
likelihood, numbered as in docs/design.md, "Equation numbering".
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch
from torch import Tensor

from gdbn.inference.localisation._common import DTYPE, LocalisationError
from gdbn.inference.localisation.dynamics import (
    check_speed_prior,
    dynamic_log_likelihood,
    log_prior_velocity,
    sample_velocity,
)
from gdbn.inference.localisation.particles import _Tracker

__all__: list[str] = []


class _Dynamics:
    """Moving and switching jammer hypotheses in :class:`JammerLocaliser` (a mixin)."""

    def _init_dynamics(self, speed_prior_mps: Any, switching: bool, motion_noise_m: float) -> None:
        """Check and store the motion and switch-on settings."""
        self.speed_prior_mps = check_speed_prior(speed_prior_mps)
        if not isinstance(switching, (bool, np.bool_)):
            raise LocalisationError(f"switching: expected a bool, got {switching!r}")
        self.switching = bool(switching)
        if not (
            isinstance(motion_noise_m, (int, float))
            and math.isfinite(motion_noise_m)
            and motion_noise_m >= 0
        ):
            raise LocalisationError(
                f"motion_noise_m: expected a finite value >= 0, got {motion_noise_m!r}"
            )
        self.motion_noise_m = float(motion_noise_m)
        self.moving = self.speed_prior_mps[1] > 0.0
        self._dynamic = self.moving or self.switching

    @property
    def _dt_s(self) -> float:
        return float(self.scenario.step_duration_s)

    def _loglik(self, tr: _Tracker, xy, r, p, v, path_xy, sinr, signal, base, idx) -> Tensor:
        """Log-likelihood (P,) of the stored observations ``idx`` for particles of ``tr``."""
        if not self._dynamic:
            return self.model.log_likelihood(
                xy, r, p, path_xy, sinr, signal, base, self.compute_dtype
            )
        return dynamic_log_likelihood(
            self.model, xy, r, p, v, path_xy, sinr, signal, base,
            self._store.step[idx], tr.ref_step, self._dt_s,
            tr.spawn_step if self.switching else None,
        )

    def _attach_dynamics(self, tr: _Tracker, hist: np.ndarray, gathered) -> None:
        """Give a new tracker's particles velocities and weigh them by the dynamic likelihood.

        The detection-time importance sampling ran the static model; with the
        velocity drawn from its prior the proposal is ``q(q, r, p) p(v)``, so
        replacing the static log-likelihood by the dynamic one in the log
        weights gives the importance weights of the dynamic posterior.
        """
        if not self._dynamic:
            return
        tr.ref_step = tr.spawn_step
        if self.moving:
            tr.velocity = sample_velocity(self.n_particles, self.speed_prior_mps, self._gen)
        ll = self._loglik(tr, tr.jammer_xy, tr.radius_m, tr.power_w, tr.velocity, *gathered, hist)
        lw = tr.log_weights + ll - tr.loglik
        norm = torch.logsumexp(lw, 0)
        if not torch.isfinite(norm):
            raise LocalisationError(
                f"step {tr.spawn_step}: no detection proposal fits the dynamic model"
            )
        tr.log_evidence += float(norm)
        tr.log_weights = lw - norm
        tr.loglik = ll

    def _propagate(self, tr: _Tracker, step: int) -> None:
        """Move a tracker's particles to ``step``: constant velocity plus process noise."""
        if tr.velocity is None or step <= tr.ref_step:
            return
        n_steps = step - tr.ref_step
        noise = torch.randn(tr.jammer_xy.shape, generator=self._gen, dtype=DTYPE)
        shift = tr.velocity * (n_steps * self._dt_s)
        tr.jammer_xy = tr.jammer_xy + shift + self.motion_noise_m * math.sqrt(n_steps) * noise
        tr.ref_step = int(step)

    def _at_step(self, tr: _Tracker, xy, step: int):
        """Move a tracker-reference position (2,) to ``step`` with theta*'s velocity."""
        if tr.velocity is None:
            return xy
        dt = (step - tr.ref_step) * self._dt_s
        return (xy[0] + tr.theta_star_velocity[0] * dt, xy[1] + tr.theta_star_velocity[1] * dt)

    def _routing_disk(self, tr: _Tracker, step: int) -> tuple[float, float, float]:
        """Centre and radius of the disk within which tracker ``tr`` can feel ``step``."""
        if tr.velocity is None:
            return tr.centre[0], tr.centre[1], tr.reach_m
        cx, cy = self._at_step(tr, tr.centre, step)
        # the velocity's uncertainty: any speed of the prior, for the elapsed time
        extra = self.speed_prior_mps[1] * abs(step - tr.ref_step) * self._dt_s
        return cx, cy, tr.reach_m + extra

    def _stars_at(self, trackers: list[_Tracker], steps: np.ndarray | None) -> np.ndarray:
        """theta* of ``trackers`` at each step: (1, J, 4), or (n, J, 4) when they move."""
        s = np.asarray([t.theta_star for t in trackers])
        if not self.moving or steps is None:
            return s[None]
        ref = np.asarray([t.ref_step for t in trackers], dtype=float)
        vel = np.asarray([t.theta_star_velocity for t in trackers])
        dt = (np.asarray(steps, dtype=float)[:, None] - ref[None, :]) * self._dt_s  # (n, J)
        out = np.repeat(s[None], len(dt), axis=0)
        out[..., :2] += vel[None] * dt[..., None]
        return out

    def _motion_estimate(self, tr: _Tracker, est: dict) -> None:
        """Report a moving tracker's theta* and mean at the latest step, with velocities."""
        now = int(self._store.step[self._store.n - 1]) if self._store.n else tr.ref_step
        dt = (now - tr.ref_step) * self._dt_s
        w = torch.softmax(tr.log_weights, 0)
        v_mean = (w[:, None] * tr.velocity).sum(0).tolist()
        vx, vy = tr.theta_star_velocity
        est["position"] = [est["position"][0] + vx * dt, est["position"][1] + vy * dt]
        est["position_mean"] = [
            est["position_mean"][0] + v_mean[0] * dt,
            est["position_mean"][1] + v_mean[1] * dt,
        ]
        est["velocity_mps"] = [vx, vy]
        est["velocity_mean_mps"] = v_mean
        est["position_step"] = now

    def _velocity_walk(self, tr: _Tracker, hist: np.ndarray):
        """Return the velocity half of a Metropolis sweep, ``walk(v, step_m) -> (v_new, term)``.

        A Gaussian random walk whose step is the position step divided by the
        history's time span (so both move the oldest observation's predicted
        jammer by a similar distance), or, with probability
        ``discrete_move_prob``, an independent draw from the prior; the log
        term is the prior ratio for the walk and 0 for the prior draw (where
        prior and proposal cancel). Static trackers get ``(None, 0)`` and no
        draw at all.
        """
        if tr.velocity is None:
            return lambda v, step_m: (None, 0.0)
        steps = self._store.step[hist]
        span_s = max(float(steps.max() - steps.min()) * self._dt_s, 1.0) if len(steps) else 1.0
        g, speed = self._gen, self.speed_prior_mps

        def walk(v: Tensor, step_m: Tensor) -> tuple[Tensor, Tensor]:
            n = v.shape[0]
            noise = torch.randn((n, 2), generator=g, dtype=DTYPE)
            v_walk = v + (step_m / span_s)[:, None] * noise
            fresh = torch.rand(n, generator=g, dtype=DTYPE) < self.discrete_move_prob
            v_new = torch.where(fresh[:, None], sample_velocity(n, speed, g), v_walk)
            term = log_prior_velocity(v_new, speed) - log_prior_velocity(v, speed)
            return v_new, torch.where(fresh, 0.0, term)

        return walk
