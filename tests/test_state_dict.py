"""The one state-dict convention (gdbn.state) and the GDBN mixin."""

import json

import numpy as np
import pytest
import torch

import gdbn
from gdbn.base import GDBN, generalized_state
from gdbn.state import (
    SCHEMA,
    StateDictMixin,
    check_config,
    estimator_params,
    from_json,
    make_config,
    prefixed,
    to_json,
    unprefixed,
)
from gdbn.transitions import TransitionTable


def test_every_gdbn_carries_the_convention():
    # First among the bases, so a variant's state_dict is the convention's.
    assert GDBN.__mro__[1] is StateDictMixin


class LevelGDBN(GDBN):
    """A sensor at one of three levels; letters learned by the GNG."""

    def letter_features(self, sequence):
        return generalized_state(sequence)


class KnownLetterGDBN(GDBN):
    """Letters given to fit: no vocabulary learner (vocabulary_ is None)."""

    def letter_features(self, sequence):
        return torch.as_tensor(sequence, dtype=torch.float64).reshape(-1, 1)


def level_sequences(n, T=80, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        level, x = rng.integers(3), []
        for _ in range(T):
            if rng.random() < 0.05:
                level = (level + rng.integers(1, 3)) % 3
            x.append(3.0 * level + 0.1 * rng.normal())
        out.append(np.array(x))
    return out


FITTED = (
    "letter_means_",
    "letter_covs_",
    "letter_counts_",
    "drift_",
    "transition_matrix_",
    "process_cov_",
    "observation_matrix_",
    "observation_cov_",
    "initial_cov_",
)


@pytest.mark.parametrize("durations", [False, True])
def test_gdbn_round_trip_reproduces_outputs(durations):
    gdbn.enable_validation(True)
    try:
        model = LevelGDBN(max_letters=5, durations=durations, random_state=0)
        model.fit(level_sequences(6))
        arrays, config = model.state_dict()
        text = json.dumps(config, allow_nan=False)  # strict JSON
        again = LevelGDBN.from_state_dict(arrays, json.loads(text))
    finally:
        gdbn.enable_validation(False)
    assert config["kind"] == "LevelGDBN" and config["schema"] == SCHEMA
    assert set(config["parts"]) == {"table", "vocabulary"}
    assert config["parts"]["vocabulary"]["kind"] == "GrowingNeuralGas"
    assert any(k.startswith("table.") for k in arrays)
    assert any(k.startswith("vocabulary.") for k in arrays)
    for name in FITTED:
        assert torch.equal(getattr(again, name), getattr(model, name)), name
    assert (again.n_letters_, again.n_features_) == (model.n_letters_, model.n_features_)
    assert torch.equal(again.table_.probs_, model.table_.probs_)
    test = level_sequences(1, T=60, seed=5)[0]
    assert torch.equal(again.encode(test), model.encode(test))
    a = again.abnormality(test, n_particles=64, seed=3)
    b = model.abnormality(test, n_particles=64, seed=3)
    assert torch.equal(a, b)
    ga, gb = again.generate(20, seed=1), model.generate(20, seed=1)
    assert ga.keys() == gb.keys() and all(torch.equal(ga[k], gb[k]) for k in ga)


def test_gdbn_without_vocabulary():
    seqs = [np.array([0.0, 0.1, 2.0, 2.1, 2.0, 0.0]), np.array([2.0, 2.0, 0.1, 0.0])]
    letters = [np.array([0, 0, 1, 1, 1, 0]), np.array([1, 1, 0, 0])]
    model = KnownLetterGDBN(concentration=0.5).fit(seqs, letters)
    arrays, config = model.state_dict()
    assert config["parts"]["vocabulary"] is None
    assert not any(k.startswith("vocabulary.") for k in arrays)
    again = KnownLetterGDBN.from_state_dict(arrays, config)
    assert again.vocabulary_ is None
    assert torch.equal(again.letter_means_, model.letter_means_)
    assert estimator_params(again) == estimator_params(model)
    assert estimator_params(again)["concentration"] == 0.5


def test_gdbn_from_state_dict_checks_kind_and_parts():
    model = KnownLetterGDBN().fit([np.array([0.0, 1.0, 0.0])], [np.array([0, 1, 0])])
    arrays, config = model.state_dict()
    with pytest.raises(
        ValueError, match=r"config\['kind'\] must be 'LevelGDBN'.*'KnownLetterGDBN'"
    ):
        LevelGDBN.from_state_dict(arrays, config)
    with pytest.raises(ValueError, match=r"missing \['drift'\]"):
        KnownLetterGDBN.from_state_dict({k: v for k, v in arrays.items() if k != "drift"}, config)
    no_parts = {k: v for k, v in config.items() if k != "parts"}
    with pytest.raises(ValueError, match="parts"):
        KnownLetterGDBN.from_state_dict(arrays, no_parts)
    with pytest.raises(gdbn.NotFittedError):
        KnownLetterGDBN().state_dict()


def test_json_helpers():
    value = {"a": np.float64(1.5), "b": np.arange(3), "c": (torch.float32, None, True)}
    encoded = to_json(value, "value")
    assert json.loads(json.dumps(encoded, allow_nan=False)) == encoded
    assert from_json(encoded) == {"a": 1.5, "b": [0, 1, 2], "c": [torch.float32, None, True]}
    with pytest.raises(ValueError, match=r"x\[1\] must be finite.*got inf"):
        to_json([1.0, float("inf")], "x")
    with pytest.raises(TypeError, match="rng must be None, a number.*got Generator"):
        to_json(np.random.default_rng(0), "rng")
    with pytest.raises(ValueError, match="unknown torch dtype"):
        from_json({"torch.dtype": "no_such_dtype"})


def test_check_config_names_field_expected_and_given():
    table = TransitionTable(n_letters=2).fit([[0, 1]])
    config = make_config(table, {"n_letters": 2})
    assert check_config(config, "TransitionTable")["n_letters"] == 2
    with pytest.raises(TypeError, match="config must be the dict"):
        check_config([], "TransitionTable")
    with pytest.raises(ValueError, match=r"config\['kind'\] must be 'X'.*got 'TransitionTable'"):
        check_config(config, "X")
    with pytest.raises(ValueError, match=r"config\['schema'\] must be 1.*got '<missing>'"):
        check_config({k: v for k, v in config.items() if k != "schema"}, "TransitionTable")
    with pytest.raises(ValueError, match=r"config\['schema'\] must be 1.*got True"):
        check_config({**config, "schema": True}, "TransitionTable")
    with pytest.raises(ValueError, match=r"config\['params'\] must be a dict"):
        check_config({**config, "params": None}, "TransitionTable")
    arrays = {"a": 1, "b": 2}
    assert unprefixed(prefixed(arrays, "p"), "p") == arrays
