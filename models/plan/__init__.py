"""Dictionary 1, the plan dictionary: region orders as words of generalized letters.

This package owns :class:`PlanDictionary`, the paper's Dictionary 1 as a
:class:`gdbn.GDBN` subclass with four layers (Section III-B): the symbolic
plan ``w`` (which region comes next), the transition ``l~_t = [l_n, e(l_n,
l_m)]``, the expected cost ``c_t`` of the leg and the cumulative cost ``z_t``
(eq. 12); and :class:`PlanGDBN`, the generic-GDBN face of the same vocabulary
(letters, table, per-letter Gaussians) that :func:`gdbn.testing.check_gdbn`
runs on. Its modules, by responsibility:

- :mod:`~gdbn.models.plan.features`: leg features and costs of orders;
- :mod:`~gdbn.models.plan.vocabulary`: :class:`PlanGDBN`, the edge letters;
- :mod:`~gdbn.models.plan.model`: the region and cost layers as the base's
  level hooks (the Pyro model is the base's :meth:`gdbn.GDBN.model`);
- :mod:`~gdbn.models.plan.scoring`: the abnormality of orders (eqs. 15-16);
- :mod:`~gdbn.models.plan.selection`: 2-opt neighbourhoods and eq. (17);
- :mod:`~gdbn.models.plan.state`: ``state_dict`` / ``from_state_dict``;
- :mod:`~gdbn.models.plan.data`: the expert's plans of a dataset;
- :mod:`~gdbn.models.plan.dictionary`: :class:`PlanDictionary`, its fit
  and the calibration of ``beta``.

Design, in the terms of the paper.

- Nodes and plans. Node 0 is the start (the UAV start / CBS position),
  nodes ``1..N`` the targets; a plan is a closed tour given as the order of
  its ``M = N + 1`` nodes starting at 0; step ``t`` flies the leg from
  ``order[t]`` to ``order[(t + 1) % M]`` (the last step returns to 0).
- Generalized letters. A region has no identity that carries over to a new
  mission, so the region letter ``l_n`` of ``l~_n = [l_n, e(l_n, l_m)]`` is
  the position in the word and the edge part ``e`` carries the learning:
  every leg is described by four features that mean the same thing on any
  region set (:data:`FEATURE_NAMES`): the rank of the chosen next region's
  leg cost among the unvisited regions, normalised by their number; the
  log-ratio of the leg cost to the cheapest unvisited leg (0 for a
  nearest-neighbour choice); the leg cost normalised by the mission scale
  (the mean nearest-neighbour distance of the mission's nodes, so that
  missions of any size and density compare); and the turn angle in units
  of pi (at step 0 relative to the direction from the start to the nodes'
  centroid). A growing neural gas clusters the expert's legs into edge
  letters; a transition table ``P(e_t | e_{t-1})`` is counted over the
  expert's words. Leg *costs* are horizontal distances (as the expert's
  eq. (7) under H0) plus an optional per-leg extra cost in metres-equivalent
  (``edge_extra_cost``, e.g. ``lambda_2 / lambda_1`` times the expected
  interference of estimated jammers), and the rank, ratio and length
  features are computed from those costs, so a leg through a suspected
  jammer looks like a long detour in every layer.
- Cost layers. ``c_t`` is the normalised leg cost (the third feature), with a
  Gaussian per edge letter; ``z_t = z_{t-1} + c_t`` (eq. 12).
- Abnormality of a candidate order (eqs. 15-16), summed over its steps:
  the prediction ``pi(l~_t) = P(l~_t | l~_{t-1})`` is the table applied to
  the filtered letter belief of the previous step; the diagnostic message
  ``lambda(l~_t)`` (D_B^-n of :func:`gdbn.divergences.diagnostic_message`) comes
  from the candidate's own leg features; the letter term is their symmetric
  KL (``docs/design.md``, "The MJPF and its abnormalities"). The cost term compares the
  predicted cost distribution ``pi(c_t)`` (the letter prediction's mixture
  of per-letter cost Gaussians, moment-matched) with the observation
  ``lambda(c_t) = N(c_t, r^2)`` (``r^2`` the ``R`` of the length feature). By
  default it is ``KL(lambda(c_t) || pi(c_t))``, the surprise of the observed
  cost, rather than the paper's ``KL(pi || lambda)`` of eq. (16): with an
  almost exact observation the paper's direction is dominated by
  ``var(pi) / r^2``, the spread of the prediction, which is the same for
  every candidate sharing a letter prediction, and on held-out missions it
  ranked tours by length far worse (``cost_divergence`` selects either, or
  their sum). The cumulative-cost term compares ``z_T`` with the reference
  distribution of the cumulative cost, taken as the maximum-entropy (Boltzmann) reference
  ``pi(z_ref) proportional to exp(-beta z)`` of an expert that minimises cost
  (eq. 5): against the observed ``lambda(z_T) = delta(z - z_T)`` its KL is
  ``beta z_T`` up to a constant that is the same for every candidate. The
  letter and cost terms say "unlike the expert", the cumulative term
  "dearer than needed"; ``beta`` (``cost_weight_``) is calibrated at fit time
  as the smallest weight at which the expert's own tour is the least
  abnormal of its 2-opt and relocation neighbourhood in a fraction
  ``cost_quantile`` of the training missions, which is what makes the argmin
  of eq. (17) prefer short, expert-like tours.
- Generation (the Pyro model, ``docs/design.md``, "The model is the
  engine"). With a region set, each step samples an edge
  letter from the table, then the next region among the unvisited ones
  with probability proportional to ``N(f(cur -> region); mean_e, cov_e + R)``
  raised to ``1 / temperature`` (the unvisited region whose leg features
  best match the letter, softly; ``temperature=0`` takes the best match),
  then observes the leg's cost under the letter's cost Gaussian and adds it
  to ``z_t``. Without a region set the model generates letters and costs
  only.

References
----------
Krayani et al., Section III-A/B (Dictionary 1, eq. 12) and Section III-C
(eqs. 15-17, numbered as in ``docs/design.md``, "Equation numbering");
B. D. Ziebart et al., "Maximum entropy inverse reinforcement learning",
AAAI 2008 (the Boltzmann reference).
"""

from gdbn.models.plan.data import expert_plans
from gdbn.models.plan.dictionary import PlanDictionary
from gdbn.models.plan.features import FEATURE_NAMES, EdgeFeatures, edge_features
from gdbn.models.plan.selection import PlanSelection, two_opt_neighbours
from gdbn.models.plan.vocabulary import PlanGDBN

__all__ = [
    "FEATURE_NAMES",
    "EdgeFeatures",
    "PlanDictionary",
    "PlanGDBN",
    "PlanSelection",
    "edge_features",
    "expert_plans",
    "two_opt_neighbours",
]
