"""The expert's evasive legs and the words they make (Dictionary 2's raw material).

This module owns reading a dataset's H1 flights into :class:`EvasiveLeg`
records (:func:`evasive_legs`, one shard of steps in memory at a time:
:func:`_read_h1` reads a shard, :func:`_cut_legs` cuts a block of whole
missions into legs, :func:`_leg_of_cut` builds one leg; the fit's per-shard
passes are in :mod:`gdbn.models.motion.scan`), turning a single-jammer leg
into a word in the jammer frame (its height profile ``eta = w(xi)`` and the
demonstrated velocities it spells, :func:`_word_of_leg`), the word index
features ``(q, 1/|xi_a|, 1/|xi_b|)`` and the demonstrations' UAV sampling.
The frames are described in :mod:`gdbn.models.motion` and
``docs/design.md``, "Decisions on the paper's loose ends".
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from gdbn.models.motion.geometry import _leg_frame

_STEP_COLUMNS = (
    "mission_id",
    "leg",
    "x",
    "y",
    "leg_jammer",
    "jammer_radius_m",
    "jammer_power_w",
    "jammer_dx_m",
    "jammer_dy_m",
)
# Feature scales of the word index (q, 1/|xi_a|, 1/|xi_b|): a tenth of a radius
# of lateral offset weighs as much as a third of the range of the approach
# features, which only move the tangent points a little.
_FEATURE_SCALE = np.array([0.1, 0.3, 0.3])


@dataclass(frozen=True, eq=False)
class EvasiveLeg:
    """One evasive leg of the expert's H1 flight, in world coordinates.

    Attributes
    ----------
    mission_id, leg : int
    path_xy : ndarray of shape (T + 1, 2)
        The flown points from the leg's start region to its end region.
    leg_jammer : ndarray of shape (T + 1,)
        Jammer evaded at each point (the dataset's ``leg_jammer``; the start
        point takes the label of the first flown point).
    jammers : tuple of int
        The evaded jammers, in the order the leg meets them.
    jammer_xy : ndarray of shape (k, 2)
    radius_m, power_w : ndarray of shape (k,)
        Their positions and types.
    jammer_offset_m : ndarray of shape (k, 2)
        Their ``(dx, dy)`` in the leg frame.
    """

    mission_id: int
    leg: int
    path_xy: np.ndarray
    leg_jammer: np.ndarray
    jammers: tuple[int, ...]
    jammer_xy: np.ndarray
    radius_m: np.ndarray
    power_w: np.ndarray
    jammer_offset_m: np.ndarray

    @property
    def start_xy(self) -> np.ndarray:
        """Start region, shape (2,)."""
        return self.path_xy[0]

    @property
    def end_xy(self) -> np.ndarray:
        """End region, shape (2,)."""
        return self.path_xy[-1]

    @property
    def length_m(self) -> float:
        """Length of the expert's flown leg."""
        return float(np.hypot(*np.diff(self.path_xy, axis=0).T).sum())

    @property
    def straight_length_m(self) -> float:
        """Length of the straight (nominal) leg."""
        return float(np.hypot(*(self.end_xy - self.start_xy)))

    def velocity_word(self, speed_mps: float = 10.0) -> np.ndarray:
        """Return the leg's velocity letters in its leg frame, at cruise speed.

        Parameters
        ----------
        speed_mps : float
            The UAV's speed; every letter has this norm (the leg's last,
            shorter step is a resampling artefact, not a slower letter).

        Returns
        -------
        ndarray of shape (T, 3)
            ``[v_x, v_y, v_z]`` per flown step, ``x`` along the leg, ``y`` to
            its left, ``v_z = 0``.
        """
        u, nv, _ = _leg_frame(self.start_xy, self.end_xy)
        rel = self.path_xy - self.start_xy
        v, _ = _leg_velocities(np.stack([rel @ u, rel @ nv], -1), speed_mps)
        return np.concatenate([v, np.zeros((len(v), 1))], -1)


class _LegCuts(NamedTuple):
    """Row ranges of the legs of a block of H1 steps (whole missions, in mission order)."""

    cols: dict[str, np.ndarray]  # the _STEP_COLUMNS of the block
    lo: np.ndarray  # (n_legs,) first row of each leg
    hi: np.ndarray  # (n_legs,) one past its last row
    first: np.ndarray  # (n_legs,) row of its start point (the previous leg's last row)
    evasive: np.ndarray  # (n_legs,) bool, some leg_jammer >= 0

    @property
    def evasive_index(self) -> np.ndarray:
        """Leg number of every evasive leg, shape (n_evasive,)."""
        return np.flatnonzero(self.evasive)

    @property
    def nominal_lengths(self) -> np.ndarray:
        """Number of flown steps of every nominal leg, int64 of shape (n_nominal,)."""
        return (self.hi - self.first - 1)[~self.evasive].astype(np.int64)


