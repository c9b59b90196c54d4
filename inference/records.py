"""Run records: what a flown mission leaves behind (schemas 1 and 2).

This module owns the public contract between policies (the active-inference
agent, the expert, Q-learning), the CLI, the evaluation suite and users'
scripts: one JSON document per flown mission. It validates on load and on
construction, and builds a record from a finished :class:`UavJammingEnv`
episode so that every policy's metrics are computed the same way.

Schema 2 adds what dynamic missions (targets that appear or vanish,
docs/design.md, "Worlds") need: ``knowledge``, the policy's log of what it
knew when (one entry per (re-)plan: step, events, position, live targets,
plan), and ``vanished`` / ``unreachable``, the targets that vanished before
they were visited (not counted in ``missed``) and those of them that
appeared too late to reach. A record is written with the lowest schema that
holds its content: one without any of these is schema 1, byte for byte as
before, so schema-1 readers keep reading every record of a mission without
target events; schema-1 files load unchanged.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    StrictBool,
    StrictFloat,
    StrictInt,
    ValidationError,
    model_validator,
)

from gdbn.datasets.scenario import _loc_to_path, _short, atomic_write_text

#: The newest run-record schema; :data:`RUN_SCHEMAS` lists every one this module reads.
RUN_SCHEMA_VERSION = 2
RUN_SCHEMAS = (1, 2)
#: The fields schema 2 adds; a record holding none of them is written as schema 1.
SCHEMA2_FIELDS = ("knowledge", "vanished", "unreachable")
# gdbn.datasets.expert.knowledge.EVENT_KINDS (a test checks they agree); spelt
# out so that reading a record never imports the expert (scipy and all).
EventKind = Literal["start", "appear", "vanish"]

Point = tuple[StrictFloat, StrictFloat]
NonNegFloat = Annotated[StrictFloat, Field(ge=0)]


class RunRecordError(ValueError):
    """A run-record file (or its jammer posterior) that does not satisfy its schema.

    Attributes
    ----------
    problems : list of str
        One line per problem, each naming the field path (``<file>`` for
        problems of the file itself) and the offending value.
    """

    def __init__(self, problems: list[str], source: str | None = None):
        self.problems = list(problems)
        self.source = source
        head = f"invalid run record{f' {source!r}' if source else ''}"
        super().__init__(head + ":\n" + "\n".join(f"  - {p}" for p in self.problems))


def _validation_problems(exc: ValidationError, prefix: str = "") -> list[str]:
    problems = []
    for err in exc.errors(include_url=False):
        path = _loc_to_path(err["loc"])
        msg = err["msg"]
        if err["type"] == "value_error" and not err["loc"]:
            # a cross-field check: its message already starts with the field's name
            problems.append(prefix + msg.removeprefix("Value error, "))
            continue
        if err["type"] == "extra_forbidden":
            msg = "unknown key (not part of run-record schemas 1 and 2)"
        elif err["type"] == "missing":
            msg = "missing required field"
        path = prefix + path if path != "<root>" else (prefix.rstrip(".") or path)
        problems.append(f"{path}: {msg}, got {_short(err.get('input'))}")
    return problems


class _Record(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class JammerEstimate(_Record):
    """theta* of one detected jammer (eq. 20) and the spread of its posterior."""

    position: Point
    radius_m: Annotated[StrictFloat, Field(gt=0)]
    power_w: Annotated[StrictFloat, Field(gt=0)]
    position_cov: tuple[Point, Point]


class Detection(_Record):
    """A jamming detection raised by the signal abnormality (eq. 18)."""

    step: Annotated[StrictInt, Field(ge=0)]
    position: Point


class TargetEvent(_Record):
    """One event of a knowledge entry: the start, or a target that appears or vanishes."""

    kind: EventKind
    target: Annotated[StrictInt, Field(ge=0)] | None = None

    @model_validator(mode="after")
    def _target_named(self) -> TargetEvent:
        if (self.kind == "start") != (self.target is None):
            raise ValueError(
                f"target: expected {'none' if self.kind == 'start' else 'a target index'} "
                f"for a {self.kind!r} event, got {self.target!r}"
            )
        return self


class KnowledgeEntry(_Record):
    """What a policy knew at one (re-)plan (schema 2; target indices are 0-based)."""

    step: Annotated[StrictInt, Field(ge=0)]
    events: Annotated[list[TargetEvent], Field(min_length=1)]
    position: Point
    live: list[Annotated[StrictInt, Field(ge=0)]]
    plan: list[Annotated[StrictInt, Field(ge=0)]]

    @model_validator(mode="after")
    def _plan_of_live(self) -> KnowledgeEntry:
        if len(set(self.plan)) != len(self.plan):
            raise ValueError(f"plan: expected each target once, got {self.plan}")
        if not set(self.plan) <= set(self.live):
            raise ValueError(
                f"plan: expected targets among the live ones {self.live}, got {self.plan}"
            )
        return self


class RunRecord(_Record):
    """One flown mission (schema 1, or 2 with a knowledge log or vanished targets).

    ``trajectory`` holds a point every ``step_m`` with start and end included;
    ``sinr_db`` (measured) and ``jammed`` (true, any jammer's gate) have one
    entry per trajectory point. Optional fields beyond the schema-1 core carry
    defaults, so older readers keep working. ``schema`` is the lowest
    version that holds the record's content (the default; see the module
    notes): 2 exactly when ``knowledge``, ``vanished`` or ``unreachable`` is
    not empty.
    """

    schema_: StrictInt = Field(RUN_SCHEMA_VERSION, alias="schema")
    policy: Annotated[str, Field(min_length=1)]
    scenario: str
    seed: Annotated[StrictInt, Field(ge=0)]
    visited: list[Annotated[StrictInt, Field(ge=0)]]
    trajectory: list[Point]
    sinr_db: list[StrictFloat | None]
    jammed: list[StrictBool]
    total_interference_w: NonNegFloat
    jammed_steps: Annotated[StrictInt, Field(ge=0)]
    path_length_m: NonNegFloat
    completion_time_s: NonNegFloat
    jammer_estimates: list[JammerEstimate] = []
    detections: list[Detection] = []
    wall_time_s: NonNegFloat
    # optional extensions (schema 1 allows optional fields with defaults)
    complete: StrictBool = True
    missed: list[StrictInt] = []
    dropped_observations: Annotated[StrictInt, Field(ge=0)] = 0
    versions: dict[str, str] = {}
    extra: dict[str, Any] = {}
    # schema 2
    knowledge: list[KnowledgeEntry] = []
    vanished: list[Annotated[StrictInt, Field(ge=0)]] = []
    unreachable: list[Annotated[StrictInt, Field(ge=0)]] = []

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, populate_by_name=True)

    @model_validator(mode="before")
    @classmethod
    def _lowest_schema(cls, data: Any) -> Any:
        # no "schema" given: the lowest schema that holds the content
        if isinstance(data, dict) and "schema" not in data and "schema_" not in data:
            data = {**data, "schema": 2 if any(data.get(n) for n in SCHEMA2_FIELDS) else 1}
        return data

    def model_post_init(self, __context: Any) -> None:
        """Check the schema version, the per-point list lengths and the target outcomes."""
        if self.schema_ not in RUN_SCHEMAS:
            raise ValueError(f"schema: expected one of {list(RUN_SCHEMAS)}, got {self.schema_}")
        used = [name for name in SCHEMA2_FIELDS if getattr(self, name)]
        if self.schema_ == 1 and used:
            raise ValueError(f"schema: {', '.join(used)} need schema 2, got schema 1")
        if self.schema_ == 2 and not used:
            # one document, one version: a record schema-1 readers can read is schema 1
            raise ValueError(
                "schema: expected 1 for a record without knowledge, vanished or unreachable "
                "targets, got 2"
            )
        self._check_targets()
        n = len(self.trajectory)
        for name in ("sinr_db", "jammed"):
            if len(getattr(self, name)) != n:
                raise ValueError(
                    f"{name}: expected one entry per trajectory point ({n}), "
                    f"got {len(getattr(self, name))}"
                )

    def _check_targets(self) -> None:
        if not set(self.unreachable) <= set(self.vanished):
            raise ValueError(
                f"unreachable: expected a subset of vanished {self.vanished}, "
                f"got {self.unreachable}"
            )
        for name in ("vanished", "missed"):
            both = sorted(set(getattr(self, name)) & set(self.visited))
            if both:
                raise ValueError(f"{name}: targets {both} are also in visited")
        if set(self.vanished) & set(self.missed):
            raise ValueError(
                f"missed: a vanished target is not a miss, got {sorted(set(self.missed))} "
                f"with vanished {self.vanished}"
            )
        steps = [entry.step for entry in self.knowledge]
        if steps and (steps[0] != 0 or any(b <= a for a, b in zip(steps, steps[1:]))):
            raise ValueError(
                f"knowledge: expected steps increasing from 0, got {steps}"
            )

    def to_dict(self) -> dict[str, Any]:
        """Return the record as a JSON-compatible dict (with ``schema``).

        A schema-1 record leaves out the schema-2 fields (all empty), so its
        document is exactly what schema-1 readers expect.
        """
        exclude = set(SCHEMA2_FIELDS) if self.schema_ == 1 else None
        return self.model_dump(mode="json", by_alias=True, exclude=exclude)

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the record as JSON, atomically."""
        path = Path(path)
        atomic_write_text(path, json.dumps(self.to_dict(), separators=(",", ":")) + "\n")
        return path

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> RunRecord:
        """Read and validate a record.

        Raises
        ------
        RunRecordError
            If the file is missing, unreadable, not UTF-8, not JSON or breaks
            its schema (1 or 2); the message lists every problem with its
            field path.
        """
        path = Path(path)
        source = str(path)
        try:
            raw = path.read_bytes()
        except FileNotFoundError:
            raise RunRecordError([f"<file>: no such file {source!r}"], source) from None
        except IsADirectoryError:
            raise RunRecordError(
                [f"<file>: {source!r} is a directory, expected a run record (.json)"], source
            ) from None
        except OSError as exc:
            raise RunRecordError(
                [f"<file>: cannot read {source!r}: {exc.strerror or exc}"], source
            ) from None
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise RunRecordError(
                [f"<file>: not valid UTF-8 (byte {exc.start}: {raw[exc.start : exc.start + 1]!r})"],
                source,
            ) from None
        try:
            # NaN and infinities parse (log-weights of dead particles are -Infinity);
            # the typed fields reject them.
            data = json.loads(text)
        except RecursionError:
            raise RunRecordError(["<file>: nesting too deep"], source) from None
        except json.JSONDecodeError as exc:
            raise RunRecordError(
                [f"<file>: invalid JSON at line {exc.lineno} column {exc.colno}: {exc.msg}"],
                source,
            ) from None
        except ValueError as exc:  # e.g. an integer of more than 4300 digits
            raise RunRecordError([f"<file>: {exc}"], source) from None
        try:
            return cls.model_validate(data)
        except ValidationError as exc:
            raise RunRecordError(_validation_problems(exc), source) from None
        except RecursionError:
            raise RunRecordError(["<file>: nesting too deep"], source) from None

    def posterior_trackers(self) -> list[dict[str, Any]]:
        """Return the jammer posterior of ``extra["posterior"]``, checked.

        Each tracker needs ``xy``, ``radius_m``, ``power_w`` and
        ``log_weights`` of one common length (at least one particle), finite
        particles and at least one finite log-weight (``-inf`` marks a dead
        particle; NaN and ``+inf`` are refused).

        Returns
        -------
        list of dict
            The trackers, as stored.

        Raises
        ------
        RunRecordError
            If the record holds no posterior or a malformed one; the message
            names the field, e.g. ``extra.posterior.trackers[0].log_weights``.
        """
        posterior = self.extra.get("posterior", {})
        if not isinstance(posterior, dict):
            raise RunRecordError(
                [
                    f"extra.posterior: expected an object with a 'trackers' list, "
                    f"got {_short(posterior)}"
                ]
            )
        trackers = posterior.get("trackers", [])
        if not isinstance(trackers, list):
            raise RunRecordError(
                [f"extra.posterior.trackers: expected a list, got {_short(trackers)}"]
            )
        if not trackers:
            raise RunRecordError(
                [
                    "extra.posterior.trackers: the record holds no jammer posterior (empty); "
                    "only runs of the bai policy that met a jammer have one"
                ]
            )
        problems = []
        for i, tracker in enumerate(trackers):
            try:
                _TrackerDump.model_validate(tracker)
            except ValidationError as exc:
                problems += _validation_problems(exc, f"extra.posterior.trackers[{i}].")
        if problems:
            raise RunRecordError(problems)
        return trackers


