"""How a tracker evolves: detection-time importance sampling, block updates, resample-move.

This module owns the sequential Monte Carlo of the localiser (the internals
of :class:`~gdbn.inference.localisation.JammerLocaliser`, kept apart from its
public API): a detection starts one particle system with
:func:`pyro.infer.importance.vectorized_importance_weights` on
:class:`~gdbn.inference.localisation.JammerModel` with the detection guide
(the entry point on the disk boundary, the importance weights correcting for
it); later blocks of observations multiply the weights by their likelihood;
when the effective sample size drops the particles are resampled
systematically (in an order that keeps mirror modes' shares) and moved with
random-walk and reflection Metropolis sweeps on the full history, which
leave the posterior invariant. theta* (eq. 20) is refreshed after every
change, and trackers whose theta* coincide are merged.

References
----------
Eqs. (19) and (20), numbered as in docs/design.md, "Equation numbering"; the
mirror ambiguity in docs/design.md, "Decisions on the paper's loose ends".
"""

from __future__ import annotations

import math

import numpy as np
import torch
from pyro.infer.importance import vectorized_importance_weights
from torch import Tensor

from gdbn.datasets import physics
from gdbn.inference.localisation._common import DTYPE, LOG_2PI, LocalisationError
from gdbn.inference.localisation.guide import _DetectionGuide
from gdbn.inference.localisation.model import JammerModel
from gdbn.inference.localisation.particles import (
    _ess,
    _near_optimal_medoid,
    _Tracker,
    _weighted_moments,
    systematic_resample,
)

__all__: list[str] = []


