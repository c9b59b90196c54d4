"""Writing the demonstration datasets D0/D1: seeded missions, expert, channel, Parquet shards.

This module owns the batch job behind ``gdbn generate``: for each of K
missions it draws a scenario of the paper's setup from a per-mission seed,
runs the expert under both hypotheses (H0 nominal, H1 jammed), evaluates the
channel along both trajectories, and writes the ``missions`` and ``steps``
tables (layout and columns: :mod:`gdbn.datasets.storage`) as sharded Parquet
plus ``manifest.json``. Shards are independent tasks on any
:class:`concurrent.futures.Executor` (process pool, sequential, Dask).

Guarantees:

- Determinism: mission ``i`` depends only on ``(seed, i)`` (its seed is child
  ``i`` of ``numpy.random.SeedSequence(seed)``), never on the executor, the
  number of workers or the order of completion; Parquet files carry no
  timestamps, so the same config on the same platform and library versions
  gives byte-identical files. A dataset of K missions is a prefix of one of
  more missions with the same seed (at equal shard size).
- Crash safety and resume: a shard is written to a temporary name in its
  directory and renamed, so a killed job never leaves a half-written shard;
  every shard carries its config fingerprint in its Parquet metadata, and a
  rerun of the same command skips the shards that are already complete. The
  manifest is written last, atomically; a directory without one is an
  unfinished dataset.
- A rerun with a different config into the same directory is refused.

On a Dask cluster the workers write the shards themselves: the output
directory must be on a filesystem every worker can write.
"""

from __future__ import annotations

import argparse
import errno
import hashlib
import inspect
import json
import logging
import numbers
import os
import platform
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

import gdbn
from gdbn._checks import check_scalar
from gdbn.datasets.storage import (
    DATASET_KIND,
    DATASET_SCHEMA,
    MANIFEST_NAME,
    META_PREFIX,
    TABLES,
    DatasetError,
    DatasetWriteError,
    sha256_file,
    shard_metadata,
    shard_name,
)
from gdbn.executors import ExecutorFactory, limit_threads, run_tasks

__all__ = [
    "DEFAULT_SHARD_SIZE",
    "DatasetError",
    "DatasetWriteError",
    "GenerateReport",
    "generate",
    "generate_dataset",
    "mission_seed",
    "shard_tables",
]

log = logging.getLogger(__name__)

# 25 missions (N = 10) are ~165k step rows, ~6 MB of Parquet and ~0.5-1 s of
# work: small enough to bound memory per task and the work lost to a kill,
# large enough that per-task overhead is negligible and 1000 missions still
# give 40 tasks to balance over the workers.
DEFAULT_SHARD_SIZE = 25
MAX_MISSIONS = 10_000_000
# The worker modules the forkserver imports once for every worker process.
_PRELOAD = ("gdbn.datasets.generate",)

# Parquet writer settings are part of the byte-for-byte contract: fixed codec
# and level, no pandas metadata, one row group per shard. Measured on a
# 143k-row steps shard: dictionary encoding everywhere gives 40 B/row in
# 160 ms; byte-stream-split for the continuous columns (positions, SINR)
# and dictionaries for the piecewise-constant ones give 27 B/row in 34 ms.
_PARQUET_OPTIONS: dict[str, Any] = {
    "compression": "zstd",
    "compression_level": 1,
    "write_statistics": True,
    "data_page_version": "2.0",
    "version": "2.6",
}
# Columns that vary at every step (noise, positions): split floats by byte
# instead of building a dictionary that overflows and falls back to PLAIN.
_CONTINUOUS_COLUMNS = ("x", "y", "sinr_db", "dsinr_db", "sinr_true_db")
_STEPS_FLOAT_COLUMNS = (
    "x",
    "y",
    "vx",
    "vy",
    "vz",
    "sinr_db",
    "dsinr_db",
    "sinr_true_db",
    "interference_w",
    "jammer_radius_m",
    "jammer_power_w",
    "jammer_dx_m",
    "jammer_dy_m",
)
STEPS_SCHEMA = pa.schema(
    [
        ("mission_id", pa.int64()),
        ("hypothesis", pa.int8()),
        ("step", pa.int32()),
        ("leg", pa.int16()),
        *[(name, pa.float64()) for name in _STEPS_FLOAT_COLUMNS],
        ("jammed", pa.bool_()),
        ("leg_jammer", pa.int16()),
        ("target_at", pa.int16()),
    ]
)
_ORDER = pa.list_(pa.int16())
_FLOATS = pa.list_(pa.float64())
MISSIONS_SCHEMA = pa.schema(
    [
        ("mission_id", pa.int64()),
        ("scenario_seed", pa.int64()),
        ("n_regions", pa.int16()),
        ("n_jammers", pa.int16()),
        ("scenario_json", pa.string()),
        ("start_x", pa.float64()),
        ("start_y", pa.float64()),
        ("targets_x", _FLOATS),
        ("targets_y", _FLOATS),
        ("jammers_x", _FLOATS),
        ("jammers_y", _FLOATS),
        ("jammers_power_w", _FLOATS),
        ("jammers_radius_m", _FLOATS),
        *[
            col
            for h in (0, 1)
            for col in (
                (f"h{h}_order", _ORDER),
                (f"h{h}_tour", _ORDER),
                (f"h{h}_feasible", pa.bool_()),
                (f"h{h}_steps", pa.int32()),
                (f"h{h}_length_m", pa.float64()),
                (f"h{h}_interference_w", pa.float64()),
                (f"h{h}_jammed_steps", pa.int32()),
                (f"h{h}_min_sinr_db", pa.float64()),
            )
        ],
    ]
)


