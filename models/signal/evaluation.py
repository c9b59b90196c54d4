"""Detection metrics of a signal dictionary on the missions of a dataset.

This module owns :func:`evaluate_detection` (what
:meth:`SignalDictionary.evaluate` returns: per-step AUCs on the H1 legs,
detection delays of disk crossings, false detections per km of jammer-free
flight) and the stream helpers it shares with the fitting code. The AUC is
scikit-learn's :func:`~sklearn.metrics.roc_auc_score`.

References
----------
Krayani et al., Section IV (detection results); ``docs/design.md``, "Which
abnormality answers which question".
"""

from __future__ import annotations

from typing import Any

import numpy as np
from sklearn.metrics import roc_auc_score

__all__ = ["evaluate_detection"]


def evaluate_detection(signal: Any, dataset: Any, mission_ids: Any = None) -> dict[str, Any]:
    """Measure detection on (held-out) missions of a dataset.

    Every stream (both hypotheses) is run through the detector from its
    first step. Figures:

    * ``auc_h1_legs``: per-step AUC of ``A_t^sig`` against the true
      ``jammed`` label on the *H1 legs* (the legs on which the H1 expert
      evades a jammer), both hypotheses' steps: the H0 steps of those legs
      hold the jammed steps (the nominal path flown through the disk) and
      nominal ones, the H1 steps are nominal (the evasive flight).
      ``auc_h1_legs_p_jammed`` is the same for ``P(J_t = 1 | z_{0:t})``,
      ``auc_all_steps`` uses every step of every stream;
    * ``delay_*``: steps from the first jammed step of a disk crossing to
      the first detection inside the crossing (0 = at the first jammed
      step); ``missed_crossings`` never detected;
    * ``false_detections_per_km``: detection onsets on the jammer-free
      streams (no jammed step), per km flown.

    A dictionary on the "nominal" reference scores every stream's deviation
    from the nominal SINR at its positions.

    Parameters
    ----------
    signal : SignalDictionary
        Fitted and calibrated.
    dataset : gdbn.datasets.storage.Dataset
    mission_ids : array-like of int, optional

    Returns
    -------
    dict
    """
    cols = ["mission_id", "hypothesis", "leg", "leg_jammer", "sinr_db", "jammed"]
    steps = dataset.steps(columns=cols)
    c = {k: steps.column(k).to_numpy() for k in cols}
    mid = c["mission_id"].astype(np.int64)
    if mission_ids is not None:
        keep = np.isin(mid, np.asarray(mission_ids, dtype=np.int64))
        c = {k: v[keep] for k, v in c.items()}
        mid = mid[keep]
    if not len(mid):
        raise ValueError(f"mission_ids must select missions of the dataset; got {mission_ids!r}")
    hyp = c["hypothesis"].astype(np.int64)
    jammed = c["jammed"].astype(bool)
    on_h1_leg = _on_h1_legs(mid, hyp, c["leg"].astype(np.int64), c["leg_jammer"])
    cuts = np.flatnonzero(np.diff(mid * 2 + hyp)) + 1
    sinr = np.split(c["sinr_db"].astype(np.float64), cuts)
    nominal = None
    if getattr(signal, "reference_", "raw") == "nominal":
        nominal = pad_streams(np.split(_nominal_rows(dataset, mid, mission_ids), cuts))
    block = signal.score(pad_streams(sinr), nominal_db=nominal)
    lengths = [len(s) for s in sinr]
    A = np.concatenate([block.abnormality[i, :n] for i, n in enumerate(lengths)])
    P = np.concatenate([block.p_jammed[i, :n] for i, n in enumerate(lengths)])
    out: dict[str, Any] = {
        "threshold": signal.threshold_,
        "persistence": int(signal.persistence),
        "missions": int(len(np.unique(mid))),
        "jammed_steps_h1_legs": int((jammed & on_h1_leg).sum()),
        "nominal_steps_h1_legs": int((~jammed & on_h1_leg).sum()),
        "auc_h1_legs": auc(A[on_h1_leg], jammed[on_h1_leg]),
        "auc_h1_legs_p_jammed": auc(P[on_h1_leg], jammed[on_h1_leg]),
        "auc_all_steps": auc(A, jammed),
    }
    out.update(_crossings(block, np.split(jammed, cuts), signal.step_m_))
    return out


