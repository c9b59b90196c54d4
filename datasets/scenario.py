"""Scenario files: the validated description of one jammed UAV mission.

This module owns the scenario schema (version 1), its loading from JSON or
TOML, its validation with every problem reported by field path, and its
writing. It imports neither torch nor numpy, so a bad file is rejected before
the heavy libraries load.

Defaults that the paper leaves open (documented here and in the README):

- ``channel.noise_power_dbm = -60``: the receiver's noise-plus-background floor.
  The paper's path loss has no wavelength term, so absolute powers are
  unitless in practice; -60 dBm puts the nominal SINR of a 1 W CBS between
  ~27 dB (far corner) and ~42 dB (overhead), a typical control-link range.
- ``channel.sinr_min_db = 10``: the reliability floor Gamma_min of (5d). A
  jammer of 0.2 W or more (the generator's types are 0.2, 0.5 and 1 W) pushes
  the SINR below it everywhere inside its disk, so (5d) forbids the disks.
- ``objective.lambda_interference = 1e6`` (metres per watt of summed
  interference): one 1 m step inside a 0.2 W disk (~5e-6 W) costs ~5 m and a
  crossing several hundred metres, so the expert detours around disks.
"""

from __future__ import annotations

import json
import os
import tempfile
import tomllib
from collections.abc import Iterable
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, StrictFloat, StrictInt, ValidationError

SCHEMA_VERSION = 1
MAX_TARGETS = 1000
MAX_JAMMERS = 1000
MAX_FILE_BYTES = 16 * 1024 * 1024

Float = StrictFloat
PositiveFloat = Annotated[StrictFloat, Field(gt=0)]
NonNegInt = Annotated[StrictInt, Field(ge=0)]
Point = tuple[StrictFloat, StrictFloat]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)


class UavConfig(_Strict):
    """The UAV: fixed altitude, constant speed, trajectory sampled every ``step_m``."""

    altitude_m: PositiveFloat = 200.0
    speed_mps: PositiveFloat = 10.0
    step_m: PositiveFloat = 1.0
    start: Point | None = None


class BaseStationConfig(_Strict):
    """The control base station (CBS) on the ground."""

    position: Point = (500.0, 0.0)
    power_w: PositiveFloat = 1.0


class FixedLos(_Strict):
    """Constant LoS probability (the paper's setup section, P_LoS = 0.9)."""

    model: Literal["fixed"] = "fixed"
    p_los: Annotated[StrictFloat, Field(ge=0, le=1)] = 0.9


class ElevationLos(_Strict):
    """Elevation sigmoid of eq. (2): P_LoS = 1 / (1 + a exp(-b (theta - a))).

    The defaults are the standard urban parameters; the paper's own
    (a = 150, b = 15) are accepted but give P_LoS ~ 0 at every elevation.
    """

    model: Literal["elevation"]
    a: PositiveFloat = 9.61
    b: PositiveFloat = 0.16


class ChannelConfig(_Strict):
    """Ground-to-air channel, eqs. (1)-(4) and (6)."""

    path_loss_exponent: PositiveFloat = 2.0
    beta_los_db: Annotated[StrictFloat, Field(ge=0)] = 1.0
    beta_nlos_db: Annotated[StrictFloat, Field(ge=0)] = 20.0
    los: Annotated[FixedLos | ElevationLos, Field(discriminator="model")] = FixedLos()
    noise_power_dbm: Float = -60.0
    sinr_min_db: Float = 10.0
    sinr_noise_db: Annotated[StrictFloat, Field(ge=0)] = 1.0
    jamming: Literal["gated", "physical"] = "gated"


class ObjectiveConfig(_Strict):
    """Weights lambda_1 (per metre) and lambda_2 (per watt) of objective (5)."""

    lambda_distance: Annotated[StrictFloat, Field(ge=0)] = 1.0
    lambda_interference: Annotated[StrictFloat, Field(ge=0)] = 1.0e6


