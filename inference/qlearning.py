"""Tabular Q-learning baseline: a reactive agent trained per mission.

This module owns the paper's Q-learning baseline (Section IV, Figs. 5-6): an
agent that knows the mission (target positions, the start, the objective's
weights) but not the jammers, and learns where jamming hurts only from the
rewards and SINR observations of a :class:`~gdbn.datasets.env.UavJammingEnv`
that it flies episode after episode. Everything it sees passes through
``env.reset`` / ``env.step`` (``position``, ``sinr_db``, ``live`` and the
reward); it never reads the info dict, ``scenario.jammers``, the channel or the
jammed history (a test trains it through a wrapper that hides all of these and
gets the same Q-table).

Where it trains (``training``):

- ``"prior"`` (default): every training episode flies a simulated copy of the
  mission whose jammers are freshly drawn from the scenario generator's prior
  (:func:`~gdbn.datasets.generator.sample_jammers`: on the legs of the
  jammer-free tour, as in the world model's training data). The final flight
  meets the mission's real jammers for the first time. This is the
  active-inference agent's information: both learned offline from worlds
  like this one and fly the mission once. It is also the paper's point about
  model-free RL: a tabular policy does not carry over to jammers it has not
  met.
- ``"in_situ"``: every training episode is a flight of the real mission among
  its real jammers, so after ``episodes`` rehearsals the final greedy flight
  knows where they are. Since the jammers are unknown there is no simulator of
  them: the training flights' interference is real and is reported with it.

Design (every choice is a constructor argument; defaults in
:data:`DEFAULT_HYPERPARAMS`):

- **Target order.** A fixed rule, not learned: the next target is the nearest
  (Euclidean) live unvisited target to the target just visited (to the start
  at first, to the UAV after a target vanished or while it heads home), kept
  until it is visited or vanishes; when none remain, the start. With the
  default scenarios (all targets live from step 0) this is the
  nearest-neighbour tour, which is longer than the expert's 2-opt tour.
- **State.** ``(cell_x, cell_y, next_target, sinr_level)``: the UAV's absolute
  position on a grid of ``cell_m`` squares, the index of the next target
  (``N`` for the start), and the measured SINR bucketed by ``sinr_edges_db``
  (offsets from the scenario's Gamma_min of (5d); default three levels:
  below Gamma_min, up to 10 dB above it, higher). The Q-table is a dense
  array of shape ``(n_cells_x, n_cells_y, N + 1, n_sinr_levels, n_headings)``.
- **Actions and macro-steps.** ``n_headings`` compass headings (the same
  vectors as :class:`~gdbn.datasets.env.DiscreteHeadingWrapper`). One decision
  flies ``action_repeat`` real 1 m env steps along the heading and ends early
  when the next target is visited. Within ``capture_m`` of the next target the
  UAV flies straight at it and lands exactly (the env's short-move rule), so a
  compass-heading path always lands on the target; this final approach is part
  of the same decision. If the UAV is home but the mission is not over
  (targets still to appear), it holds position for one macro-step.
- **Reward.** The env's reward (minus objective (5)'s per-step terms), summed over the
  macro-step and divided by ``lambda_distance * action_repeat * step_m`` (a
  free macro-step costs 1; a macro-step in a 1 W jammer's disk about 26),
  with one addition: a step that moves less than ``step_m`` (a hold, the
  last short move of a landing, a push against the area's edge, which the
  env clips to no move) is charged as a full step. Objective (5) charges
  distance only and treats completion as a constraint ((5a)-(5b)); as a
  reward alone it would make "stop moving" optimal (a zero-cost self-loop;
  without the top-up the agent did learn to push against the area's edge
  forever). With every step
  costing at least one step of flight, the only way to stop paying is to
  finish the mission, so completing is what the rewards teach. The training
  curve ``episode_objective_`` and the run record report objective (5)
  itself.
- **Shaping.** ``"lookahead"`` (default) is look-ahead advice (Wiewiora,
  Cottrell and Elkan 2003), the state-action form of potential-based shaping
  (Ng, Harada and Russell 1999): with ``F = gamma Phi(s', a') - Phi(s, a)``
  the agent learns a residual table ``Q_hat`` and acts greedily on
  ``Q_hat(s, a) + Phi(s, a)``; the optimal policy is unchanged. ``Phi(s, a)``
  is minus the jammer-free cost-to-go after heading ``a``: the macro-step,
  then the compass-heading path length (the shortest path using only the
  ``n_headings`` directions; octile distance for 8) from the new position to
  the next target, then the nearest-neighbour chain from that target through
  the other live targets and home (a function of the goal and the live set,
  as a potential must be a function of the state). It is built from the
  mission geometry alone, so on a jammer-free map ``Q_hat`` stays near 0 and
  all learning is about what the rewards reveal: jamming. ``"distance"`` is
  the classic state potential ``Phi(s) = -(straight distance to the next
  target + straight rest of the tour) / scale`` of Ng et al.; ``"none"``
  turns shaping off. Both are kept for comparison (see the tuning note).
- **Learning.** One-step Q-learning (Watkins) over decisions, constant
  ``alpha``, discount ``gamma`` per decision, epsilon-greedy exploration with
  epsilon decaying from ``epsilon[0]`` to ``epsilon[1]`` over the episodes
  (``"exponential"`` or ``"linear"``), ties broken by the lowest heading
  index. Optionally (``replay_sweeps > 0``) each training episode's real
  transitions are replayed backwards after it ends (Lin 1992), which costs no
  env step. An episode ends on termination, on the env's truncation, or
  after ``max_steps_factor`` times the jammer-free tour length in steps.
- **Final flight.** :meth:`QLearningAgent.fly` flies the greedy policy
  (no exploration) once in a fresh env, its SINR noise seeded by the
  scenario's seed like every other policy's. By default it keeps making the
  same online updates on a copy of the table: a frozen tabular greedy policy
  can cycle between two aliased cells it never met that way in training,
  and the updates break such a cycle as they do in training
  (``learn=False`` flies the frozen table). There is no fallback: if the
  flight does not finish within the step cap, the run record says
  ``complete=False`` and lists the missed targets.

The hyper-parameters were tuned with :func:`tune` on training seeds only (see
:data:`DEFAULT_HYPERPARAMS`); evaluation uses seeds >= 100_000.

References
----------
Objective (5); Watkins and Dayan (1992), Q-learning; Lin (1992), experience
replay; Ng, Harada and Russell (1999), policy invariance under reward
shaping; Wiewiora, Cottrell and Elkan (2003), principled methods for advising
reinforcement learning agents.
"""

