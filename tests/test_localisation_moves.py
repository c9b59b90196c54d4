"""The arc and constraint moves spread a tracker's particles over the whole arc the data allow."""

import math
import sys
from pathlib import Path

import numpy as np
import pytest

from gdbn.inference.localisation import JammerLocaliser, LocalisationError, simulate_sinr

sys.path.insert(0, str(Path(__file__).parent))
from test_localisation_regenerate import (  # noqa: E402
    HALF_M,
    POWER_W,
    RADIUS_M,
    exact_grid_posterior,
    fly,
    moments,
    near_steps,
    particle_posterior,
    scenario,
    two_touch_path,
)


def _principal_sd(w, pts):
    _, cov = moments(w, pts)
    return math.sqrt(float(np.linalg.eigvalsh(cov)[-1]))


@pytest.mark.statistical
@pytest.mark.parametrize("second_deg", [200.0, 215.0])
@pytest.mark.parametrize("constraint_move_prob", [0.25, 1.0])
def test_the_moves_leave_the_exact_two_touch_posterior_in_place(second_deg, constraint_move_prob):
    # The constraint move is an independence proposal: without its density
    # ratio its particles would follow the proposal (boxes, annuli and their
    # intersections), not the posterior. Every particle proposing from it at
    # every sweep (1.0), or a quarter of them (the default), the particles
    # must keep the exact grid posterior's mean and spread. Seeded; tolerance
    # on the mean 3 Monte Carlo standard errors of 1000 particles plus 2 grid
    # cells (measured error 0.004-0.023 m; dropping the ratio moves it by
    # 0.06-0.08 m), on the principal sd 10% (measured 0.3-4%).
    sc = scenario()
    xy = two_touch_path(second_deg)
    z = simulate_sinr(sc, xy, np.random.default_rng(1))
    loc = JammerLocaliser(sc, 1000, radius_prior_m=[RADIUS_M], power_prior_w=[POWER_W],
                          constraint_move_prob=constraint_move_prob, seed=0)
    fly(loc, xy, z)
    assert loc.n_trackers == 1
    steps = near_steps(loc, xy, z, HALF_M)
    w_grid, grid, _, edge_mass = exact_grid_posterior(loc, steps)
    assert edge_mass < 1e-9
    exact_mean, exact_cov = moments(w_grid, grid)
    w, pts = particle_posterior(loc)
    mean, _ = moments(w, pts)
    tol = 3.0 * np.sqrt(np.diag(exact_cov)) / math.sqrt(1000) + 0.02
    assert np.all(np.abs(mean - exact_mean) <= tol), (mean - exact_mean, tol)
    assert _principal_sd(w, pts) == pytest.approx(_principal_sd(w_grid, grid), rel=0.1)


@pytest.mark.parametrize("name", ["arc_move_prob", "constraint_move_prob"])
@pytest.mark.parametrize("value", [-0.1, 1.5])
def test_move_probabilities_are_checked(name, value):
    with pytest.raises(LocalisationError, match=name):
        JammerLocaliser(scenario(), 10, **{name: value})
