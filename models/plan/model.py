"""The Pyro generative model of Dictionary 1, written as the base GDBN's level hooks.

This module owns :class:`PlanModel`, the mixin that gives
:class:`~gdbn.models.plan.PlanDictionary` its generative levels. The
unrolling, the plate (``"sequences"``) and the conditioning of per-step
sites are the base's :meth:`gdbn.GDBN.model`; this module only says what one
step samples (``docs/design.md``, "The model is the engine"):

- :meth:`PlanModel.init` / :meth:`PlanModel.transition` sample the edge
  letter ``edge_letter_t`` (``P(e_0)``, then the table row of ``e_{t-1}``)
  and, with a region set, the next region ``region_t`` among the unvisited
  ones with probability proportional to ``N(f(cur -> region); mean_e,
  cov_e + R)`` raised to ``1 / temperature``;
- :meth:`PlanModel.observe` scores the leg's normalised cost ``cost_t`` under
  the letter's cost Gaussian (sampled without a region set) and adds it to
  the cumulative cost ``cumulative_cost_t`` (eq. 12).

Per-call inputs (the points, the extra leg costs, the temperature) reach the
hooks through the base's ``context``; an already-flown prefix is passed as
``data`` for the ``region`` and ``edge_letter`` families. The hooks read the
batch shape from the enclosing plates, so :class:`pyro.infer.Predictive`
with ``parallel=True`` (an extra plate on the left) runs the same code.
"""

from __future__ import annotations

import math
import numbers
from typing import Any, NamedTuple

import pyro
import pyro.distributions as dist
import torch
from pyro import poutine
from pyro.poutine.runtime import get_plates

from gdbn._checks import check_scalar
from gdbn.models.plan.features import DTYPE, as_points, cost_matrix, mission_scale, step_features

__all__ = ["Mission", "PlanModel", "plate_shape"]


class Mission(NamedTuple):
    """A region set prepared for the generative model (the ``"mission"`` context entry).

    Attributes
    ----------
    points : Tensor of shape (n, 2)
        Node positions (m); node 0 is the start.
    costs : Tensor of shape (n, n)
        Leg costs: distance plus the extra cost (metres-equivalent).
    scale : Tensor of shape ()
        Mission scale (mean nearest-neighbour distance, m).
    temperature : float
        Softness of the letter-to-region choice (0: the best match).
    """

    points: torch.Tensor
    costs: torch.Tensor
    scale: torch.Tensor
    temperature: float


def plate_shape() -> tuple[int, ...]:
    """Batch shape of the enclosing vectorised plates (``()`` outside any plate).

    Returns
    -------
    tuple of int
        Size ``frame.size`` at every plate's dim, 1 elsewhere, e.g. ``(S, n)``
        under Predictive's parallel plate (dim -2) and ``"sequences"`` (dim -1).
    """
    frames = [f for f in get_plates() if f.vectorized and f.dim is not None]
    if not frames:
        return ()
    shape = [1] * max(-f.dim for f in frames)
    for f in frames:
        shape[f.dim] = f.size
    return tuple(shape)


def _region_probs(match: torch.Tensor, options: torch.Tensor, tau: float) -> torch.Tensor:
    if tau == 0:
        masked = torch.where(options, match, torch.full_like(match, -math.inf))
        best = masked.argmax(-1, keepdim=True)
        probs = torch.zeros_like(match).scatter(-1, best, 1.0)
    else:
        logits = torch.where(options, match / tau, torch.full_like(match, -math.inf))
        probs = torch.softmax(logits, -1)
    # Every option keeps a positive mass, so that a conditioned region (a
    # flown prefix, pyro.condition) has a finite log-probability; 1e-300 is
    # below the rounding of the total, so samples are those of the exact probs.
    return torch.where(options & (probs == 0), torch.full_like(probs, 1e-300), probs)


