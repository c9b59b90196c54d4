"""The online Bayesian active inference agent (Section III-C), by responsibility.

This package owns the agent that flies a mission with only a fitted world
model, the mission information and its own SINR observations:

- :mod:`~gdbn.inference.agent.estimator` - :class:`ActiveInferenceAgent`, the
  scikit-learn estimator whose :meth:`~ActiveInferenceAgent.fly` returns a
  run record;
- :mod:`~gdbn.inference.agent.loop` - the online loop,
  ``step(state, observation) -> (state, action, info)``: detect, localise,
  plan (on its triggers), move;
- :mod:`~gdbn.inference.agent.state` - the typed records of a flight
  (settings, mission, belief, plan, leg, watchdog, log);
- :mod:`~gdbn.inference.agent.belief` - detect (eq. 18) and localise
  (eqs. 19-20);
- :mod:`~gdbn.inference.agent.planning` - the region order (eq. 17);
- :mod:`~gdbn.inference.agent.legs` - move: the leg's candidate paths and
  their execution (eq. 14);
- :mod:`~gdbn.inference.agent.pricing` - the risk of a path (eq. 21);
- :mod:`~gdbn.inference.agent.physical` - that risk under physical jamming
  (felt interference and metres below Gamma_min under joint posterior
  samples);
- :mod:`~gdbn.inference.agent.information` - its expected information
  (expected free energy, docs/design.md "Active sensing");
- :mod:`~gdbn.inference.agent.geometry` - polyline helpers.
"""

from gdbn.inference.agent.estimator import ActiveInferenceAgent
from gdbn.inference.agent.information import expected_information_gain, probe_paths
from gdbn.inference.agent.loop import step
from gdbn.inference.agent.state import (
    AgentState,
    Belief,
    FlightLog,
    LegState,
    Mission,
    Observation,
    PlanState,
    Settings,
    StepInfo,
    Watchdog,
)

__all__ = [
    "ActiveInferenceAgent", "AgentState", "Belief", "FlightLog", "LegState", "Mission",
    "Observation", "PlanState", "Settings", "StepInfo", "Watchdog", "expected_information_gain",
    "probe_paths", "step",
]