# ---------------------------------------------------------------------------
# Config


def _scenario_defaults() -> dict[str, Any]:
    from gdbn.datasets.generator import random_scenario

    params = inspect.signature(random_scenario).parameters
    return {
        name: p.default
        for name, p in params.items()
        if p.kind is inspect.Parameter.KEYWORD_ONLY and name != "name"
    }


def _jsonable(value: Any) -> Any:
    return json.loads(json.dumps(value))


def _make_config(
    missions: int,
    regions: int,
    jammers: int,
    seed: int,
    shard_size: int,
    scenario_options: dict[str, Any] | None,
) -> dict[str, Any]:
    integer = numbers.Integral
    missions = int(check_scalar(missions, "missions", integer, low=1, high=MAX_MISSIONS))
    regions = int(check_scalar(regions, "regions", integer, low=1, high=200))
    jammers = int(check_scalar(jammers, "jammers", integer, low=0, high=50))
    seed = int(check_scalar(seed, "seed", integer, low=0, high=2**63 - 1))
    shard_size = int(check_scalar(shard_size, "shard_size", integer, low=1))
    defaults = _scenario_defaults()
    options = dict(scenario_options or {})
    unknown = sorted(set(options) - set(defaults))
    if unknown:
        raise ValueError(
            f"scenario_options: unknown option(s) {unknown}; expected some of {sorted(defaults)}"
        )
    try:
        scenario = _jsonable({**defaults, **options})
    except TypeError as exc:
        raise ValueError(f"scenario_options must be JSON-compatible: {exc}") from None
    return {
        "missions": missions,
        "regions": regions,
        "jammers": jammers,
        "seed": seed,
        "shard_size": shard_size,
        "hypotheses": [0, 1],
        "scenario": scenario,
    }


def _fingerprint(config: dict[str, Any]) -> str:
    canon = json.dumps({"dataset_schema": DATASET_SCHEMA, **config}, sort_keys=True)
    return hashlib.sha256(canon.encode()).hexdigest()


def mission_seed(seed: int, mission_id: int) -> int:
    """Scenario seed of mission ``mission_id``: child ``mission_id`` of ``SeedSequence(seed)``.

    Equal to ``SeedSequence(seed).spawn(K)[mission_id]`` for any ``K > mission_id``,
    reduced to the scenario schema's range ``[0, 2**63)``.
    """
    child = np.random.SeedSequence(seed, spawn_key=(int(mission_id),))
    return int(child.generate_state(1, dtype=np.uint64)[0] >> np.uint64(1))


# ---------------------------------------------------------------------------
# One shard: scenarios -> expert -> channel -> Arrow tables


def _velocity_letters(path_xy: np.ndarray, step_duration_s: float) -> np.ndarray:
    """Velocity letters [vx, vy, vz] along a path, shape (T, 3); the last repeats the previous."""
    t = path_xy.shape[0]
    v = np.zeros((t, 3))
    if t >= 2:
        v[:-1, :2] = np.diff(path_xy, axis=0) / step_duration_s
        v[-1] = v[-2]
    return v


