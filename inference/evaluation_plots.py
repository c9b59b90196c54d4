"""Figures of an evaluation suite (the paper's Figs. 3-6), drawn from its results.

This module owns the pictures ``gdbn evaluate`` leaves in ``figures/``: for
every sweep, total interference and completion time against the sweep's
variable with 95% intervals for every policy (Figs. 4 and 5); for every sweep
the agent flew, localisation (estimate offsets from the true jammers, RMSE
and the number of estimated jammers, Fig. 6); the suite's episode in the
style of Fig. 3; and, for a suite whose points draw from world files, one
panel per checked figure of the worlds suite (the agent's value and 95%
interval per point, beside the suite's thresholds). Every file is written
atomically.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["draw_all"]

STYLE = {
    "expert": dict(color="tab:green", marker="o", label="expert (knows the jammers)"),
    "bai": dict(color="tab:blue", marker="s", label="active inference (bai)"),
    "qlearning": dict(color="tab:orange", marker="^", label="Q-learning (trained on the prior)"),
    "qlearning_insitu": dict(color="tab:red", marker="v",
                             label="Q-learning in situ (final flight)"),
    "unaware": dict(color="0.5", marker="x", ls="--", label="jammer-unaware H0 tour"),
    "ppo": dict(color="tab:purple", marker="D", label="PPO (trained on the prior)"),
    "dqn": dict(color="tab:brown", marker="P", label="DQN (trained on the prior)"),
}
XLABEL = {"regions": "regions N", "jammers": "jammers J"}


def _save(fig: Any, path: Path) -> Path:
    from gdbn.inference.plots import save_figure

    return save_figure(fig, path, bbox_inches="tight")


def _series(summary: list[dict], sweep: str, policy: str, metric: str):
    rows = sorted((r for r in summary if r["sweep"] == sweep and r["policy"] == policy
                   and r["metric"] == metric), key=lambda r: r["x"])
    x = np.array([r["x"] for r in rows], dtype=float)
    m = np.array([r["mean"] for r in rows], dtype=float)
    lo = np.array([r["ci_low"] for r in rows], dtype=float)
    hi = np.array([r["ci_high"] for r in rows], dtype=float)
    return x, m, np.where(np.isfinite(lo), lo, m), np.where(np.isfinite(hi), hi, m)


def _band(ax: Any, summary: list[dict], sweep: str, policy: str, metric: str,
          label: str | None = None, **overrides: Any) -> None:
    x, m, lo, hi = _series(summary, sweep, policy, metric)
    if not x.size:
        return
    style = {**STYLE.get(policy, {}), **overrides}
    style["label"] = label or style.get("label", policy)
    ax.plot(x, m, ms=5, lw=1.5, **style)
    ax.fill_between(x, lo, hi, color=style.get("color"), alpha=0.2, lw=0)


def draw_all(root: Path, table: list[dict], summary: list[dict], suite: Any) -> list[Path]:
    """Draw every figure of a finished evaluation into ``root / "figures"``."""
    import matplotlib

    matplotlib.use("Agg")
    figdir = Path(root) / "figures"
    figdir.mkdir(parents=True, exist_ok=True)
    paths = []
    policies = suite.flown_policies()
    for sweep in dict.fromkeys(p.sweep for p in suite.points):
        paths.append(_interference_time(figdir, summary, sweep, policies))
        if "bai" in policies:
            paths.append(_localisation(figdir, table, summary, sweep))
    if "bai" in policies and any(p.world is not None for p in suite.points):
        paths.append(_world_checks(figdir, summary, suite))
    episode = _episode(root, figdir, suite)
    if episode is not None:
        paths.append(episode)
    return paths


# (metric, title) of the worlds figure: the agent's figures the worlds suite checks
_WORLD_PANELS = (
    ("interference_reduction_pooled", "interference reduction vs unaware"),
    ("objective_ratio_vs_expert", "objective (5) / expert's"),
    ("below_floor_excess_vs_expert", "steps SINR < Gamma_min, minus expert's"),
    ("time_ratio_vs_expert", "completion time / expert's"),
    ("loc_rmse_m", "localisation RMSE (m)"),
    ("n_spurious", "spurious estimates per flight"),
    ("loc_missed_fraction", "encountered jammers missed"),
    ("false_detections_per_km", "false detections per km (J = 0)"),
)


def _world_checks(figdir: Path, summary: list[dict], suite: Any) -> Path:
    """Bars of the agent's checked figures per point, with the suite's thresholds."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 4, figsize=(17, 7.5), dpi=110)
    names = [p.name for p in suite.points]
    for ax, (metric, title) in zip(axes.flat, _WORLD_PANELS, strict=True):
        rows = {r["point"]: r for r in summary if r["policy"] == "bai" and r["metric"] == metric}
        shown = [n for n in names if n in rows and math.isfinite(rows[n]["mean"])]
        m = np.array([rows[n]["mean"] for n in shown], dtype=float)
        lo = np.array([rows[n]["ci_low"] for n in shown], dtype=float)
        hi = np.array([rows[n]["ci_high"] for n in shown], dtype=float)
        err = np.vstack([np.where(np.isfinite(lo), m - lo, 0.0),
                         np.where(np.isfinite(hi), hi - m, 0.0)])
        ax.bar(range(len(shown)), m, yerr=err, color=STYLE["bai"]["color"], alpha=0.8,
               capsize=3)
        for c in suite.checks:
            if c.policy == "bai" and c.metric == metric:
                ax.axhline(c.value, color="red", lw=1, ls=":" if c.target else "--")
        ax.set_xticks(range(len(shown)), shown, rotation=45, ha="right", fontsize=7)
        ax.set_title(title, fontsize=9)
        ax.grid(alpha=0.3, axis="y")
    fig.suptitle("worlds: the agent's checked figures per point, mean and 95% interval "
                 "(red: requirement dashed, target dotted)")
    fig.tight_layout()
    return _save(fig, figdir / "worlds_checks.png")


