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

Layout: this module holds the estimator (:class:`QLearningAgent`: settings,
``fit``, ``fly``) and :func:`fly_qlearning`; the model of the mission and its
shaping potential are in :mod:`gdbn.inference.qlearning_env`, the episodes
and the update in :mod:`gdbn.inference.qlearning_episode`, and tuning
(:func:`tune`, re-exported here) in :mod:`gdbn.inference.qlearning_tuning`.

References
----------
Objective (5); Watkins and Dayan (1992), Q-learning; Lin (1992), experience
replay; Ng, Harada and Russell (1999), policy invariance under reward
shaping; Wiewiora, Cottrell and Elkan (2003), principled methods for advising
reinforcement learning agents.
"""

from __future__ import annotations

import numbers
import time
from collections.abc import Iterable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from sklearn.base import BaseEstimator

from gdbn._checks import check_is_fitted, check_option, check_scalar
from gdbn.datasets.env import UavJammingEnv
from gdbn.datasets.scenario import Scenario
from gdbn.inference.qlearning_env import _as_env, _Mission, _MissionModel
from gdbn.inference.qlearning_episode import _EpisodeLearner
from gdbn.inference.qlearning_tuning import TUNING_GRID, _main, tune
from gdbn.inference.records import RunRecord, record_from_env

__all__ = [
    "DEFAULT_HYPERPARAMS",
    "TUNING_GRID",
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


class QLearningAgent(_MissionModel, _EpisodeLearner, BaseEstimator):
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

    Notes
    -----
    A scikit-learn estimator: the constructor only stores its arguments,
    :meth:`fit` checks them (errors name the parameter), and
    ``get_params`` / ``set_params`` / :func:`sklearn.base.clone` work as for
    any estimator (a clone is unfitted).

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

    def _settings_record(self) -> dict[str, Any]:
        """Return the constructor arguments as recorded in ``extra["qlearning"]["hyperparams"]``.

        JSON-compatible values (lists for sequences); :meth:`get_params` is
        scikit-learn's and returns them as given.
        """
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
                "hyperparams": self._settings_record(),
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


if __name__ == "__main__":
    _main()