def _read_h1(dataset: Any, index: int, wanted: np.ndarray | None) -> dict[str, np.ndarray]:
    """Read the H1 step columns of one shard, restricted to the ``wanted`` missions."""
    table = dataset.read_shard("steps", index, columns=list(_STEP_COLUMNS), hypothesis=1)
    cols = {c: table.column(c).to_numpy() for c in _STEP_COLUMNS}
    if wanted is not None:
        keep = np.isin(cols["mission_id"].astype(np.int64), wanted)
        cols = {c: v[keep] for c, v in cols.items()}
    return cols


def _cut_legs(cols: dict[str, np.ndarray]) -> _LegCuts:
    """Cut a block of H1 steps (whole missions, in order) into legs; a leg never spans missions."""
    mid = cols["mission_id"].astype(np.int64)
    if mid.size == 0:
        empty = np.zeros(0, dtype=np.int64)
        return _LegCuts(cols, empty, empty, empty, np.zeros(0, dtype=bool))
    key = mid * 65536 + cols["leg"].astype(np.int64)
    cuts = np.flatnonzero(np.diff(key)) + 1
    lo = np.concatenate([[0], cuts])
    hi = np.concatenate([cuts, [len(key)]])
    evasive = np.maximum.reduceat(cols["leg_jammer"].astype(np.int64), lo) >= 0
    # The start region of leg k > 0 is the arrival point of leg k - 1 (the
    # previous row of the same mission); leg 0 starts at its own first point.
    new_mission = np.concatenate([[True], mid[lo[1:]] != mid[lo[1:] - 1]])
    first = np.where(new_mission, lo, lo - 1)
    return _LegCuts(cols, lo, hi, first, evasive)


def _leg_of_cut(cuts: _LegCuts, i: int) -> EvasiveLeg:
    """Build the :class:`EvasiveLeg` of leg number ``i`` of a block."""
    cols = cuts.cols
    s, e, f = int(cuts.lo[i]), int(cuts.hi[i]), int(cuts.first[i])
    path = np.stack([cols["x"][f:e], cols["y"][f:e]], axis=-1)
    labels = cols["leg_jammer"][f:e].astype(np.int64)
    if f < s:
        labels[0] = labels[1]
    seen, order = np.unique(labels[labels >= 0], return_index=True)
    jammers = tuple(int(j) for j in seen[np.argsort(order)])
    u, nv, _ = _leg_frame(path[0], path[-1])
    # Read each jammer's columns on this leg's own rows (the start point
    # row belongs to the previous leg when f < s).
    own = labels[s - f :]
    rows = [s + int(np.flatnonzero(own == j)[0]) for j in jammers]
    offset = np.array([[cols["jammer_dx_m"][r], cols["jammer_dy_m"][r]] for r in rows])
    jxy = path[0] + offset[:, :1] * u + offset[:, 1:] * nv
    return EvasiveLeg(
        mission_id=int(cols["mission_id"][s]),
        leg=int(cols["leg"][s]),
        path_xy=path,
        leg_jammer=labels,
        jammers=jammers,
        jammer_xy=jxy,
        radius_m=np.array([cols["jammer_radius_m"][r] for r in rows]),
        power_w=np.array([cols["jammer_power_w"][r] for r in rows]),
        jammer_offset_m=offset,
    )


def _wanted(mission_ids: Any) -> np.ndarray | None:
    """Sorted unique int64 mission ids (None: every mission)."""
    if mission_ids is None:
        return None
    return np.unique(np.asarray(list(mission_ids), dtype=np.int64))


def _no_rows_error(dataset: Any, mission_ids: Any) -> ValueError:
    return ValueError(
        f"mission_ids: no H1 steps for the requested missions in {dataset!r}; got "
        f"{None if mission_ids is None else len(np.atleast_1d(mission_ids))} ids"
    )


def evasive_legs(dataset: Any, mission_ids: Any = None) -> list[EvasiveLeg]:
    """Read the evasive legs (``leg_jammer >= 0``) of a dataset's H1 flights.

    Parameters
    ----------
    dataset : gdbn.datasets.storage.Dataset
    mission_ids : iterable of int, optional
        Restrict to these missions (e.g. a held-out split).

    Returns
    -------
    list of EvasiveLeg
        In mission and leg order.
    """
    wanted = _wanted(mission_ids)
    out: list[EvasiveLeg] = []
    n_rows = 0
    # One shard in memory at a time (missions never span shards).
    for index in range(dataset.n_shards):
        cuts = _cut_legs(_read_h1(dataset, index, wanted))
        n_rows += len(cuts.cols["mission_id"])
        out += [_leg_of_cut(cuts, int(i)) for i in cuts.evasive_index]
    if n_rows == 0:
        raise _no_rows_error(dataset, mission_ids)
    return out


