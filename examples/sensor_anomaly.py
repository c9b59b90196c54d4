"""A GDBN variant for a 1-D sensor: learn the nominal regime, flag an anomaly.

The sensor oscillates smoothly in its nominal regime; in the anomaly regime it
oscillates three times faster, at half the amplitude, around an offset. The
variant only says what the generalized state of a reading is, ``[x, dx]``; the
base class learns the letters (growing neural gas), their transition table and
dynamics, and filters a new run with the Markov jump particle filter, whose
KL abnormality rises where the run leaves the nominal regime. A threshold set
on a held-out nominal run turns the (windowed) abnormality into detections.

Run it with ``python examples/sensor_anomaly.py``.
"""

from __future__ import annotations

import numpy as np
import torch

from gdbn.base import GDBN, generalized_state

PERIOD = 50  # samples per nominal oscillation
WINDOW = 10  # steps averaged before thresholding


class SensorGDBN(GDBN):
    """Letters over the generalized state ``[x, dx]`` of a scalar sensor."""

    def letter_features(self, sequence):
        return generalized_state(sequence)


def nominal_signal(n_steps, rng, noise=0.03):
    t = np.arange(n_steps)
    phase = rng.uniform(0.0, 2.0 * np.pi)
    return np.sin(2.0 * np.pi * t / PERIOD + phase) + noise * rng.normal(size=n_steps)


def anomalous_run(n_steps, start, stop, rng, noise=0.03):
    x = nominal_signal(n_steps, rng, noise)
    t = np.arange(stop - start)
    x[start:stop] = 0.5 + 0.5 * np.sin(6.0 * np.pi * t / PERIOD) + noise * rng.normal(size=len(t))
    return x


def windowed(score):
    # Mean over the last WINDOW steps (NaN-free here: no dropouts in this demo).
    return torch.nn.functional.avg_pool1d(score[None, None], WINDOW, 1)[0, 0]


def main(seed=0, n_train=20, n_steps=400, anomaly=(200, 300), n_particles=500, verbose=True):
    rng = np.random.default_rng(seed)
    model = SensorGDBN(max_letters=12, random_state=seed)
    model.fit([nominal_signal(200, rng) for _ in range(n_train)])
    # The paper's discrete KL abnormality (the default, "observation", asks
    # another question; see GDBN.abnormality).
    held_out = model.abnormality(
        nominal_signal(n_steps, rng), kind="kl", n_particles=n_particles, seed=seed
    )
    threshold = float(windowed(held_out[WINDOW:]).max())

    score = model.abnormality(
        anomalous_run(n_steps, *anomaly, rng), kind="kl", n_particles=n_particles, seed=seed
    )
    start, stop = anomaly
    inside = score[start + 5 : stop]  # a few steps for the filter to react
    outside = torch.cat([score[5:start], score[stop + 10 :]])
    smooth = windowed(score)  # smooth[i] averages score[i : i + WINDOW]
    alarms_in = smooth[start : stop - WINDOW + 1] > threshold
    alarms_out = torch.cat([smooth[WINDOW : start - WINDOW + 1], smooth[stop + 10 :]]) > threshold
    result = {
        "n_letters": model.n_letters_,
        "nominal": float(outside.mean()),
        "anomaly": float(inside.mean()),
        "ratio": float(inside.mean() / outside.mean()),
        "threshold": threshold,
        "detection_rate": float(alarms_in.double().mean()),
        "false_alarm_rate": float(alarms_out.double().mean()),
        "score": score,
    }
    if verbose:
        print(f"letters learned: {result['n_letters']}")
        print(f"mean KL abnormality, nominal segments: {result['nominal']:.3f}")
        print(f"mean KL abnormality, anomaly segment:  {result['anomaly']:.3f}")
        print(f"threshold from a held-out nominal run ({WINDOW}-step mean): {threshold:.3f}")
        print(
            f"windows above it: {result['detection_rate']:.0%} in the anomaly, "
            f"{result['false_alarm_rate']:.0%} outside"
        )
    return result


if __name__ == "__main__":
    main()
