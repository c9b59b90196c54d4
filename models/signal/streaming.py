"""Streaming fit of Dictionary 3: per-shard passes and their mergeable summaries.

This module owns what :meth:`SignalDictionary.fit_dataset` runs on each shard
of a demonstration dataset and how the results merge (``docs/design.md``,
"Scale"). Pass 1 (:func:`vocabulary_shard`) builds every training step's
``[Gamma, dGamma]`` and kind and keeps, per kind, the ``k`` steps of smallest
seeded hash of ``(random_state, mission, hypothesis, step)`` (bottom-k
sampling: merging keeps the ``k`` smallest keys, so the vocabulary sample is
the same whatever the sharding); it also returns the calibration missions'
jammer-free SINR streams. Pass 2 (:func:`statistics_shard`) assigns every
step its letter and returns sums: letter counts, sums of ``x - ref`` and
``(x - ref)(x - ref)^T`` (``ref`` the letter's node, which keeps the sums
small), the transition, initial and jammer count tables, and the dynamics'
per-letter counts and sums of ``dx`` and ``dx dx^T``. :func:`merge_samples`
and :func:`merge_sums` are the reductions; the caller folds them in shard
order, so the result is identical for any shard map. A task's
``reference`` (:mod:`~gdbn.models.signal.reference`; default ``"raw"``)
replaces ``Gamma_t`` by its deviation from the nominal SINR in both passes
and in the calibration streams.

References
----------
Krayani et al., Section III-A (Dictionary 3); ``docs/design.md``, "Scale".
"""

from __future__ import annotations

from typing import Any

import numpy as np

from gdbn.models.signal.evaluation import split_streams
from gdbn.models.signal.features import KIND_NAMES, transition_kinds
from gdbn.models.signal.reference import mission_nominal_db, scenarios_of
from gdbn.models.signal.tables import check_training_arrays, count_tables, nearest_letter

__all__ = [
    "dynamics_moments",
    "letter_moments",
    "merge_samples",
    "merge_sums",
    "sample_keys",
    "shard_streams",
    "statistics_shard",
    "step_sums",
    "vocabulary_shard",
]

COLUMNS = ["mission_id", "hypothesis", "step", "sinr_db", "jammed"]
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)


def _splitmix64(x: np.ndarray) -> np.ndarray:
    # SplitMix64's finaliser, vectorised: a stateless hash of a counter.
    # NumPy's generators are sequential, so they cannot give every step a key
    # that does not depend on which other steps are in its shard.
    x = x + _GOLDEN
    x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return x ^ (x >> np.uint64(31))


def sample_keys(
    random_state: int, mission: np.ndarray, hypothesis: np.ndarray, step: np.ndarray
) -> np.ndarray:
    """Seeded hash of every step, the key of the bottom-k vocabulary sample.

    Parameters
    ----------
    random_state : int
    mission, hypothesis, step : ndarray of int of shape (n,)

    Returns
    -------
    ndarray of uint64 of shape (n,)
    """
    with np.errstate(over="ignore"):
        seed = _splitmix64(np.array([int(random_state) & 0xFFFFFFFFFFFFFFFF], dtype=np.uint64))
        x = _splitmix64(seed ^ np.asarray(mission).astype(np.uint64))
        x = _splitmix64(x ^ np.asarray(hypothesis).astype(np.uint64))
        return _splitmix64(x ^ np.asarray(step).astype(np.uint64))


def _read(task: dict[str, Any]) -> dict[str, np.ndarray]:
    # The shard's COLUMNS; under the "nominal" reference (task["reference"])
    # "sinr_db" holds Delta_t = Gamma_t - Gamma_nominal(x_t) instead, from
    # the positions and the shard's scenarios (docs/design.md, "Worlds").
    from gdbn.datasets.storage import open_for_shards

    dataset = open_for_shards(task["path"])
    nominal = task.get("reference", "raw") == "nominal"
    columns = COLUMNS + ["x", "y"] if nominal else COLUMNS
    table = dataset.read_shard("steps", task["shard"], columns=columns)
    col = {name: table.column(name).to_numpy() for name in columns}
    if nominal:
        scenarios = scenarios_of(
            dataset.read_shard("missions", task["shard"], ["mission_id", "scenario_json"])
        )
        col["sinr_db"] = col["sinr_db"].astype(np.float64) - mission_nominal_db(
            col["mission_id"], scenarios, col.pop("x"), col.pop("y")
        )
    return col


