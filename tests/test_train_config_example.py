"""examples/train.toml holds every dictionary's defaults: training with it changes nothing."""

import json
from pathlib import Path

from typer.testing import CliRunner

from gdbn.cli import app
from gdbn.datasets.generate import generate_dataset
from gdbn.models.training import dictionary_classes, read_training_config

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "train.toml"


def test_the_example_lists_every_set_default():
    config = read_training_config(EXAMPLE)
    for name, klass in dictionary_classes().items():
        defaults = klass().get_params(deep=False)
        for key, value in config[name].items():
            expected = defaults[key]
            assert value == (list(expected) if isinstance(expected, tuple) else expected), key
        left_out = {k for k, v in defaults.items() if v is None or isinstance(v, dict)}
        assert set(config[name]) | left_out | {"random_state"} == set(defaults), name


def test_training_with_the_example_gives_the_default_arrays(tmp_path):
    data = tmp_path / "data"
    generate_dataset(data, missions=30, regions=5, jammers=2, seed=3, workers=1, progress=False)
    runner = CliRunner()
    for out, extra in (("plain", []), ("config", ["--config", str(EXAMPLE)])):
        result = runner.invoke(app, ["train", "--data", str(data), "--out", str(tmp_path / out),
                                     "--workers", "1", "--no-progress", *extra])
        assert result.exit_code == 0, result.output
    plain = (tmp_path / "plain" / "arrays.safetensors").read_bytes()
    assert (tmp_path / "config" / "arrays.safetensors").read_bytes() == plain
    recorded = json.loads((tmp_path / "config" / "manifest.json").read_text())
    assert recorded["meta"]["training"]["options"]["signal"]["persistence"] == 2
