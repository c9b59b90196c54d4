"""Physical-jamming localisation: when a trace needs one more jammer, and reseeding a tracker.

Under physical jamming (``JammerModel.gated`` False) every jammer interferes
at every step, so "jammed" (the SINR some dB below the nominal one) holds
almost everywhere and says nothing about where a new jammer starts. This
module owns the two decisions of :class:`~gdbn.inference.localisation.JammerLocaliser`
that the physical model takes from the whole trace instead (a mixin, like
:mod:`~gdbn.inference.localisation.smc`):

- :meth:`_PhysicalTraces._physical_unexplained`: the latest ``WINDOW``
  observations misfit the joint prediction of every tracker at its theta*
  far beyond the noise (a chi-square test), and the misfit is missing
  interference (the measured SINR lower than predicted): one more jammer.
- :meth:`_PhysicalTraces._maybe_reseed`: every ``RESEED_EVERY``
  observations a tracker whose best particle no longer fits the whole
  history (the other trackers' theta* moved, or it settled early on the sum
  of several jammers) draws a fresh importance sample from the trace
  proposal (:mod:`~gdbn.inference.localisation.trace_proposal`) over the
  whole history, and keeps it when its best particle beats the old best by
  ``regenerate_min_gain_nats``, as the gated regeneration does.

References
----------
Eq. (19), numbered as in docs/design.md, "Equation numbering";
docs/design.md, "Physical jamming: localisation and motion".
"""

from __future__ import annotations

import math

import numpy as np
import torch

from gdbn.datasets import physics
from gdbn.inference.localisation._common import DTYPE
from gdbn.inference.localisation.particles import _ess, systematic_resample
from gdbn.inference.localisation.regenerate import collapse_deficit, collapse_threshold
from gdbn.inference.localisation.trace_proposal import (
    _power_values,
    _TraceProposal,
    trace_log_likelihood_grid,
)

__all__: list[str] = []

WINDOW = 32  # observations of the spawn test (32 m at 1 m steps)
RESEED_EVERY = 64  # observations between two reseed checks of a tracker
PRUNE_EVERY = 128  # observations between two prune checks
# A tracker is kept only if the whole history fits it better than the others
# alone (re-fitted) by more than this: BIC's 3/2 ln T for three parameters
# (x, y, power) at T ~ 3000 steps is 12 nats; 20 leaves room for the refit's
# 1 m grid.
PRUNE_NATS = 20.0
REFINE_CELL_M = 1.0  # cell of the local refinement around the best coarse cell