from __future__ import annotations

import bisect
import math
import numbers
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import Executor
from typing import Any

import gymnasium as gym
import numpy as np

from gdbn._checks import check_is_fitted, check_option, check_scalar
from gdbn.datasets.env import UavJammingEnv
from gdbn.datasets.scenario import Scenario
from gdbn.inference.records import RunRecord, record_from_env

__all__ = [
    "DEFAULT_HYPERPARAMS",
    "QLearningAgent",
    "fly_qlearning",
    "tune",
]

#: Hyper-parameters used by :func:`fly_qlearning` and the evaluation suite.
#:
#: Tuned with :func:`tune` on training seeds only, never on evaluation seeds
#: (>= 100_000): rounds of one-at-a-time changes from a hand-picked start
#: (episodes 30, epsilon 0.2 -> 0.01, no replay), scored on
#: ``random_scenario(N, J, seed)`` for N in {5, 10}, J in {1, 2, 3} (seeds
#: 0..9, then 0..19; J = 0 never separates settings: all complete at the free
#: tour length). "ratio" is the mean over scenarios of objective (5) /
#: lambda_1 divided by the straight-line nearest-neighbour tour length (so a
#: jammer-free 8-heading flight scores about 1.05); all settings 100 %
#: complete unless noted. Round 3, seeds 0..19 (120 scenarios), each row one
#: change from the chosen setting:
#:
#: ==========================  =====  ==============  =================
#: change                      ratio  interference W  max jammed steps
#: ==========================  =====  ==============  =================
#: none (chosen)               1.153  1.05e-4         279
#: replay_sweeps 0             1.214  2.06e-4         407
#: alpha 0.8 (99.2 % complete) 1.232  2.13e-4         610
#: epsilon (0.05, 0.005)       1.181  1.32e-4         218
#: action_repeat 5             1.494  8.00e-4         2003
#: n_headings 16               1.222  2.81e-4         545
#: ==========================  =====  ==============  =================
#:
#: Rounds 1-2 (seeds 0..9, an earlier scoring over the 8-heading tour) had
#: ruled out alpha 0.3, cell_m 50, 3 replay sweeps and epsilon (0.2, 0.01);
#: 15 episodes were clearly worse than 30. Shaping, checked by hand on
#: jammer-free N = 5 seeds 0 and 1 with the chosen setting otherwise:
#: ``"distance"`` completed the final flights (path 1.11x and 1.40x the
#: straight tour) but only 20-30 % of the training episodes; ``"none"``
#: completed nothing in 20 episodes. ``episodes`` is the training
#: budget rather than a tuned value: more is better, and 20 keeps an N = 10
#: mission (about 70k training env steps) near 1.5 s on one idle core.
#:
#: Commands (``--workers 2`` on this 2-core machine)::
#:
#:     python -m gdbn.inference.qlearning --tune --seeds 20   # round 3
#:     python -m gdbn.inference.qlearning --seeds 20 --jammers 0 1 2 3
#:
#: The second, the chosen setting on seeds 0..19 x N {5, 10} x J {0, 1, 2, 3}
#: (160 scenarios), measured: 100 % complete, ratio 1.127, mean total
#: interference 7.9e-5 W, largest jammed-step count 279, 67.8k training env
#: steps and 2.6 s per N = 10 mission (a shared, loaded machine).
#:
#: Rounds 1-3 trained in situ. Round 4 checked the setting for
#: ``training="prior"`` (the default since), on seeds 0..9 x N {5, 10} x
#: J {1, 2, 3} (60 scenarios), each row one change; the final flight meets
#: the mission's jammers for the first time, hence the larger ratios:
#:
#: ==========================  =====  ==============  =================
#: change                      ratio  interference W  complete
#: ==========================  =====  ==============  =================
#: none (chosen)               3.89   6.7e-3          100 %
#: alpha 0.2                   5.31   1.1e-2          96.7 %
#: alpha 0.1                   5.92   1.2e-2          91.7 %
#: replay_sweeps 0             5.23   1.1e-2          98.3 %
#: epsilon (0.3, 0.03)         5.04   9.4e-3          100 %
#: ==========================  =====  ==============  =================
#:
#: so the in-situ setting stands. ``prior_jammers`` = 3 is the world model's
#: training configuration, not a tuned value.
DEFAULT_HYPERPARAMS: dict[str, Any] = {
    "n_headings": 8,
    "cell_m": 25.0,
    "sinr_edges_db": (0.0, 10.0),
    "action_repeat": 10,
    "episodes": 20,
    "alpha": 0.5,
    "gamma": 1.0,
    "epsilon": (0.1, 0.01),
    "epsilon_decay": "exponential",
    "shaping": "lookahead",
    "capture_m": None,
    "max_steps_factor": 3.0,
    "replay_sweeps": 1,
    "training": "prior",
    "prior_jammers": 3,
}

