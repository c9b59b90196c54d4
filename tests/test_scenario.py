import json
import subprocess
import sys

import pytest

from gdbn.datasets.generator import random_scenario
from gdbn.datasets.scenario import (
    Scenario,
    ScenarioError,
    load_scenario,
    parse_scenario,
    save_scenario,
)

MINIMAL = {"schema": 1, "targets": [{"position": [100.0, 200.0]}]}


def test_minimal_scenario_gets_documented_defaults():
    s = parse_scenario(MINIMAL)
    assert s.area_m == (1000.0, 1000.0)
    assert s.uav.altitude_m == 200.0 and s.uav.speed_mps == 10.0 and s.uav.step_m == 1.0
    assert s.start == (500.0, 0.0) == s.base_station.position
    assert s.base_station.power_w == 1.0
    assert s.channel.los.model == "fixed" and s.channel.los.p_los == 0.9
    assert s.channel.noise_power_dbm == -60.0 and s.channel.sinr_min_db == 10.0
    assert s.channel.sinr_noise_db == 1.0 and s.channel.jamming == "gated"
    assert s.objective.lambda_interference == 1e6
    assert s.jammers == [] and s.targets[0].vanish_step is None


def _problems(data):
    with pytest.raises(ScenarioError) as info:
        parse_scenario(data)
    return info.value.problems


@pytest.mark.parametrize(
    "patch, expected",
    [
        ({"bogus": 1}, "bogus: unknown key"),
        ({"jammers": [{"position": [1.0, 1.0], "power_w": -1.0}]}, "jammers[0].power_w"),
        ({"jammers": [{"position": [1.0, 1.0]}]}, "jammers[0].power_w: missing"),
        ({"targets": []}, "targets: at least one target"),
        ({"targets": [{"position": [2000.0, 1.0]}]}, "targets[0].position: position [2000.0, 1.0]"),
        ({"uav": {"speed_mps": "fast"}}, "uav.speed_mps"),
        ({"uav": {"altitude_m": float("nan")}}, "uav.altitude_m: Input should be a finite number"),
        ({"channel": {"los": {"model": "magic"}}}, "channel.los"),
        ({"channel": {"jamming": "always"}}, "channel.jamming"),
        ({"seed": True}, "seed"),
        ({"schema": 2}, "schema: unsupported version 2"),
    ],
)
def test_bad_fields_are_named(patch, expected):
    data = {**MINIMAL, **patch}
    problems = _problems(data)
    assert any(expected in p for p in problems), problems


def test_every_problem_is_listed_with_its_value():
    data = {
        "schema": 1,
        "targets": [{"position": [1.0, 1.0]}],
        "jammers": [
            {"position": [1.0, 1.0], "power_w": 1.0},
            {"position": [1.0, 1.0], "power_w": 1.0},
            {"position": [1.0, 1.0], "power_w": -3.5, "radius_m": 0},
        ],
    }
    problems = _problems(data)
    assert any(p.startswith("jammers[2].power_w") and "-3.5" in p for p in problems)
    assert any(p.startswith("jammers[2].radius_m") for p in problems)


def test_elevation_los_accepts_the_papers_numbers():
    s = parse_scenario({**MINIMAL, "channel": {"los": {"model": "elevation", "a": 150, "b": 15}}})
    assert s.channel.los.a == 150.0


def test_json_and_toml_round_trip(tmp_path):
    s = random_scenario(6, 2, seed=3)
    for suffix in (".json", ".toml"):
        path = save_scenario(s, tmp_path / f"s{suffix}")
        assert load_scenario(path) == s


