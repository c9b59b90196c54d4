"""The physical-jamming proposal: where a jammer can be, given the whole SINR trace.

Under physical jamming (``JammerModel.gated`` False) every jammer interferes
everywhere, so the deviation of the measured SINR from the nominal one along
the whole path (the RSS gradient) locates a jammer long before the UAV is
near it; the step that triggered a detection says little. This module owns
:class:`_TraceProposal`, the importance proposal with which a physical
tracker starts: the model's likelihood of the (thinned) trace on a grid of
candidate centres, one grid per power value of the prior, spread to each
cell's neighbours (the likelihood peak may sit near a cell's edge), mixed
with a defensive uniform over the position prior's box, sampled as a
piecewise-constant density. Its density is exact, so importance sampling
with it stays proper.

References
----------
Eqs. (3), (4) and (19), numbered as in docs/design.md, "Equation
numbering"; docs/design.md, "Physical jamming: localisation and motion".
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import torch
import torch.nn.functional as F
from pyro.distributions import TorchDistribution
from torch import Tensor
from torch.distributions import constraints

from gdbn.inference.localisation._common import DTYPE

if TYPE_CHECKING:
    from gdbn.inference.localisation.model import JammerModel

__all__: list[str] = []

CELL_M = 10.0  # grid cell side (the likelihood is smooth on this scale at 100 m altitude)
MAX_TRACE_POINTS = 256  # trace points the grid likelihood reads (evenly thinned)
FLOOR_NATS = 60.0  # cells more than this below the best get the same (negligible) mass


def trace_log_likelihood_grid(
    model: JammerModel, path_xy: Tensor, sinr_db: Tensor, signal_w: Tensor, base_w: Tensor,
    powers: Tensor, cell_m: float = CELL_M, max_points: int = MAX_TRACE_POINTS,
) -> tuple[Tensor, Tensor, Tensor]:
    """Log-likelihood of the trace for a centre at every grid cell, one grid per power.

    The trace is thinned evenly to at most ``max_points`` observations and
    the sum rescaled by ``T / T_thinned``, so the grid sees the whole path at
    a bounded cost (cells x points x powers).

    Parameters
    ----------
    model : JammerModel
    path_xy : Tensor of shape (T, 2)
    sinr_db, signal_w, base_w : Tensor of shape (T,)
    powers : Tensor of shape (K,)
        Power values (W) to evaluate.

    Returns
    -------
    loglik : Tensor of shape (K, ny, nx)
    lo : Tensor of shape (2,)
        Lower corner of the grid (the position prior's box).
    cell : Tensor of shape (2,)
        Cell sides (the box divided evenly, close to ``cell_m``).
    """
    b = torch.as_tensor(model.position_bounds, dtype=DTYPE)
    lo, span = b[:, 0], b[:, 1] - b[:, 0]
    n_cells = torch.clamp(torch.ceil(span / cell_m), min=1).to(torch.int64)
    cell = span / n_cells
    nx, ny = int(n_cells[0]), int(n_cells[1])
    xs = lo[0] + (torch.arange(nx, dtype=DTYPE) + 0.5) * cell[0]
    ys = lo[1] + (torch.arange(ny, dtype=DTYPE) + 0.5) * cell[1]
    gy, gx = torch.meshgrid(ys, xs, indexing="ij")
    centres = torch.stack([gx.reshape(-1), gy.reshape(-1)], -1)  # (ny * nx, 2)
    n = path_xy.shape[0]
    keep = torch.unique(torch.linspace(0, n - 1, min(n, max_points)).round().to(torch.int64))
    scale = n / keep.numel()
    radius = torch.full((centres.shape[0],), float(model.radius_prior.upper), dtype=DTYPE)
    grids = []
    for p in powers.tolist():
        power = torch.full_like(radius, p)
        ll = model.log_likelihood(centres, radius, power, path_xy[keep], sinr_db[keep],
                                  signal_w[keep], base_w[keep], torch.float32)
        grids.append(scale * ll.reshape(ny, nx))
    return torch.stack(grids), lo, cell


class _TraceProposal(TorchDistribution):
    """Piecewise-constant proposal for a jammer centre from the trace's grid likelihood.

    For a hypothesis with power index ``k``, a centre is drawn with
    probability ``1 - defensive_prob`` from the cells in proportion to
    ``exp(L_k)``, ``L_k`` the grid log-likelihood spread by a 3 x 3 maximum
    (so the cells around the best centre keep its mass) and floored
    ``FLOOR_NATS`` below its peak, uniformly inside the cell; otherwise
    uniformly over the box.

    Parameters
    ----------
    cell_log_probs : Tensor of shape (K, ny * nx)
        Normalised log-probabilities of the cells, per power index.
    lo, cell : Tensor of shape (2,)
        Grid corner and cell sides.
    shape : (nx, ny)
    power_index : Tensor of integer dtype, any shape (the batch shape)
    defensive_prob : float
    """

    arg_constraints: dict = {}
    support = constraints.real_vector

    def __init__(self, cell_log_probs, lo, cell, shape, power_index, defensive_prob=0.1,
                 validate_args=None):
        self.cell_log_probs = cell_log_probs
        self.lo, self.cell, self.grid_shape = lo, cell, tuple(shape)
        self.power_index = torch.as_tensor(power_index, dtype=torch.int64)
        self.defensive_prob = float(defensive_prob)
        nx, ny = self.grid_shape
        self._box_area = float(cell[0] * cell[1]) * nx * ny
        super().__init__(self.power_index.shape, torch.Size([2]), validate_args=validate_args)

    @classmethod
    def from_trace(cls, model: JammerModel, path_xy, sinr_db, signal_w, base_w, power_w,
                   defensive_prob: float = 0.1) -> _TraceProposal:
        """Build the proposal of hypotheses of powers ``power_w`` from an observed trace."""
        powers = _power_values(model, power_w)
        ll, lo, cell = trace_log_likelihood_grid(model, path_xy, sinr_db, signal_w, base_w,
                                                 powers)
        spread = F.max_pool2d(ll[:, None], 3, stride=1, padding=1)[:, 0]
        spread = torch.clamp(spread - spread.amax((1, 2), keepdim=True), min=-FLOOR_NATS)
        flat = spread.reshape(len(powers), -1)
        log_probs = flat - torch.logsumexp(flat, -1, keepdim=True)
        index = (torch.as_tensor(power_w, dtype=DTYPE)[..., None] - powers).abs().argmin(-1)
        return cls(log_probs, lo, cell, (ll.shape[2], ll.shape[1]), index, defensive_prob)

    def expand(self, batch_shape, _instance=None):
        return _TraceProposal(self.cell_log_probs, self.lo, self.cell, self.grid_shape,
                              self.power_index.expand(batch_shape), self.defensive_prob,
                              validate_args=False)

    def sample(self, sample_shape=torch.Size()):
        shape = torch.Size(sample_shape) + self.batch_shape
        k = self.power_index.expand(shape).reshape(-1)
        probs = torch.exp(self.cell_log_probs[k])
        flat = torch.multinomial(probs, 1, replacement=True)[:, 0]
        nx, ny = self.grid_shape
        ij = torch.stack([flat % nx, flat // nx], -1).to(DTYPE)
        u = torch.rand((k.numel(), 2), dtype=DTYPE)
        in_cell = self.lo + (ij + u) * self.cell
        box = self.lo + torch.rand((k.numel(), 2), dtype=DTYPE) * self.cell * torch.tensor(
            [nx, ny], dtype=DTYPE)
        defensive = torch.rand(k.numel(), dtype=DTYPE) < self.defensive_prob
        xy = torch.where(defensive[:, None], box, in_cell)
        return xy.reshape(shape + (2,))

    def log_prob(self, value):
        nx, ny = self.grid_shape
        rel = (value - self.lo) / self.cell
        inside = ((rel >= 0) & (rel < torch.tensor([nx, ny], dtype=DTYPE))).all(-1)
        ij = torch.clamp(rel.floor().to(torch.int64), min=0)
        i = torch.clamp(ij[..., 0], max=nx - 1)
        j = torch.clamp(ij[..., 1], max=ny - 1)
        k = self.power_index.expand(value.shape[:-1])
        cell_lp = self.cell_log_probs[k, j * nx + i] - math.log(float(self.cell[0] * self.cell[1]))
        dens = (1.0 - self.defensive_prob) * torch.exp(cell_lp) + self.defensive_prob / (
            self._box_area)
        return torch.where(inside, torch.log(dens), -math.inf)


def _power_values(model: JammerModel, power_w) -> Tensor:
    """Return the power values of the grids: the prior's value set, or its midpoint."""
    prior = model.power_prior
    if prior.values is not None:
        return prior.values
    return torch.tensor([0.5 * (prior.lower + prior.upper)], dtype=DTYPE)
