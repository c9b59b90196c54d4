"""Contract checks that any user-defined GDBN variant can run.

This module owns :func:`check_gdbn`, the GDBN counterpart of scikit-learn's
estimator checks: given a variant (an unfitted instance or a factory) and
training sequences, it fits the variant and checks, in order, that

1. ``fit`` returns ``self`` and sets the documented fitted attributes with the
   documented shapes (tables row-stochastic, covariances positive definite),
   and that methods needing them raise ``NotFittedError`` before ``fit``;
2. fitting is deterministic given ``random_state``;
3. the Pyro model has the documented sites ``letter_t``, ``x_t``, ``z_t``
   with the documented shapes and supports, with and without the
   ``"sequences"`` plate, and every site is drawn from the ``*_dist`` helper
   of its level (the filters' KL abnormality and diagnostic message read
   those helpers; with :meth:`~gdbn.base.GDBN.uses_kalman_levels` declared,
   from the base's helpers, which the Kalman path filters);
4. ``generate`` is deterministic under a seed;
5. ``filter`` / ``abnormality`` return finite series of the documented shapes,
   deterministically under a seed, and survive a NaN (dropout) observation;
6. generated letter sequences fit the transition table (Pearson chi-square).

Every failure names the check and the fix: which method to override or which
fit hook to fill in (``docs/design.md``, "The model is the engine").

References
----------
``sklearn/utils/estimator_checks.py``; ``pyro/distributions/testing/gof.py``.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable
from typing import Any

import networkx as nx
import numpy as np
import torch
from pyro import poutine
from scipy import stats

from gdbn._checks import NotFittedError
from gdbn.base import GDBN
from gdbn.transitions import run_lengths

__all__ = ["GDBNCheckError", "check_gdbn", "transition_goodness_of_fit"]


class GDBNCheckError(AssertionError):
    """A GDBN variant broke the contract; the message names the check."""


def _fail(check: str, message: str) -> None:
    raise GDBNCheckError(f"[{check}] {message}")


def transition_goodness_of_fit(
    model: GDBN, letters: torch.Tensor, min_expected: float = 5.0
) -> tuple[float, int, float]:
    """Pearson chi-square of letter sequences against the fitted table.

    Cells with expected count below ``min_expected`` are pooled within their
    row (the usual validity condition of the chi-square approximation). With
    time-in-letter tables the expected counts sum the duration-dependent rows
    actually used, which makes the statistic slightly conservative.

    Parameters
    ----------
    model : GDBN
        Fitted variant.
    letters : LongTensor of shape (n_sequences, T)
        Letter sequences, e.g. ``model.generate(T, n_samples=n)["letter"]``.
    min_expected : float
        Pooling threshold.

    Returns
    -------
    statistic : float
    dof : int
    p_value : float
    """
    table = model.table_
    K = table.n_letters_
    observed = [torch.bincount(letters[:, 0], minlength=K).double()]
    expected = [letters.shape[0] * table.initial_probs_]
    prev, nxt = letters[:, :-1].reshape(-1), letters[:, 1:].reshape(-1)
    if model.durations:
        tau = run_lengths(letters)[:, :-1].reshape(-1)
        rows = table.transition_probs_given_duration(prev, tau)
    else:
        rows = table.probs_[prev]
    exp_rows = torch.zeros(K, K, dtype=torch.float64).index_add_(0, prev, rows)
    obs_rows = torch.zeros(K, K, dtype=torch.float64).index_put_(
        (prev, nxt), torch.ones_like(prev, dtype=torch.float64), accumulate=True
    )
    observed.extend(obs_rows)
    expected.extend(exp_rows)
    statistic, dof = 0.0, 0
    for o, e in zip(observed, expected, strict=True):
        o, e = o.numpy(), e.numpy()
        big = e >= min_expected
        cells_o = list(o[big]) + ([o[~big].sum()] if (~big).any() else [])
        cells_e = list(e[big]) + ([e[~big].sum()] if (~big).any() else [])
        cells_o, cells_e = np.array(cells_o), np.array(cells_e)
        keep = cells_e > 0
        if keep.sum() < 2:
            continue
        if (cells_o[~keep] > 0).any():
            return math.inf, 1, 0.0  # a transition the table forbids
        statistic += float(((cells_o[keep] - cells_e[keep]) ** 2 / cells_e[keep]).sum())
        dof += int(keep.sum()) - 1
    p_value = float(stats.chi2.sf(statistic, dof)) if dof > 0 else 1.0
    return statistic, dof, p_value


def check_gdbn(
    model_or_factory: GDBN | Callable[[], GDBN],
    sequences: Any,
    *,
    observations: Any = None,
    n_steps: int = 40,
    n_samples: int = 200,
    n_particles: int = 200,
    seed: int = 0,
    alpha: float = 1e-3,
) -> dict[str, Any]:
    """Run the GDBN contract on a variant.

    Parameters
    ----------
    model_or_factory : GDBN or callable returning an unfitted GDBN
        The variant. An instance is deep-copied before every fit.
    sequences : list of array-like
        Raw training sequences.
    observations : array-like, optional
        Raw sequence to filter; the first training sequence if omitted.
    n_steps : int
        Length of generated sequences.
    n_samples : int
        Number of generated sequences in the goodness-of-fit test.
    n_particles : int
        Particles in the filter checks.
    seed : int
        Seed of generation and filtering.
    alpha : float
        Significance level of the goodness-of-fit test: a correct variant
        fails it with probability ``alpha`` over seeds (fixed seeds make every
        run reproducible).

    Returns
    -------
    dict
        ``"checks"`` (names of the passed checks), ``"n_letters"``,
        ``"chi2"``, ``"dof"``, ``"p_value"``.

    Raises
    ------
    GDBNCheckError
        On the first failed check; the message names it and the fix.
    """
    if isinstance(model_or_factory, GDBN):
        prototype = copy.deepcopy(model_or_factory)

        def make() -> GDBN:
            return copy.deepcopy(prototype)
    elif callable(model_or_factory):
        make = model_or_factory
    else:
        raise TypeError(
            f"model_or_factory must be a GDBN or a callable returning one; got "
            f"{type(model_or_factory).__name__}"
        )
    passed: list[str] = []
    model = _check_fit(make, sequences, seed, passed)
    _check_sites(model, sequences, n_steps, passed)
    _check_generate(model, n_steps, seed, passed)
    obs = sequences[0] if observations is None else observations
    _check_filter(model, obs, n_particles, seed, passed)
    letters = model.generate(n_steps, seed=seed, n_samples=n_samples)["letter"]
    chi2, dof, p = transition_goodness_of_fit(model, letters)
    if p < alpha:
        _fail(
            "goodness_of_fit",
            f"generated letters do not follow table_ (chi2={chi2:.1f}, dof={dof}, "
            f"p={p:.2e} < alpha={alpha}); draw letter_t from letter_dist(state) in transition "
            "(and from initial_letter_dist() in init), or override letter_dist itself",
        )
    passed.append("goodness_of_fit")
    return {"checks": passed, "n_letters": model.n_letters_, "chi2": chi2, "dof": dof,
            "p_value": p}


def _check_fit(make: Callable[[], GDBN], sequences: Any, seed: int, passed: list) -> GDBN:
    # fit returns self, sets the fitted levels, and is deterministic.
    try:
        make().generate(2, seed=seed)
    except NotFittedError:
        pass
    else:
        _fail("not_fitted", "generate before fit must raise NotFittedError; call "
              "check_is_fitted on the attributes your level methods read")
    passed.append("not_fitted")
    model = make()
    if model.fit(sequences) is not model:
        _fail("fit_returns_self", "fit must return self (end an overridden fit with "
              "'return self', or learn extra parameters in fit_dynamics / fit_observation)")
    passed.append("fit_returns_self")
    _check_fitted_attributes(model)
    passed.append("fitted_attributes")
    twin = make().fit(sequences)
    if (
        twin.n_letters_ != model.n_letters_
        or not torch.equal(twin.letter_means_, model.letter_means_)
        or not (torch.equal(twin.table_.probs_, model.table_.probs_))
    ):
        _fail("fit_determinism", "two fits with the same random_state must agree; draw every "
              "random number of fit from a generator seeded by random_state")
    passed.append("fit_determinism")
    return model


def _check_fitted_attributes(model: GDBN) -> None:
    K, d = model.n_letters_, model.n_features_
    shapes: dict[str, tuple[int, ...]] = {
        "letter_means_": (K, d),
        "letter_covs_": (K, d, d),
        "drift_": (K, d),
        "transition_matrix_": (d, d),
        "process_cov_": (d, d),
        "initial_cov_": (d, d),
    }
    if model.uses_base_observation():
        m = getattr(model, "observation_matrix_", torch.empty(d, d)).shape[0]
        shapes.update({"observation_matrix_": (m, d), "observation_cov_": (m, m)})
    for name, shape in shapes.items():
        value = getattr(model, name, None)
        hook = "fit_observation" if name.startswith("observation") else "fit_dynamics"
        if not isinstance(value, torch.Tensor) or tuple(value.shape) != shape:
            _fail(
                "fitted_attributes",
                f"{name} must be a tensor of shape {shape}; got "
                f"{None if value is None else tuple(value.shape)} (set it in {hook}, calling "
                f"super().{hook}(...) to keep the base's)",
            )
        if not torch.isfinite(value).all():
            _fail("fitted_attributes", f"{name} must be finite (check what {hook} learns)")
    for name in ("letter_covs_", "process_cov_", "observation_cov_", "initial_cov_"):
        if name in shapes and (torch.linalg.cholesky_ex(getattr(model, name))[1] > 0).any():
            _fail("fitted_attributes", f"{name} must be positive definite (raise reg_covar)")
    table = model.table_
    for name, t in (("probs_", table.probs_), ("initial_probs_", table.initial_probs_)):
        if (
            t.shape[-1] != K
            or (t < 0).any()
            or not torch.allclose(t.sum(-1), torch.ones((), dtype=t.dtype))
        ):
            _fail("fitted_attributes", f"table_.{name} must be row-stochastic over {K} letters "
                  "(fit the table with TransitionTable(...).fit or from_probs)")
    # Letter graph: every letter must be reachable from a possible first letter.
    graph = table.to_networkx(threshold=0.0)  # every positive transition
    starts = torch.nonzero(table.initial_probs_ > 0).flatten().tolist()
    reached = set(starts).union(*(nx.descendants(graph, s) for s in starts))
    if len(reached) < K:
        _fail("fitted_attributes", f"letters {sorted(set(range(K)) - reached)} are unreachable "
              "from P(S_0) in table_'s letter graph; fit with concentration > 0 or drop them")


def _site_fix(key: str, t: int) -> str:
    helper = {"letter": "initial_letter_dist" if t == 0 else "letter_dist",
              "x": "initial_state_dist" if t == 0 else "state_dist",
              "z": "observation_dist"}[key]
    level = {"letter": "init" if t == 0 else "transition",
             "x": "init" if t == 0 else "transition", "z": "observe"}[key]
    return (f"draw it from {helper}(...) in {level}: override {helper} to change the level's "
            f"distribution (the filters' abnormalities read it), not only {level}")


def _check_sites(model: GDBN, sequences: Any, n_steps: int, passed: list) -> None:
    # Documented sites, shapes and supports, with and without the plate.
    K, d = model.n_letters_, model.n_features_
    z_shape = tuple(model._observation_rows(sequences[0], None).shape[1:])
    for n in (None, 5):
        batch = () if n is None else (n,)
        trace = poutine.trace(model.model).get_trace(n_steps, n_samples=n)
        for t in range(n_steps):
            for name, shape, why in (
                (f"letter_{t}", batch, "one letter per sequence"),
                (f"x_{t}", batch + (d,), "the letters' Gaussians live in the state space"),
                (f"z_{t}", batch + z_shape, "a row of observation_data(sequence); override "
                 "observation_data to say what z_t observes"),
            ):
                if name not in trace.nodes or trace.nodes[name]["type"] != "sample":
                    _fail("model_sites", f"the model must have a sample site {name!r} (sample "
                          "it with pyro.sample in init / transition / observe)")
                value = trace.nodes[name]["value"]
                if tuple(value.shape) != shape:
                    _fail("model_sites", f"site {name!r} must have shape {shape}; got "
                          f"{tuple(value.shape)} ({why})")
            letter = trace.nodes[f"letter_{t}"]["value"]
            if letter.dtype.is_floating_point or (letter < 0).any() or (letter >= K).any():
                _fail("model_sites", f"site 'letter_{t}' must hold integer letters in [0, {K}) "
                      "(a Categorical over the table's letters)")
        _check_site_densities(model, trace, n_steps)
    passed.extend(["model_sites", "site_densities"])


def _check_generate(model: GDBN, n_steps: int, seed: int, passed: list) -> None:
    a, b = model.generate(n_steps, seed=seed), model.generate(n_steps, seed=seed)
    for key in ("letter", "x", "z"):
        if key not in a:
            _fail("generate", f"generate must return {key!r}; got keys {sorted(a)} (name the "
                  f"sites '{key}_t')")
        if not torch.equal(a[key], b[key]):
            _fail("generate_determinism", f"generate({n_steps}, seed={seed}) must be "
                  "reproducible; sample only through pyro.sample (no numpy or torch RNG)")
    if tuple(a["letter"].shape) != (n_steps,) or a["z"].shape[0] != n_steps:
        _fail(
            "generate",
            f"generate must return letter (T,) and z (T, ...); got "
            f"{tuple(a['letter'].shape)} and {tuple(a['z'].shape)}",
        )
    passed.extend(["generate", "generate_determinism"])


def _check_filter(model: GDBN, obs: Any, n_particles: int, seed: int, passed: list) -> None:
    # Finite, documented series, reproducible under a seed, dropouts skipped.
    K = model.n_letters_
    run = model.filter(obs, n_particles=n_particles, seed=seed)
    T = run.abnormality.shape[0]
    if run.letter_probs.shape != (T, K) or run.state_mean.shape[0] != T:
        _fail(
            "filter",
            f"filter must return letter_probs (T, {K}) and state_mean (T, n); got "
            f"{tuple(run.letter_probs.shape)} and {tuple(run.state_mean.shape)}",
        )
    for name in ("abnormality", "observation_distance", "letter_distance", "log_evidence"):
        series = getattr(run, name)
        if series.shape != (T,) or not torch.isfinite(series[~run.missing]).all():
            _fail("filter", f"{name} must be finite with shape ({T},); check that letter_t is a "
                  "Categorical and that observation_dist gives every observation a finite "
                  "log_prob")
    if not torch.allclose(run.letter_probs.sum(-1), torch.ones((), dtype=torch.float64)):
        _fail("filter", "letter_probs must sum to 1 at every step")
    again = model.abnormality(obs, n_particles=n_particles, seed=seed)
    if not torch.equal(torch.nan_to_num(again), torch.nan_to_num(run.observation_distance)):
        _fail("filter_determinism", "abnormality must be reproducible under a seed; sample only "
              "through pyro.sample in the level methods")
    passed.extend(["filter", "filter_determinism"])
    if not model._observation_rows(obs, None).is_floating_point():
        return  # discrete observations have no NaN dropout
    raw = np.array(obs, dtype=np.float64, copy=True)
    raw[len(raw) // 2] = np.nan
    dropped = model.filter(raw, n_particles=n_particles, seed=seed)
    if dropped.n_missing < 1 or not torch.isfinite(dropped.abnormality[~dropped.missing]).all():
        _fail("dropout", "a NaN observation must be skipped and counted, others stay finite "
              "(letter_features / observation_data must map a NaN sample to a NaN row)")
    passed.append("dropout")


def _check_site_densities(model: GDBN, trace: Any, n_steps: int) -> None:
    # Each site's log density must be that of the *_dist helper of its level
    # (the base's when the variant declares the Kalman levels); comparing
    # log_prob at the sampled value is independent of how it was spelled.
    helpers: Any = model
    if model.uses_kalman_levels() and model.overridden_levels():
        helpers = _BaseLevels(model)
    state: dict[str, torch.Tensor] = {}
    for t in range(n_steps):
        nodes = {k: trace.nodes[f"{k}_{t}"] for k in ("letter", "x", "z")}
        letter = nodes["letter"]["value"]
        _compare_site(nodes, "letter", t, lambda t=t: (
            helpers.initial_letter_dist() if t == 0 else helpers.letter_dist(state)))
        prev = state.get("letter")
        state["letter"] = letter
        state["duration"] = (
            torch.ones_like(letter)
            if prev is None
            else torch.where(letter == prev, state["duration"] + 1, torch.ones_like(letter))
        )
        _compare_site(nodes, "x", t, lambda t=t: (
            helpers.initial_state_dist(state) if t == 0 else helpers.state_dist(state)))
        state["x"] = nodes["x"]["value"]
        _compare_site(nodes, "z", t, lambda: helpers.observation_dist(state))


def _compare_site(nodes: dict, key: str, t: int, expected: Callable[[], Any]) -> None:
    value = nodes[key]["value"]
    try:
        want = expected().log_prob(value)
    except (NotFittedError, ValueError, RuntimeError) as exc:
        _fail("site_densities", f"site '{key}_{t}' cannot be scored by its level's helper "
              f"({type(exc).__name__}: {exc}); {_site_fix(key, t)}")
    got = nodes[key]["fn"].log_prob(value)
    if got.shape != want.shape or not torch.allclose(got, want, rtol=1e-6, atol=1e-8):
        _fail(
            "site_densities",
            f"site '{key}_{t}' must have its level's density (log_prob "
            f"{got.tolist()} != {want.tolist()}); {_site_fix(key, t)}",
        )


class _BaseLevels:
    # The base class's *_dist helpers bound to a variant (what the Kalman path
    # filters when the variant declares uses_kalman_levels).
    def __init__(self, model: GDBN):
        self.model = model

    def __getattr__(self, name: str) -> Any:
        return getattr(GDBN, name).__get__(self.model)