def _interference_time(figdir: Path, summary: list[dict], sweep: str, policies: list[str]) -> Path:
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), dpi=110)
    ax = axes[0]
    for p in policies:
        _band(ax, summary, sweep, p, "total_interference_w")
    if "qlearning_insitu" in policies:
        _band(ax, summary, sweep, "qlearning_insitu", "learning_interference_w",
              label="Q-learning in situ (mean over its learning flights)")
        ax.lines[-1].set_linestyle(":")
    ax.set_yscale("symlog", linthresh=1e-6)
    ax.set_ylim(bottom=0)
    ax.set_ylabel("total interference (W, symlog)")
    ax.set_title("(a) total interference")
    ax = axes[1]
    for p in policies:
        _band(ax, summary, sweep, p, "completion_time_s")
    ax.set_ylabel("completion time (s)")
    ax.set_title("(b) completion time")
    for ax in axes:
        ax.set_xlabel(XLABEL.get(sweep, sweep))
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, loc="best")
    fig.suptitle(f"sweep '{sweep}': mean and 95% interval per point")
    return _save(fig, figdir / f"{sweep}_interference_time.png")


def _localisation(figdir: Path, table: list[dict], summary: list[dict], sweep: str) -> Path:
    import matplotlib.pyplot as plt

    rows = [r for r in table if r["sweep"] == sweep and r["policy"] == "bai"]
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.4), dpi=110)
    ax = axes[0]
    xs = sorted({r["x"] for r in rows})
    cmap = plt.get_cmap("viridis")
    for i, x in enumerate(xs):
        dx, dy = [], []
        for r in rows:
            if r["x"] != x or not r["estimate_x"]:
                continue
            est = np.column_stack([r["estimate_x"], r["estimate_y"]])
            # the one-to-one matching of the results rows (gdbn.inference.matching)
            for tx, ty, hit, k in zip(r["jammer_true_x"], r["jammer_true_y"],
                                      r["jammer_encountered"], r["jammer_estimate"], strict=True):
                if hit and k >= 0:
                    dx.append(est[k, 0] - tx)
                    dy.append(est[k, 1] - ty)
        ax.plot(dx, dy, "s", ms=3.5, color=cmap(i / max(len(xs) - 1, 1)), alpha=0.7,
                label=f"{XLABEL.get(sweep, sweep).split()[-1]} = {x:g}")
    for radius, ls in ((10, "-"), (20, "--")):
        ax.add_patch(plt.Circle((0, 0), radius, fill=False, ec="red", ls=ls, lw=1))
    ax.plot(0, 0, "o", mfc="none", mec="red", ms=10, mew=2, label="true jammer", zorder=1)
    ax.set_aspect("equal")
    lim = 40.0
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    ax.set_xlabel("estimate - true, x (m)")
    ax.set_ylabel("estimate - true, y (m)")
    ax.set_title("(a) estimates (squares) around the true jammer\n(circles: 10 m and 20 m)")
    ax.legend(fontsize=6, loc="upper right", ncol=2)
    ax = axes[1]
    _band(ax, summary, sweep, "bai", "loc_rmse_m", label="RMSE of theta* (eq. 20)")
    _band(ax, summary, sweep, "bai", "loc_rmse_posterior_mean_m",
          label="RMSE of the posterior mean", color="tab:purple", marker="D", ls=":")
    ax.axhline(20, color="red", ls="--", lw=1, label="20 m (paper)")
    ax.axhline(10, color="red", ls=":", lw=1, label="10 m (target)")
    ax.set_ylim(bottom=0)
    ax.set_ylabel("RMSE over encountered jammers (m)")
    ax.set_title("(b) localisation RMSE")
    ax.legend(fontsize=7)
    ax = axes[2]
    _band(ax, summary, sweep, "bai", "n_estimates", label="estimated jammers")
    x, m, lo, hi = _series(summary, sweep, "bai", "n_encountered")
    if x.size:
        ax.plot(x, m, "o--", color="red", ms=4, label="encountered jammers")
        ax.fill_between(x, lo, hi, color="red", alpha=0.15, lw=0)
    true = sorted({(r["x"], r["jammers"]) for r in rows})
    if true:
        ax.plot([t[0] for t in true], [t[1] for t in true], "k:", lw=1, label="true jammers")
    ax.set_ylabel("jammers per mission")
    ax.set_title("(c) estimated vs true jammers")
    ax.legend(fontsize=7)
    for ax in axes[1:]:
        ax.set_xlabel(XLABEL.get(sweep, sweep))
        ax.grid(alpha=0.3)
    return _save(fig, figdir / f"{sweep}_localisation.png")


def _episode(root: Path, figdir: Path, suite: Any) -> Path | None:
    path = Path(root) / "episode" / "RUN.json"
    if suite.episode is None or not path.exists():
        return None
    from gdbn.inference.evaluation_models import scenario_of
    from gdbn.inference.evaluation_suite import plan_tasks
    from gdbn.inference.plots import plot_run
    from gdbn.inference.records import RunRecord

    record = RunRecord.load(path)
    task = next(t for t in plan_tasks(suite) if t["point"] == suite.episode.point
                and t["seed_index"] == suite.episode.seed_index)
    scenario = scenario_of(task)
    title = (f"{suite.name}/{suite.episode.point} seed {scenario.seed}: bai, "
             f"{record.path_length_m:.0f} m, I = {record.total_interference_w:.2e} W")
    if not math.isfinite(record.total_interference_w):
        title = None
    return plot_run(record, scenario, figdir / "episode.png", title=title)
