import json

import pytest
from typer.testing import CliRunner

from gdbn.cli import app

runner = CliRunner()


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


def test_scenario_random_then_check(tmp_path):
    out = tmp_path / "s.json"
    r = invoke("scenario", "random", "--regions", 7, "--jammers", 2, "--seed", 5, "--out", out)
    assert r.exit_code == 0, r.output
    data = json.loads(out.read_text())
    assert data["schema"] == 1 and len(data["targets"]) == 7 and len(data["jammers"]) == 2
    r = invoke("scenario", "check", out)
    assert r.exit_code == 0 and "valid scenario" in r.output
    toml = tmp_path / "s.toml"
    assert invoke("scenario", "random", "--seed", 5, "--out", toml).exit_code == 0
    assert invoke("scenario", "check", toml).exit_code == 0


def test_check_lists_every_problem(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({
        "schema": 1,
        "targets": [{"position": [5000, 1]}],
        "jammers": [{"position": [1, 1], "power_w": 0}, {"position": [1, 1], "power_w": 1, "x": 1}],
    }))
    r = invoke("scenario", "check", bad)
    assert r.exit_code == 2
    text = r.output
    assert "jammers[0].power_w" in text and "jammers[1].x: unknown key" in text
    assert "Traceback" not in text


@pytest.mark.parametrize(
    "args, field",
    [
        (("scenario", "random", "--regions", 0), "n_regions"),
        (("scenario", "random", "--jammers", -1), "n_jammers"),
        (("scenario", "random", "--out", "x.yaml"), "--out"),
        (("scenario", "random", "--regions", "ten"), "--regions"),
        (("scenario", "check", "/nonexistent/file.json"), "no such file"),
        (("generate", "--missions", 0, "--out", "d"), "--missions"),
        (("generate", "--missions", 2, "--out", "d", "--workers", 0), "--workers"),
        (("generate", "--missions", 2, "--out", "d", "--workers", 2, "--scheduler", "x"),
         "--scheduler"),
    ],
)
def test_bad_arguments_exit_2_naming_the_field(args, field, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    r = invoke(*args)
    assert r.exit_code == 2, r.output
    assert field in r.output
    assert "Traceback" not in r.output
    assert not (tmp_path / "x.yaml").exists() and not (tmp_path / "d").exists()
