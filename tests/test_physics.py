"""Tests of gdbn.datasets.physics: one definition of the channel, in every namespace.

- The math, numpy and torch evaluations of every equation agree (hypothesis
  property tests at 1e-12 relative: the operations are the same, only the
  elementary functions' last bit may differ).
- The environment, the expert and the localiser get the same channel from it.
- Under physical jamming the objective's interference is the felt one.
- The guard: no channel equation is computed outside the physics module.
"""

from __future__ import annotations

import io
import math
import re
import tokenize
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from gdbn.datasets import physics
from gdbn.datasets.channel import Channel
from gdbn.datasets.env import UavJammingEnv
from gdbn.datasets.expert.radio import _RadioField
from gdbn.datasets.generator import random_scenario
from gdbn.datasets.point_channel import PointChannel

REPO = Path(__file__).resolve().parents[1]
# 1e-12 relative: the three namespaces run the same operations in the same
# order; only libm, numpy and torch's log10/exp/asin may differ in the last bit.
RTOL = 1e-12

distances = st.floats(1.0, 1e5)
exponents = st.sampled_from([2.0, 2.5, 3.0, 1.7])
powers = st.floats(1e-4, 10.0)
decibels = st.floats(-120.0, 60.0)


def _three(f, *args):
    """f at Python floats, at numpy arrays and at torch tensors of the same values."""
    as_np = [np.array([a]) if isinstance(a, float) else a for a in args]
    as_t = [torch.tensor([a], dtype=torch.float64) if isinstance(a, float) else a for a in args]
    return float(f(*args)), float(f(*as_np)[0]), float(f(*as_t)[0])


def _agree(values):
    ref = values[0]
    for v in values[1:]:
        assert v == pytest.approx(ref, rel=RTOL, abs=0.0)


@settings(max_examples=60, deadline=None)
@given(db=decibels)
def test_db_conversions_agree_across_namespaces(db):
    _agree(_three(physics.db_to_linear, db))
    _agree(_three(physics.dbm_to_watts, db))
    lin = physics.db_to_linear(db)
    _agree(_three(physics.linear_to_db, lin))
    assert physics.linear_to_db(lin) == pytest.approx(db, rel=1e-12, abs=1e-12)


@settings(max_examples=60, deadline=None)
@given(d=distances, alpha=exponents, p=powers)
def test_path_loss_and_interference_agree_across_namespaces(d, alpha, p):
    _agree(_three(lambda x: physics.path_loss(x, alpha), d))
    _agree(_three(lambda x: physics.path_loss_sq(x, alpha), d * d))
    _agree(_three(lambda x: physics.interference_w(p, x, alpha), d))
    # the squared form equals the plain one (1e-12: two different roundings)
    plain = physics.path_loss(d, alpha)
    assert physics.path_loss_sq(d * d, alpha) == pytest.approx(plain, rel=RTOL)
    assert physics.path_loss_sq(d * d, alpha, reciprocal_at_2=False) == pytest.approx(
        physics.path_loss(d, alpha), rel=RTOL
    )


@settings(max_examples=60, deadline=None)
@given(h=st.floats(0.0, 3000.0), alt=st.floats(10.0, 500.0),
       ab=st.sampled_from([(9.61, 0.16), (12.08, 0.11), (150.0, 15.0), (4.88, 0.43)]))
def test_elevation_los_probability_agrees_across_namespaces(h, alt, ab):
    a, b = ab
    d = math.sqrt(h * h + alt * alt)
    with np.errstate(over="ignore"):  # (150, 15) overflows exp(): the limit is 0 in all three
        vals = _three(lambda x: physics.elevation_los_probability(x, alt, a, b), d)
    # torch divides a float by a tensor through the tensor's reciprocal, which can
    # be 1 ulp off; straight above the CBS (alt / d = 1) asin turns that ulp into
    # 1.5e-8 rad, a few 1e-12 in P. So P agrees to 1e-10 absolute (P is in [0, 1]).
    for v in vals[1:]:
        assert v == pytest.approx(vals[0], rel=RTOL, abs=1e-10)
    assert 0.0 <= vals[0] <= 1.0