def test_file_errors(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_bytes(b"\xff\xfe{")
    with pytest.raises(ScenarioError, match="not valid UTF-8"):
        load_scenario(bad)
    bad.write_text('{"schema": 1, "targets": [{"position": [NaN, 1]}]}')
    with pytest.raises(ScenarioError, match="non-finite"):
        load_scenario(bad)
    bad.write_text("[" * 100000)
    with pytest.raises(ScenarioError, match="nesting too deep|invalid JSON"):
        load_scenario(bad)
    with pytest.raises(ScenarioError, match="no such file"):
        load_scenario(tmp_path / "missing.json")
    with pytest.raises(ScenarioError, match="expected .json or .toml"):
        load_scenario(tmp_path / "s.yaml")
    toml = tmp_path / "bad.toml"
    toml.write_text("schema = 1\ntargets = [ { position = [1.0, 1.0] } ]\nextra = 3\n")
    with pytest.raises(ScenarioError, match="extra: unknown key"):
        load_scenario(toml)


def test_huge_lists_are_refused_quickly(monkeypatch):
    # Refused before element-wise validation: the schema is never asked to
    # validate the 200 000 entries (checked structurally, not by wall clock).
    from gdbn.datasets.scenario import Scenario

    def no_validation(*args, **kwargs):
        raise AssertionError("the huge list reached element-wise validation")

    monkeypatch.setattr(Scenario, "model_validate", no_validation)
    data = {"schema": 1, "targets": [{"position": [1.0, 1.0]}] * 200_000}
    with pytest.raises(ScenarioError, match="at most 1000"):
        parse_scenario(data)


def test_scenario_is_immutable():
    s = parse_scenario(MINIMAL)
    with pytest.raises(Exception):
        s.seed = 3  # type: ignore[misc]
    assert isinstance(s, Scenario)


def test_random_scenario_reproduces_the_papers_setup():
    s = random_scenario(10, 4, seed=11)
    assert s == random_scenario(10, 4, seed=11)
    assert s != random_scenario(10, 4, seed=12)
    assert len(s.targets) == 10 and len(s.jammers) == 4
    assert s.area_m == (1000.0, 1000.0) and s.uav.altitude_m == 200.0
    assert s.base_station.power_w == 1.0
    assert all(j.radius_m == 50.0 for j in s.jammers)
    with pytest.raises(ValueError, match="n_regions"):
        random_scenario(0, 1, seed=1)


def test_random_jammers_sit_near_the_nominal_tour():
    # the generator drops each jammer on an H0 leg and jitters it by <= 30 m
    import numpy as np

    from gdbn.datasets.tour import distance_matrix, solve_tour

    for seed in range(10):
        s = random_scenario(10, 3, seed=seed)
        pts = np.array([s.start] + [t.position for t in s.targets])
        tour = solve_tour(distance_matrix(pts))
        segs = [(pts[a], pts[b]) for a, b in zip(tour, np.roll(tour, -1))]
        for j in s.jammers:
            c = np.array(j.position)
            d = min(_point_segment_distance(c, a, b) for a, b in segs)
            assert d <= 30.0 + 1e-9


def test_sample_jammers_draws_from_the_generators_prior():
    # sample_jammers is the generator's jammer placement on any mission: on
    # the jammer-free tour's legs within 30 m, clear of the regions, seeded,
    # and blind to the mission's own jammers.
    import numpy as np

    from gdbn.datasets.generator import sample_jammers
    from gdbn.datasets.tour import distance_matrix, solve_tour

    s = random_scenario(10, 2, seed=21)
    pts = np.array([s.start] + [t.position for t in s.targets])
    tour = solve_tour(distance_matrix(pts))
    segs = [(pts[a], pts[b]) for a, b in zip(tour, np.roll(tour, -1))]
    draws = [sample_jammers(s, 4, np.random.default_rng(k)) for k in range(10)]
    for d in draws:
        assert len(d.jammers) == 4 and d.targets == s.targets and d.seed == s.seed
        for j in d.jammers:
            c = np.array(j.position)
            assert min(_point_segment_distance(c, a, b) for a, b in segs) <= 30.0 + 1e-9
            assert np.min(np.linalg.norm(pts - c, axis=1)) > j.radius_m + 10.0
            assert j.power_w in (0.2, 0.5, 1.0)
    assert len({tuple(d.jammers[0].position) for d in draws}) == 10
    free = s.model_copy(update={"jammers": []})
    assert sample_jammers(free, 4, np.random.default_rng(3)).jammers == draws[3].jammers
    with pytest.raises(ValueError, match="n_jammers"):
        sample_jammers(s, -1, np.random.default_rng(0))


def _point_segment_distance(p, a, b):
    import numpy as np

    ab = b - a
    u = np.clip(np.dot(p - a, ab) / np.dot(ab, ab), 0, 1)
    return float(np.linalg.norm(p - (a + u * ab)))


def test_validation_does_not_import_torch(tmp_path):
    # What makes a rejection fast is what it does not load: torch, pyro and
    # pyarrow (about 2 s); checked by module, not by a wall-clock limit that a
    # loaded machine would miss.
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"schema": 1, "targets": [], "jammers": [{"power_w": -1}]}))
    code = (
        "import sys\n"
        "from typer.testing import CliRunner\n"
        "from gdbn.cli import app\n"
        f"r = CliRunner().invoke(app, ['scenario', 'check', {str(bad)!r}])\n"
        "print(r.exit_code, *(m in sys.modules for m in ('torch', 'pyro', 'pyarrow')))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    exit_code, *heavy = out.stdout.split()
    assert exit_code == "2"
    assert heavy == ["False", "False", "False"]
