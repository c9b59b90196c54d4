"""World files (issue 12): the schema, the missions a world draws, the physical world, mismatch."""

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from gdbn.datasets.channel import Channel
from gdbn.datasets.expert import expert_demonstrations
from gdbn.datasets.generator import (
    nominal_tour_steps,
    random_scenario,
    sample_jammers,
    scenario_from_world,
)
from gdbn.datasets.scenario import parse_scenario
from gdbn.datasets.tour import distance_matrix, solve_tour
from gdbn.datasets.world import (
    PAPER_WORLD,
    World,
    WorldError,
    load_world,
    parse_world,
    save_world,
)
from gdbn.datasets.world_check import trained_world, world_differences

REPO = Path(__file__).resolve().parents[1]
PHYSICAL = REPO / "worlds" / "physical.toml"


def world(**sections) -> World:
    return parse_world({"schema": 1, **sections})


# ---------------------------------------------------------------- schema


def test_the_shipped_paper_world_is_every_default(tmp_path):
    assert load_world(REPO / "worlds" / "paper.toml") == PAPER_WORLD
    assert PAPER_WORLD.is_paper_world()
    for name in ("w.toml", "w.json"):
        other = world(jammers={"radius_m": [30.0, 70.0], "speed_mps": [0.5, 1.0]})
        assert load_world(save_world(other, tmp_path / name)) == other
        assert not other.is_paper_world()
    # the counts are the mission's, not the world's: --regions/--jammers override them
    assert PAPER_WORLD.with_counts(4, 0).is_paper_world()
    assert not PAPER_WORLD.with_counts(4, 0).is_paper_world(ignore_counts=False)


@pytest.mark.parametrize(
    "data, lines",
    [
        ({"jammers": {"colour": "red"}},
         ["jammers.colour: unknown key (not part of world schema 1)"]),
        ({"name": "x"}, ["name: unknown key"]),
        ({"targets": {"count": 0}, "jammers": {"power_w": [0.2, -1.0]}},
         ["targets.count: Input should be greater than or equal to 1, got 0",
          "jammers.power_w[1]: Input should be greater than 0, got -1.0"]),
        ({"jammers": {"radius_m": []}}, ["jammers.radius_m: List should have at least 1 item"]),
        ({"jammers": {"placement": "ring"}}, ["jammers.placement: Input should be 'on_tour' or"]),
        ({"jammers": {"speed_mps": [2.0, 1.0]}},
         ["jammers.speed_mps: expected [lo, hi] with lo <= hi, got [2.0, 1.0]"]),
        ({"jammers": {"active_from_fraction": [0.0, 1.0]}},
         ["jammers.active_from_fraction: the upper end must be below 1"]),
        ({"channel": {"jamming": "loud"}},
         ["channel.jamming: Input should be 'gated' or 'physical'"]),
        ({"targets": {"edge_margin_m": 500.0}}, ["targets.edge_margin_m: must be below half"]),
        ({"base_station": {"position": [500.0, -1.0]}}, ["base_station.position: position"]),
        ({"targets": {"appear_fraction": float("nan")}},
         ["targets.appear_fraction:", "non-finite"]),
    ],
)
def test_every_problem_is_named_by_its_field_path(data, lines):
    with pytest.raises(WorldError) as info:
        parse_world({"schema": 1, **data}, source="w.toml")
    message = str(info.value)
    assert message.startswith("invalid world w.toml:")
    for line in lines:
        assert line in message, message
    assert isinstance(info.value, ValueError)


@pytest.mark.parametrize(
    "raw, line",
    [("schema = 2\n", "schema: unsupported version 2"), ("", "schema: missing"),
     ("schema = \n", "<file>: invalid TOML"), ("schema = true\n", "schema: unsupported version")],
)
def test_bad_world_files_are_refused(tmp_path, raw, line):
    path = tmp_path / "w.toml"
    path.write_text(raw)
    with pytest.raises(WorldError, match=line.replace("(", r"\(")):
        load_world(path)
    with pytest.raises(WorldError, match="unknown extension"):
        load_world(tmp_path / "w.yaml")
    with pytest.raises(WorldError, match="no such file"):
        load_world(tmp_path / "missing.toml")


# ---------------------------------------------------------------- missions


@pytest.mark.parametrize("n, j, seed", [(10, 3, 0), (5, 2, 7), (20, 5, 123), (1, 1, 5), (3, 0, 9)])
def test_the_paper_world_draws_the_scenarios_of_before_worlds(n, j, seed):
    # random_scenario delegates to the world; its options describe the paper's
    # world; the shipped file is that world
    expected = random_scenario(n, j, seed).to_dict()
    assert scenario_from_world(PAPER_WORLD, n, j, seed).to_dict() == expected
    assert random_scenario(n, j, seed, world=load_world(REPO / "worlds" / "paper.toml")).to_dict() \
        == expected
    # options describe a world too: a smaller area moves the CBS to its lower edge's middle
    small = random_scenario(n, j, seed, area_m=(800.0, 600.0), power_choices_w=(0.3,))
    assert small.base_station.position == (400.0, 0.0)
    assert {jm.power_w for jm in small.jammers} <= {0.3}


