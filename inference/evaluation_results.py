"""Results tables of an evaluation: one row per flight, its parquet schema, the ratios.

This module owns the table ``results.parquet`` holds: :func:`_row` (every
metric of a run record; per true jammer its position (``jammer_true_x/y``:
at the end of the flight for a moving jammer), whether the path encountered
it (by its world's rule), its
one-to-one matched estimate (``-1`` for none), the error, the matched
tracker's spread and whether its 90% region holds the truth, all from
:func:`gdbn.inference.matching.score_flight`; and the cost of in-situ
learning), the figures the worlds suite checks (:func:`_world_metrics`:
objective (5), steps with the true SINR below Gamma_min, targets missed that
were live long enough to reach), :func:`result_schema`, the per-scenario
ratios to the jammer-unaware and expert flights (:func:`_add_ratios`) and
the atomic parquet writer.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from gdbn.inference.evaluation_suite import REFERENCE_POLICY
from gdbn.inference.matching import score_flight

__all__ = ["result_schema"]


def _row(task: dict[str, Any], scenario: Any, record: Any) -> dict[str, Any]:
    est = np.array([e.position for e in record.jammer_estimates], dtype=float).reshape(-1, 2)
    # the one score of localisation: one-to-one within 2 radii, missed and
    # spurious counted (gdbn.inference.matching)
    # the scenario, not its jammer list: encounters follow its world (moving,
    # switching, physical) and moving jammers are scored at their end positions
    score = score_flight(record, scenario)
    m = score["matching"]
    q = (record.extra or {}).get("qlearning", {})
    training = [float(v) for v in q.get("training_interference_w", [])]
    # Only in-situ training flies through the real jammers: its cost of learning.
    learning = (
        (sum(training) + record.total_interference_w) / (len(training) + 1)
        if q.get("training") == "in_situ" else math.nan
    )
    # RMSE over the matched encountered jammers, beside the number missed
    true_xy = score["true_xy"]
    bai = task["policy"] == "bai"
    loc_rmse = m.rmse_m if bai else math.nan
    return {
        "point": task["point"],
        "sweep": task["sweep"],
        "x": task["x"],
        "seed_index": task["seed_index"],
        "scenario": record.scenario,
        "scenario_seed": int(scenario.seed),
        "regions": len(scenario.targets),
        "jammers": len(scenario.jammers),
        "policy": task["policy"],
        "complete": bool(record.complete),
        "visited": len(record.visited),
        "missed": len(record.missed),
        "total_interference_w": float(record.total_interference_w),
        "jammed_steps": int(record.jammed_steps),
        "path_length_m": float(record.path_length_m),
        "completion_time_s": float(record.completion_time_s),
        "wall_time_s": float(record.wall_time_s),
        "dropped_observations": int(record.dropped_observations),
        "detections": len(record.detections),
        "n_estimates": len(record.jammer_estimates),
        "n_encountered": m.n_encountered,
        "n_jammers_missed": m.n_missed,
        "n_spurious": m.n_spurious,
        "loc_rmse_m": loc_rmse,
        "loc_spread_rms_m": float(score["spread_rms_m"]) if bai else math.nan,
        "loc_coverage_90": float(score["coverage"]) if bai else math.nan,
        "jammer_true_x": true_xy[:, 0].tolist(),
        "jammer_true_y": true_xy[:, 1].tolist(),
        "jammer_encountered": m.encountered.tolist(),
        "jammer_estimate": m.estimate_of.tolist(),
        "jammer_error_m": m.error_m.tolist(),
        "jammer_error_mean_m": score["error_mean_m"].tolist(),
        "jammer_spread_m": score["spread_m"].tolist(),
        "jammer_covered_90": list(score["covered"]),
        "estimate_x": est[:, 0].tolist(),
        "estimate_y": est[:, 1].tolist(),
        "training_episodes": len(training),
        "learning_interference_w": float(learning),
        **_world_metrics(scenario, record),
    }


def _world_metrics(scenario: Any, record: Any) -> dict[str, Any]:
    """Objective (5), steps below Gamma_min and reachable targets missed, of one flight.

    Steps are counted as the environment charges them: t = 1..T, the UAV at
    ``trajectory[t]`` at step t (:class:`gdbn.datasets.env.UavJammingEnv`).

    Returns
    -------
    dict
        ``objective``: ``lambda_1 path_length_m + lambda_2 total_interference_w``;
        ``steps``: T; ``below_floor_steps``: steps whose true SINR (eq. 4,
        the channel's, not the noisy measurement) is below ``sinr_min_db``;
        ``reachable_missed``: targets the flight never visited, less those
        that appeared too late to reach
        (:func:`gdbn.datasets.expert.knowledge.target_outcomes`).
    """
    import torch

    from gdbn.datasets import physics
    from gdbn.datasets.channel import Channel
    from gdbn.datasets.expert.knowledge import target_outcomes

    obj = scenario.objective
    traj = np.asarray(record.trajectory, dtype=float).reshape(-1, 2)
    below = 0
    if len(traj) > 1:  # the whole path at once (eq. 4, the channel's true SINR)
        sinr_db = Channel(scenario).evaluate(torch.from_numpy(traj[1:]), start_step=1).sinr_db
        below = int(physics.sinr_floor_violated(sinr_db, scenario.channel.sinr_min_db).sum())
    # the expert's rule (gdbn.datasets.expert.knowledge), so "reachable" is defined once
    unreachable = target_outcomes(scenario, traj, record.visited)[1] if len(traj) else ()
    missed = len(scenario.targets) - len(set(record.visited)) - len(unreachable)
    return {
        "objective": float(obj.lambda_distance * record.path_length_m
                           + obj.lambda_interference * record.total_interference_w),
        "steps": max(len(traj) - 1, 0),
        "below_floor_steps": int(below),
        "reachable_missed": int(missed),
    }


def result_schema():
    """Return the pyarrow schema of ``results.parquet``."""
    import pyarrow as pa

    f64, i64, s = pa.float64(), pa.int64(), pa.string()
    return pa.schema([
        ("point", s), ("sweep", s), ("x", f64), ("seed_index", i64), ("scenario", s),
        ("scenario_seed", i64), ("regions", i64), ("jammers", i64), ("policy", s),
        ("complete", pa.bool_()), ("visited", i64), ("missed", i64),
        ("total_interference_w", f64), ("jammed_steps", i64), ("path_length_m", f64),
        ("completion_time_s", f64), ("wall_time_s", f64), ("dropped_observations", i64),
        ("detections", i64), ("n_estimates", i64), ("n_encountered", i64),
        ("n_jammers_missed", i64), ("n_spurious", i64), ("loc_rmse_m", f64),
        ("loc_spread_rms_m", f64), ("loc_coverage_90", f64),
        ("jammer_true_x", pa.list_(f64)), ("jammer_true_y", pa.list_(f64)),
        ("jammer_encountered", pa.list_(pa.bool_())), ("jammer_estimate", pa.list_(i64)),
        ("jammer_error_m", pa.list_(f64)), ("jammer_error_mean_m", pa.list_(f64)),
        ("jammer_spread_m", pa.list_(f64)), ("jammer_covered_90", pa.list_(pa.bool_())),
        ("estimate_x", pa.list_(f64)), ("estimate_y", pa.list_(f64)),
        ("training_episodes", i64), ("learning_interference_w", f64),
        ("objective", f64), ("steps", i64), ("below_floor_steps", i64),
        ("reachable_missed", i64),
        ("interference_reduction", f64), ("time_ratio_vs_expert", f64),
    ])


def _add_ratios(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Add interference reduction vs unaware and completion time vs expert per scenario."""
    by_key = {(r["point"], r["seed_index"], r["policy"]): r for r in rows}
    out = []
    for r in rows:
        ref = by_key.get((r["point"], r["seed_index"], REFERENCE_POLICY))
        exp = by_key.get((r["point"], r["seed_index"], "expert"))
        red = math.nan
        if ref is not None and ref["total_interference_w"] > 0:
            red = 1.0 - r["total_interference_w"] / ref["total_interference_w"]
        ratio = math.nan
        if exp is not None and exp["completion_time_s"] > 0:
            ratio = r["completion_time_s"] / exp["completion_time_s"]
        out.append({**r, "interference_reduction": red, "time_ratio_vs_expert": ratio})
    return out


def _write_parquet(path: Path, rows: list[dict[str, Any]]) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    schema = result_schema()
    table = pa.Table.from_pylist(rows, schema=schema)
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        pq.write_table(table, tmp)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
