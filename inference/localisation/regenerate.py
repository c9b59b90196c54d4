"""Particles where the evidence is: detect a likelihood collapse and regenerate from the constraint.

This module owns the repair of a tracker whose particles all miss the data
(issue 14, item 2). In the gated model a jammed observation says the centre
lies within ``r`` of it and a boundary contact (a clear step next to a jammed
one) says it lies in the thin annulus ``r - gap < |c - b| <= r`` around the
jammed side ``b``; a later touch can pin the centre to under a metre where no
particle is, and then every particle's log-likelihood is equally terrible: the
weights stay equal, nothing triggers a resample and no local move travels the
10-30 m. :func:`collapse_deficit` is the goodness-of-fit test that sees it,
:func:`sample_constraint_centres` the vectorised proposal over the
constraint (a deterministic mixture of a box around the jammed points, each
contact's annulus and each pair of contacts' annulus intersections), and
:class:`_Regeneration` the localiser mixin that weights the proposals by the
full-history likelihood and the prior and replaces the particles when they fit
the data better.

References
----------
Eqs. (4), (6) and (19), numbered as in docs/design.md, "Equation numbering";
the gated jamming model of docs/design.md, "Decisions on the paper's loose
ends".
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import Tensor

from gdbn.datasets import physics
from gdbn.inference.localisation._common import DTYPE, LOG_2PI, LocalisationError
from gdbn.inference.localisation.particles import _Tracker, systematic_resample

__all__ = [
    "collapse_deficit", "collapse_threshold", "constraint_log_density",
    "sample_constraint_centres",
]

# Share of the proposal given to the box around the jammed points (the defensive
# component: it covers every centre that jams them all, whatever the contacts
# say) and to the single-contact annuli; the rest goes to the pairs of contacts,
# whose annulus intersections are where a two-touch posterior lives.
BOX_SHARE = 0.1
SINGLE_SHARE = 0.3
# At most this many boundary contacts (evenly spaced over the history, first and
# last kept) enter the proposal: C(8, 2) = 28 pair components.
MAX_CONTACTS = 8


def _check_regeneration_args(regenerate, regenerate_samples, min_gain_nats) -> None:
    """Refuse a bad regeneration argument of the localiser, naming it."""
    if not isinstance(regenerate, bool):
        raise LocalisationError(f"regenerate: expected True or False, got {regenerate!r}")
    if (
        isinstance(regenerate_samples, bool)
        or not isinstance(regenerate_samples, int)
        or regenerate_samples < 1
    ):
        raise LocalisationError(
            f"regenerate_samples: expected an integer >= 1, got {regenerate_samples!r}"
        )
    if not (
        isinstance(min_gain_nats, (int, float))
        and not isinstance(min_gain_nats, bool)
        and math.isfinite(min_gain_nats)
        and min_gain_nats >= 0
    ):
        raise LocalisationError(
            f"regenerate_min_gain_nats: expected a finite value >= 0, got {min_gain_nats!r}"
        )


def collapse_deficit(loglik: Tensor, n_obs: int, sigma_db: float) -> float:
    """How far the best particle's full-history fit falls below a typical truth's, in nats.

    For the true theta of the pure Gaussian model the normalised
    log-likelihood ``loglik + T (log sigma + log(2 pi) / 2)`` is ``-chi2_T / 2``
    (mean ``-T / 2``, standard deviation ``sqrt(T / 2)``); the deficit is the
    best particle's shortfall below that mean.

    Parameters
    ----------
    loglik : Tensor of shape (P,)
        Full-history log-likelihood of every particle.
    n_obs : int
        Number of observations T in that history.
    sigma_db : float
        Measurement noise standard deviation.

    Returns
    -------
    float
        ``-(max loglik + T const) - T / 2`` (in standard deviations of the
        truth's fit it is ``deficit / sqrt(T / 2)``).
    """
    const = n_obs * (math.log(sigma_db) + 0.5 * LOG_2PI)
    return -(float(loglik.max()) + const) - 0.5 * n_obs


def collapse_threshold(n_obs: int) -> float:
    """Deficit (nats) beyond which no particle is consistent with ``n_obs`` observations.

    ``6 sqrt(T / 2) + 12``: six standard deviations of the truth's
    ``chi2_T / 2`` plus 12 nats for the heavier right tail of a chi-square of
    few degrees of freedom (the same calibration as the block test of
    ``_surprised``). A typical truth falls short by more than this with
    probability below ~1e-8, so a particle set whose best particle does has
    lost the truth.
    """
    return 6.0 * math.sqrt(0.5 * max(n_obs, 1)) + 12.0


def _draw_components(
    jammed_xy: Tensor, contact_xy: Tensor, gap_m: Tensor, radius_m: Tensor, g: torch.Generator
) -> Tensor:
    """One draw per radius from the stratified mixture; NaN rows where a draw is void.

    The first ``BOX_SHARE`` of the rows come from the box, the next
    ``SINGLE_SHARE`` from the annuli (round robin), the rest from the pairs
    (round robin); with no pair (fewer than two distinct contacts) the pairs'
    share goes to the annuli, with no contact everything to the box.
    """
    n = radius_m.shape[0]
    k = contact_xy.shape[0]
    pairs = _pairs(contact_xy)
    n_box, n_single, _ = _counts(n, k, pairs.shape[0])
    r = radius_m
    u = torch.rand((n, 4), generator=g, dtype=DTYPE)
    lo = jammed_xy.max(0).values - r[:, None]
    hi = jammed_xy.min(0).values + r[:, None]
    out = lo + (hi - lo) * u[:, :2]
    out = torch.where((hi > lo).all(-1, keepdim=True), out, math.nan)
    rows = torch.arange(n)
    if n_single:
        s = rows[n_box : n_box + n_single]
        i = (s - n_box) % k
        rho = r[s] - gap_m[i] * u[s, 0]
        phi = 2.0 * math.pi * u[s, 1]
        out[s] = contact_xy[i] + rho[:, None] * torch.stack([phi.cos(), phi.sin()], -1)
    if n_box + n_single < n:
        s = rows[n_box + n_single :]
        ij = pairs[(s - n_box - n_single) % pairs.shape[0]]
        bi, bj = contact_xy[ij[:, 0]], contact_xy[ij[:, 1]]
        rho_i = r[s] - gap_m[ij[:, 0]] * u[s, 0]
        rho_j = r[s] - gap_m[ij[:, 1]] * u[s, 1]
        e = bj - bi
        d = torch.linalg.vector_norm(e, dim=-1)
        e = e / d[:, None]
        along = (rho_i**2 - rho_j**2 + d**2) / (2.0 * d)
        h = (rho_i**2 - along**2).sqrt()  # NaN where the two circles miss each other
        side = torch.where(u[s, 2] < 0.5, 1.0, -1.0).to(DTYPE)
        normal = torch.stack([-e[:, 1], e[:, 0]], -1)
        out[s] = bi + along[:, None] * e + (side * h)[:, None] * normal
    return out


def _pairs(contact_xy: Tensor) -> Tensor:
    """Index pairs (i < j) of contacts at least 1 cm apart, shape (n_pairs, 2)."""
    k = contact_xy.shape[0]
    ij = torch.combinations(torch.arange(k), 2) if k >= 2 else torch.zeros((0, 2), dtype=torch.long)
    if ij.numel():
        d = torch.linalg.vector_norm(contact_xy[ij[:, 1]] - contact_xy[ij[:, 0]], dim=-1)
        ij = ij[d > 0.01]  # coincident contacts have no intersection point
    return ij


def _counts(n: int, n_contacts: int, n_pairs: int) -> tuple[int, int, int]:
    """Draws from the box, the annuli and the pairs (stratified, summing to ``n``)."""
    if n_contacts == 0:
        return n, 0, 0
    n_box = max(1, round(BOX_SHARE * n))
    if n_pairs == 0:
        return n_box, n - n_box, 0
    n_single = round(SINGLE_SHARE * n)
    return n_box, n_single, n - n_box - n_single


def _mixture_log_density(
    xy: Tensor, jammed_xy: Tensor, contact_xy: Tensor, gap_m: Tensor, radius_m: Tensor
) -> Tensor:
    """Log density of the stratified mixture at ``xy`` (M, 2) given each row's radius, (M,).

    The deterministic-mixture (balance heuristic) density: every component
    evaluated at every draw, weighted by its share of the draws, so the
    importance weight of a draw does not depend on which component made it.
    Box: ``1 / area``. Annulus of contact ``i`` (polar draw, ``rho`` uniform
    on ``[r - gap_i, r]``): ``1 / (2 pi gap_i rho)``. Pair ``(i, j)`` (both
    radii uniform, then one of the two circle intersections): the Jacobian of
    ``c -> (|c - b_i|, |c - b_j|)`` is ``|cross(b_j - b_i, c - b_i)| /
    (rho_i rho_j)``, so ``|cross| / (2 gap_i gap_j rho_i rho_j)``.
    """
    n = xy.shape[0]
    k = contact_xy.shape[0]
    pairs = _pairs(contact_xy)
    n_box, n_single, n_pair = _counts(n, k, pairs.shape[0])
    r = radius_m
    lo = jammed_xy.max(0).values - r[:, None]
    hi = jammed_xy.min(0).values + r[:, None]
    inside = ((xy >= lo) & (xy <= hi)).all(-1)
    area = (hi - lo).clamp(min=0.0).prod(-1)
    q = torch.where(inside, (n_box / n) / area, 0.0)
    if k:
        rho = torch.cdist(xy, contact_xy)  # (M, K)
        ring = (rho <= r[:, None]) & (rho >= r[:, None] - gap_m)
        if n_single:
            ann = torch.where(ring, 1.0 / (2.0 * math.pi * gap_m * rho), 0.0)
            q = q + (n_single / n / k) * ann.sum(-1)
        if n_pair:
            i, j = pairs[:, 0], pairs[:, 1]
            e = contact_xy[j] - contact_xy[i]  # (n_pairs, 2)
            v = xy[:, None, :] - contact_xy[i]  # (M, n_pairs, 2)
            cross = (e[:, 0] * v[..., 1] - e[:, 1] * v[..., 0]).abs()
            dens = cross / (2.0 * gap_m[i] * gap_m[j] * rho[:, i] * rho[:, j])
            both = ring[:, i] & ring[:, j]
            q = q + (n_pair / n / pairs.shape[0]) * torch.where(both, dens, 0.0).sum(-1)
    return torch.log(q)


def sample_constraint_centres(
    jammed_xy: Tensor,
    contact_xy: Tensor,
    gap_m: Tensor,
    radius_m: Tensor,
    generator: torch.Generator,
) -> tuple[Tensor, Tensor]:
    """Centres consistent with a gated disk's jammed points and boundary contacts, with log q.

    Each row draws a centre for its own radius from a stratified mixture: a
    box around the centres that jam every jammed point (defensive), the
    annulus of each boundary contact and the intersections of the annuli of
    each pair of contacts; rows whose centre leaves a jammed point outside the
    disk are void. Importance weights ``prior x likelihood / exp(log_q)``
    then target the posterior given the radius.

    Parameters
    ----------
    jammed_xy : Tensor of shape (J, 2)
        The observations the jammer must jam (J >= 1).
    contact_xy : Tensor of shape (K, 2)
        Jammed side ``b`` of each boundary contact (K >= 0).
    gap_m : Tensor of shape (K,)
        Distance from ``b`` to the clear side of the contact: the centre lies
        in ``r - gap < |c - b| <= r``.
    radius_m : Tensor of shape (M,)
        Radius of each draw (drawn from the prior by the caller).
    generator : torch.Generator

    Returns
    -------
    xy : Tensor of shape (M, 2)
        Centres (NaN where void).
    log_q : Tensor of shape (M,)
        Log proposal density given the radius; ``-inf`` where void.
    """
    xy = _draw_components(jammed_xy, contact_xy, gap_m, radius_m, generator)
    log_q = constraint_log_density(xy, jammed_xy, contact_xy, gap_m, radius_m)
    return torch.where(torch.isfinite(log_q)[:, None], xy, math.nan), log_q


def constraint_log_density(
    xy: Tensor, jammed_xy: Tensor, contact_xy: Tensor, gap_m: Tensor, radius_m: Tensor
) -> Tensor:
    """Log density of :func:`sample_constraint_centres` at ``xy`` (M, 2) given each radius, (M,).

    ``-inf`` where a centre is not finite or leaves a jammed point outside its
    disk (the proposal's void rows).
    """
    far = torch.cdist(torch.nan_to_num(xy, nan=math.inf), jammed_xy).max(-1).values
    valid = torch.isfinite(xy).all(-1) & (far <= radius_m)
    log_q = _mixture_log_density(
        torch.where(valid[:, None], xy, 0.0), jammed_xy, contact_xy, gap_m, radius_m
    )
    return torch.where(valid, log_q, -math.inf)


class _Regeneration:
    """Collapse detection and regeneration of the localiser (``JammerLocaliser``).

    A mixin like :class:`~gdbn.inference.localisation.smc._TrackerUpdates`:
    it reads the localiser's settings (``regenerate``, ``regenerate_samples``,
    ``regenerate_min_gain_nats``) and state. Its random draws come from a
    generator of their own (``_regen_gen``), and a tracker's particles change
    only when a regeneration is accepted, so a flight with no accepted
    regeneration is draw for draw the flight without this mixin.
    """

    def _init_regeneration(
        self, regenerate: bool, samples: int, min_gain_nats: float, seed: int
    ) -> None:
        """Check and store the regeneration settings, and start its counters and stream."""
        _check_regeneration_args(regenerate, samples, min_gain_nats)
        self.regenerate = regenerate
        self.regenerate_samples = samples
        self.regenerate_min_gain_nats = float(min_gain_nats)
        # Regeneration draws from its own stream, so a collapse test that finds
        # nothing to repair leaves every other draw of the flight unchanged.
        self._regen_gen = torch.Generator().manual_seed(int(seed) + 2**40)
        self.n_regeneration_attempts_ = 0
        self.n_regenerations_ = 0
        self.regenerations_: list[dict] = []

    def _maybe_regenerate(self, k: int) -> bool:
        """Regenerate tracker ``k`` if its particles lost the data; whether they were replaced.

        Tried when the best particle's full-history deficit exceeds
        :func:`collapse_threshold` and the tracker has gained jammed
        observations since the last try: the proposal is built from them, so
        without new ones a retry would redraw from the same constraint (and a
        misfit no regeneration repairs, e.g. a moving jammer, would cost a try
        every block). Accepted when the best regenerated particle beats the
        best old one by more than ``regenerate_min_gain_nats`` on the same
        history.
        """
        tr = self._trackers[k]
        if not (self.regenerate and self.model.gated):
            return False
        sigma = self.model.sinr_noise_db
        n_obs = len(tr.hist_idx)
        deficit = collapse_deficit(tr.loglik, n_obs, sigma)
        if deficit <= collapse_threshold(n_obs):
            return False
        n_jammed = int(self._store.jammed[tr.hist_idx].sum())
        if n_jammed <= tr.regen_n_jammed:
            return False
        self.n_regeneration_attempts_ += 1
        out = self._regenerated(k)
        accepted = False
        if out is not None:
            xy, r, p, ll, hist, log_evidence, old_best, ess = out
            gain = float(ll.max()) - old_best
            if gain > self.regenerate_min_gain_nats:
                accepted = True
                self._install(k, xy, r, p, ll, hist, log_evidence, ess)
                self.n_regenerations_ += 1
                self.regenerations_.append(
                    {"tracker": k, "step": int(self._store.step[self._store.n - 1]),
                     "deficit_nats": deficit, "gain_nats": gain, "ess_draws": ess}
                )
        tr.regen_n_jammed = int(self._store.jammed[tr.hist_idx].sum())
        return accepted

    def _contacts(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
        """Return the evidence of tracker ``k``: history, jammed points, contacts, gaps.

        Jammed points are those the other trackers (at their theta*) do not
        explain; a contact is a step from a clear observation to such a point
        no longer than two UAV steps. Returns None without jammed points.
        """
        st = self._store
        tr = self._trackers[k]
        routed = np.sort(tr.hist_idx)
        _, sinr, signal, base = self._gather(k, routed)
        clear_db = physics.linear_to_db(signal / base)
        own = st.jammed[routed] & (sinr < clear_db - self.jam_threshold_db).numpy()
        if not own.any():
            return None
        own_idx = routed[own]
        jammed_xy = st.xy[own_idx]
        # Every observation a centre that jams all those points could feel: such
        # a centre lies within r_max of their mean, and feels within r_max of itself.
        mid = jammed_xy.mean(0)
        hist = np.union1d(routed, st.within(mid, 2.0 * self._r_max + self.reach_margin_m))
        nxt = hist[1:][np.diff(hist) == 1]  # i of the pairs (i - 1, i) of consecutive steps
        is_own, is_own_prev = np.isin(nxt, own_idx), np.isin(nxt - 1, own_idx)
        entering = is_own & ~st.jammed[nxt - 1]
        leaving = is_own_prev & ~st.jammed[nxt]
        b = np.concatenate([nxt[entering], nxt[leaving] - 1])
        a = np.concatenate([nxt[entering] - 1, nxt[leaving]])
        order = np.argsort(b, kind="stable")
        b, a = b[order], a[order]
        gap = np.hypot(*(st.xy[b] - st.xy[a]).T)
        ok = (gap > 0) & (gap <= 2.0 * float(self.scenario.uav.step_m))
        b, gap = b[ok], gap[ok]
        if len(b) > MAX_CONTACTS:
            pick = np.unique(np.linspace(0, len(b) - 1, MAX_CONTACTS).round().astype(int))
            b, gap = b[pick], gap[pick]
        return hist, jammed_xy, st.xy[b], gap

    def _regenerated(self, k: int):
        """Draw, weight and resample a new particle set for tracker ``k`` (None if impossible).

        Returns the new particles ``(xy, r, p)``, their full-history
        log-likelihood, the history, the importance estimate of the log
        evidence, the best old particle's log-likelihood on that history and
        the effective sample size of the weighted draws.
        """
        found = self._contacts(k)
        if found is None:
            return None
        hist, jammed_xy, contact_xy, gap = found
        m = self.model
        g = self._regen_gen
        n_draws = self.regenerate_samples
        r = m.radius_prior.sample(n_draws, g)
        p = m.power_prior.sample(n_draws, g)
        xy, log_q = sample_constraint_centres(
            torch.from_numpy(jammed_xy), torch.from_numpy(contact_xy),
            torch.from_numpy(gap), r, g,
        )
        valid = torch.isfinite(log_q)
        if not bool(valid.any()):
            return None
        path_xy, sinr, signal, base = self._gather(k, hist)
        cd = self.compute_dtype
        xy, r, p, log_q = xy[valid], r[valid], p[valid], log_q[valid]
        ll = m.log_likelihood(xy, r, p, path_xy, sinr, signal, base, cd)
        # Types are drawn from their prior, so only the position prior and the
        # likelihood over the proposal density remain in the weight.
        log_w = ll + m.log_prior_position(xy) - log_q
        norm = torch.logsumexp(log_w, 0)
        if not torch.isfinite(norm):
            return None
        tr = self._trackers[k]
        old = m.log_likelihood(
            tr.jammer_xy, tr.radius_m, tr.power_w, path_xy, sinr, signal, base, cd
        )
        idx = systematic_resample(log_w, g, n_out=self.n_particles)
        log_evidence = float(norm) - math.log(n_draws)
        ess = float(torch.exp(2.0 * norm - torch.logsumexp(2.0 * log_w, 0)))
        return xy[idx], r[idx], p[idx], ll[idx], hist, log_evidence, float(old.max()), ess

    def _install(self, k, xy, r, p, ll, hist, log_evidence, ess) -> None:
        """Make the regenerated set tracker ``k``'s particles, then rejuvenate them.

        ``ess`` is the effective sample size of the weighted draws: the
        resampled set holds about that many distinct points, so it gets the
        sweeps a resample-move gives a collapse to that ESS.
        """
        tr: _Tracker = self._trackers[k]
        tr.jammer_xy, tr.radius_m, tr.power_w, tr.loglik = xy, r, p, ll
        tr.log_weights = torch.full_like(tr.log_weights, -math.log(self.n_particles))
        tr.hist_idx = hist
        # The sequential estimate summed the collapsed blocks' misfit; the
        # importance estimate over the whole history replaces it.
        tr.log_evidence = log_evidence
        tr.n_resample += 1
        # Resampled duplicates of the draws: Metropolis sweeps spread them, one
        # extra set per decade of ESS below P (as after a collapse in smc).
        decades = math.log10(self.n_particles / min(max(ess, 1.0), self.n_particles))
        self._move(k, round(self.n_mcmc_steps * (1.0 + decades)))

    def _constraint_proposal(self, k: int, tr: _Tracker):
        """Return the independence proposal of a static gated tracker's move (None: none).

        A function ``(xy, r, r_new) -> (xy_new, log q(xy | r) - log q(xy_new |
        r_new))`` drawing each given particle a centre for its proposed radius
        from the constraint of the tracker's jammed points and contacts
        (:func:`sample_constraint_centres`); the density ratio is the
        Metropolis-Hastings correction of this independence proposal (the
        radius proposal itself is symmetric). Off with ``constraint_move_prob`` 0, without
        regeneration, under the physical model, for a moving tracker, and
        without jammed points of the tracker's own.
        """
        if (self.constraint_move_prob <= 0 or not (self.regenerate and self.model.gated)
                or tr.velocity is not None):
            return None
        found = self._contacts(k)
        if found is None:
            return None
        jammed_xy, contact_xy, gap = (torch.from_numpy(a) for a in found[1:])
        g = self._gen

        def propose(xy: Tensor, r: Tensor, r_new: Tensor) -> tuple[Tensor, Tensor]:
            # The draws are stratified by row (so many from the box, so many from
            # each annulus ...); shuffled, each particle's proposal is the
            # mixture whose density the ratio uses. The radius goes with its
            # draw (the mixture's density is given each row's radius).
            perm = torch.randperm(len(r_new), generator=g)
            new, log_q_new = sample_constraint_centres(
                jammed_xy, contact_xy, gap, r_new[perm], g)
            inv = torch.argsort(perm)
            new, log_q_new = new[inv], log_q_new[inv]
            log_q_old = constraint_log_density(xy, jammed_xy, contact_xy, gap, r)
            # a void draw (NaN, -inf density) is rejected: its ratio is -inf
            return torch.nan_to_num(new, nan=0.0), torch.where(
                torch.isfinite(log_q_new), log_q_old - log_q_new, -math.inf)

        return propose

    def _constraint_step(self, propose_c, sweep: int, xy: Tensor, r: Tensor, r_new: Tensor,
                         xy_new: Tensor) -> tuple[Tensor, Tensor]:
        """Put this sweep's constraint draws into ``xy_new``; return who took one, log ratio.

        On every other sweep only: the draws and densities cost about as much
        as the rest of a sweep, and alternate sweeps reach the arc about as
        often (a fixed schedule keeps each sweep a valid kernel).
        """
        n = xy.shape[0]
        indep = torch.zeros(n, dtype=torch.bool)
        q_term = torch.zeros(n, dtype=DTYPE)
        if propose_c is None or sweep % 2:
            return indep, q_term
        indep = torch.rand(n, generator=self._gen, dtype=DTYPE) < self.constraint_move_prob
        if bool(indep.any()):
            xy_new[indep], q_term[indep] = propose_c(xy[indep], r[indep], r_new[indep])
        return indep, q_term
