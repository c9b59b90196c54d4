"""Stages 2 and 3 of the agent's loop: detect (eq. 18) and localise (eqs. 19-20).

This module owns how one observation updates the agent's
:class:`~gdbn.inference.agent.state.Belief`: :func:`detect` runs
Dictionary 3's streaming detector on the SINR and decides whether the UAV is
jammed against the nominal SINR it knows (mission information), and
:func:`localise` feeds the sample to the jammer localiser's particle systems
(docs/design.md, "The MJPF and its abnormalities"). It also reads the
flight's outputs from the belief: theta* of every tracked jammer and the
posterior dump of the run record.
"""

from __future__ import annotations

import math

import numpy as np

from gdbn.datasets.physics import linear_to_db, sinr_floor_violated
from gdbn.inference.agent.state import Belief, FlightLog, Mission, Observation

__all__ = ["detect", "jammer_estimates", "localise", "nominal_db", "posterior_dump"]


def nominal_db(mission: Mission, pos: np.ndarray) -> float:
    """Return the jammer-free SINR (dB) at ground position ``pos`` of shape (2,)."""
    signal = mission.point.signal_w(float(pos[0]), float(pos[1]))
    return linear_to_db(signal / mission.point.noise_w)


def detect(belief: Belief, log: FlightLog, obs: Observation, mission: Mission) -> bool:
    """Run the detector on one observation and update the jammed state; False on a dropout.

    A non-finite SINR is counted as dropped and skipped by both the detector
    and the localiser.
    """
    belief.position, belief.step = obs.position, obs.step
    z, pos = obs.sinr_db, obs.position
    if not math.isfinite(z):
        log.dropped += 1
        log.sinr_db.append(None)
        log.abnormality.append(math.nan)
        return False
    log.sinr_db.append(z)
    # the UAV knows the nominal SINR of every position (mission information)
    nominal = float(nominal_db(mission, pos))
    if belief.localiser.model.gated:
        belief.jammed_now = z < nominal - belief.localiser.jam_threshold_db
    else:
        # physical jamming: every step lies far below nominal; what the UAV must
        # leave is the region where constraint (5d) fails (docs/design.md)
        belief.jammed_now = bool(sinr_floor_violated(z, mission.known.channel.sinr_min_db))
    belief.jammed_run = belief.jammed_run + 1 if belief.jammed_now else 0
    if belief.jammed_run == 1:
        belief.contacts.append(pos.copy())
    if not belief.jammed_now:
        belief.last_clear = pos.copy()
    # a detector trained on the deviation from the nominal SINR (physical worlds,
    # docs/design.md "Worlds") reads it; a raw-SINR detector ignores the argument
    info = belief.detector.step(z, nominal)
    log.abnormality.append(float(info.abnormality))
    if info.onset:
        log.detections.append({"step": obs.step, "position": [float(pos[0]), float(pos[1])]})
    return True


def localise(belief: Belief, obs: Observation, heading: np.ndarray | None) -> bool:
    """Feed one (finite) observation to the localiser; True when it spawned a tracker."""
    events = belief.localiser.observe(obs.position, obs.sinr_db, obs.step, heading=heading)
    new = False
    for e in events:
        if e["event"] == "spawn":
            new = True
        if e["event"] in ("spawn", "update", "merge"):
            belief.version += 1
    return new


def jammer_estimates(belief: Belief) -> list[dict]:
    """Return theta* of every tracked jammer, flushing the localiser first.

    Returns
    -------
    list of dict
        ``position`` (x, y), ``radius_m``, ``power_w`` and ``position_cov``
        (2 x 2 tuples) per tracker, as plain floats.
    """
    out = []
    for e in belief.localiser.estimates(flush=True):
        cov = np.asarray(e["position_cov"], dtype=np.float64)
        out.append(
            {
                "position": (float(e["position"][0]), float(e["position"][1])),
                "radius_m": float(e["radius_m"]),
                "power_w": float(e["power_w"]),
                "position_cov": tuple(tuple(float(v) for v in row) for row in cov),
            }
        )
    return out


def posterior_dump(belief: Belief) -> dict:
    """Return every tracker's particles, log-weights and update history (run record ``extra``)."""
    loc = belief.localiser
    trackers = []
    for e in loc.estimates():
        k = int(e["tracker"])
        parts, logw = loc.posterior(k)
        trackers.append(
            {
                "tracker": k,
                "xy": parts["jammer_xy"].tolist(),
                "radius_m": parts["radius_m"].tolist(),
                "power_w": parts["power_w"].tolist(),
                "log_weights": logw.tolist(),
                "history": [
                    {
                        "step": int(h["step"]),
                        "mean": [float(v) for v in np.asarray(h["mean"]).reshape(-1)],
                        "ess": float(h["ess"]),
                    }
                    for h in loc.history
                    if int(h["tracker"]) == k
                ],
            }
        )
    return {"trackers": trackers, "n_skipped": int(loc.n_skipped_)}
