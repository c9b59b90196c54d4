"""Reliability: deterministic flights, sensor dropout, dying generation workers, write errors.

Covers the parts of the reliability issue the other test modules do not:
flying is byte-for-byte repeatable for every policy (in process and through
``gdbn fly``) and records its seeds and library versions; NaN / inf SINR
samples are counted and kept out of the detector and the jammer posterior;
``generate_dataset`` survives a worker process that dies half way through
writing a shard; and ``gdbn generate`` reports read-only and full output
directories clearly, leaving nothing half-written.
"""

from __future__ import annotations

import errno
import hashlib
import importlib
import json
import logging
import math
import multiprocessing
import os
import re
import subprocess
import warnings
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest
from typer.testing import CliRunner

import gdbn.datasets.generate as gen
from gdbn.cli import app
from gdbn.datasets.env import UavJammingEnv
from gdbn.datasets.generate import generate, generate_dataset
from gdbn.datasets.generator import random_scenario
from gdbn.datasets.scenario import load_scenario, save_scenario
from gdbn.datasets.storage import load_dataset, shard_name
from gdbn.executors import ExecutorFactory
from gdbn.inference.agent import ActiveInferenceAgent
from gdbn.inference.baselines import fly_expert, fly_unaware
from gdbn.inference.diagnostics import posterior_summary
from gdbn.inference.localisation import JammerLocaliser
from gdbn.inference.qlearning import fly_qlearning
from gdbn.inference.records import RunRecord, library_versions
from gdbn.models.signal import SignalDetector
from gdbn.models.world import WorldModel

TESTS = Path(__file__).resolve().parent
runner = CliRunner()


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    # The small world model of test_agent.py: enough for the agent to detect,
    # localise and evade, fitted in about two seconds.
    path = tmp_path_factory.mktemp("reliability") / "data"
    generate_dataset(path, missions=40, regions=8, jammers=2, seed=909, workers=1, progress=False)
    return WorldModel.fit(path, random_state=0)


@pytest.fixture(scope="module")
def bundle(world, tmp_path_factory):
    return world.save(tmp_path_factory.mktemp("reliability") / "model")


# ------------------------------------------------------------------ determinism of flying

# A jammed mission (the bai agent is jammed, detects and localises both jammers),
# so the particle filter and the evasive planner take part in what is compared.
FLIGHT = random_scenario(5, 2, seed=100_021)
POLICY_SEED = 3

# Wall-clock durations are the only run-record fields allowed to differ between
# two flights of one scenario with the same seeds on the same platform: they
# measure the machine, not the flight. Everything else (trajectory, SINR stream,
# metrics, detections, jammer particles and weights, Q-learning training curve,
# versions) must be identical byte for byte. ``completion_time_s`` is simulated
# time (steps x step duration) and is compared. A new timing field must be added
# here; `_unexpected_timing_keys` makes a flight test fail until it is.
WALL_CLOCK_FIELDS = (
    ("wall_time_s",),
    ("extra", "qlearning", "training_time_s"),
    ("extra", "qlearning", "flight_time_s"),
)
_TIMING_KEY = re.compile(r"time|second|elapsed|duration|clock")
_SIMULATED_TIME_KEYS = {"completion_time_s"}


def _keys(node):
    if isinstance(node, dict):
        for k, v in node.items():
            yield k
            yield from _keys(v)
    elif isinstance(node, list):
        for v in node:
            yield from _keys(v)


def _unexpected_timing_keys(doc: dict) -> set[str]:
    allowed = {path[-1] for path in WALL_CLOCK_FIELDS} | _SIMULATED_TIME_KEYS
    return {k for k in _keys(doc) if _TIMING_KEY.search(k) and k not in allowed}


