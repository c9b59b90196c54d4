"""Moving and switching jammers and learned types in the localiser (issue 13, items 3-4).

Flights are seeded; each statistical assertion states its tolerance.
"""

import math

import numpy as np
import pytest
import torch

from gdbn.datasets.expert import resample_polyline
from gdbn.datasets.point_channel import PointChannel
from gdbn.datasets.scenario import parse_scenario
from gdbn.datasets.world import JammerPrior
from gdbn.inference.localisation import JammerLocaliser, LocalisationError, simulate_sinr
from gdbn.inference.localisation.dynamics import (
    dynamic_log_likelihood,
    log_prior_velocity,
    sample_velocity,
    switch_split_log_weights,
)
from gdbn.inference.localisation.regenerate import collapse_threshold

TRUTH = np.array([500.3, 520.6])


def scenario(jammers=()):
    return parse_scenario(
        {"schema": 1, "targets": [{"position": [100.0, 100.0]}], "jammers": list(jammers)}
    )


def path(*vertices):
    return resample_polyline(np.asarray(vertices, dtype=float), 1.0)


def fly(loc, xy, z):
    for t in range(len(xy)):
        loc.observe(xy[t], z[t], t)
    return loc.estimates(flush=True)


def deficit(loc, k, n_obs):
    """Best particle's full-history A^jam beyond the truth's expected T / 2 (nats)."""
    return float(loc.cumulative_abnormality(k).min()) - 0.5 * n_obs


# ---------------------------------------------------------------- switching

# A clear pass through the spot (the jammer is off), a loop away, then an
# L-turn through the same disk once the jammer is on (the turn breaks the
# mirror ambiguity of a straight pass).
SWITCH_PATH = ((380, 500), (640, 500), (640, 700), (380, 700), (380, 540), (520, 540), (520, 380))
SWITCH_ON = 600  # after the clear pass (steps 0-260), before the return (from step 720)


def switching_flight(switching, seed=0, n_particles=500):
    sc = scenario([{"position": TRUTH.tolist(), "power_w": 0.5, "radius_m": 50.0,
                    "active_from_step": SWITCH_ON}])
    xy = path(*SWITCH_PATH)
    z = simulate_sinr(sc, xy, np.random.default_rng(seed))
    loc = JammerLocaliser(sc, n_particles, seed=seed, switching=switching)
    return loc, fly(loc, xy, z)


def test_a_jammer_that_switches_on_where_the_uav_passed_clear_is_found_there():
    loc, ests = switching_flight(True)
    assert len(ests) == 1
    (est,) = ests
    # 5 m: the L-turn gives three boundary crossings, the posterior is ~1 m wide
    assert math.dist(est["position"], TRUTH) < 5.0
    # no likelihood collapse: the best particle fits the whole history (the
    # clear pass included) within the calibrated collapse threshold
    assert deficit(loc, 0, est["n_obs"]) < collapse_threshold(est["n_obs"])
    assert est["spawn_step"] >= SWITCH_ON


def test_the_static_localiser_contradicts_the_clear_pass():
    # The same flight without the switch-on time: every hypothesis at the
    # truth is contradicted by the clear pass, so the estimate is elsewhere
    # or the particles have lost the data (the failure the option repairs).
    loc, ests = switching_flight(False)
    near = [e for e in ests if math.dist(e["position"], TRUTH) < 5.0]
    collapsed = any(deficit(loc, e["tracker"], e["n_obs"]) > collapse_threshold(e["n_obs"])
                    for e in ests)
    assert not near or collapsed


