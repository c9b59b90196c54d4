"""Jammer localisation: a Pyro model of the SINR near a jammer, and its online posterior.

This package owns the inference of jammer hypotheses
``theta_j = (q_j, r_j, p_j)`` (ground position, jamming radius, transmit power)
from the SINR the UAV measures (Section III-C, eqs. 19-20). The measurement
model is an explicit Pyro program (:class:`JammerModel`, sites ``radius_m``,
``power_w``, ``jammer_xy`` and the observed ``sinr_db``): prior over the
mission area and the jammer types learned in training, times the Gaussian dB
noise of the channel. Two inference engines share it:

- :class:`JammerLocaliser`, the online engine the agent flies with: one
  resample-move SMC particle system per detected jammer, started by
  importance sampling with a detection guide, updated on blocks of new
  observations, resampled and moved with Metropolis sweeps that leave the
  posterior invariant (checked by :func:`sbc`); a tracker whose particles
  all miss the data (a likelihood collapse) is regenerated from the
  constraint its jammed points and boundary contacts define. theta* of
  eq. (20) is the weighted medoid of the particles within
  ``theta_star_delta_nats`` of the least cumulative abnormality A^jam.
- :func:`importance_posterior`, for a user's own SINR trace: the model
  conditioned with ``pyro.condition`` and run with ``pyro.infer.Importance``
  (the detection guide as proposal), priors from a fitted bundle
  (:meth:`JammerModel.from_world`).

Files by responsibility: ``priors`` (type and position priors), ``likelihood``
(predicted SINR, hot-path terms), ``model`` (the Pyro program), ``guide``
(detection-time proposal), ``particles`` (resampling, theta*, storage),
``smc`` (tracker updates), ``regenerate`` (collapse test and constraint
sampler), ``localiser`` (the online API), ``posterior`` (Importance on a
user's trace), ``sbc`` (simulation and calibration), ``dynamics`` (moving
and switching jammer likelihoods, velocity prior, type report),
``tracking`` (the localiser's opt-in motion and switch-on state),
``motion_constraint`` (joint position-velocity draws from a moving
jammer's contacts), ``trace_proposal`` (a physical-world tracker's start
from the whole SINR trace) and ``physical`` (spawning, retargeting,
reseeding and pruning trackers under physical jamming).

Examples
--------
>>> import numpy as np
>>> from gdbn.datasets.expert import resample_polyline
>>> from gdbn.datasets.scenario import parse_scenario
>>> from gdbn.inference.localisation import JammerLocaliser, simulate_sinr
>>> sc = parse_scenario({"schema": 1, "targets": [{"position": [100.0, 100.0]}],
...     "jammers": [{"position": [500.3, 520.6], "power_w": 0.5, "radius_m": 50.0}]})
>>> # two crossing passes: one straight pass leaves the centre's mirror image
>>> # across the path as likely as the centre itself
>>> corners = [[380.0, 500.0], [640.0, 500.0], [640.0, 640.0], [520.0, 640.0], [520.0, 380.0]]
>>> xy = resample_polyline(np.array(corners), 1.0)
>>> z = simulate_sinr(sc, xy, np.random.default_rng(0))
>>> loc = JammerLocaliser(sc, 500, seed=0)
>>> for t in range(len(xy)):
...     _ = loc.observe(xy[t], z[t], t)
>>> est = loc.estimates(flush=True)[0]
>>> bool(np.hypot(*np.subtract(est["position"], [500.3, 520.6])) < 10.0)
True

References
----------
Eqs. (3), (4), (6) for the measurement model; eq. (19) for the cumulative
abnormality A^jam and eq. (20) for theta*; numbered as in docs/design.md,
"Equation numbering". The model-first design: docs/design.md, "The model is
the engine".
"""

# Private names (``as`` re-exports) that tests and older code imported from the
# single module keep importing from here.
from gdbn.inference.localisation._common import DTYPE, LocalisationError
from gdbn.inference.localisation.guide import _DetectionGuide as _DetectionGuide
from gdbn.inference.localisation.guide import _EntryProposal as _EntryProposal
from gdbn.inference.localisation.likelihood import predicted_sinr_db
from gdbn.inference.localisation.localiser import JammerLocaliser
from gdbn.inference.localisation.model import JammerModel
from gdbn.inference.localisation.model import _no_jammers as _no_jammers
from gdbn.inference.localisation.particles import _near_optimal_medoid as _near_optimal_medoid
from gdbn.inference.localisation.particles import systematic_resample
from gdbn.inference.localisation.posterior import (
    ImportancePosterior,
    detection_guide,
    importance_posterior,
)
from gdbn.inference.localisation.priors import DiscreteValues, priors_from_world
from gdbn.inference.localisation.sbc import sbc, simulate_sinr

__all__ = [
    "DTYPE",
    "DiscreteValues",
    "ImportancePosterior",
    "JammerLocaliser",
    "JammerModel",
    "LocalisationError",
    "detection_guide",
    "importance_posterior",
    "predicted_sinr_db",
    "priors_from_world",
    "sbc",
    "simulate_sinr",
    "systematic_resample",
]
