"""Physical-jamming localisation: the trace proposal, the spawn test, reseeding and pruning.

docs/design.md, "Physical jamming: localisation and motion". Every trace is
seeded; tolerances are stated where they are asserted.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from gdbn.datasets.channel import Channel
from gdbn.datasets.generator import scenario_from_world
from gdbn.datasets.scenario import JammerConfig
from gdbn.datasets.world import load_world
from gdbn.inference.localisation import JammerLocaliser, JammerModel
from gdbn.inference.localisation.trace_proposal import _TraceProposal

WORLD = load_world("worlds/physical.toml")
POWERS = [0.003, 0.006]


def _mission(jammers):
    sc = scenario_from_world(WORLD, 4, 0, 8_000_100)
    return sc.model_copy(update={"jammers": [JammerConfig(position=xy, power_w=p, radius_m=150.0)
                                             for xy, p in jammers]})


def _loop_path(step_m=1.0):
    """A closed 200 m x 600 m rectangle from (200, 200), 1 m steps (1600 points)."""
    corners = np.array([[200.0, 200.0], [800.0, 200.0], [800.0, 400.0], [200.0, 400.0],
                        [200.0, 200.0]])
    pts = []
    for a, b in zip(corners[:-1], corners[1:], strict=True):
        n = int(round(np.hypot(*(b - a)) / step_m))
        pts.append(a + (b - a) * (np.arange(n)[:, None] / n))
    return np.concatenate(pts)


def _trace(sc, path, seed):
    z = Channel(sc).evaluate(torch.from_numpy(path), start_step=0).sinr_db.numpy()
    return z + sc.channel.sinr_noise_db * np.random.default_rng(seed).standard_normal(len(z))


def _localise(sc, path, z, particles=300, seed=0):
    loc = JammerLocaliser.for_world(sc, WORLD, particles, seed=seed)
    for t, (xy, zt) in enumerate(zip(path, z, strict=True)):
        loc.observe(xy, float(zt), t)
    return loc, loc.estimates(flush=True)


def test_trace_proposal_is_a_normalised_density_that_its_samples_follow():
    sc = _mission([((500.0, 300.0), 0.003)])
    model = JammerModel(sc, radius_prior_m=[150.0], power_prior_w=POWERS)
    path = _loop_path()[:400]
    z = torch.from_numpy(_trace(sc, path, 1))
    pxy = torch.from_numpy(path)
    signal = model.channel.signal_w(pxy)
    base = torch.full_like(signal, model.noise_w)
    power = torch.tensor([0.003, 0.006] * 2000, dtype=torch.float64)
    torch.manual_seed(0)
    q = _TraceProposal.from_trace(model, pxy, z, signal, base, power, defensive_prob=0.1)
    # exact: the density summed over a 2 m lattice (5 x 5 points per 10 m cell) is 1
    g = torch.arange(1.0, 1000.0, 2.0, dtype=torch.float64)
    gy, gx = torch.meshgrid(g, g, indexing="ij")
    lattice = torch.stack([gx.reshape(-1), gy.reshape(-1)], -1)
    for k in (0, 1):
        qk = _TraceProposal(q.cell_log_probs, q.lo, q.cell, q.grid_shape,
                            torch.full((lattice.shape[0],), k), 0.1)
        mass = float(torch.exp(qk.log_prob(lattice)).sum() * 4.0)
        assert mass == pytest.approx(1.0, abs=1e-9)
    # outside the box: no density
    one = _TraceProposal(q.cell_log_probs, q.lo, q.cell, q.grid_shape, torch.zeros(1), 0.1)
    assert torch.isinf(one.log_prob(torch.tensor([[-5.0, 10.0]], dtype=torch.float64))).all()
    # samples: the share within 30 m of the jammer or of its mirror image across the
    # straight path (y = 200) matches the density's (4000 draws, binomial sd <= 0.008;
    # tolerance 0.04)
    xy = q.sample()
    modes = torch.tensor([[500.0, 300.0], [500.0, 100.0]], dtype=torch.float64)

    def near(pts):
        return (torch.cdist(pts, modes) < 30.0).any(-1)

    share = float(near(xy).to(torch.float64).mean())
    expect = 0.0
    for k in (0, 1):
        qk = _TraceProposal(q.cell_log_probs, q.lo, q.cell, q.grid_shape,
                            torch.full((lattice.shape[0],), k), 0.1)
        expect += 0.5 * float((torch.exp(qk.log_prob(lattice)) * near(lattice)).sum() * 4.0)
    assert share == pytest.approx(expect, abs=0.04)
    assert expect > 0.4  # the trace points at the jammer (measured 0.45; the prior: 0.006)


def test_one_jammer_is_found_from_the_whole_trace_far_from_it():
    # the path never comes within 100 m of the jammer's ground point
    sc = _mission([((520.0, 520.0), 0.006)])
    path = _loop_path()
    loc, est = _localise(sc, path, _trace(sc, path, 2))
    assert len(est) == 1
    # seeded; measured 1-3 m, tolerance 10 m (the target)
    assert math.dist(est[0]["position"], (520.0, 520.0)) < 10.0
    assert est[0]["power_w"] == pytest.approx(0.006)


def test_two_jammers_are_found_without_a_spurious_tracker():
    sc = _mission([((450.0, 480.0), 0.003), ((700.0, 90.0), 0.006)])
    path = _loop_path()
    loc, est = _localise(sc, path, _trace(sc, path, 3))
    pos = np.array([e["position"] for e in est])
    assert len(est) == 2, pos
    for truth in ((450.0, 480.0), (700.0, 90.0)):
        # seeded; tolerance 10 m
        assert np.min(np.hypot(*(pos - truth).T)) < 10.0, pos


def test_gated_world_never_reaches_the_physical_branch():
    sc = scenario_from_world(load_world("worlds/paper.toml"), 4, 1, 8_000_200)
    loc = JammerLocaliser(sc, 100, seed=0)
    assert loc.model.gated
    loc.observe((10.0, 10.0), 40.0, 0)
    assert loc.n_reseeds_ == 0 and loc.n_pruned_ == 0 and not loc._maybe_prune()
    assert not loc._maybe_reseed(0) if loc._trackers else True