# Weight of the Euclidean distance added to the compass-heading metric: that
# metric has many equally short paths (e.g. E then NE, or NE then E), and this
# tie-break picks the one that zigzags along the straight line, so the UAV
# flies the same corridor a straight-line planner would.
_TIE_BREAK = 1e-3


def _heading_metric(dx: np.ndarray, dy: np.ndarray, n_headings: int) -> np.ndarray:
    """Shortest path length from the origin to ``(dx, dy)`` using only compass headings.

    The shortest such path combines the two headings that bracket the
    direction; with bracket width ``delta = 2 pi / n`` and angle ``phi`` past
    the lower heading its length is ``r (sin(delta - phi) + sin(phi)) / sin(delta)``
    (the octile distance for ``n = 8``, Manhattan for ``n = 4``).

    Parameters
    ----------
    dx, dy : ndarray of shape (...)
        Displacement in metres.
    n_headings : int

    Returns
    -------
    ndarray of shape (...)
    """
    delta = 2.0 * math.pi / n_headings
    r = np.hypot(dx, dy)
    phi = np.mod(np.arctan2(dy, dx), delta)
    return r * (np.sin(delta - phi) + np.sin(phi)) / math.sin(delta)


class _Mission:
    """What the agent legitimately knows of a mission, read through the env's public attributes.

    Only ``targets_xy``, ``start_xy``, ``step_m``, ``area_m``, ``max_steps``
    and the scenario's objective weights and Gamma_min are read (through
    ``get_wrapper_attr``, so a wrapper can narrow what is visible); the
    jammers are never touched.
    """

    def __init__(self, env: gym.Env):
        get = env.get_wrapper_attr
        self.targets_xy = np.array(get("targets_xy"), dtype=np.float64)
        self.start_xy = np.array(get("start_xy"), dtype=np.float64)
        self.step_m = float(get("step_m"))
        self.area_m = tuple(float(v) for v in get("area_m"))
        self.max_steps = int(get("max_steps"))
        scenario = get("scenario")
        self.lambda_distance = float(scenario.objective.lambda_distance)
        self.sinr_min_db = float(scenario.channel.sinr_min_db)
        self.n_targets = len(self.targets_xy)
        # Goal points: the targets, then the start (goal index N).
        self.goals_xy = np.vstack([self.targets_xy, self.start_xy[None, :]])


def _as_env(source: Scenario | gym.Env, name: str) -> gym.Env:
    if isinstance(source, Scenario):
        return UavJammingEnv(source)
    if isinstance(source, gym.Env) and isinstance(source.unwrapped, UavJammingEnv):
        space = source.action_space
        if not (isinstance(space, gym.spaces.Box) and space.shape == (2,)):
            raise ValueError(
                f"{name}: expected a UavJammingEnv with its heading-vector action space "
                f"Box(-1, 1, (2,)), got action space {space}"
            )
        return source
    raise TypeError(f"{name}: expected a Scenario or a UavJammingEnv, got {type(source).__name__}")


