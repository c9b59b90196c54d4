"""Growing neural gas: the unsupervised vocabulary learner of a GDBN.

This module owns :class:`GrowingNeuralGas`, which clusters generalized states
(for instance ``[x, dx]``) into *letters* (the superstates of a GDBN), and
:func:`letter_statistics`, which turns a labelling into the per-letter Gaussians
``N(mean_S, cov_S)`` that the transition table, the diagnostic message and the
Markov jump particle filter use.

The algorithm is Fritzke's growing neural gas, optionally with the utility
criterion (GNG-U), run in mini-batches: each batch is assigned to its nearest
and second-nearest nodes in one vectorised step, and the sequential per-sample
adaptation rules are applied as aggregated updates. A node that wins ``n``
samples moves towards their mean by ``1 - (1 - eps_b)**n`` (what ``n``
sequential steps towards the same point would give); errors decay per sample
exactly; one node is inserted per ``lambda_`` presented samples. A final
Lloyd (k-means) refinement on the training data makes the letters the
Voronoi cells of their nodes, so that ``means_`` and ``nodes_`` agree.

References
----------
B. Fritzke, "A growing neural gas network learns topologies", NIPS 1995.
B. Fritzke, "A self-organizing network that can follow non-stationary
distributions", ICANN 1997 (GNG-U). The paper's Dictionary 3 uses GNG to
cluster ``[Gamma, dGamma]`` into signal letters (Section III-A).
"""

from __future__ import annotations

import math
import numbers
from typing import Any

import numpy as np

from gdbn._checks import (
    NotFittedError,
    check_array_2d,
    check_is_fitted,
    check_option,
    check_scalar,
)

__all__ = ["GrowingNeuralGas", "NotFittedError", "letter_statistics"]

# Rows of X assigned per chunk in predict/refinement: bounds the (chunk, n_nodes)
# distance matrix to a few MB whatever the data size.
_CHUNK = 65536