def shard_streams(col: dict[str, np.ndarray], train_ids: Any) -> dict[str, np.ndarray]:
    """Return the training rows of one shard as concatenated streams.

    Both hypotheses' streams of the training missions; rows are ordered by
    ``(mission, hypothesis, step)``, so a stream starts where the key changes,
    and ``dGamma`` is the dataset's ``dsinr_db`` (0 at step 0).

    Parameters
    ----------
    col : dict of str to ndarray of shape (n,)
        The shard's :data:`COLUMNS`.
    train_ids : array-like of int
        Training missions (those of other shards are ignored).

    Returns
    -------
    dict
        ``X`` (m, 2), ``jammed``, ``first``, ``jammer_rows`` (the H0 rows),
        ``kinds``, ``mission``, ``hypothesis``, ``step`` (m,).
    """
    mid = col["mission_id"].astype(np.int64)
    keep = np.isin(mid, np.asarray(train_ids, dtype=np.int64))
    hyp = col["hypothesis"][keep].astype(np.int64)
    key = mid[keep] * 2 + hyp
    first = np.ones(len(key), dtype=bool)
    first[1:] = key[1:] != key[:-1]
    gamma = col["sinr_db"][keep].astype(np.float64)
    dgamma = np.zeros_like(gamma)
    dgamma[1:] = np.diff(gamma)
    dgamma[first] = 0.0
    jammed = col["jammed"][keep].astype(bool)
    out = {"X": np.stack([gamma, dgamma], axis=-1), "jammed": jammed, "first": first}
    if len(key):
        out["X"], out["jammed"], out["first"] = check_training_arrays(out["X"], jammed, first)
    out.update(
        jammer_rows=hyp == 0,
        kinds=transition_kinds(jammed, first),
        mission=mid[keep],
        hypothesis=hyp,
        step=col["step"][keep].astype(np.int64),
    )
    return out


