"""The detection-time guide: where a jammer centre can be, given the step that got jammed.

This module owns the importance proposal with which a tracker starts
(:class:`_EntryProposal`: the centre one radius ahead of the entry point, in
the crescent a gated disk boundary allows, mixed with a defensive disk so the
proposal covers every centre that could jam the entry point) and
:class:`_DetectionGuide`, the Pyro guide (same signature as
:class:`~gdbn.inference.localisation.JammerModel`) that samples the type
sites from their priors and the centre from that proposal. Users conditioning
the model on their own trace get it from
:func:`~gdbn.inference.localisation.detection_guide`.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import pyro
import torch
from pyro.distributions import TorchDistribution
from torch.distributions import constraints

from gdbn.inference.localisation._common import DTYPE
from gdbn.inference.localisation.trace_proposal import _TraceProposal

if TYPE_CHECKING:
    from gdbn.inference.localisation.model import JammerModel

__all__: list[str] = []


class _EntryProposal(TorchDistribution):
    """Detection guide for a jammer centre: the entry point lies on the disk boundary.

    When the UAV steps from ``prev`` (not jammed) to ``entry`` (jammed), a
    gated jammer of radius r satisfies ``|c - entry| <= r < |c - prev|``: the
    centre lies in a crescent of width ``s = |entry - prev|`` one radius ahead
    of the entry point, within ``pi/2 + asin(s / 2r)`` of the heading (exact
    for ``s <= r``). The guide mixes that annular sector, sampled uniformly,
    with a defensive uniform disk of radius ``r + margin`` around the entry
    point, so its support covers every centre that could jam the entry point
    whatever happened before (importance sampling stays proper).

    Parameters
    ----------
    entry_xy : Tensor of shape (2,)
    radius_m : Tensor of shape batch_shape
        The radius of each hypothesis (sampled before the centre).
    heading_rad : float or None
        Direction from ``prev`` to ``entry``. None (no usable previous
        observation) makes the sector the whole disk of radius r.
    step_m : float or None
        ``|entry - prev|``; above the smallest radius the sector is the
        whole disk too (the half-plane argument needs ``s <= r``).
    defensive_prob : float
        Weight of the defensive disk.
    margin_m : float
        How far the defensive disk reaches beyond the radius.
    """

    arg_constraints: dict = {}
    support = constraints.real_vector

    def __init__(
        self,
        entry_xy,
        radius_m,
        heading_rad=None,
        step_m=None,
        defensive_prob=0.1,
        margin_m=2.0,
        validate_args=None,
    ):
        self.entry_xy = torch.as_tensor(entry_xy, dtype=DTYPE)
        self.radius_m = torch.as_tensor(radius_m, dtype=DTYPE)
        self.heading_rad = heading_rad
        self.step_m = step_m
        self.defensive_prob = float(defensive_prob)
        self.margin_m = float(margin_m)
        r = self.radius_m
        if heading_rad is None or step_m is None or step_m > float(r.min()):
            self._rho_lo = torch.zeros_like(r)
            self._half_span = torch.full_like(r, math.pi)
        else:
            self._rho_lo = torch.clamp(r - float(step_m), min=0.0)
            self._half_span = 0.5 * math.pi + torch.asin(torch.clamp(step_m / (2.0 * r), max=1.0))
        self._sector_area = self._half_span * (r * r - self._rho_lo**2)
        self._disk_area = math.pi * (r + self.margin_m) ** 2
        super().__init__(r.shape, torch.Size([2]), validate_args=validate_args)

    def expand(self, batch_shape, _instance=None):
        return _EntryProposal(
            self.entry_xy,
            self.radius_m.expand(batch_shape),
            self.heading_rad,
            self.step_m,
            self.defensive_prob,
            self.margin_m,
            validate_args=False,
        )

    def sample(self, sample_shape=torch.Size()):
        shape = torch.Size(sample_shape) + self.batch_shape
        r = self.radius_m.expand(shape)
        lo = self._rho_lo.expand(shape)
        half = self._half_span.expand(shape)
        u = torch.rand((4,) + shape, dtype=DTYPE)
        # Area-uniform radius in [lo, r] and uniform angle: uniform on the sector.
        rho_s = torch.sqrt(lo**2 + u[0] * (r * r - lo**2))
        phi_s = (self.heading_rad or 0.0) + (2.0 * u[1] - 1.0) * half
        rho_d = (r + self.margin_m) * torch.sqrt(u[2])
        phi_d = 2.0 * math.pi * u[1]
        defensive = u[3] < self.defensive_prob
        rho = torch.where(defensive, rho_d, rho_s)
        phi = torch.where(defensive, phi_d, phi_s)
        return self.entry_xy + torch.stack([rho * torch.cos(phi), rho * torch.sin(phi)], -1)

    def log_prob(self, value):
        d = value - self.entry_xy
        rho = torch.linalg.vector_norm(d, dim=-1)
        phi = torch.atan2(d[..., 1], d[..., 0]) - (self.heading_rad or 0.0)
        phi = torch.remainder(phi + math.pi, 2.0 * math.pi) - math.pi
        r = self.radius_m
        in_sector = (rho >= self._rho_lo) & (rho <= r) & (phi.abs() <= self._half_span)
        in_disk = rho <= r + self.margin_m
        dens = (1.0 - self.defensive_prob) * in_sector / self._sector_area
        dens = dens + self.defensive_prob * in_disk / self._disk_area
        return torch.log(dens)


class _DetectionGuide:
    """Guide for the detection-time importance sampler (same signature as the model).

    Radius and power come from their priors (their weights cancel); the centre
    comes from :class:`_EntryProposal` (gated model) or, under the physical
    model, where the detection point says little about the position, from
    the whole trace's grid likelihood given the hypothesis's power
    (:class:`~gdbn.inference.localisation.trace_proposal._TraceProposal`;
    the position prior when the guide runs without observations).
    """

    def __init__(self, model: JammerModel, entry_xy, heading_rad, step_m, defensive_prob):
        self.model = model
        self.entry_xy = torch.as_tensor(entry_xy, dtype=DTYPE)
        self.heading_rad = heading_rad
        self.step_m = step_m
        self.defensive_prob = defensive_prob

    def __call__(self, path_xy, sinr_db=None, signal_w=None, base_w=None):
        m = self.model
        radius_m = pyro.sample("radius_m", m.radius_prior.distribution())
        power_w = pyro.sample("power_w", m.power_prior.distribution())
        if m.gated:
            proposal = _EntryProposal(
                self.entry_xy,
                radius_m,
                self.heading_rad,
                self.step_m,
                self.defensive_prob,
            )
        else:
            proposal = _physical_proposal(m, path_xy, sinr_db, signal_w, base_w, power_w,
                                          self.defensive_prob)
        pyro.sample("jammer_xy", proposal)


def _physical_proposal(model, path_xy, sinr_db, signal_w, base_w, power_w, defensive_prob):
    """Return the trace proposal of the physical model (the position prior without a trace)."""
    if sinr_db is None or signal_w is None or base_w is None:
        return model.position_prior
    return _TraceProposal.from_trace(model, torch.as_tensor(path_xy, dtype=DTYPE), sinr_db,
                                     signal_w, base_w, power_w, defensive_prob)
