"""Regeneration after a likelihood collapse: exact two-touch posterior, proposal density, no-op."""

import math

import numpy as np
import pytest
import torch

from gdbn.datasets.channel import Channel
from gdbn.datasets.expert import resample_polyline
from gdbn.datasets.scenario import parse_scenario
from gdbn.inference.localisation import JammerLocaliser, LocalisationError, simulate_sinr
from gdbn.inference.localisation.regenerate import (
    collapse_deficit,
    collapse_threshold,
    sample_constraint_centres,
)

TRUTH = np.array([500.3, 520.6])
RADIUS_M = 50.0
POWER_W = 0.5


def scenario():
    return parse_scenario(
        {
            "schema": 1,
            "targets": [{"position": [100.0, 100.0]}],
            "jammers": [{"position": TRUTH.tolist(), "power_w": POWER_W, "radius_m": RADIUS_M}],
        }
    )


def _unit(deg):
    th = math.radians(deg)
    return np.array([math.cos(th), math.sin(th)])


def touch(deg, depth_m=1.5):
    """A sharp V into the disk at bearing ``deg`` from the centre: a few jammed steps."""
    u = _unit(deg)
    t = np.array([-u[1], u[0]])
    return [TRUTH + 62 * u + 15 * t, TRUTH + (RADIUS_M - depth_m) * u, TRUTH + 62 * u - 15 * t]


def two_touch_path(second_deg=200.0):
    """First touch at 180 deg, round the outside at 75 m, second touch at ``second_deg``."""
    ring = [TRUTH + 75.0 * _unit(a) for a in np.linspace(165.0, second_deg + 15.0, 6)]
    verts = touch(180.0) + ring + touch(second_deg)[::-1]
    return resample_polyline(np.asarray(verts), 1.0)


def fly(loc, xy, z):
    for t in range(len(xy)):
        loc.observe(xy[t], z[t], t)
    loc.flush()


def near_steps(loc, xy, z, half_m):
    """The steps some centre within ``half_m`` of the truth could feel, as model inputs.

    Farther steps are felt by no such centre: a constant factor of the
    likelihood.
    """
    near = np.hypot(*(xy - TRUTH).T) <= RADIUS_M + 1.5 * half_m
    path = torch.tensor(xy[near])
    sinr = torch.tensor(z[near])
    signal = loc.model.channel.signal_w(path)
    base = torch.full((len(sinr),), loc.model.noise_w, dtype=torch.float64)
    return path, sinr, signal, base


def log_likelihood(loc, centres, steps):
    """The model's log-likelihood of ``steps`` at centres (n, 2), r and p known, in chunks."""
    out = []
    for i in range(0, centres.shape[0], 20000):
        c = torch.as_tensor(centres[i : i + 20000], dtype=torch.float64)
        r = torch.full((c.shape[0],), RADIUS_M, dtype=torch.float64)
        p = torch.full((c.shape[0],), POWER_W, dtype=torch.float64)
        out.append(loc.model.log_likelihood(c, r, p, *steps, torch.float64).numpy())
    return np.concatenate(out)


HALF_M = 4.0


def exact_grid_posterior(loc, steps, h_m=0.01):
    """Exact posterior over the centre (r, p known) on a grid of step ``h_m`` around the truth.

    The model's own likelihood at every grid point times the uniform prior.
    Returns the weights, the grid points, their log-likelihoods and the
    posterior weight within two cells of the grid's edge.
    """
    g1 = np.arange(-HALF_M, HALF_M + 1e-9, h_m)
    gx, gy = np.meshgrid(TRUTH[0] + g1, TRUTH[1] + g1, indexing="ij")
    pts = np.stack([gx.ravel(), gy.ravel()], -1)
    ll = log_likelihood(loc, pts, steps)
    w = torch.softmax(torch.from_numpy(ll), 0).numpy()
    edge = np.abs(pts - TRUTH).max(-1) > HALF_M - 2 * h_m
    return w, pts, ll, float(w[edge].sum())


def moments(w, pts):
    mean = (w[:, None] * pts).sum(0)
    d = pts - mean
    return mean, (w[:, None, None] * d[:, :, None] * d[:, None, :]).sum(0)


def hpd_pit(w, ll, ll_point):
    """Posterior weight strictly more likely than a point (uniform prior: density ~ likelihood).

    The point is inside the 90% highest-density region when this is < 0.9.
    (The gated posterior is a nearly flat patch whose edge the truth often
    sits on, so an ellipse around its mean is the wrong shape of region.)
    """
    return float(w[ll > ll_point].sum())


