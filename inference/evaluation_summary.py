"""Summary statistics of an evaluation: intervals, the suite's checks, CSV and Markdown.

This module owns what ``summary.csv``, ``summary.md`` and ``summary.json``
say: per point, policy and metric the mean and a 95% interval (Student t for
per-scenario means, a seeded percentile bootstrap over scenarios for pooled
ratios, RMSE, spread and coverage; localisation from the one-to-one
matching of :mod:`gdbn.inference.matching`, missed and spurious counted),
each check of the suite with its measured value, and the text of the CSV
and Markdown tables (written by :mod:`gdbn.inference.evaluation`). Every
policy that is not itself a learner is compared with each learned baseline
the suite flies (``interference_ratio_vs_qlearning``, ``_vs_qlearning_insitu``,
``_vs_ppo``, ``_vs_dqn``): a pooled ratio of summed interference with a
bootstrap over the point's scenarios.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from gdbn.inference.evaluation_suite import (
    _POINT_METRICS,
    COMPARATORS,
    POLICIES,
    REFERENCE_POLICY,
    Suite,
)

__all__ = ["SUMMARY_COLUMNS", "format_checks", "summarise", "summary_markdown"]

N_BOOTSTRAP = 2000



def _t_interval(values: np.ndarray) -> tuple[float, float, float]:
    from scipy import stats

    v = values[np.isfinite(values)]
    if v.size == 0:
        return math.nan, math.nan, math.nan
    mean = float(v.mean())
    if v.size == 1:
        return mean, math.nan, math.nan
    half = float(stats.t.ppf(0.975, v.size - 1) * v.std(ddof=1) / math.sqrt(v.size))
    return mean, mean - half, mean + half


def _bootstrap(
    stat: Callable[[np.ndarray], float], n: int, seed: int
) -> tuple[float, float, float]:
    """Statistic over all n scenarios and a percentile bootstrap 95% interval."""
    value = stat(np.arange(n))
    if n < 2 or not math.isfinite(value):
        return value, math.nan, math.nan
    rng = np.random.default_rng(seed)
    draws = np.array([stat(rng.integers(0, n, n)) for _ in range(N_BOOTSTRAP)])
    draws = draws[np.isfinite(draws)]
    if draws.size == 0:
        return value, math.nan, math.nan
    lo, hi = np.percentile(draws, [2.5, 97.5])
    return value, float(lo), float(hi)


def _ratio_of_sums(a: np.ndarray, b: np.ndarray) -> Callable[[np.ndarray], float]:
    def stat(idx: np.ndarray) -> float:
        num, den = a[idx].sum(), b[idx].sum()
        if den > 0:
            return float(num / den)
        return math.inf if num > 0 else math.nan

    return stat


def _pooled_rms(values: list[np.ndarray]) -> Callable[[np.ndarray], float]:
    """RMS of the values pooled over the scenarios ``idx`` (NaN if none)."""
    def stat(idx: np.ndarray) -> float:
        v = np.concatenate([values[i] for i in idx]) if len(idx) else np.array([])
        return float(np.sqrt(np.mean(v**2))) if v.size else math.nan

    return stat


def _pooled_fraction(hits: np.ndarray, totals: np.ndarray) -> Callable[[np.ndarray], float]:
    """sum(hits) / sum(totals) over the scenarios ``idx`` (NaN if the totals are 0)."""
    def stat(idx: np.ndarray) -> float:
        den = totals[idx].sum()
        return float(hits[idx].sum() / den) if den > 0 else math.nan

    return stat


def _localisation_metrics(prs: list[dict[str, Any]], seed: int) -> dict[str, tuple]:
    """Return the agent's localisation figures of one point, from the one-to-one matching.

    Per row the matching of :func:`gdbn.inference.matching.score_flight`
    gives, per true jammer, whether it was encountered, its matched estimate
    (-1 for none), the errors, the matched tracker's spread and whether its
    90% region holds the truth. Pooled over the point's scenarios (percentile
    bootstrap over scenarios): ``loc_rmse_m`` and
    ``loc_rmse_posterior_mean_m`` over the matched encountered jammers;
    ``loc_spread_rms_m``, the RMS of their ``sqrt(tr Sigma)``;
    ``loc_coverage_90`` over the encountered jammers (a missed one is not
    covered); ``loc_missed_fraction``. Totals (no interval):
    ``jammers_encountered``, ``jammers_missed``, ``spurious_estimates``.
    """
    def scored(r: dict[str, Any], column: str) -> np.ndarray:
        return np.array([v for v, hit, k in zip(r[column], r["jammer_encountered"],
                                                r["jammer_estimate"], strict=True)
                         if hit and k >= 0], dtype=float)

    out: dict[str, tuple] = {}
    n = len(prs)
    enc = np.array([r["n_encountered"] for r in prs], dtype=float)
    missed = np.array([r["n_jammers_missed"] for r in prs], dtype=float)
    for metric, column, offset in (("loc_rmse_m", "jammer_error_m", 13),
                                   ("loc_rmse_posterior_mean_m", "jammer_error_mean_m", 17),
                                   ("loc_spread_rms_m", "jammer_spread_m", 19)):
        values = [scored(r, column) for r in prs]
        values = [v[np.isfinite(v)] for v in values]
        if sum(v.size for v in values):
            out[metric] = _bootstrap(_pooled_rms(values), n, seed + offset)
        elif enc.sum() > 0:
            # encountered but none matched: NaN, so a check on it misses
            # instead of vanishing
            out[metric] = (math.nan, math.nan, math.nan)
    if enc.sum() > 0:
        covered = np.array([sum(bool(c) for c, hit in zip(r["jammer_covered_90"],
                                                          r["jammer_encountered"], strict=True)
                                if hit) for r in prs], dtype=float)
        # over the flights whose coverage is known (one recorded tracker per estimate)
        known = np.array([math.isfinite(r["loc_coverage_90"]) for r in prs])
        if (enc * known).sum() > 0:
            out["loc_coverage_90"] = _bootstrap(_pooled_fraction(covered * known, enc * known),
                                                n, seed + 23)
        out["loc_missed_fraction"] = _bootstrap(_pooled_fraction(missed, enc), n, seed + 29)
    for metric, total in (("jammers_encountered", enc.sum()), ("jammers_missed", missed.sum()),
                          ("spurious_estimates", sum(r["n_spurious"] for r in prs))):
        out[metric] = (float(total), math.nan, math.nan)
    return out


def _column(rows: list[dict[str, Any]], name: str) -> np.ndarray:
    return np.array([float(r[name]) for r in rows])


def _world_point_metrics(prs: list[dict[str, Any]], expert: list[dict[str, Any]] | None,
                         seed: int) -> dict[str, tuple]:
    """Return the worlds suite's figures of one policy at one point (rows by scenario).

    ``objective`` and ``reachable_missed`` are per-scenario means (t
    interval); pooled over the scenarios with a percentile bootstrap:
    ``below_floor_share`` (steps with the true SINR below Gamma_min over all
    steps), ``objective_ratio_vs_expert`` (summed objective (5) over the
    expert's), ``below_floor_excess_vs_expert`` (the share minus the
    expert's: +0.01 is one step in a hundred more) and
    ``false_detections_per_km`` (detections per km flown over the point's
    jammer-free flights, where every detection is false; absent without any).
    """
    n = len(prs)
    out = {m: _t_interval(_column(prs, m)) for m in ("objective", "reachable_missed")}
    below, steps = _column(prs, "below_floor_steps"), _column(prs, "steps")
    share = _pooled_fraction(below, steps)
    out["below_floor_share"] = _bootstrap(share, n, seed + 31)
    if expert is not None and expert is not prs:
        out["objective_ratio_vs_expert"] = _bootstrap(
            _ratio_of_sums(_column(prs, "objective"), _column(expert, "objective")), n, seed + 37)
        share_e = _pooled_fraction(_column(expert, "below_floor_steps"),
                                   _column(expert, "steps"))
        out["below_floor_excess_vs_expert"] = _bootstrap(
            lambda idx: share(idx) - share_e(idx), n, seed + 41)
    free = _column(prs, "jammers") == 0
    if free.any():
        km = _column(prs, "path_length_m") / 1000.0
        out["false_detections_per_km"] = _bootstrap(
            _pooled_fraction(_column(prs, "detections") * free, km * free), n, seed + 43)
    return out


def summarise(rows: list[dict[str, Any]], suite: Suite) -> dict[str, Any]:
    """Per point and policy: mean and 95% interval of every metric; the suite's checks."""
    out, checks = [], []
    for k, point in enumerate(suite.points):
        pr = [r for r in rows if r["point"] == point.name]
        per_policy = {p: [r for r in pr if r["policy"] == p]
                      for p in suite.flown_policies(point)}
        seeds = sorted({r["seed_index"] for r in pr})
        ref = per_policy[REFERENCE_POLICY]
        head = {"sweep": point.sweep, "point": point.name, "x": pr[0]["x"],
                "regions": pr[0]["regions"], "jammers": pr[0]["jammers"]}
        for p, prs in per_policy.items():
            if [r["seed_index"] for r in prs] != seeds:
                raise RuntimeError(f"point {point.name}: policy {p} misses scenarios")
            metrics: dict[str, tuple[float, float, float]] = {}
            for m, kind in _POINT_METRICS.items():
                if kind != "mean":  # pooled and world metrics are computed below
                    continue
                values = np.array([float(r[m]) for r in prs])
                if np.isnan(values).all():
                    continue
                metrics[m] = _t_interval(values)
            seed = 1000 * k + POLICIES.index(p)
            i_p = np.array([r["total_interference_w"] for r in prs])
            if p != REFERENCE_POLICY:
                i_ref = np.array([r["total_interference_w"] for r in ref])
                s = _bootstrap(_ratio_of_sums(i_p, i_ref), len(prs), seed)
                metrics["interference_reduction_pooled"] = (
                    1 - s[0], 1 - s[2] if math.isfinite(s[2]) else math.nan,
                    1 - s[1] if math.isfinite(s[1]) else math.nan)
            # every non-learned policy against each learned baseline (Q-learning, PPO, DQN):
            # pooled ratio of interference with a bootstrap over scenarios
            for j, q in enumerate(COMPARATORS):
                if p in COMPARATORS or q not in per_policy:
                    continue
                qr = per_policy[q]
                i_q = np.array([r["total_interference_w"] for r in qr])
                metrics[f"interference_ratio_vs_{q}"] = _bootstrap(
                    _ratio_of_sums(i_p, i_q), len(prs), seed + 7 + 10 * j)
                i_ql = np.array([r["learning_interference_w"] for r in qr])
                if np.isfinite(i_ql).all():
                    metrics[f"interference_ratio_vs_{q}_learning"] = _bootstrap(
                        _ratio_of_sums(i_p, i_ql), len(prs), seed + 11 + 10 * j)
            if p == "bai":
                metrics.update(_localisation_metrics(prs, seed))
            if point.world is not None:
                metrics.update(_world_point_metrics(prs, per_policy.get("expert"), seed))
            for m, (mean, lo, hi) in metrics.items():
                out.append({**head, "policy": p, "metric": m, "n": len(prs),
                            "mean": mean, "ci_low": lo, "ci_high": hi})
        for c in suite.checks:
            if c.points is not None and point.name not in c.points:
                continue
            hit = [o for o in out if o["point"] == point.name and o["policy"] == c.policy
                   and o["metric"] == c.metric]
            if not hit:
                continue
            value = hit[0]["mean"]
            passed = bool(math.isfinite(value) and (value <= c.value if c.op == "<="
                                                    else value >= c.value))
            checks.append({"point": point.name, "policy": c.policy, "metric": c.metric,
                           "op": c.op, "target": c.value, "value": value, "passed": passed,
                           "label": c.label, "kind": "target" if c.target else "requirement"})
    return {"rows": out, "checks": checks}


SUMMARY_COLUMNS = ("sweep", "point", "x", "regions", "jammers", "policy", "metric", "n",
                   "mean", "ci_low", "ci_high")


def summary_csv(rows: list[dict[str, Any]]) -> str:
    """Return the text of ``summary.csv`` (floats written exactly, as ``repr``)."""
    import csv
    import io

    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(SUMMARY_COLUMNS), lineterminator="\n")
    writer.writeheader()
    for r in rows:
        writer.writerow({k: (repr(v) if isinstance(v, float) else v)
                         for k, v in r.items() if k in SUMMARY_COLUMNS})
    return buf.getvalue()


