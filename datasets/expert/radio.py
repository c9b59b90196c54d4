"""The expert's radio field: eqs. (1)-(4) and (6) on numpy grids for static jammers.

This module owns :class:`_RadioField`, the numpy face of
:class:`~gdbn.datasets.channel.Channel` the planner evaluates at tens of
thousands of points per mission (the equations are
:mod:`gdbn.datasets.physics`'s), and the sparse evaluation of the gated
interference along many straight segments (the H1 edge costs of eq. 7).
"""

from __future__ import annotations

import numpy as np

from gdbn.datasets import physics
from gdbn.datasets.expert.polyline import _MERGE_TOL, _point_segment_distance, _segment_samples
from gdbn.datasets.scenario import Scenario


def _gated_segment_interference(
    p0: np.ndarray, p1: np.ndarray, step_m: float, field: _RadioField
) -> np.ndarray:
    """Objective interference sum_t sum_j I_j beta_j at the samples of straight segments.

    Equal to evaluating ``field.interference_w`` at the samples of
    :func:`_segment_samples`, but only the samples near each disk the segment
    crosses are generated (the others have beta_j = 0): with many edges and
    jammers this is what keeps the H1 edge costs of eq. (7) cheap.

    Parameters
    ----------
    p0, p1 : ndarray of shape (E, 2)
    step_m : float
    field : _RadioField

    Returns
    -------
    ndarray of shape (E,)
    """
    n_edges = len(p0)
    out = np.zeros(n_edges)
    if not field.n_jammers or not n_edges:
        return out
    near = _point_segment_distance(p0, p1, field.jammer_xy)
    e_idx, j_idx = np.nonzero(near <= field.radius_m)
    if not len(e_idx):
        return out
    d_all = p1 - p0
    length = np.hypot(*d_all.T)[e_idx]
    safe = np.where(length > 0, length, 1.0)
    rel = field.jammer_xy[j_idx] - p0[e_idx]
    along = (rel * d_all[e_idx]).sum(-1) / safe
    half = np.sqrt(np.maximum(field.radius_m[j_idx] ** 2 - ((rel**2).sum(-1) - along**2), 0.0))
    n_full = np.floor(length / step_m).astype(np.int64)
    n_inner = n_full + (length - n_full * step_m > _MERGE_TOL * step_m)
    n_inner = np.maximum(n_inner, 1)  # the start is always a sample
    n_inner[length == 0] = 0
    # one spare sample on each side: the exact gate below decides, as in the full sweep
    k_lo = np.maximum(np.floor((along - half) / step_m).astype(np.int64) - 1, 0)
    k_hi = np.minimum(np.ceil((along + half) / step_m).astype(np.int64) + 1, n_inner - 1)
    counts = np.maximum(k_hi - k_lo + 1, 0)
    pair = np.repeat(np.arange(len(e_idx)), counts)
    first = np.cumsum(counts) - counts
    k = k_lo[pair] + np.arange(pair.size) - first[pair]
    # same arithmetic as _segment_samples, so the points are bitwise the same
    s = k * step_m
    pts = p0[e_idx][pair] + (s / safe[pair])[:, None] * d_all[e_idx][pair]
    pts = np.concatenate([pts, p1[e_idx]])  # every segment's last sample is its end
    jam = np.concatenate([j_idx[pair], j_idx])
    edge = np.concatenate([e_idx[pair], e_idx])
    h2 = ((pts - field.jammer_xy[jam]) ** 2).sum(-1)
    inter = physics.interference_w_sq(
        field.jammer_power_w[jam], h2 + field.altitude_m**2, field.exponent
    ) * physics.gate(np.sqrt(h2), field.radius_m[jam])
    return np.bincount(edge, weights=inter, minlength=n_edges)



# Samples per chunk of the physical edge costs: ~10 MB of (samples, J) buffers.
_PHYSICAL_CHUNK_SAMPLES = 200_000


def _segment_interference(
    p0: np.ndarray, p1: np.ndarray, step_m: float, field: _RadioField
) -> np.ndarray:
    """Objective interference at the samples of straight segments, under the field's model.

    Gated jamming: :func:`_gated_segment_interference` (only samples near a
    disk). Physical jamming: every sample feels every jammer, so the samples
    of :func:`_segment_samples` are evaluated in chunks of edges (bounded
    memory for a mission of many targets).

    Parameters
    ----------
    p0, p1 : ndarray of shape (E, 2)
    step_m : float
    field : _RadioField

    Returns
    -------
    ndarray of shape (E,)
    """
    if field.gated or not field.n_jammers:
        return _gated_segment_interference(p0, p1, step_m, field)
    out = np.zeros(len(p0))
    length = np.hypot(*(p1 - p0).T)
    start = 0
    while start < len(p0):
        n = np.cumsum(length[start:] / step_m + 2.0)
        stop = start + max(int(np.searchsorted(n, _PHYSICAL_CHUNK_SAMPLES)), 1)
        pts, seg = _segment_samples(p0[start:stop], p1[start:stop], step_m)
        felt, _ = field.evaluate(pts)
        out[start:stop] = np.bincount(seg, weights=felt, minlength=stop - start)
        start = stop
    return out


