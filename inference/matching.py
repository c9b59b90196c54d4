"""One-to-one matching of jammer estimates to true jammers: the one score of localisation.

This module owns how every figure of localisation accuracy is counted (the
evaluation's results rows and summary, ``benchmarks/bench_agent.py``,
``benchmarks/bench_localisation.py`` and ``gdbn demo``):

- a true jammer is **encountered** when the flown path came within its
  radius (:func:`encountered_jammers`; the same rule the jammer gate of the
  channel applies, so an encountered jammer is one the UAV could observe).
  In worlds beyond the paper's (:func:`flight_encounters`) the gate is the
  channel's own at each step (a moving jammer where it was then, a
  switching one only once on) and, under physical jamming, a jammer is
  encountered when at some step its interference alone raised the
  interference-plus-noise the UAV felt by 3 dB or more (it at least equals
  the noise plus every other jammer's);
- a moving jammer is scored against its position at the **end** of the
  flight (where a tracker of it should be by then);
- estimates are matched to true jammers **one-to-one**
  (:func:`match_estimates`, by :func:`scipy.optimize.linear_sum_assignment`
  on the distance): one estimate never serves two jammers;
- a pair farther apart than ``gate`` radii of the true jammer (2 by
  default) is no match: the jammer is unmatched there and the estimate may
  be spurious;
- an encountered jammer left without an estimate is **missed**; an
  estimate matched to no true jammer is **spurious**;
- the RMSE is over the matched encountered jammers only and is reported
  beside the number missed, never instead of it (:class:`Matching`).

The assignment maximises the number of matched pairs within the gate and,
among the matchings with that many pairs, minimises the summed distance.
All true jammers take part in the matching, encountered or not: an estimate
near a jammer the path only passed close to is an estimate of that jammer,
not a spurious one, but only encountered jammers enter the RMSE and the
missed count. See docs/design.md, "Decisions on the paper's loose ends".
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial.distance import cdist

from gdbn.inference.posterior_region import flight_calibration

__all__ = [
    "DEFAULT_GATE_RADII",
    "Matching",
    "encountered_jammers",
    "flight_encounters",
    "match_estimates",
    "match_flight",
    "rmse",
    "score_flight",
]

DEFAULT_GATE_RADII = 2.0
# a jammer "raises the felt interference by 3 dB" when it doubles the rest
# (noise plus the other jammers): 10 log10(2) = 3.01 dB
_RISE_FACTOR = 2.0


def _points(value: Any, name: str) -> np.ndarray:
    """Return ``value`` as a finite float array of shape (n, 2), or raise naming ``name``."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(f"{name}: expected an array of shape (n, 2) of numbers; "
                        f"got {type(value).__name__}") from None
    if arr.size == 0:
        return np.zeros((0, 2))
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"{name}: expected shape (n, 2); got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name}: expected finite coordinates; got a NaN or infinity")
    return arr


def _radii(value: Any, n: int) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64).reshape(-1)
    if arr.shape != (n,):
        raise ValueError(f"radii_m: expected one radius per true jammer ({n}); got {arr.shape}")
    if not (np.isfinite(arr).all() and (arr > 0).all()):
        raise ValueError(f"radii_m: expected finite radii > 0; got {arr.tolist()}")
    return arr


def encountered_jammers(trajectory: Any, true_xy: Any, radii_m: Any) -> np.ndarray:
    """Which true jammers the flown path came within the radius of.

    Parameters
    ----------
    trajectory : array_like of shape (T, 2)
        The flown positions (m); T may be 0 (nothing encountered).
    true_xy : array_like of shape (J, 2)
        True jammer positions (m).
    radii_m : array_like of shape (J,)
        True jammer radii (m), > 0.

    Returns
    -------
    ndarray of bool, shape (J,)
        ``min_t |trajectory[t] - true_xy[j]| <= radii_m[j]``.
    """
    traj = _points(trajectory, "trajectory")
    xy = _points(true_xy, "true_xy")
    r = _radii(radii_m, len(xy))
    if len(traj) == 0 or len(xy) == 0:
        return np.zeros(len(xy), dtype=bool)
    return cdist(xy, traj).min(axis=1) <= r