@settings(max_examples=60, deadline=None)
@given(s=powers, i=st.floats(0.0, 10.0), n=st.floats(1e-15, 1e-3))
def test_sinr_agrees_across_namespaces(s, i, n):
    _agree(_three(physics.sinr_db, s, i, n))
    assert physics.sinr_db(s, i, n) == pytest.approx(10 * math.log10(s / (i + n)), rel=RTOL)


def test_felt_interference_of_each_jamming_model():
    inter = np.array([1.0, 2.0, 4.0])
    jammed = np.array([True, False, True])
    assert physics.felt_interference_w(inter, jammed, "gated") == 5.0
    assert physics.felt_interference_w(inter, jammed, "physical") == 7.0
    t = torch.tensor([[1.0, 2.0, 4.0]], dtype=torch.float64)
    tj = torch.tensor([[True, False, True]])
    assert physics.felt_interference_w(t, tj, "gated").item() == 5.0
    with pytest.raises(ValueError, match="jamming"):
        physics.felt_interference_w(inter, jammed, "disk")
    with pytest.raises(ValueError, match="model"):
        physics.los_probability(300.0, 200.0, "cosine")


@pytest.mark.parametrize("exponent", [2.0, 2.7])
@pytest.mark.parametrize("gated", [True, False])
def test_localiser_hot_path_equals_the_composed_equations(exponent, gated):
    g = torch.Generator().manual_seed(0)
    jxy = torch.rand(7, 2, generator=g, dtype=torch.float64) * 1000.0
    radius = 30.0 + 60.0 * torch.rand(7, generator=g, dtype=torch.float64)
    power = 0.1 + torch.rand(7, generator=g, dtype=torch.float64)
    path = torch.rand(11, 2, generator=g, dtype=torch.float64) * 1000.0
    base = 1e-9 * (1.0 + torch.rand(11, generator=g, dtype=torch.float64))
    got = physics.log1p_interference_over_floor(
        jxy, radius, power, path, base, 200.0, exponent, gated, torch.float64
    )
    h2 = ((path[None] - jxy[:, None]) ** 2).sum(-1)
    inter = physics.interference_w_sq(power[:, None], h2 + 200.0**2, exponent)
    if gated:
        inter = inter * physics.gate_sq(h2, radius[:, None])
    # 1e-9 relative: the hot path forms d^2 by a matrix product in centred coordinates
    torch.testing.assert_close(got, torch.log1p(inter / base), rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("jamming", ["gated", "physical"])
@pytest.mark.parametrize("los", ["fixed", "elevation"])
def test_env_expert_and_channel_evaluate_the_same_physics(jamming, los):
    sc = random_scenario(seed=4, n_regions=4, n_jammers=3)
    ch = sc.channel.model_copy(update={"jamming": jamming, "los": sc.channel.los.model_copy(
        update={"model": los, "a": 9.61, "b": 0.16})})
    sc = sc.model_copy(update={"channel": ch})
    rng = np.random.default_rng(0)
    pts = rng.uniform(0.0, 1000.0, size=(25, 2))
    trace = Channel(sc).evaluate(torch.from_numpy(pts), steps=torch.zeros(25, dtype=torch.long))
    point = PointChannel(sc)
    field = _RadioField(sc)
    felt_field, _ = field.evaluate(pts)
    for k, (x, y) in enumerate(pts):
        s = point.at(float(x), float(y), 0)
        assert s.sinr_db == pytest.approx(float(trace.sinr_db[k]), rel=RTOL)
        eff = float(trace.effective_interference_w[k])
        assert s.effective_interference_w == pytest.approx(eff, rel=RTOL)
        assert felt_field[k] == pytest.approx(eff, rel=RTOL)
        # the objective's interference is the interference the SINR feels
        felt_from_sinr = float(trace.signal_w[k]) / 10 ** (s.sinr_db / 10) - point.noise_w
        assert felt_from_sinr == pytest.approx(eff, rel=1e-6, abs=1e-15)  # 1e-6: dB round trip
        if jamming == "physical":
            every = float(s.interference_w.sum())
            assert s.effective_interference_w == pytest.approx(every, rel=RTOL)


def test_physical_run_record_counts_every_jammer_everywhere():
    sc = random_scenario(seed=2, n_regions=3, n_jammers=3)
    sc = sc.model_copy(update={"channel": sc.channel.model_copy(update={"jamming": "physical"})})
    env = UavJammingEnv(sc, sinr_noise_db=0.0)
    env.reset(seed=0)
    point = PointChannel(sc)
    expected = 0.0
    for _ in range(40):
        obs, _, term, trunc, info = env.step(np.array([1.0, 0.3], dtype=np.float32))
        x, y = obs["position"]
        expected += float(point.at(float(x), float(y), info["step"]).interference_w.sum())
        if term or trunc:
            break
    record = env.run_metrics()
    # 1e-12: the same per-step sums, accumulated in the same order
    assert record["total_interference_w"] == pytest.approx(expected, rel=RTOL)
    assert record["total_interference_w"] > 0.0  # every step feels every jammer


# ---------------------------------------------------------------- the guard

# Patterns of a channel equation re-implemented, matched on code only
# (comments and strings removed): a caller that passes config values to the
# physics module matches none of them.
_EQUATION_PATTERNS = {
    "dB to linear": re.compile(r"\b10(\.0*)?\s*\*\*\s*\(|pow\(\s*10(\.0*)?\s*,"),
    "linear to dB": re.compile(r"\b10(\.0*)?\s*\*\s*[\w.]*log10\s*\("),
    # alpha in the operand of a power: ``** (-alpha)``, ``pow(d, -exponent)``, ``pow_(-a * e)``
    "path loss": re.compile(
        r"\*\*\s*[-\s\w.*/(]*(alpha|exponent)"
        r"|\bpow\([^,()]*,[-\s\w.*/(]*(alpha|exponent)|\bpow_\([-\s\w.*/(]*(alpha|exponent)"
    ),
    "LoS sigmoid": re.compile(r"1(\.0*)?\s*/\s*\(\s*1(\.0*)?\s*\+[^\n]*exp\s*\("),
    "LoS mixture": re.compile(r"\b1(\.0*)?\s*-\s*[\w.]*p_los\b|\bp_los\w*\s*\*\s*[\w.]*g_los"),
    "dB config": re.compile(r"\b(beta_n?los_db|noise_power_dbm|sinr_min_db)\s*/\s*10"),
    "SINR ratio": re.compile(r"\bsignal\w*\s*/\s*\(\s*[\w.]+\s*\+"),
}
_ALLOWED = {"datasets/physics.py"}
_LIBRARY = ("gdbn", "models", "inference", "datasets")


def _code_lines(source: str) -> list[tuple[int, str]]:
    """Lines of code with comments and string literals (docstrings too) blanked."""
    keep: dict[int, list[str]] = {}
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type in (tokenize.COMMENT, tokenize.STRING, tokenize.NL, tokenize.NEWLINE):
            continue
        if tok.type == getattr(tokenize, "FSTRING_START", -1):
            continue
        keep.setdefault(tok.start[0], []).append(tok.string)
    return [(n, " ".join(toks)) for n, toks in sorted(keep.items())]


def equation_hits(source: str) -> list[tuple[int, str, str]]:
    """(line, pattern name, code) of every channel-equation pattern in ``source``."""
    hits = []
    for n, code in _code_lines(source):
        # the tokenizer spaces every token: undo it so the patterns see plain code
        code = re.sub(r"\s*([().,\[\]])\s*", r"\1", code)
        code = re.sub(r"\*\s+\*", "**", code)
        for name, pat in _EQUATION_PATTERNS.items():
            if pat.search(code):
                hits.append((n, name, code))
    return hits


def _library_files():
    for top in _LIBRARY:
        yield from sorted((REPO / top).rglob("*.py"))


def test_no_channel_equation_outside_the_physics_module():
    offenders = {}
    for path in _library_files():
        rel = path.relative_to(REPO).as_posix()
        if rel in _ALLOWED:
            continue
        hits = equation_hits(path.read_text())
        if hits:
            offenders[rel] = hits
    assert not offenders, f"channel equations outside datasets/physics.py: {offenders}"


def test_the_guard_sees_the_physics_module_and_pasted_formulas():
    assert len(equation_hits((REPO / "datasets/physics.py").read_text())) >= 5
    pasted = [
        "pl = d ** (-alpha)\n",
        "inter = p * (d2 + h2) ** (-0.5 * self.exponent)\n",
        "g = torch.pow(s, -exponent)\n",
        "g_los = 10.0 ** (-beta_los_db / 10.0)\n",
        "noise = 1e-3 * 10 ** (ch.noise_power_dbm / 10)\n",
        "db = 10.0 * np.log10(signal / (inter + noise))\n",
        "p = 1.0 / (1.0 + a * math.exp(-b * (theta - a)))\n",
        "gain = p_los * g_los + (1.0 - p_los) * g_nlos\n",
        "x = signal_w / (base + inter)\n",
    ]
    for line in pasted:
        assert equation_hits(line), line
    # the formula pasted into a real caller is caught, the caller alone is not
    src = (REPO / "datasets/point_channel.py").read_text()
    assert not equation_hits(src)
    assert equation_hits(src + "\n\ndef _pl(d, alpha):\n    return d ** (-alpha)\n")
    # what callers do stays allowed: pass config values, name fields, comment formulas
    allowed = (
        "pl = physics.path_loss(d, ch.path_loss_exponent)  # |d|^-alpha\n"
        "self.exponent = float(ch.path_loss_exponent)\n"
        'doc = "10 ** (x / 10)"\n'
        "decades = math.log10(n / ess)\n"
    )
    assert not equation_hits(allowed)


@pytest.mark.parametrize("chunk", [200_000, 3_000])  # one chunk; several chunks
def test_expert_edge_costs_feel_every_jammer_under_physical_jamming(chunk, monkeypatch):
    from gdbn.datasets.expert import radio
    from gdbn.datasets.expert.polyline import _segment_samples
    from gdbn.datasets.expert.radio import _gated_segment_interference, _segment_interference

    monkeypatch.setattr(radio, "_PHYSICAL_CHUNK_SAMPLES", chunk)
    sc = random_scenario(seed=3, n_regions=5, n_jammers=3)
    rng = np.random.default_rng(2)
    p0, p1 = rng.uniform(0, 1000, (40, 2)), rng.uniform(0, 1000, (40, 2))
    gated = _RadioField(sc)
    # gated: the disk-sparse evaluation, bit for bit
    np.testing.assert_array_equal(
        _segment_interference(p0, p1, 1.0, gated), _gated_segment_interference(p0, p1, 1.0, gated)
    )
    phys = _RadioField(
        sc.model_copy(update={"channel": sc.channel.model_copy(update={"jamming": "physical"})})
    )
    pts, seg = _segment_samples(p0, p1, 1.0)
    every = phys.interference_w(pts, gated=False).sum(-1)
    want = np.bincount(seg, weights=every, minlength=len(p0))
    # 1e-12: the same samples summed in the same order, chunked by edges
    np.testing.assert_allclose(_segment_interference(p0, p1, 1.0, phys), want, rtol=1e-12)
    assert (want > _gated_segment_interference(p0, p1, 1.0, phys)).all()


def test_the_simulator_side_does_not_import_torch():
    import subprocess
    import sys

    code = (
        "import sys, gdbn.datasets.physics, gdbn.datasets.point_channel\n"
        "assert 'torch' not in sys.modules, 'physics imported torch'\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=REPO)
