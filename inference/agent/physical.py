"""Pricing candidate paths under physical jamming: objective (5) and the Gamma_min floor.

Under physical jamming (``jamming = "physical"``) every jammer interferes
everywhere and the SINR floor (5d) fails only in a region around each
jammer whose shape depends on all of them and on the CBS: no disk. This
module owns :func:`score_physical`, the price the active-inference agent
puts on a candidate path there: its length plus ``lambda_2 / lambda_1``
times the expected interference the SINR feels along it (summed per step,
objective (5)), plus ``violation_cost_m`` per expected metre where the SINR
would fall below Gamma_min, both under the localiser's posteriors of every
tracked jammer (joint samples: the m-th resampled particle of every
tracker), evaluated through :mod:`gdbn.datasets.physics`.

References
----------
Eqs. (3), (4), (5) and (5d), numbered as in docs/design.md, "Equation
numbering"; docs/design.md, "Physical jamming: localisation and motion".
"""

from __future__ import annotations

import numpy as np
import torch

from gdbn.datasets import physics
from gdbn.datasets.channel import Channel
from gdbn.inference.agent.geometry import _polyline_length
from gdbn.inference.agent.state import Belief, Mission, Settings
from gdbn.inference.localisation.particles import systematic_resample

__all__ = ["joint_samples", "score_physical"]

N_JOINT = 64  # joint posterior samples a path is priced under
SPACING_M = 5.0  # pricing resolution along a path (the field is smooth on this scale)
MAX_POINTS = 400  # at most this many points per path


def joint_samples(belief: Belief, n: int = N_JOINT, seed: int = 0) -> tuple[torch.Tensor, ...]:
    """Return ``n`` joint samples of every tracked jammer: positions (n, J, 2), powers (n, J).

    Each tracker's weighted particles are resampled systematically to ``n``
    (seeded, so a plan is reproducible); sample m holds the m-th draw of
    every tracker (their posteriors are held independently). J = 0 gives
    empty tensors.
    """
    loc = belief.localiser
    g = torch.Generator().manual_seed(seed)
    xy, power = [], []
    for est in loc.estimates():
        parts, logw = loc.posterior(int(est["tracker"]))
        idx = systematic_resample(logw, g, n_out=n)
        xy.append(parts["jammer_xy"][idx])
        power.append(parts["power_w"][idx])
    if not xy:
        return torch.zeros((n, 0, 2), dtype=torch.float64), torch.zeros((n, 0),
                                                                       dtype=torch.float64)
    return torch.stack(xy, 1), torch.stack(power, 1)


def _resample(path: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return the midpoints (K, 2) and lengths (K,) of a path cut into ~SPACING_M pieces."""
    seg = np.hypot(*np.diff(path, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    k = int(np.clip(np.ceil(s[-1] / SPACING_M), 1, MAX_POINTS))
    t = np.linspace(0.0, s[-1], k + 1)
    pts = np.stack([np.interp(t, s, path[:, 0]), np.interp(t, s, path[:, 1])], -1)
    return 0.5 * (pts[1:] + pts[:-1]), np.diff(t)


def score_physical(
    candidates: list[np.ndarray], belief: Belief, mission: Mission, settings: Settings
) -> tuple[np.ndarray, np.ndarray]:
    """Return the expected cost (m) and expected metres below Gamma_min of every candidate.

    ``cost = L + (lambda_2 / lambda_1) E[sum_t I_t] + violation_cost_m E[metres below]``
    with ``I_t`` the interference every jammer adds at step t (eq. 3 summed,
    what the SINR of eq. 4 feels) and "below" the points where the SINR of
    eq. 4 falls under ``sinr_min_db``, both expectations over
    :func:`joint_samples` of the posteriors.

    Parameters
    ----------
    candidates : list of ndarray of shape (k_i, 2)
    belief, mission, settings
        The flight's belief (its posteriors), mission and settings.

    Returns
    -------
    cost, below_m : ndarray of shape (n,)
    """
    xy, power = joint_samples(belief)
    pieces = [_resample(np.asarray(c, dtype=np.float64)) for c in candidates]
    mids = torch.from_numpy(np.concatenate([m for m, _ in pieces]))  # (K_all, 2)
    lengths = torch.from_numpy(np.concatenate([w for _, w in pieces]))
    owner = np.repeat(np.arange(len(candidates)), [len(w) for _, w in pieces])
    channel = Channel(mission.known)
    signal = channel.signal_w(mids)  # (K_all,)
    d2 = ((mids[None, :, None, :] - xy[:, None, :, :]) ** 2).sum(-1)  # (n, K_all, J)
    inter = physics.interference_w_sq(power[:, None, :], d2 + mission.altitude_m**2,
                                      channel.exponent).sum(-1)  # (n, K_all)
    sinr = physics.sinr_db(signal, inter, channel.noise_w)
    below = physics.sinr_floor_violated(sinr, mission.known.channel.sinr_min_db)
    felt_w = (inter.mean(0) * lengths / mission.step_m).numpy()
    below_m = (below.to(torch.float64).mean(0) * lengths).numpy()
    felt = np.bincount(owner, felt_w, minlength=len(candidates))
    below_path = np.bincount(owner, below_m, minlength=len(candidates))
    path_m = np.array([_polyline_length(c) for c in candidates])
    cost = path_m + mission.metres_per_watt * felt + settings.violation_cost_m * below_path
    return cost, below_path