class QLearningAgent:
    """Tabular Q-learning on a :class:`~gdbn.datasets.env.UavJammingEnv`, trained per mission.

    Parameters
    ----------
    n_headings : int
        Number of compass headings (actions), at least 3.
    cell_m : float
        Side of the position grid's square cells, metres.
    sinr_edges_db : sequence of float
        Increasing SINR bucket edges, as offsets (dB) from the scenario's
        Gamma_min; ``len(sinr_edges_db) + 1`` SINR levels.
    action_repeat : int
        Env steps (of ``step_m``) per decision.
    episodes : int
        Training episodes (full missions flown with exploration).
    alpha : float
        Learning rate in (0, 1].
    gamma : float
        Discount per decision in (0, 1].
    epsilon : tuple of (float, float)
        Exploration rate at the first and at the last training episode.
    epsilon_decay : {"exponential", "linear"}
        How epsilon goes from ``epsilon[0]`` to ``epsilon[1]``.
    shaping : {"lookahead", "distance", "none"}
        Potential-based shaping (see the module notes).
    capture_m : float or None
        Within this distance of the next target the UAV flies straight at it;
        default ``action_repeat * step_m``.
    max_steps_factor : float
        Episode cap, as a multiple of the jammer-free tour length in steps
        (never more than the env's own ``max_steps``).
    replay_sweeps : int
        Backward sweeps of experience replay over each training episode's
        transitions after it ends (0: plain online Q-learning).
    training : {"in_situ", "prior"}
        Where the training episodes are flown. ``"in_situ"``: in the
        mission's own world, its (unknown) jammers included: every episode
        is a real flight through them. ``"prior"``: in simulated copies of
        the mission whose jammers are redrawn every episode from the
        scenario generator's prior
        (:func:`~gdbn.datasets.generator.sample_jammers`), never the real
        ones; the final flight then meets the real jammers for the first
        time, as the active-inference agent does.
    prior_jammers : int
        Jammers per simulated episode with ``training="prior"`` (3, as in the
        world model's training data).
    random_state : int or None
        Seeds exploration and the training episodes' SINR noise.

    Attributes
    ----------
    q_table_ : ndarray of shape (n_cells_x, n_cells_y, N + 1, n_sinr_levels, n_headings)
        The learned residual ``Q_hat`` (add the potential to get Q).
    episode_objective_ : ndarray of shape (episodes,)
        Objective (5) of every training episode (minus its return).
    episode_complete_ : ndarray of shape (episodes,), bool
        Whether each training episode completed the mission.
    episode_steps_ : ndarray of shape (episodes,), int
        Env steps of every training episode.
    episode_interference_ : ndarray of shape (episodes,)
        Total interference (W, objective (5)'s second term) suffered in every
        training episode: in the real world with ``training="in_situ"`` (the
        evaluation suite reports it as the cost of learning), in the
        simulated worlds with ``training="prior"``.
    training_time_s_ : float
        Wall-clock time of :meth:`fit`.
    tour_order_ : ndarray of shape (N,), int
        The nearest-neighbour order from the start (used for the potential's
        rest-of-tour term).
    free_tour_m_ : float
        Length of that tour flown in straight lines (start, targets, start).

    References
    ----------
    Objective (5); Watkins and Dayan (1992); Ng et al. (1999); Wiewiora et al. (2003).
    """

    def __init__(
        self,
        n_headings: int = 8,
        cell_m: float = 25.0,
        sinr_edges_db: Sequence[float] = (0.0, 10.0),
        action_repeat: int = 10,
        episodes: int = 30,
        alpha: float = 0.5,
        gamma: float = 1.0,
        epsilon: tuple[float, float] = (0.2, 0.01),
        epsilon_decay: str = "exponential",
        shaping: str = "lookahead",
        capture_m: float | None = None,
        max_steps_factor: float = 3.0,
        replay_sweeps: int = 0,
        training: str = "prior",
        prior_jammers: int = 3,
        random_state: int | None = None,
    ):
        self.n_headings = n_headings
        self.cell_m = cell_m
        self.sinr_edges_db = sinr_edges_db
        self.action_repeat = action_repeat
        self.episodes = episodes
        self.alpha = alpha
        self.gamma = gamma
        self.epsilon = epsilon
        self.epsilon_decay = epsilon_decay
        self.shaping = shaping
        self.capture_m = capture_m
        self.max_steps_factor = max_steps_factor
        self.replay_sweeps = replay_sweeps
        self.training = training
        self.prior_jammers = prior_jammers
        self.random_state = random_state

    # ------------------------------------------------------------ parameters

    def get_params(self) -> dict[str, Any]:
        """Return the constructor arguments as a dict (JSON-compatible values)."""
        return {
            "n_headings": int(self.n_headings),
            "cell_m": float(self.cell_m),
            "sinr_edges_db": [float(v) for v in self.sinr_edges_db],
            "action_repeat": int(self.action_repeat),
            "episodes": int(self.episodes),
            "alpha": float(self.alpha),
            "gamma": float(self.gamma),
            "epsilon": [float(v) for v in self.epsilon],
            "epsilon_decay": str(self.epsilon_decay),
            "shaping": str(self.shaping),
            "capture_m": None if self.capture_m is None else float(self.capture_m),
            "max_steps_factor": float(self.max_steps_factor),
            "replay_sweeps": int(self.replay_sweeps),
            "training": str(self.training),
            "prior_jammers": int(self.prior_jammers),
            "random_state": None if self.random_state is None else int(self.random_state),
        }

    def _validate_params(self) -> None:
        check_scalar(self.n_headings, "n_headings", numbers.Integral, low=3)
        check_scalar(self.cell_m, "cell_m", numbers.Real, low=0.0, include_low=False)
        if isinstance(self.sinr_edges_db, (str, bytes)) or not isinstance(
            self.sinr_edges_db, Iterable
        ):
            raise TypeError(
                f"sinr_edges_db must be a sequence of dB offsets; got {self.sinr_edges_db!r}"
            )
        edges = list(self.sinr_edges_db)
        for v in edges:
            check_scalar(v, "sinr_edges_db", numbers.Real)
        if any(b <= a for a, b in zip(edges, edges[1:], strict=False)):
            raise ValueError(f"sinr_edges_db must be strictly increasing; got {edges!r}")
        check_scalar(self.action_repeat, "action_repeat", numbers.Integral, low=1)
        check_scalar(self.episodes, "episodes", numbers.Integral, low=0)
        check_scalar(self.alpha, "alpha", numbers.Real, low=0.0, high=1.0, include_low=False)
        check_scalar(self.gamma, "gamma", numbers.Real, low=0.0, high=1.0, include_low=False)
        if isinstance(self.epsilon, (str, bytes)) or not isinstance(self.epsilon, Iterable):
            raise TypeError(f"epsilon must be a pair (eps_start, eps_end); got {self.epsilon!r}")
        eps = tuple(self.epsilon)
        if len(eps) != 2:
            raise ValueError(f"epsilon must be a pair (eps_start, eps_end); got {self.epsilon!r}")
        for v in eps:
            check_scalar(v, "epsilon", numbers.Real, low=0.0, high=1.0)
        check_option(self.epsilon_decay, "epsilon_decay", ("exponential", "linear"))
        if self.epsilon_decay == "exponential" and min(eps) == 0.0 and max(eps) > 0.0:
            raise ValueError(
                f"epsilon must be positive at both ends for exponential decay; got {eps!r}"
            )
        check_option(self.shaping, "shaping", ("lookahead", "distance", "none"))
        if self.capture_m is not None:
            check_scalar(self.capture_m, "capture_m", numbers.Real, low=0.0, include_low=False)
        check_scalar(
            self.max_steps_factor, "max_steps_factor", numbers.Real, low=1.0, include_low=True
        )
        check_scalar(self.replay_sweeps, "replay_sweeps", numbers.Integral, low=0)
        check_option(self.training, "training", ("prior", "in_situ"))
        check_scalar(self.prior_jammers, "prior_jammers", numbers.Integral, low=0, high=50)
        if self.random_state is not None:
            check_scalar(self.random_state, "random_state", numbers.Integral, low=0)

    def _epsilon_at(self, episode: int) -> float:
        e0, e1 = (float(v) for v in self.epsilon)
        if self.episodes <= 1:
            return e0
        frac = episode / (self.episodes - 1)
        if self.epsilon_decay == "linear" or e0 == 0.0:
            return e0 + frac * (e1 - e0)
        return e0 * (e1 / e0) ** frac

    # ---------------------------------------------------------------- set-up

    def _setup(self, mission: _Mission) -> None:
        """Precompute the grid, headings, the nearest-neighbour tour and the step cap."""
        n_a = int(self.n_headings)
        angles = 2.0 * np.pi * np.arange(n_a) / n_a
        headings = np.stack([np.cos(angles), np.sin(angles)], axis=-1)
        headings[np.abs(headings) < 1e-12] = 0.0  # same vectors as DiscreteHeadingWrapper
        self._headings = headings
        self._heading_list = [h.copy() for h in headings]
        self._macro_m = int(self.action_repeat) * mission.step_m
        self._move = headings * self._macro_m  # (A, 2)
        self._zeros = np.zeros(n_a)
        self._capture_m = self._macro_m if self.capture_m is None else float(self.capture_m)
        lam = mission.lambda_distance
        self._scale = self._macro_m * (lam if lam > 0.0 else 1.0)
        self._phi_coef = lam / self._scale
        width, height = mission.area_m
        self._nx = max(1, math.ceil(width / float(self.cell_m)))
        self._ny = max(1, math.ceil(height / float(self.cell_m)))
        self._edges = [mission.sinr_min_db + float(e) for e in self.sinr_edges_db]
        self._n_levels = len(self._edges) + 1
        self._n_goals = mission.n_targets + 1

        # The nearest-neighbour order from the start over all targets: the
        # tour the fixed target rule flies when every target is live from step 0.
        self._goals_xy = mission.goals_xy
        self._home = mission.n_targets
        self._rest_cache: dict[tuple[int, bytes], float] = {}
        order, tour_m = self._chain(mission.start_xy, np.ones(mission.n_targets, dtype=bool))
        self.tour_order_ = np.array(order, dtype=np.int64)
        cap = math.ceil(float(self.max_steps_factor) * max(tour_m, self._macro_m) / mission.step_m)
        self._cap_steps = min(cap, mission.max_steps)
        path = np.vstack([mission.start_xy, mission.goals_xy[order + [self._home]]])
        self.free_tour_m_ = float(np.hypot(*np.diff(path, axis=0).T).sum())

    def _leg_m(self, dx: float, dy: float) -> float:
        """Free-flight length of a leg: compass-heading path (lookahead) or straight."""
        if self.shaping == "lookahead":
            return float(_heading_metric(np.array(dx), np.array(dy), len(self._headings)))
        return math.hypot(dx, dy)

    def _chain(self, here: np.ndarray, mask: np.ndarray) -> tuple[list[int], float]:
        """Nearest-neighbour chain from ``here`` over the targets in ``mask``, then home.

        Returns the visiting order and the free-flight length of the chain.
        """
        goals = self._goals_xy
        left = [int(i) for i in np.flatnonzero(mask)]
        order: list[int] = []
        length = 0.0
        while left:
            d = np.hypot(*(goals[left] - here).T)
            i = left.pop(int(np.argmin(d)))
            length += self._leg_m(goals[i, 0] - here[0], goals[i, 1] - here[1])
            order.append(i)
            here = goals[i]
        home = goals[self._home]
        length += self._leg_m(home[0] - here[0], home[1] - here[1])
        return order, length

    def _rest_of_tour(self, goal: int, live: np.ndarray) -> float:
        """Free-flight length from ``goal`` through the other live targets and home, metres.

        A function of the mission state (goal and live set), so the potential
        is one; memoised because the same states recur every episode.
        """
        if goal == self._home:
            return 0.0
        key = (goal, live.tobytes())
        rest = self._rest_cache.get(key)
        if rest is None:
            mask = live.astype(bool)
            mask[goal] = False
            rest = self._chain(self._goals_xy[goal], mask)[1]
            self._rest_cache[key] = rest
        return rest

    def _potentials(self, x: float, y: float, goal_xy: np.ndarray, rest: float) -> np.ndarray:
        """Phi(s, a) for every heading, shape (n_headings,), in reward units.

        ``rest`` is :meth:`_rest_of_tour` of the current goal and live set.
        """
        shaping = self.shaping
        if shaping == "none":
            return self._zeros
        if shaping == "distance":
            d = math.hypot(goal_xy[0] - x, goal_xy[1] - y)
            return np.full(len(self._headings), -self._phi_coef * (d + rest))
        dx = goal_xy[0] - x - self._move[:, 0]
        dy = goal_xy[1] - y - self._move[:, 1]
        metric = _heading_metric(dx, dy, len(self._headings))
        metric += _TIE_BREAK * np.hypot(dx, dy)
        return -self._phi_coef * (self._macro_m + metric + rest)

    def _state(self, x: float, y: float, goal: int, sinr_db: float) -> int:
        cx = min(max(int(x / self.cell_m), 0), self._nx - 1)
        cy = min(max(int(y / self.cell_m), 0), self._ny - 1)
        level = bisect.bisect_right(self._edges, sinr_db)
        return ((cx * self._ny + cy) * self._n_goals + goal) * self._n_levels + level

    @staticmethod
    def _pick_goal(x: float, y: float, live: np.ndarray, mission: _Mission) -> int:
        idx = np.flatnonzero(live)
        if idx.size == 0:
            return mission.n_targets
        pts = mission.targets_xy[idx]
        d = np.hypot(pts[:, 0] - x, pts[:, 1] - y)
        return int(idx[int(np.argmin(d))])

    # -------------------------------------------------------------- episodes

    def _episode(
        self,
        env: gym.Env,
        mission: _Mission,
        q: np.ndarray,
        rng: np.random.Generator | None,
        epsilon: float,
        learn: bool,
        reset_seed: int | None,
        replay: bool = False,
    ) -> tuple[float, bool, int]:
        """Fly one episode; return (objective, terminated, env steps)."""
        obs, _ = env.reset(seed=reset_seed)
        step = env.step
        memory: list[tuple] | None = [] if learn and replay else None
        n_targets = mission.n_targets
        goals = mission.goals_xy
        headings = self._heading_list
        n_a = len(headings)
        repeat = int(self.action_repeat)
        capture = self._capture_m
        step_m = mission.step_m
        cap = self._cap_steps
        alpha, gamma, scale = float(self.alpha), float(self.gamma), self._scale
        stall_cost = self._scale / self._macro_m
        hold = np.zeros(2)

        pos = obs["position"]
        x, y = float(pos[0]), float(pos[1])
        live = obs["live"]
        sinr = float(obs["sinr_db"][0])
        goal = self._pick_goal(x, y, live, mission)
        s = self._state(x, y, goal, sinr)
        phi = self._potentials(x, y, goals[goal], self._rest_of_tour(goal, live))
        n_steps, objective = 0, 0.0
        terminated = truncated = False
        while True:
            if rng is not None and epsilon > 0.0 and rng.random() < epsilon:
                a = int(rng.integers(n_a))
            else:
                a = int(np.argmax(q[s] + phi))
            # ---- one macro-step: fly heading a, capture, land, or hold at home
            gx, gy = float(goals[goal, 0]), float(goals[goal, 1])
            reward = stall = 0.0
            reached = False
            at_home_waiting = goal == n_targets and math.hypot(gx - x, gy - y) <= step_m
            k = 0
            # Final approach lasts at most capture/step_m + 2 steps; the bound
            # guards against a target the env never marks (it always does).
            limit = repeat + int(capture / step_m) + 2
            while k < limit and n_steps < cap:
                if at_home_waiting:
                    if k >= repeat:
                        break
                    action = hold
                else:
                    dx, dy = gx - x, gy - y
                    dist = math.hypot(dx, dy)
                    if dist <= capture:
                        inv = 1.0 / max(dist, step_m) if dist > 0.0 else 0.0
                        action = np.array([dx * inv, dy * inv])
                    elif k < repeat:
                        action = headings[a]
                    else:
                        break
                obs, r, terminated, truncated, _ = step(action)
                k += 1
                n_steps += 1
                reward += r
                pos = obs["position"]
                x0, y0 = x, y
                x, y = float(pos[0]), float(pos[1])
                # A step that moved less than step_m (a hold, a landing, a push
                # against the area's edge) is topped up to a full step's cost.
                stall += step_m - math.hypot(x - x0, y - y0)
                if terminated or truncated:
                    break
                live = obs["live"]
                if goal < n_targets and not live[goal]:
                    reached = True
                    break
                if goal == n_targets and not at_home_waiting and math.hypot(gx - x, gy - y) <= 1e-9:
                    # home but not done (targets still to appear): wait there
                    reached = True
                    break
            objective -= reward
            reward -= stall_cost * stall
            done = terminated or truncated or n_steps >= cap
            if not terminated:
                # Truncation (the env's or the step cap) bootstraps like any step.
                sinr = float(obs["sinr_db"][0])
                live = obs["live"]
                if reached and goal < n_targets:
                    # Next goal: nearest to the target just visited (the UAV
                    # is within the visit radius of it), which is the chain
                    # the potential's rest-of-tour assumes, so a near-tie
                    # cannot make the potential jump at the visit.
                    goal = self._pick_goal(goals[goal, 0], goals[goal, 1], live, mission)
                elif reached or goal == n_targets or not live[goal]:
                    goal = self._pick_goal(x, y, live, mission)
                s_next = self._state(x, y, goal, sinr)
                phi_next = self._potentials(x, y, goals[goal], self._rest_of_tour(goal, live))
            if learn:
                base = reward / scale - phi[a]
                target = base
                if not terminated:
                    target += gamma * float(np.max(q[s_next] + phi_next))
                q[s, a] += alpha * (target - q[s, a])
                if memory is not None:
                    memory.append((s, a, base, -1 if terminated else s_next, phi_next))
            if done:
                if memory:
                    self._replay(q, memory, alpha, gamma)
                return objective, bool(terminated), n_steps
            s, phi = s_next, phi_next

    def _replay(self, q: np.ndarray, memory: list[tuple], alpha: float, gamma: float) -> None:
        """Backward experience replay of one episode's real transitions (Lin 1992).

        Sweeping from the last decision to the first carries a penalty met
        late in the episode back along the whole path in one pass, at no env
        step; every update is the same off-policy Q-learning update.
        """
        for _ in range(int(self.replay_sweeps)):
            for s, a, base, s_next, phi_next in reversed(memory):
                target = base
                if s_next >= 0:
                    target += gamma * float(np.max(q[s_next] + phi_next))
                q[s, a] += alpha * (target - q[s, a])

    # ------------------------------------------------------------------ API

    def fit(self, scenario: Scenario | gym.Env) -> QLearningAgent:
        """Train on one mission by flying ``episodes`` episodes with exploration.

        Parameters
        ----------
        scenario : Scenario or UavJammingEnv
            The mission. A Scenario is wrapped in a fresh
            :class:`~gdbn.datasets.env.UavJammingEnv`; an env (possibly
            wrapped, with its heading-vector action space) is used as given.

        Returns
        -------
        QLearningAgent
            ``self``, fitted.
        """
        self._validate_params()
        t0 = time.perf_counter()
        env = _as_env(scenario, "scenario")
        mission = _Mission(env)
        self._setup(mission)
        q = np.zeros((self._nx * self._ny * self._n_goals * self._n_levels, len(self._headings)))
        seq = np.random.SeedSequence(self.random_state)
        explore_seq, world_seq = seq.spawn(2)
        rng = np.random.default_rng(explore_seq)
        env_seed = int(seq.generate_state(1, dtype=np.uint64)[0] >> np.uint64(1))
        n = int(self.episodes)
        objective = np.zeros(n)
        complete = np.zeros(n, dtype=bool)
        steps = np.zeros(n, dtype=np.int64)
        interference = np.zeros(n)
        in_situ = self.training == "in_situ"
        if not in_situ:
            from gdbn.datasets.generator import sample_jammers

            # Only the mission geometry is read; its jammers are replaced.
            known = env.get_wrapper_attr("scenario")
            worlds = world_seq.spawn(n)
        for e in range(n):
            if in_situ:
                # The first reset seeds the training noise; later resets continue its stream.
                world, reset_seed = env, (env_seed if e == 0 else None)
            else:
                world_rng = np.random.default_rng(worlds[e])
                world = UavJammingEnv(sample_jammers(known, int(self.prior_jammers), world_rng))
                reset_seed = int(world_rng.integers(2**63 - 1))
            objective[e], complete[e], steps[e] = self._episode(
                world,
                mission,
                q,
                rng,
                self._epsilon_at(e),
                True,
                reset_seed,
                replay=int(self.replay_sweeps) > 0,
            )
            interference[e] = world.unwrapped.run_metrics()["total_interference_w"]
        self._mission_targets = mission.targets_xy.copy()
        self._mission_start = mission.start_xy.copy()
        self.q_table_ = q.reshape(self._nx, self._ny, self._n_goals, self._n_levels, -1)
        self.episode_objective_ = objective
        self.episode_complete_ = complete
        self.episode_steps_ = steps
        self.episode_interference_ = interference
        self.training_time_s_ = time.perf_counter() - t0
        return self

    def fly(self, scenario: Scenario | gym.Env, *, learn: bool = True) -> RunRecord:
        """Fly the greedy policy once in a fresh episode and return its run record.

        Parameters
        ----------
        scenario : Scenario or UavJammingEnv
            The mission the agent was fitted on (same targets and start).
        learn : bool
            Keep updating (a copy of) the Q-table during the flight, with no
            exploration. Q-learning is an online method, and a frozen tabular
            greedy policy can cycle between two aliased cells in a way no
            training episode did; the online updates charge each lap of such
            a cycle its real cost and so break it, as they do in training.
            ``q_table_`` itself is left unchanged, so flights are repeatable.

        Returns
        -------
        RunRecord
            ``policy="qlearning"`` (``"qlearning_insitu"`` when trained in
            situ); ``wall_time_s`` is training plus flight
            time (the agent trains per mission), both also in
            ``extra["qlearning"]`` with the hyper-parameters and the training
            curve's summary. ``complete=False`` if the greedy policy did not
            finish within the step cap.
        """
        check_is_fitted(self, ["q_table_"])
        env = _as_env(scenario, "scenario")
        mission = _Mission(env)
        if mission.targets_xy.shape != self._mission_targets.shape or not (
            np.allclose(mission.targets_xy, self._mission_targets)
            and np.allclose(mission.start_xy, self._mission_start)
        ):
            raise ValueError(
                "scenario: expected the mission the agent was fitted on (same targets and start); "
                f"got {mission.n_targets} targets that differ from the fitted "
                f"{len(self._mission_targets)}"
            )
        t0 = time.perf_counter()
        q = self.q_table_.reshape(-1, len(self._headings))
        if learn:
            q = q.copy()
        # reset(seed=None) on a fresh env uses the scenario's seed, as for every policy.
        self._episode(env, mission, q, None, 0.0, bool(learn), None)
        flight_s = time.perf_counter() - t0
        base = env.unwrapped
        extra = {
            "qlearning": {
                "hyperparams": self.get_params(),
                "training_time_s": float(self.training_time_s_),
                "flight_time_s": float(flight_s),
                "training_env_steps": int(self.episode_steps_.sum()),
                "training": str(self.training),
                "training_interference_w": [float(v) for v in self.episode_interference_],
                "training_complete_rate": float(np.mean(self.episode_complete_))
                if len(self.episode_complete_)
                else 0.0,
                "step_cap": int(self._cap_steps),
                "learn_in_flight": bool(learn),
                "target_rule": "nearest live unvisited target to the last one, then the start",
            }
        }
        return record_from_env(
            env,
            policy="qlearning" if self.training == "prior" else "qlearning_insitu",
            sinr_db=[float(v) for v in base.sinr_history],
            wall_time_s=float(self.training_time_s_ + flight_s),
            extra=extra,
        )


