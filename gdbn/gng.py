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

The learner is a scikit-learn estimator (a clusterer whose ``transform`` gives
the distances to the nodes), its learned topology is published as a
:class:`networkx.Graph` (``graph_``) for users to look at, and it has a state
dict in the convention of :mod:`gdbn.state` (``docs/design.md``, "State
dicts").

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

import networkx as nx
import numpy as np
import torch
from sklearn.base import (
    BaseEstimator,
    ClassNamePrefixFeaturesOutMixin,
    ClusterMixin,
    TransformerMixin,
)

from gdbn._checks import (
    NotFittedError,
    check_array_2d,
    check_estimator_input,
    check_is_fitted,
    check_option,
    check_scalar,
)
from gdbn._gng_core import GNGAdaptation
from gdbn.state import check_arrays, check_config, check_shapes, make_config, to_tensor

__all__ = ["GrowingNeuralGas", "NotFittedError", "letter_statistics"]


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


class GrowingNeuralGas(
    ClassNamePrefixFeaturesOutMixin, TransformerMixin, ClusterMixin, GNGAdaptation, BaseEstimator
):
    """Mini-batch growing neural gas (GNG / GNG-U) vocabulary learner.

    A scikit-learn clusterer and transformer: ``predict`` gives letters,
    ``transform`` the weighted distances to the nodes; ``get_params`` /
    ``set_params`` / ``clone`` work and ``__init__`` only stores its arguments.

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
    n_iter_ : int
        Passes over the data (the last one possibly partial, see ``max_iter``);
        ``partial_fit`` adds one per call.
    labels_ : ndarray of int64 of shape (n_samples,)
        Letter of each sample of the last ``fit`` (or ``partial_fit`` chunk).
    graph_ : networkx.Graph
        The learned topology: node ``k`` has ``mean`` (``means_[k]``),
        ``position`` (``nodes_[k]``) and ``count``; edge ``(i, j)`` has
        ``age`` (winner presentations since it was last refreshed).
    feature_names_in_ : ndarray of str of shape (n_features,)
        Column names, when ``X`` in ``fit`` was a DataFrame with string names.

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
        self._check_params()
        X = check_estimator_input(self, X, reset=True)
        if X.shape[0] < 2:
            raise ValueError(
                f"X must have at least 2 samples to fit a GNG; got {X.shape[0]} sample"
            )
        self._rng = np.random.default_rng(self.random_state)
        self._start(X)
        Xw = X * self._scale
        n = X.shape[0]
        if self.n_epochs == "auto":
            n_epochs = max(1, math.ceil(2 * self.max_nodes * self.lambda_ / n))
        else:
            n_epochs = self.n_epochs
        budget = n_epochs * n if self.max_iter is None else min(n_epochs * n, self.max_iter)
        self.n_iter_ = 0
        while budget > 0:
            order = self._rng.permutation(n)[:budget]
            self._adapt_all(Xw[order])
            budget -= len(order)
            self.n_iter_ += 1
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
        first = getattr(self, "_W", None) is None
        if first:
            self._check_params()
        X = check_estimator_input(self, X, reset=first)
        if first:
            if X.shape[0] < 2:
                raise ValueError(
                    f"X must have at least 2 samples to start a GNG; got {X.shape[0]} sample"
                )
            self._rng = np.random.default_rng(self.random_state)
            self._start(X)
        Xw = X * self._scale
        self._adapt_all(Xw[self._rng.permutation(X.shape[0])])
        self.n_iter_ = getattr(self, "n_iter_", 0) + 1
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
        X = check_estimator_input(self, X, reset=False)
        return self._nearest(X * self._scale)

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
        X = check_estimator_input(self, X, reset=False)
        return np.sqrt(self._sqdist(X * self._scale, self._W))

    def state_dict(self) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
        """Return the fitted graph as tensors and a strict-JSON config (:mod:`gdbn.state`).

        Returns
        -------
        arrays : dict of str to Tensor
            ``nodes`` (K, d), ``feature_weights`` (d,), ``means`` (K, d),
            ``covariances`` (K, d, d), ``counts`` (K,), and the adaptation
            state that :meth:`partial_fit` continues from: ``weighted_nodes``
            (K, d), ``errors``, ``utilities`` (K,) and ``ages`` (K, K; -1
            where there is no edge).
        config : dict
            Kind, schema, params and the fitted scalars (``n_features_in``,
            ``n_letters``, ``n_samples_seen``, the insertion count and the
            random generator's state). ``labels_`` (training-data sized) is
            not stored.

        Raises
        ------
        TypeError
            If a parameter has no JSON form (``random_state`` a Generator).
        """
        check_is_fitted(self, ["nodes_"])
        arrays = {
            "nodes": self.nodes_,
            "feature_weights": self.feature_weights_,
            "means": self.means_,
            "covariances": self.covariances_,
            "counts": self.counts_,
            "weighted_nodes": self._W,
            "errors": self._E,
            "utilities": self._U,
            "ages": self._age,
        }
        names = getattr(self, "feature_names_in_", None)
        fitted = {
            "n_features_in": self.n_features_in_,
            "n_letters": self.n_letters_,
            "n_samples_seen": self.n_samples_seen_,
            "n_iter": self.n_iter_,
            "insertion_events": self._insertion_events,
            "rng_state": self._rng.bit_generator.state,
            "feature_names_in": None if names is None else list(names),
        }
        return {k: to_tensor(v) for k, v in arrays.items()}, make_config(self, fitted)

    @classmethod
    def from_state_dict(cls, arrays: dict[str, Any], config: dict[str, Any]) -> GrowingNeuralGas:
        """Rebuild a fitted learner from :meth:`state_dict` output.

        Parameters
        ----------
        arrays : dict of str to Tensor
        config : dict

        Returns
        -------
        GrowingNeuralGas
            Same ``predict`` / ``transform`` bit for bit, and ``partial_fit``
            continues exactly as the original would.

        Raises
        ------
        ValueError
            If the kind or schema differ, or an array is missing or misshapen.
        """
        self = cls(**check_config(config, cls.__name__))
        self._check_params()
        f = config["fitted"]
        K, d = int(f.get("n_letters", -1)), int(f.get("n_features_in", -1))
        shapes = {
            "nodes": (K, d),
            "feature_weights": (d,),
            "means": (K, d),
            "covariances": (K, d, d),
            "counts": (K,),
            "weighted_nodes": (K, d),
            "errors": (K,),
            "utilities": (K,),
            "ages": (K, K),
        }
        t = check_arrays(arrays, shapes, cls.__name__)
        check_shapes(t, shapes)
        a = {
            k: np.array(v.numpy(), dtype=np.int64 if k in ("counts", "ages") else np.float64)
            for k, v in t.items()
        }
        self.n_features_in_ = d
        if f.get("feature_names_in") is not None:
            self.feature_names_in_ = np.asarray(f["feature_names_in"], dtype=object)
        self.feature_weights_ = a["feature_weights"]
        self._scale = np.sqrt(self.feature_weights_)
        self._W, self._E, self._U, self._age = (
            a["weighted_nodes"],
            a["errors"],
            a["utilities"],
            a["ages"],
        )
        self.n_samples_seen_, self.n_iter_ = int(f["n_samples_seen"]), int(f["n_iter"])
        self._insertion_events = int(f["insertion_events"])
        self._rng = np.random.default_rng()
        self._rng.bit_generator.state = f["rng_state"]
        self.nodes_, self.n_letters_ = a["nodes"], K
        self.edges_ = np.argwhere(np.triu(self._age >= 0, k=1)).astype(np.int64)
        self.means_, self.covariances_, self.counts_ = a["means"], a["covariances"], a["counts"]
        self._publish_graph()
        return self

    def __sklearn_is_fitted__(self) -> bool:
        # The default rule (any attribute ending in "_") would be fooled by
        # the parameter lambda_.
        return getattr(self, "nodes_", None) is not None

    @property
    def _n_features_out(self) -> int:
        # Read by ClassNamePrefixFeaturesOutMixin.get_feature_names_out.
        return self.n_letters_

    # ------------------------------------------------------------ internals

    def _check_params(self) -> None:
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

    def _start(self, X: np.ndarray) -> None:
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

    def _publish(self, X: np.ndarray, labels: np.ndarray) -> None:
        self.nodes_ = self._W / self._scale
        upper = np.triu(self._age >= 0, k=1)
        self.edges_ = np.argwhere(upper).astype(np.int64)
        self.n_letters_ = len(self._W)
        self.means_, self.covariances_, self.counts_ = letter_statistics(
            X, labels, self.n_letters_, self.reg_covar
        )
        self.labels_ = labels
        self._publish_graph()

    def _publish_graph(self) -> None:
        # Built once per fit for users to look at; the adaptation itself keeps
        # the dense age matrix because per-sample networkx edits are ~100x slower.
        graph = nx.Graph()
        graph.add_nodes_from(
            (k, {"mean": self.means_[k], "position": self.nodes_[k], "count": int(self.counts_[k])})
            for k in range(self.n_letters_)
        )
        graph.add_edges_from(
            (int(i), int(j), {"age": int(self._age[i, j])}) for i, j in self.edges_
        )
        self.graph_ = graph
