"""UavJammingEnv: Gymnasium API, mission logic, objective (5) and the numpy fast path."""

import math

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

from gdbn.datasets.channel import Channel
from gdbn.datasets.env import ENV_ID, DiscreteHeadingWrapper, PointChannel, UavJammingEnv
from gdbn.datasets.generator import random_scenario
from gdbn.datasets.scenario import parse_scenario

OBS_KEYS = {"position", "sinr_db", "dsinr_db", "live", "step"}
INFO_KEYS = {
    "step",
    "moved_m",
    "sinr_true_db",
    "interference_w",
    "jammed",
    "effective_interference_w",
    "visited",
    "missed",
}


def scenario(targets=((300.0, 300.0),), jammers=(), start=(500.0, 0.0), channel=None, **extra):
    """A small hand-made scenario; targets are positions or full target dicts."""
    data = {
        "schema": 1,
        "seed": 7,
        "uav": {"start": list(start)},
        "targets": [t if isinstance(t, dict) else {"position": list(t)} for t in targets],
        "jammers": [dict(j) for j in jammers],
        "channel": dict(channel or {}),
        **extra,
    }
    return parse_scenario(data)


def fly_to(env, point, max_steps=100_000):
    """Fly straight to ``point`` (full steps, then the exact remainder); return the last step."""
    out = None
    base = env.unwrapped
    for _ in range(max_steps):
        if math.dist(point, base.position) < 1e-9:
            return out
        out = env.step(base.action_towards(point))
        if out[2] or out[3]:
            return out
    raise AssertionError("fly_to did not arrive")


def fly_tour(env, order=None):
    order = range(len(env.unwrapped.targets_xy)) if order is None else order
    out = None
    for i in order:
        out = fly_to(env, env.unwrapped.targets_xy[i])
        if out is not None and (out[2] or out[3]):
            return out
    return fly_to(env, env.unwrapped.start_xy)


# ----------------------------------------------------------------- Gymnasium API


def test_check_env_box():
    # Made through the registry so that the env has a spec and check_env also
    # exercises every declared render mode (rgb_array) on a fresh instance.
    env = gym.make(ENV_ID, scenario=random_scenario(5, 2, seed=3))
    check_env(env.unwrapped)


def test_check_env_discrete_wrapper():
    base = gym.make(ENV_ID, scenario=random_scenario(5, 2, seed=3)).unwrapped
    env = DiscreteHeadingWrapper(base, n_headings=8, include_hold=True)
    assert env.action_space == gym.spaces.Discrete(9)
    # check_env warns (rightly) whenever it is handed a wrapper rather than the
    # bare env; that is the point of this test, and any other warning is still
    # re-raised by pytest.warns and turned into an error by the pytest config.
    with pytest.warns(UserWarning, match="different from the unwrapped version"):
        check_env(env)
    # The wrapper records its arguments, so the spec rebuilds the wrapped env.
    rebuilt = env.spec.make()
    assert isinstance(rebuilt.action_space, gym.spaces.Discrete)
    assert rebuilt.action_space.n == 9


def test_spaces_and_keys():
    sc = random_scenario(6, 2, seed=4)
    env = UavJammingEnv(sc)
    obs, info = env.reset(seed=0)
    assert set(obs) == OBS_KEYS
    assert set(info) == INFO_KEYS
    assert env.action_space == gym.spaces.Box(-1, 1, (2,), np.float32)
    assert obs in env.observation_space
    assert obs["live"].shape == (6,) and obs["live"].dtype == np.int8
    np.testing.assert_array_equal(obs["position"], sc.start)
    assert obs["dsinr_db"][0] == 0.0 and obs["step"][0] == 0
    assert env.targets_xy.shape == (6, 2)
    np.testing.assert_array_equal(env.start_xy, sc.start)