class TargetConfig(_Strict):
    """A ground region to visit; live from ``appear_step`` until ``vanish_step``."""

    position: Point
    appear_step: NonNegInt = 0
    vanish_step: NonNegInt | None = None


class JammerConfig(_Strict):
    """A ground jammer: eq. (3) interference, gated by the horizontal radius of eq. (6)."""

    position: Point
    power_w: PositiveFloat
    radius_m: PositiveFloat = 50.0
    velocity_mps: Point = (0.0, 0.0)
    active_from_step: NonNegInt = 0


class Scenario(_Strict):
    """One mission: area, UAV, CBS, channel, objective, targets and jammers (schema 1).

    Build one with :func:`parse_scenario` or :func:`load_scenario`, which run the
    cross-field checks (positions inside the area, at least one target) that a
    bare constructor call does not.
    """

    schema_: Literal[1] = Field(alias="schema")
    name: Annotated[str, Field(min_length=1, max_length=200)] = "scenario"
    seed: NonNegInt = 0
    area_m: tuple[PositiveFloat, PositiveFloat] = (1000.0, 1000.0)
    uav: UavConfig = UavConfig()
    base_station: BaseStationConfig = BaseStationConfig()
    channel: ChannelConfig = ChannelConfig()
    objective: ObjectiveConfig = ObjectiveConfig()
    targets: list[TargetConfig]
    jammers: list[JammerConfig] = []

    model_config = ConfigDict(
        extra="forbid", allow_inf_nan=False, frozen=True, populate_by_name=True
    )

    @property
    def start(self) -> tuple[float, float]:
        """UAV start (and return) position: ``uav.start`` or the CBS position."""
        return self.uav.start if self.uav.start is not None else self.base_station.position

    @property
    def step_duration_s(self) -> float:
        """Duration of one trajectory step, ``step_m / speed_mps``."""
        return self.uav.step_m / self.uav.speed_mps

    def to_dict(self) -> dict[str, Any]:
        """Return the scenario as a plain JSON-compatible dict (with ``schema``)."""
        return self.model_dump(mode="json", by_alias=True)


class SchemaError(ValueError):
    """A file or dict that does not satisfy its schema (scenario or world).

    Attributes
    ----------
    problems : list of str
        One line per problem, each naming the field path and the offending value.
    """

    #: What the document is, in messages; each schema's subclass names its own.
    document = "document"

    def __init__(self, problems: list[str], source: str | None = None):
        self.problems = list(problems)
        self.source = source
        head = f"invalid {self.document}{f' {source}' if source else ''}"
        super().__init__(head + ":\n" + "\n".join(f"  - {p}" for p in self.problems))


class ScenarioError(SchemaError):
    """A scenario file or dict that does not satisfy schema 1 (see :class:`SchemaError`)."""

    document = "scenario"


def _loc_to_path(loc: Iterable[Any]) -> str:
    out = ""
    previous = None
    for part in loc:
        previous, parent = part, previous
        if isinstance(part, int):
            out += f"[{part}]"
        elif part in ("function-after", "tagged-union") or (
            parent == "los" and part in ("fixed", "elevation")
        ):
            # pydantic inserts the union tag into the location; users never wrote it
            # (a user's own key "fixed" elsewhere is kept: it may be the unknown key).
            continue
        else:
            # a key with control characters (newlines, terminal escapes) is shown quoted
            key = str(part) if str(part).isprintable() else repr(part)
            out += ("." if out else "") + key
    return out or "<root>"