def _leg_frame_offsets(
    demo: Any,
    nodes_xy: np.ndarray,
    jammers_xy: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Evaded jammer in each point's leg frame, shapes (T,), NaN on nominal legs.

    Leg k runs from region ``order[k]`` to ``order[k + 1]`` (the last leg back
    to the start); x is along the leg, y to its left.
    """
    leg = np.asarray(demo.leg, dtype=np.int64)
    jam = np.asarray(demo.leg_jammer, dtype=np.int64)
    dx = np.full(leg.shape, np.nan)
    dy = np.full(leg.shape, np.nan)
    mask = jam >= 0
    if not mask.any():
        return dx, dy
    order = np.asarray(demo.order, dtype=np.int64)
    a = nodes_xy[order[leg[mask]]]
    b = nodes_xy[order[(leg[mask] + 1) % len(order)]]
    u = b - a
    norm = np.linalg.norm(u, axis=-1, keepdims=True)
    u = np.divide(u, norm, out=np.zeros_like(u), where=norm > 0)
    rel = jammers_xy[jam[mask]] - a
    dx[mask] = (rel * u).sum(-1)
    dy[mask] = u[:, 0] * rel[:, 1] - u[:, 1] * rel[:, 0]
    return dx, dy


def _mission_rows(
    mission_id: int,
    scenario_seed: int,
    scenario: Any,
    demos: Sequence[Any],
    timings: dict[str, float],
) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    import torch

    from gdbn.datasets.channel import Channel, scenario_generator, sinr_derivative_db

    t0 = time.perf_counter()
    channel = Channel(scenario)
    start = np.asarray(scenario.start, dtype=np.float64)
    targets = np.asarray([t.position for t in scenario.targets], dtype=np.float64).reshape(-1, 2)
    nodes = np.concatenate([start[None], targets])
    jxy = np.asarray([j.position for j in scenario.jammers], dtype=np.float64).reshape(-1, 2)
    jpow = np.asarray([j.power_w for j in scenario.jammers], dtype=np.float64)
    jrad = np.asarray([j.radius_m for j in scenario.jammers], dtype=np.float64)
    row: dict[str, Any] = {
        "mission_id": mission_id,
        "scenario_seed": scenario_seed,
        "n_regions": len(scenario.targets),
        "n_jammers": len(scenario.jammers),
        "scenario_json": json.dumps(scenario.to_dict(), sort_keys=True, separators=(",", ":")),
        "start_x": float(start[0]),
        "start_y": float(start[1]),
        "targets_x": targets[:, 0].tolist(),
        "targets_y": targets[:, 1].tolist(),
        "jammers_x": jxy[:, 0].tolist(),
        "jammers_y": jxy[:, 1].tolist(),
        "jammers_power_w": jpow.tolist(),
        "jammers_radius_m": jrad.tolist(),
    }
    cols: dict[str, list[np.ndarray]] = {name: [] for name in STEPS_SCHEMA.names}
    for demo in demos:
        h = int(demo.hypothesis)
        path = np.ascontiguousarray(demo.path_xy, dtype=np.float64)
        t = path.shape[0]
        trace = channel.evaluate(torch.as_tensor(path))
        measured = channel.measure(trace.sinr_db, scenario_generator(scenario, stream=h))
        dsinr = sinr_derivative_db(measured)
        felt = trace.effective_interference_w.numpy()
        jammed = trace.any_jammed.numpy()
        sinr_true = trace.sinr_db.numpy()
        velocity = _velocity_letters(path, scenario.step_duration_s)
        leg_jammer = np.asarray(demo.leg_jammer, dtype=np.int64)
        evaded = leg_jammer >= 0
        radius = np.full(t, np.nan)
        power = np.full(t, np.nan)
        radius[evaded] = jrad[leg_jammer[evaded]]
        power[evaded] = jpow[leg_jammer[evaded]]
        dx, dy = _leg_frame_offsets(demo, nodes, jxy)
        seg = np.linalg.norm(np.diff(path, axis=0), axis=-1)
        row.update(
            {
                f"h{h}_order": np.asarray(demo.order).tolist(),
                f"h{h}_tour": np.asarray(demo.tour).tolist(),
                # both paths are flown in the true world (see storage): H0 is
                # what a jammer-unaware UAV meets, so judge (5d) on that trace
                f"h{h}_feasible": bool((sinr_true >= scenario.channel.sinr_min_db).all()),
                f"h{h}_steps": t,
                f"h{h}_length_m": float(seg.sum()),
                f"h{h}_interference_w": float(felt.sum()),
                f"h{h}_jammed_steps": int(jammed.sum()),
                f"h{h}_min_sinr_db": float(sinr_true.min()),
            }
        )
        for name, values in (
            ("mission_id", np.full(t, mission_id)),
            ("hypothesis", np.full(t, h)),
            ("step", np.arange(t)),
            ("leg", demo.leg),
            ("x", path[:, 0]),
            ("y", path[:, 1]),
            ("vx", velocity[:, 0]),
            ("vy", velocity[:, 1]),
            ("vz", velocity[:, 2]),
            ("sinr_db", measured.numpy()),
            ("dsinr_db", dsinr.numpy()),
            ("sinr_true_db", sinr_true),
            ("interference_w", felt),
            ("jammer_radius_m", radius),
            ("jammer_power_w", power),
            ("jammer_dx_m", dx),
            ("jammer_dy_m", dy),
            ("jammed", jammed),
            ("leg_jammer", leg_jammer),
            ("target_at", demo.target_at),
        ):
            cols[name].append(np.asarray(values))
    timings["channel_s"] = timings.get("channel_s", 0.0) + time.perf_counter() - t0
    return row, {k: np.concatenate(v) for k, v in cols.items()}


def shard_tables(
    config: dict[str, Any],
    start: int,
    stop: int,
    timings: dict[str, float] | None = None,
) -> tuple[pa.Table, pa.Table]:
    """Build the ``missions`` and ``steps`` tables of missions ``start .. stop - 1``.

    Parameters
    ----------
    config : dict
        A generation config (as recorded in the manifest).
    start, stop : int
        Half-open range of mission ids.
    timings : dict, optional
        Accumulates seconds spent in ``scenario_s``, ``expert_s``,
        ``channel_s`` and ``tables_s``.

    Returns
    -------
    missions : pyarrow.Table of ``stop - start`` rows
    steps : pyarrow.Table, one row per trajectory point per hypothesis
    """
    from gdbn.datasets.expert import expert_demonstrations
    from gdbn.datasets.generator import random_scenario

    timings = {} if timings is None else timings
    rows: list[dict[str, Any]] = []
    steps: list[dict[str, np.ndarray]] = []
    for mission_id in range(start, stop):
        t0 = time.perf_counter()
        seed = mission_seed(config["seed"], mission_id)
        scenario = random_scenario(
            config["regions"], config["jammers"], seed, **_scenario_kwargs(config)
        )
        t1 = time.perf_counter()
        demos = sorted(expert_demonstrations(scenario), key=lambda d: int(d.hypothesis))
        t2 = time.perf_counter()
        timings["scenario_s"] = timings.get("scenario_s", 0.0) + t1 - t0
        timings["expert_s"] = timings.get("expert_s", 0.0) + t2 - t1
        if [int(d.hypothesis) for d in demos] != [0, 1]:
            raise RuntimeError(
                f"expert_demonstrations returned hypotheses {[d.hypothesis for d in demos]} "
                f"for mission {mission_id}; expected one demonstration for each of H0 and H1"
            )
        row, cols = _mission_rows(mission_id, seed, scenario, demos, timings)
        rows.append(row)
        steps.append(cols)
    t3 = time.perf_counter()
    missions = pa.Table.from_pylist(rows, schema=MISSIONS_SCHEMA)
    steps_table = pa.Table.from_arrays(
        [pa.array(np.concatenate([s[f.name] for s in steps]), type=f.type) for f in STEPS_SCHEMA],
        schema=STEPS_SCHEMA,
    )
    timings["tables_s"] = timings.get("tables_s", 0.0) + time.perf_counter() - t3
    return missions, steps_table


def _scenario_kwargs(config: dict[str, Any]) -> dict[str, Any]:
    kwargs = dict(config["scenario"])
    for key in ("area_m", "power_choices_w", "radius_choices_m"):
        if isinstance(kwargs.get(key), list):
            kwargs[key] = tuple(kwargs[key])
    return kwargs


# ---------------------------------------------------------------------------
# Writing


def _write_error(action: str, path: Path, exc: OSError) -> DatasetWriteError:
    reason = exc.strerror or str(exc)
    hint = ""
    if exc.errno == errno.ENOSPC:
        hint = "; free some space or choose another --out"
    elif exc.errno in (errno.EROFS, errno.EACCES, errno.EPERM):
        hint = "; choose a writable --out"
    return DatasetWriteError(exc.errno, f"cannot {action} '{path}': {reason}{hint}")


def _atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same directory and a rename."""
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as exc:
        raise _write_error("write a shard into", path.parent, exc) from exc
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            # fsync so a power loss after the rename cannot leave a renamed but
            # empty file; a SIGKILL alone would not need it.
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        _unlink_quietly(tmp)
        raise _write_error("write", path, exc) from exc
    except BaseException:
        _unlink_quietly(tmp)
        raise


def _unlink_quietly(path: str | Path) -> None:
    try:
        os.unlink(path)
    except OSError:
        pass


def _parquet_bytes(table: pa.Table, metadata: dict[str, str]) -> bytes:
    meta = {f"{META_PREFIX}{k}".encode(): v.encode() for k, v in metadata.items()}
    table = table.replace_schema_metadata(meta)
    sink = pa.BufferOutputStream()
    pq.write_table(
        table,
        sink,
        row_group_size=max(1, table.num_rows),
        use_dictionary=[n for n in table.column_names if n not in _CONTINUOUS_COLUMNS],
        use_byte_stream_split=[n for n in _CONTINUOUS_COLUMNS if n in table.column_names],
        **_PARQUET_OPTIONS,
    )
    return sink.getvalue().to_pybytes()


def _shard_task(task: dict[str, Any]) -> dict[str, Any]:
    """Generate and write one shard; return its small summary (paths, rows, sha256, timings)."""
    with limit_threads(1):
        t0 = time.perf_counter()
        config, index = task["config"], task["index"]
        root = Path(task["out_dir"])
        timings: dict[str, float] = {}
        missions, steps = shard_tables(config, task["start"], task["stop"], timings)
        t1 = time.perf_counter()
        common = {
            "dataset_schema": str(DATASET_SCHEMA),
            "config_sha256": task["fingerprint"],
            "config": json.dumps(config, sort_keys=True),
            "shard": str(index),
            "mission_start": str(task["start"]),
            "mission_stop": str(task["stop"]),
            "versions": json.dumps(_versions(), sort_keys=True),
        }
        steps_bytes = _parquet_bytes(steps, {**common, "table": "steps"})
        steps_sha = hashlib.sha256(steps_bytes).hexdigest()
        name = shard_name(index)
        _atomic_write_bytes(root / "steps" / name, steps_bytes)
        # The missions file is written second and records the steps file's
        # rows and checksum: its presence marks the shard complete.
        missions_bytes = _parquet_bytes(
            missions,
            {
                **common,
                "table": "missions",
                "steps_rows": str(steps.num_rows),
                "steps_sha256": steps_sha,
                "steps_bytes": str(len(steps_bytes)),
            },
        )
        _atomic_write_bytes(root / "missions" / name, missions_bytes)
        timings["write_s"] = time.perf_counter() - t1
        timings["task_s"] = time.perf_counter() - t0
        return {
            "index": index,
            "missions": {
                "path": f"missions/{name}",
                "rows": missions.num_rows,
                "bytes": len(missions_bytes),
                "sha256": hashlib.sha256(missions_bytes).hexdigest(),
            },
            "steps": {
                "path": f"steps/{name}",
                "rows": steps.num_rows,
                "bytes": len(steps_bytes),
                "sha256": steps_sha,
            },
            "steps_by_hypothesis": [
                int(v) for v in np.bincount(steps.column("hypothesis").to_numpy(), minlength=2)
            ],
            "timings": timings,
        }


def _existing_shard(
    root: Path, index: int, start: int, stop: int, fingerprint: str, versions: str
) -> dict | None:
    """Summary of shard ``index`` if it is complete for this config, else None.

    A shard written by other library versions is not reused: regenerating it
    keeps every shard of the dataset from the versions the manifest records.

    Raises
    ------
    DatasetError
        If a shard file of another configuration is in the way.
    """
    name = shard_name(index)
    paths = {table: root / table / name for table in TABLES}
    metas = {}
    for table, path in paths.items():
        if not path.exists():
            return None
        try:
            metas[table] = shard_metadata(path)
        except (OSError, pa.ArrowException):
            return None  # unreadable: regenerate (atomic writes make this rare)
    for table, (_, meta) in metas.items():
        if meta.get("config_sha256") != fingerprint:
            _refuse_foreign(root, paths[table], meta)
    m_rows, m_meta = metas["missions"]
    s_rows, _ = metas["steps"]
    if (
        m_meta.get("shard") != str(index)
        or m_meta.get("mission_start") != str(start)
        or m_meta.get("mission_stop") != str(stop)
        or m_rows != stop - start
        or m_meta.get("steps_rows") != str(s_rows)
        or m_meta.get("steps_bytes") != str(paths["steps"].stat().st_size)
        or any(meta.get("versions") != versions for _, meta in metas.values())
    ):
        return None
    steps_sha = sha256_file(paths["steps"])
    if steps_sha != m_meta.get("steps_sha256"):
        return None
    steps_h = pq.read_table(paths["steps"], columns=["hypothesis"]).column("hypothesis")
    return {
        "index": index,
        "missions": {
            "path": f"missions/{name}",
            "rows": m_rows,
            "bytes": paths["missions"].stat().st_size,
            "sha256": sha256_file(paths["missions"]),
        },
        "steps": {
            "path": f"steps/{name}",
            "rows": s_rows,
            "bytes": paths["steps"].stat().st_size,
            "sha256": steps_sha,
        },
        "steps_by_hypothesis": [int(v) for v in np.bincount(steps_h.to_numpy(), minlength=2)],
        "timings": {},
    }


def _refuse_foreign(root: Path, path: Path, meta: dict[str, str]) -> None:
    other = meta.get("config")
    detail = ""
    if other:
        try:
            c = json.loads(other)
            detail = (
                f" (missions={c.get('missions')}, regions={c.get('regions')}, "
                f"jammers={c.get('jammers')}, seed={c.get('seed')}, "
                f"shard_size={c.get('shard_size')})"
            )
        except json.JSONDecodeError:
            pass
    raise DatasetError(
        f"output directory '{root}' already holds a dataset generated with a different "
        f"configuration{detail} ({path.relative_to(root)}); rerun with the same options to "
        "resume it, or choose another --out"
    )


def _check_output_dir(root: Path, fingerprint: str) -> None:
    """Create the table directories, check they are writable and hold no foreign dataset."""
    if root.exists() and not root.is_dir():
        raise DatasetWriteError(
            errno.ENOTDIR, f"cannot write a dataset to '{root}': it exists and is not a directory"
        )
    manifest = root / MANIFEST_NAME
    if manifest.exists():
        try:
            recorded = json.loads(manifest.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError):
            recorded = None
        if not isinstance(recorded, dict) or recorded.get("kind") != DATASET_KIND:
            raise DatasetError(
                f"output directory '{root}' holds a {MANIFEST_NAME} that is not a gdbn dataset "
                "manifest; choose another --out"
            )
        if recorded.get("config_sha256") != fingerprint:
            _refuse_foreign(root, manifest, {"config": json.dumps(recorded.get("config", {}))})
    for table in TABLES:
        path = root / table
        try:
            path.mkdir(parents=True, exist_ok=True)
            fd, probe = tempfile.mkstemp(prefix=".write-probe.", suffix=".tmp", dir=path)
        except OSError as exc:
            raise _write_error("write a dataset to", path, exc) from exc
        os.close(fd)
        _unlink_quietly(probe)


def _versions() -> dict[str, str]:
    """Versions of everything that shapes a shard's bytes."""
    import scipy
    import torch

    return {
        "gdbn": gdbn.__version__,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "pyarrow": pa.__version__,
        "torch": torch.__version__,
    }


def _manifest(config: dict[str, Any], fingerprint: str, shards: list[dict]) -> dict[str, Any]:
    steps_h = np.sum([s["steps_by_hypothesis"] for s in shards], axis=0)
    return {
        "schema": DATASET_SCHEMA,
        "kind": DATASET_KIND,
        "gdbn_version": gdbn.__version__,
        "versions": _versions(),
        "platform": {"system": platform.system(), "machine": platform.machine()},
        "config": config,
        "config_sha256": fingerprint,
        # Seed entropy as a string: JSON readers other than Python lose
        # integers above 2**53.
        "seed_entropy": str(np.random.SeedSequence(config["seed"]).entropy),
        "seeding": (
            "mission i uses child i of numpy.random.SeedSequence(seed); its scenario seed is "
            "generate_state(1, uint64)[0] >> 1; SINR measurement noise is seeded by the "
            "scenario seed and the hypothesis (gdbn.datasets.channel.scenario_generator)"
        ),
        "tables": {
            "missions": {
                "rows": int(sum(s["missions"]["rows"] for s in shards)),
                "columns": MISSIONS_SCHEMA.names,
            },
            "steps": {
                "rows": int(sum(s["steps"]["rows"] for s in shards)),
                "rows_by_hypothesis": [int(v) for v in steps_h],
                "columns": STEPS_SCHEMA.names,
            },
        },
        "shards": [
            {
                "index": s["index"],
                "missions": s["missions"],
                "steps": s["steps"],
            }
            for s in shards
        ],
    }


@dataclass
class GenerateReport:
    """What one :func:`generate` call did.

    Attributes
    ----------
    out_dir : Path
    shards : int
        Shards in the dataset.
    written : int
        Shards generated by this call.
    skipped : int
        Shards found complete and kept (resume).
    retried : int
        Task resubmissions after a worker process died.
    worker_deaths : int
    seconds : float
        Wall-clock time of the call.
    timings : dict of str to float
        Seconds summed over this call's tasks: ``scenario_s``, ``expert_s``,
        ``channel_s``, ``tables_s``, ``write_s``, ``task_s``.
    """

    out_dir: Path
    shards: int
    written: int
    skipped: int
    retried: int = 0
    worker_deaths: int = 0
    seconds: float = 0.0
    timings: dict[str, float] = field(default_factory=dict)


def generate(
    out_dir: str | os.PathLike[str],
    *,
    missions: int,
    regions: int,
    jammers: int,
    seed: int,
    shard_size: int = DEFAULT_SHARD_SIZE,
    workers: int | None = None,
    scheduler: str | None = None,
    executor: Executor | Callable[[], Executor] | None = None,
    progress: bool | None = None,
    retries: int = 2,
    scenario_options: dict[str, Any] | None = None,
) -> GenerateReport:
    """Generate (or resume) a demonstration dataset and report what was done.

    Parameters are those of :func:`generate_dataset`.

    Returns
    -------
    GenerateReport
    """
    t0 = time.perf_counter()
    config = _make_config(missions, regions, jammers, seed, shard_size, scenario_options)
    fingerprint = _fingerprint(config)
    root = Path(out_dir)
    _check_output_dir(root, fingerprint)

    ranges = [
        (i, a, min(a + shard_size, missions)) for i, a in enumerate(range(0, missions, shard_size))
    ]
    done: dict[int, dict] = {}
    versions = json.dumps(_versions(), sort_keys=True)
    for index, a, b in ranges:
        existing = _existing_shard(root, index, a, b, fingerprint, versions)
        if existing is not None:
            done[index] = existing
    todo = [
        {
            "out_dir": str(root.resolve()),
            "config": config,
            "fingerprint": fingerprint,
            "index": index,
            "start": a,
            "stop": b,
        }
        for index, a, b in ranges
        if index not in done
    ]
    retried = deaths = 0
    timings: dict[str, float] = {}
    if done:
        log.info("generate: %d of %d shard(s) already complete", len(done), len(ranges))
    if todo:
        if executor is None:
            executor = ExecutorFactory(workers, scheduler, preload=_PRELOAD)
        try:
            report = run_tasks(
                executor,
                _shard_task,
                todo,
                desc="generate",
                unit="shard",
                progress=progress,
                retries=retries,
            )
        finally:
            if isinstance(executor, ExecutorFactory):
                executor.close()
        retried, deaths = report.retried, report.worker_deaths
        for summary in report.results:
            done[summary["index"]] = summary
            for k, v in summary["timings"].items():
                timings[k] = timings.get(k, 0.0) + v
        if retried:
            log.warning(
                "generate: %d worker process death(s); %d shard task(s) were resubmitted",
                deaths,
                retried,
            )
    shards = [done[index] for index, _, _ in ranges]
    for table in TABLES:
        # Leftovers of a killed run; nothing of ours is writing any more.
        for stale in (root / table).glob(".part-*.tmp"):
            _unlink_quietly(stale)
    manifest = _manifest(config, fingerprint, shards)
    text = json.dumps(manifest, indent=2, sort_keys=False) + "\n"
    _atomic_write_bytes(root / MANIFEST_NAME, text.encode("utf-8"))
    return GenerateReport(
        out_dir=root,
        shards=len(ranges),
        written=len(todo),
        skipped=len(ranges) - len(todo),
        retried=retried,
        worker_deaths=deaths,
        seconds=time.perf_counter() - t0,
        timings=timings,
    )


def generate_dataset(
    out_dir: str | os.PathLike[str],
    *,
    missions: int,
    regions: int,
    jammers: int,
    seed: int,
    shard_size: int = DEFAULT_SHARD_SIZE,
    workers: int | None = None,
    scheduler: str | None = None,
    executor: Executor | Callable[[], Executor] | None = None,
    progress: bool | None = None,
    retries: int = 2,
    scenario_options: dict[str, Any] | None = None,
) -> Path:
    """Write the demonstration datasets D0/D1 (both hypotheses of K missions) to ``out_dir``.

    Rerunning the same call resumes an interrupted job: complete shards are
    kept, missing ones generated, and the manifest written last.

    Parameters
    ----------
    out_dir : path-like
        Dataset directory (created if needed).
    missions : int
        Number of missions K.
    regions : int
        Target regions per mission N.
    jammers : int
        Jammers per mission J (a crowded layout may place fewer; see
        :func:`gdbn.datasets.generator.random_scenario`).
    seed : int
        Dataset seed; mission ``i`` uses child ``i`` of ``SeedSequence(seed)``.
    shard_size : int
        Missions per shard (one task each).
    workers : int or None
        0/1: in this process; ``W > 1``: a pool of ``W`` processes; None: one
        per core.
    scheduler : str or None
        Dask scheduler address; the job runs on that cluster (needs the
        ``gdbn[dask]`` extra and an ``out_dir`` all workers can write).
    executor : Executor or callable returning one, optional
        Overrides ``workers`` and ``scheduler``.
    progress : bool or None
        Progress bar; None shows it when stderr is a terminal.
    retries : int
        Extra attempts for a shard whose worker process dies.
    scenario_options : dict, optional
        Keyword options of :func:`~gdbn.datasets.generator.random_scenario`
        (``jitter_m``, ``power_choices_w``, ...); recorded in the manifest.

    Returns
    -------
    Path
        ``out_dir``.

    Raises
    ------
    DatasetError
        If ``out_dir`` holds a dataset of another configuration.
    DatasetWriteError
        If ``out_dir`` cannot be written (read-only, disk full, not a directory).
    gdbn.executors.TaskFailed
        If a shard's worker process died more than ``retries + 1`` times.
    """
    report = generate(
        out_dir,
        missions=missions,
        regions=regions,
        jammers=jammers,
        seed=seed,
        shard_size=shard_size,
        workers=workers,
        scheduler=scheduler,
        executor=executor,
        progress=progress,
        retries=retries,
        scenario_options=scenario_options,
    )
    log.info(
        "generate: %d shard(s) in '%s' (%d written, %d kept) in %.1f s",
        report.shards,
        report.out_dir,
        report.written,
        report.skipped,
        report.seconds,
    )
    return report.out_dir


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry: ``python -m gdbn.datasets.generate --missions K ... --out DIR``."""
    parser = argparse.ArgumentParser(
        prog="python -m gdbn.datasets.generate",
        description="Write the demonstration datasets D0/D1 (sharded Parquet + manifest.json).",
    )
    parser.add_argument("--missions", type=int, required=True, help="number of missions K")
    parser.add_argument("--regions", type=int, default=10, help="target regions per mission N")
    parser.add_argument("--jammers", type=int, default=3, help="jammers per mission J")
    parser.add_argument("--seed", type=int, default=0, help="dataset seed")
    parser.add_argument("--out", required=True, help="output directory")
    parser.add_argument("--shard-size", type=int, default=DEFAULT_SHARD_SIZE)
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--workers", type=int, default=None, help="worker processes (0/1: inline)")
    group.add_argument("--scheduler", default=None, help="Dask scheduler address")
    parser.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None)
    args = parser.parse_args(argv)
    try:
        report = generate(
            args.out,
            missions=args.missions,
            regions=args.regions,
            jammers=args.jammers,
            seed=args.seed,
            shard_size=args.shard_size,
            workers=args.workers,
            scheduler=args.scheduler,
            progress=args.progress,
        )
    except (DatasetError, DatasetWriteError, ValueError, ImportError, ConnectionError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(
        json.dumps(
            {
                "out": str(report.out_dir),
                "shards": report.shards,
                "written": report.written,
                "skipped": report.skipped,
                "retried": report.retried,
                "worker_deaths": report.worker_deaths,
                "seconds": round(report.seconds, 3),
                "timings": {k: round(v, 3) for k, v in report.timings.items()},
            }
        )
    )
    return 0


if __name__ == "__main__":
    # Run the imported module's main, not this __main__ copy: worker processes
    # unpickle the task function by its module name, gdbn.datasets.generate.
    import importlib

    sys.exit(importlib.import_module("gdbn.datasets.generate").main())