def deterministic_bytes(path: Path) -> tuple[bytes, set[tuple[str, ...]]]:
    """The saved run record's bytes without its wall-clock fields, and the fields removed."""
    raw = path.read_bytes()
    doc = json.loads(raw)
    # RunRecord.save writes compact JSON that json round-trips exactly, so the
    # re-serialised document below is the saved bytes minus the removed fields.
    assert (json.dumps(doc, separators=(",", ":")) + "\n").encode() == raw
    assert not _unexpected_timing_keys(doc), "a new timing field: add it to WALL_CLOCK_FIELDS"
    removed = set()
    for field in WALL_CLOCK_FIELDS:
        *parents, leaf = field
        node = doc
        for key in parents:
            node = node.get(key, {})
        if leaf in node:
            del node[leaf]
            removed.add(field)
    return json.dumps(doc, separators=(",", ":")).encode(), removed


def fly_policy(policy: str, scenario, world=None, **agent_options) -> RunRecord:
    """Fly ``policy``; ``agent_options`` are settings of the bai agent (ignored otherwise)."""
    if policy == "bai":
        return ActiveInferenceAgent(world, seed=POLICY_SEED, **agent_options).fly(scenario)
    if policy == "qlearning":
        return fly_qlearning(scenario, random_state=POLICY_SEED)
    return fly_expert(scenario) if policy == "expert" else fly_unaware(scenario)


def expected_timing_fields(policy: str) -> set[tuple[str, ...]]:
    if policy == "qlearning":
        return set(WALL_CLOCK_FIELDS)
    return {("wall_time_s",)}


def assert_seeds_and_versions(rec: RunRecord, scenario) -> None:
    import numpy
    import pyro
    import torch

    import gdbn

    assert rec.scenario == scenario.name and rec.seed == scenario.seed
    assert rec.versions == library_versions()
    assert {k: rec.versions.get(k) for k in ("gdbn", "torch", "pyro", "numpy")} == {
        "gdbn": gdbn.__version__,
        "torch": torch.__version__,
        "pyro": pyro.__version__,
        "numpy": numpy.__version__,
    }


@pytest.mark.parametrize(
    "policy",
    [pytest.param("bai", marks=pytest.mark.slow), "expert", "unaware",
     pytest.param("qlearning", marks=pytest.mark.slow)],
)
def test_flying_twice_gives_identical_run_records(policy, request, tmp_path):
    world = request.getfixturevalue("world") if policy == "bai" else None
    paths = []
    for name in ("first", "second"):
        rec = fly_policy(policy, FLIGHT, world, n_particles=200)
        paths.append(rec.save(tmp_path / f"{name}.json"))
    (a, removed_a), (b, removed_b) = (deterministic_bytes(p) for p in paths)
    assert removed_a == removed_b == expected_timing_fields(policy)
    assert a == b
    rec = RunRecord.load(paths[0])
    assert rec.policy == policy and rec.complete
    assert_seeds_and_versions(rec, FLIGHT)
    if policy == "bai":
        # the comparison covered a posterior, not an empty one
        assert rec.jammed_steps > 0 and rec.extra["posterior"]["trackers"]
    if policy == "qlearning":
        assert rec.extra["qlearning"]["hyperparams"]["random_state"] == POLICY_SEED


@pytest.mark.slow
def test_bai_run_record_names_the_agent_seed(world):
    # "seeds ... are recorded in every run record": the scenario seed is, but
    # `gdbn fly --policy bai --seed S` leaves S nowhere in RUN.json, and a
    # different S gives a different flight (different particles).
    rec = ActiveInferenceAgent(world, n_particles=200, seed=POLICY_SEED).fly(FLIGHT)
    assert rec.extra["agent"]["seed"] == POLICY_SEED
    assert rec.extra["agent"]["n_particles"] == 200


