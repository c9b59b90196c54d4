"""Evaluation suites: their schema (1), parsing and the flights they plan.

This module owns what a suite of ``gdbn evaluate`` is: the TOML schema
(:class:`Suite` and its points, checks, agent and episode options, validated
by pydantic with errors naming the field), :func:`load_suite` /
:func:`parse_suite`, the per-point metrics a check may name, and
:func:`plan_tasks` (every flight of a suite in result order, with its
scenario seed). :mod:`gdbn.inference.evaluation` runs the flights.
"""

from __future__ import annotations

import os
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    StrictFloat,
    StrictInt,
    StrictStr,
    ValidationError,
    model_validator,
)

from gdbn.datasets.scenario import _loc_to_path, _short

__all__ = [
    "BUILTIN_SUITES",
    "COMPARATORS",
    "POLICIES",
    "RL_POLICIES",
    "EvaluationError",
    "Suite",
    "load_suite",
    "parse_suite",
    "plan_tasks",
]

SUITE_SCHEMA = 1
# ppo and dqn come last so the other policies keep their bootstrap seeds
POLICIES = ("expert", "bai", "qlearning", "qlearning_insitu", "unaware", "ppo", "dqn")
# Q-learning policies and the training they force (None: the suite's [qlearning] decides).
Q_POLICIES = {"qlearning": None, "qlearning_insitu": "in_situ"}
# Deep-RL baselines (gdbn.inference.rl): each flies a bundle of `gdbn rl train`.
RL_POLICIES = ("ppo", "dqn")
# the learned baselines every other policy's interference is compared with
COMPARATORS = (*Q_POLICIES, *RL_POLICIES)
REFERENCE_POLICY = "unaware"
SUITE_DIR = Path(__file__).with_name("suites")
BUILTIN_SUITES = tuple(sorted(p.stem for p in SUITE_DIR.glob("*.toml")))
MAX_SUITE_BYTES = 1 << 20
SEED_STRIDE = 1000

Name = Annotated[StrictStr, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.-]+$")]
PolicyName = Literal["expert", "bai", "qlearning", "qlearning_insitu", "unaware", "ppo", "dqn"]


# Per-point metrics: name -> kind. "mean" metrics average a row column with a
# t interval; "pooled" ones are pooled over the point's scenarios; "world"
# ones (gdbn.inference.evaluation_summary._world_point_metrics) appear only at
# points that draw from a world file.
_POINT_METRICS: dict[str, str] = {
    "total_interference_w": "mean",
    "completion_time_s": "mean",
    "path_length_m": "mean",
    "jammed_steps": "mean",
    "complete": "mean",
    "detections": "mean",
    "n_estimates": "mean",
    "n_encountered": "mean",
    "wall_time_s": "mean",
    "learning_interference_w": "mean",
    "time_ratio_vs_expert": "mean",
    "interference_reduction_pooled": "pooled",
    "interference_ratio_vs_qlearning": "pooled",
    "interference_ratio_vs_qlearning_insitu": "pooled",
    "interference_ratio_vs_qlearning_insitu_learning": "pooled",
    "interference_ratio_vs_ppo": "pooled",
    "interference_ratio_vs_dqn": "pooled",
    "loc_rmse_m": "pooled",
    "loc_rmse_posterior_mean_m": "pooled",
    # beside the RMSE over matched jammers: what it leaves out, and the agent's own limit
    "n_jammers_missed": "mean",
    "n_spurious": "mean",
    "loc_missed_fraction": "pooled",
    "loc_spread_rms_m": "pooled",
    "loc_coverage_90": "pooled",
    # summarised at points that name a world (the paper's points keep their summary):
    # what the worlds suite checks (issue 13's done-when lines)
    "objective": "world",
    "reachable_missed": "world",
    "objective_ratio_vs_expert": "world",
    "below_floor_share": "world",
    "below_floor_excess_vs_expert": "world",
    "false_detections_per_km": "world",
}


class EvaluationError(ValueError):
    """A suite, model or output directory that an evaluation cannot use.

    Attributes
    ----------
    problems : list of str
        One line per problem, each naming the field and the offending value.
    """

    def __init__(self, problems: list[str] | str, source: str | None = None):
        self.problems = [problems] if isinstance(problems, str) else list(problems)
        self.source = source
        if len(self.problems) == 1 and source is None:
            super().__init__(self.problems[0])
        else:
            head = f"invalid suite{f' {source}' if source else ''}"
            super().__init__(head + ":\n" + "\n".join(f"  - {p}" for p in self.problems))


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)


