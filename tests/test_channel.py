"""Eqs. (1)-(6) against hand-computed values, and their monotonicity properties."""

import math

import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st

from gdbn.datasets.channel import (
    Channel,
    distance_3d,
    gated_indicator,
    interference_w,
    los_probability,
    path_loss,
    scenario_generator,
    sinr_derivative_db,
)
from gdbn.datasets.scenario import parse_scenario


def scenario(jammers=(), **channel):
    return parse_scenario(
        {
            "schema": 1,
            "targets": [{"position": [100.0, 100.0]}],
            "jammers": [dict(j) for j in jammers],
            "channel": channel,
        }
    )


def test_hand_computed_sinr_overhead_cbs():
    # UAV straight above the CBS: d_bu = H = 200 m.
    s = scenario([{"position": [500.0, 30.0], "power_w": 0.5}])
    ch = Channel(s)
    tr = ch.evaluate(torch.tensor([[500.0, 0.0]]))
    gain = 0.9 * 10 ** (-1 / 10) + 0.1 * 10 ** (-20 / 10)  # eq. (4) numerator factor
    signal = 1.0 * gain * 200.0**-2  # eq. (1)
    jam = 0.5 * (30.0**2 + 200.0**2) ** -1  # eq. (3), alpha = 2
    noise = 1e-3 * 10 ** (-60 / 10)
    assert tr.signal_w.item() == pytest.approx(signal, rel=1e-12)
    assert tr.interference_w[0, 0].item() == pytest.approx(jam, rel=1e-12)
    assert bool(tr.jammed[0, 0])  # 30 m < 50 m radius, eq. (6)
    expected_db = 10 * math.log10(signal / (jam + noise))
    assert tr.sinr_db.item() == pytest.approx(expected_db, abs=1e-9)
    assert expected_db == pytest.approx(1.6554, abs=1e-3)
    assert tr.total_interference_w.item() == pytest.approx(jam, rel=1e-12)


def test_hand_computed_nominal_far_corner():
    ch = Channel(scenario())
    tr = ch.evaluate(torch.tensor([[0.0, 1000.0]]))
    d2 = 500.0**2 + 1000.0**2 + 200.0**2
    gain = 0.9 * 10 ** (-0.1) + 0.1 * 10 ** (-2.0)
    expected = 10 * math.log10(gain / d2 / 1e-9)
    assert tr.sinr_db.item() == pytest.approx(expected, abs=1e-9)
    assert tr.interference_w.shape == (1, 0)


def test_gated_versus_physical():
    jam = [{"position": [500.0, 500.0], "power_w": 1.0}]
    far = torch.tensor([[500.0, 600.0]])  # 100 m away, outside the 50 m radius
    gated = Channel(scenario(jam)).evaluate(far)
    physical = Channel(scenario(jam, jamming="physical")).evaluate(far)
    assert not gated.jammed.any() and not physical.jammed.any()
    assert gated.sinr_db.item() > physical.sinr_db.item() + 10
    # the objective's interference is the one the SINR feels (issue 13): the
    # disk's under gated jamming, every jammer everywhere under physical jamming
    assert gated.total_interference_w.item() == 0.0
    i_far = 1.0 / (100.0**2 + 200.0**2)  # p d^-2 at 100 m horizontal, H = 200 m
    assert physical.total_interference_w.item() == pytest.approx(i_far, rel=1e-12)
    felt = physical.signal_w / 10 ** (physical.sinr_db / 10) - 1e-9  # S / Gamma - N
    assert felt.item() == pytest.approx(physical.total_interference_w.item(), rel=1e-9)


def test_distance_and_path_loss():
    d = distance_3d(torch.tensor([3.0, 4.0]), torch.tensor([0.0, 0.0]), 12.0)
    assert d.item() == pytest.approx(13.0)
    assert path_loss(torch.tensor(10.0), 2.0).item() == pytest.approx(0.01)