@pytest.mark.parametrize(
    "policy",
    [pytest.param("bai", marks=pytest.mark.slow), "expert", "unaware",
     pytest.param("qlearning", marks=pytest.mark.slow)],
)
def test_cli_fly_twice_gives_identical_run_records_equal_to_the_api(policy, request, tmp_path):
    scenario_file = save_scenario(FLIGHT, tmp_path / "scenario.json")
    args = ["fly", "--scenario", scenario_file, "--policy", policy, "--seed", POLICY_SEED]
    world = None
    if policy == "bai":
        bundle = request.getfixturevalue("bundle")
        args += ["--model", bundle]
        world = WorldModel.load(bundle)
    outs = []
    for name in ("first", "second"):
        out = tmp_path / f"{name}.json"
        r = invoke(*args, "--out", out)
        assert r.exit_code == 0, r.output
        outs.append(out)
    # the same flight through the API (the CLI uses the agent's default settings)
    api = fly_policy(policy, load_scenario(scenario_file), world).save(tmp_path / "api.json")
    first, second, direct = (deterministic_bytes(p)[0] for p in (*outs, api))
    assert first == second == direct
    assert_seeds_and_versions(RunRecord.load(outs[0]), FLIGHT)


# ------------------------------------------------------------------------ sensor dropout

DROPOUT = random_scenario(5, 2, seed=100_023)
DROPOUT_VALUES = (math.nan, math.inf, -math.inf)


class SensorDropout(gym.Wrapper):
    """A failing SINR sensor: ``obs["sinr_db"]`` becomes NaN / inf / -inf where ``corrupt`` says.

    ``corrupt(step, inside, position)`` sees the true state (``inside``: the
    UAV is in some jammer's disk, from the environment's info), as a fault in
    the sensor may; the agent sees only the corrupted observation. Values are
    taken from ``values`` in turn. Every corrupted observation the agent
    receives (reset and steps) is listed in ``corrupted`` as ``(step, inside)``.
    """

    def __init__(self, env, corrupt, values=DROPOUT_VALUES):
        super().__init__(env)
        self.corrupt = corrupt
        self.values = tuple(values)
        self.corrupted: list[tuple[int, bool]] = []

    def _sensor(self, obs, info):
        step = int(obs["step"][0])
        inside = bool(np.asarray(info["jammed"]).any())
        if not self.corrupt(step, inside, np.asarray(obs["position"])):
            return obs
        value = self.values[len(self.corrupted) % len(self.values)]
        self.corrupted.append((step, inside))
        return {**obs, "sinr_db": np.array([value]), "dsinr_db": np.array([value])}

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        return self._sensor(obs, info), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return self._sensor(obs, info), reward, terminated, truncated, info


def in_disk_dropouts():
    """Drop the reset sample, two more early ones, one mid-flight, and the 1st and 3rd
    samples taken inside a jammer's disk (the first is the one a tracker would spawn on)."""
    n_inside = 0

    def corrupt(step, inside, position):
        nonlocal n_inside
        if inside:
            n_inside += 1
            return n_inside in (1, 3)
        return step in (0, 1, 2, 400)

    return corrupt


def far_dropouts(scenario, margin_m=300.0):
    """Drop every 97th sample taken more than ``margin_m`` beyond every jammer's disk.

    That is beyond the reach of any tracker (r_max + particle cloud + routing
    margin), and no sample there is jammed.
    """

    def corrupt(step, inside, position):
        return step % 97 == 0 and all(
            math.dist(position, j.position) > j.radius_m + margin_m for j in scenario.jammers
        )

    return corrupt


def dropout_agent(world):
    return ActiveInferenceAgent(world, n_particles=200, seed=0)


def fly_with_dropout(world, corrupt, values=DROPOUT_VALUES):
    env = SensorDropout(UavJammingEnv(DROPOUT), corrupt, values)
    # Record (not raise) warnings: the agent is expected to warn about dropouts
    # (see test_sensor_dropout_is_reported_by_a_warning).
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        rec = dropout_agent(world).fly(env)
    return SimpleNamespace(env=env, rec=rec, warnings=list(caught))


