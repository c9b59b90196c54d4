"""The online Bayesian active inference agent (Section III-C).

This module owns :class:`ActiveInferenceAgent`, which flies a new mission with
only the fitted :class:`~gdbn.models.world.WorldModel`, the mission
information (targets, CBS, channel parameters) and its own SINR observations.
One loop ties the paper's four stages together:

1. **plan** - Dictionary 1 picks the region order ``w* = argmin A(w)``
   (eq. 17) over a bounded candidate set (model samples, 2-opt / relocation
   neighbours of the current plan, all preserving the flown prefix); the UAV
   re-plans when a target appears or vanishes and when a jammer estimate
   changes a leg's cost;
2. **detect** - Dictionary 3's streaming detector turns the SINR stream into
   the per-step abnormality A_t^sig (eq. 18) and raises detections;
3. **localise** - a Pyro particle system per jammer
   (:class:`~gdbn.inference.localisation.JammerLocaliser`) gives theta*
   (eqs. 19-20) and the weighted posterior;
4. **move** - Dictionary 2's token of theta*'s type supplies candidate
   evasive paths for the current leg; the one of least expected cost under
   the posterior (length plus the expected price of the disks, weighted as
   in objective (5): the geometric form of eq. 21 under the gated model,
   priced closed loop - a disk entered is detected at once and left, see
   ``exit_m``) is executed through the Kalman attractor (eq. 14). Legs with no
   jammer estimate near them fly the nominal word (straight). The cost is an
   expected free energy: that risk minus ``epistemic_weight`` times the
   expected information the path's jammed/clear observations bring about
   the posteriors (:mod:`gdbn.inference.agent.information`, which also adds
   skims and aimed touches of the estimated disks to the candidates).

The agent never reads the scenario's jammers: it builds its own view of the
world from the scenario with the jammer list removed.

The agent is a scikit-learn estimator (``get_params`` / ``set_params`` /
:func:`sklearn.base.clone`); its settings are checked when it flies. The
flight itself is :func:`gdbn.inference.agent.loop.step` over the records of
:mod:`gdbn.inference.agent.state`, by stage: :mod:`~gdbn.inference.agent.belief`
(detect, localise), :mod:`~gdbn.inference.agent.planning` (eq. 17),
:mod:`~gdbn.inference.agent.legs` (move), priced by
:mod:`~gdbn.inference.agent.pricing` and :mod:`~gdbn.inference.agent.information`.
"""

from __future__ import annotations

import math
import numbers
import time
import warnings
from collections.abc import Iterable
from typing import Any

from sklearn.base import BaseEstimator, clone
from sklearn.utils import check_scalar

from gdbn.datasets.env import UavJammingEnv
from gdbn.datasets.scenario import Scenario
from gdbn.inference.agent.belief import jammer_estimates, posterior_dump
from gdbn.inference.agent.loop import fly_env
from gdbn.inference.agent.state import Mission, Settings
from gdbn.inference.records import RunRecord, record_from_env

__all__ = ["ActiveInferenceAgent"]