class _RadioField:
    """Numpy twin of :class:`~gdbn.datasets.channel.Channel` for static jammers.

    The planner evaluates the channel at tens of thousands of points per
    mission; numpy on small arrays avoids torch's per-call overhead. The
    formulas are those of eqs. (1)-(4) and (6) (a test checks the agreement).
    ``radius_pad_m`` grows every gating radius (the planner's safety margin).
    """

    def __init__(self, scenario: Scenario, *, with_jammers: bool = True, radius_pad_m: float = 0.0):
        ch = scenario.channel
        self.altitude_m = float(scenario.uav.altitude_m)
        self.exponent = float(ch.path_loss_exponent)
        self.bs_xy = np.asarray(scenario.base_station.position, dtype=np.float64)
        self.bs_power_w = float(scenario.base_station.power_w)
        self.g_los, self.g_nlos = physics.link_gains(ch.beta_los_db, ch.beta_nlos_db)
        self.los = ch.los
        self.noise_w = physics.dbm_to_watts(ch.noise_power_dbm)
        self.sinr_min_db = float(ch.sinr_min_db)
        self.sinr_min = physics.db_to_linear(ch.sinr_min_db)
        self.jamming = ch.jamming
        self.gated = ch.jamming == "gated"
        jams = scenario.jammers if with_jammers else []
        self.jammer_xy = np.array([j.position for j in jams], dtype=np.float64).reshape(-1, 2)
        self.jammer_power_w = np.array([j.power_w for j in jams], dtype=np.float64)
        self.radius_m = np.array([j.radius_m for j in jams], dtype=np.float64) + radius_pad_m

    @property
    def n_jammers(self) -> int:
        return len(self.jammer_power_w)

    def signal_w(self, xy: np.ndarray) -> np.ndarray:
        """Received CBS power, shape (...) for ``xy`` of shape (..., 2)."""
        h2 = ((xy - self.bs_xy) ** 2).sum(-1)
        d = np.sqrt(h2 + self.altitude_m**2)
        if self.los.model == "fixed":
            p_los = self.los.p_los
        else:
            p_los = physics.elevation_los_probability(d, self.altitude_m, self.los.a, self.los.b)
        gain = physics.los_gain(p_los, self.g_los, self.g_nlos)
        # alpha = 2 through d*d, as this field always did (bitwise-stable expert paths)
        pl = (
            physics.path_loss_sq(d * d, 2.0)
            if self.exponent == 2.0
            else physics.path_loss(d, self.exponent)
        )
        return physics.received_power_w(self.bs_power_w, gain, pl)

    def _raw(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Raw I_j of eq. (3) and the horizontal distances, both of shape (..., J)."""
        h2 = ((xy[..., None, :] - self.jammer_xy) ** 2).sum(-1)
        raw = physics.interference_w_sq(self.jammer_power_w, h2 + self.altitude_m**2, self.exponent)
        return raw, np.sqrt(h2)

    def interference_w(self, xy: np.ndarray, gated: bool = True) -> np.ndarray:
        """Interference from each jammer, shape (..., J) for ``xy`` of shape (..., 2).

        ``gated=True`` gives I_j beta_j, the summand of objective (5) under
        either jamming model; ``gated=False`` the raw I_j of eq. (3).
        """
        raw, h = self._raw(xy)
        return raw * physics.gate(h, self.radius_m) if gated else raw

    def evaluate(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Objective interference and (5d) violation at ``xy`` (..., 2).

        Returns
        -------
        interference_w : ndarray of shape (...)
            The interference the SINR feels, the objective's summand:
            ``sum_j I_j beta_j`` under the gated model, ``sum_j I_j`` (every
            jammer, everywhere) under the physical one.
        violation : ndarray of shape (...)
            Whether the SINR is below Gamma_min.
        """
        if not self.n_jammers:
            zero = np.zeros(xy.shape[:-1])
            return zero, self.violation(self.signal_w(xy), zero)
        raw, h = self._raw(xy)
        felt = physics.felt_interference_w(raw, physics.gate(h, self.radius_m), self.jamming)
        return felt, self.violation(self.signal_w(xy), felt)

    def violation(self, signal_w: np.ndarray, felt_w: np.ndarray) -> np.ndarray:
        """Whether (5d) fails, from signal and summed felt interference (same shape)."""
        return physics.sinr_floor_violated(
            physics.sinr_db(signal_w, felt_w, self.noise_w), self.sinr_min_db
        )