def fly_qlearning(scenario: Scenario, *, random_state: int = 0, **params: Any) -> RunRecord:
    """Train a :class:`QLearningAgent` on ``scenario`` and fly it once (the CLI's entry point).

    Parameters
    ----------
    scenario : Scenario
    random_state : int
        Seed of the agent's exploration and training noise.
    **params
        Overrides of :data:`DEFAULT_HYPERPARAMS`.

    Returns
    -------
    RunRecord
    """
    unknown = set(params) - set(DEFAULT_HYPERPARAMS)
    if unknown:
        raise ValueError(
            f"params: unknown hyper-parameter(s) {sorted(unknown)}; "
            f"expected some of {sorted(DEFAULT_HYPERPARAMS)}"
        )
    agent = QLearningAgent(**{**DEFAULT_HYPERPARAMS, **params}, random_state=random_state)
    return agent.fit(scenario).fly(scenario)


# ------------------------------------------------------------------- tuning


def _tune_task(task: tuple[dict[str, Any], int, int, int]) -> dict[str, Any]:
    params, n_regions, n_jammers, seed = task
    from gdbn.datasets.generator import random_scenario

    scenario = random_scenario(n_regions, n_jammers, seed)
    agent = QLearningAgent(**params, random_state=seed)
    rec = agent.fit(scenario).fly(scenario)
    return {
        "n_regions": n_regions,
        "n_jammers": n_jammers,
        "seed": seed,
        "complete": rec.complete,
        "objective_ratio": (rec.path_length_m + _objective_interference(scenario, rec))
        / max(agent.free_tour_m_, 1e-9),
        "total_interference_w": rec.total_interference_w,
        "path_length_m": rec.path_length_m,
        "wall_time_s": rec.wall_time_s,
        "training_env_steps": rec.extra["qlearning"]["training_env_steps"],
        "jammed_steps": rec.jammed_steps,
    }


