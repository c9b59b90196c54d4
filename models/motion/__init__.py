"""Dictionary 2: velocity words grouped into jammer-type tokens, executed by the attractor.

This package owns the paper's motion dictionary, :class:`MotionDictionary`
(a :class:`~gdbn.base.GDBN` subclass):
the velocity letters ``l^v = [v_x, v_y, v_z]`` (a growing-neural-gas
vocabulary over the demonstrated velocities, held by the GDBN component
:class:`MotionLetters`), the velocity words of the expert's evasive legs
grouped into tokens ``T_j`` by jammer type ``(r_j, p_j)`` with ``T_0`` for
nominal (straight) legs, the token latent ``j_i`` of eq. (13), and the
Kalman attractor of eq. (14) that executes a word. It also owns the geometry
that makes a word transferable (:meth:`MotionDictionary.candidate_paths`),
a cheap batched risk of candidate paths against jammer particles
(:func:`path_risk`) and the reader of the dataset's evasive legs
(:func:`evasive_legs`).

Frames. A leg runs from region ``A`` to region ``B``; its *leg frame* has its
origin at ``A``, ``x`` along ``B - A`` and ``y`` to the left (the dataset's
``jammer_dx_m`` / ``jammer_dy_m`` columns give the evaded jammer there). A
word is stored in the *jammer frame*: mirrored so that the path passes on
the jammer's ``+y`` side (``y`` flipped when the expert passed it on its
right), translated so that the jammer sits at the origin and divided by the
jamming radius: ``xi = (x - dx) / r``, ``eta = (s y - s dy) / r`` with ``s = +-1`` the
mirror. The disk is then the unit disk whatever the leg, the jammer position
or the radius, so "outside the disk" is a property of the word alone. The
jammer's lateral offset ``q = s dy / r`` (negative when the jammer sits on
the other side of the leg from the detour, the usual case) indexes the words.

Words. The evasive path of a single-jammer leg is monotone in ``xi`` (the
expert's tangent paths are), so a word is its height profile
``eta = w(xi)`` on a fixed grid ``xi in [-window, window]`` (extended beyond
the recorded leg along its end segments, which are tangents to the disk),
together with its letter sequence (the demonstrated velocities, quantised by
the vocabulary) for the generative model. Words transfer to a new leg and a
new jammer position by placing the profile at the jammer and joining it to
the leg's ends by tangents: the path is the upper envelope (string pulling)
of the leg's start, the profile points between the ends and the leg's end.
It lies on or above the profile everywhere, so a profile that clears the disk
gives a path that clears it, for any leg. Scaling the profile (``scales``)
grows the disk it clears: a safety margin against an uncertain jammer
position.

Only single-jammer legs make words (a profile around one jammer of a
multi-jammer leg is shaped by the others); :meth:`MotionDictionary.plan_leg`
handles several jammers by joining their words' profiles on one side, or by
splitting the leg between them.

Execution. :meth:`MotionDictionary.execute` flies a path through
:class:`~gdbn.kalman.AttractorKalman` (eq. 14) in closed loop: at every step
the attractor's target is the path's next waypoint (the point a lookahead
ahead of the filtered position's projection on the path) and the velocity
letter points at it, so quantisation and process noise do not accumulate
along the path. The Pyro model (:meth:`MotionDictionary.model`) is the
generative account of the demonstrations instead: it integrates the word's
quantised letters open loop, so its sampled positions drift from the word's
profile by the accumulated quantisation error (``process_cov_`` per step).

Layout. :mod:`~gdbn.models.motion.model` (the GDBN and its level methods),
:mod:`~gdbn.models.motion.letters` (the velocity-letter GDBN),
:mod:`~gdbn.models.motion.legs` (evasive legs and their words),
:mod:`~gdbn.models.motion.scan` (the fit's per-shard passes over the data),
:mod:`~gdbn.models.motion.fitting` (letters, words, tokens),
:mod:`~gdbn.models.motion.tokens` (the token tables),
:mod:`~gdbn.models.motion.candidates` (word transfer, candidate paths),
:mod:`~gdbn.models.motion.risk` (:func:`path_risk`),
:mod:`~gdbn.models.motion.execution` (the closed-loop attractor),
:mod:`~gdbn.models.motion.state` (state dicts) and
:mod:`~gdbn.models.motion.geometry` (shared plane geometry).

References
----------
Krayani et al., Section III-A (Dictionary 2, the token sets ``T_j``),
Section III-B (eq. 13, the token latent; eq. 14, the attractor), Section III-C
(eq. 21, choosing the word of the lowest expected signal abnormality);
equation numbers as in ``docs/design.md``, "Equation numbering".
"""

from __future__ import annotations

from gdbn.models.motion.candidates import CandidatePaths
from gdbn.models.motion.execution import Execution
from gdbn.models.motion.legs import EvasiveLeg, evasive_legs
from gdbn.models.motion.letters import MotionLetters
from gdbn.models.motion.model import MotionDictionary
from gdbn.models.motion.risk import PathRisk, merge_particle_cells, path_risk
from gdbn.models.motion.state import STATE_SCHEMA

__all__ = [
    "STATE_SCHEMA",
    "CandidatePaths",
    "EvasiveLeg",
    "Execution",
    "MotionDictionary",
    "MotionLetters",
    "PathRisk",
    "evasive_legs",
    "merge_particle_cells",
    "path_risk",
]