def _is_static_paper_world(scenario: Any) -> bool:
    jammers = scenario.jammers
    return scenario.channel.jamming == "gated" and all(
        tuple(j.velocity_mps) == (0.0, 0.0) and j.active_from_step == 0 for j in jammers)


def flight_encounters(trajectory: Any, scenario: Any) -> tuple[np.ndarray, np.ndarray]:
    """Which of a scenario's jammers a flight encountered, and where they were at its end.

    Parameters
    ----------
    trajectory : array_like of shape (T, 2)
        The flown positions (m), one per time step from step 0.
    scenario : Scenario
        Its jammers and channel (jamming model, motion, switch-on steps).

    Returns
    -------
    encountered : ndarray of bool, shape (J,)
        Gated jamming: the channel's gate held at some step (position at that
        step, active). Physical jamming: at some step the jammer's
        interference was at least the noise plus every other jammer's (a
        rise of 3 dB of what the UAV felt).
    end_xy : ndarray of shape (J, 2)
        Each jammer's position at the flight's last step.

    Notes
    -----
    In the paper's world (gated, fixed, always on) this is
    :func:`encountered_jammers` and the jammers' positions, exactly.
    """
    traj = _points(trajectory, "trajectory")
    xy = np.array([j.position for j in scenario.jammers], dtype=np.float64).reshape(-1, 2)
    if _is_static_paper_world(scenario):
        radii = np.array([j.radius_m for j in scenario.jammers], dtype=np.float64)
        return encountered_jammers(traj, xy, radii), xy
    from gdbn.datasets.point_channel import PointChannel

    channel = PointChannel(scenario)
    enc = np.zeros(len(xy), dtype=bool)
    physical = scenario.channel.jamming == "physical"
    for t, (x, y) in enumerate(traj):
        sample = channel.at(float(x), float(y), t)
        if physical:
            inter = sample.interference_w
            rest = channel.noise_w + (inter.sum() - inter)
            enc |= inter >= (_RISE_FACTOR - 1.0) * rest
        else:
            enc |= sample.jammed
    end = channel.jammer_positions(max(len(traj) - 1, 0)) if len(xy) else xy
    return enc, end


@dataclass(frozen=True)
class Matching:
    """The one-to-one match of E estimates to J true jammers.

    Attributes
    ----------
    estimate_of : ndarray of int, shape (J,)
        Index of the estimate matched to each true jammer, -1 for none.
    error_m : ndarray of float, shape (J,)
        Distance to the matched estimate (m), NaN for none.
    encountered : ndarray of bool, shape (J,)
        Whether the path came within the jammer's radius.
    spurious : ndarray of bool, shape (E,)
        Estimates matched to no true jammer within the gate.
    """

    estimate_of: np.ndarray
    error_m: np.ndarray
    encountered: np.ndarray
    spurious: np.ndarray

    @property
    def matched(self) -> np.ndarray:
        """Boolean (J,): the jammer has an estimate."""
        return self.estimate_of >= 0

    @property
    def missed(self) -> np.ndarray:
        """Boolean (J,): encountered but without an estimate."""
        return self.encountered & ~self.matched

    @property
    def n_encountered(self) -> int:
        """Number of encountered jammers."""
        return int(self.encountered.sum())

    @property
    def n_missed(self) -> int:
        """Number of encountered jammers without an estimate."""
        return int(self.missed.sum())

    @property
    def n_spurious(self) -> int:
        """Number of estimates matched to no true jammer within the gate."""
        return int(self.spurious.sum())

    @property
    def matched_errors_m(self) -> np.ndarray:
        """Errors (m) of the encountered jammers that have an estimate, shape (n,)."""
        return self.error_m[self.encountered & self.matched]

    @property
    def rmse_m(self) -> float:
        """RMSE (m) over the matched encountered jammers (NaN if none); see ``n_missed``."""
        return rmse(self.matched_errors_m)