def _bottom_k(keys: np.ndarray, X: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    # The k smallest keys, sorted (ties, which need a 64-bit collision, by X).
    # A partition first: sorting a whole shard's keys cost 10x the pass.
    if len(keys) > k:
        kth = np.partition(keys, k - 1)[k - 1]
        keep = keys <= kth  # every tie at the k-th key stays a candidate
        keys, X = keys[keep], X[keep]
    order = np.lexsort((X[:, 1], X[:, 0], keys))[:k]
    return keys[order], X[order]


def vocabulary_shard(task: dict[str, Any]) -> dict[str, Any]:
    """Pass 1 on one shard: kind counts, the bottom-k sample per kind, calibration streams.

    Parameters
    ----------
    task : dict
        ``path``, ``shard``, ``train`` (the shard's training mission ids),
        ``calibration`` (its calibration mission ids), ``random_state``,
        ``max_samples`` (``k``).

    Returns
    -------
    dict
        ``counts`` (4,) steps per kind, ``samples`` (per kind a pair of keys
        (m_k,) and ``[Gamma, dGamma]`` (m_k, 2), m_k <= k), ``steps`` (training
        steps), ``nominal`` (the calibration missions' jammer-free SINR
        streams, in dataset order), ``calibration_lengths`` (the steps of
        every calibration stream, in dataset order).
    """
    col = _read(task)
    s = shard_streams(col, task["train"])
    keys = sample_keys(task["random_state"], s["mission"], s["hypothesis"], s["step"])
    samples = []
    for kind in range(len(KIND_NAMES)):
        idx = np.flatnonzero(s["kinds"] == kind)
        samples.append(_bottom_k(keys[idx], s["X"][idx], int(task["max_samples"])))
    mid = col["mission_id"].astype(np.int64)
    cal = np.isin(mid, np.asarray(task["calibration"], dtype=np.int64))
    key = mid[cal] * 2 + col["hypothesis"][cal].astype(np.int64)
    streams = split_streams(key, col["sinr_db"][cal].astype(np.float64),
                            col["jammed"][cal].astype(bool)) if cal.any() else []
    return {
        "counts": np.bincount(s["kinds"], minlength=len(KIND_NAMES)).astype(np.int64),
        "samples": samples,
        "steps": int(len(s["X"])),
        "nominal": [g for g, j in streams if not j.any()],
        "calibration_lengths": [len(g) for g, _ in streams],
        "k": int(task["max_samples"]),
    }


def merge_samples(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    """Merge two pass-1 results (``b`` after ``a`` in shard order)."""
    samples = [
        _bottom_k(np.concatenate([ka, kb]), np.concatenate([xa, xb]), a["k"])
        for (ka, xa), (kb, xb) in zip(a["samples"], b["samples"], strict=True)
    ]
    return {
        "counts": a["counts"] + b["counts"],
        "samples": samples,
        "steps": a["steps"] + b["steps"],
        "nominal": a["nominal"] + b["nominal"],
        "calibration_lengths": a["calibration_lengths"] + b["calibration_lengths"],
        "k": a["k"],
    }


def step_sums(
    s: dict[str, np.ndarray], labels: np.ndarray, refs: np.ndarray
) -> dict[str, np.ndarray]:
    """Sufficient statistics of labelled streams (what pass 2 returns per shard).

    Parameters
    ----------
    s : dict
        :func:`shard_streams` output (``X`` (n, 2), ``jammed``, ``first``,
        ``jammer_rows``).
    labels : ndarray of int64 of shape (n,)
        Letter of every step, in ``[0, K)``.
    refs : ndarray of shape (K, 2)
        Reference point of every letter (its node).

    Returns
    -------
    dict of ndarray
        ``n`` (K,), ``s1`` (K, 2) sums of ``x - ref``, ``s2`` (K, 2, 2) sums of
        ``(x - ref)(x - ref)^T``; ``transition_counts`` (2, K, K),
        ``initial_counts`` (2, K), ``jammer_counts`` (2, 2),
        ``jammer_initial_counts`` (2,); ``dyn_n`` (K,), ``dyn_s1`` (K, 2),
        ``dyn_s2`` (K, 2, 2): per letter ``S_t`` the count and sums of
        ``dx = x_t - x_{t-1}`` and ``dx dx^T`` within streams.
    """
    K = refs.shape[0]
    X = s["X"]
    out: dict[str, np.ndarray] = {}
    out["n"], out["s1"], out["s2"] = _moments(X - refs[labels], labels, K)
    if not len(X):
        zero = np.zeros
        out.update(transition_counts=zero((2, K, K), np.int64), initial_counts=zero((2, K)),
                   jammer_counts=zero((2, 2), np.int64), jammer_initial_counts=zero(2, np.int64))
        out["dyn_n"], out["dyn_s1"], out["dyn_s2"] = _moments(X, labels, K)
        return out
    out.update(count_tables(labels, s["jammed"], s["first"], s["jammer_rows"], K))
    pair = ~s["first"][1:]
    dx = X[1:][pair] - X[:-1][pair]
    out["dyn_n"], out["dyn_s1"], out["dyn_s2"] = _moments(dx, labels[1:][pair], K)
    return out


def _moments(x: np.ndarray, labels: np.ndarray, K: int) -> tuple[np.ndarray, ...]:
    # Per-label count, sum and sum of outer products.
    n = np.bincount(labels, minlength=K).astype(np.int64)
    s1 = np.stack([np.bincount(labels, x[:, j], minlength=K) for j in range(2)], -1)
    s2 = np.empty((K, 2, 2))
    for i in range(2):
        for j in range(i, 2):
            s2[:, i, j] = s2[:, j, i] = np.bincount(labels, x[:, i] * x[:, j], minlength=K)
    return n, s1, s2


def statistics_shard(task: dict[str, Any]) -> dict[str, np.ndarray]:
    """Pass 2 on one shard: assign the letters, return :func:`step_sums`.

    Parameters
    ----------
    task : dict
        ``path``, ``shard``, ``train``, and ``vocabularies``: per kind a dict
        of ``nodes`` (K_k, 2) and ``weights`` (2,) (the growing neural gas'
        ``nodes_`` and ``feature_weights_``), letters stored kind by kind.

    Returns
    -------
    dict of ndarray
    """
    s = shard_streams(_read(task), task["train"])
    vocabs = task["vocabularies"]
    labels = np.zeros(len(s["X"]), dtype=np.int64)
    offset = 0
    for kind, v in enumerate(vocabs):
        idx = np.flatnonzero(s["kinds"] == kind)
        labels[idx] = nearest_letter(v["nodes"], v["weights"], s["X"][idx]) + offset
        offset += len(v["nodes"])
    refs = np.concatenate([v["nodes"] for v in vocabs])
    return step_sums(s, labels, refs)


def merge_sums(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Merge two pass-2 results (``b`` after ``a`` in shard order)."""
    return {name: a[name] + b[name] for name in a}


def letter_moments(
    sums: dict[str, np.ndarray], kinds: np.ndarray, refs: np.ndarray, reg_covar: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-letter means, covariances and counts from merged sums.

    Exactly :func:`gdbn.gng.letter_statistics` of each kind's steps (a letter
    with fewer than 2 steps gets its kind's pooled within-letter covariance),
    computed from the sums instead of the steps.

    Parameters
    ----------
    sums : dict
        Merged :func:`step_sums` (``n``, ``s1``, ``s2``).
    kinds : ndarray of int of shape (K,)
        Kind of every letter.
    refs : ndarray of shape (K, 2)
        The reference points the sums were taken about.
    reg_covar : float

    Returns
    -------
    means (K, 2), covariances (K, 2, 2), counts (K,) int64
    """
    n, s1, s2 = sums["n"], sums["s1"], sums["s2"]
    nf = n.astype(np.float64)
    d = s1 / np.maximum(nf, 1.0)[:, None]
    scatter = s2 - nf[:, None, None] * d[:, :, None] * d[:, None, :]
    means = refs + d
    covs = np.empty_like(scatter)
    for kind in np.unique(kinds):
        mine = kinds == kind
        total = nf[mine].sum()
        overall = (s1[mine] + nf[mine, None] * refs[mine]).sum(0) / max(total, 1.0)
        means[mine & (n == 0)] = overall
        pooled = scatter[mine].sum(0) / max(total, 1.0)
        own = mine & (n >= 2)
        covs[own] = scatter[own] / nf[own, None, None]
        covs[mine & (n < 2)] = pooled
    covs = 0.5 * (covs + covs.transpose(0, 2, 1)) + reg_covar * np.eye(2)
    return means, covs, n.astype(np.int64)


def dynamics_moments(sums: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Per-letter drift ``U_S`` and the pooled residual covariance from merged sums.

    Parameters
    ----------
    sums : dict
        Merged :func:`step_sums` (``dyn_n``, ``dyn_s1``, ``dyn_s2``).

    Returns
    -------
    drift : ndarray of shape (K, 2)
        Mean ``dx`` of the steps entering each letter (0 for a letter no step enters).
    process_cov : ndarray of shape (2, 2)
        ``sum (dx - U_S)(dx - U_S)^T / N`` over all within-stream steps (not symmetrised).
    """
    n, s1, s2 = sums["dyn_n"].astype(np.float64), sums["dyn_s1"], sums["dyn_s2"]
    drift = s1 / np.maximum(n, 1.0)[:, None]
    # sum (dx - d)(dx - d)^T = s2 - s1 d^T - d s1^T + n d d^T, per letter
    scatter = (s2 - s1[:, :, None] * drift[:, None, :] - drift[:, :, None] * s1[:, None, :]
               + n[:, None, None] * drift[:, :, None] * drift[:, None, :])
    return drift, scatter.sum(0) / max(n.sum(), 1.0)
