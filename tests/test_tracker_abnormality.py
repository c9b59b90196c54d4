"""The default abnormality detects regime changes of a 2-D tracker.

A target cruises and turns left or right (regimes switch every ~20 steps);
the GDBN learns the nominal regimes from positions alone. Three anomalies
leave them: turns three times faster, doubled speed, and a zig-zag (left and
right turns every 4 steps at three times the turn rate). The default
``abnormality()`` must rise by at least 2x over each anomalous segment.
"""

import numpy as np
import pytest
import torch

from gdbn.base import GDBN, generalized_state

SEGMENT = (150, 250)


class Tracker(GDBN):
    """Generalized state ``[x, y, dx, dy]`` of a 2-D track."""

    def letter_features(self, sequence):
        return generalized_state(sequence)


def track(T, rng, anomaly=None, speed=1.0, turn_rate=0.08, noise=0.01):
    heading, regime, position, out = rng.uniform(0, 2 * np.pi), 0, np.zeros(2), []
    for t in range(T):
        if rng.random() < 0.05:
            regime = rng.integers(3)  # cruise, left, right
        omega, v = (0.0, turn_rate, -turn_rate)[regime], speed
        if anomaly is not None and SEGMENT[0] <= t < SEGMENT[1]:
            if anomaly == "faster_turns":
                omega = 3 * omega
            elif anomaly == "double_speed":
                v = 2 * speed
            else:  # zig-zag
                omega = 3 * turn_rate * (1 if (t // 4) % 2 else -1)
        heading += omega
        position = position + v * np.array([np.cos(heading), np.sin(heading)])
        out.append(position + noise * rng.normal(size=2))
    return np.array(out)


@pytest.fixture(scope="module")
def tracker():
    rng = np.random.default_rng(0)
    return Tracker(max_letters=12).fit([track(300, rng) for _ in range(20)])


def ratio(model, anomaly, seed):
    score = model.abnormality(track(400, np.random.default_rng(seed), anomaly), n_particles=500)
    start, stop = SEGMENT
    nominal = torch.cat([score[20:start], score[stop + 10 :]]).mean()
    return float(score[start + 5 : stop].mean() / nominal)  # 5 steps to react


@pytest.mark.statistical
@pytest.mark.parametrize("anomaly", ["faster_turns", "double_speed", "zigzag"])
def test_default_abnormality_rises_on_regime_changes(tracker, anomaly):
    # Seeded: training data seed 0, test tracks seeds 0-5, filter seed 0.
    # Measured ratios (anomalous segment mean / nominal mean) over those
    # tracks: faster turns 2.9-10.1 (lowest where the segment is mostly
    # cruise, which a faster turn rate leaves unchanged), doubled speed
    # 6.8-13.1, zig-zag 5.1-7.4; the bound 2 is 1.4, 3.4 and 2.5 times below
    # the lowest. The paper's KL abnormality (the default before issue 11)
    # gave 0.71-1.83, 1.5-3.25 and 0.88-1.52 on the same tracks.
    for seed in range(6):
        assert ratio(tracker, anomaly, seed) >= 2.0, seed
