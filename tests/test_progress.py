"""Progress bars on stderr, help texts that keep their brackets, failed jobs that leave no folders.

Issue 12, item 5: `gdbn generate`, `train` and `evaluate` draw a tqdm bar on
stderr (forced with --progress, off with --no-progress, stdout untouched);
every help text renders its square brackets; a job whose Dask scheduler is
unreachable exits 2 naming --scheduler and leaves --out as it was.
"""

import json
import os
import re
import subprocess
import sys

import click
import pytest
import typer.main
from typer.testing import CliRunner

from gdbn.cli import app

runner = CliRunner()
# The unreachable scheduler: a closed port on loopback, so no packet leaves the machine.
UNREACHABLE = "tcp://127.0.0.1:1"


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


def _commands(group: click.Group, prefix: tuple[str, ...] = ()):
    """Every command path of the CLI, groups included (`("scenario", "random")`, ...)."""
    for name, command in group.commands.items():
        yield (*prefix, name), command
        if isinstance(command, click.Group):
            yield from _commands(command, (*prefix, name))


def _flat(text: str) -> str:
    return " ".join(text.split())


def test_every_help_text_renders_its_brackets():
    root = typer.main.get_command(app)
    seen = []
    for path, command in [((), root), *_commands(root)]:
        result = invoke(*path, "--help")
        assert result.exit_code == 0, (path, result.output)
        shown = _flat(result.output)
        texts = [command.help or ""] + [getattr(p, "help", None) or "" for p in command.params]
        for bracketed in re.findall(r"\[[^\]]*\]", " ".join(texts)):
            assert _flat(bracketed) in shown, (path, bracketed, result.output)
            seen.append((path, bracketed))
    assert (("generate",), "[dask]") in seen and (("evaluate",), "[dask]") in seen
    assert "needs the [dask] extra" in _flat(invoke("generate", "--help").output)


@pytest.mark.parametrize("command", ["generate", "train", "evaluate"])
def test_batch_jobs_offer_progress_and_no_progress(command):
    shown = invoke(command, "--help").output
    assert "--progress / --no-progress" in shown


def _generate(out, *extra):
    # 4 missions of the paper's setup: the fewest Dictionary 3 trains on (2 s)
    return runner.invoke(app, ["generate", "--missions", "4", "--workers", "1",
                               "--out", str(out), *map(str, extra)])


def test_generate_and_train_draw_their_bars_on_stderr_only(tmp_path):
    data, model = tmp_path / "d", tmp_path / "m"
    r = _generate(data, "--progress")
    assert r.exit_code == 0, r.output
    assert "generate: 100%" in r.stderr and "1/1" in r.stderr
    assert json.loads(r.stdout)["missions"] == 4  # stdout is the JSON summary alone
    r = invoke("train", "--data", data, "--out", model, "--progress")
    assert r.exit_code == 0, r.output
    # three dictionaries and the bundle write
    assert "train: 100%" in r.stderr and "4/4" in r.stderr
    assert "writing the model bundle" in r.stderr
    assert json.loads(r.stdout)["model"] == str(model)
    # without a bar train prints its stages as lines; generate prints nothing on stderr
    r = invoke("train", "--data", data, "--out", tmp_path / "m2", "--no-progress")
    assert r.exit_code == 0 and "train:" not in r.stderr
    assert "  fitting the plan dictionary\n" in r.stderr
    quiet = _generate(tmp_path / "q", "--no-progress")
    assert quiet.exit_code == 0 and "generate:" not in quiet.stderr


def _cli(*args):
    """Run `gdbn` in a child process that gives up on a closed port within a second.

    In a child, so this session never starts Dask's client threads (they made
    later process-pool tests flaky); Dask's default connect timeout is 30 s.
    """
    pytest.importorskip("distributed")
    env = {**os.environ, "DASK_DISTRIBUTED__COMM__TIMEOUTS__CONNECT": "1s"}
    return subprocess.run([sys.executable, "-m", "gdbn.cli", *map(str, args)], env=env,
                          capture_output=True, text=True, timeout=120)


def _tree(root):
    return sorted(str(p.relative_to(root)) for p in root.rglob("*"))


@pytest.mark.timeout(60)
@pytest.mark.parametrize("existed", [False, True])
def test_unreachable_scheduler_leaves_no_generate_folders(tmp_path, existed):
    out = tmp_path / "deep" / "data"
    if existed:
        out.mkdir(parents=True)
        (out / "notes.txt").write_text("mine")
    before = _tree(tmp_path)
    r = _cli("generate", "--missions", 1, "--out", out, "--scheduler", UNREACHABLE)
    assert r.returncode == 2, r.stderr
    assert "--scheduler" in r.stderr and "127.0.0.1:1" in r.stderr
    assert "Traceback" not in r.stderr
    assert _tree(tmp_path) == before
    assert out.exists() == existed


@pytest.mark.timeout(60)
def test_unreachable_scheduler_leaves_no_evaluate_folders(tmp_path):
    suite = tmp_path / "suite.toml"
    suite.write_text('schema = 1\nname = "s"\npolicies = ["expert"]\n'
                     '[[points]]\nname = "a"\nregions = 3\njammers = 1\n')
    before = _tree(tmp_path)
    r = _cli("evaluate", "--suite", suite, "--out", tmp_path / "out", "--no-progress",
             "--scheduler", UNREACHABLE)
    assert r.returncode == 2, r.stderr
    assert "--scheduler" in r.stderr and "Traceback" not in r.stderr
    assert _tree(tmp_path) == before


def test_a_failed_generate_keeps_the_shards_it_wrote(tmp_path):
    """Only empty folders of the failed job go: a written shard stays for the resume."""
    from gdbn.datasets.writer import _make_output_dirs, _remove_empty_dirs

    root = tmp_path / "a" / "b"
    created = _make_output_dirs(root)
    assert created == [root / "missions", root / "steps", root, tmp_path / "a"]
    (root / "steps" / "part-00000.parquet").write_bytes(b"x")
    _remove_empty_dirs(created)
    assert _tree(tmp_path) == ["a", "a/b", "a/b/steps", "a/b/steps/part-00000.parquet"]


@pytest.mark.parametrize("existed", [False, True])
def test_an_evaluation_that_fails_before_any_flight_leaves_out_as_it_was(tmp_path, existed):
    from gdbn.inference.evaluation import evaluate

    suite = tmp_path / "suite.toml"
    suite.write_text('schema = 1\nname = "s"\npolicies = ["expert"]\n'
                     '[[points]]\nname = "a"\nregions = 3\njammers = 1\n')
    out = tmp_path / "deep" / "out"
    if existed:
        out.mkdir(parents=True)
        (out / "notes.txt").write_text("mine")
    before = _tree(tmp_path)

    def no_cluster():
        raise ConnectionError("no cluster here")

    with pytest.raises(ConnectionError, match="no cluster here"):
        evaluate(suite, out, executor=no_cluster, progress=False, figures=False)
    assert _tree(tmp_path) == before
