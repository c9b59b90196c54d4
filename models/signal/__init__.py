"""Dictionary 3: signal letters, the jammer indicator and the streaming jamming detector.

This package owns the paper's third dictionary. The generalized signal state
is ``gamma_t = [Gamma_t, dGamma_t]`` (measured SINR in dB and its per-step
difference, ``dGamma_0 = 0`` as in the dataset's ``dsinr_db`` column), or,
under the "nominal" reference (physical jamming), the same of
``Delta_t = Gamma_t - Gamma_nominal(x_t)``. Its
modules, by responsibility:

* :mod:`~gdbn.models.signal.features` - ``gamma_t`` and the step kinds
  ``(J_{t-1}, J_t)``: nominal, entry, jammed, exit;
* :mod:`~gdbn.models.signal.letters` - :class:`SignalGDBN`, the GDBN over
  the union vocabulary ``Upsilon_0 u Upsilon_1`` (one growing neural gas per
  kind) with the letter table ``P(J_t | J_{t-1}) P_{J_t}(S_t | S_{t-1})``;
* :mod:`~gdbn.models.signal.model` - :class:`SignalJammerGDBN`, the Pyro
  model ``J_t -> letter_t -> x_t -> z_t`` of Fig. 4(c) written through the
  base GDBN's level hooks;
* :mod:`~gdbn.models.signal.filtering` - the exact forward filter of the
  letter level (the model with its continuous level collapsed), ``A_t^sig``
  of eq. (18) and the persistence rule;
* :mod:`~gdbn.models.signal.detector` - :class:`SignalDetector`, the online
  detector;
* :mod:`~gdbn.models.signal.calibration` - :func:`calibrate_threshold`;
* :mod:`~gdbn.models.signal.dictionary` - :class:`SignalDictionary`, the
  fitted estimator (a GDBN with the jammer level);
* :mod:`~gdbn.models.signal.streaming` - its fit's per-shard passes (a
  bottom-k vocabulary sample, sufficient statistics) and their merges;
* :mod:`~gdbn.models.signal.state` - what its state dict holds beside the
  letter level;
* :mod:`~gdbn.models.signal.reference` - what the letters are measured
  against: the raw SINR or its deviation from the nominal (jammer-free)
  SINR at the UAV's position, chosen by world;
* :mod:`~gdbn.models.signal.evaluation` - detection metrics.

References
----------
Krayani et al., Section III-A (Dictionary 3, ``Upsilon_0``, ``Upsilon_1``),
Section III-B and Fig. 4(c) (the GDBN), eq. (18) (``A_t^sig``; numbered as in
``docs/design.md``, "Equation numbering").
"""

from gdbn.models.signal.calibration import calibrate_threshold
from gdbn.models.signal.detector import SignalDetector
from gdbn.models.signal.dictionary import SignalDictionary
from gdbn.models.signal.features import KIND_NAMES, signal_features, transition_kinds
from gdbn.models.signal.filtering import DetectionBlock, DetectionInfo
from gdbn.models.signal.letters import SignalGDBN
from gdbn.models.signal.model import SignalJammerGDBN

__all__ = [
    "KIND_NAMES",
    "DetectionBlock",
    "DetectionInfo",
    "SignalDetector",
    "SignalDictionary",
    "SignalGDBN",
    "SignalJammerGDBN",
    "calibrate_threshold",
    "signal_features",
    "transition_kinds",
]
