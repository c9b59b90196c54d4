"""The mini-batch adaptation rules of the growing neural gas.

This private module owns the algorithm behind :class:`gdbn.gng.GrowingNeuralGas`
(Fritzke 1995; GNG-U, Fritzke 1997), kept apart from the estimator's API:
nearest-node assignment, the aggregated per-batch winner and neighbour
updates, edge ageing, node insertion and (utility) removal, and the Lloyd
refinement. The graph lives in dense arrays (node positions ``_W`` in
weighted units, errors ``_E``, utilities ``_U`` and the edge-age matrix
``_age``, -1 where there is no edge) because these loops run once per batch
of samples; the estimator publishes them as fitted attributes and a
networkx graph (``docs/design.md``, "Architecture").
"""

from __future__ import annotations

import numpy as np

__all__ = ["GNGAdaptation"]

# Rows of X assigned per chunk in predict/refinement: bounds the (chunk, n_nodes)
# distance matrix to a few MB whatever the data size.
_CHUNK = 65536


class GNGAdaptation:
    """Adaptation rules shared by the growing neural gas estimator.

    A mixin: it reads the estimator's parameters (``eps_b``, ``eps_n``,
    ``d``, ``alpha``, ``max_age``, ``lambda_``, ``max_nodes``, ``utility``,
    ``k``, ``batch_size``) and keeps the graph in ``_W``, ``_E``, ``_U`` and
    ``_age``; ``n_samples_seen_`` and ``_insertion_events`` count presented
    samples and insertions.
    """

    @staticmethod
    def _sqdist(Xw: np.ndarray, W: np.ndarray) -> np.ndarray:
        # Expanded form is one matmul; clamp the cancellation error at zero.
        out = (Xw * Xw).sum(1)[:, None] - 2.0 * Xw @ W.T + (W * W).sum(1)[None, :]
        return np.maximum(out, 0.0)

    def _nearest(self, Xw: np.ndarray) -> np.ndarray:
        out = np.empty(Xw.shape[0], dtype=np.int64)
        for start in range(0, Xw.shape[0], _CHUNK):
            chunk = Xw[start : start + _CHUNK]
            out[start : start + _CHUNK] = self._sqdist(chunk, self._W).argmin(axis=1)
        return out

    def _adapt_all(self, Xw: np.ndarray) -> None:
        for start in range(0, Xw.shape[0], self.batch_size):
            self._adapt(Xw[start : start + self.batch_size])

    def _adapt(self, batch: np.ndarray) -> None:
        W, n_nodes, b = self._W, len(self._W), len(batch)
        D = self._sqdist(batch, W)
        two = np.argpartition(D, 1, axis=1)[:, :2]
        d2 = np.take_along_axis(D, two, axis=1)
        swap = d2[:, 0] > d2[:, 1]
        two[swap] = two[swap, ::-1]
        d2[swap] = d2[swap, ::-1]
        s1, s2 = two[:, 0], two[:, 1]

        # Error (and utility) of sample i decays for the b-1-i later samples.
        decay = self.d ** np.arange(b - 1, -1, -1, dtype=np.float64)
        self._E = self._E * self.d**b + np.bincount(s1, decay * d2[:, 0], n_nodes)
        if self.utility:
            self._U = self._U * self.d**b + np.bincount(s1, decay * (d2[:, 1] - d2[:, 0]), n_nodes)

        onehot = (s1[:, None] == np.arange(n_nodes)[None, :]).astype(np.float64)
        wins = onehot.sum(axis=0)
        sums = onehot.T @ batch
        has_edge = self._age >= 0
        adj = has_edge.astype(np.float64)
        pulls = adj @ wins
        pull_sums = adj @ sums
        with np.errstate(invalid="ignore", divide="ignore"):
            winner_target = sums / wins[:, None]
            neighbour_target = pull_sums / pulls[:, None]
        step_b = 1.0 - (1.0 - self.eps_b) ** wins
        step_n = 1.0 - (1.0 - self.eps_n) ** pulls
        delta = np.where(wins[:, None] > 0, step_b[:, None] * (winner_target - W), 0.0)
        delta += np.where(pulls[:, None] > 0, step_n[:, None] * (neighbour_target - W), 0.0)
        self._W = W + delta

        # Every win ages all edges of the winner; the (s1, s2) edges are refreshed.
        age_inc = (wins[:, None] + wins[None, :]).astype(np.int64)
        self._age = np.where(has_edge, self._age + age_inc, -1)
        self._age[s1, s2] = 0
        self._age[s2, s1] = 0
        self._age[self._age > self.max_age] = -1
        isolated = (self._age >= 0).sum(axis=1) == 0
        if isolated.any() and (~isolated).sum() >= 2:
            self._remove_nodes(isolated)

        self.n_samples_seen_ += b
        due = self.n_samples_seen_ // self.lambda_ - self._insertion_events
        for _ in range(due):
            self._insertion_events += 1
            if self.utility:
                self._utility_removal()
            if len(self._W) < self.max_nodes:
                self._insert()

    def _insert(self) -> None:
        q = int(np.argmax(self._E))
        neighbours = np.flatnonzero(self._age[q] >= 0)
        if neighbours.size == 0:
            return
        f = int(neighbours[np.argmax(self._E[neighbours])])
        r = len(self._W)
        self._W = np.vstack([self._W, 0.5 * (self._W[q] + self._W[f])])
        age = np.full((r + 1, r + 1), -1, dtype=np.int64)
        age[:r, :r] = self._age
        age[q, f] = age[f, q] = -1
        age[q, r] = age[r, q] = 0
        age[f, r] = age[r, f] = 0
        self._age = age
        self._E[q] *= self.alpha
        self._E[f] *= self.alpha
        self._E = np.append(self._E, self._E[q])
        # The new node takes the mean utility of its parents (Fritzke 1997).
        self._U = np.append(self._U, 0.5 * (self._U[q] + self._U[f]))

    def _utility_removal(self) -> None:
        if len(self._W) <= 2:
            return
        i = int(np.argmin(self._U))
        if self._E.max() > self.k * self._U[i]:
            mask = np.zeros(len(self._W), dtype=bool)
            mask[i] = True
            self._remove_nodes(mask)

    def _remove_nodes(self, mask: np.ndarray) -> None:
        keep = ~mask
        self._W = self._W[keep]
        self._E = self._E[keep]
        self._U = self._U[keep]
        self._age = self._age[np.ix_(keep, keep)]

    def _lloyd(self, Xw: np.ndarray) -> None:
        labels = self._nearest(Xw)
        n_nodes = len(self._W)
        counts = np.bincount(labels, minlength=n_nodes)
        sums = np.stack(
            [np.bincount(labels, Xw[:, j], n_nodes) for j in range(Xw.shape[1])], axis=1
        )
        moved = counts > 0
        self._W[moved] = sums[moved] / counts[moved, None]
