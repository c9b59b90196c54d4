"""World files: the validated description of the world missions are drawn from (schema 1).

This module owns the world schema: the sections a scenario shares with every
mission of its world (``area_m``, ``uav``, ``base_station``, ``channel``,
``objective``, with a scenario's keys and defaults) and the two priors from
which a mission draws its own targets and jammers (``[targets]``,
``[jammers]``). It loads a world from TOML or JSON, reports every problem by
field path (:class:`WorldError`), writes one, and defines the paper's world
(:data:`PAPER_WORLD`, every default), which reproduces the generator's
missions of before worlds existed byte for byte. Drawing a mission from a
world is :mod:`gdbn.datasets.generator`'s job; comparing a trained model's
world with a scenario is :mod:`gdbn.datasets.world_check`'s. See
``docs/design.md``, "Worlds".

Like :mod:`gdbn.datasets.scenario` it imports neither torch nor numpy, so a
bad file is refused before the heavy libraries load.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import ConfigDict, Field, StrictFloat, StrictInt, ValidationError, model_validator

from gdbn.datasets.scenario import (
    BaseStationConfig,
    ChannelConfig,
    ObjectiveConfig,
    PositiveFloat,
    ScenarioError,
    SchemaError,
    UavConfig,
    _loc_to_path,
    _Strict,
    _toml_dumps,
    atomic_write_text,
    check_schema_header,
    decode_scenario_text,
    describe_problem,
    document_format,
    read_document_bytes,
)

__all__ = [
    "PAPER_WORLD",
    "WORLD_SCHEMA_VERSION",
    "JammerPrior",
    "TargetPrior",
    "World",
    "WorldError",
    "load_world",
    "parse_world",
    "save_world",
]

WORLD_SCHEMA_VERSION = 1
# The generator's own bounds on N and J (gdbn.datasets.generator.random_scenario).
MAX_REGIONS = 200
MAX_JAMMERS = 50
# A jammer prior of more types than this is a typo, not a world.
MAX_TYPES = 100

NonNegFloat = Annotated[StrictFloat, Field(ge=0)]
Fraction = Annotated[StrictFloat, Field(ge=0, le=1)]


def _range_problem(name: str, value: tuple[float, float]) -> str | None:
    lo, hi = value
    if lo > hi:
        return f"{name}: expected [lo, hi] with lo <= hi, got {[lo, hi]}"
    return None


class TargetPrior(_Strict):
    """How a mission draws its target regions.

    ``count`` regions are placed uniformly, ``edge_margin_m`` from the area's
    edges and ``min_separation_m`` from each other and the start; a share
    ``appear_fraction`` of them appears mid-mission (``appear_step`` uniform
    over the nominal tour; at least one target is live at step 0).
    """

    count: Annotated[StrictInt, Field(ge=1, le=MAX_REGIONS)] = 10
    edge_margin_m: NonNegFloat = 50.0
    min_separation_m: NonNegFloat = 40.0
    appear_fraction: Fraction = 0.0


class JammerPrior(_Strict):
    """The jammer prior: how many, which types, where, how they move and switch on.

    Types ``(power_w, radius_m)`` are drawn uniformly from the product of the
    two lists. ``placement = "on_tour"`` drops a jammer on a random leg of the
    nominal tour, displaced by up to ``jitter_m``; ``"uniform"`` anywhere in
    the area; both redraw layouts whose disk (grown by 10 m) holds a region or
    the start or touches another jammer. Speeds are uniform in ``speed_mps``
    with a uniform heading; switch-on times are uniform in
    ``active_from_fraction``, a share of the nominal tour's steps.
    """

    count: Annotated[StrictInt, Field(ge=0, le=MAX_JAMMERS)] = 3
    power_w: Annotated[list[PositiveFloat], Field(min_length=1, max_length=MAX_TYPES)] = [
        0.2,
        0.5,
        1.0,
    ]
    radius_m: Annotated[list[PositiveFloat], Field(min_length=1, max_length=MAX_TYPES)] = [50.0]
    placement: Literal["on_tour", "uniform"] = "on_tour"
    jitter_m: NonNegFloat = 30.0
    speed_mps: tuple[NonNegFloat, NonNegFloat] = (0.0, 0.0)
    active_from_fraction: tuple[Fraction, Fraction] = (0.0, 0.0)

    @model_validator(mode="after")
    def _ordered_ranges(self) -> JammerPrior:
        for name in ("speed_mps", "active_from_fraction"):
            problem = _range_problem(name, getattr(self, name))
            if problem:
                raise ValueError(problem)
        if self.active_from_fraction[1] >= 1.0:
            raise ValueError(
                "active_from_fraction: the upper end must be below 1 (a jammer switched on "
                f"after the tour never acts), got {list(self.active_from_fraction)}"
            )
        return self

    @property
    def moving(self) -> bool:
        """Whether jammers of this prior can move (a non-zero speed range)."""
        return self.speed_mps[1] > 0.0

    @property
    def switching(self) -> bool:
        """Whether jammers of this prior can switch on mid-mission."""
        return self.active_from_fraction[1] > 0.0


class World(_Strict):
    """A world (schema 1): the scenario sections every mission shares, and the two priors.

    Build one with :func:`parse_world` or :func:`load_world`, which name every
    problem by field path; ``World.model_validate`` raises pydantic's error.
    """

    schema_: Literal[1] = Field(WORLD_SCHEMA_VERSION, alias="schema")
    area_m: tuple[PositiveFloat, PositiveFloat] = (1000.0, 1000.0)
    uav: UavConfig = UavConfig()
    base_station: BaseStationConfig = BaseStationConfig()
    channel: ChannelConfig = ChannelConfig()
    objective: ObjectiveConfig = ObjectiveConfig()
    targets: TargetPrior = TargetPrior()
    jammers: JammerPrior = JammerPrior()

    model_config = ConfigDict(
        extra="forbid", allow_inf_nan=False, frozen=True, populate_by_name=True
    )

    @property
    def start(self) -> tuple[float, float]:
        """UAV start (and return) position: ``uav.start`` or the CBS position."""
        return self.uav.start if self.uav.start is not None else self.base_station.position

    def to_dict(self) -> dict[str, Any]:
        """Return the world as a plain JSON-compatible dict (with ``schema``)."""
        return self.model_dump(mode="json", by_alias=True)

    def with_counts(self, regions: int | None = None, jammers: int | None = None) -> World:
        """Return this world with ``targets.count`` / ``jammers.count`` replaced (if given)."""
        data = self.to_dict()
        if regions is not None:
            data["targets"]["count"] = regions
        if jammers is not None:
            data["jammers"]["count"] = jammers
        return parse_world(data, source="with_counts")

    def is_paper_world(self, *, ignore_counts: bool = True) -> bool:
        """Whether this is the paper's world (counts aside, unless ``ignore_counts=False``)."""
        other = PAPER_WORLD
        if ignore_counts:
            other = PAPER_WORLD.model_copy(
                update={
                    "targets": PAPER_WORLD.targets.model_copy(
                        update={"count": self.targets.count}
                    ),
                    "jammers": PAPER_WORLD.jammers.model_copy(
                        update={"count": self.jammers.count}
                    ),
                }
            )
        return self.to_dict() == other.to_dict()


