"""Streaming fit of the plan dictionary (issue 12 item 2): the missions table shard by shard.

The reference is ``tests/data/stream_reference.json``: the digest of every
state_dict array fitted by main's whole-table code on the same seeded dataset
(see ``tests/stream_reference.py``); equality is exact.
"""

from __future__ import annotations

import json
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from gdbn.datasets.storage import Dataset
from gdbn.models.plan import PlanDictionary, expert_plans

TESTS = Path(__file__).resolve().parent
sys.path.insert(0, str(TESTS))
from stream_reference import REFERENCE, make_dataset, state_digest  # noqa: E402


@pytest.fixture(scope="module")
def datasets(tmp_path_factory):
    root = tmp_path_factory.mktemp("plan_stream")
    return {n: make_dataset(root / f"s{n}", shard_size=n) for n in (30, 4)}


@pytest.fixture(scope="module")
def reference():
    return json.loads(REFERENCE.read_text())["plan"]


def _pool_map(fn, tasks):
    # Tasks and results cross a process boundary, as with a pool or Dask.
    with ProcessPoolExecutor(max_workers=2) as pool:
        return list(pool.map(fn, tasks))


def test_fit_matches_main_whole_table_reference(datasets, reference, monkeypatch):
    def whole(*args, **kwargs):
        raise AssertionError("fit_dataset read a whole table")

    monkeypatch.setattr(Dataset, "missions", whole)
    assert datasets[4].n_shards == 8
    plan = PlanDictionary(random_state=0).fit_dataset(datasets[4])
    assert state_digest(plan) == reference
    assert plan.n_missions_ == 30


def test_shard_map_and_sharding_give_the_same_state(datasets, reference):
    calls = []

    def pool(fn, tasks):
        calls.append(len(tasks))
        return _pool_map(fn, tasks)

    plan = PlanDictionary(random_state=0).fit_dataset(datasets[30], shard_map=pool)
    assert calls == [1]
    assert state_digest(plan) == reference


def test_plans_agree_across_shardings(datasets):
    ids = [0, 5, 6, 17, 29]
    a, b = expert_plans(datasets[30], ids), expert_plans(datasets[4], ids)
    assert len(a) == len(b) == len(ids)
    for (pa, oa), (pb, ob) in zip(a, b, strict=True):
        np.testing.assert_array_equal(pa, pb)
        np.testing.assert_array_equal(oa, ob)
    assert len(expert_plans(datasets[4])) == 30


def test_unknown_missions_are_named(datasets):
    with pytest.raises(ValueError, match=r"unknown ids \[10000\]"):
        expert_plans(datasets[4], [3, 10_000])