FiniteFloat = Annotated[StrictFloat, Field(allow_inf_nan=False)]
FinitePositive = Annotated[StrictFloat, Field(gt=0, allow_inf_nan=False)]


class _HistoryDump(BaseModel):
    model_config = ConfigDict(extra="allow", allow_inf_nan=True)

    step: Annotated[StrictInt, Field(ge=0)]
    mean: Annotated[list[StrictFloat], Field(min_length=2)]
    ess: StrictFloat


class _TrackerDump(BaseModel):
    """One tracker of ``extra["posterior"]`` as the agent's ``posterior_dump`` writes it."""

    model_config = ConfigDict(extra="allow", allow_inf_nan=True)

    xy: list[tuple[FiniteFloat, FiniteFloat]]
    radius_m: list[FinitePositive]
    power_w: list[FinitePositive]
    log_weights: Annotated[list[StrictFloat], Field(min_length=1)]
    history: list[_HistoryDump] = []

    @model_validator(mode="after")
    def _consistent(self) -> _TrackerDump:
        n = len(self.log_weights)
        for name in ("xy", "radius_m", "power_w"):
            if len(getattr(self, name)) != n:
                raise ValueError(
                    f"{name}: expected one entry per particle ({n}, as log_weights), "
                    f"got {len(getattr(self, name))}"
                )
        if any(w != w or w == float("inf") for w in self.log_weights):
            raise ValueError("log_weights: NaN or +inf is not a log-weight")
        if all(w == float("-inf") for w in self.log_weights):
            raise ValueError("log_weights: every particle has weight 0 (all -inf)")
        return self