class AgentOptions(_Strict):
    """Options of the active-inference agent (``bai``)."""

    n_particles: Annotated[StrictInt, Field(ge=10, le=100_000)] = 1000
    seed: Annotated[StrictInt, Field(ge=0, le=2**32 - 1)] = 0


class EpisodeSpec(_Strict):
    """Which agent flight the Fig. 3-style episode plot shows."""

    point: Name
    seed_index: Annotated[StrictInt, Field(ge=0)] = 0


class Check(_Strict):
    """A claim checked at every point: ``metric(policy) op value``."""

    policy: PolicyName
    metric: Name
    op: Literal["<=", ">="]
    value: StrictFloat | StrictInt
    label: StrictStr = ""
    # a target is aimed at (a miss is reported); a requirement must hold
    target: bool = False
    # the points it is checked at (None: every point where the metric exists)
    points: Annotated[list[Name], Field(min_length=1)] | None = None


class PointSpec(_Strict):
    """One point of a sweep: a scenario generator with seeds, or scenario files.

    A generator point draws from the paper's world, or from ``world`` (a
    world file relative to the suite file, docs/design.md, "Worlds");
    ``policies`` narrows the suite's policies at this point.
    """

    name: Name
    sweep: Name = "custom"
    regions: Annotated[StrictInt, Field(ge=1, le=200)] | None = None
    jammers: Annotated[StrictInt, Field(ge=0, le=50)] | None = None
    seeds: Annotated[list[Annotated[StrictInt, Field(ge=0, le=2**63 - 1)]],
                     Field(min_length=1, max_length=SEED_STRIDE)] | None = None
    files: Annotated[list[StrictStr], Field(min_length=1, max_length=SEED_STRIDE)] | None = None
    x: StrictFloat | StrictInt | None = None
    # the world file the generator draws from (relative to the suite file); None: the paper's
    world: Annotated[StrictStr, Field(min_length=1)] | None = None
    # a subset of the suite's policies flown at this point (None: all of them)
    policies: Annotated[list[PolicyName], Field(min_length=1)] | None = None

    @model_validator(mode="after")
    def _one_source(self) -> PointSpec:
        if self.files is not None:
            if (self.regions is not None or self.jammers is not None or self.seeds is not None
                    or self.world is not None):
                raise ValueError(
                    "give either files or a generator (regions, jammers, seeds, world), "
                    "not both"
                )
        elif self.regions is None or self.jammers is None:
            missing = [k for k in ("regions", "jammers") if getattr(self, k) is None]
            raise ValueError(f"a generator point needs regions and jammers; missing {missing}")
        return self


