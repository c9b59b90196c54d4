"""The README's Python examples run as written, in order, in a fresh directory."""

from __future__ import annotations

import re
from pathlib import Path

import matplotlib
import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
BLOCK = re.compile(r"^```python\n(.*?)^```", re.S | re.M)


def python_blocks(text: str) -> list[str]:
    return BLOCK.findall(text)


def test_the_readme_has_python_examples():
    blocks = python_blocks(README.read_text(encoding="utf-8"))
    # one per use the README promises: a variant, batch jobs, ArviZ export, worlds
    assert len(blocks) >= 4


def test_block_extraction_sees_every_block():
    text = "x\n```python\na = 1\n```\n```console\n$ no\n```\n```python\nb = 2\n```\n"
    assert python_blocks(text) == ["a = 1\n", "b = 2\n"]


@pytest.mark.slow
def test_readme_python_examples_run(tmp_path, monkeypatch, capsys):
    matplotlib.use("Agg")
    monkeypatch.chdir(tmp_path)
    namespace: dict = {"__name__": "__readme__"}
    for i, block in enumerate(python_blocks(README.read_text(encoding="utf-8"))):
        try:
            exec(compile(block, f"README.md python block {i + 1}", "exec"), namespace)
        except Exception as exc:  # re-raised with the block that failed
            raise AssertionError(f"README python block {i + 1} failed:\n{block}") from exc
    assert capsys.readouterr().out  # the examples show their results
    # What the examples claim. The variant's default abnormality rises on the
    # regime change (seeded; 10.7x when written, the tracker test asks >= 2x).
    score = namespace["score"]
    assert float(score[160:].mean() / score[10:150].mean()) > 2.0
    # one point x 2 seeds x (expert, bai, and the unaware reference tour)
    assert namespace["report"].flights == 6
    assert namespace["idata"].posterior["jammer_x"].dims[:2] == ("chain", "draw")
    # the world's four jammer types are the model's tokens; the paper's mission differs in both
    assert sorted(map(tuple, namespace["mixed"].motion.tokens_[1:].tolist())) == [
        (30.0, 0.3), (30.0, 0.8), (70.0, 0.3), (70.0, 0.8)]
    assert [d[0] for d in namespace["diffs"]] == ["jammers.radius_m", "jammers.power_w"]