def library_versions() -> dict[str, str]:
    """Versions of the libraries that determine a run's numbers."""
    import numpy
    import torch

    import gdbn

    out = {"gdbn": gdbn.__version__, "torch": torch.__version__, "numpy": numpy.__version__}
    try:
        import pyro

        out["pyro"] = pyro.__version__
    except ImportError:  # pragma: no cover
        pass
    return out


def record_from_env(
    env: Any,
    *,
    policy: str,
    sinr_db: list[float | None],
    wall_time_s: float,
    jammer_estimates: list[dict] | None = None,
    detections: list[dict] | None = None,
    dropped_observations: int = 0,
    extra: dict[str, Any] | None = None,
    knowledge: list[dict] | None = None,
) -> RunRecord:
    """Build a run record from a finished :class:`~gdbn.datasets.env.UavJammingEnv` episode.

    Parameters
    ----------
    env : UavJammingEnv or a wrapper of it
        After the episode; its ``trajectory`` and ``run_metrics()`` are used.
    policy : str
        Policy name (``"bai"``, ``"expert"``, ``"qlearning"``, ...).
    sinr_db : list of float
        Measured SINR, one per trajectory point (``None`` for a dropped sample).
    wall_time_s : float
        Wall-clock time the policy took.
    knowledge : list of dict, optional
        The policy's knowledge log (schema 2), e.g. the expert's
        ``[entry.to_dict() for entry in demonstration.knowledge]``.

    Notes
    -----
    On a mission with target events, the targets that vanished unvisited go
    to ``vanished`` (and, if they appeared too late to reach, to
    ``unreachable``: :func:`~gdbn.datasets.expert.knowledge.target_outcomes`),
    not to ``missed``; that makes the record schema 2.
    """
    from gdbn.datasets.expert.knowledge import has_target_events, target_outcomes

    base = env.unwrapped
    metrics = base.run_metrics()
    vanished, unreachable = (), ()
    if has_target_events(base.scenario):
        vanished, unreachable = target_outcomes(
            base.scenario, base.trajectory, metrics["visited"]
        )
    traj = [(float(x), float(y)) for x, y in base.trajectory]
    jammed = [bool(j) for j in base.jammed_history]
    return RunRecord(
        policy=policy,
        scenario=base.scenario.name,
        seed=int(base.scenario.seed),
        visited=[int(i) for i in metrics["visited"]],
        trajectory=traj,
        sinr_db=[None if v is None else float(v) for v in sinr_db],
        jammed=jammed,
        total_interference_w=float(metrics["total_interference_w"]),
        jammed_steps=int(metrics["jammed_steps"]),
        path_length_m=float(metrics["path_length_m"]),
        completion_time_s=float(metrics["completion_time_s"]),
        jammer_estimates=jammer_estimates or [],
        detections=detections or [],
        wall_time_s=float(wall_time_s),
        complete=bool(metrics["complete"]),
        missed=[int(i) for i in metrics["missed"] if i not in vanished],
        dropped_observations=int(dropped_observations),
        versions=library_versions(),
        extra=extra or {},
        knowledge=knowledge or [],
        vanished=list(vanished),
        unreachable=list(unreachable),
    )