@pytest.fixture(scope="module")
def dropout(world):
    clean = dropout_agent(world).fly(DROPOUT)
    # Spy on what the detector and the localiser are given.
    seen = SimpleNamespace(localiser=[], detector=[])
    real_observe, real_step = JammerLocaliser.observe, SignalDetector.step

    def observe(self, position_xy, sinr_db, step, heading=None):
        seen.localiser.append((int(step), float(sinr_db)))
        return real_observe(self, position_xy, sinr_db, step, heading=heading)

    def detector_step(self, sinr_db, nominal_db=None):
        seen.detector.append(float(sinr_db))
        return real_step(self, sinr_db, nominal_db)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(JammerLocaliser, "observe", observe)
        mp.setattr(SignalDetector, "step", detector_step)
        corrupted = fly_with_dropout(world, in_disk_dropouts())
    return SimpleNamespace(
        clean=clean,
        corrupted=corrupted,
        seen=seen,
        minus_inf=fly_with_dropout(world, in_disk_dropouts(), values=(-math.inf,)),
        far=fly_with_dropout(world, far_dropouts(DROPOUT)),
    )


def _reject_constant(name):
    raise ValueError(f"non-finite number {name} in the run record")


@pytest.mark.slow
def test_sensor_dropout_is_counted_and_never_reaches_the_posterior(dropout, tmp_path):
    run, rec = dropout.corrupted, dropout.corrupted.rec
    corrupted = dict(run.env.corrupted)  # step -> inside a disk
    # the test corrupts samples inside a disk (the agent was jammed there) and outside
    assert any(rec.jammed) and rec.jammed_steps > 0
    assert set(corrupted.values()) == {True, False} and 0 in corrupted
    assert all(rec.jammed[t] == inside for t, inside in corrupted.items())
    # counted: one per corrupted sample the agent received, and stored as None
    assert rec.dropped_observations == len(run.env.corrupted) == 6
    measured = run.env.unwrapped.sinr_history
    clean_steps = [t for t in range(len(rec.sinr_db)) if t not in corrupted]
    assert [t for t, z in enumerate(rec.sinr_db) if z is None] == sorted(corrupted)
    assert [rec.sinr_db[t] for t in clean_steps] == [float(measured[t]) for t in clean_steps]
    assert all(rec.extra["abnormality"][t] is None for t in corrupted)
    # not used: the detector and the localiser got every clean sample, in order,
    # and nothing else (the localiser would count a non-finite one in n_skipped)
    assert dropout.seen.localiser == [(t, float(measured[t])) for t in clean_steps]
    assert dropout.seen.detector == [float(measured[t]) for t in clean_steps]
    assert rec.extra["posterior"]["n_skipped"] == 0
    # the mission completes and the record holds only finite numbers: no NaN or
    # Infinity anywhere in RUN.json (particles, log-weights, history, theta*)...
    assert rec.complete and sorted(rec.visited) == list(range(len(DROPOUT.targets)))
    json.loads(rec.save(tmp_path / "run.json").read_text(), parse_constant=_reject_constant)
    # ...and finite weighted means, sds and ESS. pareto_k is left out: it is
    # documented as -inf for an equal-weight tail (a freshly resampled set),
    # which the clean flight's posterior has too.
    summary = posterior_summary(rec)
    assert len(summary) == len(rec.jammer_estimates) == len(DROPOUT.jammers)
    for row in summary:
        values = [x for k, v in row.items() if k != "pareto_k" for x in _numbers(v)]
        assert values and all(math.isfinite(x) for x in values)
    # the jammers are still found, within the smoke bound of test_agent.py
    for j in DROPOUT.jammers:
        d = min(math.dist(e.position, j.position) for e in rec.jammer_estimates)
        assert d < 60.0


def _numbers(node):
    if isinstance(node, dict):
        for v in node.values():
            yield from _numbers(v)
    elif isinstance(node, (int, float)):
        yield float(node)