def test_los_models():
    uav, bs = torch.tensor([[500.0, 0.0], [500.0, 800.0]]), torch.tensor([500.0, 0.0])
    fixed = los_probability(uav, bs, 200.0, "fixed", p_los=0.9)
    assert torch.allclose(fixed, torch.tensor([0.9, 0.9], dtype=fixed.dtype))
    elev = los_probability(uav, bs, 200.0, "elevation", a=9.61, b=0.16)
    theta = math.degrees(math.asin(200 / math.hypot(800, 200)))
    assert elev[1].item() == pytest.approx(1 / (1 + 9.61 * math.exp(-0.16 * (theta - 9.61))))
    assert elev[0] > elev[1]
    # the paper's Phi=150, Psi=15 give P_LoS = 0 at every elevation, never NaN
    # (docs/design.md, "Decisions on the paper's loose ends")
    paper = los_probability(uav, bs, 200.0, "elevation", a=150.0, b=15.0)
    assert torch.all(paper == 0)


def test_batched_shapes_particles_by_path():
    path = torch.rand(7, 2) * 1000
    jammers = torch.rand(5, 1, 2) * 1000
    i = interference_w(path, jammers, torch.tensor(0.5), 200.0, 2.0)
    assert i.shape == (5, 7)
    g = gated_indicator(path, jammers, torch.tensor(50.0))
    assert g.shape == (5, 7) and g.dtype == torch.bool


def test_sinr_derivative():
    d = sinr_derivative_db(torch.tensor([[1.0, 3.0, 2.0]]))
    assert d.tolist() == [[0.0, 2.0, -1.0]]


def test_moving_and_late_jammers():
    s = scenario(
        [
            {"position": [500.0, 500.0], "power_w": 1.0, "velocity_mps": [10.0, 0.0]},
            {"position": [200.0, 200.0], "power_w": 1.0, "active_from_step": 3},
        ]
    )
    ch = Channel(s)
    # one step = 0.1 s at 10 m/s: after 100 steps jammer 0 moved 100 m east
    tr = ch.evaluate(torch.tensor([[600.0, 500.0]]), start_step=100)
    assert bool(tr.jammed[0, 0])
    tr = ch.evaluate(torch.tensor([[200.0, 200.0]] * 5))
    assert tr.jammed[:, 1].tolist() == [False, False, False, True, True]
    assert tr.interference_w[:3, 1].eq(0).all()


def test_measurement_noise_is_seeded():
    s = scenario()
    ch = Channel(s)
    truth = torch.zeros(2000, dtype=torch.float64)
    a = ch.measure(truth, scenario_generator(s))
    b = ch.measure(truth, scenario_generator(s))
    assert torch.equal(a, b)
    # std of 2000 draws of N(0, 1): 5 sigma band of the sample std is about +-0.08
    assert abs(a.std().item() - 1.0) < 0.08


position = st.tuples(st.floats(0, 1000), st.floats(0, 1000))


@given(position, position, st.floats(0.01, 10.0), st.floats(1.01, 10.0))
def test_sinr_falls_as_jammer_power_rises(uav, jam, power, factor):
    for model in ("gated", "physical"):
        lo = Channel(scenario([{"position": list(jam), "power_w": power}], jamming=model))
        hi = Channel(scenario([{"position": list(jam), "power_w": power * factor}], jamming=model))
        p = torch.tensor([uav])
        a, b = lo.evaluate(p).sinr_db.item(), hi.evaluate(p).sinr_db.item()
        if model == "physical" or lo.evaluate(p).jammed.any():
            assert b < a
        else:
            assert b == a


@given(position, st.floats(0.05, 0.95), st.sampled_from(["fixed", "elevation"]))
def test_sinr_rises_as_cbs_gets_closer(uav, frac, los):
    ch = Channel(scenario(los={"model": los}))
    p = torch.tensor([uav], dtype=torch.float64)
    closer = p + frac * (torch.tensor([[500.0, 0.0]], dtype=torch.float64) - p)
    if torch.linalg.vector_norm(closer - p) < 1e-6:
        return
    assert ch.evaluate(closer).sinr_db.item() > ch.evaluate(p).sinr_db.item()


@given(position, st.lists(st.tuples(position, st.floats(1.0, 200.0)), min_size=1, max_size=5))
def test_gated_interference_is_zero_outside_every_radius(uav, jams):
    s = scenario([{"position": list(p), "power_w": 1.0, "radius_m": r} for p, r in jams])
    tr = Channel(s).evaluate(torch.tensor([uav]))
    outside = all(math.dist(uav, p) > r for p, r in jams)
    if outside:
        assert tr.total_interference_w.item() == 0.0
        assert tr.sinr_db.item() == pytest.approx(Channel(scenario()).evaluate(
            torch.tensor([uav])).sinr_db.item())
    else:
        assert tr.total_interference_w.item() > 0.0