# (column title, policy, metric, format) of summary.md
_MD_COLUMNS = (
    ("I expert (W)", "expert", "total_interference_w", ".1e"),
    ("I bai (W)", "bai", "total_interference_w", ".2e"),
    ("I Q (W)", "qlearning", "total_interference_w", ".2e"),
    ("I Q in situ, final (W)", "qlearning_insitu", "total_interference_w", ".2e"),
    ("I Q in situ, learning (W)", "qlearning_insitu", "learning_interference_w", ".2e"),
    ("I PPO (W)", "ppo", "total_interference_w", ".2e"),
    ("I DQN (W)", "dqn", "total_interference_w", ".2e"),
    ("I unaware (W)", "unaware", "total_interference_w", ".2e"),
    ("reduction bai", "bai", "interference_reduction_pooled", ".3f"),
    ("bai / Q", "bai", "interference_ratio_vs_qlearning", ".3f"),
    ("bai / Q in situ, final", "bai", "interference_ratio_vs_qlearning_insitu", ".3f"),
    ("bai / Q in situ, learning", "bai", "interference_ratio_vs_qlearning_insitu_learning",
     ".3f"),
    ("bai / PPO", "bai", "interference_ratio_vs_ppo", ".3f"),
    ("bai / DQN", "bai", "interference_ratio_vs_dqn", ".3f"),
    ("T bai / expert", "bai", "time_ratio_vs_expert", ".3f"),
    ("T Q / expert", "qlearning", "time_ratio_vs_expert", ".3f"),
    ("jammers encountered", "bai", "jammers_encountered", ".0f"),
    ("missed", "bai", "jammers_missed", ".0f"),
    ("RMSE theta* over matched (m)", "bai", "loc_rmse_m", ".1f"),
    ("RMSE mean over matched (m)", "bai", "loc_rmse_posterior_mean_m", ".1f"),
    ("spread RMS (m)", "bai", "loc_spread_rms_m", ".1f"),
    ("90% coverage", "bai", "loc_coverage_90", ".2f"),
    ("spurious", "bai", "spurious_estimates", ".0f"),
    ("Q complete", "qlearning", "complete", ".2f"),
    ("Q in situ complete", "qlearning_insitu", "complete", ".2f"),
    ("PPO complete", "ppo", "complete", ".2f"),
    ("DQN complete", "dqn", "complete", ".2f"),
)
# columns of summary.md added when a point draws from a world file (the worlds suite)
_MD_WORLD_COLUMNS = (
    ("expert complete", "expert", "complete", ".2f"),
    ("bai complete", "bai", "complete", ".2f"),
    ("expert reachable missed", "expert", "reachable_missed", ".2f"),
    ("bai reachable missed", "bai", "reachable_missed", ".2f"),
    ("obj. (5) bai / expert", "bai", "objective_ratio_vs_expert", ".3f"),
    ("SINR<Gmin bai - expert", "bai", "below_floor_excess_vs_expert", "+.4f"),
    ("spurious / flight", "bai", "n_spurious", ".2f"),
    ("missed fraction", "bai", "loc_missed_fraction", ".2f"),
    ("false det. / km (J = 0)", "bai", "false_detections_per_km", ".3f"),
)