def test_switch_marginal_equals_the_explicit_sum_over_switch_on_steps():
    sc = scenario()
    loc = JammerLocaliser(sc, 10, switching=True, seed=1)
    m = loc.model
    g = torch.Generator().manual_seed(0)
    xy = torch.tensor([[500.0, 520.0], [480.0, 510.0]], dtype=torch.float64)
    r = torch.tensor([50.0, 50.0], dtype=torch.float64)
    p = torch.tensor([0.5, 1.0], dtype=torch.float64)
    path_xy = torch.tensor([[500.0, 500.0], [505.0, 500.0], [510.0, 500.0], [515.0, 500.0]],
                           dtype=torch.float64)
    steps = np.array([2, 5, 9, 12])
    signal = m.channel.signal_w(path_xy)
    base = torch.full((4,), m.noise_w, dtype=torch.float64)
    z = torch.randn(4, generator=g, dtype=torch.float64) * 3 + 10
    spawn = 10
    got = dynamic_log_likelihood(m, xy, r, p, None, path_xy, z, signal, base, steps, 0, 0.1, spawn)
    # explicit: a ~ Uniform[0, 10] on a fine grid, observation i on iff a <= step_i
    grid = np.linspace(0, spawn, 200001)[1:]
    on = m.log_likelihood_terms(
        z, m.sinr_db(path_xy, xy[:, None, :], r[:, None], p[:, None], signal, base))
    off = m.log_likelihood_terms(z, 10 * torch.log10(signal / base))
    total = []
    for a in (0.0, 3.0, 7.0, 9.5):  # one a per split (0 | 2 | 5 | 9 | 10)
        mask = torch.from_numpy(steps >= a)
        total.append(torch.where(mask, on, off).sum(-1))
    total = torch.stack(total, -1)
    split = np.searchsorted(np.array([2, 5, 9]), grid, side="left")  # inactive count
    mass = np.bincount(split, minlength=4) / len(grid)
    expect = torch.logsumexp(total + torch.log(torch.from_numpy(mass)), -1)
    # 1e-4 nats: the grid's mass per split is exact to 1/200000
    assert torch.allclose(got, expect, atol=1e-4)
    lw = switch_split_log_weights(steps[steps < spawn], spawn)
    assert torch.allclose(torch.exp(lw), torch.tensor([0.2, 0.3, 0.4, 0.1], dtype=torch.float64))


# ---------------------------------------------------------------- motion


def test_velocity_prior_is_a_density_and_its_sampler_matches_it():
    g = torch.Generator().manual_seed(0)
    v = sample_velocity(20000, (0.5, 3.0), g)
    s = torch.linalg.vector_norm(v, dim=-1)
    assert float(s.min()) >= 0.5 and float(s.max()) <= 3.0
    # uniform speed: mean 1.75, sd 0.72; 0.03 is > 4 standard errors (0.005)
    assert float(s.mean()) == pytest.approx(1.75, abs=0.03)
    # the planar density integrates to 1 over a grid covering the annulus
    h = 0.01
    ax = torch.arange(-3.0, 3.0, h, dtype=torch.float64) + h / 2
    gx, gy = torch.meshgrid(ax, ax, indexing="ij")
    dens = torch.exp(log_prior_velocity(torch.stack([gx, gy], -1).reshape(-1, 2), (0.5, 3.0)))
    # 1%: the grid's cells cut the annulus' two circles
    assert float(dens.sum()) * h * h == pytest.approx(1.0, rel=0.01)


def test_moving_likelihood_is_the_static_one_at_the_moved_positions():
    sc = scenario()
    loc = JammerLocaliser(sc, 10, speed_prior_mps=(0.5, 3.0), seed=0)
    m = loc.model
    g = torch.Generator().manual_seed(3)
    xy = 480.0 + 40.0 * torch.rand((5, 2), generator=g, dtype=torch.float64)
    vel = sample_velocity(5, (0.5, 3.0), g)
    r = torch.full((5,), 50.0, dtype=torch.float64)
    p = torch.full((5,), 0.5, dtype=torch.float64)
    path_xy = torch.stack([torch.linspace(450, 550, 30), torch.full((30,), 505.0)], -1).double()
    steps = np.arange(100, 130)
    signal = m.channel.signal_w(path_xy)
    base = torch.full((30,), m.noise_w, dtype=torch.float64)
    z = 10.0 + torch.randn(30, generator=g, dtype=torch.float64)
    dt = sc.step_duration_s
    got = dynamic_log_likelihood(m, xy, r, p, vel, path_xy, z, signal, base, steps, 120, dt, None)
    for t in range(30):
        moved = xy + vel * ((steps[t] - 120) * dt)
        one = m.log_likelihood(moved, r, p, path_xy[t:t + 1], z[t:t + 1], signal[t:t + 1],
                               base[t:t + 1], torch.float64)
        got = got - one
    # float64 sums of 30 terms against one-term sums: rounding only
    assert torch.allclose(got, torch.zeros(5, dtype=torch.float64), atol=1e-8)


