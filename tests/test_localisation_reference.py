"""The localiser without the arc move reproduces main's outputs.

The motion, switch-on and type-report options of issue 13 are opt-in: with
their defaults the localiser must draw the same random numbers and return the
same estimates as before they existed (the paper world's flights must not
change). Issue 14's arc and constraint moves (``arc_move_prob``,
``constraint_move_prob``, on by default) change the draws on purpose; with
both 0 every other draw is as before.
``tests/data/localiser_reference.json`` was recorded from main's code (commit
80c0e32) by running this file as a script (its ``physical`` case again after
issue 13's physical localiser, which starts trackers from the whole trace on
purpose)::

    .venv/bin/python tests/test_localisation_reference.py --record

Floats compare to 1e-9 relative: a change of draw moves them by far more,
while the last bits of a sum differ between CPUs (vectorised reductions in
another order; seen as 5e-17 relative on the weight entropy).
"""

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from gdbn.datasets.expert import resample_polyline
from gdbn.datasets.scenario import parse_scenario
from gdbn.inference.localisation import JammerLocaliser, simulate_sinr

REFERENCE = Path(__file__).parent / "data" / "localiser_reference.json"

# Keys of an estimate recorded from main (new keys may be added, these must not change).
KEYS = (
    "tracker", "position", "radius_m", "power_w", "position_mean", "position_cov",
    "radius_mean_m", "ess", "weight_entropy", "n_obs", "spawn_step", "log_evidence",
    "abnormality",
)

CASES = {
    # two crossing chords, radius and power unknown (four boundary crossings)
    "two_passes": dict(
        jammers=[{"position": [500.3, 520.6], "power_w": 0.5, "radius_m": 50.0}],
        path=[(380, 500), (640, 500), (640, 640), (520, 640), (520, 380)],
        kwargs=dict(radius_prior_m=[40.0, 50.0, 60.0], power_prior_w=[0.2, 0.5, 1.0]),
        seed=0,
    ),
    # default priors, two jammers, an L-turn through both
    "two_jammers": dict(
        jammers=[
            {"position": [420.7, 480.2], "power_w": 1.0, "radius_m": 50.0},
            {"position": [610.4, 530.9], "power_w": 0.2, "radius_m": 50.0},
        ],
        path=[(300, 470), (700, 470), (700, 600)],
        kwargs={},
        seed=3,
    ),
    # physical jamming: every tracker sees every observation
    "physical": dict(
        jammers=[{"position": [500.3, 520.6], "power_w": 0.5}],
        path=[(300, 300), (700, 300), (700, 700)],
        kwargs={},
        seed=6,
        channel={"jamming": "physical"},
    ),
    # a moving jammer that switches on mid-pass, flown by the default (static) localiser
    "moving_switching_truth": dict(
        jammers=[{"position": [500.3, 520.6], "power_w": 0.5, "radius_m": 50.0,
                  "velocity_mps": [1.5, -0.5], "active_from_step": 60}],
        path=[(380, 500), (640, 500), (640, 640), (520, 640), (520, 380)],
        kwargs={},
        seed=9,
    ),
}


def run_case(case: dict, n_particles: int = 300) -> dict:
    sc = parse_scenario(
        {
            "schema": 1,
            "targets": [{"position": [100.0, 100.0]}],
            "jammers": case["jammers"],
            "channel": case.get("channel", {}),
        }
    )
    xy = resample_polyline(np.asarray(case["path"], dtype=float), 1.0)
    z = simulate_sinr(sc, xy, np.random.default_rng(case["seed"]))
    kwargs = {"arc_move_prob": 0.0, "constraint_move_prob": 0.0, **case["kwargs"]}
    loc = JammerLocaliser(sc, n_particles, seed=case["seed"], **kwargs)
    n_events = 0
    for t in range(len(xy)):
        n_events += len(loc.observe(xy[t], z[t], t))
    n_events += len(loc.flush())
    ests = [{k: e[k] for k in KEYS} for e in loc.estimates()]
    posts = []
    for e in loc.estimates():
        particles, lw = loc.posterior(e["tracker"])
        posts.append(
            {
                "xy_sum": float(particles["jammer_xy"].sum()),
                "radius_sum": float(particles["radius_m"].sum()),
                "power_sum": float(particles["power_w"].sum()),
                "lw_sum": float(lw[torch.isfinite(lw)].sum()),
            }
        )
    return {
        "estimates": ests,
        "posteriors": posts,
        "n_events": n_events,
        "n_history": len(loc.history),
        "n_rescues": loc.n_rescues_,
        "n_regenerations": loc.n_regenerations_,
    }


def _assert_close(got, want, where: str) -> None:
    """``got == want`` for JSON data, floats to 1e-9 relative (1e-12 absolute)."""
    if isinstance(want, dict):
        assert isinstance(got, dict) and set(got) == set(want), where
        for k in want:
            _assert_close(got[k], want[k], f"{where}.{k}")
    elif isinstance(want, list):
        assert isinstance(got, list) and len(got) == len(want), where
        for i, (g, w) in enumerate(zip(got, want)):
            _assert_close(g, w, f"{where}[{i}]")
    elif isinstance(want, float) and not isinstance(got, bool):
        assert got == pytest.approx(want, rel=1e-9, abs=1e-12, nan_ok=True), where
    else:
        assert got == want, where


def _normalise(obj):
    # JSON turns tuples into lists and float keys into strings: compare like with like.
    return json.loads(json.dumps(obj))


def test_localiser_without_the_arc_move_reproduces_mains_outputs():
    reference = json.loads(REFERENCE.read_text())
    assert set(reference) == set(CASES)
    for name, case in CASES.items():
        _assert_close(_normalise(run_case(case)), reference[name], name)


if __name__ == "__main__" and "--record" in sys.argv:
    REFERENCE.write_text(
        json.dumps({name: _normalise(run_case(c)) for name, c in CASES.items()}, indent=1) + "\n"
    )
    print(f"wrote {REFERENCE}")
