"""The signal dictionary is a GDBN: Pyro's tools on its model, and the detector's exactness.

Item 4 of issue 11 on Dictionary 3: ``poutine.trace``, ``Predictive`` (also
``parallel=True``), ``pyro.condition``, ``get_dependencies`` and enumeration
(``infer_discrete`` / ``TraceEnum_ELBO``) of ``J_t`` and the letters of a
200-step trace within 1 GB; item 2: the detector's closed-form filter equals
enumeration on the same Pyro model (the continuous level collapsed onto the
letter Gaussians). The dictionary is fitted on synthetic streams
(``tests/signal_synthetic.py``) so these tests need no dataset.
"""

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyro
import pytest
import torch
from pyro import poutine
from pyro.infer import Predictive, TraceEnum_ELBO, config_enumerate
from pyro.infer.inspect import get_dependencies

import gdbn
from gdbn.base import GDBN
from gdbn.models.signal import SignalDictionary, signal_features

TESTS = Path(__file__).resolve().parent
sys.path.insert(0, str(TESTS))
from signal_synthetic import fitted_dictionary, synthetic_streams  # noqa: E402


@pytest.fixture(scope="module")
def fitted():
    return fitted_dictionary()


def _crossing(seed=5, before=10, after=5):
    s = synthetic_streams(n=1, seed=seed)[0]
    entry = int(np.flatnonzero(s[:, 1])[0])
    return s[entry - before : entry + after, 0], before


# ------------------------------------------------------- a GDBN, the base's model


def test_the_dictionary_is_a_gdbn_run_by_the_base_model(fitted):
    assert issubclass(SignalDictionary, gdbn.GDBN)
    # Unrolling, plating and conditioning are the base's: no copy of them here.
    assert SignalDictionary.generate is GDBN.generate
    assert SignalDictionary._unrolled is GDBN._unrolled
    package = TESTS.parent / "models" / "signal"
    for path in package.glob("*.py"):
        src = path.read_text()
        for needle in ("pyro.plate(", "poutine.condition(", "pyro.condition(", "pyro.markov("):
            assert needle not in src, (path.name, needle)
    # Its level parameters are the letter level's.
    assert fitted.letter_means_ is fitted.gdbn_.letter_means_
    assert fitted.table_ is fitted.gdbn_.table_


def test_trace_sites_densities_and_conditioning(fitted):
    T, n = 8, 4
    sinr = np.r_[np.full(4, 35.0), np.nan, np.full(3, -5.0)]
    with poutine.seed(rng_seed=1):
        trace = poutine.trace(fitted.model).get_trace(T, sinr, n_samples=n)
    trace.compute_log_prob()
    z = signal_features(sinr)
    g = fitted.gdbn_
    for t in range(T):
        observed = t not in (4, 5)  # the NaN sample and the next difference are missing
        for name, shape in (("J", (n,)), ("letter", (n,)), ("x", (n, 2)), ("z", (n, 2))):
            site = trace.nodes[f"{name}_{t}"]
            assert tuple(site["log_prob"].shape) == (n,), (name, t)
            if name != "z" or not observed:
                assert tuple(site["value"].shape) == shape, (name, t)
        assert trace.nodes[f"z_{t}"]["is_observed"] == observed
        if observed:
            assert torch.equal(trace.nodes[f"z_{t}"]["value"], torch.from_numpy(z[t]))
        J, letter = trace.nodes[f"J_{t}"]["value"], trace.nodes[f"letter_{t}"]["value"]
        assert torch.equal(g.letter_jammed_[letter].long(), J)
    # Joint density: the jammer chain's own terms, computed by hand.
    J = torch.stack([trace.nodes[f"J_{t}"]["value"] for t in range(T)])
    want = torch.log(g.jammer_initial_[J[0]])
    want = want + torch.log(g.jammer_transition_[J[:-1], J[1:]]).sum(0)
    got = sum(trace.nodes[f"J_{t}"]["log_prob"] for t in range(T))
    assert torch.allclose(got, want, atol=1e-12)


