"""Generated bad input for every CLI entry point, run in process through Typer's CliRunner.

This module owns the generative layer over the parametrised bad-input tests of
``test_cli.py`` and ``test_scenario.py``: hypothesis builds bad scenario files
(JSON and TOML text and raw bytes, mutated from valid random scenarios), bad
run records, bad dataset and bundle directories and bad option values, and
every case must end in exit code 2 with a message naming the offending field
or option: never a traceback, never a hang, nothing left on disk. Every
mutation is known to be invalid, so each case knows which field it broke and
asserts that the message names it. The regression tests at the end pin the
bugs this fuzzing found.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import tempfile
import traceback
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest
import typer.main
import typer.testing
from hypothesis import event, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from gdbn.cli import MAX_FLIGHT_SEED, MAX_SEED, POLICIES, app
from gdbn.datasets.generate import MAX_MISSIONS
from gdbn.datasets.generator import random_scenario
from gdbn.datasets.scenario import (
    MAX_JAMMERS,
    MAX_TARGETS,
    BaseStationConfig,
    ChannelConfig,
    FixedLos,
    JammerConfig,
    ObjectiveConfig,
    Scenario,
    TargetConfig,
    UavConfig,
    _short,
    _toml_dumps,
)
from gdbn.datasets.storage import DATASET_KIND, DATASET_SCHEMA, MANIFEST_NAME, TABLES
from gdbn.inference.records import RunRecord

# At least 500 generated cases per entry point (the done-when); the
# profile in conftest.py derandomises them, so CI runs the same cases every time.
EXAMPLES = 500
FUZZ = settings(max_examples=EXAMPLES, deadline=None)

runner = CliRunner()
NAN, INF = math.nan, math.inf


@pytest.fixture(autouse=True, scope="module")
def _command_built_once():
    # Typer's CliRunner.invoke rebuilds the click command from the app on every
    # call (~6 ms, most of a case's time): here it reuses one build of it.
    command = typer.main.get_command(app)
    build = getattr(typer.testing, "_get_command", typer.main.get_command)
    with pytest.MonkeyPatch.context() as mp:
        # raising=False: on a Typer without this hook the cases only run slower
        mp.setattr(
            typer.testing,
            "_get_command",
            lambda a: command if a is app else build(a),
            raising=False,
        )
        yield


def invoke(*args: Any):
    return runner.invoke(app, [str(a) for a in args])


def assert_usage_error(result, *fields: str | tuple[str, ...]) -> None:
    """Exit code 2, no traceback, and every one of ``fields`` named.

    Each field is a string or a tuple of alternatives (any one of them named).
    """
    out = result.output  # stdout and stderr: the runner mixes them
    if result.exception is not None and not isinstance(result.exception, SystemExit):
        tb = "".join(traceback.format_exception(*result.exc_info))
        pytest.fail(f"uncaught {result.exception!r}:\n{tb}\noutput:\n{out}")
    assert "Traceback" not in out, out
    assert result.exit_code == 2, (result.exit_code, out)
    for field in fields:
        alternatives = (field,) if isinstance(field, str) else field
        assert any(a in out for a in alternatives), (alternatives, out)


@contextmanager
def workdir() -> Iterator[Path]:
    # hypothesis runs many cases per test function: a fresh directory per case,
    # not pytest's function-scoped tmp_path
    with tempfile.TemporaryDirectory(prefix="gdbn-fuzz-") as d:
        yield Path(d)


def tree(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*")}


# ---------------------------------------------------------------------------
# Scenario files: a valid random scenario, mutated in known-invalid ways

BASES = [random_scenario(n, j, seed).to_dict() for n, j, seed in ((1, 0, 0), (3, 1, 1), (5, 2, 2))]
JAMMER = {"position": [10.0, 10.0], "power_w": 1.0}


def _keys(model) -> set[str]:
    return set(model.model_fields) | {f.alias for f in model.model_fields.values() if f.alias}


CONTAINERS = {
    (): _keys(Scenario),
    ("uav",): _keys(UavConfig),
    ("base_station",): _keys(BaseStationConfig),
    ("channel",): _keys(ChannelConfig),
    ("channel", "los"): _keys(FixedLos),  # random scenarios use the fixed LoS model
    ("objective",): _keys(ObjectiveConfig),
    ("targets", 0): _keys(TargetConfig),
    ("jammers", 0): _keys(JammerConfig),
}

# leaf path -> kind of value the schema expects there
LEAVES = {
    ("name",): "name",
    ("seed",): "count",
    ("area_m",): "area",
    ("uav", "altitude_m"): "positive",
    ("uav", "speed_mps"): "positive",
    ("uav", "step_m"): "positive",
    ("base_station", "position"): "point",
    ("base_station", "power_w"): "positive",
    ("channel", "path_loss_exponent"): "positive",
    ("channel", "beta_los_db"): "nonneg",
    ("channel", "beta_nlos_db"): "nonneg",
    ("channel", "sinr_noise_db"): "nonneg",
    ("channel", "noise_power_dbm"): "real",
    ("channel", "sinr_min_db"): "real",
    ("channel", "jamming"): "jamming",
    ("channel", "los", "p_los"): "probability",
    ("objective", "lambda_distance"): "nonneg",
    ("objective", "lambda_interference"): "nonneg",
}
TARGET_LEAVES = {"position": "point", "appear_step": "count", "vanish_step": "optional_count"}
JAMMER_LEAVES = {
    "position": "point",
    "power_w": "positive",
    "radius_m": "positive",
    "velocity_mps": "point",
    "active_from_step": "count",
}
REQUIRED = {"target": ("position",), "jammer": ("position", "power_w")}


def path_text(path: tuple) -> str:
    """The field path as the CLI prints it: ``targets[0].position``."""
    out = ""
    for part in path:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            key = part if part.isprintable() else repr(part)
            out += ("." if out else "") + key
    return out


def problem(path: tuple) -> str:
    """The start of the problem line that names ``path``."""
    return f"  - {path_text(path)}"


def get_in(data: Any, path: tuple) -> Any:
    for part in path:
        data = data[part]
    return data


def set_in(data: Any, path: tuple, value: Any) -> None:
    get_in(data, path[:-1])[path[-1]] = value


def del_in(data: Any, path: tuple) -> None:
    del get_in(data, path[:-1])[path[-1]]


def leaves_of(base: dict) -> dict[tuple, str]:
    out = dict(LEAVES)
    for i in range(len(base["targets"])):
        out.update({("targets", i, k): kind for k, kind in TARGET_LEAVES.items()})
    for i in range(len(base["jammers"])):
        out.update({("jammers", i, k): kind for k, kind in JAMMER_LEAVES.items()})
    return out


def text(max_size: int = 12, min_size: int = 0) -> st.SearchStrategy[str]:
    # no lone surrogates: neither UTF-8 files nor TOML can hold one
    return st.text(st.characters(exclude_categories=("Cs",)), min_size=min_size, max_size=max_size)


def wrong_scalars(toml: bool, none: bool = True) -> st.SearchStrategy[Any]:
    """Values of the wrong type for a number field (ints are fine for a float: lax int->float).

    ``none``: include null (JSON only: TOML has none).
    """
    options = [
        text(),
        st.booleans(),
        st.lists(st.integers(-3, 3), max_size=3),
        st.dictionaries(st.sampled_from("abc"), st.integers(0, 3), max_size=2),
    ]
    if toml:
        options.append(st.dates())  # TOML's own types: a date is no number
    elif none:
        options.append(st.none())
    return st.one_of(options)


NON_FINITE = st.sampled_from([NAN, INF, -INF])
NEGATIVE = st.one_of(st.floats(max_value=-1e-300, allow_nan=False), st.integers(max_value=-1))
FINITE = st.floats(-1e6, 1e6)


def bad_values(kind: str, toml: bool) -> st.SearchStrategy[Any]:
    """Values that are invalid at a leaf of ``kind`` whatever the rest of the scenario."""
    wrong = wrong_scalars(toml)
    if kind == "positive":
        # -0.0 and 0 too: the schema wants > 0
        return st.one_of(
            wrong, NON_FINITE, st.floats(max_value=0.0, allow_nan=False), st.integers(max_value=0)
        )
    if kind == "nonneg":
        return st.one_of(wrong, NON_FINITE, NEGATIVE)
    if kind == "real":
        return st.one_of(wrong, NON_FINITE)
    if kind == "probability":
        return st.one_of(
            wrong,
            NON_FINITE,
            NEGATIVE,
            st.floats(min_value=1.0, exclude_min=True, allow_nan=False),
            st.integers(min_value=2),
        )
    if kind in ("count", "optional_count"):
        # StrictInt: every float is wrong, 1.0 too; None is fine for an optional one
        wrong = wrong_scalars(toml, none=kind == "count")
        return st.one_of(wrong, st.floats(), st.integers(max_value=-1))
    if kind == "name":
        non_str = st.one_of(
            st.integers(), st.floats(), st.booleans(), st.lists(st.integers(), max_size=2)
        )
        too_long = st.text("abcdef xyz", min_size=201, max_size=240)
        return st.one_of(non_str, st.just(""), too_long, *([] if toml else [st.none()]))
    if kind == "jamming":
        return st.one_of(
            text().filter(lambda s: s not in ("gated", "physical")), st.integers(), st.booleans()
        )
    if kind in ("point", "area"):
        bad_element = st.one_of(
            text(), st.booleans(), NON_FINITE, st.lists(st.integers(), max_size=2)
        )
        if kind == "area":  # its sides must be > 0 too
            bad_element = st.one_of(bad_element, st.floats(max_value=0.0, allow_nan=False))
        return st.one_of(
            st.lists(FINITE, max_size=5).filter(lambda xs: len(xs) != 2),
            st.tuples(bad_element, FINITE).map(list),
            st.tuples(FINITE, bad_element).map(list),
            text(),
            st.floats(),
            st.dictionaries(st.sampled_from("xy"), FINITE, max_size=2),
            *([] if toml else [st.none()]),
        )
    if kind == "schema":
        return st.one_of(
            st.integers().filter(lambda v: v != 1),
            st.floats(),  # 1.0 too: the schema is the integer 1
            st.booleans(),
            text(),
            st.lists(st.just(1), max_size=2),
        )
    raise AssertionError(kind)


@st.composite
def field_mutation(draw, base: dict, template: dict, toml: bool, taken: list[tuple]):
    """One schema-level mutation of ``base`` in place; returns the problem line it must raise.

    ``template`` is the unmutated scenario (its shape: which targets and
    jammers exist). ``taken`` holds the paths already mutated: a new one is
    never inside or above them, so every mutation stays visible in the report.
    """

    def free(path: tuple) -> bool:
        return all(path[: len(t)] != t and t[: len(path)] != path for t in taken)

    what = draw(st.sampled_from(["value", "value", "value", "delete", "unknown"]))
    event(f"field mutation: {what}")
    if what == "value":
        kinds = leaves_of(template)
        path = draw(st.sampled_from([p for p in kinds if free(p)]))
        set_in(base, path, draw(bad_values(kinds[path], toml)))
    elif what == "delete":
        required = [("targets",)]
        for name, fields in REQUIRED.items():
            for i in range(len(template[name + "s"])):
                required += [(name + "s", i, f) for f in fields]
        candidates = [p for p in required if free(p)]
        if not candidates:
            return None
        path = draw(st.sampled_from(candidates))
        del_in(base, path)
        taken.append(path)
        return f"{problem(path)}: missing required field"
    else:
        containers = [c for c in CONTAINERS if c[:1] != ("jammers",) or template["jammers"]]
        container = draw(st.sampled_from(containers))
        known = CONTAINERS[container]
        if container[:1] in (("targets",), ("jammers",)):
            container = (container[0], draw(st.integers(0, len(template[container[0]]) - 1)))
        # "schema_" is the field's own name, accepted beside its alias
        key = draw(text(15, 1).filter(lambda k: k not in known and k != "schema_"))
        path = (*container, key)
        if not free(path):
            return None
        get_in(base, container)[key] = draw(st.one_of(FINITE, text(), st.booleans()))
        taken.append(path)
        return f"{problem(path)}: unknown key"
    taken.append(path)
    return problem(path)


def serialise(data: Any, fmt: str) -> bytes:
    if fmt == "json":
        return json.dumps(data).encode("utf-8")
    return _toml_dumps(data).encode("utf-8")


def out_of_area(draw, width: float, height: float) -> list[float]:
    inside = [draw(st.floats(0.0, width)), draw(st.floats(0.0, height))]
    axis = draw(st.integers(0, 1))
    side = (width, height)[axis]
    inside[axis] = draw(
        st.one_of(
            st.floats(min_value=side, max_value=1e300, exclude_min=True),
            st.floats(min_value=-1e300, max_value=-1e-9),
        )
    )
    return inside


DEEP_PLACEHOLDER = "@@deep@@"
DEPTHS = st.sampled_from([1, 2, 100, 500, 800, 900, 950, 990, 1000, 1100, 5000, 100_000])


SCHEMA_CASES = ["fields"] * 4 + [
    "schema",
    "outside",
    "empty_targets",
    "huge",
    "not_live",
    "vanish",
    "step",
]
FILE_CASES = ["utf8", "bom", "truncated", "deep", "deep", "root", "blank", "extension"]


@st.composite
def bad_scenario_files(draw, cases: list[str] = SCHEMA_CASES + FILE_CASES):
    """(file name, raw bytes, fields the message must name) of a known-invalid scenario file.

    ``cases``: the kinds of mutation to draw from: schema-level ones (bad
    fields, cross-field problems) and file-level ones (encoding, syntax, nesting).
    """
    fmt = draw(st.sampled_from(["json", "toml"]))
    toml = fmt == "toml"
    name = f"scenario.{fmt}"
    template = draw(st.sampled_from(BASES))
    data = json.loads(json.dumps(template))  # a deep copy
    width, height = data["area_m"]
    case = draw(st.sampled_from(cases))
    event(f"scenario {fmt}: {case}")
    if case == "fields":
        # 1-3 schema-level problems at once: every one is listed
        taken: list[tuple] = []
        n = draw(st.integers(1, 3))
        expected = [draw(field_mutation(data, template, toml, taken)) for _ in range(n)]
        return name, serialise(data, fmt), [e for e in expected if e]
    if case == "schema":
        if draw(st.booleans()):
            del data["schema"]
            return name, serialise(data, fmt), ["  - schema: missing"]
        data["schema"] = draw(bad_values("schema", toml))
        return name, serialise(data, fmt), ["  - schema: unsupported version"]
    if case == "outside":
        where = [("base_station", "position"), ("uav", "start")]
        where += [("targets", i, "position") for i in range(len(data["targets"]))]
        where += [("jammers", i, "position") for i in range(len(data["jammers"]))]
        path = draw(st.sampled_from(where))
        set_in(data, path, out_of_area(draw, width, height))
        return name, serialise(data, fmt), [f"{problem(path)}: position"]
    if case == "empty_targets":
        data["targets"] = []
        return name, serialise(data, fmt), ["  - targets: at least one target is required"]
    if case == "huge":
        key, limit, item = draw(
            st.sampled_from(
                [("targets", MAX_TARGETS, data["targets"][0]), ("jammers", MAX_JAMMERS, JAMMER)]
            )
        )
        data[key] = [item] * (limit + draw(st.integers(1, 3000)))
        return name, serialise(data, fmt), [f"  - {key}: at most {limit} entries"]
    if case == "not_live":
        for t in data["targets"]:
            t["appear_step"] = draw(st.integers(1, 10**6))
        return name, serialise(data, fmt), ["  - targets: at least one target must be live"]
    if case == "vanish":
        i = draw(st.integers(0, len(data["targets"]) - 1))
        appear = draw(st.integers(0, 50))
        data["targets"][i]["appear_step"] = appear
        data["targets"][i]["vanish_step"] = draw(st.integers(0, appear))
        return name, serialise(data, fmt), [f"  - targets[{i}].vanish_step: must be greater"]
    if case == "step":
        data["uav"]["step_m"] = draw(
            st.floats(min_value=0.5 * min(width, height), max_value=1e300, exclude_min=True)
        )
        return name, serialise(data, fmt), ["  - uav.step_m: must be at most half"]
    if case == "utf8":
        raw = serialise(data, fmt)  # ASCII: any byte below stays invalid UTF-8
        bad = draw(
            st.sampled_from(
                [
                    b"\xff",
                    b"\xfe\xff",
                    b"\x80",
                    b"\xc3(",
                    b"\xc0\xaf",
                    b"\xed\xa0\x80",
                    b"\xf8\x88\x80\x80\x80",
                ]
            )
        )
        at = draw(st.integers(0, len(raw)))
        return name, raw[:at] + bad + raw[at:], ["  - <file>: not valid UTF-8"]
    if case == "bom":
        return name, b"\xef\xbb\xbf" + serialise(data, fmt), ["  - <file>: invalid"]
    if case == "truncated":
        raw = serialise(data, fmt)
        if fmt == "json":
            at = draw(st.integers(0, len(raw) - 1))  # no strict prefix of an object is JSON
        else:
            # a TOML prefix cut at a line end may be valid; cut after "key = " never is
            ends = [i + 3 for i in range(len(raw)) if raw[i : i + 3] == b" = "]
            at = draw(st.sampled_from(ends))
        return name, raw[:at], ["  - <file>: invalid"]
    if case == "deep":
        # shallow enough to reach the schema, or deeper than the parsers allow
        # (about 1000 levels less the stack in use)
        depth = draw(st.one_of(st.integers(1, 2000), DEPTHS))
        brackets = draw(st.sampled_from(["[]", "{}"]))
        if brackets == "[]":
            nested = "[" * depth + "]" * depth
        else:
            key = '{"a": ' if fmt == "json" else "{a = "
            nested = key * depth + "{}" + "}" * depth
        if draw(st.booleans()):
            leaves = leaves_of(data)
            path = draw(st.sampled_from(sorted(leaves, key=str)))
        else:
            path = (draw(st.sampled_from(["x", "deep"])),)
        set_in(data, path, DEEP_PLACEHOLDER)
        raw = serialise(data, fmt).replace(f'"{DEEP_PLACEHOLDER}"'.encode(), nested.encode())
        return name, raw, [(problem(path), "  - <file>: nesting too deep")]
    if case == "root":
        value = draw(
            st.one_of(
                st.lists(st.integers(), max_size=3), st.integers(), text(), st.none(), st.booleans()
            )
        )
        return "scenario.json", json.dumps(value).encode(), ["  - <root>: expected a table/object"]
    if case == "blank":
        raw = draw(st.sampled_from([b"", b" ", b"\n\n", b"\t"]))
        return name, raw, ["  - <file>: invalid JSON" if fmt == "json" else "  - schema: missing"]
    if case == "extension":
        suffix = draw(st.sampled_from(["", ".yaml", ".yml", ".txt", ".jsn", ".json5", ".tom"]))
        return f"scenario{suffix}", serialise(data, fmt), ["  - <file>: unknown extension"]
    raise AssertionError(case)


def write_case(root: Path, name: str, raw: bytes) -> Path:
    path = root / name
    path.write_bytes(raw)
    return path


@pytest.mark.parametrize("cases", [SCHEMA_CASES, FILE_CASES], ids=["schema", "file"])
@FUZZ
@given(data=st.data())
def test_scenario_check_names_the_bad_field(cases, data):
    name, raw, expected = data.draw(bad_scenario_files(cases))
    with workdir() as root:
        result = invoke("scenario", "check", write_case(root, name, raw))
        assert tree(root) == {name}
    if "nesting too deep" in result.output:
        event("refused by the parser: nesting too deep")
    assert_usage_error(result, *expected)


def test_the_mutated_scenarios_start_valid():
    # every problem a case reports is one its mutation made
    with workdir() as root:
        for i, base in enumerate(BASES):
            for fmt in ("json", "toml"):
                result = invoke(
                    "scenario", "check", write_case(root, f"s{i}.{fmt}", serialise(base, fmt))
                )
                assert result.exit_code == 0, result.output


# ---------------------------------------------------------------------------
# Option values

# strings that Typer's int options refuse. Typer (0.29: pydantic) takes " 5 ", "+5",
# "1_000" and integral decimals ("2.0", "-0.0") as ints: none of those is drawn.
NOT_INTS = st.one_of(
    st.from_regex(r"[A-Za-z][A-Za-z0-9_.]{0,8}", fullmatch=True),
    # "2.0" -> "2.01", "1e+20" -> "1e+201" (Typer refuses exponents)
    st.floats().map(lambda x: repr(x) + ("1" if math.isfinite(x) and x.is_integer() else "")),
    st.sampled_from(["", " ", "1.5", "1e3", "0x10", "ten", "--", "1 2", "٣x"]),
)


def bad_int(low: int | None, high: int | None) -> st.SearchStrategy[int]:
    options = []
    if low is not None:
        options.append(st.integers(max_value=low - 1))
    if high is not None:
        options.append(st.integers(min_value=high + 1))
    return st.one_of(options)


def manifest_bytes(objects: st.SearchStrategy, *scalars: st.SearchStrategy):
    """Bytes of a bad JSON manifest: junk, deep nesting, a non-object, or a bad object."""
    return st.one_of(
        st.binary(max_size=64),
        st.just(b"[" * 100_000),
        st.one_of(st.lists(st.integers()), *scalars, text()).map(
            lambda v: json.dumps(v).encode()
        ),
        objects.map(lambda d: json.dumps(d).encode()),
    )


def unknown_option(known: set[str]) -> st.SearchStrategy[str]:
    return st.from_regex(r"--[a-z][a-z-]{0,10}", fullmatch=True).filter(
        lambda o: o not in known and o != "--help"
    )


@st.composite
def bad_option(
    draw, ints: dict[str, tuple[int | None, int | None, tuple[str, ...]]], known: set[str]
):
    """(arguments, names the message must hold one of) for a bad option.

    A value out of range, a value that is no integer, or an unknown option.
    """
    what = draw(st.sampled_from(["range", "range", "not_int", "unknown"]))
    if what == "unknown":
        option = draw(unknown_option(known))
        return [option], (option,)
    option = draw(st.sampled_from(sorted(ints)))
    low, high, names = ints[option]
    if what == "range":
        return [option, draw(bad_int(low, high))], names
    return [option, draw(NOT_INTS)], (f"'{option}'",)


@st.composite
def bad_out_file(draw, root: Path, suffixes: tuple[str, ...]) -> Path:
    what = draw(st.sampled_from(["suffix", "parent", "directory"]))
    if what == "suffix":
        stem = draw(st.from_regex(r"[a-z]{1,8}", fullmatch=True))
        suffix = draw(st.sampled_from(["", ".yaml", ".txt", ".png", ".json.bak", ".tom", ".jsonl"]))
        if suffix in suffixes:
            suffix = ".bak"
        return root / f"{stem}{suffix}"
    if what == "parent":
        return root / "no" / "such" / f"dir{suffixes[0]}"
    path = root / f"taken{draw(st.sampled_from(suffixes))}"
    path.mkdir()
    return path


@FUZZ
@given(data=st.data())
def test_scenario_random_bad_arguments(data):
    with workdir() as root:
        out = root / "s.json"
        args = ["--regions", 3, "--jammers", 1, "--seed", 0, "--out", out]
        if data.draw(st.integers(0, 3)) == 0:
            out = data.draw(bad_out_file(root, (".json", ".toml")))
            args[-1], names = out, ("--out",)
        else:
            extra, names = data.draw(
                bad_option(
                    {
                        "--regions": (1, 200, ("n_regions", "--regions")),
                        "--jammers": (0, 50, ("n_jammers", "--jammers")),
                        "--seed": (0, 2**63 - 1, ("seed", "--seed")),
                    },
                    {"--regions", "--jammers", "--seed", "--out"},
                )
            )
            args += extra
        before = tree(root)
        result = invoke("scenario", "random", *args)
        assert tree(root) == before  # nothing written, no temporary file left
    assert_usage_error(result, names)


GENERATE_INTS = {
    "--missions": (1, MAX_MISSIONS, ("--missions", "missions")),
    "--regions": (1, 200, ("--regions",)),
    "--jammers": (0, 50, ("--jammers",)),
    "--seed": (0, MAX_SEED, ("--seed",)),
    "--shard-size": (1, None, ("--shard-size",)),
    "--workers": (1, None, ("--workers",)),
}


@FUZZ
@given(data=st.data())
def test_generate_bad_arguments(data):
    with workdir() as root:
        out = root / "data"
        args = ["--missions", 1, "--regions", 1, "--jammers", 0, "--workers", 1, "--out", out]
        what = data.draw(st.sampled_from(["option"] * 4 + ["missing", "both", "file", "foreign"]))
        event(what)
        if what == "option":
            extra, names = data.draw(
                bad_option(
                    GENERATE_INTS, set(GENERATE_INTS) | {"--out", "--scheduler", "--progress"}
                )
            )
            args += extra
        elif what == "missing":
            option = data.draw(st.sampled_from(["--missions", "--out"]))
            i = args.index(option)
            del args[i : i + 2]
            names = (f"Missing option '{option}'",)
        elif what == "both":
            args += ["--scheduler", data.draw(st.sampled_from(["tcp://127.0.0.1:1", "x", ""]))]
            names = ("--workers and --scheduler",)
        elif what == "file":
            out.write_bytes(data.draw(st.binary(max_size=20)))
            names = ("--out",)
        else:
            out.mkdir()
            manifest = data.draw(
                st.one_of(
                    st.binary(max_size=40),
                    st.dictionaries(
                        st.sampled_from(["kind", "schema", "config"]),
                        st.one_of(text(), st.integers()),
                        max_size=3,
                    )
                    .filter(lambda d: d.get("kind") != DATASET_KIND)
                    .map(lambda d: json.dumps(d).encode()),
                )
            )
            (out / MANIFEST_NAME).write_bytes(manifest)
            names = ("--out",)
        before = tree(root)
        result = invoke("generate", *args)
        assert tree(root) == before  # no dataset directory, no table directories
    assert_usage_error(result, names)


def dataset_manifests() -> st.SearchStrategy[bytes]:
    """Bytes of a manifest.json that no dataset reader may accept."""
    entry = {"path": "missions/part-00000.parquet", "rows": 1, "bytes": 10, "sha256": "0" * 64}
    good_shard = {t: dict(entry, path=f"{t}/part-00000.parquet") for t in TABLES}
    header = {"kind": DATASET_KIND, "schema": DATASET_SCHEMA}

    def shard_without(key: str) -> dict:
        return {t: {k: v for k, v in e.items() if k != key} for t, e in good_shard.items()}

    def outside(path: str) -> dict:
        return {t: dict(e, path=path) for t, e in good_shard.items()}

    objects = st.one_of(
        st.dictionaries(st.sampled_from(["kind", "schema", "shards"]), st.integers(), max_size=3),
        st.builds(dict, kind=text().filter(lambda k: k != DATASET_KIND)),
        st.builds(
            lambda s: {**header, "schema": s},
            st.one_of(st.integers().filter(lambda v: v != DATASET_SCHEMA), st.booleans(), text()),
        ),
        st.builds(
            lambda s: {**header, "shards": s},
            st.one_of(st.just([]), st.integers(), text(), st.just({})),
        ),
        st.builds(
            lambda k: {**header, "shards": [shard_without(k)]},
            st.sampled_from(["path", "rows", "bytes", "sha256"]),
        ),
        st.builds(
            lambda p: {**header, "shards": [outside(p)]},
            st.sampled_from(["/etc/passwd", "../x.parquet", "a/../../b.parquet"]),
        ),
        # listed but missing shards
        st.just({**header, "shards": [good_shard]}),
    )
    return manifest_bytes(objects, st.integers())


@FUZZ
@given(data=st.data())
def test_train_bad_arguments(data):
    with workdir() as root:
        dataset, out = root / "data", root / "model"
        dataset.mkdir()
        (dataset / MANIFEST_NAME).write_bytes(b"{}")
        args = ["--data", dataset, "--out", out]
        what = data.draw(
            st.sampled_from(
                ["seed", "missing", "data", "manifest", "manifest", "out_file", "out_foreign"]
            )
        )
        event(what)
        if what == "seed":
            extra, names = data.draw(
                bad_option(
                    {"--seed": (0, MAX_SEED, ("--seed",))},
                    {"--seed", "--data", "--out", "--progress"},
                )
            )
            args += extra
        elif what == "missing":
            option = data.draw(st.sampled_from(["--data", "--out"]))
            i = args.index(option)
            del args[i : i + 2]
            names = (f"Missing option '{option}'",)
        elif what == "data":
            where = data.draw(st.sampled_from(["missing", "file", "empty"]))
            if where == "missing":
                args[1] = root / "nope"
            elif where == "file":
                args[1] = root / "file"
                args[1].write_text("x")
            else:  # a directory without manifest.json
                (dataset / MANIFEST_NAME).unlink()
            names = ("--data",)
        elif what == "manifest":
            (dataset / MANIFEST_NAME).write_bytes(data.draw(dataset_manifests()))
            names = ("--data",)
        elif what == "out_file":
            out.write_text("x")
            names = ("--out",)
        else:
            out.mkdir()
            (out / "notes.txt").write_text("mine")
            names = ("--out",)
        before = tree(root)
        result = invoke("train", *args)
        assert tree(root) == before
    assert_usage_error(result, names)


FLY_INTS = {"--seed": (0, MAX_FLIGHT_SEED, ("--seed",))}
FLY_OPTIONS = {"--scenario", "--out", "--policy", "--plot", "--seed", "--model"}


def bundle_manifests() -> st.SearchStrategy[bytes]:
    """Bytes of a model-bundle manifest.json that no bundle reader may accept."""
    from gdbn.bundle import BUNDLE_SCHEMA_VERSION
    from gdbn.models.world import WORLD_MODEL_KIND

    header = {"bundle_schema": BUNDLE_SCHEMA_VERSION, "kind": WORLD_MODEL_KIND}
    objects = st.one_of(
        st.dictionaries(
            st.sampled_from(["bundle_schema", "kind", "arrays"]), st.integers(), max_size=3
        ),
        st.builds(
            lambda s: {**header, "bundle_schema": s},
            st.one_of(st.integers().filter(lambda v: v != 1), text()),
        ),
        st.builds(lambda k: {**header, "kind": k}, text().filter(lambda k: k != WORLD_MODEL_KIND)),
        st.builds(
            lambda f: {**header, "arrays_file": f},
            st.one_of(
                st.sampled_from(
                    ["", "../arrays.safetensors", "/etc/passwd", "missing.safetensors"]
                ),
                st.integers(),
            ),
        ),
        st.builds(
            lambda h: {**header, "arrays_file": "manifest.json", "arrays_sha256": h},
            st.from_regex(r"[0-9a-f]{64}", fullmatch=True),
        ),
    )
    return manifest_bytes(objects)


@FUZZ
@given(data=st.data())
def test_fly_bad_arguments_and_files(data):
    with workdir() as root:
        scenario, out = root / "scenario.json", root / "run.json"
        scenario.write_bytes(serialise(BASES[1], "json"))
        args = ["--scenario", scenario, "--out", out]
        what = data.draw(
            st.sampled_from(
                ["scenario"] * 3 + ["option", "policy", "out", "plot", "missing", "model", "bundle"]
            )
        )
        event(what)
        if what == "scenario":
            name, raw, names = data.draw(bad_scenario_files())
            args[1] = write_case(root, name, raw)
            expected = names
        elif what == "option":
            extra, names = data.draw(bad_option(FLY_INTS, FLY_OPTIONS))
            args += extra
            expected = [names]
        elif what == "policy":
            args += ["--policy", data.draw(text(12).filter(lambda p: p not in POLICIES))]
            expected = ["--policy"]
        elif what == "out":
            args[3] = data.draw(bad_out_file(root, (".json",)))
            expected = ["--out"]
        elif what == "plot":
            args += ["--plot", data.draw(bad_out_file(root, (".png",)))]
            expected = ["--plot"]
        elif what == "missing":
            option = data.draw(st.sampled_from(["--scenario", "--out"]))
            i = args.index(option)
            del args[i : i + 2]
            expected = [f"Missing option '{option}'"]
        elif what == "model":
            args += ["--policy", "bai"]
            model = data.draw(st.sampled_from([None, root / "nope", scenario]))
            if model is not None:
                args += ["--model", model]
            expected = ["--model"]
        else:
            bundle = root / "bundle"
            bundle.mkdir()
            if data.draw(st.integers(0, 9)):  # else: no manifest.json at all
                (bundle / "manifest.json").write_bytes(data.draw(bundle_manifests()))
            args += ["--policy", "bai", "--model", bundle]
            expected = ["--model"]
        before = tree(root)
        result = invoke("fly", *args)
        assert tree(root) == before  # no run record, no plot
    assert_usage_error(result, *expected)


# ---------------------------------------------------------------------------
# Run records for `gdbn diagnose`


def valid_run() -> dict:
    trackers = [
        {
            "tracker": k,
            "xy": [[300.0 + k + i, 500.0 - i] for i in range(8)],
            "radius_m": [50.0] * 8,
            "power_w": [0.2, 1.0] * 4,
            "log_weights": [-2.0 - 0.1 * i for i in range(8)],
            "history": [{"step": 3, "mean": [300.0, 500.0], "ess": 6.5}],
        }
        for k in range(2)
    ]
    rec = RunRecord(
        policy="bai",
        scenario="s",
        seed=0,
        visited=[0],
        trajectory=[(0.0, 0.0), (1.0, 0.0)],
        sinr_db=[30.0, None],
        jammed=[False, True],
        total_interference_w=0.0,
        jammed_steps=1,
        path_length_m=1.0,
        completion_time_s=0.1,
        wall_time_s=0.0,
        extra={"posterior": {"trackers": trackers}},
    )
    return rec.to_dict()


VALID_RUN = valid_run()
RUN_LEAVES = {
    ("policy",): st.one_of(st.just(""), st.integers(), st.none(), st.lists(text(), max_size=2)),
    ("scenario",): st.one_of(st.integers(), st.floats(), st.none(), st.booleans()),
    ("seed",): st.one_of(st.integers(max_value=-1), st.floats(), text(), st.booleans()),
    ("visited",): st.one_of(
        st.lists(st.integers(max_value=-1), min_size=1, max_size=3), text(), st.integers()
    ),
    ("trajectory",): st.one_of(text(), st.just([[0.0]]), st.just([[0.0, 1.0, 2.0]])),
    ("sinr_db",): st.one_of(
        st.lists(FINITE, max_size=5).filter(lambda v: len(v) != 2),
        st.just([NAN, 1.0]),
        st.just([INF, None]),
        st.just(["x", 1.0]),
    ),
    ("jammed",): st.one_of(
        st.lists(st.booleans(), max_size=5).filter(lambda v: len(v) != 2),
        st.just([0, 1]),
        st.just(["yes", False]),
    ),
    ("total_interference_w",): st.one_of(NEGATIVE, NON_FINITE, text(), st.none()),
    ("jammed_steps",): st.one_of(st.integers(max_value=-1), st.floats(), text()),
    ("path_length_m",): st.one_of(NEGATIVE, NON_FINITE, text()),
    ("completion_time_s",): st.one_of(NEGATIVE, NON_FINITE, st.booleans()),
    ("wall_time_s",): st.one_of(NEGATIVE, NON_FINITE, st.none()),
    ("schema",): st.one_of(
        st.integers().filter(lambda v: v != 1), st.floats(), text(), st.booleans()
    ),
    ("complete",): st.one_of(st.integers(), text(), st.none()),
    ("missed",): st.one_of(st.just([1.5]), text(), st.integers()),
    ("dropped_observations",): st.one_of(st.integers(max_value=-1), st.floats()),
    ("versions",): st.one_of(st.just({"gdbn": 1}), st.lists(text(), max_size=2), text()),
    ("extra",): st.one_of(st.lists(st.integers(), max_size=2), text(), st.integers()),
    ("jammer_estimates",): st.one_of(st.just([{"position": [1.0, 2.0]}]), text()),
    ("detections",): st.one_of(st.just([{"step": -1, "position": [0.0, 0.0]}]), text()),
}
TRACKER_LEAVES = {
    "xy": st.one_of(
        st.just([[1.0]] * 8),
        st.just([[NAN, 1.0]] * 8),
        st.just([[1.0, 2.0]] * 3),
        text(),
        st.just([]),
    ),
    "radius_m": st.one_of(
        st.just([0.0] * 8), st.just([-1.0] * 8), st.just([50.0] * 3), st.just([INF] * 8), text()
    ),
    "power_w": st.one_of(st.just([0.0] * 8), st.just([NAN] * 8), st.just([1.0] * 9), text()),
    "log_weights": st.one_of(
        st.just([]),
        st.just([NAN] * 8),
        st.just([INF] + [0.0] * 7),
        st.just([-INF] * 8),
        st.just(["w"] * 8),
        st.integers(),
    ),
    "history": st.one_of(
        st.just([{"step": -1, "mean": [1.0, 2.0], "ess": 1.0}]),
        st.just([{"step": 1, "mean": [1.0], "ess": 1.0}]),
        st.just([{"step": 1}]),
        st.just([3]),
        text(),
    ),
}


@st.composite
def bad_run_files(draw):
    """(raw bytes, fields the message must name) of a run record `gdbn diagnose` must refuse."""
    data = json.loads(json.dumps(VALID_RUN))
    case = draw(
        st.sampled_from(
            ["field"] * 4
            + ["tracker"] * 3
            + ["delete", "unknown", "posterior", "utf8", "truncated", "deep", "root"]
        )
    )
    event(f"run record: {case}")
    if case == "field":
        path = draw(st.sampled_from(sorted(RUN_LEAVES)))
        data[path[0]] = draw(RUN_LEAVES[path])
        # a list of the wrong length is reported by name, without a path prefix
        return json.dumps(data).encode(), [(problem(path), f"  - {path[0]}:")]
    if case == "tracker":
        k = draw(st.integers(0, 1))
        key = draw(st.sampled_from(sorted(TRACKER_LEAVES)))
        data["extra"]["posterior"]["trackers"][k][key] = draw(TRACKER_LEAVES[key])
        return json.dumps(data).encode(), [f"  - extra.posterior.trackers[{k}].{key}"]
    if case == "delete":
        key = draw(
            st.sampled_from(
                [
                    "policy",
                    "scenario",
                    "seed",
                    "visited",
                    "trajectory",
                    "sinr_db",
                    "jammed",
                    "total_interference_w",
                    "jammed_steps",
                    "path_length_m",
                    "completion_time_s",
                    "wall_time_s",
                ]
            )
        )
        del data[key]
        return json.dumps(data).encode(), [f"  - {key}: missing required field"]
    if case == "unknown":
        key = draw(text(12, 1).filter(lambda k: k not in VALID_RUN and k != "schema_"))
        data[key] = draw(st.one_of(FINITE, text()))
        return json.dumps(data).encode(), [f"{problem((key,))}: unknown key"]
    if case == "posterior":
        what = draw(st.sampled_from(["no_extra", "not_dict", "trackers", "tracker"]))
        if what == "no_extra":
            del data["extra"]
            expected = "  - extra.posterior.trackers"
        elif what == "not_dict":
            data["extra"]["posterior"] = draw(
                st.one_of(st.integers(), text(), st.lists(st.integers(), max_size=2))
            )
            expected = "  - extra.posterior:"
        elif what == "trackers":
            data["extra"]["posterior"]["trackers"] = draw(
                st.one_of(st.just([]), st.integers(), text(), st.just({}))
            )
            expected = "  - extra.posterior.trackers"
        else:
            k = draw(st.integers(0, 1))
            data["extra"]["posterior"]["trackers"][k] = draw(
                st.one_of(st.integers(), text(), st.none(), st.just({}), st.just([1, 2]))
            )
            expected = f"  - extra.posterior.trackers[{k}]"
        return json.dumps(data).encode(), [expected]
    if case == "utf8":
        raw = json.dumps(data).encode()
        at = draw(st.integers(0, len(raw)))
        bad = draw(st.sampled_from([b"\xff", b"\x80", b"\xc3(", b"\xed\xa0\x80"]))
        return raw[:at] + bad + raw[at:], ["  - <file>: not valid UTF-8"]
    if case == "truncated":
        raw = json.dumps(data).encode()
        return raw[: draw(st.integers(0, len(raw) - 1))], ["  - <file>: invalid JSON"]
    if case == "deep":
        depth = draw(st.one_of(st.integers(1, 2000), DEPTHS))
        key = draw(st.sampled_from(["policy", "scenario", "extra"]))  # [] is wrong for each
        data[key] = DEEP_PLACEHOLDER
        raw = json.dumps(data).replace(f'"{DEEP_PLACEHOLDER}"', "[" * depth + "]" * depth)
        return raw.encode(), [(f"  - {key}", "  - <file>: nesting too deep")]
    value = draw(st.one_of(st.lists(st.integers(), max_size=3), st.integers(), text(), st.none()))
    return json.dumps(value).encode(), ["  - <root>:"]


@FUZZ
@given(data=st.data())
def test_diagnose_bad_run_records(data):
    with workdir() as root:
        run = root / "RUN.json"
        args: list[Any] = [run]
        what = data.draw(st.sampled_from(["file"] * 8 + ["plot", "path"]))
        event(what)
        if what == "file":
            raw, expected = data.draw(bad_run_files())
            run.write_bytes(raw)
        elif what == "plot":
            run.write_text(json.dumps(VALID_RUN))
            args += ["--plot", data.draw(bad_out_file(root, (".png",)))]
            expected = ["--plot"]
        else:
            path = data.draw(st.sampled_from([root / "missing.json", root, root / "sub", "."]))
            (root / "sub").mkdir()
            args = [path]
            expected = ["RUN: invalid run record", "<file>"]
        before = tree(root)
        result = invoke("diagnose", *args)
        assert tree(root) == before  # no pair plot
    assert_usage_error(result, *expected)


@FUZZ
@given(data=st.data())
def test_demo_bad_arguments(data):
    with workdir() as root:
        out = root / "demo"
        extra, names = data.draw(
            bad_option(
                {
                    "--missions": (1, None, ("--missions",)),
                    "--seed": (0, MAX_FLIGHT_SEED, ("--seed",)),
                    "--workers": (1, None, ("--workers",)),
                },
                {"--missions", "--seed", "--workers", "--out"},
            )
        )
        result = invoke("demo", "--out", out, *extra)
        assert tree(root) == set()
    assert_usage_error(result, names)


# ---------------------------------------------------------------------------
# gdbn evaluate: suite files mutated in known-invalid ways, and bad options

SUITE = {
    "schema": 1,
    "name": "fz",
    "policies": ["expert"],
    "seeds_per_point": 2,
    "episode": None,
    "checks": [{"policy": "expert", "metric": "complete", "op": ">=", "value": 1.0}],
    "points": [
        {"name": "a", "sweep": "regions", "regions": 3, "jammers": 1},
        {"name": "b", "sweep": "regions", "regions": 4, "jammers": 1},
    ],
}
SUITE_KEYS = ("schema", "name", "policies", "seeds_per_point", "seed_base", "agent", "qlearning",
              "episode", "checks", "points", "description")
POINT_INTS = {"regions": (1, 200), "jammers": (0, 50)}


@st.composite
def bad_suites(draw):
    """(TOML bytes, names the message must hold one of) for an invalid suite."""
    import tomli_w

    suite = json.loads(json.dumps({k: v for k, v in SUITE.items() if v is not None}))
    what = draw(st.sampled_from([
        "unknown_top", "missing", "seeds", "policy", "point_int", "point_unknown",
        "point_missing", "duplicate", "episode", "metric", "qlearning", "agent", "schema",
        "files", "bytes", "toml", "deep",
    ]))
    if what == "unknown_top":
        key = draw(st.from_regex(r"[a-z][a-z_]{0,10}", fullmatch=True).filter(
            lambda k: k not in SUITE_KEYS and k != "base_dir"))
        suite[key] = draw(st.one_of(st.integers(), text(), st.booleans()))
        names = (key,)
    elif what == "missing":
        key = draw(st.sampled_from(["name", "policies", "points"]))
        del suite[key]
        names = (key,)
    elif what == "seeds":
        suite["seeds_per_point"] = draw(st.one_of(
            st.integers(max_value=0), st.integers(min_value=1001), text(min_size=1),
            st.floats(allow_nan=False, allow_infinity=False), st.booleans(),
            st.lists(st.integers(), max_size=3)))
        names = ("seeds_per_point",)
    elif what == "policy":
        bad = draw(text(min_size=1).filter(lambda p: p not in POLICIES))
        suite["policies"] = ["expert", bad]
        names = ("policies[1]",)
    elif what == "point_int":
        k = draw(st.integers(0, 1))
        key = draw(st.sampled_from(sorted(POINT_INTS)))
        low, high = POINT_INTS[key]
        suite["points"][k][key] = draw(st.one_of(
            bad_int(low, high), text(min_size=1), st.floats(allow_nan=False,
                                                            allow_infinity=False)))
        names = (f"points[{k}].{key}",)
    elif what == "point_unknown":
        k = draw(st.integers(0, 1))
        key = draw(st.from_regex(r"[a-z][a-z_]{0,10}", fullmatch=True).filter(
            lambda x: x not in {"name", "sweep", "regions", "jammers", "seeds", "files", "x"}))
        suite["points"][k][key] = 1
        names = (f"points[{k}].{key}",)
    elif what == "point_missing":
        k = draw(st.integers(0, 1))
        key = draw(st.sampled_from(["regions", "jammers", "name"]))
        del suite["points"][k][key]
        names = (f"points[{k}]",)
    elif what == "duplicate":
        suite["points"][1]["name"] = "a"
        names = ("points",)
    elif what == "episode":
        suite["policies"] = ["expert", "bai"]
        suite["episode"] = {"point": draw(st.from_regex(r"[a-z][a-z0-9]{1,6}", fullmatch=True))}
        names = ("episode.point",)
    elif what == "metric":
        bad = draw(st.from_regex(r"[a-z_]{1,12}", fullmatch=True).filter(
            lambda m: m not in {"complete", "detections", "jammed_steps"}))
        suite["checks"][0]["metric"] = bad + "_x"
        names = ("checks[0].metric",)
    elif what == "qlearning":
        key = draw(st.from_regex(r"[a-z][a-z_]{0,10}", fullmatch=True))
        suite["qlearning"] = {key + "_zz": 1}
        names = ("qlearning",)
    elif what == "agent":
        suite["agent"] = {"n_particles": draw(st.one_of(
            st.integers(max_value=9), st.integers(min_value=100_001), text(min_size=1)))}
        names = ("agent.n_particles",)
    elif what == "schema":
        suite["schema"] = draw(st.one_of(st.integers().filter(lambda v: v != 1), text(),
                                         st.floats(allow_nan=False, allow_infinity=False)))
        names = ("schema",)
    elif what == "files":
        k = draw(st.integers(0, 1))
        suite["points"][k] = {"name": suite["points"][k]["name"],
                              "files": [draw(st.from_regex(r"[a-z]{1,8}", fullmatch=True))
                                        + draw(st.sampled_from([".json", ".toml", ".yaml"]))]}
        names = (f"points[{k}].files[0]",)
    elif what == "bytes":
        raw = tomli_w.dumps(suite).encode()
        cut = draw(st.integers(0, len(raw)))
        return raw[:cut] + b"\xff\xfe" + raw[cut:], ("<file>",)
    elif what == "toml":
        raw = tomli_w.dumps(suite).encode()
        junk = draw(st.sampled_from([b"[[", b"= 1", b"name = ", b'"unterminated', b"[points"]))
        return raw + b"\n" + junk + b"\n", ("<file>",)
    else:  # deep nesting inside a field, or in the document itself
        depth = draw(DEPTHS)
        value = "[" * depth + "1" + "]" * depth
        raw = tomli_w.dumps(suite).replace("seeds_per_point = 2", f"seeds_per_point = {value}")
        return raw.encode(), ("seeds_per_point", "<file>")
    return tomli_w.dumps(suite).encode(), names


@FUZZ
@given(data=st.data())
def test_evaluate_bad_suites_and_arguments(data):
    with workdir() as root:
        suite = root / "suite.toml"
        suite.write_bytes(tomli_w_dumps(SUITE))
        out = root / "out"
        args = ["--suite", suite, "--out", out, "--workers", 1]
        what = data.draw(st.sampled_from(["suite"] * 3 + ["option", "suffix", "out", "model"]))
        if what == "suite":
            raw, names = data.draw(bad_suites())
            suite.write_bytes(raw)
        elif what == "option":
            extra, names = data.draw(bad_option({"--workers": (1, None, ("--workers",))},
                                                {"--suite", "--out", "--model", "--workers",
                                                 "--scheduler", "--progress", "--no-progress"}))
            args = ["--suite", suite, "--out", out, *extra]
        elif what == "suffix":
            name = data.draw(st.from_regex(r"[a-z]{1,8}(\.(json|yaml|txt|tom))?", fullmatch=True))
            args[1], names = name, ("--suite",)
        elif what == "out":
            out.write_text("a file")
            names = ("--out",)
        else:
            args += ["--model", root / data.draw(st.sampled_from(["none", "suite.toml"]))]
            names = ("--model",)
        before = tree(root)
        result = invoke("evaluate", *args)
        assert tree(root) == before, "a refused evaluation left files behind"
    assert_usage_error(result, names)


def tomli_w_dumps(data: dict) -> bytes:
    import tomli_w

    return tomli_w.dumps({k: v for k, v in data.items() if v is not None}).encode()


def test_the_fuzzed_suite_starts_valid(tmp_path):
    from gdbn.inference.evaluation import load_suite

    path = tmp_path / "s.toml"
    path.write_bytes(tomli_w_dumps(SUITE))
    assert [p.name for p in load_suite(path).points] == ["a", "b"]


# ---------------------------------------------------------------------------
# Regressions: the bugs the fuzzing found, one explicit case each


def test_diagnose_on_a_directory_or_dot_exits_2(tmp_path, monkeypatch):
    # was: ValueError ("PosixPath('.') has an empty name") and IsADirectoryError tracebacks
    monkeypatch.chdir(tmp_path)
    for path in (".", tmp_path):
        assert_usage_error(invoke("diagnose", path), "<file>: ", "is a directory")


def test_diagnose_deeply_nested_record_exits_2(tmp_path):
    # was: RecursionError traceback from json.loads
    run = tmp_path / "RUN.json"
    run.write_text("[" * 100_000)
    assert_usage_error(invoke("diagnose", run), "<file>: nesting too deep")


def test_diagnose_names_the_invalid_field(tmp_path):
    # was: only the first line of pydantic's message, "1 validation error for RunRecord"
    run = tmp_path / "RUN.json"
    run.write_text(json.dumps({**VALID_RUN, "jammed_steps": -1, "trajectory": [[0.0, "x"]]}))
    assert_usage_error(invoke("diagnose", run), "  - jammed_steps: ", "  - trajectory[0][1]: ")


@pytest.mark.parametrize(
    "posterior, field",
    [
        (3, "extra.posterior: expected an object"),  # was: AttributeError traceback
        ({"trackers": [{"xy": [[1.0, 2.0]]}]}, "trackers[0].log_weights: missing"),  # KeyError
        (
            {
                "trackers": [
                    {**VALID_RUN["extra"]["posterior"]["trackers"][0], "log_weights": [NAN] * 8}
                ]
            },
            "trackers[0].log_weights: NaN",
        ),
        (
            {
                "trackers": [
                    {**VALID_RUN["extra"]["posterior"]["trackers"][0], "xy": [[1.0, 2.0]] * 3}
                ]
            },
            "trackers[0].xy: expected one entry",
        ),
    ],
)
def test_diagnose_names_the_malformed_posterior_field(tmp_path, posterior, field):
    run = tmp_path / "RUN.json"
    run.write_text(json.dumps({**VALID_RUN, "extra": {"posterior": posterior}}))
    assert_usage_error(invoke("diagnose", run), field)
    assert not (tmp_path / "RUN_pair.png").exists()


def test_plot_errors_name_plot_not_out(tmp_path):
    # was: "--out: expected a file ending in .png" for a bad --plot
    scenario = tmp_path / "s.json"
    scenario.write_bytes(serialise(BASES[0], "json"))
    r = invoke("fly", "--scenario", scenario, "--out", tmp_path / "r.json", "--plot", "x.jpg")
    assert_usage_error(r, "--plot: expected a file ending in .png")
    run = tmp_path / "RUN.json"
    run.write_text(json.dumps(VALID_RUN))
    assert_usage_error(invoke("diagnose", run, "--plot", "x.jpg"), "--plot: expected")


def test_out_file_that_is_a_directory_is_refused_before_flying(tmp_path):
    # was: IsADirectoryError traceback from RunRecord.save after the whole flight
    scenario = tmp_path / "s.json"
    scenario.write_bytes(serialise(BASES[0], "json"))
    (tmp_path / "r.json").mkdir()
    r = invoke("fly", "--scenario", scenario, "--out", tmp_path / "r.json")
    assert_usage_error(r, "--out: ", "is a directory")


def test_flight_seeds_beyond_numpys_32_bit_range_are_refused(tmp_path):
    # was: ValueError "Seed must be between 0 and 2**32 - 1" (or an overflow) mid-flight of bai
    scenario = tmp_path / "s.json"
    scenario.write_bytes(serialise(BASES[0], "json"))
    for seed in (2**32, 2**64, MAX_FLIGHT_SEED + 1):
        r = invoke(
            "fly",
            "--scenario",
            scenario,
            "--out",
            tmp_path / "r.json",
            "--policy",
            "bai",
            "--model",
            tmp_path,
            "--seed",
            seed,
        )
        assert_usage_error(r, "--seed: expected an integer in [0, 2147483647]")
        assert_usage_error(invoke("demo", "--seed", seed, "--out", tmp_path / "d"), "--seed")


def test_generate_seed_beyond_the_dataset_range_names_the_option(tmp_path):
    # was: "seed must be in [0, 9223372036854775807]" from the library, without "--seed"
    r = invoke("generate", "--missions", 1, "--out", tmp_path / "d", "--seed", 2**63)
    assert_usage_error(r, "--seed: expected an integer in [0, 9223372036854775807]")
    assert not (tmp_path / "d").exists()


@pytest.mark.slow
def test_train_on_a_dataset_too_small_for_dictionary_3_exits_2(tmp_path):
    # was: a ValueError traceback from the fit; a jammer-free mission gives Dictionary 2
    # no evasive leg (and Dictionary 3 no jammed step)
    data = tmp_path / "d"
    r = invoke(
        "generate", "--missions", 1, "--regions", 1, "--jammers", 0, "--workers", 1, "--out", data
    )
    assert r.exit_code == 0, r.output
    r = invoke("train", "--data", data, "--out", tmp_path / "m")
    assert_usage_error(r, "--data: ")
    assert not (tmp_path / "m").exists()


def test_train_refuses_a_foreign_out_directory_before_fitting(tmp_path):
    # was: refused by the bundle writer only after the whole fit
    data = tmp_path / "d"
    data.mkdir()
    out = tmp_path / "m"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    assert_usage_error(invoke("train", "--data", data, "--out", out), "--out: ")


def test_bad_dataset_and_bundle_are_refused_before_torch_loads(tmp_path):
    # `train --data` and `fly --model` used to import torch (~2 s) before looking at the files
    empty = tmp_path / "empty"
    empty.mkdir()
    scenario = tmp_path / "s.json"
    scenario.write_bytes(serialise(BASES[0], "json"))
    code = (
        "import sys\n"
        "from typer.testing import CliRunner\n"
        "from gdbn.cli import app\n"
        f"a = CliRunner().invoke(app, ['train', '--data', {str(empty)!r}, '--out', 'm'])\n"
        f"b = CliRunner().invoke(app, ['fly', '--scenario', {str(scenario)!r}, '--out',"
        f" {str(tmp_path / 'r.json')!r}, '--policy', 'bai', '--model', {str(tmp_path / 'x')!r}])\n"
        "print(a.exit_code, b.exit_code, 'torch' in sys.modules)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=tmp_path
    )
    assert out.stdout.split() == ["2", "2", "False"], out.stdout + out.stderr


@pytest.mark.parametrize(
    "patch, expected",
    [
        ({"schema": 1.0}, "schema: unsupported version 1.0"),  # was: accepted
        ({"fixed": 1}, "  - fixed: unknown key"),  # was: "<root>: unknown key"
        ({"uav": {"elevation": 2}}, "  - uav.elevation: unknown key"),  # was: "uav: unknown key"
        ({"a\nb": 1}, "  - 'a\\nb': unknown key"),  # a key with a newline is quoted
    ],
)
def test_scenario_fields_are_named_exactly(tmp_path, patch, expected):
    path = tmp_path / "s.json"
    path.write_text(json.dumps({**BASES[0], **patch}))
    assert_usage_error(invoke("scenario", "check", path), expected)


def test_json_nan_names_the_field(tmp_path):
    # was: "<file>: non-finite number NaN is not allowed", without the field
    path = tmp_path / "s.json"
    data = json.loads(json.dumps(BASES[0]))
    data["uav"]["altitude_m"] = NAN
    data["targets"][0]["position"] = [1.0, -INF]
    path.write_text(json.dumps(data))
    assert_usage_error(
        invoke("scenario", "check", path),
        "  - uav.altitude_m: Input should be a finite number",
        "  - targets[0].position[1]: Input should be a finite number",
    )


def test_short_survives_structures_too_deep_to_repr():
    deep: list = []
    for _ in range(100_000):
        deep = [deep]
    assert "nested too deep" in _short(deep)


# Found by this fuzzing in the dataset and bundle readers (regression tests).


def test_train_on_a_manifest_with_a_numeric_shard_path_exits_2(tmp_path):
    data = tmp_path / "d"
    data.mkdir()
    entry = {"path": 5, "rows": 1, "bytes": 1, "sha256": "0" * 64}
    manifest = {
        "kind": DATASET_KIND,
        "schema": DATASET_SCHEMA,
        "shards": [{t: entry for t in TABLES}],
    }
    (data / MANIFEST_NAME).write_text(json.dumps(manifest))
    result = invoke("train", "--data", data, "--out", tmp_path / "m")
    if result.exception is not None and not isinstance(result.exception, SystemExit):
        raise result.exception
    assert_usage_error(result, "--data")


def test_fly_with_a_bundle_naming_a_nul_arrays_file_exits_2(tmp_path):
    from gdbn.bundle import BUNDLE_SCHEMA_VERSION
    from gdbn.models.world import WORLD_MODEL_KIND

    scenario = tmp_path / "s.json"
    scenario.write_bytes(serialise(BASES[0], "json"))
    bundle = tmp_path / "b"
    bundle.mkdir()
    manifest = {
        "bundle_schema": BUNDLE_SCHEMA_VERSION,
        "kind": WORLD_MODEL_KIND,
        "arrays_file": "a\u0000b",
    }
    (bundle / "manifest.json").write_text(json.dumps(manifest))
    result = invoke(
        "fly",
        "--scenario",
        scenario,
        "--out",
        tmp_path / "r.json",
        "--policy",
        "bai",
        "--model",
        bundle,
    )
    if result.exception is not None and not isinstance(result.exception, SystemExit):
        raise result.exception
    assert_usage_error(result, "--model")


# ---------------------------------------------------------------------------
# World files (issue 12): a valid world, mutated in known-invalid ways, read by
# `gdbn generate --world` and `gdbn scenario random --world`

from gdbn.datasets.world import PAPER_WORLD, JammerPrior, TargetPrior, World  # noqa: E402

WORLD_BASES = [
    PAPER_WORLD.to_dict(),
    World.model_validate(
        {"schema": 1, "channel": {"jamming": "physical", "sinr_min_db": 12.0},
         "targets": {"count": 4, "appear_fraction": 0.25},
         "jammers": {"count": 2, "power_w": [0.003], "radius_m": [30.0, 70.0],
                     "placement": "uniform", "speed_mps": [0.5, 2.0],
                     "active_from_fraction": [0.1, 0.5]}}
    ).to_dict(),
]
WORLD_CONTAINERS = {
    (): _keys(World),
    ("uav",): _keys(UavConfig),
    ("base_station",): _keys(BaseStationConfig),
    ("channel",): _keys(ChannelConfig),
    ("channel", "los"): _keys(FixedLos),
    ("objective",): _keys(ObjectiveConfig),
    ("targets",): _keys(TargetPrior),
    ("jammers",): _keys(JammerPrior),
}
WORLD_LEAVES = {
    **{path: kind for path, kind in LEAVES.items() if path[0] not in ("name", "seed")},
    ("targets", "count"): "regions",
    ("targets", "edge_margin_m"): "nonneg",
    ("targets", "min_separation_m"): "nonneg",
    ("targets", "appear_fraction"): "probability",
    ("jammers", "count"): "jammer_count",
    ("jammers", "power_w"): "types",
    ("jammers", "radius_m"): "types",
    ("jammers", "placement"): "placement",
    ("jammers", "jitter_m"): "nonneg",
    ("jammers", "speed_mps"): "speed_range",
    ("jammers", "active_from_fraction"): "fraction_range",
}


def bad_world_values(kind: str, toml: bool) -> st.SearchStrategy[Any]:
    """Values invalid at a world leaf of ``kind`` whatever the rest of the world."""
    not_list = st.one_of(text(), st.floats(), st.booleans(), *([] if toml else [st.none()]))
    if kind in ("regions", "jammer_count"):
        high = 200 if kind == "regions" else 50
        low = st.integers(-10**6, 0) if kind == "regions" else st.integers(-10**6, -1)
        return st.one_of(wrong_scalars(toml), st.floats(), low, st.integers(high + 1, 10**6))
    if kind == "types":
        bad = bad_values("positive", toml)
        return st.one_of(
            not_list,
            st.just([]),  # at least one type
            st.lists(st.just(1.0), min_size=101, max_size=120),  # at most 100 types
            st.tuples(st.lists(st.floats(0.1, 10.0), max_size=3), bad).map(lambda t: [*t[0], t[1]]),
        )
    if kind == "placement":
        return st.one_of(
            text().filter(lambda s: s not in ("on_tour", "uniform")), st.integers(), st.booleans()
        )
    if kind in ("speed_range", "fraction_range"):
        element = "nonneg" if kind == "speed_range" else "probability"
        bad = bad_values(element, toml)
        good = st.floats(0.0, 0.5)
        return st.one_of(
            not_list,
            st.lists(good, max_size=5).filter(lambda xs: len(xs) != 2),
            st.tuples(bad, good).map(list),
            st.tuples(good, bad).map(list),
        )
    return bad_values(kind, toml)


@st.composite
def world_field_mutation(draw, base: dict, toml: bool, taken: list[tuple]):
    """One schema-level mutation of world ``base`` in place; returns the problem line it raises."""

    def free(path: tuple) -> bool:
        return all(path[: len(t)] != t and t[: len(path)] != path for t in taken)

    if draw(st.integers(0, 3)) == 0:
        container = draw(st.sampled_from(sorted(WORLD_CONTAINERS, key=str)))
        key = draw(text(15, 1).filter(
            lambda k: k not in WORLD_CONTAINERS[container] and k != "schema_"))
        path = (*container, key)
        if not free(path):
            return None
        get_in(base, container)[key] = draw(st.one_of(FINITE, text(), st.booleans()))
        taken.append(path)
        return f"{problem(path)}: unknown key"
    path = draw(st.sampled_from([p for p in sorted(WORLD_LEAVES, key=str) if free(p)]))
    set_in(base, path, draw(bad_world_values(WORLD_LEAVES[path], toml)))
    taken.append(path)
    return problem(path)


WORLD_SCHEMA_CASES = ["fields"] * 4 + ["schema", "order", "late", "outside", "margin", "step"]
WORLD_FILE_CASES = ["utf8", "truncated", "deep", "root", "blank", "extension"]


@st.composite
def bad_world_files(draw, cases: list[str]):
    """(file name, raw bytes, fields the message must name) of a known-invalid world file."""
    fmt = draw(st.sampled_from(["json", "toml"]))
    toml = fmt == "toml"
    name = f"world.{fmt}"
    data = json.loads(json.dumps(draw(st.sampled_from(WORLD_BASES))))
    width, height = data["area_m"]
    case = draw(st.sampled_from(cases))
    event(f"world {fmt}: {case}")
    if case == "fields":
        taken: list[tuple] = []
        expected = [draw(world_field_mutation(data, toml, taken))
                    for _ in range(draw(st.integers(1, 3)))]
        return name, serialise(data, fmt), [e for e in expected if e]
    if case == "schema":
        if draw(st.booleans()):
            del data["schema"]
            return name, serialise(data, fmt), ["  - schema: missing"]
        data["schema"] = draw(bad_values("schema", toml))
        return name, serialise(data, fmt), ["  - schema: unsupported version"]
    if case == "order":  # a range [lo, hi] with lo > hi
        key = draw(st.sampled_from(["speed_mps", "active_from_fraction"]))
        hi = draw(st.floats(0.0, 0.9))
        data["jammers"][key] = [draw(st.floats(hi, 0.95, exclude_min=True)), hi]
        return name, serialise(data, fmt), [f"  - jammers.{key}: expected [lo, hi]"]
    if case == "late":  # a jammer that never switches on
        data["jammers"]["active_from_fraction"] = [0.0, 1.0]
        return name, serialise(data, fmt), ["  - jammers.active_from_fraction: the upper end"]
    if case == "outside":
        path = draw(st.sampled_from([("base_station", "position"), ("uav", "start")]))
        set_in(data, path, out_of_area(draw, width, height))
        return name, serialise(data, fmt), [f"{problem(path)}: position"]
    if case == "margin":
        data["targets"]["edge_margin_m"] = draw(st.floats(0.5 * min(width, height), 1e300))
        return name, serialise(data, fmt), ["  - targets.edge_margin_m: must be below half"]
    if case == "step":
        data["uav"]["step_m"] = draw(
            st.floats(min_value=0.5 * min(width, height), max_value=1e300, exclude_min=True)
        )
        return name, serialise(data, fmt), ["  - uav.step_m: must be at most half"]
    if case == "utf8":
        raw = serialise(data, fmt)
        at = draw(st.integers(0, len(raw)))
        bad = draw(st.sampled_from([b"\xff", b"\x80", b"\xc3(", b"\xed\xa0\x80"]))
        return name, raw[:at] + bad + raw[at:], ["  - <file>: not valid UTF-8"]
    if case == "truncated":
        raw = serialise(data, fmt)
        if fmt == "json":
            at = draw(st.integers(0, len(raw) - 1))
        else:
            at = draw(st.sampled_from([i + 3 for i in range(len(raw)) if raw[i:i + 3] == b" = "]))
        return name, raw[:at], ["  - <file>: invalid"]
    if case == "deep":
        depth = draw(st.one_of(st.integers(1, 2000), DEPTHS))
        path = draw(st.sampled_from(sorted(WORLD_LEAVES, key=str)))
        set_in(data, path, DEEP_PLACEHOLDER)
        raw = serialise(data, fmt).replace(
            f'"{DEEP_PLACEHOLDER}"'.encode(), ("[" * depth + "]" * depth).encode()
        )
        return name, raw, [(problem(path), "  - <file>: nesting too deep",
                            "  - <root>: nesting too deep")]
    if case == "root":
        value = draw(st.one_of(st.lists(st.integers(), max_size=3), st.integers(), text()))
        return "world.json", json.dumps(value).encode(), ["  - <root>: expected a table/object"]
    if case == "blank":
        raw = draw(st.sampled_from([b"", b" ", b"\n\n"]))
        return name, raw, ["  - <file>: invalid JSON" if fmt == "json" else "  - schema: missing"]
    if case == "extension":
        suffix = draw(st.sampled_from(["", ".yaml", ".txt", ".jsn", ".tom"]))
        return f"world{suffix}", serialise(data, fmt), ["  - <file>: unknown extension"]
    raise AssertionError(case)


@pytest.mark.parametrize("cases", [WORLD_SCHEMA_CASES, WORLD_FILE_CASES], ids=["schema", "file"])
@FUZZ
@given(data=st.data())
def test_bad_world_files_exit_2_naming_the_field(cases, data):
    # 2 x 500 cases: each one a world file known to be invalid, read by one of
    # the two commands that take --world; nothing may be written to --out
    name, raw, expected = data.draw(bad_world_files(cases))
    command = data.draw(st.sampled_from(["generate", "scenario"]))
    with workdir() as root:
        world = write_case(root, name, raw)
        if command == "generate":
            args = ["generate", "--missions", 1, "--workers", 1, "--out", root / "data"]
        else:
            args = ["scenario", "random", "--out", root / "s.json"]
        result = invoke(*args, "--world", world)
        assert tree(root) == {name}
    assert_usage_error(result, "--world", *expected)


def test_the_mutated_worlds_start_valid():
    # every problem a world case reports is one its mutation made
    with workdir() as root:
        for i, base in enumerate(WORLD_BASES):
            for fmt in ("json", "toml"):
                world = write_case(root, f"w{i}.{fmt}", serialise(base, fmt))
                result = invoke("scenario", "random", "--world", world, "--out", root / "s.json")
                assert result.exit_code == 0, result.output
