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


def test_tune_agent_quick(capsys):
    mod = importlib.import_module("benchmarks.tune_agent")
    rows = mod.main(["--quick"])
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