def test_observations_carry_no_jammer_information():
    # A jammer far from the flown path changes nothing the UAV sees: with the
    # gated model and no noise, observations match the jammer-free world bit
    # for bit, while the (metrics-only) info still lists the jammer.
    far = {"position": [950.0, 950.0], "power_w": 1.0}
    ch = {"sinr_noise_db": 0.0}
    env_j = UavJammingEnv(scenario(jammers=[far], channel=ch))
    env_0 = UavJammingEnv(scenario(channel=ch))
    (o1, i1), (o0, _) = env_j.reset(seed=1), env_0.reset(seed=1)
    assert not any("jam" in k for k in o1)
    for _ in range(20):
        o1, _, _, _, i1 = env_j.step(np.array([-1.0, 1.0]))
        o0, _, _, _, _ = env_0.step(np.array([-1.0, 1.0]))
        for k in OBS_KEYS:
            np.testing.assert_array_equal(o1[k], o0[k])
    assert i1["interference_w"].shape == (1,)
    assert set(i1) == INFO_KEYS  # no jammer positions anywhere


def test_step_after_end_or_before_reset_raises():
    env = UavJammingEnv(scenario(), max_steps=3)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(2))
    env.reset(seed=0)
    outs = [env.step(np.zeros(2)) for _ in range(3)]
    assert [o[3] for o in outs] == [False, False, True]
    assert not any(o[2] for o in outs)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(2))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"visit_radius_m": -1.0}, "visit_radius_m"),
        ({"max_steps": 0}, "max_steps"),
        ({"max_steps": 2.5}, "max_steps"),
        ({"sinr_noise_db": -1.0}, "sinr_noise_db"),
        ({"render_mode": "human"}, "render_mode"),
    ],
)
def test_parameter_errors_name_the_parameter(kwargs, match):
    with pytest.raises(ValueError, match=match):
        UavJammingEnv(scenario(), **kwargs)


def test_bad_action_rejected():
    env = UavJammingEnv(scenario())
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(np.zeros(3))
    with pytest.raises(ValueError, match="action"):
        env.step(np.array([np.nan, 0.0]))


# --------------------------------------------------------------------- motion


def test_action_length_semantics_and_clipping():
    env = UavJammingEnv(scenario(start=(500.0, 0.0)))
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([3.0, 4.0]))  # |a| > 1: one full step
    np.testing.assert_allclose(env.position, [500.6, 0.8], atol=1e-12)
    assert info["moved_m"] == pytest.approx(1.0, abs=1e-12)
    env.step(np.array([0.0, 0.25]))  # |a| < 1: a quarter step
    np.testing.assert_allclose(env.position, [500.6, 1.05], atol=1e-12)
    _, _, _, _, info = env.step(np.zeros(2))  # hold, still one step
    assert info["moved_m"] == 0.0 and info["step"] == 3
    for _ in range(2):  # clipped at the area's lower edge: the charged distance is real
        _, _, _, _, info = env.step(np.array([0.0, -1.0]))
    assert env.position[1] == 0.0
    assert info["moved_m"] == pytest.approx(0.05, abs=1e-12)
    assert env.trajectory.shape == (6, 2)


def test_action_towards_lands_exactly():
    env = UavJammingEnv(scenario(start=(500.0, 0.0)))
    env.reset(seed=0)
    a = env.action_towards((500.0, 10.0))
    np.testing.assert_array_equal(a, [0.0, 1.0])
    env.step(env.action_towards((500.3, 0.4)))  # within reach: lands on the point
    np.testing.assert_allclose(env.position, [500.3, 0.4], atol=1e-12)
    np.testing.assert_array_equal(env.action_towards(env.position), [0.0, 0.0])


def test_discrete_headings_move_on_the_grid():
    env = DiscreteHeadingWrapper(UavJammingEnv(scenario(start=(500.0, 10.0))), n_headings=8)
    env.reset(seed=0)
    base = env.unwrapped
    env.step(0)  # east
    np.testing.assert_array_equal(base.position, [501.0, 10.0])
    env.step(2)  # north
    np.testing.assert_array_equal(base.position, [501.0, 11.0])
    env.step(5)  # south-west
    np.testing.assert_allclose(base.position, [501 - 0.5**0.5, 11 - 0.5**0.5], atol=1e-12)
    with pytest.raises(ValueError, match="action"):
        env.step(8)
    with pytest.raises(ValueError, match="n_headings"):
        DiscreteHeadingWrapper(UavJammingEnv(scenario()), n_headings=2)


