"""The online jammer localiser: one resample-move particle system per detected jammer.

This module owns :class:`JammerLocaliser`, the public face of the online
inference of jammer hypotheses ``theta_j = (q_j, r_j, p_j)`` (ground position,
jamming radius, transmit power) from the SINR the UAV measures (Section
III-C, eqs. 19-20): it takes one observation per step, decides when a jammed
observation needs a new tracker, routes observations to the trackers that
could feel them, and reports estimates, posteriors, theta* and mirror modes.
How a tracker is started, updated, resampled and moved lives in
:mod:`~gdbn.inference.localisation.smc`; the model whose posterior every
tracker holds is :class:`~gdbn.inference.localisation.JammerModel`.

References
----------
Eqs. (19) and (20), numbered as in docs/design.md, "Equation numbering"; the
mirror ambiguity of a straight pass in docs/design.md, "Decisions on the
paper's loose ends".
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor

from gdbn.datasets import physics
from gdbn.datasets.channel import Channel
from gdbn.datasets.env import PointChannel
from gdbn.datasets.scenario import Scenario
from gdbn.inference.localisation._common import (
    DTYPE,
    LOG_2PI,
    _check_localiser_args,
    _check_probability,
)
from gdbn.inference.localisation.dynamics import type_summary
from gdbn.inference.localisation.likelihood import predicted_sinr_db
from gdbn.inference.localisation.model import JammerModel
from gdbn.inference.localisation.particles import (
    _entropy,
    _ess,
    _ObservationStore,
    _Tracker,
    _weighted_moments,
    split_modes,
)
from gdbn.inference.localisation.physical import _PhysicalTraces
from gdbn.inference.localisation.priors import priors_from_world, world_prior_kwargs
from gdbn.inference.localisation.regenerate import _Regeneration
from gdbn.inference.localisation.smc import _TrackerUpdates
from gdbn.inference.localisation.tracking import _Dynamics

__all__ = ["JammerLocaliser"]


class JammerLocaliser(_TrackerUpdates, _Regeneration, _Dynamics, _PhysicalTraces):
    """Online localisation of every jammer the UAV meets, one particle system per jammer.

    Feed it one observation per trajectory step with :meth:`observe`. An
    observation is *jammed* when it lies more than ``jam_threshold_db`` below
    the nominal (jammer-free) SINR, which the UAV knows from the mission
    information. A jammed observation that no existing tracker explains (no
    appreciable weight of particles predicting it within ``jam_threshold_db``,
    the other trackers at their theta*) spawns a new tracker: importance
    sampling of :class:`JammerModel` over all stored observations near the
    entry point, with the detection guide (entry point on the disk boundary)
    as proposal, via :func:`pyro.infer.importance.vectorized_importance_weights`.
    Later observations are routed to the trackers whose particles could feel
    them (within ``r_max`` + cloud extent + ``reach_margin_m``; every tracker
    under the physical model), buffered, and processed in blocks of
    ``block_size`` or at once when the jammed/nominal status flips (a disk
    boundary: the informative moments). A block multiplies the weights by its
    likelihood; when the ESS falls below ``ess_threshold * n_particles``
    the particles are resampled systematically (sorted along the posterior's
    principal axis, so mirror modes keep their shares) and moved with
    Metropolis sweeps on the full history (random walk, plus reflections
    across the path that let the two modes of a straight pass rebalance),
    which leave the posterior invariant. A block that no particle fits
    (every particle misses an observation by many sigma, e.g. the next
    boundary crossing falls just outside a ~1 m posterior patch) forces a
    resample-move too. When even that leaves the best particle far below any
    fit the noise allows on the full history (a later touch pinned the jammer
    where no particle is; gated model), the particles are regenerated from
    the constraint the observations define (see
    :mod:`~gdbn.inference.localisation.regenerate`).

    Parameters
    ----------
    scenario : Scenario or Channel
        Mission information (CBS, channel parameters, area). Its jammers, if
        any, are dropped and never used.
    n_particles : int
        Particles per tracker P.
    radius_prior_m, power_prior_w
        Jammer type prior learned in training (see :class:`JammerModel`).
    position_bounds, sinr_noise_db, outlier_prob
        See :class:`JammerModel`.
    jam_threshold_db : float, optional
        Drop below the prediction that counts as jammed / unexplained;
        ``max(6, 6 sigma)`` dB by default.
    block_size : int
        Observations per tracker buffered before a block update.
    ess_threshold : float
        Resample-move when ESS < ``ess_threshold * n_particles``.
    n_mcmc_steps : int
        Metropolis sweeps per move, times ``1 + log10(P / ESS)`` (more after a
        stronger collapse).
    discrete_move_prob : float
        Per-step probability that a particle also proposes a new radius/power.
    mirror_move_prob : float
        Per-step probability that a particle proposes its reflection across a
        mirror axis of the data (the path of a straight pass) instead of a
        random-walk step; this keeps both modes of a mirror-ambiguous
        posterior at their right weights.
    arc_move_prob : float
        Per-step probability that a particle of a static gated tracker
        proposes a rotation about the centroid of its jammed observations
        instead of a random-walk step. The centres a boundary touch allows
        lie on an arc of that centroid, a few metres long and a fraction of
        a metre thick; an isotropic walk small enough to stay on it barely
        moves along it, which left the particles narrower than the posterior
        (docs/design.md, "Active sensing"). 0 gives the isotropic walk alone,
        draw for draw.
    constraint_move_prob : float
        Probability, on every other Metropolis sweep, that a particle of a
        static gated tracker proposes a fresh centre from the constraint of
        its jammed points and boundary contacts (the regeneration proposal,
        as an independence Metropolis-Hastings move; needs ``regenerate``). It reaches the whole
        arc in one step. 0 leaves the other moves' draws as without it.
    spawn_min_weight : float
        A jammed observation is explained by a tracker when at least this
        weight of its particles predicts it.
    explain_tolerance_m : float
        Radius widening used in that test, so a boundary point just outside a
        tracker's posterior goes to it (and rejuvenates it) instead of
        spawning a duplicate.
    defensive_prob : float
        Weight of the defensive disk in the detection guide.
    reach_margin_m : float
        Extra routing distance beyond ``r_max`` + cloud extent.
    merge_distance_m : float
        Two trackers whose theta* are closer than this are one jammer; the
        younger stops (it keeps its index, but leaves :meth:`estimates`,
        routing and ``n_trackers``).
    max_trackers : int
        At most this many trackers (further jammed observations are counted).
    theta_star_delta_nats : float
        Width of the near-optimal set from which theta* is taken: the
        particles whose A^jam exceeds the least by at most this many nats
        (0: the least itself). The default, 1 nat, is the expected
        log-likelihood deficit of the true (x, y) below the maximum in a
        regular fit (Wilks: chi^2_2 / 2 has mean 1), so particles inside it
        cannot be told from the best by the data; the gated likelihood is
        not regular (nearly flat along an arc, steep across it), so there
        the set is most of that arc.
    compute_dtype : torch.dtype
        Precision of the (particles x steps) likelihood intermediates of block
        updates and Metropolis sweeps; float32 halves their cost and changes
        log-likelihoods by ~1e-6 relative (sums are accumulated in float64;
        particles, weights and the detection-time Pyro model stay float64).
    regenerate : bool
        Regenerate a collapsed tracker's particles from the constraint of its
        jammed points and boundary contacts (gated model only).
    regenerate_samples : int
        Proposals drawn per regeneration (resampled down to ``n_particles``).
    regenerate_min_gain_nats : float
        A regeneration replaces the particles only when its best particle
        beats the best old one by more than this on the same history; 10 nats
        (a likelihood ratio of ~2e4) is far beyond the ~1 nat by which two
        fits of the same mode differ, so an accepted regeneration found data
        the old particles could not explain.
    speed_prior_mps : (lo, hi)
        Jammer speed range in m/s (a world's ``jammers.speed_mps``). Non-zero
        ``hi``: every particle carries a velocity (speed uniform in the range,
        heading uniform), observations see it at constant velocity, and the
        estimates report the position at the latest step and
        ``velocity_mps`` (see :mod:`~gdbn.inference.localisation.dynamics`).
        ``(0, 0)``, the default: static jammers, today's localiser draw for draw.
    switching : bool
        Jammers may switch on mid-mission (a world's ``jammers.switching``):
        clear observations before a hypothesis's switch-on time, marginalised
        over ``[0, spawn step]``, do not count against it. False by default.
    motion_noise_m : float
        Standard deviation of the position process noise per sqrt(step) of
        the propagate step (moving jammers only). 0 by default: the worlds'
        jammers keep their velocity, and a noise moves the particles off the
        centimetre-wide set that the full history's contacts allow while
        their cached log-likelihoods still count them on it.
    seed : int
        Seed of every random choice (the guide runs on a forked global RNG).

    Attributes
    ----------
    history : list of dict
        One record per tracker update: ``tracker``, ``step``, ``n_obs``,
        ``ess``, ``mean`` (2,), ``cov`` (2, 2), ``theta_star``, ``resampled``,
        ``acceptance``, ``log_evidence``.
    n_skipped_ : int
        Observations skipped because position or SINR was NaN/inf.
    n_observed_ : int
        Observations accepted.
    n_rescues_ : int
        Forced resample-moves after a block no particle fits.
    n_regeneration_attempts_, n_regenerations_ : int
        Collapses detected, and regenerations accepted.
    regenerations_ : list of dict
        One record per accepted regeneration: ``tracker``, ``step``,
        ``deficit_nats`` (the collapse), ``gain_nats`` (best new minus best
        old log-likelihood) and ``ess_draws`` (ESS of the weighted proposals).

    Notes
    -----
    Each tracker's likelihood puts the other trackers' jammers at their
    current theta* (a plug-in, refreshed at every block and move), so
    overlapping disks are explained jointly; the weights of earlier blocks
    are not revisited when another tracker's theta* moves. Jammers are
    modelled as static and always active unless ``speed_prior_mps`` or
    ``switching`` say otherwise (the true scenario's ``velocity_mps`` and
    ``active_from_step`` are never read); the outlier mixture
    (``outlier_prob``) softens remaining mismatch. With either option the
    constraint regeneration is off (its proposal knows neither velocity nor
    switch-on time).

    References
    ----------
    Eqs. (19) and (20): theta* = argmin_j A^jam(theta_j). With Gaussian
    prediction and diagnostic messages of equal variance sigma^2,
    D_KL(N(mu, sigma^2) || N(z, sigma^2)) = (mu - z)^2 / (2 sigma^2), so
    A^jam(theta) = -log p(z_1:T | theta) - T (log sigma + log(2 pi) / 2): the
    cumulative abnormality is the negative log-likelihood up to a constant.
    Differences of A^jam below ~1 nat are within the noise (in a regular
    two-parameter fit the truth itself falls 1 nat short of the best fit on
    average), so theta* is taken among the particles within
    ``theta_star_delta_nats`` of the least A^jam, cut to the mode (gap-split
    along the principal axis) of the least: the member minimising the
    importance-weighted summed distance to the others (the weighted medoid,
    against a strided subset of at most 64 members). With
    ``theta_star_delta_nats=0`` it is the maximum-likelihood particle.
    """

    def __init__(
        self,
        scenario: Scenario | Channel,
        n_particles: int = 1000,
        *,
        radius_prior_m: Any = (50.0,),
        power_prior_w: Any = (0.2, 0.5, 1.0),
        position_bounds: Sequence[Sequence[float]] | None = None,
        sinr_noise_db: float | None = None,
        outlier_prob: float = 0.0,
        jam_threshold_db: float | None = None,
        block_size: int = 16,
        ess_threshold: float = 0.5,
        n_mcmc_steps: int = 8,
        discrete_move_prob: float = 0.2,
        mirror_move_prob: float = 0.2,
        arc_move_prob: float = 0.5,
        constraint_move_prob: float = 0.25,
        spawn_min_weight: float = 1e-3,
        explain_tolerance_m: float = 3.0,
        defensive_prob: float = 0.1,
        reach_margin_m: float = 10.0,
        merge_distance_m: float = 10.0,
        max_trackers: int = 50,
        theta_star_delta_nats: float = 1.0,
        compute_dtype: torch.dtype = torch.float32,
        regenerate: bool = True,
        regenerate_samples: int = 16384,
        regenerate_min_gain_nats: float = 10.0,
        speed_prior_mps: Sequence[float] = (0.0, 0.0),
        switching: bool = False,
        motion_noise_m: float = 0.0,
        seed: int = 0,
    ):
        _check_localiser_args(
            n_particles, block_size, ess_threshold, n_mcmc_steps, defensive_prob,
            theta_star_delta_nats, compute_dtype,
        )
        self._init_regeneration(regenerate, regenerate_samples, regenerate_min_gain_nats, seed)
        self._init_dynamics(speed_prior_mps, switching, motion_noise_m)
        self._init_physical()
        self.model = JammerModel(
            scenario,
            radius_prior_m=radius_prior_m,
            power_prior_w=power_prior_w,
            position_bounds=position_bounds,
            sinr_noise_db=sinr_noise_db,
            outlier_prob=outlier_prob,
        )
        self.scenario = self.model.scenario
        self.channel = self.model.channel
        self.n_particles = n_particles
        sigma = self.model.sinr_noise_db
        self.jam_threshold_db = (
            max(6.0, 6.0 * sigma) if jam_threshold_db is None else float(jam_threshold_db)
        )
        self.block_size = block_size
        self.ess_threshold = float(ess_threshold)
        self.n_mcmc_steps = n_mcmc_steps
        self.discrete_move_prob = float(discrete_move_prob)
        self.mirror_move_prob = float(mirror_move_prob)
        self.arc_move_prob = _check_probability("arc_move_prob", arc_move_prob)
        self.constraint_move_prob = _check_probability("constraint_move_prob",
                                                       constraint_move_prob)
        self.spawn_min_weight = float(spawn_min_weight)
        self.explain_tolerance_m = float(explain_tolerance_m)
        self.defensive_prob = float(defensive_prob)
        self.reach_margin_m = float(reach_margin_m)
        self.merge_distance_m = float(merge_distance_m)
        self.max_trackers = int(max_trackers)
        self.theta_star_delta_nats = float(theta_star_delta_nats)
        self.compute_dtype = compute_dtype
        self.seed = int(seed)
        self._init_state()

    def _init_state(self) -> None:
        """Start the localiser's stream, observation store, trackers and counters."""
        self._gen = torch.Generator().manual_seed(self.seed)
        self._point = PointChannel(self.scenario)
        self._noise_w = self.model.noise_w
        self._r_max = self.model.radius_prior.upper
        self._store = _ObservationStore()
        self._trackers: list[_Tracker] = []
        self.history: list[dict] = []
        self.n_skipped_ = 0
        self.n_observed_ = 0
        self.n_unspawned_ = 0
        self.n_rescues_ = 0
        self._scale_mix = torch.tensor([0.25, 1.0, 4.0], dtype=DTYPE)

    @classmethod
    def from_world(
        cls, world: Any, scenario: Scenario | Channel, n_particles: int = 1000, **kwargs: Any
    ) -> JammerLocaliser:
        """Build a localiser with the jammer-type priors a fitted world model learned.

        The same priors :class:`~gdbn.inference.agent.ActiveInferenceAgent`
        flies with (see :func:`~gdbn.inference.localisation.priors_from_world`).

        Parameters
        ----------
        world : gdbn.models.world.WorldModel
        scenario : Scenario or Channel
        n_particles : int
        **kwargs
            Other constructor arguments (``seed``, ``block_size``, ...).
        """
        radii, powers = priors_from_world(world)
        return cls(scenario, n_particles, radius_prior_m=radii, power_prior_w=powers, **kwargs)

    @classmethod
    def for_world(
        cls, scenario: Scenario | Channel, world: Any, n_particles: int = 1000, **kwargs: Any
    ) -> JammerLocaliser:
        """Build a localiser with a world file's jammer prior: types, speeds, switching.

        Parameters
        ----------
        scenario : Scenario or Channel
        world : gdbn.datasets.world.World or its ``jammers`` (JammerPrior)
            Radius and power value sets, ``speed_mps`` and ``switching``.
        n_particles : int
        **kwargs
            Other constructor arguments; explicit ones win over the world's.

        References
        ----------
        docs/design.md, "Worlds".
        """
        kw = world_prior_kwargs(world)
        kw.update(kwargs)
        return cls(scenario, n_particles, **kw)

    # -- public API ----------------------------------------------------------------
    @property
    def n_trackers(self) -> int:
        """Number of jammers being tracked (merged duplicates excluded)."""
        return sum(tr.merged_into is None for tr in self._trackers)

    def _active(self) -> list[int]:
        return [k for k, tr in enumerate(self._trackers) if tr.merged_into is None]

    def observe(
        self, position_xy: Sequence[float], sinr_db: float, step: int, heading=None
    ) -> list[dict]:
        """Take one observation (buffered; blocks are processed internally).

        Parameters
        ----------
        position_xy : sequence of 2 floats
            UAV ground position of the measurement.
        sinr_db : float
            Measured SINR. NaN or inf observations are skipped and counted in
            ``n_skipped_``.
        step : int
            Time step of the measurement.
        heading : sequence of 2 floats, optional
            UAV heading. Used only when this observation spawns a tracker and
            the previous stored observation is not a usable nominal one (e.g.
            the very first): the guide then assumes a boundary crossing one
            ``uav.step_m`` back along it. A wrong guess costs efficiency, not
            correctness (the guide's defensive disk covers every centre that
            could jam this point).

        Returns
        -------
        list of dict
            Events: ``{"event": "spawn" | "update" | "merge" | "skip", ...}``.
        """
        x = float(position_xy[0])
        y = float(position_xy[1])
        z = float(sinr_db)
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
            self.n_skipped_ += 1
            return [{"event": "skip", "step": int(step), "reason": "non-finite observation"}]
        signal = self._point.signal_w(x, y)
        nominal_db = physics.linear_to_db(signal / self._noise_w)
        jammed = z < nominal_db - self.jam_threshold_db
        idx = self._store.append(x, y, z, signal, int(step), jammed)
        self.n_observed_ += 1
        events: list[dict] = []
        near = []
        for k, tr in enumerate(self._trackers):
            if tr.merged_into is not None:
                continue
            cx, cy, reach = self._routing_disk(tr, int(step))
            dx = x - cx
            dy = y - cy
            if dx * dx + dy * dy <= reach * reach:
                near.append(k)
        if not self.model.gated:
            # physical jamming: every step is "jammed"; the trace decides (physical.py)
            unexplained = self._physical_unexplained()
        else:
            unexplained = jammed and not self._explained(near, idx, x, y, z, signal, int(step))
        if unexplained:
            if len(self._trackers) < self.max_trackers:
                events.append(self._spawn(idx, int(step), heading))
            else:
                self.n_unspawned_ += 1
        for k in near:
            tr = self._trackers[k]
            tr.pending.append(idx)
            if len(tr.pending) >= self.block_size or jammed != tr.last_jammed:
                events.extend(self._process(k))
            tr.last_jammed = jammed
            if not self.model.gated and self._maybe_reseed(k):
                events.append({"event": "update", "tracker": k, "step": int(step),
                               "n_obs": 0, "ess": _ess(tr.log_weights), "resampled": True,
                               "regenerated": True})
        if any(e["event"] in ("spawn", "update") for e in events):
            events.extend(self._merge())
        if not self.model.gated:
            events.extend(self._maybe_prune())
        return events

    def flush(self) -> list[dict]:
        """Process every buffered observation now; returns the events."""
        events: list[dict] = []
        for k in self._active():
            events.extend(self._process(k))
        if events:
            events.extend(self._merge())
        return events

    def estimates(self, flush: bool = False) -> list[dict]:
        """Summary of every tracker's posterior.

        Parameters
        ----------
        flush : bool
            Process buffered observations first (by default the estimates
            reflect the blocks processed so far; boundary crossings are
            always processed at once).

        Returns
        -------
        list of dict
            Per tracker: ``position`` [x, y], ``radius_m`` and ``power_w`` of
            theta* (eq. 20: the medoid of the particles within
            ``theta_star_delta_nats`` of the least A^jam);
            ``position_mean`` and ``position_cov`` (2 x 2) of the weighted
            posterior; ``radius_mean_m``, ``power_probs`` {value: prob} (or
            ``power_mean_w``); ``ess``, ``weight_entropy`` (nats), ``n_obs``,
            ``spawn_step``, ``log_evidence``, ``abnormality`` (A^jam of theta*);
            ``radius_probs`` {value: prob} for a discrete radius prior and
            ``type`` {``radius_m``, ``power_w``, ``probability``}: the most
            probable jammer type and its posterior probability. With a speed
            prior, ``position`` and ``position_mean`` are at the latest
            observed step and ``velocity_mps`` is theta*'s velocity.
        """
        if flush:
            self.flush()
        out = []
        for k in self._active():
            tr = self._trackers[k]
            mean, cov = _weighted_moments(tr.jammer_xy, tr.log_weights)
            w = torch.softmax(tr.log_weights, 0)
            x, y, r, p = tr.theta_star
            est = {
                "tracker": k,
                "position": [x, y],
                "radius_m": r,
                "power_w": p,
                "position_mean": mean.tolist(),
                "position_cov": cov.tolist(),
                "radius_mean_m": float((w * tr.radius_m).sum()),
                "ess": _ess(tr.log_weights),
                "weight_entropy": _entropy(tr.log_weights),
                "n_obs": int(len(tr.hist_idx)),
                "spawn_step": tr.spawn_step,
                "log_evidence": tr.log_evidence,
                "abnormality": float(self.cumulative_abnormality(k)[tr.theta_star_index]),
            }
            est.update(type_summary(w, tr.radius_m, tr.power_w, self.model))
            if self.moving:
                self._motion_estimate(tr, est)
            out.append(est)
        return out

    def posterior(self, k: int) -> tuple[dict[str, Tensor], Tensor]:
        """Return the weighted particle posterior of tracker ``k``.

        Returns
        -------
        jammer_particles : dict of Tensor
            ``jammer_xy`` (P, 2), ``radius_m`` (P,), ``power_w`` (P,) (copies);
            ``velocity_mps`` (P, 2) with a speed prior (positions are then at
            the tracker's last processed step).
        log_weights : Tensor of shape (P,)
            Normalised (``logsumexp == 0``).
        """
        tr = self._tracker(k)
        particles = {
            "jammer_xy": tr.jammer_xy.clone(),
            "radius_m": tr.radius_m.clone(),
            "power_w": tr.power_w.clone(),
        }
        if tr.velocity is not None:
            # positions at the tracker's reference step (``ref_step``), m/s
            particles["velocity_mps"] = tr.velocity.clone()
        return particles, tr.log_weights.clone()

    def cumulative_abnormality(self, k: int) -> Tensor:
        """A^jam of eq. (19) for every particle of tracker ``k``, shape (P,).

        Computed as ``-loglik - T (log sigma + log(2 pi) / 2)`` over the
        tracker's processed history: exactly ``sum_t (mu_t - z_t)^2 / (2 sigma^2)``
        for the pure Gaussian model (up to the outlier mixture otherwise).

        References
        ----------
        Eq. (19).
        """
        tr = self._tracker(k)
        const = math.log(self.model.sinr_noise_db) + 0.5 * LOG_2PI
        return -tr.loglik - len(tr.hist_idx) * const

    def theta_star(self, k: int) -> dict:
        """theta* of eq. (20) for tracker ``k``: the medoid of the near-least-A^jam particles."""
        x, y, r, p = self._tracker(k).theta_star
        return {"position": [x, y], "radius_m": r, "power_w": p}

    def posterior_modes(self, k: int, min_separation_m: float = 5.0) -> list[dict]:
        """Split tracker ``k``'s position posterior along its principal axis at the widest gap.

        One mode, or two when the weighted particles leave a gap wider than
        ``min_separation_m`` (the mirror ambiguity of a straight pass); see
        :func:`~gdbn.inference.localisation.particles.split_modes`.
        """
        tr = self._tracker(k)
        return split_modes(tr.jammer_xy, tr.log_weights, min_separation_m)

    def predicted_sinr_db(
        self, path_xy, jammer_xy=None, radius_m=None, power_w=None
    ) -> Tensor:
        """Predicted SINR along a path, batched over particles x steps x jammers.

        Parameters
        ----------
        path_xy : Tensor of shape (T, 2)
        jammer_xy : Tensor of shape (..., J, 2), optional
            Hypotheses; every tracker's theta* by default (J = n_trackers).
        radius_m, power_w : Tensor of shape (..., J), optional

        Returns
        -------
        Tensor of shape (..., T)
        """
        if jammer_xy is None:
            stars = torch.tensor(
                [self._trackers[k].theta_star for k in self._active()], dtype=DTYPE
            )
            stars = stars.reshape(-1, 4)
            jammer_xy, radius_m, power_w = stars[:, :2], stars[:, 2], stars[:, 3]
        return predicted_sinr_db(self.channel, path_xy, jammer_xy, radius_m, power_w)