@pytest.mark.slow
def test_a_dropped_samples_value_does_not_matter(dropout, tmp_path):
    # NaN, +inf and -inf in turn, against -inf only: if any of them leaked into
    # the detector, the localiser or the planner, the flights would differ.
    a, b = dropout.corrupted, dropout.minus_inf
    assert a.env.corrupted == b.env.corrupted
    saved = [r.rec.save(tmp_path / f"{name}.json") for name, r in (("mixed", a), ("minus_inf", b))]
    assert deterministic_bytes(saved[0])[0] == deterministic_bytes(saved[1])[0]


@pytest.mark.slow
def test_dropout_far_from_every_jammer_leaves_flight_and_posterior_unchanged(dropout):
    # Samples no tracker can reach carry no information about the jammers; skipping
    # them must leave the flight and the posterior exactly as without dropouts.
    clean, far = dropout.clean, dropout.far.rec
    assert far.dropped_observations == len(dropout.far.env.corrupted) > 0
    assert not any(inside for _, inside in dropout.far.env.corrupted)
    assert far.trajectory == clean.trajectory and far.jammed == clean.jammed
    assert far.visited == clean.visited and far.complete
    assert far.jammer_estimates == clean.jammer_estimates and far.jammer_estimates
    for key in ("posterior", "jammer_posterior_means", "order"):
        assert far.extra[key] == clean.extra[key]
    assert clean.dropped_observations == 0


@pytest.mark.slow
def test_sensor_dropout_is_reported_by_a_warning(dropout):
    run = dropout.corrupted
    n = run.rec.dropped_observations
    relevant = [
        w for w in run.warnings
        if issubclass(w.category, RuntimeWarning) and "SINR" in str(w.message)
    ]
    assert len(relevant) == 1, [str(w.message) for w in run.warnings]
    assert re.search(rf"\b{n}\b", str(relevant[0].message))
    # and a flight without dropouts is silent (it ran under warnings-as-errors)
    assert dropout.clean.dropped_observations == 0


# ----------------------------------------------------------- generation with a dying worker

SMALL = dict(missions=5, regions=4, jammers=2, seed=7, shard_size=2)  # 3 shards


def file_hashes(root: Path) -> dict[str, str]:
    """sha256 of every visible file under ``root``, by relative path."""
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file() and not any(part.startswith(".") for part in p.relative_to(root).parts)
    }


@pytest.fixture(scope="module")
def reference_dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("reference") / "ds"
    generate_dataset(out, workers=1, progress=False, **SMALL)
    return out


@pytest.fixture
def fault_hooks(monkeypatch):
    # Worker processes import the pool initializer by module name (see the module).
    monkeypatch.syspath_prepend(str(TESTS))
    return importlib.import_module("gdbn_fault_hooks")


class DyingShardPool(ExecutorFactory):
    """Process pools of two workers in which the first write of one shard kills its worker."""

    def __init__(self, hooks, victim_shard: int, marker: Path):
        super().__init__(workers=2)
        self.hooks = hooks
        self.victim_name = shard_name(victim_shard)
        self.marker = str(marker)
        self.pools_made = 0

    def __call__(self):
        self.pools_made += 1
        return ProcessPoolExecutor(
            max_workers=self.workers,
            mp_context=multiprocessing.get_context(self.start_method),
            initializer=self.hooks.die_writing_shard,
            initargs=(self.victim_name, self.marker),
        )


