"""Run records: what a flown mission leaves behind (schema 1).

This module owns the public contract between policies (the active-inference
agent, the expert, Q-learning), the CLI, the evaluation suite and users'
scripts: one JSON document per flown mission. It validates on load and on
construction, and builds a record from a finished :class:`UavJammingEnv`
episode so that every policy's metrics are computed the same way.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field, StrictBool, StrictFloat, StrictInt

from gdbn.datasets.scenario import atomic_write_text

RUN_SCHEMA_VERSION = 1

Point = tuple[StrictFloat, StrictFloat]
NonNegFloat = Annotated[StrictFloat, Field(ge=0)]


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


class RunRecord(_Record):
    """One flown mission (schema 1).

    ``trajectory`` holds a point every ``step_m`` with start and end included;
    ``sinr_db`` (measured) and ``jammed`` (true, any jammer's gate) have one
    entry per trajectory point. Optional fields beyond the schema-1 core carry
    defaults, so older readers keep working.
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

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, populate_by_name=True)

    def model_post_init(self, __context: Any) -> None:
        """Check the schema version and the per-point list lengths."""
        if self.schema_ != RUN_SCHEMA_VERSION:
            raise ValueError(f"schema: expected {RUN_SCHEMA_VERSION}, got {self.schema_}")
        n = len(self.trajectory)
        for name in ("sinr_db", "jammed"):
            if len(getattr(self, name)) != n:
                raise ValueError(
                    f"{name}: expected one entry per trajectory point ({n}), "
                    f"got {len(getattr(self, name))}"
                )

    def to_dict(self) -> dict[str, Any]:
        """Return the record as a JSON-compatible dict (with ``schema``)."""
        return self.model_dump(mode="json", by_alias=True)

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the record as JSON, atomically."""
        path = Path(path)
        atomic_write_text(path, json.dumps(self.to_dict(), separators=(",", ":")) + "\n")
        return path

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> RunRecord:
        """Read and validate a record; errors name the field."""
        text = Path(path).read_text(encoding="utf-8")
        return cls.model_validate(json.loads(text))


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
    """
    base = env.unwrapped
    metrics = base.run_metrics()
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
        missed=[int(i) for i in metrics["missed"]],
        dropped_observations=int(dropped_observations),
        versions=library_versions(),
        extra=extra or {},
    )
