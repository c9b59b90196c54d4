"""`gdbn inspect`: the summary of a model bundle, its plots, and its refusals of bad input."""

from __future__ import annotations

import json
import random
import shutil

import pytest
from PIL import Image
from typer.testing import CliRunner

from gdbn.cli import app
from gdbn.datasets.generate import generate_dataset
from gdbn.inference.inspection import PLOT_NAMES, inspect_model, plot_model
from gdbn.models.world import WorldModel

runner = CliRunner()


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


@pytest.fixture(scope="module")
def bundle(tmp_path_factory):
    root = tmp_path_factory.mktemp("inspect")
    data = generate_dataset(root / "data", missions=40, regions=8, jammers=2, seed=909,
                            workers=1, progress=False)
    return WorldModel.fit(data, random_state=0).save(root / "model")


@pytest.fixture(scope="module")
def world(bundle):
    return WorldModel.load(bundle)


def test_json_holds_the_models_numbers(bundle, world):
    r = invoke("inspect", bundle, "--json")
    assert r.exit_code == 0, r.output
    s = json.loads(r.stdout)
    assert s == inspect_model(bundle)
    t = s["training"]
    assert t["missions"] == 40 and t["random_state"] == 0
    assert t["dataset_config"]["seed"] == 909 and t["dataset_config"]["regions"] == 8
    assert t["fit_seconds"] == world.training_["fit_seconds"]
    assert t["dataset_manifest_sha256"] == world.training_["dataset_manifest_sha256"]
    plan = s["plan"]
    assert plan["n_letters"] == world.plan.n_letters_
    assert plan["cost_weight"] == world.plan.cost_weight_
    assert plan["n_transitions"] == world.plan.table_.to_networkx().number_of_edges()
    motion = s["motion"]
    assert motion["n_tokens"] == world.motion.n_tokens
    assert motion["n_words"] == world.motion.n_words
    assert motion["n_letters"] == world.motion.n_letters
    assert [(k["radius_m"], k["power_w"]) for k in motion["tokens"]] == world.motion.tokens
    assert sum(k["words"] for k in motion["tokens"]) == world.motion.n_words
    # the paper's prior: radius 50 m, powers 0.2, 0.5, 1 W, behind the nominal T_0
    assert world.motion.tokens == [(0.0, 0.0), (50.0, 0.2), (50.0, 0.5), (50.0, 1.0)]
    signal = s["signal"]
    assert signal["threshold"] == world.signal.threshold_
    assert signal["calibration"] == world.signal.calibration_
    kinds = world.signal.letter_kinds_.tolist()
    assert signal["letters_per_kind"] == {
        name: kinds.count(k) for k, name in enumerate(("nominal", "entry", "jammed", "exit"))
    }
    assert signal["n_letters"] == len(kinds) == world.signal.letter_means_.shape[0]


def test_text_names_every_section_and_number(bundle, world):
    r = invoke("inspect", bundle)
    assert r.exit_code == 0, r.output
    text = r.stdout
    for section in ("training data", "plan (Dictionary 1)", "motion (Dictionary 2)",
                    "signal (Dictionary 3)"):
        assert section in text
    assert f"edge letters       {world.plan.n_letters_} " in text
    assert f"cost weight beta   {world.plan.cost_weight_:.4g}" in text
    assert f"threshold          {world.signal.threshold_:.4g} on A_sig" in text
    m = world.motion
    assert f"tokens / words / letters   {m.n_tokens} / {m.n_words} / {m.n_letters}" in text
    assert "missions           40 (regions 8, jammers 2" in text
    for radius, power in m.tokens[1:]:
        assert f"{radius:>8g}  {power:>7g}" in text


def test_training_keys_of_later_bundles_are_shown_as_recorded(world):
    from dataclasses import replace

    from gdbn.inference.inspection import format_summary, summarise_model

    later = replace(world, training_={**world.training_, "world": {"channel": {"model": "gated"}}})
    summary = summarise_model(later)
    assert summary["training"]["world"] == {"channel": {"model": "gated"}}
    assert '  world              channel {"model": "gated"}' in format_summary(summary)
    assert "world" not in summarise_model(world)["training"]
    odd = replace(world, training_={**world.training_, "fit_seconds": {"plan_s": float("nan")}})
    summary = summarise_model(odd)  # non-finite numbers print as null: strict JSON
    assert json.loads(json.dumps(summary, allow_nan=False))["training"]["fit_seconds"] == {
        "plan_s": None
    }
    assert "fit seconds        plan n/a s" in format_summary(summary)


