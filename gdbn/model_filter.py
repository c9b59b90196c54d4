"""The general Markov jump particle filter: any GDBN variant filtered through its own model.

This module owns :class:`ModelParticleFilter`, the filter that makes a GDBN's
Pyro levels the single source of truth (``docs/design.md``, "The model is the
engine"). Each particle is one draw of the variant's state dict (letter,
time in letter, continuous state and whatever the variant keeps there); one
step, batched over particles by a ``pyro.plate("particles", N)``:

1. propose: run the variant's :meth:`~gdbn.base.GDBN.init` (``t = 0``) or
   :meth:`~gdbn.base.GDBN.transition` under ``poutine.trace``, so letters and
   states are drawn from the variant's own distributions (a bootstrap
   proposal: constant-velocity dynamics, extra latents, ... are honoured);
2. weight: run :meth:`~gdbn.base.GDBN.observe` conditioned on ``z_t`` and
   weight each particle by its site's ``log_prob`` (``"likelihood"``), by the
   diagnostic message of its letter (``"diagnostic"``) or by both;
3. resample (systematic) when the effective sample size drops.

It reports the same :class:`~gdbn.particles.FilterRun` as the
Rao-Blackwellised :class:`~gdbn.mjpf.MarkovJumpParticleFilter`, which stays
the exact fast path for the base's linear-Gaussian levels (a test checks that
the two agree within Monte Carlo error). Sampling uses Pyro's global RNG
under ``poutine.seed``, seeded from the filter's generator, so a run is
reproducible and the caller's RNG state is left untouched.

References
----------
Krayani et al., eqs. (16), (18); Baydoun et al. (2018) for the MJPF;
``pyro/infer/smcfilter.py`` for filtering a Pyro model by trace and condition.
"""

from __future__ import annotations

import math
import numbers
from typing import Any, NamedTuple

import torch
from pyro import poutine

from gdbn._checks import check_option, check_scalar
from gdbn.divergences import diagnostic_message
from gdbn.particles import WEIGHTINGS, FilterRun, StepInfo, systematic_resample

__all__ = ["ModelParticleFilter", "ModelParticleState"]

_EPS = 1e-12


class ModelParticleState(NamedTuple):
    """The particle cloud of the general filter after a step.

    The first six fields mirror :class:`~gdbn.particles.ParticleState`; each
    particle's continuous state is a point (``cov`` is zero).

    Attributes
    ----------
    letter : LongTensor of shape (N,)
    duration : LongTensor of shape (N,)
    mean : Tensor of shape (N, n)
        The particles' continuous states ``x``.
    cov : Tensor of shape (n, n)
        Zeros.
    log_weight : Tensor of shape (N,)
        Normalised log weights.
    t : int
        Number of steps processed.
    state : dict
        The variant's full state dict, every entry batched over particles
        (the context entries are not).
    """

    letter: torch.Tensor
    duration: torch.Tensor
    mean: torch.Tensor
    cov: torch.Tensor
    log_weight: torch.Tensor
    t: int
    state: dict


def _as_batch(value: torch.Tensor, N: int) -> torch.Tensor:
    # A site whose distribution does not depend on the particles has batch
    # shape (); broadcast it to one value per particle.
    return value.expand(N) if value.dim() == 0 else value


def _letter_rows(fn: Any, N: int, K: int) -> torch.Tensor | None:
    # The probabilities of a letter site, one row per particle (None if the
    # site is not a Categorical, which leaves the KL abnormality undefined).
    while not hasattr(fn, "probs") and hasattr(fn, "base_dist"):
        fn = fn.base_dist
    probs = getattr(fn, "probs", None)
    if probs is None or probs.shape[-1] != K:
        return None
    return probs.expand(N, K)


def _mode_gap(fn: Any, value: torch.Tensor) -> torch.Tensor | None:
    # log p(mode) - log p(value): how far below the most probable observation
    # the observed one sits (1/2 a squared Mahalanobis norm for a Gaussian).
    try:
        mode = fn.mode
    except (AttributeError, NotImplementedError):
        return None
    return fn.log_prob(mode) - fn.log_prob(value)


