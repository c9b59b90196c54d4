"""The agent's own uncertainty about each jammer: posterior spread and its 90% region.

This module owns the limit reported beside theta*'s error: from the
weighted particles of a run record's jammer trackers
(:meth:`~gdbn.inference.records.RunRecord.posterior_trackers`) it computes

- the **spread** of a tracker, ``sqrt(tr Sigma)`` of the weighted particle
  covariance of the position (m): the RMSE the posterior mean would have if
  the posterior were right (:func:`posterior_spread_m`);
- whether a point lies in the tracker's **90% region**
  (:func:`in_credible_region`): the Mahalanobis ellipse about the weighted
  mean, shaped by the weighted covariance, whose size is the weighted 90%
  quantile of the particles' own Mahalanobis distances, i.e. the smallest
  such ellipse that holds 90% of the particle weight. It is the region
  ``bench_localisation``'s simulation-based calibration scores (``sbc``'s
  ``coverage_90``), so the two coverages are the same quantity; being an
  ellipse it is generous to a thin arc of centres (it covers the arc's
  hollow), which the report states beside the figure;
- :func:`flight_calibration`: per true jammer, the spread of its matched
  tracker and whether its 90% region holds the truth, with the RMS spread
  over the matched encountered jammers and the coverage over the encountered
  jammers (a missed jammer has no region, so it counts as not covered).

See docs/design.md, "Decisions on the paper's loose ends".
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.special import softmax

if TYPE_CHECKING:  # matching.py imports this module for score_flight
    from gdbn.inference.matching import Matching

__all__ = [
    "REGION_LEVEL",
    "flight_calibration",
    "in_credible_region",
    "posterior_spread_m",
    "tracker_particles",
]

REGION_LEVEL = 0.9
# Jitter (m^2) on the covariance diagonal so a collapsed cloud (every
# particle on one point) stays invertible; as in the sbc module.
_JITTER_M2 = 1e-9


def tracker_particles(tracker: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """Return a tracker's particle positions and normalised weights.

    Parameters
    ----------
    tracker : dict
        One entry of ``RunRecord.posterior_trackers()`` (``xy``, ``log_weights``).

    Returns
    -------
    xy : ndarray of shape (P, 2)
    w : ndarray of shape (P,)
        ``softmax(log_weights)``; ``-inf`` marks a dead particle (weight 0).
    """
    xy = np.asarray(tracker["xy"], dtype=np.float64).reshape(-1, 2)
    w = softmax(np.asarray(tracker["log_weights"], dtype=np.float64))
    return xy, w


def _check(xy: Any, w: Any) -> tuple[np.ndarray, np.ndarray]:
    xy = np.asarray(xy, dtype=np.float64)
    w = np.asarray(w, dtype=np.float64)
    if xy.ndim != 2 or xy.shape[1] != 2 or len(xy) == 0:
        raise ValueError(f"xy: expected particle positions of shape (P, 2), P >= 1; "
                         f"got {xy.shape}")
    if w.shape != (len(xy),):
        raise ValueError(f"w: expected one weight per particle ({len(xy)}); got {w.shape}")
    if not (np.isfinite(w).all() and (w >= 0).all() and w.sum() > 0):
        raise ValueError("w: expected finite weights >= 0 with a positive sum")
    return xy, w / w.sum()


def _moments(xy: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    mean = w @ xy
    # np.cov with aweights and bias=True is the weighted second central moment
    cov = np.atleast_2d(np.cov(xy.T, aweights=w, bias=True)) if len(xy) > 1 else np.zeros((2, 2))
    return mean, cov


def posterior_spread_m(xy: Any, w: Any) -> float:
    """``sqrt(tr Sigma)`` (m) of the weighted particle covariance of the position.

    Parameters
    ----------
    xy : array_like of shape (P, 2)
    w : array_like of shape (P,)
        Weights >= 0 (normalised here).
    """
    xy, w = _check(xy, w)
    return float(math.sqrt(max(np.trace(_moments(xy, w)[1]), 0.0)))


def in_credible_region(xy: Any, w: Any, point: Any, level: float = REGION_LEVEL) -> bool:
    """Whether ``point`` lies in the weighted particles' ``level`` Mahalanobis region.

    Parameters
    ----------
    xy : array_like of shape (P, 2)
    w : array_like of shape (P,)
        Weights >= 0 (normalised here).
    point : array_like of shape (2,)
    level : float
        In (0, 1).

    Returns
    -------
    bool
        ``m(point) <= q``, with ``m(x) = (x - mu)^T Sigma^-1 (x - mu)`` under
        the weighted mean and covariance and ``q`` the smallest particle
        distance whose cumulative weight (particles sorted by ``m``) reaches
        ``level``.
    """
    xy, w = _check(xy, w)
    if not (0.0 < level < 1.0):
        raise ValueError(f"level: expected a probability in (0, 1); got {level!r}")
    p = np.asarray(point, dtype=np.float64).reshape(-1)
    if p.shape != (2,) or not np.isfinite(p).all():
        raise ValueError(f"point: expected 2 finite coordinates; got {point!r}")
    mean, cov = _moments(xy, w)
    prec = np.linalg.inv(cov + _JITTER_M2 * np.eye(2))
    d = xy - mean
    maha = np.einsum("pi,ij,pj->p", d, prec, d)
    order = np.argsort(maha, kind="stable")
    cum = np.cumsum(w[order])
    q = maha[order][min(int(np.searchsorted(cum, level - 1e-12)), len(cum) - 1)]
    dp = p - mean
    return bool(dp @ prec @ dp <= q)


def flight_calibration(
    trackers: list[dict[str, Any]], matching: Matching, true_xy: Any,
    level: float = REGION_LEVEL,
) -> dict[str, Any]:
    """Spread and coverage of a flight's matched trackers.

    Parameters
    ----------
    trackers : list of dict
        ``RunRecord.posterior_trackers()``, tracker ``i`` being the one of
        estimate ``i`` (both list the localiser's active trackers in order).
    matching : Matching
        From :func:`~gdbn.inference.matching.match_flight` on the same estimates.
    true_xy : array_like of shape (J, 2)
        True jammer positions (m), in the matching's order.
    level : float
        Credible level of the region.

    Returns
    -------
    dict
        ``spread_m`` (J,) (NaN unmatched), ``covered`` (J,) (None unmatched),
        ``spread_rms_m`` over the matched encountered jammers (NaN if none),
        ``coverage`` over the encountered jammers (missed ones uncovered; NaN
        if none encountered) and ``n_covered``.
    """
    xy_true = np.asarray(true_xy, dtype=np.float64).reshape(-1, 2)
    if len(xy_true) != len(matching.estimate_of):
        raise ValueError(f"true_xy: expected {len(matching.estimate_of)} jammers "
                         f"(as the matching); got {len(xy_true)}")
    if len(trackers) != len(matching.spurious):
        raise ValueError(f"trackers: expected one per estimate ({len(matching.spurious)}); "
                         f"got {len(trackers)}")
    spread = np.full(len(xy_true), math.nan)
    covered: list[bool | None] = [None] * len(xy_true)
    for j, k in enumerate(matching.estimate_of):
        if k < 0:
            continue
        xy, w = tracker_particles(trackers[int(k)])
        spread[j] = posterior_spread_m(xy, w)
        covered[j] = in_credible_region(xy, w, xy_true[j], level)
    scored = matching.encountered & matching.matched
    n_covered = sum(bool(covered[j]) for j in np.flatnonzero(scored))
    n_enc = matching.n_encountered
    return {
        "spread_m": spread,
        "covered": covered,
        "spread_rms_m": (float(np.sqrt(np.mean(spread[scored] ** 2))) if scored.any()
                         else math.nan),
        "n_covered": int(n_covered),
        "coverage": n_covered / n_enc if n_enc else math.nan,
    }