@pytest.mark.parametrize("parallel", [False, True])
def test_predictive_draws_the_model(fitted, parallel):
    T, S = 30, 40
    for n_samples in (None, 3):
        batch = (S,) if n_samples is None else (S, n_samples)
        pred = Predictive(fitted.model, num_samples=S, parallel=parallel)(T, n_samples=n_samples)
        names = [f"{k}_{t}" for k in ("J", "letter", "x", "z") for t in range(T)]
        assert sorted(pred) == sorted(names)
        for t in range(T):
            assert tuple(pred[f"J_{t}"].shape) == batch
            assert tuple(pred[f"z_{t}"].shape) == batch + (2,)
            jammed = fitted.letter_jammed_[pred[f"letter_{t}"]].long()
            assert torch.equal(jammed, pred[f"J_{t}"])
    # The draws follow the levels: z_0 = x_0 + N(0, R) with R = diag-ish 1 dB^2,
    # so the residual's variance is R[0, 0] = 1 within 5 standard errors
    # (var of a sample variance of S * 3 normals is 2 / (S * 3)).
    resid = (pred["z_0"] - pred["x_0"])[..., 0].reshape(-1)
    assert abs(float(resid.var()) - float(fitted.observation_cov_[0, 0])) < 5 * math.sqrt(2 / 120)


def test_condition_on_the_jammer_level(fitted):
    T = 25
    ones = torch.ones(T, dtype=torch.long)
    with poutine.seed(rng_seed=2):
        conditioned = pyro.condition(fitted.model, data={f"J_{t}": ones[t] for t in range(T)})
        a = poutine.trace(conditioned).get_trace(T, n_samples=50)
    with poutine.seed(rng_seed=2):
        b = poutine.trace(fitted.model).get_trace(T, n_samples=50, data={"J": ones})
    kinds = fitted.letter_kinds_
    for t in range(T):
        letter = a.nodes[f"letter_{t}"]["value"]
        # Under J_t = 1 only entry (1) and jammed (2) letters are emitted.
        assert ((kinds[letter] == 1) | (kinds[letter] == 2)).all()
        # The base's data= conditions the same sites as pyro.condition.
        assert torch.equal(letter, b.nodes[f"letter_{t}"]["value"])
        assert b.nodes[f"J_{t}"]["is_observed"]
    assert float(a.nodes[f"x_{T - 1}"]["value"][:, 0].mean()) < 10.0  # jammed SINR


def test_get_dependencies_is_fig_4c(fitted):
    deps = get_dependencies(fitted.model, (4,))["prior_dependencies"]
    want = {"J_0": {"J_0"}, "letter_0": {"letter_0", "J_0"}}
    want.update({"x_0": {"x_0", "letter_0"}, "z_0": {"z_0", "x_0"}})
    for t in range(1, 4):
        want[f"J_{t}"] = {f"J_{t}", f"J_{t - 1}"}
        want[f"letter_{t}"] = {f"letter_{t}", f"letter_{t - 1}", f"J_{t}"}
        want[f"x_{t}"] = {f"x_{t}", f"x_{t - 1}", f"letter_{t}"}
        want[f"z_{t}"] = {f"z_{t}", f"x_{t}"}
    assert {k: set(v) for k, v in deps.items()} == want