class _TrackerUpdates:
    """The particle-system updates of :class:`~gdbn.inference.localisation.JammerLocaliser`.

    A mixin: it reads the localiser's settings and state (``model``,
    ``_store``, ``_trackers``, ``_gen``, ...) set by
    ``JammerLocaliser.__init__``, and is not meant to be used alone.
    """

    def _tracker(self, k: int) -> _Tracker:
        if not (isinstance(k, int) and 0 <= k < len(self._trackers)):
            raise LocalisationError(
                f"k: expected a tracker index in [0, {len(self._trackers)}), got {k!r}"
            )
        return self._trackers[k]

    def _others_interference(
        self, k: int | None, xy: np.ndarray, steps: np.ndarray | None = None
    ) -> np.ndarray:
        """Interference of every tracker but ``k`` at their theta*, at points (n, 2) -> (n,).

        ``steps`` (n,) place moving trackers' theta* where they were at each point.
        """
        others = [t for j, t in enumerate(self._trackers) if j != k and t.merged_into is None]
        if not others:
            return np.zeros(len(xy))
        s = self._stars_at(others, steps)  # (1 or n, J, 4)
        d2 = ((xy[:, None, :] - s[:, :, :2]) ** 2).sum(-1)
        h2 = self.model.altitude_m**2
        inter = physics.interference_w_sq(
            s[:, :, 3], d2 + h2, self.model.exponent, reciprocal_at_2=False
        )
        if self.model.gated:
            inter = np.where(physics.gate_sq(d2, s[:, :, 2]), inter, 0.0)
        return inter.sum(1)

    def _gather(self, k: int | None, idx: np.ndarray) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        st = self._store
        xy = st.xy[idx]
        base = self._noise_w + self._others_interference(k, xy, st.step[idx])
        return (
            torch.from_numpy(xy),
            torch.from_numpy(st.sinr_db[idx]),
            torch.from_numpy(st.signal_w[idx]),
            torch.from_numpy(base),
        )

    def _explains(
        self, k: int, x: float, y: float, z: float, signal: float, step: int = 0
    ) -> bool:
        """Whether tracker ``k`` gives weight >= spawn_min_weight to the observed level.

        Particle radii are widened by ``explain_tolerance_m``: a posterior
        patch ~1 m across may just miss the next boundary point of its own
        jammer, which must go to that tracker (whose update then rejuvenates
        it), not spawn a duplicate.
        """
        tr = self._trackers[k]
        point = np.array([[x, y]])
        base = self._noise_w + float(self._others_interference(k, point, np.array([step]))[0])
        tol = self.explain_tolerance_m
        # Fast path (most jammed steps inside a known disk): theta* alone explains it.
        sx, sy, sr, sp = tr.theta_star
        sx, sy = self._at_step(tr, (sx, sy), step)
        jxy = tr.jammer_xy
        if tr.velocity is not None:
            jxy = jxy + tr.velocity * ((step - tr.ref_step) * self._dt_s)
        d2 = (x - sx) ** 2 + (y - sy) ** 2
        inter = physics.interference_w_sq(
            sp, d2 + self.model.altitude_m**2, self.model.exponent, reciprocal_at_2=False
        )
        if self.model.gated and d2 > (sr + tol) ** 2:
            inter = 0.0
        if abs(z - physics.sinr_db(signal, inter, base)) < self.jam_threshold_db:
            return True
        mu = self.model.sinr_db(
            torch.from_numpy(point),
            jxy[:, None, :],
            tr.radius_m[:, None] + tol,
            tr.power_w[:, None],
            torch.tensor([signal], dtype=DTYPE),
            torch.tensor([base], dtype=DTYPE),
        )[:, 0]
        w = torch.softmax(tr.log_weights, 0)
        hit = (mu - z).abs() < self.jam_threshold_db
        return float((w * hit).sum()) >= self.spawn_min_weight

    def _entry_heading(self, idx: int, heading) -> tuple[np.ndarray, float | None, float | None]:
        """Entry point of a detection, the heading into it and the step length (or None)."""
        st = self._store
        entry = st.xy[idx].copy()
        heading_rad = None
        step_m = None
        if idx > 0 and not st.jammed[idx - 1]:
            # The previous observation was nominal: the boundary lies between it and here.
            v = entry - st.xy[idx - 1]
            step_m = float(math.hypot(v[0], v[1]))
            if step_m > 0:
                heading_rad = math.atan2(v[1], v[0])
            else:
                step_m = None
        if heading_rad is None and heading is not None:
            hx, hy = float(heading[0]), float(heading[1])
            if math.isfinite(hx) and math.isfinite(hy) and (hx or hy):
                heading_rad = math.atan2(hy, hx)
                step_m = float(self.scenario.uav.step_m)
        return entry, heading_rad, step_m

    def _spawn(self, idx: int, step: int, heading) -> dict:
        st = self._store
        entry, heading_rad, step_m = self._entry_heading(idx, heading)
        margin = 2.0  # the guide's defensive disk reaches r + 2 m
        if self.model.gated:
            radius = 2.0 * self._r_max + margin + self.reach_margin_m
            hist = st.within(entry, radius)
        else:
            hist = np.arange(st.n)
        k_new = len(self._trackers)
        path_xy, sinr, signal, base = self._gather(None, hist)
        guide = _DetectionGuide(self.model, entry, heading_rad, step_m, self.defensive_prob)
        seed = int(torch.randint(0, 2**62, (), generator=self._gen))
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            log_weights, model_trace, guide_trace = vectorized_importance_weights(
                self.model,
                guide,
                path_xy,
                sinr,
                signal,
                base,
                num_samples=self.n_particles,
                max_plate_nesting=JammerModel.max_plate_nesting,
            )
        n = self.n_particles
        jammer_xy = guide_trace.nodes["jammer_xy"]["value"].reshape(n, 2).clone()
        radius_m = guide_trace.nodes["radius_m"]["value"].reshape(n).clone()
        power_w = guide_trace.nodes["power_w"]["value"].reshape(n).clone()
        loglik = model_trace.nodes["sinr_db"]["log_prob"].reshape(n, -1).sum(-1).clone()
        log_weights = log_weights.reshape(n).detach().clone()
        norm = torch.logsumexp(log_weights, 0)
        if not torch.isfinite(norm):
            raise LocalisationError(
                f"step {step}: every detection proposal has zero prior weight; "
                "check position_bounds against the mission area"
            )
        tr = _Tracker(
            jammer_xy=jammer_xy,
            radius_m=radius_m,
            power_w=power_w,
            log_weights=log_weights - norm,
            loglik=loglik,
            hist_idx=hist,
            spawn_step=step,
            spawn_index=idx,
            centre=entry,
            last_jammed=True,
            entry_line=(
                np.stack([entry, [math.cos(heading_rad), math.sin(heading_rad)]])
                if heading_rad is not None
                else None
            ),
            # mean log-weight over the proposal = importance estimate of the evidence
            log_evidence=float(norm - math.log(n)),
        )
        self._attach_dynamics(tr, hist, (path_xy, sinr, signal, base))
        self._trackers.append(tr)
        resampled = self._maybe_resample_move(k_new)
        self._refresh(tr)
        self._record(k_new, step, len(hist), resampled)
        return {
            "event": "spawn",
            "tracker": k_new,
            "step": step,
            "entry": entry.tolist(),
            "ess": _ess(tr.log_weights),
        }

    def _process(self, k: int) -> list[dict]:
        tr = self._trackers[k]
        if not tr.pending:
            return []
        idx = np.asarray(tr.pending, dtype=np.int64)
        tr.pending = []
        self._propagate(tr, idx)
        path_xy, sinr, signal, base = self._gather(k, idx)
        inc = self._loglik(
            tr, tr.jammer_xy, tr.radius_m, tr.power_w, tr.velocity,
            path_xy, sinr, signal, base, idx,
        )
        lw = tr.log_weights + inc
        norm = torch.logsumexp(lw, 0)
        tr.log_evidence += float(norm)
        tr.log_weights = lw - norm
        tr.loglik = tr.loglik + inc
        tr.hist_idx = np.concatenate([tr.hist_idx, idx])
        force = False
        if self._surprised(inc, len(idx)):
            # Rescue at most once per few blocks: a misfit that a move cannot
            # repair (model mismatch) must not cost a move at every block.
            if self.n_observed_ - tr.last_rescue >= 4 * self.block_size:
                force = True
                tr.last_rescue = self.n_observed_
        resampled = self._maybe_resample_move(k, force=force)
        # A collapse no move repairs (the data pin the jammer where no particle
        # is): redraw the particles from the constraint the observations define.
        # (The constraint proposal knows neither velocity nor switch-on time.)
        if self._dynamic:
            regenerated = self._maybe_regenerate_velocity(k)
        else:
            regenerated = self._maybe_regenerate(k)
        self._refresh(tr)
        step = int(self._store.step[idx[-1]])
        self._record(k, step, len(idx), resampled or regenerated)
        return [
            {
                "event": "update",
                "tracker": k,
                "step": step,
                "n_obs": len(idx),
                "ess": _ess(tr.log_weights),
                "resampled": resampled or regenerated,
                "regenerated": regenerated,
            }
        ]

    def _surprised(self, inc: Tensor, n_obs: int) -> bool:
        """Whether no particle fits a block (some observation many sigma off for all).

        For the true theta the block's log-likelihood is
        ``-chi2_B / 2 - B (log sigma + log(2 pi) / 2)``; falling more than
        ``6 sqrt(B / 2) + 12`` below its mean means every particle misses an
        observation by ~5 sigma or more (e.g. the next boundary crossing lies
        just outside a ~1 m posterior patch). Equal misfits leave the weights
        and the ESS unchanged, so this triggers the move that repairs it.
        """
        const = n_obs * (math.log(self.model.sinr_noise_db) + 0.5 * LOG_2PI)
        best = float(inc.max()) + const
        return best < -0.5 * n_obs - 6.0 * math.sqrt(0.5 * n_obs) - 12.0

    def _maybe_resample_move(self, k: int, force: bool = False) -> bool:
        tr = self._trackers[k]
        ess = _ess(tr.log_weights)
        if ess >= self.ess_threshold * self.n_particles and not force:
            return False
        if force:
            self.n_rescues_ += 1
            # Treat a misfit as a collapse to a handful of particles.
            ess = min(ess, 10.0)
        order = self._resample_order(tr)
        idx = systematic_resample(tr.log_weights, self._gen, order)
        tr.jammer_xy = tr.jammer_xy[idx]
        tr.radius_m = tr.radius_m[idx]
        tr.power_w = tr.power_w[idx]
        if tr.velocity is not None:
            tr.velocity = tr.velocity[idx]
        tr.loglik = tr.loglik[idx]
        tr.log_weights = torch.full_like(tr.log_weights, -math.log(self.n_particles))
        tr.n_resample += 1
        # A strong collapse (a boundary crossing leaves a few particles in a
        # ~1 m patch) needs more rejuvenation than a mild one: one extra set of
        # sweeps per decade of ESS lost.
        decades = math.log10(self.n_particles / max(ess, 1.0))
        self._move(k, round(self.n_mcmc_steps * (1.0 + decades)))
        return True

    def _resample_order(self, tr: _Tracker) -> Tensor:
        # Sort by type, then along the principal axis of the positions: modes
        # (mirror images across the path) become contiguous runs, whose total
        # weight systematic resampling preserves to 1/P.
        finite = torch.isfinite(tr.log_weights)
        lw = torch.where(finite, tr.log_weights, -math.inf)
        mean, cov = _weighted_moments(tr.jammer_xy, lw)
        axis = np.linalg.eigh(cov + 1e-12 * np.eye(2))[1][:, -1]
        proj = (tr.jammer_xy.numpy() - mean) @ axis
        keys = (
            proj,
            self.model.power_prior.rank_of(tr.power_w).numpy(),
            self.model.radius_prior.rank_of(tr.radius_m).numpy(),
        )
        return torch.from_numpy(np.lexsort(keys))

    def _move_history(self, k: int) -> np.ndarray:
        tr = self._trackers[k]
        if not self.model.gated:
            return np.arange(self._store.n)
        # Everything a particle (or a proposal near it) could feel, even if it
        # was never routed to this tracker.
        mean = tr.jammer_xy.mean(0).numpy()
        d = torch.linalg.vector_norm(tr.jammer_xy - torch.from_numpy(mean), dim=-1)
        reach = self._r_max + float(d.max()) + self.reach_margin_m
        return np.union1d(tr.hist_idx, self._store.within(mean, reach))

    def _mirror_lines(self, tr: _Tracker, hist: np.ndarray) -> Tensor | None:
        """Lines across which the data may be (nearly) symmetric, shape (L, 2, 2): point, unit.

        A straight pass cannot tell a centre from its reflection across the
        path: the entry heading line and the chord from the first to the last
        jammed observation are the candidate axes. They come from the data,
        not from the particles, so reflecting across them is a fixed
        involution: a valid Metropolis proposal.
        """
        lines = []
        if tr.entry_line is not None:
            lines.append(tr.entry_line)
        st = self._store
        jam = hist[st.jammed[hist]]
        if len(jam) >= 2:
            a, b = st.xy[jam[0]], st.xy[jam[-1]]
            length = float(np.hypot(*(b - a)))
            if length > 1e-6:
                lines.append(np.stack([a, (b - a) / length]))
        if not lines:
            return None
        return torch.from_numpy(np.stack(lines))

    def _move(self, k: int, n_sweeps: int | None = None) -> None:
        """Metropolis sweeps on (jammer_xy, radius_m, power_w) over the full history.

        Each particle proposes, independently of its state, either a Gaussian
        random walk (step scale drawn from {1/4, 1, 4} x an adapted scale),
        with probability ``arc_move_prob`` (static gated trackers) a rotation
        about the centroid of the jammed observations (angle scale drawn the
        same way), with probability ``mirror_move_prob`` its reflection
        across one of the data's mirror axes (a deterministic involution with
        unit Jacobian), or, with probability ``constraint_move_prob`` on
        every other sweep (the first, third, ...), a fresh centre from the
        constraint of its jammed points and contacts (an independence
        proposal, corrected by its density ratio). The
        pivot, the axes and the constraint come from the data and the
        population before the sweep, fixed during it, so every sweep leaves
        the posterior invariant. The rotation and the constraint draw move a
        particle along the thin arc of centres a boundary touch allows,
        which a walk narrow enough to stay on the arc cannot; the reflection
        lets a mirror-ambiguous posterior rebalance its two modes, which no
        local move can.
        """
        n_sweeps = self.n_mcmc_steps if n_sweeps is None else n_sweeps
        if n_sweeps == 0:
            return
        tr = self._trackers[k]
        g = self._gen
        m = self.model
        hist = self._move_history(k)
        tr.hist_idx = hist
        path_xy, sinr, signal, base = self._gather(k, hist)
        lines = self._mirror_lines(tr, hist)
        xy, r, p, vel = tr.jammer_xy, tr.radius_m, tr.power_w, tr.velocity
        pivot = self._arc_pivot(tr, hist) if vel is None else None
        data = (path_xy, sinr, signal, base, hist)
        ll = self._loglik(tr, xy, r, p, vel, *data)
        lp = m.log_prior_position(xy)
        walk_v = self._velocity_walk(tr, hist) if vel is not None else None
        n = xy.shape[0]
        # Start the walk no wider than the posterior's narrowest direction (after
        # a collapse the old scale is far too wide); adaptation takes it from there.
        _, cov = _weighted_moments(xy, torch.zeros(n, dtype=DTYPE))
        narrow = math.sqrt(max(float(np.linalg.eigvalsh(cov)[0]), 0.0))
        scale = min(tr.rw_scale, max(narrow, 0.02))
        arc_scale = tr.arc_scale
        propose_c = self._constraint_proposal(k, tr)
        accepted = 0.0
        for sweep in range(n_sweeps):
            xy_new, mult, mirror, rot = self._propose_position(xy, scale, arc_scale, pivot, lines)
            r_new, r_term = m.radius_prior.propose(r, g, self.discrete_move_prob)
            p_new, p_term = m.power_prior.propose(p, g, self.discrete_move_prob)
            indep, q_term = self._constraint_step(propose_c, sweep, xy, r, r_new, xy_new)
            mirror &= ~indep
            rot &= ~indep
            xy_new, vel_new, vel_term = _velocity_step(walk_v, xy_new, vel, scale * mult, mirror)
            lp_new = m.log_prior_position(xy_new)
            ll_new = self._loglik(tr, xy_new, r_new, p_new, vel_new, *data)
            log_acc = ll_new - ll + lp_new - lp + r_term + p_term + vel_term + q_term
            u_acc = torch.rand(n, generator=g, dtype=DTYPE)
            accept = torch.log(u_acc) < log_acc  # NaN (-inf - -inf) rejects
            xy = torch.where(accept[:, None], xy_new, xy)
            r = torch.where(accept, r_new, r)
            p = torch.where(accept, p_new, p)
            if vel is not None:
                vel = torch.where(accept[:, None], vel_new, vel)
            ll = torch.where(accept, ll_new, ll)
            lp = torch.where(accept, lp_new, lp)
            rate = _rate(accept, ~mirror & ~rot & ~indep)
            accepted += rate
            # Adapt the scales between sweeps (each sweep is a valid kernel)
            # towards ~30% acceptance.
            scale = _adapted(scale, rate, 0.01, 100.0)
            if pivot is not None and bool(rot.any()):
                arc_scale = _adapted(arc_scale, _rate(accept, rot), 1e-4, 1.0)
        tr.jammer_xy, tr.radius_m, tr.power_w, tr.velocity, tr.loglik = xy, r, p, vel, ll
        tr.rw_scale, tr.arc_scale, tr.acceptance = scale, arc_scale, accepted / n_sweeps

    def _propose_position(self, xy: Tensor, scale: float, arc_scale: float,
                          pivot: Tensor | None, lines: Tensor | None):
        """Draw a sweep's position proposal: ``(xy_new, mult, mirror, rot)``.

        Per particle a random walk at ``scale`` times a multiplier of
        {1/4, 1, 4} (``mult``), a rotation about ``pivot`` by ``arc_scale``
        times the same multiplier (``rot``, with ``arc_move_prob``) or a
        reflection across a mirror line (``mirror``, with ``mirror_move_prob``).
        """
        g = self._gen
        n = xy.shape[0]
        mult = self._scale_mix[torch.randint(0, 3, (n,), generator=g)]
        noise = torch.randn((n, 2), generator=g, dtype=DTYPE)
        xy_new = xy + (scale * mult)[:, None] * noise
        rot = torch.zeros(n, dtype=torch.bool)
        if pivot is not None:
            rot = torch.rand(n, generator=g, dtype=DTYPE) < self.arc_move_prob
            angle = arc_scale * mult * torch.randn(n, generator=g, dtype=DTYPE)
            xy_new = torch.where(rot[:, None], _rotate(xy, pivot, angle), xy_new)
        if lines is not None and self.mirror_move_prob > 0:
            mirror = torch.rand(n, generator=g, dtype=DTYPE) < self.mirror_move_prob
            which = torch.randint(0, lines.shape[0], (n,), generator=g)
            p0, u = lines[which, 0], lines[which, 1]
            v = xy - p0
            # A pure reflection: a deterministic involution with unit
            # Jacobian, accepted with the plain posterior ratio.
            reflected = p0 + 2.0 * (v * u).sum(-1, keepdim=True) * u - v
            xy_new = torch.where(mirror[:, None], reflected, xy_new)
        else:
            mirror = torch.zeros(n, dtype=torch.bool)
        return xy_new, mult, mirror, rot & ~mirror

    def _arc_pivot(self, tr: _Tracker, hist: np.ndarray) -> Tensor | None:
        """Centroid of the jammed observations a static gated tracker explains, shape (2,).

        None when the arc move is off, under the physical model, or without
        a jammed observation within the largest prior radius of the cloud.
        """
        if self.arc_move_prob <= 0 or not self.model.gated:
            return None
        st = self._store
        jam = hist[st.jammed[hist]]
        if not len(jam):
            return None
        mean = tr.jammer_xy.mean(0).numpy()
        pts = st.xy[jam]
        near = np.hypot(*(pts - mean).T) <= self._r_max + self.explain_tolerance_m
        if not near.any():
            return None
        return torch.from_numpy(pts[near].mean(0)).to(DTYPE)

    def _refresh(self, tr: _Tracker) -> None:
        """Update routing centre/reach and theta* after a change of the particles."""
        w = torch.softmax(tr.log_weights, 0)
        live = w > 1e-6 * float(w.max())
        mean = (w[:, None] * tr.jammer_xy).sum(0)
        tr.centre = mean.numpy().copy()
        if self.model.gated:
            d = torch.linalg.vector_norm(tr.jammer_xy[live] - mean, dim=-1)
            tr.reach_m = self._r_max + float(d.max()) + self.reach_margin_m
        else:
            tr.reach_m = math.inf
        # theta* (eq. 20): among the particles the prior allows, those whose A^jam
        # is within theta_star_delta_nats of the least (= log-likelihood within
        # delta of the greatest) are equally good minimisers at the noise floor;
        # theta* is the weighted medoid of that set's mode holding the best
        # particle (see _near_optimal_medoid).
        score = torch.where(torch.isfinite(tr.log_weights), tr.loglik, -math.inf)
        i = _near_optimal_medoid(tr.jammer_xy, score, self.theta_star_delta_nats, w)
        tr.theta_star_index = i
        tr.theta_star = (
            float(tr.jammer_xy[i, 0]),
            float(tr.jammer_xy[i, 1]),
            float(tr.radius_m[i]),
            float(tr.power_w[i]),
        )
        if tr.velocity is not None:
            tr.theta_star_velocity = (float(tr.velocity[i, 0]), float(tr.velocity[i, 1]))

    def _record(self, k: int, step: int, n_obs: int, resampled: bool) -> None:
        tr = self._trackers[k]
        mean, cov = _weighted_moments(tr.jammer_xy, tr.log_weights)
        x, y, r, p = tr.theta_star
        self.history.append(
            {
                "tracker": k,
                "step": step,
                "n_obs": n_obs,
                "ess": _ess(tr.log_weights),
                "mean": mean.tolist(),
                "cov": cov.tolist(),
                "theta_star": {"position": [x, y], "radius_m": r, "power_w": p},
                "resampled": resampled,
                "acceptance": tr.acceptance if resampled else None,
                "log_evidence": tr.log_evidence,
            }
        )

    def _merge(self) -> list[dict]:
        """Stop the younger of two trackers whose theta* are one jammer (indices stay valid)."""
        events = []
        active = self._active()
        # moving trackers' theta* refer to their own last steps: compare them now
        now = int(self._store.step[self._store.n - 1]) if self._store.n else 0
        for pos, k in enumerate(active):
            tk = self._trackers[k]
            a = np.asarray(self._at_step(tk, tk.theta_star[:2], now))
            for j in active[:pos]:
                tj = self._trackers[j]
                if tj.merged_into is not None:
                    continue
                b = np.asarray(self._at_step(tj, tj.theta_star[:2], now))
                if np.hypot(*(a - b)) < self.merge_distance_m:
                    self._trackers[k].merged_into = j
                    self._trackers[k].pending = []
                    events.append({"event": "merge", "tracker": k, "into": j})
                    break
        return events


