"""The Rao-Blackwellised Markov jump particle filter (MJPF) and its abnormality signals.

This module owns the exact fast path of GDBN filtering, used while a
variant keeps the base's linear-Gaussian levels (the general path over any
variant's own levels is :mod:`gdbn.model_filter`; a test checks they agree
within Monte Carlo error): :class:`MarkovJumpParticleFilter`
propagates ``N`` particles, each carrying a letter (discrete superstate, with
the time already spent in it) and a Kalman filter over the continuous state.
One step, batched over particles in a handful of torch operations:

1. predict every particle's letter from its transition row (optionally the
   time-in-letter row), or keep the initial letter at ``t = 0``;
2. predict its continuous state with the letter's dynamics
   ``x_t = A x_{t-1} + B U_S + w`` (``U_S`` the letter's mean derivative, or a
   given control);
3. update the Kalman filters with the observation ``z_t``;
4. weight the particles by the Kalman likelihood (``"likelihood"``: exact
   Bayesian filtering, which for point-mass continuous states is the HMM
   forward algorithm), by the diagnostic message ``lambda(S)`` of their
   letter (``"diagnostic"``, as the authors do) or by both;
5. resample (systematic) when the effective sample size drops.

Every step reports the paper's abnormalities: the discrete KL abnormality
``sum_i h_i [KL(P(.|i) || lambda) + KL(lambda || P(.|i))]`` and two continuous
ones (Bhattacharyya distances between the prediction and the observation, and
between the prediction and the letter's Gaussian). A NaN observation (sensor
dropout) skips the update; its abnormalities are NaN and it is counted.

References
----------
Krayani et al., eqs. (16), (18) (KL abnormality between prediction ``pi`` and
diagnostic message ``lambda``); Baydoun et al. (2018) for the MJPF.
"""

from __future__ import annotations

import math
import numbers
from typing import Any

import torch

import gdbn
from gdbn._checks import check_option, check_scalar
from gdbn.divergences import bhattacharyya_gaussian
from gdbn.kalman import (
    as_covariance,
    check_linear_gaussian_levels,
    kalman_predict,
    kalman_update,
    whiten,
)
from gdbn.particles import WEIGHTINGS, FilterRun, ParticleState, StepInfo, systematic_resample
from gdbn.transitions import TransitionTable, sample_categorical

__all__ = [
    "FilterRun",
    "MarkovJumpParticleFilter",
    "ParticleState",
    "StepInfo",
    "systematic_resample",
]

_EPS = 1e-12


def _half_logdet_chol(L: torch.Tensor) -> torch.Tensor:
    # log det(L L^T) / 2 from a Cholesky factor.
    return torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1)


def _half_logdet(M: torch.Tensor) -> torch.Tensor:
    # log det(M) / 2 of a symmetric positive definite matrix.
    return _half_logdet_chol(torch.linalg.cholesky(M))