def test_levels_without_the_jammer_are_the_letter_chain(fitted):
    # A filter that tracks letters only (no "J" in its state) gets the
    # marginal letter chain, J summed out: the letter-level GDBN's table.
    g = fitted.gdbn_
    prev = torch.arange(fitted.n_letters_)
    # (Categorical renormalises its probs: equal up to rounding.)
    assert torch.allclose(fitted.letter_dist({"letter": prev}).probs, g.table_.probs_, atol=1e-15)
    assert torch.allclose(fitted.initial_letter_dist({}).probs, g.table_.initial_probs_, atol=1e-15)
    # With J_t: P(S_t | S_{t-1}, J_t), and summing over J_t | J(S_{t-1}) gives it back.
    J_prev = g.letter_jammed_.long()
    mixed = sum(
        g.jammer_transition_[J_prev, j, None]
        * fitted.letter_dist({"J": torch.full_like(prev, j), "letter": prev}).probs
        for j in (0, 1)
    )
    assert torch.allclose(mixed, g.table_.probs_, atol=1e-12)


# ------------------------------------------- the detector is exact on the model


def test_detector_equals_enumeration_on_the_collapsed_model(fitted):
    # The detector filters J_t -> S_t -> z_t ~ N(mean_S, cov_S), i.e. the
    # model with context collapse_state. TraceEnum_ELBO.compute_marginals of
    # a model truncated at step t gives the exact filtering posteriors of J_t
    # and S_t; the detector's p_jammed and A_t^sig (eq. 18, with h_{t-1} the
    # posterior of S_{t-1}) must match them to rounding.
    sinr, entry = _crossing()
    det = fitted.detector(threshold=5.0)
    infos = [det.step(v) for v in sinr]
    g = fitted.gdbn_
    P0 = g.letter_tables_[0]
    logP0 = torch.log(P0.clamp_min(1e-12))
    elbo = TraceEnum_ELBO(max_plate_nesting=0)

    def marginals(t):
        def model():
            return fitted.model(t + 1, sinr[: t + 1], context={"collapse_state": True})

        return elbo.compute_marginals(config_enumerate(model, "parallel"), lambda: None)

    z = torch.from_numpy(signal_features(sinr))
    lam = fitted.diagnostic_message(z)
    checked = 0
    for t in (1, 5, entry - 1, entry, entry + 1, entry + 4):
        m = marginals(t)
        p_jammed = float(m[f"J_{t}"].log_prob(torch.tensor(1)).exp())
        assert math.isclose(infos[t].p_jammed, p_jammed, abs_tol=1e-9), t
        h_prev = marginals(t - 1)[f"letter_{t - 1}"].probs
        want = h_prev @ ((P0 - lam[t]) * (logP0 - torch.log(lam[t]))).sum(-1)
        assert math.isclose(infos[t].abnormality, float(want), rel_tol=1e-8), t
        checked += 1
    assert checked == 6 and infos[entry + 1].p_jammed > 0.99


# ----------------------------------------------- enumeration at T = 200 in 1 GB


def test_enumerating_a_200_step_trace_fits_in_1_gb(tmp_path):
    # A fresh process, whose VmHWM is its own peak, not the test session's
    # (it includes importing torch and pyro: ~0.4 GB).
    env = dict(os.environ, OMP_NUM_THREADS="1")
    out = subprocess.run(
        [sys.executable, str(TESTS / "signal_synthetic.py"), "200"],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
        check=False,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    r = json.loads(out.stdout.strip().splitlines()[-1])
    print(r)
    # peak_rss_mb: the whole process (imports, fit, enumeration);
    # enumeration_peak_rss_mb: from the end of the fit to the end of the enumeration.
    assert r["peak_rss_mb"] < 1024, r
    if r["enumeration_peak_rss_mb"] is not None:
        assert r["enumeration_peak_rss_mb"] < 1024, r
    assert r["n_enumerated"] == 400  # J_t and letter_t of 200 steps
    # TraceEnum_ELBO with an empty guide is -log p(x, z): exact up to rounding.
    assert math.isclose(-r["loss"], r["exact"], rel_tol=1e-9), r
    # MAP J_t recovers the drawn indicator (the letters share Gaussians, so
    # they are only mostly recovered).
    assert r["J_agreement"] >= 0.98 and r["letter_agreement"] >= 0.5, r
    assert r["jammed_steps"] >= 5 and r["jammed_recall"] >= 0.9, r