class ActiveInferenceAgent(BaseEstimator):
    """Fly missions by Bayesian active inference over a fitted world model.

    Parameters
    ----------
    world_model : WorldModel
        Fitted Dictionaries 1-3.
    n_particles : int
        Particles per jammer tracker.
    n_plan_samples : int
        Orders drawn from Dictionary 1's Pyro model per (re-)planning.
    plan_rounds : int
        Descent rounds of :meth:`PlanDictionary.select_plan`; with the samples
        and the current plan's neighbours this bounds the candidates scored
        per planning to about ``n_plan_samples + (1 + plan_rounds) * 3 M^2 / 2``
        for ``M`` nodes.
    scales : tuple of float
        Lateral scalings of the motion words (safety margins against an
        uncertain jammer position).
    replan_every : int
        While a jammer posterior is being updated, re-select the evasive word
        at most every this many steps (immediately on a new jammer).
    violation_cost_m : float
        Price, in metres of flight, of one expected metre inside a jamming
        disk on top of its interference cost: constraint (5d) made soft, so
        the agent prefers a detour of up to this many metres per metre of
        exposure avoided.
    switch_margin_m : float
        Hysteresis of the word choice: the rest of the evasive path being
        flown is kept unless another candidate is cheaper by this many metres
        (plus 2% of its cost), so near-equal detours do not alternate.
    rescue_after_steps, rescue_exposure_m : int, float
        After this many consecutive jammed steps, when every candidate of the
        words would still spend more than ``rescue_exposure_m`` expected
        metres inside the disks, the disks' tangent-arc paths (radial exit
        first) are scored too. A short chord through a disk is informative
        (a second boundary crossing away from the entry localises the jammer
        and shortens every later detour), a long one is not.
    exit_m : float or None
        Closed-loop pricing of the disks. Under the gated model the UAV
        knows it is inside a disk from the first jammed sample, so a path
        that enters the disk of a posterior particle is not flown through
        it: it costs ``exit_m`` metres inside (priced like ``violation_cost_m``
        plus the interference) and the detour from the entry point around
        that disk, once the jammer is known, instead of the rest of the path.
        The expected cost under the particles then rewards paths that skim
        an uncertain disk where most of the posterior lies clear of it (the
        observations they bring prune the arc-shaped posterior of a single
        boundary crossing) instead of clearing the whole arc. Metres inside
        from the start (the UAV jammed now) are priced per metre.
        None: the open-loop expected metres inside (every chord flown to its
        end) priced per metre, as before.
    skim_quantiles : tuple of float
        While a jammer posterior is spread (principal standard deviation
        above 5 m, e.g. the arc of one boundary crossing), the words are also
        placed, at the first of ``scales``, around the particles at these
        weighted quantiles along its principal axis: detours of graded depth
        into the uncertain disk, among which the closed-loop price
        (``exit_m``) finds the one worth its risk of a short re-entry. The
        posterior's modes and theta* alone offer only the shallowest and
        the deepest. Empty: none.
    inside_mass_min : float or None
        Consistency of the closed-loop price with the UAV's own jammed
        sample. While the UAV is jammed, a posterior that puts less than
        this mass on disks containing it (an overconfident patch just beside
        the true disk, the jam left as an outlier) would price the path
        hugging that patch as clear and the UAV would fly along the inside of
        the true disk. The disks of the most plausible threat (most mass
        containing the UAV, else the nearest boundary) are then grown to
        contain the UAV ``exit_m`` (at least one step) deep, the least change
        of the posterior that agrees with the jammed sample: every metre
        until the UAV is clear of them is priced as inside. Such samples are
        remembered while the posterior still misses them, so the disk the
        UAV has just left is not re-entered at the price of a clear path.
        Closed-loop pricing only (ignored when ``exit_m`` is None). None: off.
    epistemic_weight : float
        Metres of flight one nat of expected information about a jammer
        posterior is worth: each candidate's cost is its risk (eq. 21) minus
        this times its expected information gain (the entropy of the
        jammed/clear pattern it would observe under the weighted particles,
        :func:`~gdbn.inference.agent.information.expected_information_gain`),
        the expected free energy of the path, and the candidates gain the
        information-seeking probes (skims just outside the estimated disk,
        touches aimed ``probe_angle_deg`` along its boundary from the first
        contact). 0: the risk alone and no probes (the flights of before).
        The default, 60 m/nat, is chosen by ``benchmarks/sweep_efe.py`` on
        tuning seeds 500000+: over 0, 3, 10, 30, 60, 120 it takes theta*'s
        RMSE from 10.1 m to 1.4 m at an interference reduction of 0.977
        (0.980 at 0) and a time ratio of 1.028 (1.034 at 0); 120 gains
        0.4 m more for 0.003 of reduction.
    probe_angle_deg : float
        Angle, seen from theta*, between the first boundary contact and the
        aimed touch of a probe (both ways round). 0: skims only.
    seed : int
        Seed of the particle systems and the plan samples.

    Notes
    -----
    The constructor only stores its arguments (scikit-learn's convention);
    they are checked by :meth:`fly`, which raises a ``TypeError`` or
    ``ValueError`` naming the setting. :func:`sklearn.base.clone` copies the
    settings and shares the fitted ``world_model`` (the agent's read-only
    input, not a hyper-parameter).
    """

    def __init__(
        self,
        world_model: Any,
        *,
        n_particles: int = 1000,
        n_plan_samples: int = 16,
        plan_rounds: int = 2,
        scales: tuple[float, ...] = (1.05, 1.2, 1.4, 1.7),
        replan_every: int = 4,
        violation_cost_m: float = 50.0,
        switch_margin_m: float = 10.0,
        rescue_after_steps: int = 10,
        rescue_exposure_m: float = 2.0,
        exit_m: float | None = 2.0,
        skim_quantiles: tuple[float, ...] = (0.1, 0.3, 0.5, 0.7, 0.9),
        inside_mass_min: float | None = 0.5,
        epistemic_weight: float = 60.0,
        probe_angle_deg: float = 5.0,
        seed: int = 0,
    ):
        self.world_model = world_model
        self.n_particles = n_particles
        self.n_plan_samples = n_plan_samples
        self.plan_rounds = plan_rounds
        self.scales = scales
        self.replan_every = replan_every
        self.violation_cost_m = violation_cost_m
        self.switch_margin_m = switch_margin_m
        self.rescue_after_steps = rescue_after_steps
        self.rescue_exposure_m = rescue_exposure_m
        self.exit_m = exit_m
        self.skim_quantiles = skim_quantiles
        self.inside_mass_min = inside_mass_min
        self.epistemic_weight = epistemic_weight
        self.probe_angle_deg = probe_angle_deg
        self.seed = seed

    def __sklearn_clone__(self) -> ActiveInferenceAgent:
        """Return an unflown copy of the settings that shares the fitted world model.

        Deep-copying the world model would duplicate the fitted dictionaries,
        and cloning it as an estimator would unfit it; the agent only reads it.
        """
        params = self.get_params(deep=False)
        world = params.pop("world_model")
        return type(self)(world, **{k: clone(v, safe=False) for k, v in params.items()})

    def flight_settings(self) -> Settings:
        """Check the settings and return them as a flight reads them.

        Returns
        -------
        Settings
            The frozen record :func:`gdbn.inference.agent.loop.step` takes.

        Raises
        ------
        TypeError, ValueError
            Naming the setting, what was expected and what was given.
        """
        wm = self.world_model
        if not all(hasattr(wm, part) for part in ("plan", "motion", "signal")):
            raise TypeError(
                "world_model: expected a fitted WorldModel (with plan, motion and signal "
                f"dictionaries); got {type(wm).__name__}"
            )
        ints = {"n_particles": 1, "n_plan_samples": 1, "plan_rounds": 0, "replan_every": 1,
                "rescue_after_steps": 0, "seed": 0}
        for name, low in ints.items():
            check_scalar(getattr(self, name), name, numbers.Integral, min_val=low)
        for name in ("violation_cost_m", "switch_margin_m", "rescue_exposure_m",
                     "epistemic_weight", "probe_angle_deg"):
            check_scalar(getattr(self, name), name, numbers.Real, min_val=0.0)
        if self.exit_m is not None:
            check_scalar(self.exit_m, "exit_m", numbers.Real, min_val=0.0)
        if self.inside_mass_min is not None:
            check_scalar(self.inside_mass_min, "inside_mass_min", numbers.Real,
                         min_val=0.0, max_val=1.0)
        scales = _reals(self.scales, "scales", low=0.0, include_low=False)
        if not scales:
            raise ValueError("scales: expected at least one lateral scaling; got none")
        skim = _reals(self.skim_quantiles, "skim_quantiles", low=0.0, high=1.0)
        return Settings(
            world_model=wm, n_particles=self.n_particles, n_plan_samples=self.n_plan_samples,
            plan_rounds=self.plan_rounds, scales=scales, replan_every=self.replan_every,
            violation_cost_m=self.violation_cost_m, switch_margin_m=self.switch_margin_m,
            rescue_after_steps=self.rescue_after_steps, rescue_exposure_m=self.rescue_exposure_m,
            exit_m=self.exit_m, skim_quantiles=skim, inside_mass_min=self.inside_mass_min,
            epistemic_weight=self.epistemic_weight, probe_angle_deg=self.probe_angle_deg,
            seed=self.seed,
        )

    def _settings_record(self, settings: Settings) -> dict[str, Any]:
        """Return the settings as recorded in every run record's ``extra["agent"]``."""
        return {
            "seed": settings.seed,
            "n_particles": settings.n_particles,
            "n_plan_samples": settings.n_plan_samples,
            "plan_rounds": settings.plan_rounds,
            "scales": list(settings.scales),
            "replan_every": settings.replan_every,
            "violation_cost_m": settings.violation_cost_m,
            "switch_margin_m": settings.switch_margin_m,
            "rescue_after_steps": settings.rescue_after_steps,
            "rescue_exposure_m": settings.rescue_exposure_m,
            "exit_m": settings.exit_m,
            "skim_quantiles": list(settings.skim_quantiles),
            "inside_mass_min": settings.inside_mass_min,
            "epistemic_weight": settings.epistemic_weight,
            "probe_angle_deg": settings.probe_angle_deg,
        }

    # ------------------------------------------------------------------ fly

    def fly(self, source: Scenario | Any) -> RunRecord:
        """Fly one mission and return its run record.

        Parameters
        ----------
        source : Scenario or UavJammingEnv
            The mission. From an environment only what it exposes is used
            (positions, SINR observations, live targets) plus the mission
            information without jammers.

        Returns
        -------
        RunRecord
            With ``policy="bai"``, the detections, theta* of every tracked
            jammer and, in ``extra["posterior"]``, the particles, log-weights
            and update history for :func:`~gdbn.inference.diagnostics.to_inference_data`.
        """
        t0 = time.perf_counter()
        settings = self.flight_settings()
        if isinstance(source, Scenario):
            env = UavJammingEnv(source)
            scenario = source
        else:
            env = source
            scenario = env.unwrapped.scenario
        known = scenario.model_copy(update={"jammers": []})  # what the UAV may know
        obs, _ = env.reset(seed=int(scenario.seed))
        base = env.unwrapped
        mission = Mission.from_world(settings.world_model, known, base.start_xy, base.targets_xy)
        run = fly_env(env, obs, mission, settings)
        log = run.log
        if log.dropped:
            warnings.warn(
                f"sensor dropout: {log.dropped} non-finite SINR observation(s) were skipped "
                "(counted in the run record's dropped_observations)",
                RuntimeWarning,
                stacklevel=2,
            )
        # the estimates flush the localiser (the flush may merge trackers):
        # take them first, so that the posterior dump below lists the same
        # trackers in the same order (tracker i is the one of estimate i)
        estimates = jammer_estimates(run.belief)
        extra = {
            "agent": self._settings_record(settings),
            "order": run.plan.flown_order,
            "plans": log.n_plans,
            "candidates_scored": log.candidates_scored,
            "stalls": log.stalls,
            "posterior": posterior_dump(run.belief),
            # the weighted posterior means (the MMSE estimates), beside theta*
            "jammer_posterior_means": [
                [float(v) for v in e["position_mean"]] for e in run.belief.localiser.estimates()
            ],
            "abnormality": [None if not math.isfinite(a) else float(a) for a in log.abnormality],
        }
        return record_from_env(
            env,
            policy="bai",
            sinr_db=log.sinr_db,
            wall_time_s=time.perf_counter() - t0,
            jammer_estimates=estimates,
            detections=log.detections,
            dropped_observations=log.dropped,
            extra=extra,
        )



def _reals(
    values: Any, name: str, *, low: float, high: float | None = None, include_low: bool = True
) -> tuple[float, ...]:
    """Return ``values`` as a tuple, each checked to be a real in range (error naming ``name``)."""
    if isinstance(values, (str, bytes)) or not isinstance(values, Iterable):
        raise TypeError(f"{name}: expected a sequence of numbers; got {values!r}")
    out = tuple(values)
    bounds = "both" if include_low else "right"
    if high is None:
        bounds = "left" if include_low else "neither"
    for v in out:
        check_scalar(v, name, numbers.Real, min_val=low, max_val=high, include_boundaries=bounds)
    return out
