"""Figures of flown missions, in the style of the paper's Fig. 3.

This module owns the picture a person looks at after a run: the targets
(blue), the CBS, the true jammers (red X with their disks, drawn from the
scenario for the reader only), the jammer posterior particles (green), the
estimates theta* (red circles) and the flown path coloured by jamming.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["plot_run", "save_figure"]


def plot_run(record: Any, scenario: Any, path: str | os.PathLike[str], title: str | None = None):
    """Draw a run record over its scenario and save it as an image.

    Parameters
    ----------
    record : RunRecord
    scenario : Scenario
        The scenario flown (its true jammers are drawn for the reader).
    path : path
        Output image (``.png``); written atomically.
    title : str, optional

    Returns
    -------
    Path
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    traj = np.asarray(record.trajectory)
    jammed = np.asarray(record.jammed, dtype=bool)
    fig, ax = plt.subplots(figsize=(6.4, 6.4), dpi=110)
    w, h = scenario.area_m
    for j in scenario.jammers:
        ax.add_patch(plt.Circle(j.position, j.radius_m, color="red", alpha=0.12, lw=0))
        ax.plot(*j.position, "x", color="red", ms=10, mew=2.5)
    particles = (record.extra or {}).get("posterior", {})
    for tracker in particles.get("trackers", []):
        xy = np.asarray(tracker.get("xy", []))
        if xy.size:
            ax.plot(xy[:, 0], xy[:, 1], "+", color="green", ms=3, alpha=0.35)
    for est in record.jammer_estimates:
        ax.add_patch(
            plt.Circle(est.position, est.radius_m, fill=False, ec="red", lw=1.8, ls="-")
        )
    ax.plot(traj[:, 0], traj[:, 1], "-", color="0.2", lw=1.0, label="UAV path")
    if jammed.any():
        ax.plot(traj[jammed, 0], traj[jammed, 1], ".", color="orange", ms=3, label="jammed")
    tx = np.array([t.position for t in scenario.targets])
    ax.plot(tx[:, 0], tx[:, 1], "o", color="tab:blue", ms=7, label="targets")
    for k, i in enumerate(record.visited):
        ax.annotate(str(k + 1), scenario.targets[i].position, fontsize=7,
                    xytext=(4, 4), textcoords="offset points")
    ax.plot(*scenario.base_station.position, "^", color="black", ms=9, label="CBS")
    for d in record.detections:
        ax.plot(*d.position, "s", mfc="none", mec="purple", ms=6)
    ax.set_xlim(0, w)
    ax.set_ylim(0, h)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(
        title
        or f"{record.policy}: {record.path_length_m:.0f} m, "
        f"I = {record.total_interference_w:.2e} W, {record.jammed_steps} jammed steps"
    )
    ax.legend(loc="upper right", fontsize=7)
    return save_figure(fig, path)


def save_figure(fig: Any, path: str | os.PathLike[str], **savefig_kwargs: Any) -> Path:
    """Save a matplotlib figure through a temporary file and a rename, then close it.

    A crash or a full disk never leaves a half-written image at ``path``.
    """
    import matplotlib.pyplot as plt

    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp{path.suffix}")
    try:
        fig.savefig(tmp, **savefig_kwargs)
        os.replace(tmp, path)
    finally:
        plt.close(fig)
        tmp.unlink(missing_ok=True)
    return path