class WorldError(SchemaError):
    """A world file or dict that does not satisfy world schema 1 (see ``SchemaError``)."""

    document = "world"


def _cross_field_problems(w: World) -> list[str]:
    problems = []
    width, height = w.area_m

    def check_point(path: str, p: tuple[float, float]) -> None:
        if not (0.0 <= p[0] <= width and 0.0 <= p[1] <= height):
            problems.append(
                f"{path}: position {list(p)} lies outside the area "
                f"[0, {width:g}] x [0, {height:g}]"
            )

    check_point("base_station.position", w.base_station.position)
    if w.uav.start is not None:
        check_point("uav.start", w.uav.start)
    margin = w.targets.edge_margin_m
    if 2.0 * margin >= min(width, height):
        problems.append(
            f"targets.edge_margin_m: must be below half the area's smaller side "
            f"({0.5 * min(width, height):g}), got {margin:g}"
        )
    if w.uav.step_m > 0.5 * min(width, height):
        problems.append(
            f"uav.step_m: must be at most half the area's smaller side "
            f"({0.5 * min(width, height):g}), got {w.uav.step_m:g}"
        )
    return problems


def _validation_problems(exc: ValidationError) -> list[str]:
    problems = []
    for err in exc.errors(include_url=False):
        if err["type"] != "value_error":
            problems.append(describe_problem(err, "world"))
            continue
        # a range check of JammerPrior: its message starts with the field's name
        path = _loc_to_path(err["loc"])
        field, _, rest = err["msg"].removeprefix("Value error, ").partition(": ")
        problems.append(f"{f'{path}.{field}' if path != '<root>' else field}: {rest}")
    return problems


def parse_world(data: Any, source: str | None = None) -> World:
    """Validate a world given as a dict (parsed JSON or TOML).

    Parameters
    ----------
    data : dict
        The world; ``schema`` must be 1. Unknown keys are errors; every other
        key has the paper's default.
    source : str, optional
        Where the data came from, used in the error message.

    Returns
    -------
    World

    Raises
    ------
    WorldError
        Listing every problem, each with its field path and value.
    """
    check_schema_header(data, WorldError, source)
    try:
        world = World.model_validate(data)
    except ValidationError as exc:
        raise WorldError(_validation_problems(exc), source) from None
    except RecursionError:
        raise WorldError(["<root>: nesting too deep"], source) from None
    problems = _cross_field_problems(world)
    if problems:
        raise WorldError(problems, source)
    return world


def load_world(path: str | os.PathLike[str]) -> World:
    """Read and validate a world file (``.toml`` or ``.json``).

    Raises
    ------
    WorldError
        If the file is missing, unreadable, not UTF-8, not parseable, or breaks
        world schema 1; the message lists every problem with its field path.
    """
    path = Path(path)
    fmt = document_format(path, WorldError)
    raw = read_document_bytes(path, WorldError)
    try:
        data = decode_scenario_text(raw, fmt, str(path))
    except ScenarioError as exc:  # the decoding problems are the same for both schemas
        raise WorldError(exc.problems, str(path)) from None
    return parse_world(data, str(path))


def save_world(world: World, path: str | os.PathLike[str]) -> Path:
    """Write a world as JSON or TOML (by extension), atomically."""
    path = Path(path)
    fmt = document_format(path, WorldError)
    data = world.to_dict()
    text = json.dumps(data, indent=2) + "\n" if fmt == "json" else _toml_dumps(data)
    atomic_write_text(path, text)
    return path


PAPER_WORLD = World()
"""The paper's world (Section IV-A): every default; no ``--world`` means this one."""