def _assert_same_dataset_as_without_faults(out: Path, reference: Path, marker: Path) -> None:
    assert marker.exists(), "the fault did not fire"
    assert file_hashes(out) == file_hashes(reference)
    assert not list(out.rglob("*.tmp")), "the dead worker's half-written file was left behind"
    load_dataset(out)  # verifies every shard's checksum


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_generate_dataset_retries_a_worker_that_dies_writing_a_shard(
    fault_hooks, reference_dataset, tmp_path, caplog
):
    marker = tmp_path / "died"
    pool = DyingShardPool(fault_hooks, victim_shard=1, marker=marker)
    out = tmp_path / "ds"
    with caplog.at_level(logging.WARNING, logger="gdbn.datasets.generate"):
        assert generate_dataset(out, executor=pool, progress=False, **SMALL) == out
    _assert_same_dataset_as_without_faults(out, reference_dataset, marker)
    assert pool.pools_made == 2  # the broken pool was replaced once
    # reported to the caller of generate_dataset (which returns only the path)
    deaths = [r for r in caplog.records if "worker process death" in r.getMessage()]
    assert len(deaths) == 1 and deaths[0].levelno == logging.WARNING
    assert re.match(
        r"generate: 1 worker process death\(s\); [1-3] shard task\(s\) were resubmitted",
        deaths[0].getMessage(),
    )


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_generate_reports_the_retry(fault_hooks, reference_dataset, tmp_path):
    marker = tmp_path / "died"
    pool = DyingShardPool(fault_hooks, victim_shard=2, marker=marker)
    report = generate(tmp_path / "ds", executor=pool, progress=False, **SMALL)
    _assert_same_dataset_as_without_faults(tmp_path / "ds", reference_dataset, marker)
    assert report.worker_deaths == 1 and 1 <= report.retried <= 3
    assert (report.shards, report.written, report.skipped) == (3, 3, 0)


# ------------------------------------------------------------ gdbn generate: write errors

SMALL_ARGS = ("--missions", 5, "--regions", 4, "--jammers", 2, "--seed", 7, "--shard-size", 2)


def test_cli_generate_into_a_read_only_directory_names_the_path(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    mounted = False
    if os.geteuid() == 0:
        # root ignores permission bits: use a read-only tmpfs if mount is allowed
        try:
            done = subprocess.run(
                ["mount", "-t", "tmpfs", "-o", "ro,size=1m", "tmpfs", str(ro)],
                capture_output=True,
            )
        except FileNotFoundError:
            done = None
        if done is None or done.returncode != 0:
            pytest.skip("running as root without mount: cannot make a read-only directory")
        mounted = True
    else:
        ro.chmod(0o500)
    try:
        r = invoke("generate", *SMALL_ARGS, "--workers", 1, "--out", ro / "ds")
        assert r.exit_code == 2, r.output
        assert f"cannot write a dataset to '{ro / 'ds'}" in r.output
        assert "choose a writable --out" in r.output and "Traceback" not in r.output
        assert not (ro / "ds").exists()
    finally:
        if mounted:
            subprocess.run(["umount", str(ro)], check=True)
        ro.chmod(0o755)


def test_cli_generate_on_a_full_disk_names_the_file_and_leaves_no_shard(tmp_path, monkeypatch):
    out = tmp_path / "full"
    real_fdopen = os.fdopen

    def writes_into_out(fd) -> bool:
        try:
            return os.readlink(f"/proc/self/fd/{fd}").startswith(str(out))
        except OSError:  # no /proc: every file the writer opens is full
            return True

    def full_disk(fd, *args, **kwargs):
        fh = real_fdopen(fd, *args, **kwargs)
        if writes_into_out(fh.fileno()):

            def write(_data):
                raise OSError(errno.ENOSPC, "No space left on device")

            fh.write = write
        return fh

    monkeypatch.setattr(gen.os, "fdopen", full_disk)
    # --workers 1: the shards are written in this process, through the patched writer
    r = invoke("generate", *SMALL_ARGS, "--workers", 1, "--out", out)
    assert r.exit_code == 2, r.output
    assert f"cannot write '{out / 'steps' / 'part-00000.parquet'}'" in r.output
    assert "No space left on device; free some space" in r.output and "Traceback" not in r.output
    assert not list(out.rglob("*.parquet")) and not list(out.rglob("*.tmp"))
    assert not (out / "manifest.json").exists()
