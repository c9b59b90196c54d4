"""Calibration of the detection threshold on jammer-free streams.

This module owns :func:`calibrate_threshold`: the lowest threshold on
``A_t^sig`` at which a one-sided upper confidence bound of the false
detection rate (onsets of the persistence rule on nominal streams) meets a
target per km, from the empirical onset counts or, when the budget is too
small for them, from an exponential fit to the excursions' peaks.

References
----------
Krayani et al., eq. (18) (the threshold on ``A_t^sig``); ``docs/design.md``,
"Decisions on the paper's loose ends".
"""

from __future__ import annotations

import math
import numbers
from typing import Any

import numpy as np

from gdbn._checks import check_scalar

__all__ = ["calibrate_threshold"]


def _run_statistic(abnormality: np.ndarray, persistence: int) -> np.ndarray:
    # m_t = min of the last k valid abnormalities (NaN until k are seen):
    # a detection holds at t iff m_t > threshold. Streams are rows; NaN
    # entries (dropouts, padding) are skipped, as the detector does.
    out = []
    for row in abnormality:
        a = row[np.isfinite(row)]
        if len(a) < persistence:
            continue
        m = a[persistence - 1 :].copy()
        for j in range(1, persistence):
            np.minimum(m, a[persistence - 1 - j : len(a) - j], out=m)
        out.append(m)
    return out


def _onset_counts(runs: list[np.ndarray], levels: np.ndarray) -> np.ndarray:
    # Number of upcrossings of every level: the detector's onsets, counted
    # as intervals [m_{t-1}, m_t) holding the level (m_{-1} = -inf).
    lo, hi = [], []
    for m in runs:
        prev = np.concatenate([[-np.inf], m[:-1]])
        up = m > prev
        lo.append(prev[up])
        hi.append(m[up])
    lo, hi = np.sort(np.concatenate(lo)), np.sort(np.concatenate(hi))
    return np.searchsorted(lo, levels, side="right") - np.searchsorted(hi, levels, side="right")


def calibrate_threshold(
    abnormality: Any,
    persistence: int,
    false_alarm_per_km: float,
    km: float,
    *,
    confidence: float = 0.9,
    min_events: int = 10,
    tail_events: int = 30,
) -> dict[str, Any]:
    """Threshold on ``A_t^sig`` bounding the false-detection rate on nominal streams.

    A false detection is an onset of the persistence rule (``k`` consecutive
    valid steps above the threshold) on a jammer-free stream. The threshold is
    the lowest level at which a one-sided ``confidence`` upper bound of the
    onset rate is at most ``false_alarm_per_km``, so the target is met with
    that confidence rather than on average:

    * "empirical", when the budget ``false_alarm_per_km * km`` is at least
      ``min_events`` onsets: the Poisson upper bound of the observed onset
      count at the level must fit the budget;
    * "tail", otherwise: the onset rate above a level ``u`` crossed by
      ``tail_events`` excursions is extrapolated with an exponential fit to
      the excursions' peaks (peaks over threshold), using the upper bounds
      of both the crossing rate and the exponential scale.

    Parameters
    ----------
    abnormality : array-like of shape (n_streams, T)
        ``A_t^sig`` of held-out nominal streams (NaN = missing / padding).
    persistence : int
        ``k``.
    false_alarm_per_km : float
        Target rate.
    km : float
        Total length of the streams.
    confidence : float
        Level of the upper bounds, in (0, 1).
    min_events : int
        Fewest budgeted onsets for the empirical rule.
    tail_events : int
        Excursions used by the tail fit.

    Returns
    -------
    dict
        ``threshold``, ``method``, ``km``, ``budget_events``, ``confidence``,
        ``onsets_at_threshold`` (on the calibration streams), and for the
        tail method ``tail_level``, ``tail_scale``, ``tail_events``.
    """
    _check_arguments(persistence, false_alarm_per_km, km, confidence)
    a = np.atleast_2d(np.asarray(abnormality, dtype=np.float64))
    runs = _run_statistic(a, persistence)
    if not runs:
        raise ValueError(
            f"abnormality must hold at least one stream with {persistence} valid steps; got none"
        )
    levels = np.unique(np.concatenate(runs))
    counts = _onset_counts(runs, levels)
    budget = false_alarm_per_km * km
    out: dict[str, Any] = {
        "km": float(km),
        "budget_events": float(budget),
        "confidence": float(confidence),
    }
    if budget >= min_events:
        n_ok = np.arange(int(budget) + 1)
        allowed = int(n_ok[_poisson_upper(n_ok, confidence) <= budget].max(initial=-1))
        thr = _lowest_within(levels, counts, max(allowed, 0))
        out["method"] = "empirical"
    else:
        u = _lowest_within(levels, counts, tail_events - 1)
        thr, tail = _tail_threshold(runs, u, budget, confidence)
        out.update(method="tail", tail_level=float(u), **tail)
    out["threshold"] = float(thr)
    out["onsets_at_threshold"] = int(_onset_counts(runs, np.array([thr]))[0])
    return out


def _check_arguments(persistence: Any, false_alarm_per_km: Any, km: Any, confidence: Any) -> None:
    check_scalar(persistence, "persistence", numbers.Integral, low=1)
    check_scalar(false_alarm_per_km, "false_alarm_per_km", numbers.Real, low=0.0, include_low=False)
    check_scalar(km, "km", numbers.Real, low=0.0, include_low=False)
    check_scalar(
        confidence,
        "confidence",
        numbers.Real,
        low=0.0,
        high=1.0,
        include_low=False,
        include_high=False,
    )


def _poisson_upper(n: Any, confidence: float) -> np.ndarray:
    # One-sided Poisson upper confidence bound of a count n (the chi-square
    # quantile with 2 (n + 1) dof, halved).
    from scipy.special import gammaincinv  # scipy.stats costs a second to import

    return gammaincinv(np.asarray(n, dtype=np.float64) + 1.0, confidence)


def _lowest_within(levels: np.ndarray, counts: np.ndarray, allowed: float) -> float:
    # The lowest level above which every level has at most `allowed` onsets.
    bad = np.flatnonzero(counts > allowed)
    if not bad.size:
        return float(levels[0])
    i = bad[-1]
    return float(levels[i + 1]) if i + 1 < len(levels) else float(levels[i])


def _tail_threshold(
    runs: list[np.ndarray], u: float, budget: float, confidence: float
) -> tuple[float, dict[str, Any]]:
    # Peaks over the level u, exponential excess: the level whose upper-bound
    # onset rate meets the budget.
    from scipy.special import gammaincinv

    peaks = []
    for m in runs:
        above = m > u
        if not above.any():
            continue
        edges = np.flatnonzero(np.diff(np.concatenate([[0], above.astype(np.int8), [0]])))
        peaks.extend(m[s:e].max() for s, e in zip(edges[::2], edges[1::2], strict=True))
    n_u = len(peaks)
    if n_u:
        scale = float(np.mean(np.asarray(peaks) - u))
        # Upper bounds: the exponential mean (chi-square with 2 n dof) and
        # the crossing rate (Poisson).
        scale_up = n_u * scale / float(gammaincinv(n_u, 1.0 - confidence))
        rate_up = float(_poisson_upper(n_u, confidence))
        thr = u + scale_up * math.log(max(rate_up / budget, 1.0))
    else:
        scale = scale_up = 0.0
        thr = u
    return thr, {"tail_scale": scale, "tail_scale_upper": scale_up, "tail_events": n_u}