def rmse(errors: Sequence[float] | np.ndarray) -> float:
    """Root mean square of ``errors`` (NaN for none)."""
    e = np.asarray(errors, dtype=np.float64).reshape(-1)
    return float(np.sqrt(np.mean(e * e))) if e.size else math.nan


def match_estimates(
    true_xy: Any,
    radii_m: Any,
    estimates_xy: Any,
    *,
    encountered: Any = None,
    gate_radii: float = DEFAULT_GATE_RADII,
) -> Matching:
    """Match estimates to true jammers one-to-one within a gate.

    Parameters
    ----------
    true_xy : array_like of shape (J, 2)
        True jammer positions (m).
    radii_m : array_like of shape (J,)
        True jammer radii (m); the gate of jammer j is ``gate_radii * radii_m[j]``.
    estimates_xy : array_like of shape (E, 2)
        Estimated positions (m), e.g. theta* of every tracker.
    encountered : array_like of bool, shape (J,), optional
        From :func:`encountered_jammers`; every jammer by default.
    gate_radii : float
        A pair farther apart than this many radii of the true jammer is no match.

    Returns
    -------
    Matching
        Maximum number of pairs within the gate, and among those the least
        summed distance (ties broken by the solver, deterministically).
    """
    xy = _points(true_xy, "true_xy")
    est = _points(estimates_xy, "estimates_xy")
    r = _radii(radii_m, len(xy))
    if not (isinstance(gate_radii, (int, float)) and math.isfinite(gate_radii)
            and gate_radii > 0):
        raise ValueError(f"gate_radii: expected a finite number > 0; got {gate_radii!r}")
    if encountered is None:
        enc = np.ones(len(xy), dtype=bool)
    else:
        enc = np.asarray(encountered, dtype=bool).reshape(-1)
        if enc.shape != (len(xy),):
            raise ValueError(f"encountered: expected one flag per true jammer ({len(xy)}); "
                             f"got shape {enc.shape}")
    estimate_of = np.full(len(xy), -1, dtype=np.int64)
    error = np.full(len(xy), math.nan)
    spurious = np.ones(len(est), dtype=bool)
    if len(xy) and len(est):
        d = cdist(xy, est)
        ok = d <= gate_radii * r[:, None]
        if ok.any():
            # Each gated pair earns a bonus larger than every gated distance
            # summed, so one more pair always beats any saving in distance;
            # pairs outside the gate cost 0, as leaving both unmatched does.
            bonus = 1.0 + float(d[ok].sum())
            rows, cols = linear_sum_assignment(np.where(ok, d - bonus, 0.0))
            keep = ok[rows, cols]
            rows, cols = rows[keep], cols[keep]
            estimate_of[rows] = cols
            error[rows] = d[rows, cols]
            spurious[cols] = False
    return Matching(estimate_of=estimate_of, error_m=error, encountered=enc, spurious=spurious)