class _PhysicalTraces:
    """The physical model's spawn test and reseeding (mixin of ``JammerLocaliser``).

    Reads the localiser's settings and state (``model``, ``_store``,
    ``_trackers``, ``_gen``, ...) and the SMC mixin's helpers; not meant to
    be used alone.
    """

    def _init_physical(self) -> None:
        self._last_spawn_obs = -(10**9)
        self._reseed_checked: dict[int, int] = {}
        self._pruned_at = 0
        self.n_reseeds_ = 0
        self.n_pruned_ = 0

    def _physical_unexplained(self) -> bool:
        """Whether the latest ``WINDOW`` observations need a jammer no tracker holds.

        With every active tracker at theta*, the normalised residuals
        ``(z - Gamma) / sigma`` of the window are ``chi2_W`` for the truth;
        more than ``W + 6 sqrt(2 W) + 12`` with a negative mean residual
        (more interference measured than predicted) calls for a new tracker.
        At most one spawn per window (the new tracker settles first).
        """
        st = self._store
        if st.n < WINDOW or self.n_observed_ - self._last_spawn_obs < WINDOW:
            return False
        if not self._window_misfit():
            return False
        self._last_spawn_obs = self.n_observed_
        return True

    def _window_misfit(self) -> bool:
        """Whether the latest ``WINDOW`` observations misfit every tracker at theta* (see above)."""
        st = self._store
        idx = np.arange(st.n - WINDOW, st.n)
        xy = st.xy[idx]
        inter = self._others_interference(None, xy, st.step[idx])
        pred = physics.sinr_db(st.signal_w[idx], inter, self._noise_w)
        resid = (st.sinr_db[idx] - pred) / self.model.sinr_noise_db
        misfit = float((resid * resid).sum())
        limit = WINDOW + 6.0 * math.sqrt(2.0 * WINDOW) + 12.0
        return misfit > limit and float(resid.mean()) < 0.0

    def _maybe_reseed(self, k: int, force: bool = False) -> bool:
        """Redraw tracker ``k`` from the trace proposal if that fits the history far better.

        Checked every ``RESEED_EVERY`` observations (``force``: now), static jammers only (the
        proposal knows no velocity or switch-on time). The old particles and
        the draws are scored on the same whole history with the other
        trackers at their current theta*; the draws replace the particles
        (resampled to P, then moved) when the collapse test of
        :func:`~gdbn.inference.localisation.regenerate.collapse_threshold`
        fails for the old ones and the best draw beats the best old particle
        by more than ``regenerate_min_gain_nats``.
        """
        if self.model.gated or self._dynamic:
            return False
        last = self._reseed_checked.get(k, self._trackers[k].spawn_index)
        if self._store.n - last < RESEED_EVERY and not force:
            return False
        self._reseed_checked[k] = self._store.n
        tr = self._trackers[k]
        self._retarget(k)
        hist = np.arange(self._store.n)
        data = self._gather(k, hist)
        old = self._loglik(tr, tr.jammer_xy, tr.radius_m, tr.power_w, None, *data, hist)
        sigma = self.model.sinr_noise_db
        if collapse_deficit(old, len(hist), sigma) <= collapse_threshold(len(hist)):
            return False
        xy, r, p, ll, log_w = self._trace_draws(tr, data, hist)
        if float(ll.max()) - float(old.max()) <= self.regenerate_min_gain_nats:
            return False
        idx = systematic_resample(log_w, self._gen)
        norm = torch.logsumexp(log_w, 0)
        self._install(k, xy[idx], r[idx], p[idx], ll[idx], hist,
                      float(norm - math.log(len(log_w))), _ess(log_w))
        self._refresh(tr)
        self.n_reseeds_ += 1
        return True

    def _retarget(self, k: int) -> None:
        """Reweight tracker ``k`` to the other trackers' current theta*, then resample-move.

        Each block was weighed with the others' theta* of its time; when
        they have moved (a spawn, a reseed, a prune) the target changed:
        the incremental weight ``L_new / L_old`` over the tracker's history
        makes the particles weigh the current one (sequential importance
        sampling between two targets), and a low ESS resamples and moves.
        """
        tr = self._trackers[k]
        hist = tr.hist_idx
        data = self._gather(k, hist)
        ll = self._loglik(tr, tr.jammer_xy, tr.radius_m, tr.power_w, None, *data, hist)
        lw = tr.log_weights + (ll - tr.loglik)
        lw = torch.where(torch.isfinite(lw), lw, -math.inf)
        tr.log_weights = lw - torch.logsumexp(lw, 0)
        tr.loglik = ll
        self._maybe_resample_move(k)
        self._refresh(tr)

    def _trace_draws(self, tr, data, hist):
        """P importance draws from the trace proposal: positions, types, log-lik, log-weights."""
        m, n = self.model, self.n_particles
        path_xy, sinr, signal, base = data
        r = m.radius_prior.sample(n, self._gen)
        p = m.power_prior.sample(n, self._gen)
        proposal = _TraceProposal.from_trace(m, path_xy, sinr, signal, base, p,
                                             self.defensive_prob)
        seed = int(torch.randint(0, 2**62, (), generator=self._gen))
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            xy = proposal.sample().to(DTYPE)
        ll = self._loglik(tr, xy, r, p, None, path_xy, sinr, signal, base, hist)
        # type draws come from their priors: their ratio cancels
        log_w = ll + m.log_prior_position(xy) - proposal.log_prob(xy)
        return xy, r, p, ll, log_w


    def _maybe_prune(self) -> list[dict]:
        """Stop trackers the whole history does not need; returns the merge events.

        Every ``PRUNE_EVERY`` observations with two or more trackers: the
        joint fit of every theta* (sum over the history of the Gaussian
        log-density of eq. 4 with all of them) is compared, for each tracker,
        with the fit of the others alone, each re-placed at its best centre
        and power with the rest fixed (:meth:`_best_centre`). A tracker worth
        less than ``PRUNE_NATS`` (a far-away hypothesis absorbing a small
        bias of misplaced neighbours) stops: it is merged into the nearest
        remaining tracker, whose reseed check then runs on the next block.
        """
        active = self._active()
        st = self._store
        if self.model.gated or self._dynamic or len(active) < 2:
            return []
        if st.n - self._pruned_at < PRUNE_EVERY:
            return []
        self._pruned_at = st.n
        hist = np.arange(st.n)
        stars = {k: self._trackers[k].theta_star for k in active}
        full = self._joint_loglik(hist, list(stars.values()))
        for k in sorted(active, key=lambda j: -self._trackers[j].spawn_step):
            rest = [j for j in stars if j != k]
            refit = [self._best_centre(hist, [stars[i] for i in rest if i != j]) for j in rest]
            if full - self._joint_loglik(hist, refit) >= PRUNE_NATS:
                continue
            into = min(rest, key=lambda j: math.dist(stars[j][:2], stars[k][:2]))
            tr = self._trackers[k]
            tr.merged_into = into
            tr.pending = []
            self.n_pruned_ += 1
            for j in rest:
                self._reseed_checked[j] = -(10**9)  # checked (retargeted first) next block
            return [{"event": "merge", "tracker": k, "into": into, "pruned": True}]
        return []

    def _joint_loglik(self, hist: np.ndarray, stars: list[tuple]) -> float:
        """Whole-history log-likelihood of jammers at ``stars`` (x, y, r, p) together."""
        st = self._store
        xy = torch.from_numpy(st.xy[hist])
        s = torch.tensor(stars, dtype=DTYPE).reshape(-1, 4)
        inter = physics.interference_w_sq(
            s[:, 3], ((xy[:, None, :] - s[None, :, :2]) ** 2).sum(-1) + self.model.altitude_m**2,
            self.model.exponent).sum(-1)
        mu = physics.sinr_db(torch.from_numpy(st.signal_w[hist]), inter, self._noise_w)
        return float(self.model.log_likelihood_terms(torch.from_numpy(st.sinr_db[hist]),
                                                     mu).sum())

    def _best_centre(self, hist: np.ndarray, fixed: list[tuple]) -> tuple:
        """Return the (x, y, r, p) fitting the history best with jammers ``fixed`` on the floor.

        The trace grid (``trace_proposal.trace_log_likelihood_grid``) picks
        the cell and power; a 1 m grid over the 3 x 3 cells around it
        refines the centre.
        """
        st = self._store
        xy = st.xy[hist]
        base = np.full(len(hist), self._noise_w)
        if fixed:
            s = np.asarray(fixed, dtype=float).reshape(-1, 4)
            d2 = ((xy[:, None, :] - s[None, :, :2]) ** 2).sum(-1)
            base = base + physics.interference_w_sq(
                s[:, 3], d2 + self.model.altitude_m**2, self.model.exponent,
                reciprocal_at_2=False).sum(1)
        data = (torch.from_numpy(xy), torch.from_numpy(st.sinr_db[hist]),
                torch.from_numpy(st.signal_w[hist]), torch.from_numpy(base))
        m = self.model
        powers = _power_values(m, None)
        ll, lo, cell = trace_log_likelihood_grid(m, *data, powers)
        k, j, i = np.unravel_index(int(torch.argmax(ll)), tuple(ll.shape))
        c = lo + (torch.tensor([i, j], dtype=DTYPE) + 0.5) * cell
        off = torch.arange(-1.5 * float(cell.max()), 1.5 * float(cell.max()) + 1e-9,
                           REFINE_CELL_M, dtype=DTYPE)
        gy, gx = torch.meshgrid(c[1] + off, c[0] + off, indexing="ij")
        pts = torch.stack([gx.reshape(-1), gy.reshape(-1)], -1)
        r = torch.full((pts.shape[0],), float(m.radius_prior.upper), dtype=DTYPE)
        fine = m.log_likelihood(pts, r, torch.full_like(r, float(powers[k])), *data)
        b = int(torch.argmax(fine))
        return (float(pts[b, 0]), float(pts[b, 1]), float(r[0]), float(powers[k]))