def _nominal_rows(dataset: Any, mid: np.ndarray, mission_ids: Any) -> np.ndarray:
    # The nominal SINR of every selected row, from its position and scenario.
    from gdbn.models.signal.reference import mission_nominal_db, scenarios_of

    xy = dataset.steps(columns=["mission_id", "x", "y"])
    rows = xy.column("mission_id").to_numpy().astype(np.int64)
    keep = np.ones(len(rows), bool) if mission_ids is None else np.isin(rows, np.unique(mid))
    scenarios = scenarios_of(dataset.missions(columns=["mission_id", "scenario_json"]))
    return mission_nominal_db(mid, scenarios, xy.column("x").to_numpy()[keep],
                              xy.column("y").to_numpy()[keep])


def _on_h1_legs(mid: np.ndarray, hyp: np.ndarray, leg: np.ndarray, leg_jammer: Any) -> np.ndarray:
    # A mission's H1 legs: where the H1 rows carry an evaded jammer.
    evasive = (hyp == 1) & (np.asarray(leg_jammer).astype(np.int64) >= 0)
    n_legs = int(leg.max()) + 1
    h1_leg = np.zeros((int(mid.max()) + 1) * n_legs, dtype=bool)
    h1_leg[mid[evasive] * n_legs + leg[evasive]] = True
    return h1_leg[mid * n_legs + leg]


def _crossings(block: Any, jammed: list[np.ndarray], step_m: float) -> dict[str, Any]:
    # Delays of the disk crossings and false onsets on the jammer-free streams.
    delays, missed = [], 0
    free_steps, false_onsets = 0, 0
    for i, j in enumerate(jammed):
        det = block.detected[i, : len(j)]
        if not j.any():
            free_steps += len(j)
            false_onsets += int(block.onset[i, : len(j)].sum())
            continue
        edges = np.flatnonzero(np.diff(np.concatenate([[0], j.astype(np.int8), [0]])))
        for e, x in zip(edges[::2], edges[1::2], strict=True):
            hit = np.flatnonzero(det[e:x])
            if hit.size:
                delays.append(int(hit[0]))
            else:
                missed += 1
    km = free_steps * step_m / 1000.0
    d = np.asarray(delays)
    return {
        "crossings": len(delays) + missed,
        "missed_crossings": missed,
        "delay_mean_steps": float(d.mean()) if d.size else float("nan"),
        "delay_max_steps": int(d.max()) if d.size else -1,
        "delay_histogram": {
            int(k): int(v) for k, v in zip(*np.unique(d, return_counts=True), strict=True)
        },
        "jammer_free_km": km,
        "false_detections": false_onsets,
        "false_detections_per_km": false_onsets / km if km else float("nan"),
    }


def split_streams(
    key: np.ndarray, sinr: np.ndarray, jammed: np.ndarray
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Cut rows ordered by (mission, hypothesis, step) into streams where ``key`` changes.

    Parameters
    ----------
    key : ndarray of int of shape (n,)
    sinr : ndarray of float of shape (n,)
    jammed : ndarray of bool of shape (n,)

    Returns
    -------
    list of (ndarray, ndarray)
        ``(sinr, jammed)`` of every stream.
    """
    cuts = np.flatnonzero(np.diff(key)) + 1
    return list(zip(np.split(sinr, cuts), np.split(jammed, cuts), strict=True))


def auc(score: np.ndarray, label: np.ndarray) -> float:
    """Per-step ROC AUC of ``score`` against ``label``; NaN scores rank lowest.

    Parameters
    ----------
    score : ndarray of float of shape (n,)
    label : ndarray of bool of shape (n,)

    Returns
    -------
    float
        :func:`sklearn.metrics.roc_auc_score` (ties count one half); NaN when
        one class is absent.
    """
    label = np.asarray(label, dtype=bool)
    if label.all() or not label.any():
        return float("nan")
    score = np.asarray(score, dtype=np.float64)
    finite = np.isfinite(score)
    # roc_auc_score refuses non-finite scores: below every finite score they
    # keep the ranks the missing steps had (lowest, tied among themselves).
    low = np.nextafter(score[finite].min(), -np.inf) if finite.any() else 0.0
    return float(roc_auc_score(label, np.where(finite, score, low)))


def pad_streams(streams: list[np.ndarray]) -> np.ndarray:
    """Stack streams of different lengths into one NaN-padded (B, T_max) array.

    Parameters
    ----------
    streams : list of ndarray of shape (T_b,)

    Returns
    -------
    ndarray of float64 of shape (B, max T_b)
    """
    T = max(len(s) for s in streams)
    out = np.full((len(streams), T), np.nan)
    for i, s in enumerate(streams):
        out[i, : len(s)] = s
    return out
