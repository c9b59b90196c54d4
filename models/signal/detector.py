"""The streaming jamming detector of one UAV.

This module owns :class:`SignalDetector`, the online face of the exact
forward filter of :mod:`gdbn.models.signal.filtering`: one SINR sample at a
time (:meth:`SignalDetector.step`) or a block of them
(:meth:`SignalDetector.step_block`), with the persistence rule and the
dropout bookkeeping.

References
----------
Krayani et al., eq. (18); ``docs/design.md``, "Which abnormality answers which
question".
"""

from __future__ import annotations

import math
import numbers
from typing import Any

import numpy as np

from gdbn._checks import check_is_fitted, check_scalar
from gdbn.models.signal.features import EPS
from gdbn.models.signal.filtering import (
    DetectionBlock,
    DetectionInfo,
    FilterState,
    initial_state,
    run_filter,
    update_belief,
)
from gdbn.models.signal.letters import FITTED, SignalGDBN

__all__ = ["SignalDetector"]


class SignalDetector:
    """Streaming jamming detector over the SINR stream of one UAV.

    Built by :meth:`SignalDictionary.detector`. Each step turns the SINR
    sample into ``z_t = [Gamma_t, dGamma_t]`` (``dGamma`` against the last
    valid sample, divided by the steps elapsed; 0 for the first sample),
    computes the diagnostic message ``lambda_t``, the abnormality
    ``A_t^sig = sum_i h_{t-1}(i) symKL(P_0(. | i), lambda_t)`` (the nominal
    hypothesis' letter prediction against the observation) and the exact
    letter posterior ``h_t`` under the full model (so
    ``p_jammed = P(J_t = 1 | z_{0:t})``), then applies the persistence rule:
    a detection holds while the last ``persistence`` valid abnormalities all
    exceed ``threshold``. NaN / inf samples are skipped: the letter belief is
    only predicted through them, they are counted in :attr:`n_missing` and
    they neither extend nor break a run.

    Parameters
    ----------
    gdbn_model : SignalGDBN
        Fitted signal GDBN.
    threshold : float
        Detection threshold on ``A_t^sig``.
    persistence : int
        ``k``: consecutive valid steps above the threshold.
    diagnostic_power : float
        ``n`` of the diagnostic message.
    reference : {"raw", "nominal"}
        What the letters were learned on (the dictionary's ``reference_``):
        under "nominal" every sample is ``sinr_db - nominal_db``, so
        :meth:`step` and :meth:`step_block` need the nominal SINR at the
        UAV's position (:mod:`~gdbn.models.signal.reference`).

    Attributes
    ----------
    reference : str
    threshold : float
    persistence : int
    n_missing : int
        Skipped (NaN / inf) samples since :meth:`reset`.
    n_steps : int
        Samples seen since :meth:`reset`, skipped ones included.

    Notes
    -----
    No particles: the letter level has ``K`` (about 26) states, so the exact
    forward filter is cheaper than any particle cloud and deterministic. A
    :meth:`step` is about 25 numpy operations on arrays of at most a few
    hundred numbers (about 20 microseconds on an idle core);
    :meth:`step_block` and :meth:`SignalDictionary.score` vectorise
    everything but the letter recursion. The three paths agree to rounding
    (about 1e-12). The continuous level ``x_t`` is not filtered here: the
    letter Gaussians already carry the signal's noise, jammed and nominal
    SINR are more than 20 dB apart, and the framework's Markov jump particle
    filter over the same GDBN (``gdbn_.filter``, with per-particle Kalman
    filters) costs about 0.4 ms per step at any particle count.

    References
    ----------
    Krayani et al., eq. (18).
    """

    def __init__(
        self,
        gdbn_model: SignalGDBN,
        threshold: float,
        persistence: int = 2,
        diagnostic_power: float = 3.0,
        *,
        reference: str = "raw",
    ):
        check_is_fitted(gdbn_model, FITTED)
        check_scalar(threshold, "threshold", numbers.Real)
        check_scalar(persistence, "persistence", numbers.Integral, low=1)
        if reference not in ("raw", "nominal"):
            raise ValueError(f"reference must be 'raw' or 'nominal'; got {reference!r}")
        self.reference = reference
        self.threshold = float(threshold)
        self.persistence = int(persistence)
        self._core = gdbn_model._core(diagnostic_power)
        self.reset()

    def reset(self) -> None:
        """Forget the stream: back to the initial belief, counters at zero."""
        self._state = initial_state(self._core, 1)
        self._last = math.nan
        self._gap = 1.0
        self._run = 0
        self._stats = self._state.stats[0].copy()
        self.n_missing = 0
        self.n_steps = 0

    @property
    def p_jammed(self) -> float:
        """Current ``P(J_t = 1 | z_{0:t})``."""
        return float(self._stats[-1])

    @property
    def letter_probs(self) -> np.ndarray:
        """Predicted distribution of the next letter under the full model, shape (K,)."""
        K = self._core.K
        return self._stats[2 * K : 3 * K].copy()

    def _signal(self, sinr_db: Any, nominal_db: Any) -> Any:
        # What the letters see: the SINR, or its deviation from the nominal.
        if self.reference == "raw":
            return sinr_db
        if nominal_db is None:
            raise ValueError(
                "nominal_db must be given: this detector's letters are on the deviation "
                "from the nominal SINR (reference='nominal'); got None"
            )
        return sinr_db - nominal_db

    def step(self, sinr_db: float, nominal_db: float | None = None) -> DetectionInfo:
        """Process one SINR sample.

        Parameters
        ----------
        sinr_db : float
            Measured SINR (dB); NaN / inf marks a dropout.
        nominal_db : float, optional
            Jammer-free SINR (dB) at the UAV's position; required under the
            "nominal" reference, ignored under "raw".

        Returns
        -------
        DetectionInfo
        """
        core, K = self._core, self._core.K
        g = float(self._signal(float(sinr_db), nominal_db))
        self.n_steps += 1
        if not math.isfinite(g):
            # Time passes: predict the belief one step, keep everything else.
            self._stats = self._stats[2 * K : 3 * K] @ core.stats
            self._gap += 1.0
            self.n_missing += 1
            return DetectionInfo(
                math.nan, float(self._stats[-1]), self._run >= self.persistence, False, True
            )
        dg = (g - self._last) / self._gap if math.isfinite(self._last) else 0.0
        # _observation_terms / _abnormality / _update written out for one
        # sample: a step is dominated by numpy's per-call overhead.
        q = np.array([g * g, g * dg, dg * dg, g, dg, 1.0]) @ core.quad
        loglik = core.emit_const - 0.5 * q[:K]
        u = -core.power * np.log(np.maximum(q[K:] + core.diag_const, EPS))
        u -= u.max()
        e = np.exp(u)
        total = e.sum()
        lam = e / total
        log_lam = u - math.log(total)
        s = self._stats
        abnormality = float(s[3 * K] - s[:K] @ log_lam - s[K : 2 * K] @ lam + lam @ log_lam)
        post = s[2 * K : 3 * K] * np.exp(loglik - loglik.max())
        norm = post.sum()
        if not norm > 1e-280:
            post = update_belief(s[None, 2 * K : 3 * K], loglik[None])[0]
            norm = 1.0
        self._stats = (post / norm) @ core.stats
        self._last, self._gap = g, 1.0
        self._run = self._run + 1 if abnormality > self.threshold else 0
        detected = self._run >= self.persistence
        onset = self._run == self.persistence
        return DetectionInfo(abnormality, float(self._stats[-1]), detected, onset, False)

    def step_block(self, sinr_db: Any, nominal_db: Any = None) -> DetectionBlock:
        """Process consecutive samples of the stream at once.

        Parameters
        ----------
        sinr_db : array-like of shape (T,)
            Measured SINR (dB); NaN / inf entries are dropouts.
        nominal_db : array-like of shape (T,), optional
            Nominal SINR at every sample; required under the "nominal" reference.

        Returns
        -------
        DetectionBlock
            Fields of shape (T,), as :meth:`step` would give one by one.
        """
        raw = np.asarray(sinr_db, dtype=np.float64)
        nom = None if nominal_db is None else np.asarray(nominal_db, dtype=np.float64)
        if nom is not None and self.reference == "nominal" and nom.shape != raw.shape:
            raise ValueError(
                f"nominal_db must have the shape of sinr_db {raw.shape}; got {nom.shape}"
            )
        g = np.asarray(self._signal(raw, nom), dtype=np.float64).reshape(1, -1)
        state = FilterState(
            self._stats[None, :],
            np.array([self._last]),
            np.array([self._gap]),
            np.array([self._run]),
            np.array([self.n_missing]),
        )
        block, state = run_filter(self._core, state, g, self.threshold, self.persistence)
        self._stats = state.stats[0]
        self._last, self._gap = float(state.last[0]), float(state.gap[0])
        self._run, self.n_missing = int(state.run[0]), int(state.n_missing[0])
        self.n_steps += g.shape[1]
        return DetectionBlock(*(a[0] for a in block))