# -------------------------------------------------------------------- mission


def test_straight_legs_visit_all_and_terminate():
    sc = random_scenario(8, 3, seed=11)
    env = UavJammingEnv(sc)
    env.reset(seed=0)
    obs, _, terminated, truncated, info = fly_tour(env)
    assert terminated and not truncated
    assert sorted(info["visited"]) == list(range(8))
    assert info["visited"] == tuple(range(8))  # in the order flown
    assert obs["live"].sum() == 0
    m = env.run_metrics()
    assert m["complete"] and m["visited"] == list(range(8)) and m["missed"] == []
    # Home means within visit_radius_m (= step_m) of the start.
    assert math.dist(env.trajectory[-1], sc.start) <= env.visit_radius_m
    assert m["completion_time_s"] == pytest.approx(m["path_length_m"] / sc.uav.speed_mps)
    assert m["elapsed_s"] == pytest.approx(m["n_steps"] * sc.step_duration_s)


def test_returning_home_early_does_not_terminate():
    env = UavJammingEnv(scenario(targets=[(500.0, 100.0), (600.0, 100.0)]))
    env.reset(seed=0)
    fly_to(env, env.targets_xy[0])
    out = fly_to(env, env.start_xy)
    assert out is not None and not out[2]
    assert out[4]["visited"] == (0,)


def test_reward_is_objective_5_along_the_flown_path():
    # random_scenario puts every jammer on the nominal tour, so flying the
    # straight legs crosses jamming disks and both terms of (5) are non-zero.
    sc = random_scenario(6, 3, seed=5)
    env = UavJammingEnv(sc)
    env.reset(seed=0)
    rewards = []
    infos = []
    for i in list(range(6)) + [None]:
        point = env.start_xy if i is None else env.targets_xy[i]
        while math.hypot(*(point - env.position)) > 1e-9:
            _, r, term, trunc, info = env.step((point - env.position) / env.step_m)
            rewards.append(r)
            infos.append(info)
            if term or trunc:
                break
    path = torch.as_tensor(env.trajectory)
    trace = Channel(sc).evaluate(path, start_step=0)
    moved = torch.linalg.vector_norm(path[1:] - path[:-1], dim=-1)
    effective = trace.effective_interference_w[1:]
    lam1, lam2 = sc.objective.lambda_distance, sc.objective.lambda_interference
    expected = -(lam1 * moved + lam2 * effective)
    assert effective.sum() > 0  # the test really exercises the interference term
    np.testing.assert_allclose(rewards, expected.numpy(), rtol=1e-9, atol=1e-12)
    m = env.run_metrics()
    assert m["objective"] == pytest.approx(-sum(rewards), rel=1e-12)
    assert m["total_interference_w"] == pytest.approx(float(effective.sum()), rel=1e-9)
    assert m["path_length_m"] == pytest.approx(float(moved.sum()), rel=1e-12)
    assert m["jammed_steps"] == int(trace.any_jammed[1:].sum())
    np.testing.assert_allclose(
        [i["sinr_true_db"] for i in infos], trace.sinr_db[1:].numpy(), atol=1e-9
    )
    np.testing.assert_array_equal(np.stack([i["jammed"] for i in infos]), trace.jammed[1:])