class MarkovJumpParticleFilter:
    """Particle filter over letters with a Kalman filter per particle.

    Parameters
    ----------
    table : TransitionTable
        Fitted letter table (``K`` letters).
    letter_means : array-like of shape (K, n)
        Letter Gaussians' means, in state space.
    letter_covs : array-like of shape (K, n, n)
        Letter Gaussians' covariances.
    drift : array-like of shape (K, n), optional
        ``B U_S``: the letter's deterministic input (its mean derivative);
        zeros if omitted.
    transition_matrix : array-like of shape (n, n) or (K, n, n), optional
        ``A`` (shared or per letter); identity if omitted.
    process_cov : float or array-like of shape (n,), (n, n) or (K, n, n)
        ``Q`` (zero gives point-mass continuous states).
    observation_matrix : array-like of shape (m, n), optional
        ``H``; identity if omitted.
    observation_cov : float or array-like of shape (m,) or (m, m)
        ``R``, positive definite.
    control_matrix : array-like of shape (n, c), optional
        ``B`` applied to controls passed to :meth:`step` (identity if omitted).
    n_particles : int
        ``N``.
    weighting : {"likelihood", "diagnostic", "both"}
        Particle weights: Kalman likelihood, diagnostic message ``lambda(S)``
        (``D_B^-n``), or their product.
    use_durations : bool
        Predict letters with the time-in-letter rows of ``table``.
    resample_threshold : float
        Resample when ``ESS < resample_threshold * N`` (1.0: every step).
    diagnostic_power : float
        ``n`` in ``lambda(S) proportional to D_B(S)^-n``.
    initial_mean : array-like of shape (n,), optional
        Prior mean of ``x_0``; the particle letter's mean if omitted.
    initial_cov : array-like of shape (n, n), optional
        Prior covariance of ``x_0``; the letter's covariance if omitted. Giving
        it (with shared ``A`` and ``Q``) keeps one covariance for all particles,
        the fast path.
    jitter : float
        Diagonal jitter in the Bhattacharyya distances (point masses stay finite).
    continuous_abnormalities : bool
        Compute the two continuous abnormalities (about a third of a step's
        cost); if False their fields are NaN.
    dtype : torch.dtype
        Floating dtype of all tensors.

    Notes
    -----
    A step is a few dozen torch operations on tensors of a few thousand
    elements, about 0.4-0.6 ms of CPU at 1000 particles, 20 letters and a 2-D
    state on the shared-covariance path (``initial_cov`` given, shared ``A``
    and ``Q``); one covariance per particle costs 3-4 times more. Run it with
    ``torch.set_num_threads(1)``: intra-op threads cannot help tensors this
    small, and on a busy machine their spinning slowed a filter 80-fold.

    References
    ----------
    Krayani et al., eqs. (16), (18); Baydoun et al. (2018).
    """

    def __init__(
        self,
        table: TransitionTable,
        letter_means: Any,
        letter_covs: Any,
        drift: Any = None,
        transition_matrix: Any = None,
        process_cov: Any = 0.0,
        observation_matrix: Any = None,
        observation_cov: Any = 1.0,
        control_matrix: Any = None,
        n_particles: int = 1000,
        weighting: str = "likelihood",
        use_durations: bool = False,
        resample_threshold: float = 0.5,
        diagnostic_power: float = 3.0,
        initial_mean: Any = None,
        initial_cov: Any = None,
        jitter: float = 1e-9,
        continuous_abnormalities: bool = True,
        dtype: torch.dtype = torch.float64,
    ):
        if not isinstance(table, TransitionTable) or getattr(table, "probs_", None) is None:
            raise TypeError(f"table must be a fitted TransitionTable; got {table!r}")
        check_scalar(n_particles, "n_particles", numbers.Integral, low=1)
        check_option(weighting, "weighting", WEIGHTINGS)
        check_option(use_durations, "use_durations", (True, False))
        check_scalar(resample_threshold, "resample_threshold", numbers.Real, low=0.0, high=1.0)
        check_scalar(diagnostic_power, "diagnostic_power", numbers.Real, low=0.0)
        check_scalar(jitter, "jitter", numbers.Real, low=0.0)
        check_option(continuous_abnormalities, "continuous_abnormalities", (True, False))
        if use_durations and getattr(table, "hazard_", None) is None:
            raise ValueError(
                "use_durations=True needs a table fitted with durations=True; got "
                "a table without hazard_"
            )
        mu, Sigma, b, A, Q, H, R = check_linear_gaussian_levels(
            table.n_letters_, letter_means, letter_covs, drift, transition_matrix,
            process_cov, observation_matrix, observation_cov, dtype,
        )
        K, n, m = table.n_letters_, mu.shape[1], H.shape[0]
        self.table = table
        self.letter_means = mu
        self.letter_covs = Sigma
        self.drift = b
        self.transition_matrix = A
        self.process_cov = Q
        self.observation_matrix = H
        self.observation_cov = R
        self.control_matrix = (
            None if control_matrix is None else torch.as_tensor(control_matrix, dtype=dtype)
        )
        self.n_particles = int(n_particles)
        self.weighting = weighting
        self.use_durations = use_durations
        self.resample_threshold = float(resample_threshold)
        self.diagnostic_power = float(diagnostic_power)
        self.initial_mean = (
            None if initial_mean is None else torch.as_tensor(initial_mean, dtype=dtype)
        )
        self.initial_cov = (
            None if initial_cov is None else as_covariance(initial_cov, n, "initial_cov", dtype)
        )
        self.jitter = float(jitter)
        self.continuous_abnormalities = continuous_abnormalities
        self.dtype = dtype
        self.n_letters, self.state_dim, self.obs_dim = K, n, m
        self._precompute()

    def _precompute(self) -> None:
        # Everything that does not depend on the observation or the particles
        # is computed once here, so that a step is a few dozen small torch ops.
        dt, K, n, m = self.dtype, self.n_letters, self.state_dim, self.obs_dim
        H, R = self.observation_matrix, self.observation_cov
        jit_n = self.jitter * torch.eye(n, dtype=dt)
        jit_m = self.jitter * torch.eye(m, dtype=dt)

        probs = self.table.probs_.to(dt)
        self._probs = probs
        self._log_probs = torch.log(probs.clamp_min(_EPS))
        cdf = probs.cumsum(-1)
        # Dividing by the row total makes the last entry (and any run of
        # trailing zero-probability entries) exactly 1, so u < 1 never lands on
        # an impossible letter whatever the rounding of cumsum.
        self._cdf = cdf / cdf[:, -1:]
        p0 = self.table.initial_probs_.to(dt)
        self._initial_probs = p0
        self._log_initial_probs = torch.log(p0.clamp_min(_EPS))

        # lambda(S) compares N(z, R) with each letter seen through H; only the
        # Mahalanobis term depends on z.
        cov_z = H @ self.letter_covs @ H.T + jit_m
        Rj = R + jit_m
        mid = 0.5 * (cov_z + Rj)
        self._diag_mean = self.letter_means @ H.T
        self._diag_chol = torch.linalg.cholesky(mid)
        self._half_logdet_R = _half_logdet(Rj)
        self._diag_const = _half_logdet(mid) - 0.5 * (_half_logdet(cov_z) + self._half_logdet_R)
        self._half_logdet_letters = _half_logdet(self.letter_covs + jit_n)
        self._jit_n, self._jit_m = jit_n, jit_m
        self._identity_obs = m == n and bool(torch.equal(H, torch.eye(n, dtype=dt)))
        self._eye_n = torch.eye(n, dtype=dt).expand(K, n, n)
        self._true = torch.tensor(True)
        self._false = torch.tensor(False)
        self._nan = torch.full((), float("nan"), dtype=dt)
        self._nan_k = torch.full((K,), float("nan"), dtype=dt)
        self._zero = torch.zeros((), dtype=dt)

    # -------------------------------------------------------------- messages

    def diagnostic_message(self, observation: torch.Tensor) -> torch.Tensor:
        """``lambda(S)`` for one observation.

        Parameters
        ----------
        observation : Tensor of shape (m,)
            ``z_t`` (finite).

        Returns
        -------
        Tensor of shape (K,)
            Probability vector ``proportional to D_B(N(z_t, R), N(H mean_S, H cov_S H^T))^-n``.

        References
        ----------
        Krayani et al., after eq. (16): ``lambda(c_t) = P(z_t | c_t)``.
        """
        return torch.softmax(self._log_diagnostic(observation), dim=-1)

    def _log_diagnostic(self, z: torch.Tensor) -> torch.Tensor:
        # Unnormalised log lambda: -n log D_B, with D_B floored so an observation
        # sitting on a letter cannot divide by zero.
        diff = (z - self._diag_mean).unsqueeze(-1)
        white = torch.linalg.solve_triangular(self._diag_chol, diff, upper=False)
        db = 0.125 * white.pow(2).sum((-2, -1)) + self._diag_const
        return -self.diagnostic_power * torch.log(db.clamp_min(_EPS))

    # ------------------------------------------------------------------ steps

    def init(
        self, n_particles: int | None = None, generator: torch.Generator | None = None
    ) -> ParticleState:
        """Draw the initial cloud: letters from ``P(S_0)``, states from their prior.

        Parameters
        ----------
        n_particles : int, optional
            Overrides the constructor's ``n_particles``.
        generator : torch.Generator, optional

        Returns
        -------
        ParticleState
            At ``t = 0``, before the first observation.
        """
        N = (
            self.n_particles
            if n_particles is None
            else check_scalar(n_particles, "n_particles", numbers.Integral, low=1)
        )
        K = self.n_letters
        letter = sample_categorical(self._initial_probs.expand(N, K), generator)
        mean = (
            self.letter_means[letter]
            if self.initial_mean is None
            else self.initial_mean.expand(N, self.state_dim).clone()
        )
        cov = self.letter_covs[letter] if self.initial_cov is None else self.initial_cov
        return ParticleState(
            letter=letter,
            duration=torch.ones(N, dtype=torch.int64),
            mean=mean,
            cov=cov,
            log_weight=torch.full((N,), -math.log(N), dtype=self.dtype),
            t=0,
        )

    def step(
        self,
        state: ParticleState,
        observation: Any,
        control: Any = None,
        generator: torch.Generator | None = None,
    ) -> tuple[ParticleState, StepInfo]:
        """Process one observation.

        Parameters
        ----------
        state : ParticleState
            Cloud after step ``t - 1`` (or :meth:`init`).
        observation : Tensor of shape (m,)
            ``z_t``; any NaN marks it missing.
        control : Tensor of shape (c,) or (N, c), optional
            Replaces the letters' drift ``U_S`` by ``B u``.
        generator : torch.Generator, optional

        Returns
        -------
        state : ParticleState
        info : StepInfo
        """
        z = torch.as_tensor(observation, dtype=self.dtype)
        if z.shape != (self.obs_dim,):
            raise ValueError(f"observation must have shape ({self.obs_dim},); got {tuple(z.shape)}")
        w_prev = state.log_weight.exp()
        # 1-2. Letter and continuous prediction (t = 0 uses the prior of x_0).
        letter, duration, pred_mean, pred_cov, prior_rows = self._predict(state, control, generator)
        missing = bool(torch.isnan(z).any())
        if missing:
            mean, cov, log_w = pred_mean, pred_cov, state.log_weight
            lam = self._nan_k
            abnormality = obs_dist = letter_dist = self._nan
            log_evidence = self._zero
        else:
            # 3-4. Kalman update of every particle, abnormalities, weights.
            mean, cov, log_w, lam, abnormality, obs_dist, letter_dist, log_evidence = (
                self._update(state, letter, pred_mean, pred_cov, prior_rows, z, w_prev)
            )

        w = log_w.exp()
        letter_probs = torch.zeros(self.n_letters, dtype=self.dtype).index_add_(0, letter, w)
        state_mean = w @ mean
        ess = 1.0 / w.pow(2).sum()
        N = w.shape[0]
        resample = bool(ess < self.resample_threshold * N)
        # 5. Resampling.
        if resample:
            idx = systematic_resample(w, generator)
            letter, duration, mean = letter[idx], duration[idx], mean[idx]
            if cov.dim() == 3:
                cov = cov[idx]
            log_w = torch.full_like(log_w, -math.log(N))
        new_state = ParticleState(letter, duration, mean, cov, log_w, state.t + 1)
        info = StepInfo(
            abnormality=abnormality,
            observation_distance=obs_dist,
            letter_distance=letter_dist,
            diagnostic=lam,
            letter_probs=letter_probs,
            state_mean=state_mean,
            log_evidence=log_evidence,
            ess=ess,
            resampled=self._true if resample else self._false,
            missing=self._true if missing else self._false,
        )
        if gdbn.is_validation_enabled():
            self._validate_step(new_state, info)
        return new_state, info

    def _predict(
        self, state: ParticleState, control: Any, generator: torch.Generator | None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor | None]:
        # Letters from the transition rows (time-in-letter rows if used), then
        # the Kalman time update with the new letter's dynamics.
        if state.t == 0:
            return state.letter, state.duration, state.mean, state.cov, None
        if self.use_durations:
            prior_rows = self.table.transition_probs_given_duration(state.letter, state.duration)
            letter = sample_categorical(prior_rows, generator)
        else:
            prior_rows = None
            u = torch.rand((state.letter.shape[0], 1), dtype=self.dtype, generator=generator)
            letter = torch.searchsorted(self._cdf[state.letter], u, right=True).squeeze(-1)
        duration = torch.where(
            letter == state.letter, state.duration + 1, torch.ones_like(state.duration)
        )
        A = self.transition_matrix
        A = A if A.dim() == 2 else A[letter]
        Q = self.process_cov if self.process_cov.dim() == 2 else self.process_cov[letter]
        if control is None:
            b = self.drift[letter]
        else:
            u = torch.as_tensor(control, dtype=self.dtype)
            b = u if self.control_matrix is None else u @ self.control_matrix.T
        pred_mean, pred_cov = kalman_predict(state.mean, state.cov, A, Q, b)
        return letter, duration, pred_mean, pred_cov, prior_rows

    def _update(
        self,
        state: ParticleState,
        letter: torch.Tensor,
        pred_mean: torch.Tensor,
        pred_cov: torch.Tensor,
        prior_rows: torch.Tensor | None,
        z: torch.Tensor,
        w_prev: torch.Tensor,
    ) -> tuple[torch.Tensor, ...]:
        # The measurement update of every particle's Kalman filter, the
        # step's abnormalities, and the new normalised log weights.
        (mean, cov), kinfo = kalman_update(
            pred_mean,
            pred_cov,
            z,
            self.observation_matrix,
            self.observation_cov,
            check_missing=False,
        )
        log_lam = torch.log_softmax(self._log_diagnostic(z), dim=-1)
        lam = log_lam.exp()
        abnormality = self._kl_abnormality(state, prior_rows, lam, log_lam, w_prev)
        if self.continuous_abnormalities:
            obs_dist, letter_dist = self._continuous_abnormalities(
                pred_mean, pred_cov, letter, z, w_prev
            )
        else:
            obs_dist = letter_dist = self._nan
        loglik = kinfo.log_likelihood
        log_evidence = torch.logsumexp(state.log_weight + loglik, 0)
        if self.weighting == "likelihood":
            incr = loglik
        elif self.weighting == "diagnostic":
            incr = log_lam[letter]
        else:
            incr = loglik + log_lam[letter]
        log_w = state.log_weight + incr
        log_w = log_w - torch.logsumexp(log_w, 0)
        return mean, cov, log_w, lam, abnormality, obs_dist, letter_dist, log_evidence

    def _kl_abnormality(
        self,
        state: ParticleState,
        prior_rows: torch.Tensor | None,
        lam: torch.Tensor,
        log_lam: torch.Tensor,
        w_prev: torch.Tensor,
    ) -> torch.Tensor:
        # sum_i h_i symKL(P(.|i), lambda), h_i the (weighted) share of particles
        # in letter i at t-1; symKL(p, q) = sum (p - q)(log p - log q). With
        # time-in-letter rows each particle has its own P(.|i, tau), so the
        # sum runs over particles instead of letters.
        if state.t == 0:
            return ((self._initial_probs - lam) * (self._log_initial_probs - log_lam)).sum()
        if prior_rows is not None:
            log_rows = torch.log(prior_rows.clamp_min(_EPS))
            return w_prev @ ((prior_rows - lam) * (log_rows - log_lam)).sum(-1)
        per_letter = ((self._probs - lam) * (self._log_probs - log_lam)).sum(-1)
        return w_prev @ per_letter[state.letter]

    def _continuous_abnormalities(
        self,
        pred_mean: torch.Tensor,
        pred_cov: torch.Tensor,
        letter: torch.Tensor,
        z: torch.Tensor,
        w_prev: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        H = self.observation_matrix
        if pred_cov.dim() == 3:
            pz_cov = H @ pred_cov @ H.T
            obs = bhattacharyya_gaussian(
                pred_mean @ H.T, pz_cov, z, self.observation_cov, jitter=self.jitter
            )
            lett = bhattacharyya_gaussian(
                pred_mean,
                pred_cov,
                self.letter_means[letter],
                self.letter_covs[letter],
                jitter=self.jitter,
            )
            return w_prev @ obs, w_prev @ lett
        # Shared prediction covariance: the covariance terms of both distances
        # depend on the letter at most, so K small factorisations replace N.
        if self._identity_obs:
            pz_mean, pz_cov = pred_mean, pred_cov + self._jit_m
        else:
            pz_mean, pz_cov = pred_mean @ H.T, H @ pred_cov @ H.T + self._jit_m
        L = torch.linalg.cholesky(0.5 * (pz_cov + self.observation_cov + self._jit_m))
        const = _half_logdet_chol(L) - 0.5 * (_half_logdet(pz_cov) + self._half_logdet_R)
        white = whiten(L, z - pz_mean)
        obs = 0.125 * white.pow(2).sum(-1) + const

        P = pred_cov + self._jit_n
        L = torch.linalg.cholesky(0.5 * (P + self.letter_covs + self._jit_n))
        const = _half_logdet_chol(L) - 0.5 * (_half_logdet(P) + self._half_logdet_letters)
        Linv = torch.linalg.solve_triangular(L, self._eye_n, upper=False)
        diff = self.letter_means[letter] - pred_mean
        white = (Linv[letter] @ diff.unsqueeze(-1)).squeeze(-1)
        lett = 0.125 * white.pow(2).sum(-1) + const[letter]
        return w_prev @ obs.clamp_min(0.0), w_prev @ lett.clamp_min(0.0)

    def _validate_step(self, state: ParticleState, info: StepInfo) -> None:
        if not torch.isfinite(state.mean).all() or not torch.isfinite(state.log_weight).all():
            raise ValueError(
                f"particle filter diverged at step {state.t}: non-finite means or weights"
            )
        total = float(info.letter_probs.sum())
        if abs(total - 1.0) > 1e-6:
            raise ValueError(f"letter_probs must sum to 1; got {total}")

    def run(
        self,
        observations: Any,
        controls: Any = None,
        seed: int | None = 0,
        generator: torch.Generator | None = None,
        state: ParticleState | None = None,
    ) -> FilterRun:
        """Filter a whole sequence.

        Parameters
        ----------
        observations : Tensor of shape (T, m)
            ``z_0 .. z_{T-1}``; NaN rows are missing.
        controls : Tensor of shape (T, c) or (T, N, c), optional
            Per-step controls replacing the letters' drift.
        seed : int, optional
            Seeds a fresh ``torch.Generator`` (ignored if ``generator`` is given).
        generator : torch.Generator, optional
        state : ParticleState, optional
            Cloud to continue from; :meth:`init` if omitted.

        Returns
        -------
        FilterRun
        """
        zs = torch.as_tensor(observations, dtype=self.dtype)
        if zs.dim() == 1 and self.obs_dim == 1:
            zs = zs.unsqueeze(-1)
        if zs.dim() != 2 or zs.shape[1] != self.obs_dim:
            raise ValueError(
                f"observations must have shape (T, {self.obs_dim}); got {tuple(zs.shape)}"
            )
        if controls is not None and len(controls) != zs.shape[0]:
            raise ValueError(
                f"controls must have {zs.shape[0]} steps like observations; got {len(controls)}"
            )
        if generator is None:
            generator = torch.Generator()
            generator.manual_seed(0 if seed is None else int(seed))
        if state is None:
            state = self.init(generator=generator)
        infos = []
        for t in range(zs.shape[0]):
            state, info = self.step(
                state, zs[t], None if controls is None else controls[t], generator
            )
            infos.append(info)
        stacked = {f: torch.stack([getattr(i, f) for i in infos]) for f in StepInfo._fields}
        return FilterRun(**stacked, final_state=state, n_missing=int(stacked["missing"].sum()))