def test_moving_estimates_report_the_position_now_and_a_velocity():
    sc = scenario([{"position": TRUTH.tolist(), "power_w": 0.5, "radius_m": 50.0,
                    "velocity_mps": [1.0, 0.0]}])
    xy = path((380, 500), (640, 500), (640, 640))
    truth = PointChannel(sc)
    rng = np.random.default_rng(4)
    z = np.array([truth.at(x, y, i).sinr_db for i, (x, y) in enumerate(xy)])
    z = z + sc.channel.sinr_noise_db * rng.standard_normal(len(xy))
    loc = JammerLocaliser(sc, 200, speed_prior_mps=(0.5, 3.0), seed=4)
    ests = fly(loc, xy, z)
    assert ests
    est = ests[0]
    assert est["position_step"] == len(xy) - 1
    speed = math.hypot(*est["velocity_mps"])
    assert 0.5 <= speed <= 3.0
    particles, lw = loc.posterior(est["tracker"])
    assert particles["velocity_mps"].shape == (200, 2)
    # the reported position is theta* (at the tracker's last processed step)
    # moved along its velocity to the latest step
    star = np.asarray(loc.theta_star(est["tracker"])["position"])
    last = max(h["step"] for h in loc.history if h["tracker"] == est["tracker"])
    lag = (est["position_step"] - last) * sc.step_duration_s
    expect = star + lag * np.asarray(est["velocity_mps"])
    assert np.allclose(est["position"], expect, rtol=0.0, atol=1e-9)


# ---------------------------------------------------------------- types


def test_radius_class_is_inferred_and_reported():
    sc = scenario([{"position": TRUTH.tolist(), "power_w": 0.5, "radius_m": 30.0}])
    xy = path((400, 510), (620, 510), (620, 640), (505, 640), (505, 380))
    z = simulate_sinr(sc, xy, np.random.default_rng(2))
    loc = JammerLocaliser(sc, 500, radius_prior_m=[30.0, 40.0, 50.0, 60.0, 70.0], seed=2)
    (est,) = fly(loc, xy, z)
    assert set(est["radius_probs"]) == {30.0, 40.0, 50.0, 60.0, 70.0}
    assert sum(est["radius_probs"].values()) == pytest.approx(1.0)
    t = est["type"]
    assert t["radius_m"] == 30.0 and t["power_w"] == 0.5
    # four boundary crossings identify the class: >= 0.9 posterior mass
    assert t["probability"] > 0.9
    assert math.dist(est["position"], TRUTH) < 5.0


def test_for_world_takes_the_world_jammer_prior():
    prior = JammerPrior(radius_m=[30.0, 70.0], power_w=[1.0], speed_mps=(0.5, 3.0),
                        active_from_fraction=(0.1, 0.5))
    loc = JammerLocaliser.for_world(scenario(), prior, 50, seed=0)
    assert loc.moving and loc.switching and loc.speed_prior_mps == (0.5, 3.0)
    assert loc.model.radius_prior.values.tolist() == [30.0, 70.0]
    still = JammerLocaliser.for_world(scenario(), JammerPrior(), 50, switching=True)
    assert not still.moving and still.switching
    with pytest.raises(LocalisationError, match="world"):
        JammerLocaliser.for_world(scenario(), object(), 50)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"speed_prior_mps": (3.0, 1.0)}, "speed_prior_mps"),
        ({"speed_prior_mps": 2.0}, "speed_prior_mps"),
        ({"switching": "yes"}, "switching"),
        ({"motion_noise_m": -1.0}, "motion_noise_m"),
    ],
)
def test_bad_dynamic_arguments_name_the_parameter(kwargs, name):
    with pytest.raises(LocalisationError, match=name):
        JammerLocaliser(scenario(), 10, **kwargs)