def letter_statistics(
    X: Any,
    labels: Any,
    n_letters: int,
    reg_covar: float = 1e-6,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-letter sample mean, covariance and count of a labelled data set.

    Parameters
    ----------
    X : array-like of shape (n_samples, n_features)
        Generalized states.
    labels : array-like of int of shape (n_samples,)
        Letter of each sample, in ``[0, n_letters)``.
    n_letters : int
        Number of letters.
    reg_covar : float
        Added to the diagonal of every covariance so that it is positive
        definite even for degenerate letters.

    Returns
    -------
    means : ndarray of shape (n_letters, n_features)
        Sample means; a letter without samples gets the overall mean.
    covariances : ndarray of shape (n_letters, n_features, n_features)
        Maximum-likelihood covariances plus ``reg_covar * I``. A letter with
        fewer than two samples has no covariance of its own and gets the pooled
        within-letter covariance (plus ``reg_covar * I``).
    counts : ndarray of shape (n_letters,)
        Number of samples of each letter (int64).
    """
    X = check_array_2d(X)
    labels = np.asarray(labels)
    n_letters = check_scalar(n_letters, "n_letters", numbers.Integral, low=1)
    check_scalar(reg_covar, "reg_covar", numbers.Real, low=0.0)
    if labels.shape != (X.shape[0],) or not np.issubdtype(labels.dtype, np.integer):
        raise ValueError(
            f"labels must be an integer array of shape ({X.shape[0]},); "
            f"got dtype {labels.dtype} and shape {labels.shape}"
        )
    if labels.size and (labels.min() < 0 or labels.max() >= n_letters):
        raise ValueError(
            f"labels must lie in [0, {n_letters}); got values in [{labels.min()}, {labels.max()}]"
        )
    n, dim = X.shape
    counts = np.bincount(labels, minlength=n_letters).astype(np.int64)
    # Sorting once makes each letter a contiguous block: K small matmuls instead
    # of K boolean masks over the whole data set.
    order = np.argsort(labels, kind="stable")
    Xs = X[order]
    bounds = np.concatenate([[0], np.cumsum(counts)])
    means = np.tile(X.mean(axis=0), (n_letters, 1))
    scatter = np.zeros((n_letters, dim, dim))
    for k in range(n_letters):
        block = Xs[bounds[k] : bounds[k + 1]]
        if len(block):
            means[k] = block.mean(axis=0)
            centred = block - means[k]
            scatter[k] = centred.T @ centred
    pooled = scatter.sum(axis=0) / n
    covariances = np.empty_like(scatter)
    own = counts >= 2
    covariances[own] = scatter[own] / counts[own, None, None]
    covariances[~own] = pooled
    covariances = 0.5 * (covariances + covariances.transpose(0, 2, 1))
    covariances += reg_covar * np.eye(dim)
    return means, covariances, counts


class GrowingNeuralGas:
    """Mini-batch growing neural gas (GNG / GNG-U) vocabulary learner.

    Parameters
    ----------
    max_nodes : int
        Largest number of nodes (letters) the graph may grow to.
    max_age : int
        Edges older than this (in winner presentations) are removed.
    lambda_ : int
        Insertion period: one node is inserted per ``lambda_`` presented samples.
    eps_b : float
        Learning rate of the winning node, in (0, 1].
    eps_n : float
        Learning rate of the winner's topological neighbours, in [0, 1].
    alpha : float
        Factor applied to the errors of the two nodes between which a new node
        is inserted, in (0, 1].
    d : float
        Per-sample multiplicative decay of the accumulated errors (and
        utilities), in (0, 1] (Fritzke's ``d``, typically 0.995).
    n_epochs : int or "auto"
        Passes over the data. ``"auto"`` presents at least
        ``2 * max_nodes * lambda_`` samples so that the graph can reach
        ``max_nodes`` even on small data sets.
    max_iter : int, optional
        Cap on the total number of presented samples.
    utility : bool
        Use GNG-U: remove the node of least utility ``U`` when
        ``max(E) > k * U_min``.
    k : float
        GNG-U removal ratio.
    feature_weights : None, "inverse_variance" or array-like of shape (n_features,)
        Weights ``w`` of the squared distance ``sum_j w_j (x_j - y_j)**2``.
        ``"inverse_variance"`` standardises every feature by its training variance.
    batch_size : int
        Samples assigned per vectorised adaptation step.
    n_refine : int
        Lloyd (k-means) iterations on the training data after growing.
    reg_covar : float
        Added to the diagonal of the per-letter covariances.
    random_state : int, numpy.random.Generator or None
        Seed of the initial nodes and of the sample order.

    Attributes
    ----------
    nodes_ : ndarray of shape (n_letters, n_features)
        Node positions (letter prototypes), in the original feature units.
    edges_ : ndarray of shape (n_edges, 2)
        Undirected edges ``(i, j)`` with ``i < j`` of the learned topology.
    means_ : ndarray of shape (n_letters, n_features)
        Mean of the training samples assigned to each letter.
    covariances_ : ndarray of shape (n_letters, n_features, n_features)
        Their covariance, regularised to be positive definite.
    counts_ : ndarray of shape (n_letters,)
        Number of training samples assigned to each letter.
    n_letters_ : int
        Number of letters.
    n_features_in_ : int
        Number of features seen in ``fit``.
    feature_weights_ : ndarray of shape (n_features,)
        Distance weights used.
    n_samples_seen_ : int
        Samples presented to the adaptation so far.

    References
    ----------
    Fritzke (1995, 1997); the paper's Dictionary 3 (Section III-A) clusters
    ``[Gamma, dGamma]`` with GNG.

    Examples
    --------
    >>> import numpy as np
    >>> X = np.random.default_rng(0).normal(size=(1000, 2))
    >>> gng = GrowingNeuralGas(max_nodes=8, random_state=0).fit(X)
    >>> gng.predict(X[:3]).shape
    (3,)
    """

    def __init__(
        self,
        max_nodes: int = 30,
        max_age: int = 50,
        lambda_: int = 100,
        eps_b: float = 0.2,
        eps_n: float = 0.006,
        alpha: float = 0.5,
        d: float = 0.995,
        n_epochs: int | str = "auto",
        max_iter: int | None = None,
        utility: bool = False,
        k: float = 3.0,
        feature_weights: Any = None,
        batch_size: int = 256,
        n_refine: int = 2,
        reg_covar: float = 1e-6,
        random_state: Any = None,
    ):
        self.max_nodes = max_nodes
        self.max_age = max_age
        self.lambda_ = lambda_
        self.eps_b = eps_b
        self.eps_n = eps_n
        self.alpha = alpha
        self.d = d
        self.n_epochs = n_epochs
        self.max_iter = max_iter
        self.utility = utility
        self.k = k
        self.feature_weights = feature_weights
        self.batch_size = batch_size
        self.n_refine = n_refine
        self.reg_covar = reg_covar
        self.random_state = random_state

    # ------------------------------------------------------------------ API

    def fit(self, X: Any, y: Any = None) -> GrowingNeuralGas:
        """Grow the graph on ``X``, refine it and compute the letter Gaussians.

        Parameters
        ----------
        X : array-like or Tensor of shape (n_samples, n_features)
            Generalized states, finite.
        y : None
            Ignored; present for scikit-learn compatibility.

        Returns
        -------
        GrowingNeuralGas
            ``self``, fitted.
        """
        self._validate_params()
        X = check_array_2d(X, "X")
        if X.shape[0] < 2:
            raise ValueError(f"X must have at least 2 samples to fit a GNG; got {X.shape[0]}")
        self._rng = np.random.default_rng(self.random_state)
        self._start(X)
        Xw = X * self._scale
        n = X.shape[0]
        if self.n_epochs == "auto":
            n_epochs = max(1, math.ceil(2 * self.max_nodes * self.lambda_ / n))
        else:
            n_epochs = self.n_epochs
        budget = n_epochs * n if self.max_iter is None else min(n_epochs * n, self.max_iter)
        while budget > 0:
            order = self._rng.permutation(n)[:budget]
            self._adapt_all(Xw[order])
            budget -= len(order)
        for _ in range(self.n_refine):
            self._lloyd(Xw)
        labels = self._nearest(Xw)
        # Letters without training samples have no Gaussian of their own; a
        # vocabulary is only the nodes that the data actually uses.
        used = np.bincount(labels, minlength=len(self._W)) > 0
        if not used.all():
            self._remove_nodes(~used)
            labels = self._nearest(Xw)
        self._publish(X, labels)
        return self

    def partial_fit(self, X: Any, y: Any = None) -> GrowingNeuralGas:
        """Run one adaptation pass over ``X``, keeping the current graph.

        The letter statistics (``means_``, ``covariances_``, ``counts_``) are
        recomputed from this ``X`` only; nodes are neither refined nor dropped,
        so a letter may have no sample in ``X`` (it then gets the fallbacks of
        :func:`letter_statistics`).

        Parameters
        ----------
        X : array-like or Tensor of shape (n_samples, n_features)
            A chunk of generalized states, finite.
        y : None
            Ignored.

        Returns
        -------
        GrowingNeuralGas
            ``self``.
        """
        X = check_array_2d(X, "X")
        if getattr(self, "_W", None) is None:
            self._validate_params()
            if X.shape[0] < 2:
                raise ValueError(f"X must have at least 2 samples to start a GNG; got {X.shape[0]}")
            self._rng = np.random.default_rng(self.random_state)
            self._start(X)
        else:
            self._check_n_features(X)
        Xw = X * self._scale
        self._adapt_all(Xw[self._rng.permutation(X.shape[0])])
        self._publish(X, self._nearest(Xw))
        return self

    def predict(self, X: Any) -> np.ndarray:
        """Letter of each sample: the index of its nearest node (weighted distance).

        Parameters
        ----------
        X : array-like or Tensor of shape (n_samples, n_features)
            Finite samples.

        Returns
        -------
        ndarray of int64 of shape (n_samples,)
            Letters in ``[0, n_letters_)``.
        """
        check_is_fitted(self, ["nodes_"])
        X = check_array_2d(X, "X")
        self._check_n_features(X)
        return self._nearest(X * self._scale)

    def fit_predict(self, X: Any, y: Any = None) -> np.ndarray:
        """Fit on ``X`` and return its letters, shape (n_samples,)."""
        return self.fit(X).predict(X)

    def transform(self, X: Any) -> np.ndarray:
        """Weighted Euclidean distance of every sample to every node.

        Parameters
        ----------
        X : array-like or Tensor of shape (n_samples, n_features)
            Finite samples.

        Returns
        -------
        ndarray of shape (n_samples, n_letters_)
            ``sqrt(sum_j w_j (x_j - node_j)**2)``.
        """
        check_is_fitted(self, ["nodes_"])
        X = check_array_2d(X, "X")
        self._check_n_features(X)
        return np.sqrt(self._sqdist(X * self._scale, self._W))

    # ------------------------------------------------------------ internals

    def _validate_params(self) -> None:
        check_scalar(self.max_nodes, "max_nodes", numbers.Integral, low=2)
        check_scalar(self.max_age, "max_age", numbers.Integral, low=1)
        check_scalar(self.lambda_, "lambda_", numbers.Integral, low=1)
        check_scalar(self.eps_b, "eps_b", numbers.Real, low=0.0, high=1.0, include_low=False)
        check_scalar(self.eps_n, "eps_n", numbers.Real, low=0.0, high=1.0)
        check_scalar(self.alpha, "alpha", numbers.Real, low=0.0, high=1.0, include_low=False)
        check_scalar(self.d, "d", numbers.Real, low=0.0, high=1.0, include_low=False)
        if self.n_epochs != "auto":
            check_scalar(self.n_epochs, "n_epochs", numbers.Integral, low=1)
        if self.max_iter is not None:
            check_scalar(self.max_iter, "max_iter", numbers.Integral, low=1)
        check_option(self.utility, "utility", (True, False))
        check_scalar(self.k, "k", numbers.Real, low=0.0, include_low=False)
        check_scalar(self.batch_size, "batch_size", numbers.Integral, low=1)
        check_scalar(self.n_refine, "n_refine", numbers.Integral, low=0)
        check_scalar(self.reg_covar, "reg_covar", numbers.Real, low=0.0)

    def _resolve_weights(self, X: np.ndarray) -> np.ndarray:
        fw = self.feature_weights
        if fw is None:
            return np.ones(X.shape[1])
        if isinstance(fw, str):
            check_option(fw, "feature_weights", ("inverse_variance",))
            var = X.var(axis=0)
            return np.where(var > 0, 1.0 / np.where(var > 0, var, 1.0), 1.0)
        w = np.asarray(fw, dtype=np.float64)
        if w.shape != (X.shape[1],) or not np.all(np.isfinite(w)) or np.any(w <= 0):
            raise ValueError(
                f"feature_weights must be None, 'inverse_variance' or {X.shape[1]} positive "
                f"finite weights; got {fw!r}"
            )
        return w

    def _check_n_features(self, X: np.ndarray) -> None:
        if X.shape[1] != self.n_features_in_:
            raise ValueError(
                f"X must have {self.n_features_in_} features, as in fit; got {X.shape[1]}"
            )

    def _start(self, X: np.ndarray) -> None:
        self.n_features_in_ = X.shape[1]
        self.feature_weights_ = self._resolve_weights(X)
        self._scale = np.sqrt(self.feature_weights_)
        first = self._rng.choice(X.shape[0], size=2, replace=False)
        self._W = (X[first] * self._scale).copy()
        self._E = np.zeros(2)
        self._U = np.zeros(2)
        # Edge ages; -1 marks "no edge". Dense because n_nodes stays small.
        self._age = np.full((2, 2), -1, dtype=np.int64)
        self._age[0, 1] = self._age[1, 0] = 0
        self.n_samples_seen_ = 0
        self._insertion_events = 0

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

    def _publish(self, X: np.ndarray, labels: np.ndarray) -> None:
        self.nodes_ = self._W / self._scale
        upper = np.triu(self._age >= 0, k=1)
        self.edges_ = np.argwhere(upper).astype(np.int64)
        self.n_letters_ = len(self._W)
        self.means_, self.covariances_, self.counts_ = letter_statistics(
            X, labels, self.n_letters_, self.reg_covar
        )

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(max_nodes={self.max_nodes}, random_state={self.random_state})"
        )
