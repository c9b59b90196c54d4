"""The typed records of one flight of the active-inference agent.

This module owns the small dataclasses the online loop
(:func:`~gdbn.inference.agent.loop.step`) reads and writes, each one
responsibility of the old flight object: the checked :class:`Settings`, the
read-only :class:`Mission` (what the UAV may know before it flies), the
:class:`Belief` (Dictionary 3's detector, the jammer localiser and what the
jammed samples taught, docs/design.md "Active sensing"), the
:class:`PlanState` (eq. 17: visited targets, plan, goal), the
:class:`LegState` (the path of the current leg being executed), the stall
:class:`Watchdog`, the :class:`FlightLog` of outputs, and the
:class:`Observation` / :class:`StepInfo` that go in and out of one step.

The belief holds Pyro particle systems that are too large to copy at every
1 m step: :func:`~gdbn.inference.agent.loop.step` updates the records in
place and returns the same :class:`AgentState`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gdbn.datasets.env import PointChannel
from gdbn.datasets.scenario import Scenario
from gdbn.datasets.world_check import trained_world
from gdbn.inference.localisation import JammerLocaliser

__all__ = [
    "AgentState", "Belief", "FlightLog", "LegState", "Mission", "Observation", "PlanState",
    "Settings", "StepInfo", "Watchdog",
]


@dataclass(frozen=True)
class Settings:
    """The checked settings one flight reads (sequences as tuples).

    See :class:`~gdbn.inference.agent.ActiveInferenceAgent` for their meaning.
    """

    world_model: Any
    n_particles: int
    n_plan_samples: int
    plan_rounds: int
    scales: tuple[float, ...]
    replan_every: int
    violation_cost_m: float
    switch_margin_m: float
    rescue_after_steps: int
    rescue_exposure_m: float
    exit_m: float | None
    skim_quantiles: tuple[float, ...]
    inside_mass_min: float | None
    epistemic_weight: float
    probe_angle_deg: float
    seed: int


@dataclass(frozen=True)
class Mission:
    """What the UAV knows before it flies: the jammer-free scenario and the fitted dictionaries.

    Attributes
    ----------
    known : Scenario
        The mission information with the jammer list removed.
    plan_dict, motion, signal : object
        Dictionaries 1-3 of the fitted world model.
    point : PointChannel
        The jammer-free channel: the nominal SINR of every position.
    home : ndarray of shape (2,)
        Start (and return) point, metres.
    targets : ndarray of shape (N, 2)
        Target positions, metres.
    step_m, altitude_m, metres_per_watt : float
        Metres per step, flight altitude, and the price of one watt of
        interference in metres of flight (lambda_I / lambda_d).
    jammer_prior : JammerPrior or None
        The jammer prior of the world the model was trained in (its speeds and
        switching tell the localiser whether jammers move or switch on; the
        paper's world: fixed, always on). None: the paper's.
    """

    known: Scenario
    plan_dict: Any
    motion: Any
    signal: Any
    point: PointChannel
    home: np.ndarray
    targets: np.ndarray
    step_m: float
    altitude_m: float
    metres_per_watt: float
    jammer_prior: Any = None

    @classmethod
    def from_world(
        cls, world_model: Any, known: Scenario, start_xy: Any, targets_xy: Any
    ) -> Mission:
        """Build the mission of ``known`` flown with ``world_model``'s dictionaries."""
        return cls(
            known=known, plan_dict=world_model.plan, motion=world_model.motion,
            signal=world_model.signal, point=PointChannel(known),
            home=np.asarray(start_xy, dtype=np.float64),
            targets=np.asarray(targets_xy, dtype=np.float64),
            step_m=float(known.uav.step_m), altitude_m=float(known.uav.altitude_m),
            metres_per_watt=known.objective.lambda_interference
            / max(known.objective.lambda_distance, 1e-12),
            jammer_prior=_trained_jammer_prior(world_model),
        )


@dataclass
class Belief:
    """What the UAV believes about the jammers (Dictionary 3 and eqs. 18-20).

    Attributes
    ----------
    detector : object
        Dictionary 3's streaming detector (eq. 18).
    localiser : JammerLocaliser
        The particle systems of the jammers (eqs. 19-20).
    position : ndarray of shape (2,)
        The UAV's position at the latest observation.
    step : int
        The latest observation's time step.
    jammed_now : bool
        The latest SINR is below the nominal by the jamming threshold.
    jammed_run : int
        Consecutive jammed steps up to now.
    last_clear : ndarray of shape (2,) or None
        The last position observed clear.
    contacts : list of ndarray of shape (2,)
        The first jammed position of every jammed run.
    unexplained : list of ndarray of shape (2,)
        Jammed positions the posterior missed (``inside_mass_min``).
    checked_step : int
        The step whose jammed sample was last checked against the posterior.
    version : int
        Count of posterior changes (spawn, update, merge, flush).
    """

    detector: Any
    localiser: JammerLocaliser
    position: np.ndarray
    step: int = 0
    jammed_now: bool = False
    jammed_run: int = 0
    last_clear: np.ndarray | None = None
    contacts: list[np.ndarray] = field(default_factory=list)
    unexplained: list[np.ndarray] = field(default_factory=list)
    checked_step: int = -1
    version: int = 0

    @classmethod
    def prior(cls, mission: Mission, settings: Settings, position: np.ndarray) -> Belief:
        """Return the belief before any observation: a fresh detector and localiser.

        The localiser's radius and power priors are the jamming tokens of
        Dictionary 2 (defaults when it has none); whether jammers move or
        switch on comes from the trained world's jammer prior.
        """
        tokens = [t for t in mission.motion.tokens if t[0] > 0]
        radii = sorted({float(r) for r, _ in tokens}) or [50.0]
        powers = sorted({float(p) for _, p in tokens}) or [0.2, 0.5, 1.0]
        detector = mission.signal.detector()
        localiser = JammerLocaliser(
            mission.known, n_particles=settings.n_particles, radius_prior_m=radii,
            power_prior_w=powers, seed=settings.seed, **_dynamics(mission.jammer_prior),
        )
        return cls(detector=detector, localiser=localiser,
                   position=np.asarray(position, dtype=np.float64))


def _trained_jammer_prior(world_model: Any) -> Any:
    """Return the jammer prior of ``world_model``'s training world (docs/design.md, "Worlds")."""
    recorded = (getattr(world_model, "training_", None) or {}).get("dataset_config", {})
    return trained_world(recorded.get("world")).jammers


def _dynamics(prior: Any) -> dict[str, Any]:
    """Localiser keywords for moving / switching jammers (none for fixed, always-on ones)."""
    if prior is None or not (prior.moving or prior.switching):
        return {}
    return {"speed_prior_mps": tuple(prior.speed_mps), "switching": bool(prior.switching)}


@dataclass
class PlanState:
    """Stage 1's state (eq. 17): what is visited, the order of the rest, the current goal.

    Attributes
    ----------
    live : list of int
        Targets live at the latest observation.
    visited, flown_order : list of int
        Targets visited so far (in visit order).
    plan : list of int
        Remaining target indices in order.
    goal : ndarray of shape (2,) or None
        The current leg's goal (a target, or home when the plan is empty).
    goal_target : int or None
        The target of the goal (None: home).
    planned_version : int
        The belief's version the current leg was planned on.
    """

    live: list[int] = field(default_factory=list)
    visited: list[int] = field(default_factory=list)
    flown_order: list[int] = field(default_factory=list)
    plan: list[int] = field(default_factory=list)
    goal: np.ndarray | None = None
    goal_target: int | None = None
    planned_version: int = 0


@dataclass
class LegState:
    """Stage 4's state: the path of the current leg and its execution by the attractor.

    Attributes
    ----------
    queue : list of ndarray of shape (2,)
        Attractor points still to fly to.
    active_path : ndarray of shape (k, 2) or None
        The evasive path being flown (None: straight at the goal).
    active_s : ndarray of shape (k,)
        Arc length at every vertex of the active path.
    active_done_m : float
        Arc length already handed to the attractor.
    active_goal : ndarray of shape (2,) or None
        The goal the active path was planned for.
    last_evasion_step : int
        Step at which the active path was chosen.
    heading : ndarray of shape (2,) or None
        Unit heading of the last action (None before the first).
    """

    queue: list[np.ndarray] = field(default_factory=list)
    active_path: np.ndarray | None = None
    active_s: np.ndarray = field(default_factory=lambda: np.zeros(1))
    active_done_m: float = 0.0
    active_goal: np.ndarray | None = None
    last_evasion_step: int = -(10**9)
    heading: np.ndarray | None = None


@dataclass
class Watchdog:
    """Stall counters of the current leg (progress towards its goal).

    Attributes
    ----------
    best_goal_dist : float
        Closest the UAV has come to the goal on this leg, metres.
    best_goal_step : int
        Step of that closest approach (or of the last fallback).
    fallback, fallback_tried : bool
        The least exposed path is being flown / has been tried on this leg.
    straight_only : bool
        The rest of the leg is flown straight.
    """

    best_goal_dist: float = math.inf
    best_goal_step: int = 0
    fallback: bool = False
    fallback_tried: bool = False
    straight_only: bool = False


@dataclass
class FlightLog:
    """What a flight reports beside the environment's record.

    Attributes
    ----------
    sinr_db : list of float or None
        Every SINR observation (None: dropped).
    abnormality : list of float
        A_t^sig of eq. 18 per observation (nan: dropped).
    detections : list of dict
        Detector onsets (``step``, ``position``).
    dropped, n_plans, candidates_scored, stalls : int
        Non-finite observations, plan selections, candidates scored (plans
        and legs), stall fallbacks.
    """

    sinr_db: list[float | None] = field(default_factory=list)
    abnormality: list[float] = field(default_factory=list)
    detections: list[dict] = field(default_factory=list)
    dropped: int = 0
    n_plans: int = 0
    candidates_scored: int = 0
    stalls: int = 0


@dataclass
class AgentState:
    """Everything one flight carries from step to step."""

    belief: Belief
    plan: PlanState = field(default_factory=PlanState)
    leg: LegState = field(default_factory=LegState)
    watchdog: Watchdog = field(default_factory=Watchdog)
    log: FlightLog = field(default_factory=FlightLog)
    started: bool = False


@dataclass(frozen=True)
class Observation:
    """One observation of the UAV: its own position, the measured SINR, the live targets.

    Attributes
    ----------
    position : ndarray of shape (2,)
        Metres.
    sinr_db : float
        Measured SINR (non-finite: a dropout).
    step : int
        Time step.
    live : tuple of int
        Targets live now.
    visited : tuple of int
        Targets visited so far, in visit order.
    done : bool
        The mission ended with this observation (terminated or truncated).
    """

    position: np.ndarray
    sinr_db: float
    step: int
    live: tuple[int, ...]
    visited: tuple[int, ...] = ()
    done: bool = False

    @classmethod
    def from_env(cls, obs: dict, info: dict | None = None, done: bool = False) -> Observation:
        """Read an :class:`~gdbn.datasets.env.UavJammingEnv` observation (and its step info)."""
        # read once per 1 m step: tolist() gives the Python ints the loop compares
        return cls(
            position=np.asarray(obs["position"], dtype=np.float64),
            sinr_db=float(np.asarray(obs["sinr_db"]).reshape(-1)[0]),
            step=int(np.asarray(obs["step"]).reshape(-1)[0]),
            live=tuple(np.flatnonzero(np.asarray(obs["live"]) > 0).tolist()),
            visited=tuple(info["visited"]) if info and "visited" in info else (),
            done=bool(done),
        )


@dataclass(frozen=True)
class StepInfo:
    """What one step did (for tests and diagnostics).

    Attributes
    ----------
    jammed : bool
        The observation was jammed.
    new_jammer : bool
        The localiser spawned a tracker on it.
    trigger : str or None
        Which planning trigger fired: ``"plan"`` (eq. 17 re-planned),
        ``"leg"`` (the leg's path re-chosen), ``"stall"`` or None.
    target : ndarray of shape (2,) or None
        The attractor point the action flies at (None: the mission ended).
    """

    jammed: bool
    new_jammer: bool
    trigger: str | None
    target: np.ndarray | None
