"""Streaming fit of the motion dictionary (issue 12 item 2): shard by shard, any shard map.

The reference is ``tests/data/stream_reference.json``: the digest of every
state_dict array fitted by main's whole-table code on the same seeded dataset
(see ``tests/stream_reference.py``). Exact equality: the streaming fit must
give byte-identical fitted arrays, not merely close ones.
"""

from __future__ import annotations

import json
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from gdbn.datasets.storage import Dataset
from gdbn.models.motion import MotionDictionary, evasive_legs
from gdbn.models.motion.scan import leg_summary_task, scan_legs

TESTS = Path(__file__).resolve().parent
sys.path.insert(0, str(TESTS))
from stream_reference import REFERENCE, make_dataset, state_digest  # noqa: E402


@pytest.fixture(scope="module")
def datasets(tmp_path_factory):
    root = tmp_path_factory.mktemp("motion_stream")
    # One shard (the whole table at once, as main read it) and uneven shards.
    return {n: make_dataset(root / f"s{n}", shard_size=n) for n in (30, 4, 7)}


@pytest.fixture(scope="module")
def reference():
    return json.loads(REFERENCE.read_text())["motion"]


def _reversed_map(fn, tasks):
    # Runs the shards last to first and returns them in task order: the
    # merge must not depend on the order in which shards finish.
    done = {i: fn(t) for i, t in reversed(list(enumerate(tasks)))}
    return [done[i] for i in range(len(tasks))]


def _pool_map(fn, tasks):
    # Tasks and results must cross a process boundary (pickling), as with
    # the engine's process pool or Dask.
    with ProcessPoolExecutor(max_workers=2) as pool:
        return list(pool.map(fn, tasks))


@pytest.mark.parametrize("shard_size", [30, 4, 7])
def test_fit_matches_main_whole_table_reference(datasets, reference, shard_size):
    ds = datasets[shard_size]
    assert ds.n_shards == -(-30 // shard_size)
    md = MotionDictionary(random_state=0).fit_dataset(ds)
    assert state_digest(md) == reference


@pytest.mark.parametrize("shard_map", [_reversed_map, _pool_map], ids=["reversed", "pool"])
def test_any_shard_map_gives_the_same_state(datasets, reference, shard_map):
    calls = []

    def counting(fn, tasks):
        calls.append((fn.__name__, len(tasks)))
        return shard_map(fn, tasks)

    md = MotionDictionary(random_state=0).fit_dataset(datasets[7], shard_map=counting)
    assert state_digest(md) == reference
    # First pass on every shard, second on the shards holding the words used.
    assert calls[0] == ("leg_summary_task", datasets[7].n_shards)
    assert calls[1][0] == "word_task" and 1 <= calls[1][1] <= datasets[7].n_shards


def test_fit_never_reads_a_whole_table(datasets, reference, monkeypatch):
    def whole(*args, **kwargs):
        raise AssertionError("fit_dataset read a whole table")

    monkeypatch.setattr(Dataset, "steps", whole)
    monkeypatch.setattr(Dataset, "missions", whole)
    md = MotionDictionary(random_state=0).fit_dataset(datasets[4])
    assert state_digest(md) == reference
    assert len(evasive_legs(datasets[4])) == md.n_legs_["evasive"]


def test_shard_summary_is_compact(datasets):
    # What a worker sends back holds no steps: per leg a type, per word a few numbers.
    ds = datasets[4]
    scan = scan_legs(ds, None, 3.0, 0.05)
    part = leg_summary_task({**scan.tasks[0]})
    n_h1 = ds.read_shard("steps", 0, columns=["x"], hypothesis=1).num_rows
    sizes = [np.asarray(a).size for a in part if isinstance(a, np.ndarray)]
    assert sum(sizes) < n_h1 / 10
    assert len(scan.word_key) == len(scan.word_features) == len(scan.word_where)


def test_mission_subset_and_legs_agree_across_shardings(datasets):
    ids = [1, 2, 3, 8, 9, 20, 29]
    one = MotionDictionary(random_state=0).fit_dataset(datasets[30], mission_ids=ids)
    many = MotionDictionary(random_state=0).fit_dataset(datasets[4], mission_ids=ids)
    assert state_digest(one) == state_digest(many)
    assert one.n_legs_ == many.n_legs_
    a, b = evasive_legs(datasets[30], ids), evasive_legs(datasets[7], ids)
    assert [(x.mission_id, x.leg) for x in a] == [(x.mission_id, x.leg) for x in b]
    assert {x.mission_id for x in a} <= set(ids)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x.path_xy, y.path_xy)
        np.testing.assert_array_equal(x.jammer_offset_m, y.jammer_offset_m)


def test_unknown_missions_are_named(datasets):
    with pytest.raises(ValueError, match="mission_ids"):
        MotionDictionary().fit_dataset(datasets[4], mission_ids=[10_000])
    with pytest.raises(ValueError, match="mission_ids"):
        evasive_legs(datasets[7], [10_000])
