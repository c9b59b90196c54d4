import importlib.util
from pathlib import Path

import numpy as np
import pytest
import torch

from gdbn.testing import GDBNCheckError, check_gdbn

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "sensor_anomaly.py"


@pytest.fixture(scope="module")
def example():
    spec = importlib.util.spec_from_file_location("sensor_anomaly", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_example_scores_the_anomaly(example, capsys):
    result = example.main(seed=0)
    out = capsys.readouterr().out
    assert "mean KL abnormality" in out and "windows above it" in out
    # Seeded run. The anomaly roughly doubles the mean abnormality (ratios
    # 1.5-2.0 over seeds 0-4 when this test was written, 1.9 for seed 0), and
    # the windowed score crosses the held-out nominal threshold in most of the
    # anomaly (65-100% over seeds 0-4) but rarely outside it (0-5%).
    assert result["ratio"] > 1.5
    assert result["detection_rate"] > 0.8
    assert result["false_alarm_rate"] < 0.1
    assert result["score"].shape == (400,)


@pytest.mark.statistical
@pytest.mark.parametrize("durations", [False, True])
def test_check_gdbn_passes_for_the_example(example, durations):
    # check_gdbn's goodness-of-fit test has level alpha = 1e-3: a correct
    # variant fails it for one seed in a thousand; the seed is fixed.
    rng = np.random.default_rng(0)
    sequences = [example.nominal_signal(150, rng) for _ in range(8)]
    report = check_gdbn(
        lambda: example.SensorGDBN(max_letters=8, durations=durations),
        sequences,
        n_steps=30,
        n_samples=150,
        n_particles=100,
    )
    assert "goodness_of_fit" in report["checks"] and report["p_value"] > 1e-3
    assert len(report["checks"]) == 12


def test_check_gdbn_catches_a_broken_variant(example):
    class Unfaithful(example.SensorGDBN):
        """Samples letters uniformly instead of from the fitted table."""

        def transition(self, state, t):
            import pyro
            import pyro.distributions as dist

            uniform = torch.full((self.n_letters_,), 1.0 / self.n_letters_, dtype=torch.float64)
            state["letter"] = pyro.sample(f"letter_{t}", dist.Categorical(probs=uniform))
            state["x"] = pyro.sample(f"x_{t}", self.state_dist(state))

    rng = np.random.default_rng(1)
    sequences = [example.nominal_signal(150, rng) for _ in range(6)]
    with pytest.raises(GDBNCheckError, match=r"\[site_densities\] site 'letter_1'"):
        check_gdbn(Unfaithful(max_letters=6), sequences, n_steps=10, n_samples=20, n_particles=50)