class Suite(_Strict):
    """An evaluation suite (schema 1); see ``inference/suites/paper.toml``."""

    schema_: StrictInt = Field(SUITE_SCHEMA, alias="schema")
    name: Name
    description: StrictStr = ""
    policies: Annotated[list[PolicyName], Field(min_length=1)]
    seeds_per_point: Annotated[StrictInt, Field(ge=1, le=SEED_STRIDE)] = 20
    seed_base: Annotated[StrictInt, Field(ge=0, le=2**62)] = 1_000_000
    agent: AgentOptions = AgentOptions()
    qlearning: dict[str, Any] = {}
    # [rl]: policy -> bundle directory of `gdbn rl train` (relative: to the suite's folder);
    # `gdbn evaluate --rl-model ppo=DIR` overrides
    rl: dict[Literal["ppo", "dqn"], Annotated[StrictStr, Field(min_length=1)]] = {}
    # [rl_points.POINT]: policy -> bundle flying ppo/dqn at that point only (over [rl])
    rl_points: dict[Name, dict[Literal["ppo", "dqn"],
                               Annotated[StrictStr, Field(min_length=1)]]] = {}
    # [models]: point -> world-model bundle flying bai there (relative: to the suite's
    # folder); `gdbn evaluate --model POINT=DIR` overrides, a plain --model DIR is the default
    models: dict[Name, Annotated[StrictStr, Field(min_length=1)]] = {}
    episode: EpisodeSpec | None = None
    checks: list[Check] = []
    points: Annotated[list[PointSpec], Field(min_length=1, max_length=1000)]
    # where relative scenario files are looked up (the suite file's folder)
    base_dir: StrictStr = "."

    model_config = ConfigDict(
        extra="forbid", allow_inf_nan=False, frozen=True, populate_by_name=True
    )

    @model_validator(mode="after")
    def _consistent(self) -> Suite:
        problems = []
        if self.schema_ != SUITE_SCHEMA:
            problems.append(f"schema: expected {SUITE_SCHEMA}, got {self.schema_}")
        if len(set(self.policies)) != len(self.policies):
            problems.append(f"policies: each policy at most once, got {self.policies}")
        names = [p.name for p in self.points]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            problems.append(f"points: point names must be unique, repeated {dup}")
        if self.episode is not None:
            if self.episode.point not in names:
                problems.append(
                    f"episode.point: expected one of {names}, got {self.episode.point!r}"
                )
            elif "bai" not in self.policies:
                problems.append(
                    "episode: the episode plot shows a bai flight; add 'bai' to policies"
                )
            else:
                point = self.points[names.index(self.episode.point)]
                n = self.n_scenarios(point)
                if self.episode.seed_index >= n:
                    problems.append(
                        f"episode.seed_index: expected < {n} (scenarios of point "
                        f"{point.name!r}), got {self.episode.seed_index}"
                    )
        if self.qlearning:
            from gdbn.inference.qlearning import DEFAULT_HYPERPARAMS

            unknown = sorted(set(self.qlearning) - set(DEFAULT_HYPERPARAMS))
            if unknown:
                problems.append(
                    f"qlearning: unknown hyper-parameter(s) {unknown}; expected some of "
                    f"{sorted(DEFAULT_HYPERPARAMS)}"
                )
            else:
                from gdbn.inference.qlearning import QLearningAgent

                try:  # the values too, before any flight starts
                    QLearningAgent(**{**DEFAULT_HYPERPARAMS, **self.qlearning})._validate_params()
                except (TypeError, ValueError) as exc:
                    problems.append(f"qlearning: {exc}")
        for table in ("models", "rl_points"):
            unknown = sorted(set(getattr(self, table)) - set(names))
            if unknown:
                problems.append(f"{table}: unknown point(s) {unknown}; expected some of {names}")
        for k, point in enumerate(self.points):
            extra = sorted(set(point.policies or ()) - set(self.policies))
            if extra:
                problems.append(f"points[{k}].policies: {extra} not in the suite's policies "
                                f"{self.policies}")
        for i, c in enumerate(self.checks):
            if c.policy not in self.policies and c.policy != REFERENCE_POLICY:
                problems.append(f"checks[{i}].policy: {c.policy!r} is not in policies")
            stray = sorted(set(c.points or ()) - set(names))
            if stray:
                problems.append(f"checks[{i}].points: unknown point(s) {stray}; expected some "
                                f"of {names}")
            if c.metric not in _POINT_METRICS:
                problems.append(
                    f"checks[{i}].metric: expected one of {sorted(_POINT_METRICS)}, "
                    f"got {c.metric!r}"
                )
        if problems:
            raise ValueError("; ".join(problems))
        return self

    def n_scenarios(self, point: PointSpec) -> int:
        """Return how many scenarios a point flies."""
        if point.files is not None:
            return len(point.files)
        return len(point.seeds) if point.seeds is not None else self.seeds_per_point

    def flown_policies(self, point: PointSpec | None = None) -> list[str]:
        """Return the policies flown (at ``point``, default the suite's) plus the reference.

        The order is the fixed order of ``POLICIES``; the reference
        (``unaware``) is always flown.
        """
        chosen = self.policies if point is None or point.policies is None else point.policies
        return [p for p in POLICIES if p in chosen or p == REFERENCE_POLICY]

    def world_path(self, point: PointSpec) -> Path | None:
        """Return the world file a generator point draws from (None: the paper's world)."""
        return None if point.world is None else Path(self.base_dir) / point.world


# ------------------------------------------------------------------ loading


def _problems_of(exc: ValidationError) -> list[str]:
    problems = []
    for err in exc.errors(include_url=False):
        path = _loc_to_path(err["loc"])
        msg = err["msg"]
        if err["type"] == "extra_forbidden":
            msg = "unknown key (not part of suite schema 1)"
        elif err["type"] == "missing":
            msg = "missing required field"
        elif msg.startswith("Value error, "):
            msg = msg.removeprefix("Value error, ")
        problems.append(f"{path}: {msg}, got {_short(err.get('input'))}")
    return problems


def _resolve_suite_path(suite: str | os.PathLike[str]) -> Path:
    text = os.fspath(suite)
    if text in BUILTIN_SUITES:
        return SUITE_DIR / f"{text}.toml"
    path = Path(text)
    if path.suffix.lower() != ".toml":
        raise EvaluationError(
            f"suite: expected a built-in suite ({', '.join(BUILTIN_SUITES)}) or a .toml file, "
            f"got {text!r}"
        )
    if not path.is_file():
        raise EvaluationError(f"suite: no such suite file {text!r}")
    return path