class PlanModel:
    """Level hooks and Pyro-model entry points of the plan dictionary (a mixin of a GDBN).

    Sites, for ``t`` in ``0 .. T - 1``, with batch ``()`` or
    ``(n_samples,)`` (the base's plate ``"sequences"``): ``edge_letter_t``
    (LongTensor), ``region_t`` (LongTensor, only with a region set; at
    ``T - 1`` always 0, the return), ``cost_t`` (the normalised leg cost,
    observed as the chosen leg's cost with a region set) and the
    deterministic ``cumulative_cost_t`` (eq. 12).

    References
    ----------
    Krayani et al., Section III-B (the four layers of Dictionary 1, eq. 12).
    """

    # ------------------------------------------------------------ entry points

    def model(
        self,
        n_steps: int | None = None,
        observations: Any = None,
        n_samples: int | None = None,
        *,
        data: dict[str, Any] | None = None,
        context: dict[str, Any] | None = None,
    ) -> dict:
        """Run Dictionary 1 as a Pyro model through :meth:`gdbn.GDBN.model`.

        Parameters
        ----------
        n_steps : int, optional
            ``T``; required without a region set, ``n_nodes`` (the default) with one.
        observations : Tensor of shape (T,), optional
            Normalised leg costs conditioning the ``cost_t`` sites (NaN: unobserved).
        n_samples : int, optional
            Plans drawn in parallel (plate ``"sequences"``).
        data : dict of str to Tensor of shape (T, ...), optional
            Site families to condition (``"edge_letter"``, ``"region"``, ``"cost"``).
        context : dict, optional
            ``"points_xy"`` (array-like of shape (n_nodes, 2), the region set),
            ``"edge_extra_cost"`` (array-like of shape (n_nodes, n_nodes)) and
            ``"temperature"`` (float, default ``self.temperature``).

        Returns
        -------
        dict
            The final state; with a region set ``"order"`` holds the visited
            nodes as a list of LongTensors of shape batch.
        """
        self._check_fitted()
        if n_steps is not None and not isinstance(n_steps, numbers.Integral):
            raise TypeError(
                f"n_steps must be an int; got {type(n_steps).__name__} (to sample plans on a "
                "region set call plan_model(points_xy, ...) or pass context={'points_xy': ...})"
            )
        ctx = dict(context or {})
        families = dict(data or {})
        if observations is not None:
            families["cost"] = observations
        if ctx.get("points_xy") is not None:
            tau = ctx.pop("temperature", None)
            tau = self.temperature if tau is None else tau
            check_scalar(tau, "temperature", numbers.Real, low=0.0)
            P = as_points(ctx.pop("points_xy"))
            D, Cm = cost_matrix(P, ctx.pop("edge_extra_cost", None))
            ctx["mission"] = Mission(P, Cm, mission_scale(D), float(tau))
            if n_steps is None:
                n_steps = P.shape[0]
            elif n_steps != P.shape[0]:
                raise ValueError(
                    f"n_steps must equal n_nodes={P.shape[0]} when points_xy is given; "
                    f"got {n_steps}"
                )
        elif n_steps is None:
            raise ValueError("n_steps must be given when points_xy is not; got None")
        return super().model(n_steps, n_samples=n_samples, data=families, context=ctx)

    def plan_model(
        self,
        points_xy: Any,
        n_samples: int | None = None,
        prefix: Any = None,
        edge_extra_cost: Any = None,
        temperature: float | None = None,
    ) -> torch.Tensor:
        """Run :meth:`model` on a region set and return the sampled orders.

        Parameters
        ----------
        points_xy : array-like of shape (n_nodes, 2)
        n_samples : int, optional
            Plans drawn in parallel.
        prefix : array-like of int of shape (p,), optional
            An already-flown prefix starting at 0: ``region_t`` for
            ``t < p - 1`` is conditioned on it, and so is its edge letter (the
            most probable letter of that leg given the previous one).
        edge_extra_cost : array-like of shape (n_nodes, n_nodes), optional
            Extra leg cost (metres-equivalent).
        temperature : float, optional
            Softness of the letter-to-region choice (0 picks the best match).

        Returns
        -------
        LongTensor of shape batch + (n_nodes,)
            The sampled orders, starting at 0 (and with ``prefix``).
        """
        self._check_fitted()
        context = {
            "points_xy": points_xy,
            "edge_extra_cost": edge_extra_cost,
            "temperature": temperature,
        }
        if n_samples is not None:
            check_scalar(n_samples, "n_samples", numbers.Integral, low=1)
        P = as_points(points_xy)
        flown = self.check_prefix(prefix, P.shape[0])
        data = self._prefix_data(P, flown, edge_extra_cost) if len(flown) > 1 else None
        state = self.model(n_samples=n_samples, data=data, context=context)
        return torch.stack(state["order"], -1)

    def sample_orders(
        self,
        points_xy: Any,
        n: int,
        seed: int = 0,
        prefix: Any = None,
        edge_extra_cost: Any = None,
        temperature: float | None = None,
    ) -> torch.Tensor:
        """Draw candidate orders from the Pyro model (the plate ``"sequences"`` of :meth:`model`).

        Parameters
        ----------
        points_xy : array-like of shape (n_nodes, 2)
        n : int
            Number of orders.
        seed : int
            Seed (the global RNG state is restored afterwards).
        prefix : array-like of int, optional
            Already-flown prefix starting at 0, kept in every order.
        edge_extra_cost : array-like of shape (n_nodes, n_nodes), optional
        temperature : float, optional
            See :meth:`plan_model`.

        Returns
        -------
        LongTensor of shape (n, n_nodes)
            Permutations starting with ``prefix`` (duplicates possible).
        """
        check_scalar(n, "n", numbers.Integral, low=1)
        check_scalar(seed, "seed", numbers.Integral, low=0)
        with poutine.seed(rng_seed=int(seed)):
            return self.plan_model(
                points_xy,
                n_samples=int(n),
                prefix=prefix,
                edge_extra_cost=edge_extra_cost,
                temperature=temperature,
            )

    @staticmethod
    def check_prefix(prefix: Any, n: int) -> list[int]:
        """Validate a flown prefix: distinct node ids in ``[0, n)`` starting at 0.

        Parameters
        ----------
        prefix : array-like of int or None
        n : int
            Number of nodes.

        Returns
        -------
        list of int
            ``[0]`` when ``prefix`` is None.
        """
        if prefix is None:
            return [0]
        p = [int(x) for x in torch.as_tensor(prefix).reshape(-1).tolist()]
        if not p or p[0] != 0 or len(set(p)) != len(p) or any(x < 0 or x >= n for x in p):
            raise ValueError(f"prefix must be distinct node ids in [0, {n}) starting at 0; got {p}")
        return p

    def _prefix_data(
        self, P: torch.Tensor, flown: list[int], edge_extra_cost: Any
    ) -> dict[str, torch.Tensor]:
        # The flown legs' regions, and their letters: the most probable letter
        # of each leg given the previous (itself observed) one. Later steps NaN.
        n = P.shape[0]
        D, Cm = cost_matrix(P, edge_extra_cost)
        scale = mission_scale(D)
        region = torch.full((n,), math.nan, dtype=DTYPE)
        letter = torch.full((n,), math.nan, dtype=DTYPE)
        unvisited = torch.ones(n, dtype=torch.bool)
        unvisited[0] = False
        v_in, e = P.mean(0) - P[0], None
        for t in range(len(flown) - 1):
            cur, nxt = torch.tensor(flown[t]), flown[t + 1]
            f, _ = step_features(P, Cm, scale, cur, v_in, unvisited)
            lik = self.letter_log_likelihood(f)[nxt]
            probs = self.table_.initial_probs_ if e is None else self.table_.probs_[e]
            e = (torch.log(probs) + lik).argmax(-1)
            region[t], letter[t] = nxt, e
            v_in = P[nxt] - P[cur]
            unvisited[nxt] = False
        return {"region": region, "edge_letter": letter}

    # ------------------------------------------------------------- the levels

    def init(self, state: dict[str, Any]) -> None:
        """Sample ``edge_letter_0`` (and ``region_0`` with a region set).

        Parameters
        ----------
        state : dict
            Filled with ``"letter"``, ``"cumulative_cost"`` (shape batch) and,
            with a ``"mission"``, the partial tour (``"node"``, ``"unvisited"``,
            ``"heading"``, ``"order"``).
        """
        batch = plate_shape()
        state["batch"] = batch
        state["cumulative_cost"] = torch.zeros(batch, dtype=DTYPE)
        mission = state.get("mission")
        if mission is not None:
            P = mission.points
            n = P.shape[0]
            state["node"] = torch.zeros(batch, dtype=torch.int64)
            unvisited = torch.ones(batch + (n,), dtype=torch.bool)
            unvisited[..., 0] = False
            state["unvisited"] = unvisited
            state["heading"] = (P.mean(0) - P[0]).expand(batch + (2,))
            state["order"] = [state["node"]]
        state["letter"] = self._letter(0, self.initial_letter_dist(), batch)
        if mission is not None:
            self._region(state, 0)

    def transition(self, state: dict[str, Any], t: int) -> None:
        """Sample ``edge_letter_t`` from the table row of ``e_{t-1}``, then ``region_t``.

        Parameters
        ----------
        state : dict
            As left by :meth:`init`; updated in place.
        t : int
            Time step (``>= 1``).
        """
        state["letter"] = self._letter(t, self.letter_dist(state), state["batch"])
        if state.get("mission") is not None:
            self._region(state, t)

    def observe(self, state: dict[str, Any], t: int) -> None:
        """Score the leg's cost ``cost_t`` and accumulate ``cumulative_cost_t`` (eq. 12).

        Parameters
        ----------
        state : dict
            Holds ``"letter"`` (and ``"leg_cost"`` with a region set).
        t : int
            Time step.
        """
        e = state["letter"]
        fn = dist.Normal(self.cost_mean_[e], self.cost_var_[e].sqrt())
        # With a region set the cost is the chosen leg's: observed by construction.
        c = pyro.sample(f"cost_{t}", fn, obs=state.get("leg_cost"))
        z = state["cumulative_cost"] + c
        # event_dim=0: the batch dims are the plates', so generate() stacks time last.
        state["cumulative_cost"] = pyro.deterministic(f"cumulative_cost_{t}", z, event_dim=0)

    @staticmethod
    def _letter(t: int, fn: dist.Categorical, batch: tuple[int, ...]) -> torch.Tensor:
        # A conditioned letter arrives as a float scalar (the base's NaN-marked
        # data rows); the levels index tables with it, so make it a LongTensor
        # of the plates' shape (or wider: enumeration adds dims on the left).
        e = pyro.sample(f"edge_letter_{t}", fn).to(torch.int64)
        return e if e.shape == batch else e.expand(torch.broadcast_shapes(e.shape, batch))

    def _region(self, state: dict[str, Any], t: int) -> None:
        mission, batch = state["mission"], state["batch"]
        P = mission.points
        n = P.shape[0]
        cur, unvisited = state["node"], state["unvisited"]
        f, legs = step_features(P, mission.costs, mission.scale, cur, state["heading"], unvisited)
        if t == n - 1:  # the only leg left returns to the start
            options = torch.zeros(batch + (n,), dtype=torch.bool)
            options[..., 0] = True
        else:
            options = unvisited
        loglik = self.letter_log_likelihood(f)  # batch + (n, K)
        e = state["letter"].reshape(batch + (1, 1)).expand(batch + (n, 1))
        match = loglik.gather(-1, e).squeeze(-1)
        probs = _region_probs(match, options, mission.temperature)
        nxt = pyro.sample(f"region_{t}", dist.Categorical(probs=probs))
        nxt = nxt.to(torch.int64)
        if nxt.shape != batch:  # a conditioned region arrives as a float scalar
            nxt = nxt.expand(batch)
        state["leg_cost"] = legs.gather(-1, nxt.unsqueeze(-1)).squeeze(-1) / mission.scale
        state["heading"] = P[nxt] - P[cur]
        state["unvisited"] = unvisited.scatter(-1, nxt.unsqueeze(-1), False)
        state["node"] = nxt
        if t < n - 1:
            state["order"].append(nxt)
