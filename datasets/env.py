"""The jammed UAV world as a Gymnasium environment.

This module owns :class:`UavJammingEnv`, the step-by-step simulator an agent
flies a mission in: the UAV moves one trajectory step per action, observes its
own position, the measured SINR and its change (never the jammers), and is
charged the paper's objective (5) step by step, and keeps the episode's run
record (:meth:`UavJammingEnv.run_metrics`). The channel it evaluates at each
step is :class:`~gdbn.datasets.point_channel.PointChannel` (numpy, one point);
:class:`~gdbn.datasets.headings.DiscreteHeadingWrapper` turns the heading
vector into a choice among ``n`` compass headings for tabular agents. Both
are re-exported here.

Time convention: ``reset`` places the UAV at the start at step 0; the k-th
action moves it to its position at step k, where the channel is evaluated with
the jammers' positions and activity at step k. The per-step reward is
``-(lambda_1 * moved_m + lambda_2 * I(k))`` with ``I(k)`` the interference the
SINR feels (``sum_j I_j(k) beta_j(k)`` under gated jamming, ``sum_j I_j(k)``
under physical jamming), so the return of an episode of T steps is minus
objective (5) summed over t = 1..T along the flown path (distances
horizontal: the UAV flies at constant altitude).

Importing this module registers the id ``"gdbn/UavJamming-v0"`` with
Gymnasium, so ``gymnasium.make("gdbn/UavJamming-v0", scenario=...)`` works.
It imports numpy and gymnasium, not torch.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np

from gdbn.datasets import physics
from gdbn.datasets.headings import DiscreteHeadingWrapper
from gdbn.datasets.point_channel import PointChannel, PointSample
from gdbn.datasets.scenario import Scenario

__all__ = [
    "ENV_ID",
    "DiscreteHeadingWrapper",
    "PointChannel",
    "PointSample",
    "UavJammingEnv",
]

ENV_ID = "gdbn/UavJamming-v0"

# Distances within this many metres of the visit radius count as inside, so an
# agent that steers exactly onto a target (or back to the start) is not undone
# by the last bit of floating-point rounding.
_VISIT_TOL_M = 1e-9
# A heading vector shorter than this is "hold position".
_HOLD_NORM = 1e-12


def _check_positive_or_none(name: str, value: Any, *, integer: bool = False) -> Any:
    if value is None:
        return None
    kinds = (int, np.integer) if integer else (int, float, np.integer, np.floating)
    if isinstance(value, bool) or not isinstance(value, kinds):
        kind = "a positive integer" if integer else "a positive finite number"
        raise ValueError(f"{name}: expected {kind} or None, got {value!r}")
    if not (math.isfinite(value) and value > 0):
        kind = "a positive integer" if integer else "a positive finite number"
        raise ValueError(f"{name}: expected {kind} or None, got {value!r}")
    return int(value) if integer else float(value)


class UavJammingEnv(gym.Env):
    """One jammed UAV mission, flown one trajectory step per action.

    Parameters
    ----------
    scenario : Scenario
        The mission (area, UAV, CBS, channel, objective, targets, jammers).
    visit_radius_m : float, optional
        A live target is visited, and the UAV is back home, when it comes
        within this horizontal distance (checked at the step positions).
        Default ``scenario.uav.step_m``, which a straight leg through the point
        always satisfies.
    max_steps : int, optional
        Episodes are truncated after this many steps. The default is generous:
        ``ceil(4 (2 (W + H) + sqrt(N W H)) / step_m)`` plus the latest
        ``appear_step``, four times a bound on a tour through N points in a
        W x H area (``sqrt(N W H)`` is the strip-tour term, ``2 (W + H)`` the
        perimeter), leaving room for detours and for waiting on late targets.
    sinr_noise_db : float, optional
        Standard deviation of the SINR measurement noise (dB); default
        ``scenario.channel.sinr_noise_db``.
    render_mode : {None, "rgb_array"}
        ``"rgb_array"`` makes :meth:`render` return a (480, 480, 3) uint8 map.

    Notes
    -----
    **Action** -- ``Box(-1, 1, (2,), float32)``, a heading vector ``a``. The
    UAV moves ``step_m * min(1, |a|)`` in the direction of ``a``: a unit (or
    longer) vector is a full step, a shorter one a shorter move, so an agent
    lands exactly on a point closer than ``step_m`` with
    ``a = (point - position) / step_m``; a zero vector holds position (still
    one time step). The new position is clipped to the area, and the distance
    charged is the distance actually moved. Actions are read in float64
    (float64 arrays are accepted as they are).

    **Observation** -- a ``Dict``:

    - ``"position"`` ``(2,)`` float64, metres;
    - ``"sinr_db"`` ``(1,)`` float64, the measured SINR: the true SINR plus
      ``N(0, sinr_noise_db^2)``, clipped to the space's bounds (true SINR
      range of the scenario widened by ``10 sinr_noise_db + 1`` dB, so the
      clip practically never acts);
    - ``"dsinr_db"`` ``(1,)`` float64, measured SINR minus the previous
      measured SINR (0 at reset);
    - ``"live"`` ``(N,)`` int8, targets live now and not yet visited;
    - ``"step"`` ``(1,)`` int64, the time step.

    It never holds jammer information. The noise comes from ``self.np_random``,
    seeded by ``reset(seed=...)``; the first ``reset()`` without a seed uses
    ``scenario.seed``, later unseeded resets continue the stream.

    **Targets** -- target n is live at step t if ``appear_step <= t`` and
    (``vanish_step`` is None or ``t < vanish_step``). A target that vanishes
    unvisited is missed. The episode *terminates* at the first step t >= 1
    at which no live unvisited target remains, no target is still to appear,
    and the UAV is within ``visit_radius_m`` of the start.

    **Info** -- true quantities for metrics and tests only: ``"step"``,
    ``"moved_m"``, ``"sinr_true_db"``, ``"interference_w"`` ``(J,)``,
    ``"jammed"`` ``(J,)`` bool, ``"effective_interference_w"``, ``"visited"``
    (target indices in visit order) and ``"missed"``. An agent that claims
    not to know the jammers must not read ``interference_w`` or ``jammed``;
    jammer positions are in neither the info nor the observation. The
    mission an agent legitimately knows is in :attr:`targets_xy`,
    :attr:`start_xy` and the target schedule; :attr:`scenario` also holds the
    jammers (for metrics and rendering), as does :attr:`point_channel`.

    References
    ----------
    Objective (5), eqs. (1)-(4) and (6).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        scenario: Scenario,
        *,
        visit_radius_m: float | None = None,
        max_steps: int | None = None,
        sinr_noise_db: float | None = None,
        render_mode: str | None = None,
    ):
        if not isinstance(scenario, Scenario):
            raise TypeError(f"scenario: expected a Scenario, got {type(scenario).__name__}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode: expected None or one of {self.metadata['render_modes']}, "
                f"got {render_mode!r}"
            )
        if sinr_noise_db is not None and (
            isinstance(sinr_noise_db, bool)
            or not isinstance(sinr_noise_db, (int, float, np.integer, np.floating))
            or not (math.isfinite(sinr_noise_db) and sinr_noise_db >= 0)
        ):
            raise ValueError(
                f"sinr_noise_db: expected a finite number >= 0 or None, got {sinr_noise_db!r}"
            )
        self.scenario = scenario
        self.render_mode = render_mode
        self.point_channel = PointChannel(scenario)
        self.step_m = float(scenario.uav.step_m)
        radius = _check_positive_or_none("visit_radius_m", visit_radius_m)
        self.visit_radius_m = self.step_m if radius is None else radius
        self.sinr_noise_db = (
            float(scenario.channel.sinr_noise_db) if sinr_noise_db is None else float(sinr_noise_db)
        )
        width, height = (float(v) for v in scenario.area_m)
        self.area_m = (width, height)
        targets = scenario.targets
        n = len(targets)
        self.targets_xy = np.array([t.position for t in targets], dtype=np.float64).reshape(n, 2)
        self.targets_xy.setflags(write=False)
        self.start_xy = np.array(scenario.start, dtype=np.float64)
        self.start_xy.setflags(write=False)
        self._appear = np.array([t.appear_step for t in targets], dtype=np.int64)
        never = np.iinfo(np.int64).max
        self._vanish = np.array(
            [never if t.vanish_step is None else t.vanish_step for t in targets], dtype=np.int64
        )
        self._last_appear = int(self._appear.max())
        self._events = {int(s) for s in self._appear} | {
            int(t.vanish_step) for t in targets if t.vanish_step is not None
        }
        if max_steps is None:
            bound = 2.0 * (width + height) + math.sqrt(n * width * height)
            max_steps = math.ceil(4.0 * bound / self.step_m) + self._last_appear
        self.max_steps = _check_positive_or_none("max_steps", max_steps, integer=True)
        obj = scenario.objective
        self._lambda_distance = float(obj.lambda_distance)
        self._lambda_interference = float(obj.lambda_interference)
        self._dt = float(scenario.step_duration_s)
        self._speed = float(scenario.uav.speed_mps)
        self._r_visit = self.visit_radius_m + _VISIT_TOL_M
        self._sinr_min_db = float(scenario.channel.sinr_min_db)

        self.sinr_low_db, self.sinr_high_db = self._sinr_bounds()
        span = self.sinr_high_db - self.sinr_low_db
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.observation_space = gym.spaces.Dict(
            {
                "position": gym.spaces.Box(
                    np.zeros(2), np.array([width, height]), shape=(2,), dtype=np.float64
                ),
                "sinr_db": gym.spaces.Box(
                    self.sinr_low_db, self.sinr_high_db, shape=(1,), dtype=np.float64
                ),
                "dsinr_db": gym.spaces.Box(-span, span, shape=(1,), dtype=np.float64),
                "live": gym.spaces.MultiBinary(n),
                "step": gym.spaces.Box(0, self.max_steps, shape=(1,), dtype=np.int64),
            }
        )
        self._started = False
        self._done = True

    # ------------------------------------------------------------------ setup

    def _sinr_bounds(self) -> tuple[float, float]:
        # The true SINR lies between the weakest CBS signal (farthest point of
        # the area, worst gain) against every jammer at its closest (straight
        # below the UAV) and the strongest signal (overhead the CBS) with no
        # jammer; the noise margin keeps the clip of the measurement inactive.
        ch = self.point_channel
        width, height = self.area_m
        h = ch.altitude_m
        alpha = float(self.scenario.channel.path_loss_exponent)
        g_min, g_max = ch.gain_range()
        pb = float(self.scenario.base_station.power_w)
        d_far = math.sqrt(width**2 + height**2 + h**2)
        i_max = physics.interference_w(sum(j.power_w for j in self.scenario.jammers), h, alpha)
        hi = physics.sinr_db(physics.received_power_w(pb, g_max, physics.path_loss(h, alpha)), 0.0,
                             ch.noise_w)
        lo = physics.sinr_db(
            physics.received_power_w(pb, g_min, physics.path_loss(d_far, alpha)), i_max, ch.noise_w
        )
        margin = 10.0 * self.sinr_noise_db + 1.0
        return lo - margin, hi + margin

    # ------------------------------------------------------------- gym API

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Start the mission: the UAV at the start, step 0.

        Parameters
        ----------
        seed : int, optional
            Seeds ``self.np_random`` (the SINR noise). The first reset without
            a seed uses ``scenario.seed``.
        options : dict, optional
            Unused; accepted for the Gymnasium API.

        Returns
        -------
        observation : dict
        info : dict
        """
        if seed is None and self._np_random is None:
            seed = int(self.scenario.seed)
        super().reset(seed=seed)
        self._step = 0
        self._x, self._y = float(self.start_xy[0]), float(self.start_xy[1])
        self._traj = [(self._x, self._y)]
        self._visited = np.zeros(len(self._appear), dtype=bool)
        self._visit_order: list[int] = []
        self._path_length_m = 0.0
        self._total_interference_w = 0.0
        self._jammed_steps = 0
        self._objective = 0.0
        self._min_sinr_db = math.inf
        self._violation_steps = 0
        self._terminated = False
        self._refresh_live()
        self._check_visits()
        sample = self.point_channel.at(self._x, self._y, 0)
        self._sinr_meas = self._measure(sample.sinr_db)
        self._jammed_hist = [bool(sample.jammed.any())]
        self._sinr_hist = [self._sinr_meas]
        self._started = True
        self._done = False
        obs = self._observation(0.0)
        return obs, self._info(sample, 0.0)

    def step(self, action: Any) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        """Move one time step along the heading ``action``.

        Parameters
        ----------
        action : array_like of shape (2,)
            Heading vector; the move is ``step_m * min(1, |action|)`` along it
            (see the class notes).

        Returns
        -------
        observation : dict
        reward : float
            ``-(lambda_distance * moved_m + lambda_interference * I)``, ``I`` the
            felt interference (``sum_j I_j beta_j`` under gated jamming,
            ``sum_j I_j`` under physical jamming).
        terminated : bool
            The mission is complete and the UAV is home.
        truncated : bool
            ``max_steps`` reached first.
        info : dict
        """
        if self._done:
            raise RuntimeError(
                "step() called before reset() or after the episode ended; call reset()"
            )
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (2,):
            raise ValueError(f"action: expected a heading vector of shape (2,), got {a.shape}")
        ax, ay = float(a[0]), float(a[1])
        norm = math.hypot(ax, ay)
        if not math.isfinite(norm):
            raise ValueError(f"action: expected finite values, got {a.tolist()}")
        x0, y0 = self._x, self._y
        if norm > _HOLD_NORM:
            scale = self.step_m / max(norm, 1.0)
            width, height = self.area_m
            x = min(max(x0 + ax * scale, 0.0), width)
            y = min(max(y0 + ay * scale, 0.0), height)
            moved = math.hypot(x - x0, y - y0)
        else:
            x, y, moved = x0, y0, 0.0
        self._x, self._y = x, y
        t = self._step = self._step + 1
        self._traj.append((x, y))

        if t in self._events:
            self._refresh_live()
        if self._n_live and t >= self._next_visit_check:
            self._check_visits()

        sample = self.point_channel.at(x, y, t)
        effective = sample.effective_interference_w
        cost = self._lambda_distance * moved + self._lambda_interference * effective
        self._path_length_m += moved
        self._total_interference_w += effective
        self._objective += cost
        if sample.jammed.any():
            self._jammed_steps += 1
        if sample.sinr_db < self._min_sinr_db:
            self._min_sinr_db = sample.sinr_db
        if sample.sinr_db < self._sinr_min_db:
            self._violation_steps += 1

        previous = self._sinr_meas
        self._sinr_meas = self._measure(sample.sinr_db)
        self._jammed_hist.append(bool(sample.jammed.any()))
        self._sinr_hist.append(self._sinr_meas)
        terminated = (
            self._n_live == 0
            and t >= self._last_appear
            and math.hypot(x - self.start_xy[0], y - self.start_xy[1]) <= self._r_visit
        )
        truncated = not terminated and t >= self.max_steps
        self._terminated = terminated
        self._done = terminated or truncated
        obs = self._observation(self._sinr_meas - previous)
        return obs, -cost, terminated, truncated, self._info(sample, moved)

    def render(self) -> np.ndarray | None:
        """Draw the mission map: area, CBS, start, targets, path and jammer disks.

        Returns
        -------
        ndarray of shape (480, 480, 3), uint8, or None
            None unless ``render_mode == "rgb_array"``. The frame shows the
            true jammers: it is for people, not an observation for agents.
        """
        if self.render_mode != "rgb_array":
            return None
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
        from matplotlib.patches import Circle

        fig = Figure(figsize=(6, 6), dpi=80)
        canvas = FigureCanvasAgg(fig)
        ax = fig.add_axes((0.08, 0.08, 0.88, 0.88))
        width, height = self.area_m
        ax.set_xlim(0, width)
        ax.set_ylim(0, height)
        ax.set_aspect("equal")
        step = getattr(self, "_step", 0)
        for (jx, jy), jam in zip(
            self.point_channel.jammer_positions(step), self.scenario.jammers, strict=True
        ):
            active = step >= jam.active_from_step
            ax.add_patch(Circle((jx, jy), jam.radius_m, color="red", alpha=0.3 if active else 0.1))
        ax.plot(*self.scenario.base_station.position, "k^", markersize=9)
        ax.plot(*self.start_xy, "ks", markersize=7, fillstyle="none")
        if self._started:
            live = self._live.astype(bool)
            visited = self._visited
            traj = np.asarray(self._traj)
            ax.plot(traj[:, 0], traj[:, 1], "b-", linewidth=1.0)
            ax.plot(traj[-1, 0], traj[-1, 1], "bo", markersize=5)
        else:
            live = self._appear == 0
            visited = np.zeros_like(live)
        other = ~(live | visited)
        for mask, style in ((visited, "go"), (live, "mo"), (other, "o")):
            if mask.any():
                pts = self.targets_xy[mask]
                kwargs = {"color": "0.6"} if style == "o" else {}
                ax.plot(pts[:, 0], pts[:, 1], style, markersize=6, **kwargs)
        canvas.draw()
        return np.asarray(canvas.buffer_rgba())[..., :3].copy()

    # -------------------------------------------------------------- helpers

    def _measure(self, sinr_db: float) -> float:
        noisy = sinr_db
        if self.sinr_noise_db > 0.0:
            noisy += self.sinr_noise_db * float(self.np_random.standard_normal())
        return min(max(noisy, self.sinr_low_db), self.sinr_high_db)

    def _refresh_live(self) -> None:
        t = self._step
        self._live = ((self._appear <= t) & (t < self._vanish) & ~self._visited).astype(np.int8)
        self._n_live = int(self._live.sum())
        self._next_visit_check = t
        # Only vanish events change the missed set, and they all pass through here.
        gone = (self._vanish <= t) & ~self._visited
        self._missed = tuple(int(i) for i in np.flatnonzero(gone))

    def _check_visits(self) -> None:
        # Distances to the live unvisited targets; since a step moves at most
        # step_m, the next check can wait until the nearest could be reached.
        if not self._n_live:
            return
        idx = np.flatnonzero(self._live)
        d = np.hypot(self.targets_xy[idx, 0] - self._x, self.targets_xy[idx, 1] - self._y)
        hit = d <= self._r_visit
        if hit.any():
            for i in idx[hit][np.argsort(d[hit], kind="stable")]:
                self._visited[i] = True
                self._visit_order.append(int(i))
                self._live[i] = 0
            self._n_live -= int(hit.sum())
            d = d[~hit]
        if d.size:
            gap = (float(d.min()) - self._r_visit) / self.step_m
            self._next_visit_check = self._step + max(1, int(gap))
        else:
            self._next_visit_check = self._step + 1

    def _observation(self, dsinr_db: float) -> dict[str, np.ndarray]:
        return {
            "position": np.array([self._x, self._y]),
            "sinr_db": np.array([self._sinr_meas]),
            "dsinr_db": np.array([dsinr_db]),
            "live": self._live.copy(),
            "step": np.array([self._step], dtype=np.int64),
        }

    def _info(self, sample: PointSample, moved: float) -> dict[str, Any]:
        return {
            "step": self._step,
            "moved_m": moved,
            "sinr_true_db": sample.sinr_db,
            "interference_w": sample.interference_w.copy(),
            "jammed": sample.jammed.copy(),
            "effective_interference_w": sample.effective_interference_w,
            "visited": tuple(self._visit_order),
            "missed": self._missed,
        }

    # ------------------------------------------------------------ metrics

    @property
    def trajectory(self) -> np.ndarray:
        """Positions flown so far, shape (T + 1, 2): the start, then one per step."""
        if not self._started:
            raise RuntimeError("trajectory: call reset() first")
        return np.array(self._traj, dtype=np.float64)

    @property
    def jammed_history(self) -> np.ndarray:
        """True jammed flag (any jammer's gate) per trajectory point, shape (T + 1,).

        For metrics and run records only; agents must not read it.
        """
        if not self._started:
            raise RuntimeError("jammed_history: call reset() first")
        return np.array(self._jammed_hist, dtype=bool)

    @property
    def sinr_history(self) -> np.ndarray:
        """Measured SINR per trajectory point in dB, shape (T + 1,)."""
        if not self._started:
            raise RuntimeError("sinr_history: call reset() first")
        return np.array(self._sinr_hist, dtype=np.float64)

    @property
    def position(self) -> np.ndarray:
        """Current UAV position, shape (2,)."""
        return np.array([self._x, self._y])

    def action_towards(self, point: Any) -> np.ndarray:
        """Return the action that flies straight at ``point``, landing on it when within reach.

        Parameters
        ----------
        point : array_like of shape (2,)
            Ground position in metres.

        Returns
        -------
        ndarray of shape (2,), float64
            A unit heading when ``point`` is farther than ``step_m``, otherwise
            ``(point - position) / step_m`` (the exact remaining move); zeros
            at the point itself.
        """
        px, py = (float(v) for v in np.asarray(point, dtype=np.float64).reshape(2))
        dx, dy = px - self._x, py - self._y
        dist = math.hypot(dx, dy)
        scale = 1.0 / max(dist, self.step_m) if dist > 0.0 else 0.0
        return np.array([dx * scale, dy * scale])

    @property
    def visited(self) -> list[int]:
        """Indices of the targets visited so far, in visit order."""
        return list(self._visit_order)

    def run_metrics(self) -> dict[str, Any]:
        """Summarise the episode so far (the evaluation suite's per-mission numbers).

        Returns
        -------
        dict
            ``n_steps``; ``path_length_m`` (sum of the moves); the objective
            (5) terms summed over steps 1..T: ``total_interference_w``
            (the felt interference summed over steps, watts: ``sum_t sum_j I_j
            beta_j`` under gated jamming, ``sum_t sum_j I_j`` under physical
            jamming, docs/design.md, "Decisions on the paper's loose ends")
            and ``objective``
            (``lambda_1 path_length_m + lambda_2 total_interference_w``, minus
            the return); ``jammed_steps`` (steps with any beta_j = 1);
            ``completion_time_s`` (path length / speed, as docs/design.md,
            "Decisions on the paper's loose ends", defines it) and
            ``elapsed_s`` (steps times step duration, which also counts holds
            and short moves); ``visited`` (visit order), ``missed``
            (vanished unvisited), ``complete`` (the episode terminated);
            ``min_sinr_db`` and ``sinr_violation_steps`` (true SINR below
            ``sinr_min_db``, constraint (5d)) over steps 1..T.
        """
        if not self._started:
            raise RuntimeError("run_metrics: call reset() first")
        return {
            "n_steps": self._step,
            "path_length_m": self._path_length_m,
            "total_interference_w": self._total_interference_w,
            "objective": self._objective,
            "jammed_steps": self._jammed_steps,
            "completion_time_s": self._path_length_m / self._speed,
            "elapsed_s": self._step * self._dt,
            "visited": list(self._visit_order),
            "missed": list(self._missed),
            "complete": self._terminated,
            "min_sinr_db": self._min_sinr_db if self._step else math.nan,
            "sinr_violation_steps": self._violation_steps,
        }


if ENV_ID not in gym.registry:
    gym.register(id=ENV_ID, entry_point="gdbn.datasets.env:UavJammingEnv")