def test_plot_writes_three_readable_pngs(bundle, tmp_path):
    out = tmp_path / "plots"
    r = invoke("inspect", bundle, "--json", "--plot", out)
    assert r.exit_code == 0, r.output
    json.loads(r.stdout)  # the PNG names go to stderr: stdout stays one JSON document
    assert sorted(p.name for p in out.iterdir()) == sorted(PLOT_NAMES)
    for name in PLOT_NAMES:
        with Image.open(out / name) as im:
            w, h = im.size
        # big enough to read, small enough for a README (about 7 x 6 in at 110 dpi)
        assert 500 <= w <= 2000 and 300 <= h <= 1500, (name, im.size)


def test_plot_model_leaves_nothing_when_a_plot_fails(world, tmp_path, monkeypatch):
    import gdbn.inference.inspection as inspection

    def broken(part, path):
        raise RuntimeError("boom")

    monkeypatch.setattr(inspection, "_plot_plan_graph", broken)
    with pytest.raises(RuntimeError, match="boom"):
        plot_model(world, tmp_path / "new")
    assert not (tmp_path / "new").exists()
    (tmp_path / "old").mkdir()
    with pytest.raises(RuntimeError):
        plot_model(world, tmp_path / "old")
    assert list((tmp_path / "old").iterdir()) == []


def test_bad_inputs_exit_2_naming_the_field_and_write_nothing(bundle, tmp_path):
    plots = tmp_path / "plots"
    a_file = tmp_path / "f.txt"
    a_file.write_text("x")
    tampered = shutil.copytree(bundle, tmp_path / "tampered")
    data = bytearray((tampered / "arrays.safetensors").read_bytes())
    data[-1] ^= 0xFF
    (tampered / "arrays.safetensors").write_bytes(bytes(data))
    for args, field in [
        ((tmp_path / "missing", "--plot", plots), "MODEL"),
        ((a_file, "--plot", plots), "MODEL"),
        ((tmp_path, "--plot", plots), "MODEL"),  # a directory that is not a bundle
        ((tampered, "--plot", plots), "MODEL"),
        ((bundle, "--plot", a_file), "--plot"),
        ((bundle, "--plot", tmp_path / "no" / "dir"), "--plot"),
    ]:
        r = invoke("inspect", *args)
        assert r.exit_code == 2, (args, r.output)
        assert field in r.output and "Traceback" not in r.output, r.output
        assert not plots.exists() and not (tmp_path / "no").exists()
    assert "checksum" in invoke("inspect", tampered).output


def _mutations(manifest: dict, rng: random.Random, select):
    """Yield (label, manifest) pairs: a key of the manifest dropped or given a wrong type.

    Only the key paths (at most 4 deep) for which ``select(trail)`` holds are
    mutated; 40 of them are drawn, each with 6 replacements.
    """
    paths = []

    def walk(node, trail):
        if isinstance(node, dict) and len(trail) < 4:
            for key, value in node.items():
                paths.append((*trail, key))
                walk(value, (*trail, key))

    walk(manifest, ())
    paths = [p for p in paths if select(p)]
    for trail in rng.sample(paths, min(40, len(paths))):
        for replacement in ("drop", None, "x", -1, [1], {"a": 1}):
            m = json.loads(json.dumps(manifest))
            node = m
            for key in trail[:-1]:
                node = node[key]
            if replacement == "drop":
                del node[trail[-1]]
            else:
                node[trail[-1]] = replacement
            yield ".".join(trail) + f"={replacement!r}", m


