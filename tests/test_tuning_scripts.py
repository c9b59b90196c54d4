"""Each ``benchmarks/tune_*.py`` reruns its sweep (quick mode) and marks the current default."""

from __future__ import annotations

import importlib
import inspect

import pytest


def _check(rows, out, n_rows):
    assert len(rows) == n_rows
    marked = [r for r in rows if r["default"] == "*"]
    assert len(marked) == 1, "exactly one row is the current default"
    # the printed table holds the default's row
    lines = [ln for ln in out.splitlines() if ln.startswith("*")]
    assert len(lines) == 1
    return marked[0]


def test_tune_qlearning_quick(capsys):
    from gdbn.inference.qlearning import DEFAULT_HYPERPARAMS

    rows = importlib.import_module("benchmarks.tune_qlearning").main(["--quick"])
    default = _check(rows, capsys.readouterr().out, 2)
    assert default["params"] == {} and default["change"] == "none"
    assert 0.0 <= default["complete_rate"] <= 1.0
    assert DEFAULT_HYPERPARAMS["training"] == "prior"  # round 4 is the default's round


def test_tune_signal_quick(capsys):
    from gdbn.models.signal import SignalDictionary

    rows = importlib.import_module("benchmarks.tune_signal").main(["--quick"])
    default = _check(rows, capsys.readouterr().out, 3)
    p = inspect.signature(SignalDictionary.__init__).parameters
    assert default["persistence"] == p["persistence"].default
    assert default["false_alarm_per_km"] == p["false_alarm_per_km"].default
    assert sorted(r["persistence"] for r in rows) == [1, 2, 3]


@pytest.fixture(scope="module")
def world_dir(tmp_path_factory):
    # One small world model shared by the agent and localiser sweeps (their
    # quick mode would each train the same one).
    from gdbn.datasets.generate import generate_dataset
    from gdbn.models.world import WorldModel

    root = tmp_path_factory.mktemp("tune_world")
    generate_dataset(root / "data", missions=60, regions=10, jammers=3, seed=0, workers=2,
                     progress=False)
    WorldModel.fit(root / "data", random_state=0).save(root / "model")
    return str(root / "model")


def test_tune_agent_quick(capsys, world_dir):
    mod = importlib.import_module("benchmarks.tune_agent")
    rows = mod.main(["--quick", "--world", world_dir])
    default = _check(rows, capsys.readouterr().out, 2)
    assert default["override"] == {} and default["change"] == "none"
    assert 0.0 <= default["complete_rate"] <= 1.0


def test_tune_agent_alternatives_differ_from_the_defaults():
    mod = importlib.import_module("benchmarks.tune_agent")
    d = mod.defaults()
    for name, alts in mod.ALTERNATIVES.items():
        assert d[name] not in alts, f"{name}: an alternative equals the default"


def test_tune_agent_rejects_seeds_outside_its_range():
    mod = importlib.import_module("benchmarks.tune_agent")
    with pytest.raises(ValueError, match="--scenarios"):
        mod.main(["--scenarios", "0"])


def test_tune_localiser_quick(capsys, world_dir):
    mod = importlib.import_module("benchmarks.tune_localiser")
    rows = mod.main(["--quick", "--world", world_dir])
    default = _check(rows, capsys.readouterr().out, 2)
    assert default["override"] == {} and default["change"] == "none"
    assert default["missed"] <= default["encountered"]
    d = mod.defaults()
    for name, alts in mod.ALTERNATIVES.items():
        assert d[name] not in alts, f"{name}: an alternative equals the default"


def test_run_registers_every_tuning_script():
    from pathlib import Path

    from benchmarks.run import TUNING

    here = Path(__file__).resolve().parent.parent / "benchmarks"
    scripts = sorted(p.stem[len("tune_"):] for p in here.glob("tune_*.py"))
    assert sorted(TUNING) == [s for s in scripts if s != "table"]


def test_tune_localiser_alternatives_are_valid_options():
    # every row of the full sweep must build a localiser (quick mode flies two)
    from gdbn.datasets.generator import random_scenario
    from gdbn.inference.localisation import JammerLocaliser

    mod = importlib.import_module("benchmarks.tune_localiser")
    known = random_scenario(5, 1, 500_000).model_copy(update={"jammers": []})
    for override in mod.grid():
        JammerLocaliser(known, n_particles=64, seed=0, **override)


def test_tune_agent_alternatives_are_valid_settings():
    from gdbn.inference.agent import ActiveInferenceAgent

    mod = importlib.import_module("benchmarks.tune_agent")
    for override in mod.grid():
        agent = ActiveInferenceAgent(None, **override)
        assert all(getattr(agent, k) == v for k, v in override.items())