class ModelParticleFilter:
    """Particle filter that proposes from and weights by a GDBN variant's own levels.

    Parameters
    ----------
    gdbn : GDBN
        A fitted variant; its ``init`` / ``transition`` / ``observe`` are run
        with a leading particle batch dimension on every state entry.
    n_particles : int
        ``N``.
    weighting : {"likelihood", "diagnostic", "both"}
        Particle weights: the observation site's ``log_prob``, the diagnostic
        message ``lambda(S)`` of the particle's letter, or their product.
    resample_threshold : float
        Resample when ``ESS < resample_threshold * N``.
    diagnostic_power : float
        ``n`` in ``lambda(S) proportional to D_B(S)^-n`` when the variant keeps
        the base's Gaussian observation level; otherwise ``lambda(S)`` is the
        variant's :meth:`~gdbn.base.GDBN.letter_log_likelihood`, normalised.
    jitter : float
        Diagonal jitter of the Bhattacharyya distances.
    continuous_abnormalities : bool
        Compute ``observation_distance`` and ``letter_distance``.
    context : dict, optional
        Per-call values copied into the state before ``init`` (as in
        :meth:`~gdbn.base.GDBN.model`); never resampled.

    Notes
    -----
    ``observation_distance`` is the weighted mean over particles of a
    quarter of ``log p(mode | x_i) - log p(z_t | x_i)`` under each particle's
    observation distribution: for a Gaussian ``N(H x_i, R)`` that is
    ``D_B(N(H x_i, R), N(z_t, R))``, the Rao-Blackwellised filter's distance
    with a point-mass particle. ``letter_distance`` is the Mahalanobis term
    ``|x_i - mean_S|^2 / 8`` of ``D_B`` under the letter's covariance.
    Two Pyro traces per step cost about 3-4 ms at 1000 particles (three times
    the Kalman path on the same model): the Kalman path is the
    one to fly online.
    """

    def __init__(
        self,
        gdbn: Any,
        n_particles: int = 1000,
        weighting: str = "likelihood",
        resample_threshold: float = 0.5,
        diagnostic_power: float = 3.0,
        jitter: float = 1e-9,
        continuous_abnormalities: bool = True,
        context: dict[str, Any] | None = None,
    ):
        check_scalar(n_particles, "n_particles", numbers.Integral, low=1)
        check_option(weighting, "weighting", WEIGHTINGS)
        check_scalar(resample_threshold, "resample_threshold", numbers.Real, low=0.0, high=1.0)
        check_scalar(diagnostic_power, "diagnostic_power", numbers.Real, low=0.0)
        check_scalar(jitter, "jitter", numbers.Real, low=0.0)
        check_option(continuous_abnormalities, "continuous_abnormalities", (True, False))
        self.gdbn = gdbn
        self.n_particles = int(n_particles)
        self.weighting = weighting
        self.resample_threshold = float(resample_threshold)
        self.diagnostic_power = float(diagnostic_power)
        self.jitter = float(jitter)
        self.continuous_abnormalities = continuous_abnormalities
        self.context = dict(context or {})
        self.n_letters = int(gdbn.n_letters_)
        self.dtype = torch.float64
        self._letter_chol = torch.linalg.cholesky(
            gdbn.letter_covs_ + self.jitter * torch.eye(gdbn.n_features_, dtype=self.dtype)
        )

    # -------------------------------------------------------------- messages

    def log_diagnostic(self, observation: torch.Tensor) -> torch.Tensor:
        """``log lambda(S)`` for one (finite) observation, shape (K,), normalised.

        Parameters
        ----------
        observation : Tensor
            ``z_t`` as the ``z_t`` site takes it.

        Returns
        -------
        Tensor of shape (K,)
        """
        g = self.gdbn
        if g.uses_base_observation():
            H, R = g.observation_matrix_, g.observation_cov_
            covs = H @ g.letter_covs_ @ H.T
            lam = diagnostic_message(
                observation, R, g.letter_means_ @ H.T, covs, n=self.diagnostic_power,
                jitter=self.jitter,
            )
            return torch.log(lam.clamp_min(_EPS))
        return torch.log_softmax(g.letter_log_likelihood(observation), dim=-1)

    # ------------------------------------------------------------------ steps

    def _seed(self, generator: torch.Generator | None) -> int:
        return int(torch.randint(2**32, (), generator=generator))  # numpy seeds are 32-bit

    def init(
        self, n_particles: int | None = None, generator: torch.Generator | None = None
    ) -> ModelParticleState:
        """Start a cloud at ``t = 0``, before the first observation.

        The initial letters and states are drawn by :meth:`step` at ``t = 0``
        (the variant's ``init``), so that one trace yields both the draw and
        the prediction ``P(S_0)`` of the KL abnormality.

        Parameters
        ----------
        n_particles : int, optional
            Overrides the constructor's ``n_particles``.
        generator : torch.Generator, optional
            Unused (kept for the signature of the Kalman path).

        Returns
        -------
        ModelParticleState
        """
        N = (
            self.n_particles
            if n_particles is None
            else check_scalar(n_particles, "n_particles", numbers.Integral, low=1)
        )
        n = self.gdbn.n_features_
        empty = torch.zeros(N, dtype=torch.int64)
        return ModelParticleState(
            letter=empty,
            duration=torch.ones(N, dtype=torch.int64),
            mean=torch.zeros(N, n, dtype=self.dtype),
            cov=torch.zeros(n, n, dtype=self.dtype),
            log_weight=torch.full((N,), -math.log(N), dtype=self.dtype),
            t=0,
            state=dict(self.context),
        )

    def _propose(self, cloud: ModelParticleState) -> tuple[dict, torch.Tensor | None]:
        # Draw every particle's step t from the variant's own level method.
        N, t = cloud.log_weight.shape[0], cloud.t
        state = dict(cloud.state)
        level = "init" if t == 0 else "transition"
        trace = self.gdbn.trace_level(level, state, t, n_particles=N)
        site = trace.nodes.get(f"letter_{t}")
        rows = None if site is None else _letter_rows(site["fn"], N, self.n_letters)
        letter = _as_batch(state["letter"], N)
        if t == 0:
            state["duration"] = torch.ones_like(letter)
        else:
            state["duration"] = torch.where(
                letter == cloud.letter, cloud.duration + 1, torch.ones_like(cloud.duration)
            )
        state["letter"] = letter
        return state, rows

    def _observe(self, state: dict, z: torch.Tensor, t: int) -> tuple[torch.Tensor, Any]:
        # Weight by the variant's observation site, conditioned on z_t.
        N = state["letter"].shape[0]
        name = f"z_{t}"
        trace = self.gdbn.trace_level("observe", state, t, n_particles=N, data={name: z})
        site = trace.nodes.get(name)
        if site is None or not site["is_observed"]:
            raise ValueError(
                f"{type(self.gdbn).__name__}.observe must sample the site {name!r}; got sites "
                f"{[k for k in trace.nodes if not k.startswith('_')]}"
            )
        loglik = _as_batch(site["fn"].log_prob(z), N).to(self.dtype)
        return loglik, site["fn"]

    def _kl(self, rows: torch.Tensor | None, log_lam: torch.Tensor, w_prev: torch.Tensor):
        # sum_i h_i symKL(P(.|i), lambda), over particles (each its own row).
        if rows is None:
            return torch.full((), math.nan, dtype=self.dtype)
        lam = log_lam.exp()
        log_rows = torch.log(rows.clamp_min(_EPS))
        return w_prev @ ((rows - lam) * (log_rows - log_lam)).sum(-1)

    def _continuous(self, state: dict, fn: Any, z: torch.Tensor, w_prev: torch.Tensor):
        nan = torch.full((), math.nan, dtype=self.dtype)
        if not self.continuous_abnormalities:
            return nan, nan
        N = w_prev.shape[0]
        gap = _mode_gap(fn, z)
        obs = nan if gap is None else w_prev @ (0.25 * _as_batch(gap, N)).to(self.dtype)
        x, letter = state["x"], state["letter"]
        if x.shape[-1:] != self.gdbn.letter_means_.shape[-1:]:
            return obs, nan
        diff = (x - self.gdbn.letter_means_[letter]).unsqueeze(-1)
        white = torch.linalg.solve_triangular(self._letter_chol[letter], diff, upper=False)
        return obs, w_prev @ (0.125 * white.pow(2).sum((-2, -1)))

    def step(
        self,
        state: ModelParticleState,
        observation: Any,
        control: Any = None,
        generator: torch.Generator | None = None,
    ) -> tuple[ModelParticleState, StepInfo]:
        """Process one observation.

        Parameters
        ----------
        state : ModelParticleState
            Cloud after step ``t - 1`` (or :meth:`init`).
        observation : Tensor
            ``z_t`` as the variant's ``z_t`` site takes it; a floating value
            with any NaN marks it missing.
        control : None
            Not supported on this path (controls are the Kalman path's);
            put per-step inputs in the ``context`` instead.
        generator : torch.Generator, optional
            Seeds the step's draws and the resampling.

        Returns
        -------
        state : ModelParticleState
        info : StepInfo
        """
        if control is not None:
            raise ValueError(
                "control must be None on the model path; got a control (read per-step "
                "inputs from the state through context= instead)"
            )
        z = torch.as_tensor(observation)
        if z.is_floating_point():
            z = z.to(self.dtype)
        missing = bool(z.is_floating_point() and torch.isnan(z).any())
        w_prev = state.log_weight.exp()
        with poutine.seed(rng_seed=self._seed(generator)):
            new, rows = self._propose(state)
            if missing:
                log_w, nan = state.log_weight, torch.full((), math.nan, dtype=self.dtype)
                lam = torch.full((self.n_letters,), math.nan, dtype=self.dtype)
                kl = obs_dist = letter_dist = nan
                log_evidence = torch.zeros((), dtype=self.dtype)
            else:
                loglik, fn = self._observe(new, z, state.t)
                log_lam = self.log_diagnostic(z)
                lam = log_lam.exp()
                kl = self._kl(rows, log_lam, w_prev)
                obs_dist, letter_dist = self._continuous(new, fn, z, w_prev)
                log_evidence = torch.logsumexp(state.log_weight + loglik, 0)
                incr = {
                    "likelihood": loglik,
                    "diagnostic": log_lam[new["letter"]],
                    "both": loglik + log_lam[new["letter"]],
                }[self.weighting]
                log_w = state.log_weight + incr
                log_w = log_w - torch.logsumexp(log_w, 0)
        return self._finish(state, new, log_w, generator, missing, kl, obs_dist, letter_dist,
                            lam, log_evidence)

    def _finish(self, prev, new, log_w, generator, missing, kl, obs_dist, letter_dist, lam,
                log_evidence) -> tuple[ModelParticleState, StepInfo]:
        # Summaries of the weighted cloud, then systematic resampling of every
        # particle-batched state entry (context entries are shared).
        w = log_w.exp()
        N, K = w.shape[0], self.n_letters
        x = new["x"] if new["x"].dim() > 1 else new["x"].unsqueeze(-1)
        letter_probs = torch.zeros(K, dtype=self.dtype).index_add_(0, new["letter"], w)
        ess = 1.0 / w.pow(2).sum()
        resample = bool(ess < self.resample_threshold * N)
        if resample:
            idx = systematic_resample(w, generator)
            new = {
                k: v[idx] if k not in self.context and torch.is_tensor(v) and v.dim() > 0
                and v.shape[0] == N else v
                for k, v in new.items()
            }
            log_w = torch.full_like(log_w, -math.log(N))
        xs = new["x"] if new["x"].dim() > 1 else new["x"].unsqueeze(-1)
        cloud = ModelParticleState(
            new["letter"], new["duration"], xs.to(self.dtype),
            torch.zeros(xs.shape[-1], xs.shape[-1], dtype=self.dtype), log_w, prev.t + 1, new,
        )
        info = StepInfo(
            abnormality=kl,
            observation_distance=obs_dist,
            letter_distance=letter_dist,
            diagnostic=lam,
            letter_probs=letter_probs,
            state_mean=w @ x.to(self.dtype),
            log_evidence=log_evidence,
            ess=ess,
            resampled=torch.tensor(resample),
            missing=torch.tensor(missing),
        )
        return cloud, info

    def run(
        self,
        observations: Any,
        controls: Any = None,
        seed: int | None = 0,
        generator: torch.Generator | None = None,
        state: ModelParticleState | None = None,
    ) -> FilterRun:
        """Filter a whole sequence.

        Parameters
        ----------
        observations : Tensor of shape (T, ...)
            ``z_0 .. z_{T-1}`` as the ``z_t`` sites take them (time first).
        controls : None
            Not supported on this path.
        seed : int, optional
            Seeds a fresh ``torch.Generator`` (ignored if ``generator`` is given).
        generator : torch.Generator, optional
        state : ModelParticleState, optional
            Cloud to continue from; :meth:`init` if omitted.

        Returns
        -------
        FilterRun
        """
        zs = torch.as_tensor(observations)
        if zs.dim() == 0:
            raise ValueError(f"observations must have time first, shape (T, ...); got {zs.shape}")
        if generator is None:
            generator = torch.Generator()
            generator.manual_seed(0 if seed is None else int(seed))
        if state is None:
            state = self.init(generator=generator)
        infos = []
        for t in range(zs.shape[0]):
            state, info = self.step(state, zs[t], None if controls is None else controls[t],
                                    generator)
            infos.append(info)
        stacked = {f: torch.stack([getattr(i, f) for i in infos]) for f in StepInfo._fields}
        return FilterRun(**stacked, final_state=state, n_missing=int(stacked["missing"].sum()))