def particle_posterior(loc):
    parts, lw = loc.posterior(0)
    return torch.softmax(lw, 0).numpy(), parts["jammer_xy"].numpy()


@pytest.mark.statistical
@pytest.mark.parametrize("second_deg", [200.0, 215.0])
def test_regenerated_posterior_matches_the_exact_two_touch_posterior(second_deg):
    sc = scenario()
    xy = two_touch_path(second_deg)
    z = simulate_sinr(sc, xy, np.random.default_rng(1))
    second = np.flatnonzero(np.hypot(*(xy - TRUTH).T) <= RADIUS_M)
    second = second[second > len(xy) // 2][0]  # first step inside the disk on touch 2
    kwargs = dict(radius_prior_m=[RADIUS_M], power_prior_w=[POWER_W], seed=0)
    # 100 particles and no Metropolis moves: after the first touch they sit along
    # its thin arc, and the second touch pins the centre where none is.
    loc = JammerLocaliser(sc, 100, n_mcmc_steps=0, **kwargs)
    fly(loc, xy, z)
    assert loc.n_trackers == 1
    assert any(e["step"] >= second for e in loc.regenerations_)
    steps = near_steps(loc, xy, z, HALF_M)
    w_grid, grid, ll_grid, edge_mass = exact_grid_posterior(loc, steps)
    assert edge_mass < 1e-9  # the grid holds the whole posterior
    exact_mean, exact_cov = moments(w_grid, grid)
    ll_truth = log_likelihood(loc, TRUTH[None], steps)[0]
    assert hpd_pit(w_grid, ll_grid, ll_truth) < 0.9  # the exact 90% region covers the truth
    w, pts = particle_posterior(loc)
    assert np.all(np.abs(pts - TRUTH) < HALF_M - 0.5)  # the particles' steps are the grid's
    mean = (w[:, None] * pts).sum(0)
    # Tolerance per axis: 4 Monte Carlo standard errors of a 100-particle mean
    # (4 sd / sqrt(100); the weighted draws' ESS is several hundred, so the 100
    # resampled particles dominate) plus 2 grid cells (0.02 m) for the grid's
    # discretisation of the gate: a false failure under 1e-4 per axis.
    sd = np.sqrt(np.diag(exact_cov))
    tol = 4.0 * sd / math.sqrt(100) + 0.02
    assert np.all(np.abs(mean - exact_mean) <= tol), (mean, exact_mean, tol)
    assert hpd_pit(w, log_likelihood(loc, pts, steps), ll_truth) < 0.9  # so does the regenerated
    # Without regeneration the same particles stay confidently off the exact
    # posterior: the collapse is real and the test can fail.
    stuck = JammerLocaliser(sc, 100, n_mcmc_steps=0, regenerate=False, **kwargs)
    fly(stuck, xy, z)
    w0, pts0 = particle_posterior(stuck)
    assert not np.all(np.abs((w0[:, None] * pts0).sum(0) - exact_mean) <= tol)


def _history(loc):
    return [
        (h["step"], h["ess"], h["mean"], h["theta_star"]["position"], h["resampled"])
        for h in loc.history
    ]


@pytest.mark.parametrize("second_deg", [200.0, 230.0])
def test_no_collapse_no_regeneration_and_the_same_flight(second_deg):
    # At the default 1000 particles with moves, the two-touch trace never
    # collapses: no regeneration is tried, and the seeded flight is draw for
    # draw the one without regeneration. (The constraint move draws from the
    # same proposal inside every move, so it is off in both here.)
    sc = scenario()
    xy = two_touch_path(second_deg)
    z = simulate_sinr(sc, xy, np.random.default_rng(1))
    kwargs = dict(radius_prior_m=[RADIUS_M], power_prior_w=[0.2, 0.5, 1.0], seed=3,
                  constraint_move_prob=0.0)
    on = JammerLocaliser(sc, 1000, **kwargs)
    off = JammerLocaliser(sc, 1000, regenerate=False, **kwargs)
    fly(on, xy, z)
    fly(off, xy, z)
    assert on.n_regeneration_attempts_ == 0 and on.n_regenerations_ == 0
    assert _history(on) == _history(off)
    (p_on, lw_on), (p_off, lw_off) = on.posterior(0), off.posterior(0)
    assert torch.equal(p_on["jammer_xy"], p_off["jammer_xy"])
    assert torch.equal(lw_on, lw_off)


def _lens_area(r, d):
    return 2 * r * r * math.acos(d / (2 * r)) - 0.5 * d * math.sqrt(4 * r * r - d * d)


@pytest.mark.statistical
@pytest.mark.parametrize("n_jammed", [1, 2])
def test_constraint_proposal_density_integrates_to_the_feasible_area(n_jammed):
    # E_q[1 / q] over the draws that are not void is the area of the proposal's
    # support, the centres that jam every jammed point: a disk (one point) or a
    # lens (two). This checks every component's density (box, annuli, and the
    # pair Jacobian). Relative standard error measured at ~0.3% with 200k
    # draws; tolerance 2% (> 6 standard errors).
    r = 50.0
    b = torch.tensor([[0.0, 0.0], [6.0, 8.0]], dtype=torch.float64)[:n_jammed]
    contacts = torch.tensor([[0.0, 0.0], [6.0, 8.0], [-3.0, 1.0]], dtype=torch.float64)
    gap = torch.tensor([1.0, 0.7, 1.3], dtype=torch.float64)
    n = 200_000
    g = torch.Generator().manual_seed(0)
    xy, log_q = sample_constraint_centres(b, contacts, gap, torch.full((n,), r), g)
    valid = torch.isfinite(log_q)
    assert torch.equal(valid, torch.isfinite(xy).all(-1))
    assert float(torch.cdist(xy[valid], b).max()) <= r
    area = float(torch.where(valid, torch.exp(-log_q), 0.0).sum()) / n
    exact = math.pi * r * r if n_jammed == 1 else _lens_area(r, 10.0)
    assert area == pytest.approx(exact, rel=0.02)


def test_collapse_test_is_calibrated_on_the_truths_fit():
    # The truth's normalised log-likelihood is -chi2_T / 2: its deficit is
    # chi2_T / 2 - T / 2, far below the threshold; 100 misses by 2 sigma (200
    # nats) are not.
    sigma = 2.0
    rng = np.random.default_rng(0)
    t = 400
    const = t * (math.log(sigma) + 0.5 * math.log(2 * math.pi))
    truth_ll = torch.tensor([-0.5 * float((rng.standard_normal(t) ** 2).sum()) - const])
    assert collapse_deficit(truth_ll, t, sigma) < collapse_threshold(t)
    assert collapse_deficit(truth_ll - 200.0, t, sigma) > collapse_threshold(t)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"regenerate": 1}, "regenerate"),
        ({"regenerate_samples": 0}, "regenerate_samples"),
        ({"regenerate_samples": 2.5}, "regenerate_samples"),
        ({"regenerate_min_gain_nats": -1.0}, "regenerate_min_gain_nats"),
        ({"regenerate_min_gain_nats": math.nan}, "regenerate_min_gain_nats"),
    ],
)
def test_bad_regeneration_arguments_name_the_parameter(kwargs, name):
    with pytest.raises(LocalisationError, match=name):
        JammerLocaliser(scenario(), 10, **kwargs)