def test_late_target_becomes_live_and_blocks_termination():
    late = {"position": [500.0, 15.0], "appear_step": 50}
    env = UavJammingEnv(scenario(targets=[(500.0, 5.0), late]))
    obs, _ = env.reset(seed=0)
    assert obs["live"].tolist() == [1, 0]
    # Fly through the late target before it appears: it is not visited.
    out = fly_to(env, (500.0, 18.0))
    assert out[4]["visited"] == (0,) and out[0]["live"].tolist() == [0, 0]
    out = fly_to(env, env.start_xy)  # home, but a target is still to appear
    assert not out[2] and out[4]["step"] < 50
    while env.step(np.zeros(2))[4]["step"] < 50:
        pass
    assert env.step(np.zeros(2))[0]["live"].tolist() == [0, 1]
    fly_to(env, late["position"])
    out = fly_to(env, env.start_xy)
    assert out[2] and out[4]["visited"] == (0, 1)


def test_vanished_target_is_missed_and_does_not_block():
    short = {"position": [900.0, 900.0], "vanish_step": 30}
    env = UavJammingEnv(scenario(targets=[(500.0, 10.0), short]))
    obs, _ = env.reset(seed=0)
    assert obs["live"].tolist() == [1, 1]
    fly_to(env, env.targets_xy[0])
    for _ in range(30):
        obs, _, _, _, info = env.step(np.zeros(2))
    assert obs["live"].tolist() == [0, 0] and info["missed"] == (1,)
    out = fly_to(env, env.start_xy)
    assert out[2]
    assert env.run_metrics()["missed"] == [1] and env.run_metrics()["visited"] == [0]


def test_target_at_start_is_visited_at_reset():
    env = UavJammingEnv(scenario(targets=[(500.0, 0.5), (500.0, 30.0)]))
    obs, info = env.reset(seed=0)
    assert info["visited"] == (0,) and obs["live"].tolist() == [0, 1]


# ------------------------------------------------------------------ SINR noise


def test_sinr_noise_reproducible_by_seed():
    sc = random_scenario(4, 2, seed=2)
    actions = np.random.default_rng(0).uniform(-1, 1, size=(200, 2))

    def run(seed, env=None):
        env = env or UavJammingEnv(sc)
        first, _ = env.reset(seed=seed)
        return np.array([first["sinr_db"][0]] + [env.step(a)[0]["sinr_db"][0] for a in actions])

    a, b, c = run(5), run(5), run(6)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    # The first unseeded reset uses the scenario's seed.
    env = UavJammingEnv(sc)
    np.testing.assert_array_equal(run(None, env), run(sc.seed))


def test_measured_sinr_and_its_change():
    sc = scenario(channel={"sinr_noise_db": 2.0})
    env = UavJammingEnv(sc)
    obs, info = env.reset(seed=3)
    meas, true = [obs["sinr_db"][0]], [info["sinr_true_db"]]
    dsinr = []
    for _ in range(2000):
        obs, _, _, _, info = env.step(np.array([-1.0, 1.0]) if len(meas) < 400 else np.zeros(2))
        meas.append(obs["sinr_db"][0])
        true.append(info["sinr_true_db"])
        dsinr.append(obs["dsinr_db"][0])
    np.testing.assert_allclose(dsinr, np.diff(meas), atol=1e-12)
    noise = np.array(meas) - np.array(true)
    # 2001 N(0, 2^2) draws: the sample std has a relative sd of 1/sqrt(2n) ~ 1.6%,
    # the mean an sd of 2/sqrt(n) ~ 0.045 dB; the bounds are ~6 sd (false failure < 1e-8).
    assert noise.std() == pytest.approx(2.0, rel=0.1)
    assert abs(noise.mean()) < 0.27


# ------------------------------------------------------------------- jammers


def test_active_from_step_switches_jamming_on():
    jam = {"position": [500.0, 30.0], "power_w": 0.5, "active_from_step": 10}
    env = UavJammingEnv(scenario(jammers=[jam]))
    env.reset(seed=0)
    flags, inter = [], []
    for _ in range(20):  # hold inside the disk
        _, r, _, _, info = env.step(np.zeros(2))
        flags.append(bool(info["jammed"][0]))
        inter.append(info["effective_interference_w"])
        assert r == pytest.approx(-1e6 * info["effective_interference_w"])
    assert flags == [False] * 9 + [True] * 11  # steps 1..9 silent, 10.. jammed
    assert inter[8] == 0.0 and inter[9] == pytest.approx(0.5 / (30.0**2 + 200.0**2))
    assert env.run_metrics()["jammed_steps"] == 11