def test_the_default_options_describe_the_paper_world():
    from gdbn.datasets.scenario import BaseStationConfig, UavConfig
    from gdbn.datasets.world import JammerPrior, TargetPrior

    built = World(
        area_m=(1000.0, 1000.0), uav=UavConfig(altitude_m=200.0),
        base_station=BaseStationConfig(position=(500.0, 0.0), power_w=1.0),
        targets=TargetPrior(edge_margin_m=50.0, min_separation_m=40.0),
        jammers=JammerPrior(power_w=[0.2, 0.5, 1.0], radius_m=[50.0], jitter_m=30.0),
    )
    assert built == PAPER_WORLD
    # ints and lists are the same options as the defaults' floats and tuples
    assert random_scenario(4, 2, 1, area_m=[1000, 1000], radius_choices_m=[50]).to_dict() == \
        scenario_from_world(built, 4, 2, 1).to_dict()


def test_a_world_and_the_options_are_exclusive():
    with pytest.raises(ValueError, match=r"random_scenario: give either world or the options"):
        random_scenario(3, 1, 0, world=PAPER_WORLD, jitter_m=5.0)
    with pytest.raises(ValueError, match="n_regions"):
        scenario_from_world(PAPER_WORLD, 0, 1, 0)
    with pytest.raises(ValueError, match="sample_jammers: give either prior"):
        sample_jammers(random_scenario(3, 0, 0), 1, np.random.default_rng(0),
                       prior=PAPER_WORLD.jammers, radius_choices_m=(10.0,))


def test_the_dynamics_come_from_their_own_stream():
    still = world(jammers={"count": 3})
    moving = world(
        targets={"appear_fraction": 0.3},
        jammers={"speed_mps": [1.0, 2.0], "active_from_fraction": [0.2, 0.5]},
    )
    for seed in range(5):
        a, b = scenario_from_world(still, 10, 3, seed), scenario_from_world(moving, 10, 3, seed)
        # the same layout: the dynamics never touch the placement stream
        assert [t.position for t in a.targets] == [t.position for t in b.targets]
        assert [(j.position, j.power_w) for j in a.jammers] == \
            [(j.position, j.power_w) for j in b.jammers]
        pts = np.array([b.start] + [t.position for t in b.targets])
        n = nominal_tour_steps(pts, solve_tour(distance_matrix(pts)), b.uav.step_m)
        for j in b.jammers:
            assert 1.0 - 1e-12 <= float(np.hypot(*j.velocity_mps)) <= 2.0 + 1e-12
            assert int(0.2 * n) <= j.active_from_step <= int(0.5 * n)
        late = [t.appear_step for t in b.targets if t.appear_step > 0]
        assert len(late) == 3 and all(1 <= s < n for s in late)  # round(0.3 * 10)
        assert sum(t.appear_step == 0 for t in b.targets) == 7
    # at least one target is live at step 0, whatever the fraction
    every = world(targets={"appear_fraction": 1.0})
    assert sum(t.appear_step == 0 for t in scenario_from_world(every, 4, 0, 1).targets) == 1


def test_uniform_placement_keeps_the_feasibility_redraws():
    w = world(jammers={"placement": "uniform", "count": 5, "radius_m": [40.0]})
    on_tour = scenario_from_world(w.with_counts(jammers=0), 8, 0, 3)
    for seed in range(5):
        s = scenario_from_world(w, 8, 5, seed)
        pts = np.array([s.start] + [t.position for t in s.targets])
        for k, j in enumerate(s.jammers):
            assert np.min(np.linalg.norm(pts - j.position, axis=1)) > 40.0 + 10.0
            for o in s.jammers[:k]:
                assert np.linalg.norm(np.subtract(j.position, o.position)) > 90.0
    assert on_tour.jammers == []


def test_sample_jammers_takes_a_world_prior():
    s = random_scenario(8, 0, 4)
    prior = world(jammers={"count": 2, "power_w": [0.3, 0.8], "radius_m": [30.0, 70.0],
                           "speed_mps": [0.5, 0.5]}).jammers
    draws = [sample_jammers(s, None, np.random.default_rng(k), prior=prior) for k in range(10)]
    types = {(j.power_w, j.radius_m) for d in draws for j in d.jammers}
    assert types <= {(p, r) for p in (0.3, 0.8) for r in (30.0, 70.0)} and len(types) >= 3
    assert all(abs(np.hypot(*j.velocity_mps) - 0.5) < 1e-12 for d in draws for j in d.jammers)
    assert all(len(d.jammers) <= 2 for d in draws)
    # the default prior is the paper's, as before
    assert sample_jammers(s, 4, np.random.default_rng(3)).jammers == \
        sample_jammers(s, 4, np.random.default_rng(3), prior=PAPER_WORLD.jammers).jammers


