"""The plan dictionary, Dictionary 1, as a GDBN: parameters, fitting and calibration.

This module owns :class:`PlanDictionary`: the edge-letter GDBN of
:class:`~gdbn.models.plan.PlanGDBN` with the region and cost layers of
:mod:`gdbn.models.plan.model`, the scorer of :mod:`gdbn.models.plan.scoring`,
the selection of :mod:`gdbn.models.plan.selection` and the persistence of
:mod:`gdbn.models.plan.state`. Here live its parameters,
:meth:`PlanDictionary.fit` (the base's fit of the levels, then the
per-letter cost Gaussians) and the calibration of the cumulative-cost weight
``beta`` (``docs/design.md``, "Decisions on the paper's loose ends").
"""

from __future__ import annotations

import numbers
from typing import Any

import torch

from gdbn._checks import check_is_fitted, check_option, check_scalar
from gdbn.models.plan.data import expert_plans
from gdbn.models.plan.features import DTYPE, LENGTH, as_orders, as_points
from gdbn.models.plan.model import PlanModel
from gdbn.models.plan.scoring import PlanScoring
from gdbn.models.plan.selection import PlanSelector, two_opt_neighbours
from gdbn.models.plan.state import PlanState
from gdbn.models.plan.vocabulary import PlanGDBN, nearest_letter

__all__ = ["PlanDictionary"]