def parse_suite(data: Any, source: str | None = None, base_dir: str | os.PathLike = ".") -> Suite:
    """Validate a suite given as a dict (parsed TOML); errors name the field.

    Raises
    ------
    EvaluationError
    """
    if not isinstance(data, dict):
        raise EvaluationError([f"<root>: expected a table, got {type(data).__name__}"], source)
    if "base_dir" in data:
        raise EvaluationError(["base_dir: set from the suite file's location, not in the file"],
                              source)
    try:
        suite = Suite.model_validate({**data, "base_dir": str(base_dir)})
    except ValidationError as exc:
        raise EvaluationError(_problems_of(exc), source) from None
    problems = []
    for k, point in enumerate(suite.points):
        for i, name in enumerate(point.files or []):
            path = Path(suite.base_dir) / name
            if path.suffix.lower() not in (".json", ".toml"):
                problems.append(f"points[{k}].files[{i}]: expected a .json or .toml scenario, "
                                f"got {name!r}")
            elif not path.is_file():
                problems.append(f"points[{k}].files[{i}]: no such scenario file {str(path)!r}")
        problems += _world_problems(suite, k, point)
    if problems:
        raise EvaluationError(problems, source)
    return suite


def _world_problems(suite: Suite, k: int, point: PointSpec) -> list[str]:
    """Check that a point's world file exists and satisfies world schema 1."""
    path = suite.world_path(point)
    if path is None:
        return []
    if not path.is_file():
        return [f"points[{k}].world: no such world file {str(path)!r}"]
    from gdbn.datasets.world import WorldError, load_world

    try:
        load_world(path)
    except WorldError as exc:
        return [f"points[{k}].world: {str(path)!r} is not a valid world: " + "; ".join(
            exc.problems)]
    return []


def load_suite(suite: str | os.PathLike[str]) -> Suite:
    """Load a built-in suite by name (``paper``, ``smoke``, ``worlds``) or a suite TOML file.

    Raises
    ------
    EvaluationError
        If the name is unknown, the file unreadable or not TOML, or the suite
        breaks schema 1 (every problem listed with its field path).
    """
    path = _resolve_suite_path(suite)
    source = str(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise EvaluationError(f"suite: cannot read {source!r}: {exc.strerror}") from None
    if len(raw) > MAX_SUITE_BYTES:
        raise EvaluationError([f"<file>: larger than {MAX_SUITE_BYTES} bytes"], source)
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise EvaluationError([f"<file>: not valid UTF-8 (byte {exc.start})"], source) from None
    except tomllib.TOMLDecodeError as exc:
        raise EvaluationError([f"<file>: invalid TOML: {exc}"], source) from None
    except RecursionError:
        raise EvaluationError(["<file>: nesting too deep"], source) from None
    return parse_suite(data, source, base_dir=path.resolve().parent)


# ------------------------------------------------------------------ tasks


def plan_tasks(suite: Suite) -> list[dict[str, Any]]:
    """Every flight of a suite, in result order (point, scenario, policy)."""
    tasks = []
    for k, point in enumerate(suite.points):
        n = suite.n_scenarios(point)
        for i in range(n):
            world = suite.world_path(point)
            base = {
                "point": point.name,
                "point_index": k,
                "sweep": point.sweep,
                "x": float(point.x if point.x is not None else _default_x(point, k)),
                "seed_index": i,
            }
            if world is not None:  # absent otherwise, so the paper's tasks keep their keys
                base["world"] = str(world.resolve())
            if point.files is not None:
                base.update(file=str(Path(suite.base_dir) / point.files[i]), regions=None,
                            jammers=None, scenario_seed=None)
            else:
                seed = (point.seeds[i] if point.seeds is not None
                        else suite.seed_base + SEED_STRIDE * k + i)
                base.update(file=None, regions=point.regions, jammers=point.jammers,
                            scenario_seed=int(seed))
            for policy in suite.flown_policies(point):
                tasks.append({**base, "policy": policy, "id": f"{point.name}/{i:04d}-{policy}"})
    return tasks


def _default_x(point: PointSpec, k: int) -> float:
    if point.sweep == "regions" and point.regions is not None:
        return point.regions
    if point.sweep == "jammers" and point.jammers is not None:
        return point.jammers
    return k