# ---------------------------------------------------------------- the physical world


def _share_below_floor(scenario) -> float:
    """Share of a 101 x 101 grid over the area where the true SINR is below Gamma_min (step 0)."""
    xs = torch.linspace(0.0, scenario.area_m[0], 101, dtype=torch.float64)
    ys = torch.linspace(0.0, scenario.area_m[1], 101, dtype=torch.float64)
    grid = torch.stack(torch.meshgrid(xs, ys, indexing="xy"), -1).reshape(-1, 1, 2)
    sinr = Channel(scenario).evaluate(grid).sinr_db[:, 0]
    return float((sinr < scenario.channel.sinr_min_db).double().mean())


def test_the_paper_powers_under_physical_jamming_fail_the_floor_almost_everywhere():
    # why worlds/physical.toml exists: the paper's jammers, summed, drown the CBS
    w = world(channel={"jamming": "physical"})
    assert _share_below_floor(scenario_from_world(w, 10, 3, 0)) > 0.9


def test_the_physical_world_fails_the_floor_only_around_its_jammers():
    w = load_world(PHYSICAL)
    assert w.channel.jamming == "physical"
    s = scenario_from_world(w, None, None, 0)
    share = _share_below_floor(s)
    # measured 0.11 for this seed; the bounds are the world's design claim (a real
    # problem, yet most of the area flyable), not a tolerance on that figure
    assert 0.02 <= share <= 0.40, share
    # the failing points lie near the jammers: none is farther than 300 m from one
    xs = torch.linspace(0.0, 1000.0, 101, dtype=torch.float64)
    grid = torch.stack(torch.meshgrid(xs, xs, indexing="xy"), -1).reshape(-1, 2)
    failing = Channel(s).evaluate(grid[:, None, :]).sinr_db[:, 0] < s.channel.sinr_min_db
    jammers = torch.tensor([j.position for j in s.jammers], dtype=torch.float64)
    assert torch.cdist(grid[failing], jammers).min(1).values.max() < 300.0


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_the_physical_worlds_h1_demonstrations_are_feasible(seed):
    s = scenario_from_world(load_world(PHYSICAL), None, None, seed)
    assert s.jammers  # every one of these missions is jammed
    demos = {int(d.hypothesis): d for d in expert_demonstrations(s)}
    assert demos[1].feasible
    assert np.all(demos[1].sinr_db >= s.channel.sinr_min_db)


# ---------------------------------------------------------------- mismatch


def test_a_model_without_a_world_was_trained_in_the_papers():
    assert trained_world(None) == PAPER_WORLD
    assert world_differences(None, random_scenario(5, 3, 0)) == []
    assert world_differences(PAPER_WORLD.to_dict(), PAPER_WORLD) == []


def test_world_differences_name_every_channel_key_and_the_jammer_model():
    s = random_scenario(5, 3, 0).to_dict()
    s["channel"].update(jamming="physical", sinr_min_db=12.0)
    s["channel"]["los"] = {"model": "elevation"}
    s["jammers"][0]["velocity_mps"] = [3.0, 4.0]
    diffs = world_differences(None, parse_scenario(s))
    got = {field: (old, new) for field, old, new in diffs}
    assert got["channel.jamming"] == ("gated", "physical")
    assert got["channel.sinr_min_db"] == (10.0, 12.0)
    assert got["channel.los.model"] == ("fixed", "elevation")
    assert got["channel.los.p_los"] == (0.9, None)
    assert got["channel.los.a"] == (None, 9.61)
    assert got["jammers.speed_mps"] == ([0.0, 0.0], [0.0, 5.0])
    assert "jammers.radius_m" not in got and "jammers.power_w" not in got
    # jammer types outside the trained prior; a world compared field by field
    trained = world(jammers={"power_w": [0.3, 0.8], "radius_m": [30.0, 70.0]})
    got = {f: (o, n) for f, o, n in world_differences(trained.to_dict(), random_scenario(5, 3, 0))}
    assert got["jammers.radius_m"] == ([30.0, 70.0], [50.0])
    assert got["jammers.power_w"][0] == [0.3, 0.8]
    assert {f for f, _, _ in world_differences(trained, PAPER_WORLD)} == \
        {"jammers.radius_m", "jammers.power_w"}
    # a jammer switched on within the trained range is no mismatch; later is
    late = world(jammers={"active_from_fraction": [0.2, 0.4]})
    inside = scenario_from_world(late, 5, 3, 0)
    assert world_differences(late, inside) == []
    fields = [f for f, _, _ in world_differences(None, inside)]
    assert fields == ["jammers.active_from_fraction"]
    assert json.dumps(world_differences(None, inside))  # plain values, for run records