def summary_markdown(summary_rows: list[dict[str, Any]], checks: list[dict[str, Any]],
                     suite: Suite) -> str:
    """Return a Markdown table of the per-point means.

    Values that miss a requirement check are bold; values that miss only a
    target check are marked with a dagger.
    """
    policies = set(suite.flown_policies())
    worlds = _MD_WORLD_COLUMNS if any(p.world is not None for p in suite.points) else ()
    columns = [c for c in (*_MD_COLUMNS, *worlds) if c[1] in policies]
    failed = {(c["point"], c["policy"], c["metric"]) for c in checks
              if not c["passed"] and c.get("kind") != "target"}
    missed_target = {(c["point"], c["policy"], c["metric"]) for c in checks
                     if not c["passed"] and c.get("kind") == "target"}
    value = {(r["point"], r["policy"], r["metric"]): r["mean"] for r in summary_rows}
    if worlds:  # a worlds table drops the columns no point has (the paper's keeps its own)
        columns = [c for c in columns if any(k[1:] == c[1:3] for k in value)]
    head = ["point", "N", "J", *[c[0] for c in columns]]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for point in suite.points:
        first = next(r for r in summary_rows if r["point"] == point.name)
        cells = [point.name, str(first["regions"]), str(first["jammers"])]
        for _, policy, metric, fmt in columns:
            v = value.get((point.name, policy, metric))
            text = "—" if v is None or math.isnan(v) else format(v, fmt)
            if (point.name, policy, metric) in failed:
                text = f"**{text}**"
            elif (point.name, policy, metric) in missed_target:
                text = f"{text} †"
            cells.append(text)
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def format_checks(checks: Sequence[dict[str, Any]]) -> str:
    """Return one line per check: point, claim, measured value, PASS/MISS."""
    lines = []
    for c in checks:
        kind = " (target)" if c.get("kind") == "target" else ""
        lines.append(f"{c['point']:>6}  {c['policy']:>9} {c['metric']} {c['op']} {c['target']:g}"
                     f"{kind}: {c['value']:.4g}  {'PASS' if c['passed'] else 'MISS'}")
    return "\n".join(lines)
