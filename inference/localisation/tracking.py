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

from gdbn.datasets import physics
from gdbn.inference.localisation._common import DTYPE, LocalisationError
from gdbn.inference.localisation.dynamics import (
    check_speed_prior,
    dynamic_log_likelihood,
    log_prior_velocity,
    sample_velocity,
)
from gdbn.inference.localisation.motion_constraint import (
    MAX_REFINE_CONTACTS,
    moving_contacts,
    refine_to_contacts,
    sample_moving_centres,
)
from gdbn.inference.localisation.particles import _Tracker, systematic_resample
from gdbn.inference.localisation.regenerate import (
    MAX_CONTACTS,
    collapse_deficit,
    collapse_threshold,
)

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

    def _propagate(self, tr: _Tracker, idx: np.ndarray) -> None:
        """Move a tracker's particles to block ``idx``'s last step: constant velocity + noise."""
        if tr.velocity is None:
            return
        st = self._store
        jam = st.step[idx][st.jammed[idx]]
        if jam.size:
            tr.last_contact_step = max(tr.last_contact_step, int(jam.max()))
        step = int(st.step[idx[-1]])
        if step <= tr.ref_step:
            return
        n_steps = step - tr.ref_step
        tr.jammer_xy = tr.jammer_xy + tr.velocity * (n_steps * self._dt_s)
        if self.motion_noise_m > 0:
            # the particles' cached log-likelihoods of the past are not redone:
            # the noise is for jammers that do not keep their velocity
            noise = torch.randn(tr.jammer_xy.shape, generator=self._gen, dtype=DTYPE)
            tr.jammer_xy = tr.jammer_xy + self.motion_noise_m * math.sqrt(n_steps) * noise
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
        # the velocity's uncertainty: any speed error up to the prior's top
        # speed, since the last contact pinned the jammer
        since = step - max(tr.last_contact_step, tr.spawn_step)
        extra = self.speed_prior_mps[1] * abs(since) * self._dt_s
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
        """Return the velocity half of a Metropolis sweep, ``walk(xy, v, step_m)``.

        ``walk`` returns ``(xy_new, v_new, log term)``: a shear move that
        changes the velocity by a Gaussian step (the position step divided by
        the history's half time span) and moves the reference position so
        that the jammer stays put at the history's central step (the data pin
        the jammer's position along the history better than its velocity, so
        an unsheared velocity step would move every past prediction); or, with
        probability ``discrete_move_prob``, a velocity drawn from the prior,
        sheared likewise. Both are volume-preserving and symmetric for the
        walk (the prior draw's proposal cancels the prior), so the log term is
        the velocity prior ratio for the walk and 0 for the prior draw. Static
        trackers have no velocity walk.
        """
        steps = self._store.step[hist].astype(float)
        if len(steps):
            centre_s = (0.5 * (steps.max() + steps.min()) - tr.ref_step) * self._dt_s
            half_s = max(0.5 * (steps.max() - steps.min()) * self._dt_s, 1.0)
        else:
            centre_s, half_s = 0.0, 1.0
        g, speed = self._gen, self.speed_prior_mps

        def walk(xy: Tensor, v: Tensor, step_m: Tensor) -> tuple[Tensor, Tensor, Tensor]:
            n = v.shape[0]
            noise = torch.randn((n, 2), generator=g, dtype=DTYPE)
            v_walk = v + (step_m / half_s)[:, None] * noise
            fresh = torch.rand(n, generator=g, dtype=DTYPE) < self.discrete_move_prob
            v_new = torch.where(fresh[:, None], sample_velocity(n, speed, g), v_walk)
            # keep the position at the central step: xy + v c = xy' + v' c
            xy_new = xy - (v_new - v) * centre_s
            term = log_prior_velocity(v_new, speed) - log_prior_velocity(v, speed)
            return xy_new, v_new, torch.where(fresh, 0.0, term)

        return walk

    def _explained(self, near: list[int], idx: int, x, y, z, signal, step: int) -> bool:
        """Whether a tracker of ``near`` explains a jammed observation (before a spawn).

        A moving tracker that does not gets one velocity regeneration with the
        observation included first: a jammer met again where a wrong velocity
        did not put it is the same jammer, not a new one.
        """
        if any(self._explains(k, x, y, z, signal, step) for k in near):
            return True
        if not self.moving:
            return False
        for k in near:
            if self._maybe_regenerate_velocity(k, extra=idx) and self._explains(
                k, x, y, z, signal, step
            ):
                return True
        return False

    def _maybe_regenerate_velocity(self, k: int, extra: int | None = None) -> bool:
        """Redraw a moving tracker's positions and velocities jointly when they lost the data.

        The velocity is unidentified until the UAV meets the jammer again;
        then the few particles' velocities are typically all too far off (a
        0.1 m/s error is 3 m after 30 s) for a local move to repair. Like
        the constraint regeneration (same trigger: the best particle's
        full-history deficit beyond :func:`collapse_threshold`, new jammed
        evidence since the last try), this draws ``regenerate_samples``
        hypotheses from the boundary contacts of the history
        (:func:`~gdbn.inference.localisation.motion_constraint.sample_moving_centres`:
        a velocity from the prior, the position where one contact's annulus,
        or two contacts' annuli in the jammer's moving frame, put it), weighs
        them by the full-history likelihood over the proposal density and
        resamples them down to ``n_particles``, then moves them with
        Metropolis sweeps. Without a contact the draws keep resampled
        particles' positions at the middle of the older jammed contacts and
        take velocities from the prior. Accepted when the best draw beats the
        best old particle by ``regenerate_min_gain_nats``. ``extra``, a stored
        observation not yet routed to the tracker (an unexplained jammed
        one), forces a try and joins the draws' weighing only.
        """
        tr = self._trackers[k]
        if tr.velocity is None or not self.regenerate:
            return False
        n_obs = len(tr.hist_idx)
        deficit = collapse_deficit(tr.loglik, n_obs, self.model.sinr_noise_db)
        n_jammed = int(self._store.jammed[tr.hist_idx].sum())
        if extra is None and (
            deficit <= collapse_threshold(n_obs) or n_jammed <= tr.regen_n_jammed
        ):
            return False
        tr.regen_n_jammed = n_jammed
        self.n_regeneration_attempts_ += 1
        hist = self._move_history(k)
        # the extra observation with the step before it (a boundary contact) and
        # the observations routed but not yet processed
        seen = hist if extra is None else np.union1d(hist, [*tr.pending, extra - 1, extra])
        data = self._gather(k, seen)
        xy, vel, r, p, log_q = self._velocity_draws(k, seen, data)
        # chunks bound the (draws x steps x 2) position buffer
        ll = torch.cat([
            self._loglik(tr, xy[i:i + 1024], r[i:i + 1024], p[i:i + 1024], vel[i:i + 1024],
                         *data, seen)
            for i in range(0, len(xy), 1024)
        ])
        log_w = ll + self.model.log_prior_position(xy) - log_q
        if not bool(torch.isfinite(log_w).any()):
            return False
        old_ll = self._loglik(tr, tr.jammer_xy, tr.radius_m, tr.power_w, tr.velocity,
                              *data, seen)
        saved = self._particle_state(tr)
        keep = systematic_resample(log_w, self._regen_gen, n_out=self.n_particles)
        tr.jammer_xy, tr.velocity = xy[keep], vel[keep]
        tr.radius_m, tr.power_w = r[keep], p[keep]
        tr.loglik = self._loglik(tr, tr.jammer_xy, tr.radius_m, tr.power_w, tr.velocity,
                                 *self._gather(k, hist), hist)
        tr.log_weights = torch.full_like(tr.log_weights, -math.log(self.n_particles))
        tr.hist_idx = hist
        # the feasible set of a gated moving jammer is a patch ~0.5 m by a few
        # cm/s: the draws land next to it and the sweeps walk them in, so the
        # new set is judged after its sweeps (and the old one restored if worse)
        self._move(k, 2 * self.n_mcmc_steps)
        new_ll = self._loglik(tr, tr.jammer_xy, tr.radius_m, tr.power_w, tr.velocity,
                              *data, seen)
        gain = float(new_ll.max()) - float(old_ll.max())
        if not gain > self.regenerate_min_gain_nats:
            self._restore_particles(tr, saved)
            return False
        self.n_regenerations_ += 1
        self.regenerations_.append(
            {"tracker": k, "step": int(self._store.step[self._store.n - 1]),
             "deficit_nats": deficit, "gain_nats": gain, "kind": "velocity"}
        )
        return True

    @staticmethod
    def _particle_state(tr: _Tracker) -> dict:
        """Return the particle fields a regeneration replaces (to restore a rejected one)."""
        return {name: getattr(tr, name) for name in (
            "jammer_xy", "velocity", "radius_m", "power_w", "loglik", "log_weights",
            "hist_idx", "rw_scale", "acceptance")}

    @staticmethod
    def _restore_particles(tr: _Tracker, saved: dict) -> None:
        for name, value in saved.items():
            setattr(tr, name, value)

    def _velocity_draws(self, k: int, seen: np.ndarray, data) -> tuple[Tensor, ...]:
        """Regeneration draws ``(xy, velocity, radius, power, log q)`` of moving tracker ``k``.

        From the boundary contacts of ``seen`` (the observations this
        tracker's jammer jams, not the other trackers' at their theta*) when
        there is one; otherwise resampled particles kept at the middle of the
        older jammed contacts with prior velocities (``log q`` 0: weighed by
        prior and likelihood alone).
        """
        tr, st, g, n = self._trackers[k], self._store, self._regen_gen, self.regenerate_samples
        _, sinr, signal, base = data
        clear_db = physics.linear_to_db(signal / base).numpy()
        own = st.jammed[seen] & (sinr.numpy() < clear_db - self.jam_threshold_db)
        all_xy, all_step, all_gap = moving_contacts(
            seen, st.step[seen], st.xy[seen], st.jammed[seen], own,
            2.0 * float(self.scenario.uav.step_m), MAX_REFINE_CONTACTS,
        )
        if len(all_xy):
            pick = np.unique(np.linspace(0, len(all_xy) - 1, MAX_CONTACTS).round().astype(int))
            cxy, cstep, gap = all_xy[pick], all_step[pick], all_gap[pick]
            r, p = self.model.radius_prior.sample(n, g), self.model.power_prior.sample(n, g)
            lag = torch.from_numpy((cstep - tr.ref_step) * self._dt_s)
            xy, vel, log_q = sample_moving_centres(
                torch.from_numpy(cxy), lag, torch.from_numpy(gap), r, self.speed_prior_mps, g
            )
            ok = torch.isfinite(log_q)
            xy, vel, r, p, log_q = xy[ok], vel[ok], r[ok], p[ok], log_q[ok]
            if len(all_xy) >= 3:
                # three contacts pin the velocity too: search the draws into every
                # contact's annulus and weigh them by prior and likelihood
                # (see refine_to_contacts)
                all_lag = torch.from_numpy((all_step - tr.ref_step) * self._dt_s)
                xy, vel = refine_to_contacts(xy, vel, torch.from_numpy(all_xy), all_lag,
                                             torch.from_numpy(all_gap), r)
                log_q = -log_prior_velocity(vel, self.speed_prior_mps)
            return xy, vel, r, p, log_q
        parent = systematic_resample(tr.log_weights, g, n_out=n)
        # Pivot: the middle of the older jammed contacts, where the particles'
        # positions are pinned (at the spawn step itself the unknown velocity
        # already blurs them by the first contact's duration).
        jam_steps = st.step[seen][st.jammed[seen]]
        old = jam_steps[jam_steps < tr.ref_step - 4 * self.block_size]
        pivot_step = float(np.median(old)) if old.size else float(tr.spawn_step)
        lag_s = (pivot_step - tr.ref_step) * self._dt_s
        pivot = tr.jammer_xy[parent] + tr.velocity[parent] * lag_s
        vel = sample_velocity(n, self.speed_prior_mps, g)
        return (pivot - vel * lag_s, vel, tr.radius_m[parent], tr.power_w[parent],
                torch.zeros(n, dtype=DTYPE))