class _Word(NamedTuple):
    token_key: tuple[float, float]
    offset: float  # q = s dy / r
    features: np.ndarray  # (3,)
    heights: np.ndarray  # (G,)
    letters_xy: np.ndarray  # (n, 2) canonical metres in the window (for letters)
    start: np.ndarray  # (2,) normalised start of the letter sequence


def _word_of_leg(leg: EvasiveLeg, grid: np.ndarray, window: float) -> _Word | None:
    """Build the jammer-frame word of a single-jammer leg (None when not x-monotone)."""
    u, nv, _ = _leg_frame(leg.start_xy, leg.end_xy)
    rel = leg.path_xy - leg.start_xy
    x, y = rel @ u, rel @ nv
    r = float(leg.radius_m[0])
    dx, dy = leg.jammer_offset_m[0]
    k = int(np.argmin(np.hypot(x - dx, y - dy)))
    side = 1.0 if y[k] >= dy else -1.0
    yc, dyc = side * y, side * dy
    xi, eta = (x - dx) / r, (yc - dyc) / r
    if len(xi) < 3 or np.any(np.diff(xi) < -1e-9):
        return None
    # Keep strictly increasing abscissae for the interpolation.
    keep = np.concatenate([[True], np.diff(xi) > 1e-12])
    xi, eta = xi[keep], eta[keep]
    heights = np.interp(grid, xi, eta)
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(xi), np.diff(eta)))])
    span = 2.0 / r  # about two metres: robust to the shorter last step of a leg

    def slope(i0: int, i1: int) -> float:
        dxi = xi[i1] - xi[i0]
        return float((eta[i1] - eta[i0]) / dxi) if dxi > 1e-9 else 0.0

    i_left = int(min(np.searchsorted(cum, span), len(xi) - 1))
    i_right = int(max(np.searchsorted(cum, cum[-1] - span, side="right") - 1, 0))
    left, right = grid < xi[0], grid > xi[-1]
    heights[left] = eta[0] + slope(0, i_left) * (grid[left] - xi[0])
    heights[right] = eta[-1] + slope(i_right, len(xi) - 1) * (grid[right] - xi[-1])
    inside = (x - dx) / r
    sel = np.flatnonzero((inside >= -window) & (inside <= window))
    if sel.size < 2:
        sel = np.arange(len(x))
    i0, i1 = int(sel[0]), int(sel[-1])
    letters_xy = np.stack([x[i0 : i1 + 1], yc[i0 : i1 + 1]], axis=-1)
    start = np.array([(x[i0] - dx) / r, (yc[i0] - dyc) / r])
    q = float(dyc / r)
    features = np.array([q, _approach(xi[0]), _approach(xi[-1])])
    return _Word((r, float(leg.power_w[0])), q, features, heights, letters_xy, start)


def _approach(xi: Any) -> Any:
    # 1 / distance (in radii) from the jammer's projection to a leg end: the
    # tangent points move with it, and it is bounded for ends near the disk.
    return 1.0 / np.maximum(np.abs(xi), 0.8)


def _leg_velocities(xy: np.ndarray, speed_mps: float) -> tuple[np.ndarray, np.ndarray]:
    """Unit-speed velocity letters along a polyline and whether each step is a full step."""
    d = np.diff(xy, axis=0)
    n = np.hypot(d[:, 0], d[:, 1])
    full = n >= 0.99 * np.median(n) if len(n) else np.zeros(0, dtype=bool)
    v = speed_mps * d / np.maximum(n, 1e-12)[:, None]
    return v, full


def _uav_pairs(dataset: Any, index: int) -> set[tuple[float, float]]:
    """Read the (speed_mps, step_m) pairs of one shard's missions."""
    table = dataset.read_shard("missions", index, columns=["scenario_json"])
    pairs = set()
    for text in table.column("scenario_json").to_pylist():
        uav = json.loads(text).get("uav", {})
        pairs.add((float(uav.get("speed_mps", 10.0)), float(uav.get("step_m", 1.0))))
    return pairs


def _one_sampling(pairs: set[tuple[float, float]]) -> tuple[float, float]:
    """Return the demonstrations' one UAV speed and step (the same in every mission)."""
    if len(pairs) != 1:
        raise ValueError(
            f"dataset: every mission must fly at one speed and step; got (speed_mps, step_m) "
            f"pairs {sorted(pairs)}"
        )
    return pairs.pop()