def _rotate(xy: Tensor, pivot: Tensor, angle: Tensor) -> Tensor:
    """Rotate the points ``xy`` (n, 2) about ``pivot`` (2,) by ``angle`` (n,) radians."""
    v = xy - pivot
    c, s = torch.cos(angle), torch.sin(angle)
    return pivot + torch.stack([c * v[:, 0] - s * v[:, 1], s * v[:, 0] + c * v[:, 1]], -1)


def _rate(accept: Tensor, chosen: Tensor) -> float:
    """Return the acceptance rate over the ``chosen`` proposals (0.3, the target, if none)."""
    return float(accept[chosen].to(DTYPE).mean()) if bool(chosen.any()) else 0.3


def _adapted(scale: float, rate: float, lo: float, hi: float) -> float:
    """Shrink a step scale after low acceptance, grow it after high, within [lo, hi]."""
    if rate < 0.15:
        scale *= 0.6
    elif rate > 0.45:
        scale *= 1.5
    return min(max(scale, lo), hi)


def _velocity_step(walk_v, xy_new, vel, step_m, mirror):
    """Propose a sweep's velocity part: return ``(xy_new, vel_new, log term)``.

    Static particles (``vel`` None) keep ``(xy_new, None, 0)``. A reflection
    keeps its velocity (an involution only so); the others take the
    tracker's velocity walk (see ``_Dynamics._velocity_walk``).
    """
    if vel is None:
        return xy_new, None, 0.0
    xy_w, vel_new, vel_term = walk_v(xy_new, vel, step_m)
    xy_new = torch.where(mirror[:, None], xy_new, xy_w)
    vel_new = torch.where(mirror[:, None], vel, vel_new)
    return xy_new, vel_new, torch.where(mirror, 0.0, vel_term)
