"""Epistemic value of candidate paths: the expected information gain of expected free energy.

This module owns the information half of the agent's expected free energy
(docs/design.md, "Active sensing"): a candidate path is
scored by its risk (eq. 21, :mod:`gdbn.inference.agent.pricing`) minus
``epistemic_weight`` times the expected information it brings about each
jammer posterior, and the information-seeking words offered beside the
motion dictionary's (boundary skims just outside the estimated disk, touches
aimed at an angle along the boundary from the first contact).

Under the gated model the observation of a step is deterministic given a
particle: jammed iff the step is inside the particle's disk. The mutual
information between a path's jammed/clear pattern and the particle index,
``I = H(pattern) - E_i H(pattern | i)``, is then the entropy of the pattern
distribution under the particle weights. The pattern is read closed loop, as
the pricing flies it: the state at the start (inside or clear) and the step
at which it first changes (an entry is detected at once and the UAV turns
out, so what follows is not flown as planned); a path that never changes
state says the same for every particle it keeps clear of.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

from gdbn.inference.agent.geometry import _arc_path, _pad
from gdbn.inference.agent.pricing import _inside_window
from gdbn.inference.agent.state import Mission, Settings
from gdbn.models.motion import merge_particle_cells

__all__ = [
    "expected_information_gain", "first_contact", "information", "probe_paths", "probes",
]


def expected_information_gain(
    paths: np.ndarray, xy: np.ndarray, w: np.ndarray, radius: np.ndarray, step_m: float,
) -> np.ndarray:
    """Return the mutual information (nats) between each path's pattern and one jammer's particle.

    Parameters
    ----------
    paths : ndarray of shape (n, P, 2)
        Candidate paths resampled to ``P`` points (metres).
    xy, w, radius : ndarray of shape (M, 2), (M,), (M,)
        Posterior particles of one jammer: centres, weights (any positive
        scale), disk radii.
    step_m : float
        Metres per observation: the first change of state is located to the
        step, so paths resampled differently are compared at the same
        resolution.

    Returns
    -------
    ndarray of shape (n,)
        ``H(pattern)`` under the weights, in nats; 0 for a path whose pattern
        every particle predicts alike.
    """
    paths = np.asarray(paths, dtype=np.float64)
    if paths.ndim != 3 or paths.shape[-1] != 2:
        raise ValueError(f"paths: expected shape (n, P, 2); got {paths.shape}")
    if not step_m > 0:
        raise ValueError(f"step_m: expected a positive step length; got {step_m!r}")
    n = paths.shape[0]
    out = np.zeros(n)
    w = np.asarray(w, dtype=np.float64)
    # particles of equal radius in one 2 m cell merge (as the pricing does):
    # their patterns differ by at most a step
    C, W, R = merge_particle_cells(np.asarray(xy, np.float64), w / w.sum(),
                                   np.asarray(radius, np.float64), 2.0)
    mid = 0.5 * (paths[:, 1:] + paths[:, :-1])
    seg = np.hypot(*np.diff(paths, axis=1).transpose(2, 0, 1))
    window = _inside_window(mid, seg, C, R)
    if window is None:
        return out
    hit, ks, k_lo, _, inside, _ = window
    inside = inside.numpy()  # (h, width, M)
    # the state at the start is the window's first midpoint for a window
    # starting at the path's start, else clear (no disk reaches the start)
    start = np.where((k_lo == 0)[:, None], inside[:, 0, :], False)  # (h, M)
    change = inside != start[:, None, :]
    has = change.any(1)
    first = change.argmax(1)  # (h, M) window index of the first change
    s_mid = np.cumsum(seg, axis=1) - 0.5 * seg
    s_first = np.take_along_axis(s_mid[hit], np.take_along_axis(ks, first, 1), 1)
    n_cat = int(math.ceil(float(s_mid.max()) / step_m)) + 2
    cat = np.where(has, np.floor(s_first / step_m).astype(np.int64), n_cat - 1)
    key = (np.arange(len(hit))[:, None] * 2 + start) * n_cat + cat  # (h, M)
    # the mass of every pattern, binned by its key directly (a dense bincount
    # over h * 2 * n_cat bins: cheaper than sorting the keys; each bin sums
    # its particles in the same order, so the entropy is the same to the bit)
    p = np.bincount(key.reshape(-1), np.broadcast_to(W, key.shape).reshape(-1),
                    minlength=len(hit) * 2 * n_cat)
    seen = np.flatnonzero(p > 0)
    terms = -p[seen] * np.log(p[seen])
    out[hit] = np.bincount(seen // (2 * n_cat), terms, minlength=len(hit))
    return out


def probe_paths(
    pos: np.ndarray, goal: np.ndarray, centre: np.ndarray, radius_m: float,
    contact: np.ndarray | None, angle_deg: float, margin_m: float, depth_m: float,
) -> list[np.ndarray]:
    """Return the information-seeking paths of one jammer estimate.

    Parameters
    ----------
    pos, goal : ndarray of shape (2,)
        Where the UAV is and the leg's goal.
    centre : ndarray of shape (2,)
        The estimated centre (theta*).
    radius_m : float
        The estimated radius.
    contact : ndarray of shape (2,) or None
        The first boundary contact with this jammer (None: no touch probes).
    angle_deg : float
        Angle, seen from ``centre``, between the first contact and the aimed
        touch (both ways round).
    margin_m, depth_m : float
        How far outside the disk a skim passes, and how deep inside it a
        touch reaches.

    Returns
    -------
    list of ndarray of shape (k, 2)
        Skims (tangent, arc at ``radius_m + margin_m``, tangent) on both
        sides, and touches ``pos -> aim -> goal`` with ``aim`` at
        ``radius_m - depth_m`` from ``centre``, ``angle_deg`` either way
        from the contact.
    """
    out = []
    for side in (1.0, -1.0):
        arc = _arc_path(pos, goal, centre, radius_m + margin_m, side)
        if arc is not None:
            out.append(arc)
    if contact is not None and angle_deg > 0:
        v = contact - centre
        a0 = math.atan2(v[1], v[0])
        for sign in (1.0, -1.0):
            a = a0 + sign * math.radians(angle_deg)
            aim = centre + (radius_m - depth_m) * np.array([math.cos(a), math.sin(a)])
            if float(np.hypot(*(aim - pos))) > 1e-6:
                out.append(np.stack([pos, aim, goal]))
    return out


def first_contact(
    contacts: list[np.ndarray], centre: np.ndarray, radius_m: float
) -> np.ndarray | None:
    """Return the first jammed-run start near the boundary of the disk, shape (2,) (None: none)."""
    for p in contacts:
        if abs(float(np.hypot(*(p - centre))) - radius_m) <= 0.5 * radius_m:
            return p
    return None


def probes(
    pos: np.ndarray, goal: np.ndarray, threats: list[tuple[int, dict]],
    contacts: list[np.ndarray], mission: Mission, settings: Settings,
) -> list[np.ndarray]:
    """Return every threat's skims and aimed touches (:func:`probe_paths`), inside the area.

    ``contacts`` are the first jammed positions of every jammed run (the
    belief's); a touch is aimed from the first one near each disk's boundary.
    """
    area = np.asarray(mission.known.area_m, dtype=np.float64)
    out = []
    for _, est in threats:
        c = np.asarray(est["position"], dtype=np.float64)
        r = float(est["radius_m"])
        # one step outside / inside: the nearest observation that tells
        for path in probe_paths(pos, goal, c, r, first_contact(contacts, c, r),
                                settings.probe_angle_deg, mission.step_m, mission.step_m):
            out.append(np.clip(path, 0.0, area))  # held inside the area, as the env holds it
    return out


def information(
    candidates: list[np.ndarray], threats: list[tuple[int, dict]], localiser: Any, step_m: float,
    padded: torch.Tensor | None = None,
) -> np.ndarray:
    """Return the expected information gain (nats) of every candidate, summed over threats, (n,).

    ``padded`` is ``_pad(candidates)`` when the pricing already computed it.
    """
    padded = (_pad(candidates) if padded is None else padded).numpy()
    gain = np.zeros(len(candidates))
    for k, _ in threats:
        parts, logw = localiser.posterior(k)
        gain += expected_information_gain(
            padded, parts["jammer_xy"].numpy(), torch.softmax(logw, 0).numpy(),
            parts["radius_m"].numpy(), step_m,
        )
    return gain