def _short(value: Any, limit: int = 60) -> str:
    try:
        text = repr(value)
    except RecursionError:  # a structure nested nearly as deep as the parser allows
        return f"<{type(value).__name__} nested too deep to show>"
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _cross_field_problems(s: Scenario) -> list[str]:
    problems = []
    width, height = s.area_m

    def check_point(path: str, p: tuple[float, float]) -> None:
        if not (0.0 <= p[0] <= width and 0.0 <= p[1] <= height):
            problems.append(
                f"{path}: position {list(p)} lies outside the area "
                f"[0, {width:g}] x [0, {height:g}]"
            )

    if not s.targets:
        problems.append("targets: at least one target is required, got an empty list")
    if len(s.targets) > MAX_TARGETS:
        problems.append(f"targets: at most {MAX_TARGETS} targets, got {len(s.targets)}")
    if len(s.jammers) > MAX_JAMMERS:
        problems.append(f"jammers: at most {MAX_JAMMERS} jammers, got {len(s.jammers)}")
    check_point("base_station.position", s.base_station.position)
    if s.uav.start is not None:
        check_point("uav.start", s.uav.start)
    for i, t in enumerate(s.targets[:MAX_TARGETS]):
        check_point(f"targets[{i}].position", t.position)
        if t.vanish_step is not None and t.vanish_step <= t.appear_step:
            problems.append(
                f"targets[{i}].vanish_step: must be greater than appear_step "
                f"({t.appear_step}), got {t.vanish_step}"
            )
    for i, j in enumerate(s.jammers[:MAX_JAMMERS]):
        check_point(f"jammers[{i}].position", j.position)
    if not any(t.appear_step == 0 for t in s.targets):
        if s.targets:
            problems.append("targets: at least one target must be live at step 0 (appear_step 0)")
    if s.uav.step_m > 0.5 * min(width, height):
        problems.append(
            f"uav.step_m: must be at most half the area's smaller side "
            f"({0.5 * min(width, height):g}), got {s.uav.step_m:g}"
        )
    return problems


def describe_problem(err: dict[str, Any], document: str) -> str:
    """Return one pydantic error as ``"path: message, got value"`` in the users' terms."""
    path = _loc_to_path(err["loc"])
    msg = err["msg"]
    if err["type"] == "extra_forbidden":
        msg = f"unknown key (not part of {document} schema 1)"
    elif err["type"] == "missing":
        msg = "missing required field"
    elif err["type"] == "finite_number":
        msg += " (NaN and infinities are non-finite)"
    return f"{path}: {msg}, got {_short(err.get('input'))}"


def check_schema_header(data: Any, error: type[SchemaError], source: str | None) -> None:
    """Refuse anything but a table whose ``schema`` is exactly the integer 1.

    Shared by the scenario and world schemas; ``error`` is the schema's
    :class:`SchemaError` subclass, whose ``document`` names the file kind.
    """
    if not isinstance(data, dict):
        raise error(
            [f"<root>: expected a table/object of {error.document} fields, "
             f"got {type(data).__name__}"],
            source,
        )
    if "schema" not in data:
        raise error(["schema: missing; expected 1"], source)
    # exactly the integer 1: not true, not 1.0
    if type(data.get("schema")) is not int or data.get("schema") != SCHEMA_VERSION:
        raise error(
            [f"schema: unsupported version {_short(data.get('schema'))}; expected 1"], source
        )


def parse_scenario(data: Any, source: str | None = None) -> Scenario:
    """Validate a scenario given as a dict (parsed JSON or TOML).

    Parameters
    ----------
    data : dict
        The scenario; ``schema`` must be 1. Unknown keys are errors.
    source : str, optional
        Where the data came from, used in the error message.

    Returns
    -------
    Scenario

    Raises
    ------
    ScenarioError
        Listing every problem, each with its field path and value.
    """
    check_schema_header(data, ScenarioError, source)
    for key, limit in (("targets", MAX_TARGETS), ("jammers", MAX_JAMMERS)):
        value = data.get(key)
        if isinstance(value, list) and len(value) > limit:
            # Refuse before element-wise validation so a huge list costs nothing.
            raise ScenarioError([f"{key}: at most {limit} entries, got {len(value)}"], source)
    try:
        scenario = Scenario.model_validate(data)
    except ValidationError as exc:
        problems = [describe_problem(err, "scenario") for err in exc.errors(include_url=False)]
        raise ScenarioError(problems, source) from None
    problems = _cross_field_problems(scenario)
    if problems:
        raise ScenarioError(problems, source)
    return scenario


