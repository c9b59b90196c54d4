"""Physical-jamming motion: candidate paths priced by objective (5) and the Gamma_min region.

docs/design.md, "Physical jamming: localisation and motion". The posterior
comes from a seeded trace (tests/test_physical_localisation.py's helpers).
"""

from __future__ import annotations

import math
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from gdbn.datasets.channel import Channel
from gdbn.datasets.physics import sinr_floor_violated
from gdbn.inference.agent.physical import joint_samples, score_physical

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_physical_localisation import _localise, _loop_path, _mission, _trace  # noqa: E402

JAMMER = (750.0, 650.0)  # far enough from the CBS for a failing region


@pytest.fixture(scope="module")
def flight():
    sc = _mission([(JAMMER, 0.006)])
    path = _loop_path()
    loc, _ = _localise(sc, path, _trace(sc, path, 2))
    known = sc.model_copy(update={"jammers": []})
    mission = SimpleNamespace(known=known, altitude_m=float(sc.uav.altitude_m),
                              step_m=float(sc.uav.step_m),
                              metres_per_watt=sc.objective.lambda_interference
                              / sc.objective.lambda_distance)
    settings = SimpleNamespace(violation_cost_m=50.0)
    return sc, SimpleNamespace(localiser=loc), mission, settings


def _line(a, b, n=200):
    return np.linspace(a, b, n)


def test_joint_samples_follow_the_posterior(flight):
    _, belief, _, _ = flight
    xy, power = joint_samples(belief, n=64)
    assert xy.shape == (64, 1, 2) and power.shape == (64, 1)
    # the posterior is within a few metres of the jammer (seeded; tolerance 10 m)
    assert float(torch.linalg.vector_norm(xy.mean(0)[0] - torch.tensor(JAMMER))) < 10.0
    again, _ = joint_samples(belief, n=64)
    assert torch.equal(xy, again)  # seeded: a plan is reproducible


def test_price_is_length_plus_expected_felt_interference_and_floor_metres(flight):
    sc, belief, mission, settings = flight
    through = np.stack([(550.0, 650.0), (940.0, 650.0)])
    around = np.array([(550.0, 650.0), (750.0, 950.0), (940.0, 650.0)])
    cost, below = score_physical([through, around], belief, mission, settings)
    # the straight pass over the jammer fails the floor near it; the detour does not
    truth_through = Channel(sc).evaluate(torch.from_numpy(_line(*through)), start_step=0)
    assert bool(sinr_floor_violated(truth_through.sinr_db, sc.channel.sinr_min_db).any())
    assert below[0] > 20.0 and below[1] == pytest.approx(0.0, abs=1.0)
    assert cost[0] > cost[1]
    # felt interference of the detour: the true jammer's, summed per 1 m step, within
    # 5% (the posterior sits within metres of it; 5 m pricing resolution)
    pts = np.concatenate([_line(around[0], around[1], 360), _line(around[1], around[2], 360)])
    seg = np.hypot(*np.diff(pts, axis=0).T)
    mids = torch.from_numpy(0.5 * (pts[1:] + pts[:-1]))
    felt = float((Channel(sc).evaluate(mids, start_step=0).effective_interference_w
                  * torch.from_numpy(seg)).sum())
    length = sum(math.dist(a, b) for a, b in zip(around[:-1], around[1:], strict=True))
    priced = (cost[1] - length) / mission.metres_per_watt
    assert priced == pytest.approx(felt, rel=0.05)


def test_no_tracker_prices_length_alone(flight):
    sc, _, mission, settings = flight
    from gdbn.inference.localisation import JammerLocaliser

    empty = SimpleNamespace(localiser=JammerLocaliser(sc, 50, seed=0))
    path = np.array([(0.0, 0.0), (300.0, 400.0)])
    cost, below = score_physical([path], empty, mission, settings)
    assert cost[0] == pytest.approx(500.0) and below[0] == 0.0
