"""Results tables of an evaluation: one row per flight, its parquet schema, the ratios.

This module owns the table ``results.parquet`` holds: :func:`_row` (every
metric of a run record, the localisation error per true jammer and the cost
of in-situ learning), :func:`result_schema`, the per-scenario ratios to the
jammer-unaware and expert flights (:func:`_add_ratios`) and the atomic
parquet writer.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from gdbn.inference.evaluation_suite import REFERENCE_POLICY

__all__ = ["result_schema"]


def _row(task: dict[str, Any], scenario: Any, record: Any) -> dict[str, Any]:
    traj = np.asarray(record.trajectory, dtype=float)
    est = np.array([e.position for e in record.jammer_estimates], dtype=float).reshape(-1, 2)
    means = np.array((record.extra or {}).get("jammer_posterior_means", []),
                     dtype=float).reshape(-1, 2)
    true_xy, encountered, errors, errors_mean = [], [], [], []
    for j in scenario.jammers:
        p = np.asarray(j.position, dtype=float)
        true_xy.append(p)
        d_path = np.hypot(*(traj - p).T) if len(traj) else np.array([np.inf])
        encountered.append(bool(d_path.min() <= j.radius_m))
        if len(est):
            # the estimate matched to this jammer is the nearest theta*; its
            # tracker's posterior mean (MMSE) is scored beside it
            k = int(np.argmin(np.hypot(*(est - p).T)))
            errors.append(float(np.hypot(*(est[k] - p))))
            errors_mean.append(float(np.hypot(*(means[k] - p))) if k < len(means) else math.nan)
        else:
            errors.append(math.nan)
            errors_mean.append(math.nan)
    enc_err = np.array([e for e, hit in zip(errors, encountered, strict=True) if hit])
    true_xy = np.asarray(true_xy, dtype=float).reshape(-1, 2)
    q = (record.extra or {}).get("qlearning", {})
    training = [float(v) for v in q.get("training_interference_w", [])]
    # Only in-situ training flies through the real jammers: its cost of learning.
    learning = (
        (sum(training) + record.total_interference_w) / (len(training) + 1)
        if q.get("training") == "in_situ" else math.nan
    )
    if task["policy"] == "bai" and enc_err.size:
        loc_rmse = float(np.sqrt(np.mean(enc_err**2))) if np.isfinite(enc_err).all() else math.inf
    else:
        loc_rmse = math.nan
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
        "n_encountered": int(sum(encountered)),
        "loc_rmse_m": loc_rmse,
        "jammer_true_x": true_xy[:, 0].tolist(),
        "jammer_true_y": true_xy[:, 1].tolist(),
        "jammer_encountered": encountered,
        "jammer_error_m": errors,
        "jammer_error_mean_m": errors_mean,
        "estimate_x": est[:, 0].tolist(),
        "estimate_y": est[:, 1].tolist(),
        "training_episodes": len(training),
        "learning_interference_w": float(learning),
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
        ("detections", i64), ("n_estimates", i64), ("n_encountered", i64), ("loc_rmse_m", f64),
        ("jammer_true_x", pa.list_(f64)), ("jammer_true_y", pa.list_(f64)),
        ("jammer_encountered", pa.list_(pa.bool_())), ("jammer_error_m", pa.list_(f64)),
        ("jammer_error_mean_m", pa.list_(f64)),
        ("estimate_x", pa.list_(f64)), ("estimate_y", pa.list_(f64)),
        ("training_episodes", i64), ("learning_interference_w", f64),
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
