"""A target a moving jammer will cover waits behind a clear one (inference/agent/planning.py)."""

from types import SimpleNamespace

import numpy as np
import pytest

from gdbn.inference.agent.planning import blocked_targets, defer_blocked

# what blocked_targets reads of the mission
MISSION = SimpleNamespace(known=SimpleNamespace(uav=SimpleNamespace(speed_mps=10.0)),
                          step_m=1.0, altitude_m=200.0, metres_per_watt=1e6)


def _estimate(xy, velocity=None, power_w=0.5, radius_m=50.0):
    est = {"position": list(xy), "radius_m": radius_m, "power_w": power_w,
           "position_cov": [[1.0, 0.0], [0.0, 1.0]]}
    if velocity is not None:
        est["velocity_mps"] = list(velocity)
    return est


def test_a_target_is_priced_where_the_moving_disk_will_be_on_arrival():
    uav = np.array([0.0, 0.0])
    targets = np.array([[500.0, 0.0], [0.0, 500.0], [-500.0, 0.0]])
    # 50 s away at 10 m/s: a jammer 100 m short of the first target, driving
    # towards it at 2 m/s, is on it when the UAV arrives; the third target's
    # jammer, on it now, has driven 150 m off by then
    ests = [_estimate([400.0, 0.0], [2.0, 0.0]), _estimate([-500.0, 0.0], [0.0, 3.0])]
    price = blocked_targets(ests, uav, targets, MISSION)
    inside_m = 2.0 * (50.0 + 2.0 * np.sqrt(2.0) + 2.0)  # in and out of the grown disk
    per_m = 0.5 / 200.0**2 * 1e6  # objective (5): the watts of a metre inside, priced
    assert price[0] == pytest.approx(inside_m * per_m)
    assert price[1] == 0.0 and price[2] == 0.0


def test_a_fixed_jammer_never_blocks_a_target():
    # missions keep fixed jammers clear of the targets; the rule is for moving ones
    price = blocked_targets([_estimate([100.0, 0.0])], np.zeros(2), np.array([[100.0, 0.0]]),
                            MISSION)
    assert price.tolist() == [0.0]


def _length(order, xy, start, home):
    pts = [start, *xy[order], home]
    return sum(np.hypot(*(q - p)) for p, q in zip(pts[:-1], pts[1:]))


def test_a_blocked_first_target_waits_behind_a_clear_one():
    # on a line out from the start, home at the far end: 0 is blocked, so 1
    # (10 m further) goes first and 0 is re-inserted right behind it
    xy = np.array([[100.0, 0.0], [110.0, 0.0], [300.0, 0.0], [400.0, 0.0]])
    start, home = np.zeros(2), np.array([500.0, 0.0])
    assert defer_blocked([0, 1, 2, 3], {0: 1e4}, xy, start, home) == [1, 0, 2, 3]
    # in general: a clear first target, the same targets, and a tour longer
    # than the plan's by less than the blocked target's price
    xy = np.array([[100.0, 0.0], [100.0, 10.0], [0.0, 400.0], [200.0, 0.0]])
    plan, price = [0, 2, 1, 3], {0: 1e4}
    got = defer_blocked(plan, price, xy, np.zeros(2), np.zeros(2))
    assert got[0] != 0 and sorted(got) == [0, 1, 2, 3]
    assert (_length(got, xy, np.zeros(2), np.zeros(2))
            < _length(plan, xy, np.zeros(2), np.zeros(2)) + price[0])


@pytest.mark.parametrize("price, expected", [
    ({0: 1.0}, [0, 1, 2]),                      # waiting costs more than flying in
    ({0: 1e4, 1: 1e4, 2: 1e4}, [0, 1, 2]),      # nothing is clear
    ({1: 1e4}, [0, 1, 2]),                      # the first target is clear
])
def test_the_plan_is_kept_when_deferring_does_not_pay(price, expected):
    xy = np.array([[100.0, 0.0], [200.0, 0.0], [300.0, 0.0]])
    got = defer_blocked([0, 1, 2], price, xy, np.zeros(2), np.array([400.0, 0.0]))
    assert got == expected