def test_moving_jammer_enters_range():
    # 10 m/s at 0.1 s per step = 1 m per step towards a UAV holding 200 m away:
    # horizontal distance 200 - k, within the 50 m radius from step 150 on.
    jam = {"position": [300.0, 0.0], "power_w": 0.2, "velocity_mps": [10.0, 0.0]}
    env = UavJammingEnv(scenario(jammers=[jam]))
    env.reset(seed=0)
    flags = [bool(env.step(np.zeros(2))[4]["jammed"][0]) for _ in range(200)]
    assert flags == [False] * 149 + [True] * 51


# ----------------------------------------------------------------- fast path


@pytest.mark.parametrize(
    "channel",
    [
        {},
        {"jamming": "physical"},
        {"los": {"model": "elevation"}, "path_loss_exponent": 2.3},
        {"los": {"model": "elevation", "a": 150.0, "b": 15.0}},  # the paper's: P_LoS = 0
    ],
)
def test_point_channel_equals_channel_evaluate(channel):
    rng = np.random.default_rng(0)
    jammers = [
        {"position": [400.0, 100.0], "power_w": 0.5},
        {"position": [200.0, 700.0], "power_w": 1.0, "radius_m": 80.0, "active_from_step": 40},
        {"position": [800.0, 300.0], "power_w": 0.2, "velocity_mps": [-3.0, 2.0]},
    ]
    sc = scenario(jammers=jammers, channel=channel)
    # Half the points near the jammers so both sides of every disk are covered.
    centres = np.array([j["position"] for j in jammers])
    near = centres[rng.integers(0, 3, 200)] + rng.normal(0, 60, (200, 2))
    pts = np.clip(np.vstack([near, rng.uniform(0, 1000, (200, 2))]), 0, 1000)
    steps = rng.integers(0, 100, 400)
    trace = Channel(sc).evaluate(torch.as_tensor(pts), steps=torch.as_tensor(steps))
    fast = PointChannel(sc)
    got = [fast.at(float(x), float(y), int(s)) for (x, y), s in zip(pts, steps, strict=True)]
    np.testing.assert_allclose([g.signal_w for g in got], trace.signal_w.numpy(), rtol=1e-9)
    np.testing.assert_allclose(
        np.stack([g.interference_w for g in got]), trace.interference_w.numpy(), rtol=1e-9
    )
    np.testing.assert_array_equal(np.stack([g.jammed for g in got]), trace.jammed.numpy())
    np.testing.assert_allclose([g.sinr_db for g in got], trace.sinr_db.numpy(), atol=1e-9)
    np.testing.assert_allclose(
        [g.effective_interference_w for g in got],
        trace.effective_interference_w.numpy(),
        rtol=1e-9,
        atol=1e-20,
    )
    assert trace.any_jammed.any() and not trace.any_jammed.all()


def test_point_channel_without_jammers():
    sc = scenario()
    got = PointChannel(sc).at(123.0, 456.0, 0)
    want = Channel(sc).evaluate(torch.tensor([[123.0, 456.0]]))
    assert got.interference_w.shape == (0,) and got.effective_interference_w == 0.0
    assert got.sinr_db == pytest.approx(float(want.sinr_db[0]), abs=1e-9)


# -------------------------------------------------------------------- render


def test_render_rgb_array():
    env = UavJammingEnv(random_scenario(4, 2, seed=1), render_mode="rgb_array")
    env.reset(seed=0)
    for _ in range(5):
        env.step(np.array([0.0, 1.0]))
    frame = env.render()
    assert frame.shape == (480, 480, 3) and frame.dtype == np.uint8
    assert UavJammingEnv(random_scenario(4, 2, seed=1)).render() is None