def _objective_interference(scenario: Scenario, rec: RunRecord) -> float:
    lam1 = float(scenario.objective.lambda_distance)
    lam2 = float(scenario.objective.lambda_interference)
    return lam2 * rec.total_interference_w / (lam1 if lam1 > 0 else 1.0)


def tune(
    grid: Iterable[dict[str, Any]],
    *,
    seeds: Iterable[int] = range(20),
    n_regions: Iterable[int] = (5, 10),
    n_jammers: Iterable[int] = (0, 1, 2, 3),
    base: dict[str, Any] | None = None,
    executor: Executor | None = None,
    progress: Callable[[dict[str, Any]], None] | None = None,
) -> list[dict[str, Any]]:
    """Score hyper-parameter settings on training scenarios (seeds < 100_000 only).

    Each setting is trained and flown on ``random_scenario(N, J, seed)`` for
    every combination; its score is the completion rate (higher first) and
    then the mean of objective (5) divided by ``lambda_distance`` and by the
    jammer-free nearest-neighbour tour length (lower is better).

    Parameters
    ----------
    grid : iterable of dict
        Overrides of ``base`` to try.
    seeds, n_regions, n_jammers : iterable of int
        The training scenarios.
    base : dict, optional
        Starting hyper-parameters; default :data:`DEFAULT_HYPERPARAMS`.
    executor : concurrent.futures.Executor, optional
        Runs the (setting, scenario) tasks; default sequential.
    progress : callable, optional
        Called with each setting's summary as it finishes.

    Returns
    -------
    list of dict
        One summary per setting (``params``, ``complete_rate``,
        ``mean_objective_ratio``, ``mean_interference_w``, ``mean_wall_time_s``,
        ``mean_wall_time_s_n10``), best first.
    """
    seeds = [int(s) for s in seeds]
    if any(s >= 100_000 for s in seeds):
        raise ValueError(
            f"seeds: tuning must use training seeds below 100_000 (evaluation seeds); got {seeds}"
        )
    base = dict(DEFAULT_HYPERPARAMS if base is None else base)
    combos = [(n, j, s) for n in n_regions for j in n_jammers for s in seeds]
    out = []
    for override in grid:
        params = {**base, **override}
        tasks = [(params, n, j, s) for n, j, s in combos]
        rows = list(executor.map(_tune_task, tasks)) if executor else list(map(_tune_task, tasks))
        n10 = [r["wall_time_s"] for r in rows if r["n_regions"] == 10]
        summary = {
            "params": {k: (list(v) if isinstance(v, tuple) else v) for k, v in override.items()},
            "complete_rate": float(np.mean([r["complete"] for r in rows])),
            "mean_objective_ratio": float(np.mean([r["objective_ratio"] for r in rows])),
            "mean_interference_w": float(np.mean([r["total_interference_w"] for r in rows])),
            "mean_wall_time_s": float(np.mean([r["wall_time_s"] for r in rows])),
            "mean_wall_time_s_n10": float(np.mean(n10)) if n10 else math.nan,
            "mean_training_env_steps": float(np.mean([r["training_env_steps"] for r in rows])),
            "max_jammed_steps": int(max(r["jammed_steps"] for r in rows)),
        }
        if progress is not None:
            progress(summary)
        out.append(summary)
    out.sort(key=lambda r: (-r["complete_rate"], r["mean_objective_ratio"]))
    return out


