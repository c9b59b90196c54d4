"""The ground-to-air channel of Section II along paths, as batched torch functions.

This module owns the torch face of eqs. (1)-(4) and (6) -- path loss, LoS
probability (fixed or elevation sigmoid), received CBS power, per-jammer
interference I_j, the gated indicator beta_j(t), the SINR in linear and dB
form -- evaluated along paths against a scenario's moving and switching
jammers, the SINR's discrete derivative along a path, and the noisy SINR the
UAV measures. The equations themselves are :mod:`gdbn.datasets.physics`'s;
this module supplies the geometry (distances, jammer positions, activity).

Every function broadcasts over leading dimensions: positions have shape
``(..., 2)`` and the result has the broadcast leading shape. Jammer
hypotheses, candidate paths and particles therefore share one expression, e.g.
UAV path ``(T, 2)`` against jammer particles ``(P, 1, 2)`` gives ``(P, T)``.

Conventions (see docs/design.md, "Decisions on the paper's loose ends"): the
jamming radius is horizontal (at H = 200 m the 3-D distance never drops below
200 m); beta_LoS and beta_NLoS are losses in dB, gain = 10^(-beta/10); noise
power is given in dBm.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor

from gdbn.datasets import physics
from gdbn.datasets.scenario import Scenario

__all__ = [
    "Channel",
    "ChannelTrace",
    "db_to_linear",
    "dbm_to_watts",
    "distance_3d",
    "gated_indicator",
    "horizontal_distance",
    "interference_w",
    "linear_to_db",
    "los_probability",
    "path_loss",
    "received_power_w",
    "scenario_generator",
    "sinr_derivative_db",
]

DTYPE = torch.float64


def _t(x, dtype=DTYPE) -> Tensor:
    return torch.as_tensor(x, dtype=dtype)


def db_to_linear(db: Tensor | float) -> Tensor:
    """Convert dB to a linear ratio, ``10^(db/10)``."""
    return physics.db_to_linear(_t(db))


def linear_to_db(x: Tensor | float) -> Tensor:
    """Convert a linear ratio to dB, ``10 log10(x)``."""
    return physics.linear_to_db(_t(x))


def dbm_to_watts(dbm: Tensor | float) -> Tensor:
    """Convert dBm to watts."""
    return physics.dbm_to_watts(_t(dbm))


def horizontal_distance(a: Tensor, b: Tensor) -> Tensor:
    """Horizontal distance between ground-plane points.

    Parameters
    ----------
    a, b : Tensor of shape (..., 2)

    Returns
    -------
    Tensor of shape (...)
    """
    return torch.linalg.vector_norm(_t(a) - _t(b), dim=-1)


def distance_3d(uav_xy: Tensor, ground_xy: Tensor, altitude_m: float) -> Tensor:
    """3-D distance d_bu / d_ju between the UAV at ``altitude_m`` and a ground node.

    Parameters
    ----------
    uav_xy, ground_xy : Tensor of shape (..., 2)
    altitude_m : float

    Returns
    -------
    Tensor of shape (...)

    References
    ----------
    Eqs. (1) and (3).
    """
    h = horizontal_distance(uav_xy, ground_xy)
    return torch.sqrt(h * h + float(altitude_m) ** 2)


def path_loss(distance_m: Tensor, exponent: float) -> Tensor:
    """Distance-dependent factor ``|d|^-alpha`` of eqs. (1) and (3)."""
    return physics.path_loss(_t(distance_m), exponent)


def los_probability(
    uav_xy: Tensor,
    bs_xy: Tensor,
    altitude_m: float,
    model: str = "fixed",
    p_los: float = 0.9,
    a: float = 9.61,
    b: float = 0.16,
) -> Tensor:
    """LoS probability of the CBS-UAV link.

    ``model="fixed"`` returns ``p_los`` everywhere (the paper's setup); the
    ``"elevation"`` model is eq. (2) with the elevation angle in degrees,
    ``P_LoS = 1 / (1 + a exp(-b (theta - a)))``.

    Returns
    -------
    Tensor of shape (...)
        The broadcast shape of ``uav_xy[..., 0]`` and ``bs_xy[..., 0]``.

    References
    ----------
    Eq. (2).
    """
    d = distance_3d(uav_xy, bs_xy, altitude_m)
    return physics.los_probability(d, altitude_m, model, p_los=p_los, a=a, b=b)


def received_power_w(
    uav_xy: Tensor,
    bs_xy: Tensor,
    power_w: float,
    altitude_m: float,
    exponent: float,
    beta_los_db: float,
    beta_nlos_db: float,
    p_los: Tensor,
) -> Tensor:
    """CBS power received at the UAV: numerator of eq. (4).

    ``p_b (P_LoS g_LoS + P_NLoS g_NLoS) |d_bu|^-alpha`` with ``g = 10^(-beta/10)``.

    Returns
    -------
    Tensor of shape (...)
    """
    gain = physics.los_gain(p_los, *physics.link_gains(beta_los_db, beta_nlos_db))
    d = distance_3d(uav_xy, bs_xy, altitude_m)
    return physics.received_power_w(float(power_w), gain, path_loss(d, exponent))


def interference_w(
    uav_xy: Tensor, jammer_xy: Tensor, power_w: Tensor, altitude_m: float, exponent: float
) -> Tensor:
    """Jamming power ``I_j = p_j |d_ju|^-alpha`` received from each jammer.

    Parameters
    ----------
    uav_xy : Tensor of shape (..., 2)
    jammer_xy : Tensor of shape (..., 2)
    power_w : Tensor of shape (...)
        Broadcast against the distance.

    Returns
    -------
    Tensor of shape (...)

    References
    ----------
    Eq. (3).
    """
    return physics.interference_w(_t(power_w), distance_3d(uav_xy, jammer_xy, altitude_m), exponent)


def gated_indicator(uav_xy: Tensor, jammer_xy: Tensor, radius_m: Tensor) -> Tensor:
    """beta_j(t) of eq. (6): whether the UAV is within a jammer's horizontal radius.

    Returns
    -------
    BoolTensor of shape (...)
    """
    return physics.gate(horizontal_distance(uav_xy, jammer_xy), _t(radius_m))


def sinr_derivative_db(sinr_db: Tensor) -> Tensor:
    """Discrete derivative of the SINR along a path, per step.

    ``dGamma[t] = Gamma[t] - Gamma[t-1]`` with ``dGamma[0] = 0``.

    Parameters
    ----------
    sinr_db : Tensor of shape (..., T)

    Returns
    -------
    Tensor of shape (..., T)
    """
    sinr_db = _t(sinr_db)
    d = torch.zeros_like(sinr_db)
    d[..., 1:] = sinr_db[..., 1:] - sinr_db[..., :-1]
    return d


class ChannelTrace(NamedTuple):
    """The channel along a path of T points against J jammers.

    Attributes
    ----------
    signal_w : Tensor of shape (..., T)
        Received CBS power.
    interference_w : Tensor of shape (..., T, J)
        I_j(t) of every jammer (zero while a jammer is not yet active).
    jammed : BoolTensor of shape (..., T, J)
        beta_j(t); False while a jammer is not yet active.
    sinr_db : Tensor of shape (..., T)
        True SINR of eq. (4) in dB.
    jamming : {"gated", "physical"}
        The world's jamming model: which interference the SINR feels.
    """

    signal_w: Tensor
    interference_w: Tensor
    jammed: Tensor
    sinr_db: Tensor
    jamming: str = "gated"

    @property
    def effective_interference_w(self) -> Tensor:
        """Interference the SINR feels, shape (..., T): the summand of objective (5).

        ``sum_j I_j beta_j`` under gated jamming, ``sum_j I_j`` under physical
        jamming (docs/design.md, "Decisions on the paper's loose ends").
        """
        return physics.felt_interference_w(self.interference_w, self.jammed, self.jamming)

    @property
    def total_interference_w(self) -> Tensor:
        """Total interference of objective (5): the felt interference summed over steps."""
        return self.effective_interference_w.sum(-1)

    @property
    def any_jammed(self) -> Tensor:
        """Whether any jammer's range holds the UAV, shape (..., T)."""
        return self.jammed.any(-1)


class Channel:
    """The channel of one scenario, evaluated along paths.

    Parameters
    ----------
    scenario : Scenario
    """

    def __init__(self, scenario: Scenario):
        self.scenario = scenario
        ch = scenario.channel
        self.altitude_m = scenario.uav.altitude_m
        self.exponent = ch.path_loss_exponent
        self.bs_xy = _t(scenario.base_station.position)
        self.bs_power_w = scenario.base_station.power_w
        self.noise_w = float(dbm_to_watts(ch.noise_power_dbm))
        self.sinr_min_db = ch.sinr_min_db
        self.sinr_noise_db = ch.sinr_noise_db
        self.jamming = ch.jamming
        self.gated = ch.jamming == "gated"
        self.los = ch.los
        jams = scenario.jammers
        self.jammer_xy0 = _t([j.position for j in jams]).reshape(len(jams), 2)
        self.jammer_velocity = _t([j.velocity_mps for j in jams]).reshape(len(jams), 2)
        self.jammer_power_w = _t([j.power_w for j in jams]).reshape(len(jams))
        self.jammer_radius_m = _t([j.radius_m for j in jams]).reshape(len(jams))
        self.jammer_active_from = torch.as_tensor(
            [j.active_from_step for j in jams], dtype=torch.long
        ).reshape(len(jams))
        self.step_duration_s = scenario.step_duration_s

    @property
    def n_jammers(self) -> int:
        """Number of jammers J."""
        return int(self.jammer_xy0.shape[0])

    def p_los(self, uav_xy: Tensor) -> Tensor:
        """LoS probability at ``uav_xy`` (shape (..., 2)) under the scenario's model."""
        los = self.los
        if los.model == "fixed":
            return los_probability(uav_xy, self.bs_xy, self.altitude_m, "fixed", p_los=los.p_los)
        return los_probability(uav_xy, self.bs_xy, self.altitude_m, "elevation", a=los.a, b=los.b)

    def signal_w(self, uav_xy: Tensor) -> Tensor:
        """Received CBS power at ``uav_xy`` (shape (..., 2)), shape (...)."""
        ch = self.scenario.channel
        return received_power_w(
            uav_xy,
            self.bs_xy,
            self.bs_power_w,
            self.altitude_m,
            self.exponent,
            ch.beta_los_db,
            ch.beta_nlos_db,
            self.p_los(uav_xy),
        )

    def nominal_sinr_db(self, uav_xy: Tensor) -> Tensor:
        """SINR without jammers (H0) at ``uav_xy``, shape (...)."""
        return linear_to_db(self.signal_w(uav_xy) / self.noise_w)

    def jammer_positions(self, steps: Tensor) -> Tensor:
        """Jammer positions at the given steps (moving jammers), shape (..., J, 2)."""
        t_s = _t(steps)[..., None, None] * self.step_duration_s
        return self.jammer_xy0 + self.jammer_velocity * t_s

    def jammer_active(self, steps: Tensor) -> Tensor:
        """Whether each jammer is active at the given steps, shape (..., J)."""
        return torch.as_tensor(steps)[..., None] >= self.jammer_active_from

    def evaluate(self, path_xy: Tensor, start_step: int = 0, steps: Tensor | None = None):
        """Evaluate the channel along a path.

        Parameters
        ----------
        path_xy : Tensor of shape (..., T, 2)
            UAV positions, one per time step.
        start_step : int
            Time step of ``path_xy[..., 0, :]`` (consecutive steps follow).
        steps : LongTensor of shape (T,), optional
            Explicit time step of every point (overrides ``start_step``).

        Returns
        -------
        ChannelTrace
        """
        path_xy = _t(path_xy)
        n = path_xy.shape[-2]
        if steps is None:
            steps = torch.arange(start_step, start_step + n)
        steps = torch.as_tensor(steps)
        signal = self.signal_w(path_xy)
        if self.n_jammers:
            jxy = self.jammer_positions(steps)  # (T, J, 2)
            active = self.jammer_active(steps)  # (T, J)
            uav = path_xy[..., :, None, :]
            inter = interference_w(uav, jxy, self.jammer_power_w, self.altitude_m, self.exponent)
            jammed = gated_indicator(uav, jxy, self.jammer_radius_m) & active
            inter = inter * active
            felt = physics.felt_interference_w(inter, jammed, self.jamming)
        else:
            inter = signal.new_zeros(signal.shape + (0,))
            jammed = torch.zeros(signal.shape + (0,), dtype=torch.bool)
            felt = torch.zeros_like(signal)
        sinr_db = physics.sinr_db(signal, felt, self.noise_w)
        return ChannelTrace(signal, inter, jammed, sinr_db, self.jamming)

    def measure(self, sinr_db: Tensor, generator: torch.Generator) -> Tensor:
        """SINR the UAV measures: the truth plus N(0, sinr_noise_db^2) in dB.

        Parameters
        ----------
        sinr_db : Tensor of shape (...)
        generator : torch.Generator
            Seeded from the scenario (see :func:`scenario_generator`).
        """
        sinr_db = _t(sinr_db)
        if self.sinr_noise_db == 0:
            return sinr_db.clone()
        noise = torch.randn(sinr_db.shape, generator=generator, dtype=DTYPE)
        return sinr_db + self.sinr_noise_db * noise


def scenario_generator(scenario: Scenario, stream: int = 0) -> torch.Generator:
    """Return a torch generator seeded from the scenario's seed and a stream index."""
    g = torch.Generator()
    g.manual_seed((int(scenario.seed) * 1_000_003 + int(stream)) % (2**63 - 1))
    return g