class PlanDictionary(PlanModel, PlanScoring, PlanSelector, PlanState, PlanGDBN):
    """Dictionary 1: a GDBN over region orders with cost layers, and its abnormality.

    A :class:`~gdbn.models.plan.PlanGDBN` (edge letters over leg features,
    fitted by the base's :meth:`gdbn.GDBN.fit`) whose level hooks add the
    region and cost layers (:class:`~gdbn.models.plan.model.PlanModel`), run
    through the base's :meth:`gdbn.GDBN.model`; it scores candidate orders
    (:class:`~gdbn.models.plan.scoring.PlanScoring`) and selects one
    (:class:`~gdbn.models.plan.selection.PlanSelector`).

    Parameters
    ----------
    max_letters : int
        Largest number of edge letters (growing neural gas nodes).
    concentration : float
        Dirichlet prior of the edge-letter transition table.
    observation_noise : float
        Observation noise ``R`` of the leg features and of ``lambda(c_t)``, as a
        fraction of each feature's variance.
    diagnostic_power : float
        ``n`` of the diagnostic message ``lambda proportional to D_B^-n``.
    cost_divergence : {"reverse", "forward", "symmetric"}
        Direction of the cost-layer KL between the predicted ``pi(c_t)`` and
        the observed ``lambda(c_t)``: ``"reverse"`` is ``KL(lambda || pi)``,
        the surprise of the observed cost (default; see the module docstring),
        ``"forward"`` the paper's ``KL(pi || lambda)``, ``"symmetric"`` their sum.
    cost_weight : float or "auto"
        ``beta`` of the cumulative-cost term (per unit of normalised cost);
        ``"auto"`` calibrates it on the training missions.
    cost_quantile : float
        Fraction of training missions in which the calibrated ``beta`` makes
        the expert's tour the least abnormal in its neighbourhood.
    max_missions : int, optional
        Fit on at most this many missions (a seeded subset).
    max_calibration_missions : int
        Missions used to calibrate ``beta`` (a seeded subset).
    temperature : float
        Default softness of the letter-to-region choice in :meth:`model`.
    random_state : int
        Seed of the vocabulary and of the subsets.

    Attributes
    ----------
    table_, letter_means_, letter_covs_, observation_cov_, ...
        The fitted levels of :class:`~gdbn.models.plan.PlanGDBN` (edge
        letters, table, letter Gaussians, ``R``).
    n_letters_ : int
        ``K``.
    cost_mean_, cost_var_ : Tensor of shape (K,)
        Gaussian of the normalised leg cost ``c_t`` per edge letter (the
        variance includes the observation noise ``r^2``).
    cost_weight_ : float
        ``beta`` of the cumulative-cost term.
    reference_cost_ : tuple of float
        Mean and standard deviation of the expert's cumulative normalised
        cost ``z_T`` in training (eq. 12), for reference.
    n_missions_ : int
        Training missions used.
    calibration_ : dict
        How ``beta`` was chosen.

    References
    ----------
    Krayani et al., Section III-A/B (Dictionary 1, eq. 12), eqs. (15)-(17).
    """

    def __init__(
        self,
        max_letters: int = 12,
        concentration: float = 1.0,
        observation_noise: float = 0.05,
        diagnostic_power: float = 3.0,
        cost_divergence: str = "reverse",
        cost_weight: float | str = "auto",
        cost_quantile: float = 0.9,
        max_missions: int | None = None,
        max_calibration_missions: int = 300,
        temperature: float = 1.0,
        random_state: int = 0,
    ):
        super().__init__(
            max_letters=max_letters,
            observation_noise=observation_noise,
            concentration=concentration,
            random_state=random_state,
        )
        self.diagnostic_power = diagnostic_power
        self.cost_divergence = cost_divergence
        self.cost_weight = cost_weight
        self.cost_quantile = cost_quantile
        self.max_missions = max_missions
        self.max_calibration_missions = max_calibration_missions
        self.temperature = temperature

    @property
    def gdbn_(self) -> PlanDictionary:
        """The fitted edge-letter GDBN: the dictionary itself (it is one), once fitted."""
        if not hasattr(self, "table_"):
            raise AttributeError("gdbn_: the plan dictionary is not fitted yet")
        return self

    def _check_fitted(self) -> None:
        check_is_fitted(self, ("table_", "cost_mean_", "cost_var_", "cost_weight_"))

    # ------------------------------------------------------------------ fitting

    def uses_kalman_levels(self) -> bool:
        """Filter the edge-letter level with the base's exact Kalman path.

        The filter's evidence is a tour's leg features (``letter_features``),
        whose levels (edge letters, feature Gaussians, ``R``) are the base's
        linear-Gaussian ones; the region and cost hooks only add sites that
        the filter does not observe (docs/design.md, "The model is the engine").

        Returns
        -------
        bool
            True.
        """
        return True

    def _validate_params(self) -> None:
        check_scalar(self.max_letters, "max_letters", numbers.Integral, low=2)
        check_scalar(self.concentration, "concentration", numbers.Real, low=0.0)
        check_scalar(
            self.observation_noise, "observation_noise", numbers.Real, low=0.0, include_low=False
        )
        check_scalar(
            self.diagnostic_power, "diagnostic_power", numbers.Real, low=0.0, include_low=False
        )
        check_option(self.cost_divergence, "cost_divergence", ("reverse", "forward", "symmetric"))
        if isinstance(self.cost_weight, str):
            check_option(self.cost_weight, "cost_weight", ("auto",))
        else:
            check_scalar(self.cost_weight, "cost_weight", numbers.Real, low=0.0)
        check_scalar(self.cost_quantile, "cost_quantile", numbers.Real, low=0.0, high=1.0)
        if self.max_missions is not None:
            check_scalar(self.max_missions, "max_missions", numbers.Integral, low=1)
        check_scalar(
            self.max_calibration_missions, "max_calibration_missions", numbers.Integral, low=1
        )
        check_scalar(self.temperature, "temperature", numbers.Real, low=0.0)
        check_scalar(self.random_state, "random_state", numbers.Integral, low=0)

    def fit_dataset(
        self, dataset: Any, mission_ids: Any = None, *, shard_map: Any = None
    ) -> PlanDictionary:
        """Fit on the expert's H0 orders of a demonstration dataset.

        Reads only the ``missions`` table's start, targets and ``h0_order``
        columns, one shard at a time (:func:`~gdbn.models.plan.expert_plans`);
        the fit then holds the plans only (docs/design.md, "Scale"), and is
        the same for any shard map.

        Parameters
        ----------
        dataset : gdbn.datasets.storage.Dataset
        mission_ids : iterable of int, optional
            Training subset.
        shard_map : callable, optional
            ``shard_map(fn, tasks) -> list`` running the per-shard reads in
            task order; default in this process.

        Returns
        -------
        PlanDictionary
            ``self``, fitted.
        """
        plans = expert_plans(dataset, mission_ids, shard_map=shard_map)
        if not plans:
            raise ValueError("dataset: no mission with a flown order to fit the plan dictionary")
        return self.fit([p for p, _ in plans], [o for _, o in plans])

    def fit(self, points: list[Any], orders: list[Any]) -> PlanDictionary:
        """Fit on expert plans given as node positions and orders.

        Parameters
        ----------
        points : list of array-like of shape (M_k, 2)
            Node positions of each mission (node 0 the start).
        orders : list of array-like of int of shape (M_k,)
            The expert's order of each mission (permutations starting at 0).

        Returns
        -------
        PlanDictionary
            ``self``, fitted.
        """
        self._validate_params()
        if len(points) != len(orders) or not len(points):
            raise ValueError(
                f"points and orders must be non-empty lists of equal length; got {len(points)} "
                f"and {len(orders)}"
            )
        plans = [
            (as_points(p), as_orders(o, len(p))[0]) for p, o in zip(points, orders, strict=True)
        ]
        if self.max_missions is not None and len(plans) > self.max_missions:
            g = torch.Generator().manual_seed(int(self.random_state))
            keep = torch.randperm(len(plans), generator=g)[: self.max_missions].sort().values
            plans = [plans[i] for i in keep.tolist()]
        sequences = [P[o].numpy() for P, o in plans]
        PlanGDBN.fit(self, sequences)  # the levels: letters, table, Gaussians, R
        self._fit_costs(sequences)
        self.n_missions_ = len(plans)
        self._prepare()
        self.cost_weight_ = 0.0  # the calibration scores the letter and cost terms only
        if isinstance(self.cost_weight, str):
            self.cost_weight_, self.calibration_ = self._calibrate(plans)
        else:
            self.cost_weight_ = float(self.cost_weight)
            self.calibration_ = {"method": "given", "cost_weight": self.cost_weight_}
        return self

    def _fit_costs(self, sequences: list[Any]) -> None:
        # The cost layer: a Gaussian of the normalised leg cost per edge letter
        # (pooled variance for letters with fewer than two legs), plus r^2.
        feats = torch.cat([self.letter_features(s) for s in sequences])
        labels = nearest_letter(feats, self.vocabulary_nodes_, self.feature_weights_)
        K = self.n_letters_
        cost = feats[:, LENGTH]
        n = torch.bincount(labels, minlength=K).to(DTYPE)
        mean = torch.zeros(K, dtype=DTYPE).index_add_(0, labels, cost) / n.clamp_min(1)
        mean = torch.where(n > 0, mean, cost.mean())
        sq = torch.zeros(K, dtype=DTYPE).index_add_(0, labels, (cost - mean[labels]) ** 2)
        pooled = float(((cost - mean[labels]) ** 2).mean())
        var = torch.where(n >= 2, sq / n.clamp_min(1), torch.full_like(mean, pooled))
        self.n_letters_ = K
        self.cost_mean_ = mean
        self.cost_var_ = var + float(self.observation_cov_[LENGTH, LENGTH])
        totals = torch.stack([f[:, LENGTH].sum() for f in feats.split([len(s) for s in sequences])])
        self.reference_cost_ = (
            float(totals.mean()),
            float(totals.std()) if len(totals) > 1 else 0.0,
        )

    def _calibrate(self, plans: list[tuple[torch.Tensor, torch.Tensor]]) -> tuple[float, dict]:
        # For a mission, the expert's tour is the least abnormal of its
        # neighbourhood once beta * (z_k - z_0) > D_0 - D_k for every neighbour
        # k that costs more (D = letter + cost terms). Neighbours that cost
        # no more (the reversed tour) cannot be beaten by beta and are left out.
        if len(plans) > self.max_calibration_missions:
            g = torch.Generator().manual_seed(int(self.random_state) + 1)
            keep = torch.randperm(len(plans), generator=g)[: self.max_calibration_missions]
            plans = [plans[i] for i in keep.sort().values.tolist()]
        needed = []
        for P, o in plans:
            if o.shape[0] < 4:
                continue
            cands = torch.cat([o.unsqueeze(0), two_opt_neighbours(o, relocations=True)])
            terms = self.abnormality_terms(P, cands)
            d = terms["letter"] + terms["cost"]
            z = terms["cumulative_cost"]
            dearer = z > z[0] + 1e-9 * z[0].abs().clamp_min(1.0)
            if not dearer[1:].any():
                needed.append(0.0)
                continue
            ratio = (d[0] - d[1:]) / (z[1:] - z[0])
            needed.append(float(ratio[dearer[1:]].clamp_min(0.0).max()))
        if not needed:
            return 1.0, {"method": "default", "cost_weight": 1.0, "missions": 0}
        values = torch.tensor(needed, dtype=DTYPE)
        beta = float(torch.quantile(values, float(self.cost_quantile)))
        info = {
            "method": "quantile",
            "cost_quantile": float(self.cost_quantile),
            "missions": len(needed),
            "cost_weight": beta,
            "median_needed": float(values.median()),
            "fraction_zero": float((values == 0).double().mean()),
        }
        return beta, info

    def __repr__(self) -> str:
        K = getattr(self, "n_letters_", None)
        return f"{type(self).__name__}(max_letters={self.max_letters}, n_letters_={K})"