def _true_jammers(trajectory: Any, jammers: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return (xy, radii, encountered) of the true jammers, from a Scenario or a jammer list."""
    if hasattr(jammers, "channel") and hasattr(jammers, "jammers"):  # a Scenario
        enc, xy = flight_encounters(trajectory, jammers)
        jammers = jammers.jammers
        r = np.array([j.radius_m for j in jammers], dtype=np.float64)
        return xy, r, enc
    xy = np.array([j.position for j in jammers], dtype=np.float64).reshape(-1, 2)
    r = np.array([j.radius_m for j in jammers], dtype=np.float64)
    return xy, r, encountered_jammers(trajectory, xy, r)


def match_flight(
    trajectory: Any, jammers: Any, estimates_xy: Any, *,
    gate_radii: float = DEFAULT_GATE_RADII,
) -> Matching:
    """Match a flight's estimates to a scenario's jammers (encountered by the flown path).

    Parameters
    ----------
    trajectory : array_like of shape (T, 2)
        The flown positions (m).
    jammers : sequence of Jammer, or Scenario
        The scenario's true jammers (``position``, ``radius_m``), or the
        scenario itself: then the encounters follow its world
        (:func:`flight_encounters`) and moving jammers are matched at their
        end-of-flight positions.
    estimates_xy : array_like of shape (E, 2)
        Estimated positions (m), e.g. ``[e.position for e in record.jammer_estimates]``.
    gate_radii : float
        See :func:`match_estimates`.

    Returns
    -------
    Matching
    """
    xy, r, enc = _true_jammers(trajectory, jammers)
    return match_estimates(xy, r, estimates_xy, encountered=enc, gate_radii=gate_radii)


def score_flight(
    record: Any, jammers: Any, *, gate_radii: float = DEFAULT_GATE_RADII
) -> dict[str, Any]:
    """Every localisation figure of one flight, from its run record and the true jammers.

    Parameters
    ----------
    record : RunRecord
        The flight: ``trajectory``, ``jammer_estimates`` (theta*), and for
        the agent ``extra["jammer_posterior_means"]`` and the particles of
        ``extra["posterior"]`` (one tracker per estimate, in order).
    jammers : sequence of Jammer, or Scenario
        The scenario's true jammers, or the scenario (see :func:`match_flight`:
        its world's encounters, end-of-flight positions).
    gate_radii : float
        See :func:`match_estimates`.

    Returns
    -------
    dict
        ``true_xy`` (J, 2): the positions scored against; ``matching``
        (:class:`Matching` of theta*); ``error_mean_m`` (J,): distance of the
        matched tracker's posterior mean (NaN unmatched or not recorded);
        and, when the record carries the particles,
        :func:`~gdbn.inference.posterior_region.flight_calibration`'s
        ``spread_m``, ``covered``, ``spread_rms_m``, ``coverage``,
        ``n_covered`` (NaN / None without them); ``posterior_paired``,
        False when estimates exist but the record has no tracker per estimate
        (spread and coverage then NaN).
    """
    est = np.array([e.position for e in record.jammer_estimates],
                   dtype=np.float64).reshape(-1, 2)
    true_xy, radii, enc = _true_jammers(record.trajectory, jammers)
    m = match_estimates(true_xy, radii, est, encountered=enc, gate_radii=gate_radii)
    means = np.array((record.extra or {}).get("jammer_posterior_means", []),
                     dtype=np.float64).reshape(-1, 2)
    error_mean = np.full(len(true_xy), math.nan)
    for j, k in enumerate(m.estimate_of):
        if k >= 0 and len(means) == len(est):  # one mean per estimate, in order
            error_mean[j] = float(np.hypot(*(means[k] - true_xy[j])))
    out: dict[str, Any] = {"matching": m, "error_mean_m": error_mean, "posterior_paired": True,
                           "true_xy": true_xy}
    trackers = (record.posterior_trackers() if len(est) and (record.extra or {}).get("posterior")
                else None)  # checked: a malformed posterior is refused naming its field
    if trackers is not None and len(trackers) == len(est):
        out.update(flight_calibration(trackers, m, true_xy))
    else:
        # The agent dumps the particles before its final flush, which may
        # merge trackers: without one tracker per estimate there is no
        # pairing, and the spread and coverage of the flight are unknown.
        out["posterior_paired"] = trackers is None and not len(est)
        enc = m.n_encountered
        out.update(spread_m=np.full(len(true_xy), math.nan), covered=[None] * len(true_xy),
                   spread_rms_m=math.nan, n_covered=0,
                   # no estimate: every encountered jammer is missed and uncovered
                   coverage=0.0 if enc and not len(est) else math.nan)
    return out