def test_fuzzed_manifests_exit_0_or_2_and_never_write_a_partial_plot(bundle, tmp_path):
    manifest = json.loads((bundle / "manifest.json").read_text())
    copy = shutil.copytree(bundle, tmp_path / "fuzz")
    plots = tmp_path / "plots"
    refused = drawn = 0
    # seeded: the same 240 cases on every run
    # The per-array specs and "meta" itself have their own regression test
    # below; left out here, the seeded sample keeps reaching accepted bundles.
    cases = _mutations(manifest, random.Random(12),
                       lambda t: t != ("meta",) and not (len(t) == 2 and t[0] == "arrays"))
    for label, m in cases:
        (copy / "manifest.json").write_text(json.dumps(m))
        r = invoke("inspect", copy, "--json")
        assert r.exit_code in (0, 2), (label, r.output, r.exception)
        if r.exit_code == 0:
            json.loads(r.stdout)
        if r.exit_code == 2:
            refused += 1
            assert "MODEL" in r.output, (label, r.output)
        if r.exit_code == 2 or drawn < 3:  # plotting costs ~0.3 s: a few accepted cases
            again = invoke("inspect", copy, "--plot", plots)
            assert again.exit_code == r.exit_code, (label, again.output)
            written = sorted(p.name for p in plots.iterdir()) if plots.exists() else []
            assert written == ([] if r.exit_code else sorted(PLOT_NAMES)), label
            drawn += r.exit_code == 0
            shutil.rmtree(plots, ignore_errors=True)
    assert refused > 100 and drawn == 3  # the harness reaches refusals and accepted bundles


def test_unwritable_plot_exits_2_and_keeps_the_directory_as_it_was(bundle, tmp_path):
    out = tmp_path / "plots"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    (out / PLOT_NAMES[-1]).mkdir()  # the last figure cannot replace a directory
    r = invoke("inspect", bundle, "--plot", out)
    assert r.exit_code == 2 and "--plot: cannot write" in r.output, r.output
    assert sorted(p.name for p in out.iterdir()) == sorted(["notes.txt", PLOT_NAMES[-1]])
    assert (out / "notes.txt").read_text() == "mine"


@pytest.mark.parametrize("trail", [("meta",), ("arrays", None)], ids=["meta", "array_spec"])
def test_wrongly_typed_meta_or_array_spec_exits_2(trail, bundle, tmp_path):
    # Regressions the fuzz found: both gave an AttributeError (exit 1) before.
    copy = shutil.copytree(bundle, tmp_path / "bad")
    manifest = json.loads((copy / "manifest.json").read_text())
    node, key = manifest, trail[0]
    if key == "arrays":
        node, key = manifest["arrays"], next(iter(manifest["arrays"]))
    for replacement in (None, "x", -1, [1]):
        node[key] = replacement
        (copy / "manifest.json").write_text(json.dumps(manifest))
        r = invoke("inspect", copy)
        assert r.exit_code == 2 and "MODEL" in r.output, (replacement, r.output, r.exception)
        assert "Traceback" not in r.output


def test_the_world_trained_in_is_shown(bundle, world):
    from gdbn.datasets.world import PAPER_WORLD
    from gdbn.inference.inspection import format_summary, summarise_model

    r = invoke("inspect", bundle, "--json")
    shown = json.loads(r.stdout)["world"]
    assert shown["paper"] is True and shown["channel"]["jamming"] == "gated"
    assert shown["jammers"]["power_w"] == [0.2, 0.5, 1.0]
    assert "world (the paper" in invoke("inspect", bundle).stdout
    # a model trained in another world shows that world's channel and jammer prior
    other = PAPER_WORLD.to_dict()
    other["channel"]["jamming"] = "physical"
    other["jammers"]["radius_m"] = [30.0, 70.0]
    trained = WorldModel(plan=world.plan, motion=world.motion, signal=world.signal,
                         training_={**world.training_, "dataset_config": {
                             **world.training_["dataset_config"], "world": other}})
    summary = summarise_model(trained)
    assert summary["world"]["paper"] is False
    assert summary["world"]["jammers"]["radius_m"] == [30.0, 70.0]
    text = format_summary(summary)
    assert "jamming physical" in text and "radius_m [30.0, 70.0]" in text


def test_a_tampered_world_exits_2_naming_it(bundle, tmp_path):
    copy = tmp_path / "model"
    shutil.copytree(bundle, copy)
    manifest = json.loads((copy / "manifest.json").read_text())
    manifest["meta"]["training"]["dataset_config"]["world"] = {"schema": 1, "colour": "red"}
    (copy / "manifest.json").write_text(json.dumps(manifest))
    r = invoke("inspect", copy)
    assert r.exit_code == 2 and "colour" in r.output