def read_document_bytes(path: Path, error: type[SchemaError] = ScenarioError) -> bytes:
    """Read a scenario or world file of at most ``MAX_FILE_BYTES``, as ``error`` on failure."""
    what = error.document
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        raise error([f"<file>: no such file {str(path)!r}"]) from None
    except OSError as exc:
        raise error([f"<file>: cannot read {str(path)!r}: {exc.strerror}"]) from None
    if path.is_dir():
        raise error([f"<file>: {str(path)!r} is a directory, expected a {what} file"])
    if size > MAX_FILE_BYTES:
        raise error(
            [f"<file>: {size} bytes is larger than the {MAX_FILE_BYTES} byte limit"], str(path)
        )
    try:
        return path.read_bytes()
    except OSError as exc:
        raise error([f"<file>: cannot read {str(path)!r}: {exc.strerror}"]) from None


def decode_scenario_text(raw: bytes, fmt: Literal["json", "toml"], source: str | None) -> Any:
    """Decode scenario bytes as UTF-8 JSON or TOML, mapping every failure to ScenarioError."""
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ScenarioError(
            [f"<file>: not valid UTF-8 (byte {exc.start}: {raw[exc.start:exc.start + 1]!r})"],
            source,
        ) from None
    try:
        # NaN and Infinity parse (as TOML's nan and inf do) so that the schema, which
        # refuses them in every field, names the field that holds one.
        if fmt == "json":
            return json.loads(text)
        return tomllib.loads(text)
    except RecursionError:
        raise ScenarioError(["<file>: nesting too deep"], source) from None
    except json.JSONDecodeError as exc:
        raise ScenarioError(
            [f"<file>: invalid JSON at line {exc.lineno} column {exc.colno}: {exc.msg}"], source
        ) from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError([f"<file>: invalid TOML: {exc}"], source) from None
    except ValueError as exc:
        raise ScenarioError([f"<file>: {exc}"], source) from None


def document_format(
    path: Path, error: type[SchemaError] = ScenarioError
) -> Literal["json", "toml"]:
    """Return a file's format by its extension, ``.json`` or ``.toml`` (else ``error``)."""
    suffix = path.suffix.lower()
    if suffix == ".json":
        return "json"
    if suffix == ".toml":
        return "toml"
    raise error(
        [f"<file>: unknown extension {suffix or '(none)'!r}; expected .json or .toml"], str(path)
    )


def load_scenario(path: str | os.PathLike[str]) -> Scenario:
    """Read and validate a scenario file (``.json`` or ``.toml``).

    Raises
    ------
    ScenarioError
        If the file is missing, unreadable, not UTF-8, not parseable, or breaks
        schema 1; the message lists every problem with its field path.
    """
    path = Path(path)
    fmt = document_format(path)
    data = decode_scenario_text(read_document_bytes(path), fmt, str(path))
    return parse_scenario(data, str(path))


def _toml_dumps(data: dict[str, Any]) -> str:
    import tomli_w

    def drop_none(obj: Any) -> Any:
        # TOML has no null: an absent optional key means its default (None).
        if isinstance(obj, dict):
            return {k: drop_none(v) for k, v in obj.items() if v is not None}
        if isinstance(obj, list):
            return [drop_none(v) for v in obj]
        return obj

    return tomli_w.dumps(drop_none(data))


def atomic_write_text(path: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file and a rename.

    A crash or a full disk never leaves a half-written file at ``path``.
    """
    path = Path(path)
    directory = path.parent if str(path.parent) else Path(".")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=directory)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def save_scenario(scenario: Scenario, path: str | os.PathLike[str]) -> Path:
    """Write a scenario as JSON or TOML (by extension), atomically."""
    path = Path(path)
    fmt = document_format(path)
    data = scenario.to_dict()
    text = json.dumps(data, indent=2) + "\n" if fmt == "json" else _toml_dumps(data)
    atomic_write_text(path, text)
    return path

