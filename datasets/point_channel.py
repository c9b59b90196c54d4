"""The channel at one point, in numpy: what a step-by-step simulator evaluates.

This module owns :class:`PointChannel`, the evaluation of eqs. (1)-(4) and
(6) at a single point (the equations of :mod:`gdbn.datasets.physics` on
Python floats and small numpy arrays, as :class:`gdbn.datasets.channel.Channel`
evaluates them on tensors, tested equal to it, at a few microseconds instead
of a torch call per step), and :class:`PointSample`, what it returns. It
imports numpy only.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from gdbn.datasets import physics
from gdbn.datasets.scenario import Scenario

__all__ = ["PointChannel", "PointSample"]


class PointSample(NamedTuple):
    """The true channel at one point and time step.

    Attributes
    ----------
    signal_w : float
        Received CBS power, numerator of eq. (4).
    interference_w : ndarray of shape (J,)
        I_j of eq. (3); zero while a jammer is not yet active.
    jammed : ndarray of shape (J,), bool
        beta_j of eq. (6); False while a jammer is not yet active.
    sinr_db : float
        True SINR of eq. (4) in dB.
    effective_interference_w : float
        The interference the SINR feels, the summand of objective (5):
        ``sum_j I_j beta_j`` under gated jamming, ``sum_j I_j`` under
        physical jamming (docs/design.md, "Decisions on the paper's loose
        ends").
    """

    signal_w: float
    interference_w: np.ndarray
    jammed: np.ndarray
    sinr_db: float
    effective_interference_w: float


class PointChannel:
    """The channel of one scenario at a single point, in numpy.

    The equations and conventions are those of
    :class:`gdbn.datasets.channel.Channel` (horizontal jamming radius, losses
    in dB, jammers moving at constant velocity and silent before
    ``active_from_step``); this class trades batching for a per-call cost of a
    few microseconds, which is what a step-by-step simulator needs.

    Parameters
    ----------
    scenario : Scenario

    References
    ----------
    Eqs. (1)-(4) and (6).
    """

    def __init__(self, scenario: Scenario):
        ch = scenario.channel
        self.altitude_m = float(scenario.uav.altitude_m)
        self._h2 = self.altitude_m**2
        self._alpha = float(ch.path_loss_exponent)
        self._bx, self._by = (float(v) for v in scenario.base_station.position)
        self._pb = float(scenario.base_station.power_w)
        self._g_los, self._g_nlos = physics.link_gains(ch.beta_los_db, ch.beta_nlos_db)
        self._los = ch.los
        if ch.los.model == "fixed":
            p = float(ch.los.p_los)
            self._fixed_gain: float | None = physics.los_gain(p, self._g_los, self._g_nlos)
        else:
            self._fixed_gain = None
        self.noise_w = physics.dbm_to_watts(ch.noise_power_dbm)
        self._jamming = ch.jamming
        self._dt = float(scenario.step_duration_s)
        jams = scenario.jammers
        self.n_jammers = len(jams)
        xy0 = np.array([j.position for j in jams], dtype=np.float64).reshape(-1, 2)
        vel = np.array([j.velocity_mps for j in jams], dtype=np.float64).reshape(-1, 2)
        self._jx0, self._jy0 = xy0[:, 0].copy(), xy0[:, 1].copy()
        self._jvx, self._jvy = vel[:, 0].copy(), vel[:, 1].copy()
        self._moving = bool(np.any(vel != 0.0))
        self._power = np.array([j.power_w for j in jams], dtype=np.float64)
        self._radius = np.array([j.radius_m for j in jams], dtype=np.float64)
        self._active_from = np.array([j.active_from_step for j in jams], dtype=np.int64)
        self._always_active = bool(np.all(self._active_from == 0))
        self._empty_f = np.zeros(0, dtype=np.float64)
        self._empty_b = np.zeros(0, dtype=bool)

    def gain_range(self) -> tuple[float, float]:
        """Smallest and largest LoS/NLoS-averaged gain the CBS link can have."""
        if self._fixed_gain is not None:
            return self._fixed_gain, self._fixed_gain
        return min(self._g_los, self._g_nlos), max(self._g_los, self._g_nlos)

    def jammer_positions(self, step: int) -> np.ndarray:
        """Jammer positions at a time step, shape (J, 2) (for metrics and rendering)."""
        t_s = step * self._dt
        return np.stack([self._jx0 + self._jvx * t_s, self._jy0 + self._jvy * t_s], axis=-1)

    def signal_w(self, x: float, y: float) -> float:
        """Received CBS power at ``(x, y)``, eqs. (1), (2) and the numerator of (4)."""
        dx = x - self._bx
        dy = y - self._by
        d = math.sqrt(dx * dx + dy * dy + self._h2)
        gain = self._fixed_gain
        if gain is None:
            p = physics.elevation_los_probability(d, self.altitude_m, self._los.a, self._los.b)
            gain = physics.los_gain(p, self._g_los, self._g_nlos)
        return physics.received_power_w(self._pb, gain, physics.path_loss(d, self._alpha))

    def at(self, x: float, y: float, step: int) -> PointSample:
        """Evaluate the true channel with the UAV at ``(x, y)`` at time ``step``.

        Parameters
        ----------
        x, y : float
            UAV ground position in metres.
        step : int
            Time step (sets moving jammers' positions and their activity).

        Returns
        -------
        PointSample
        """
        signal = self.signal_w(x, y)
        if self.n_jammers == 0:
            felt = 0.0
            inter, jammed, effective = self._empty_f, self._empty_b, 0.0
        else:
            if self._moving:
                t_s = step * self._dt
                ux = x - (self._jx0 + self._jvx * t_s)
                uy = y - (self._jy0 + self._jvy * t_s)
            else:
                ux = x - self._jx0
                uy = y - self._jy0
            h = np.sqrt(ux * ux + uy * uy)
            inter = physics.interference_w(self._power, np.sqrt(h * h + self._h2), self._alpha)
            jammed = physics.gate(h, self._radius)
            if not self._always_active:
                active = self._active_from <= step
                jammed &= active
                inter = inter * active
            # the objective's interference is the interference the SINR feels
            felt = effective = physics.felt_interference_w(inter, jammed, self._jamming)
        sinr_db = physics.sinr_db(signal, felt, self.noise_w)
        return PointSample(signal, inter, jammed, sinr_db, effective)
