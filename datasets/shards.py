"""One shard of the demonstration datasets: scenarios -> expert -> channel -> Arrow tables.

This module owns what a shard holds: the Arrow schemas of the ``missions``
and ``steps`` tables (column meanings: :mod:`gdbn.datasets.storage`), the
per-mission seeds, the rows of one mission under both hypotheses, and the
Parquet bytes of a table (writer settings are part of the byte-for-byte
contract). Writing the bytes to disk is :mod:`gdbn.datasets.writer`'s job;
running shards as tasks is :mod:`gdbn.datasets.generate`'s.
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from gdbn.datasets.storage import META_PREFIX

__all__ = ["MISSIONS_SCHEMA", "STEPS_SCHEMA", "mission_seed", "shard_tables"]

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


def mission_seed(seed: int, mission_id: int) -> int:
    """Scenario seed of mission ``mission_id``: child ``mission_id`` of ``SeedSequence(seed)``.

    Equal to ``SeedSequence(seed).spawn(K)[mission_id]`` for any ``K > mission_id``,
    reduced to the scenario schema's range ``[0, 2**63)``.
    """
    child = np.random.SeedSequence(seed, spawn_key=(int(mission_id),))
    return int(child.generate_state(1, dtype=np.uint64)[0] >> np.uint64(1))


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


def _mission_row(
    mission_id: int, scenario_seed: int, scenario: Any, arrays: dict[str, np.ndarray]
) -> dict[str, Any]:
    """Build the ``missions`` row's scenario columns (the per-hypothesis ones come later)."""
    start, targets, jxy = arrays["start"], arrays["targets"], arrays["jxy"]
    return {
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
        "jammers_power_w": arrays["jpow"].tolist(),
        "jammers_radius_m": arrays["jrad"].tolist(),
    }


def _demo_columns(
    mission_id: int, scenario: Any, channel: Any, demo: Any, arrays: dict[str, np.ndarray]
) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """One hypothesis of a mission: its ``missions`` columns and its ``steps`` columns."""
    import torch

    from gdbn.datasets.channel import scenario_generator, sinr_derivative_db

    h = int(demo.hypothesis)
    path = np.ascontiguousarray(demo.path_xy, dtype=np.float64)
    t = path.shape[0]
    trace = channel.evaluate(torch.as_tensor(path))
    measured = channel.measure(trace.sinr_db, scenario_generator(scenario, stream=h))
    felt = trace.effective_interference_w.numpy()
    jammed = trace.any_jammed.numpy()
    sinr_true = trace.sinr_db.numpy()
    velocity = _velocity_letters(path, scenario.step_duration_s)
    leg_jammer = np.asarray(demo.leg_jammer, dtype=np.int64)
    evaded = leg_jammer >= 0
    radius = np.full(t, np.nan)
    power = np.full(t, np.nan)
    radius[evaded] = arrays["jrad"][leg_jammer[evaded]]
    power[evaded] = arrays["jpow"][leg_jammer[evaded]]
    dx, dy = _leg_frame_offsets(demo, arrays["nodes"], arrays["jxy"])
    seg = np.linalg.norm(np.diff(path, axis=0), axis=-1)
    row = {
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
    cols = {
        "mission_id": np.full(t, mission_id),
        "hypothesis": np.full(t, h),
        "step": np.arange(t),
        "leg": demo.leg,
        "x": path[:, 0],
        "y": path[:, 1],
        "vx": velocity[:, 0],
        "vy": velocity[:, 1],
        "vz": velocity[:, 2],
        "sinr_db": measured.numpy(),
        "dsinr_db": sinr_derivative_db(measured).numpy(),
        "sinr_true_db": sinr_true,
        "interference_w": felt,
        "jammer_radius_m": radius,
        "jammer_power_w": power,
        "jammer_dx_m": dx,
        "jammer_dy_m": dy,
        "jammed": jammed,
        "leg_jammer": leg_jammer,
        "target_at": demo.target_at,
    }
    return row, {k: np.asarray(v) for k, v in cols.items()}


def _mission_rows(
    mission_id: int,
    scenario_seed: int,
    scenario: Any,
    demos: Sequence[Any],
    timings: dict[str, float],
) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Build the ``missions`` row and the ``steps`` columns of one mission (both hypotheses)."""
    from gdbn.datasets.channel import Channel

    t0 = time.perf_counter()
    channel = Channel(scenario)
    start = np.asarray(scenario.start, dtype=np.float64)
    targets = np.asarray([t.position for t in scenario.targets], dtype=np.float64).reshape(-1, 2)
    arrays = {
        "start": start,
        "targets": targets,
        "nodes": np.concatenate([start[None], targets]),
        "jxy": np.asarray([j.position for j in scenario.jammers], dtype=np.float64).reshape(-1, 2),
        "jpow": np.asarray([j.power_w for j in scenario.jammers], dtype=np.float64),
        "jrad": np.asarray([j.radius_m for j in scenario.jammers], dtype=np.float64),
    }
    row = _mission_row(mission_id, scenario_seed, scenario, arrays)
    cols: dict[str, list[np.ndarray]] = {name: [] for name in STEPS_SCHEMA.names}
    for demo in demos:
        demo_row, demo_cols = _demo_columns(mission_id, scenario, channel, demo, arrays)
        row.update(demo_row)
        for name, values in demo_cols.items():
            cols[name].append(values)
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

    draw = _mission_drawer(config)
    timings = {} if timings is None else timings
    rows: list[dict[str, Any]] = []
    steps: list[dict[str, np.ndarray]] = []
    for mission_id in range(start, stop):
        t0 = time.perf_counter()
        seed = mission_seed(config["seed"], mission_id)
        scenario = draw(seed)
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


def _mission_drawer(config: dict[str, Any]):
    """Return ``seed -> Scenario`` for the config's world (or scenario options)."""
    from gdbn.datasets.generator import random_scenario, scenario_from_world

    n_regions, n_jammers = config["regions"], config["jammers"]
    if "world" in config:
        from gdbn.datasets.world import parse_world

        world = parse_world(config["world"], source="config.world")
        return lambda seed: scenario_from_world(world, n_regions, n_jammers, seed)
    kwargs = _scenario_kwargs(config)
    return lambda seed: random_scenario(n_regions, n_jammers, seed, **kwargs)


def _scenario_kwargs(config: dict[str, Any]) -> dict[str, Any]:
    kwargs = dict(config["scenario"])
    for key in ("area_m", "power_choices_w", "radius_choices_m"):
        if isinstance(kwargs.get(key), list):
            kwargs[key] = tuple(kwargs[key])
    return kwargs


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