def test_rejected_regeneration_changes_nothing_and_waits_for_new_jammed_evidence():
    # Clear observations 5 dB below nominal on a ring just outside a localised
    # disk fit no hypothesis (model mismatch): the collapse test fires, the
    # regeneration cannot beat the old particles and is rejected, and without
    # new jammed observations it is not retried. Its draws come from its own
    # stream, so the flight is the one without regeneration.
    sc = parse_scenario(
        {
            "schema": 1,
            "targets": [{"position": [100.0, 100.0]}],
            "jammers": [{"position": TRUTH.tolist(), "power_w": 0.5, "radius_m": 50.0}],
        }
    )
    xy = resample_polyline(
        np.array([(380, 500), (640, 500), (640, 640), (520, 640), (520, 380)], float), 1.0
    )
    z = simulate_sinr(sc, xy, np.random.default_rng(0))
    angles = np.linspace(0, 6, 350)
    ring = TRUTH + 58 * np.stack([np.cos(angles), np.sin(angles)], -1)
    clear = parse_scenario({"schema": 1, "targets": [{"position": [100.0, 100.0]}]})
    nominal = Channel(clear).nominal_sinr_db(torch.tensor(ring)).numpy()
    runs = []
    for regenerate in (True, False):
        # (the constraint move, which draws from the regeneration proposal in
        # every move, is off in both)
        loc = JammerLocaliser(sc, 200, regenerate=regenerate, constraint_move_prob=0.0, seed=0)
        fly(loc, xy, z)
        fly(loc, ring, nominal - 5.0)
        runs.append(loc)
    on, off = runs
    assert on.n_regeneration_attempts_ == 1 and on.n_regenerations_ == 0
    assert _history(on) == _history(off)
    assert torch.equal(on.posterior(0)[1], off.posterior(0)[1])