#: The one-at-a-time changes scored by ``python -m gdbn.inference.qlearning --tune``
#: (round 3 of the tuning note above), as overrides of :data:`DEFAULT_HYPERPARAMS`.
TUNING_GRID: list[dict[str, Any]] = [
    {},
    {"replay_sweeps": 0},
    {"alpha": 0.8},
    {"epsilon": (0.05, 0.005)},
    {"action_repeat": 5},
    {"n_headings": 16},
]


def _main(argv: Sequence[str] | None = None) -> None:
    import argparse
    import json
    from concurrent.futures import ProcessPoolExecutor

    # Under ``python -m`` this module is __main__; the package's copy gives
    # worker processes a task function they can import by name.
    from gdbn.inference.qlearning import tune as package_tune

    parser = argparse.ArgumentParser(
        prog="python -m gdbn.inference.qlearning",
        description="Tune the Q-learning baseline on training seeds and print JSON.",
    )
    parser.add_argument("--tune", action="store_true", help="score TUNING_GRID")
    parser.add_argument("--seeds", type=int, default=20, help="training seeds 0..S-1")
    parser.add_argument("--jammers", type=int, nargs="+", default=[1, 2, 3])
    parser.add_argument("--regions", type=int, nargs="+", default=[5, 10])
    parser.add_argument("--workers", type=int, default=1)
    args = parser.parse_args(argv)
    grid = TUNING_GRID if args.tune else [{}]

    def show(summary: dict[str, Any]) -> None:
        print(json.dumps(summary), flush=True)

    kwargs = dict(
        seeds=range(args.seeds), n_regions=args.regions, n_jammers=args.jammers, progress=show
    )
    if args.workers > 1:
        with ProcessPoolExecutor(args.workers) as pool:
            package_tune(grid, executor=pool, **kwargs)
    else:
        package_tune(grid, **kwargs)


if __name__ == "__main__":
    _main()
