"""House rules on the library's shape: short modules, short functions, in-repo design refs.

A library module owns one responsibility and stays at or under 600 lines; a
function (its ``def`` line to its last line, docstring included) at or under 80
lines. Docstrings cite ``docs/design.md``, the design reference shipped in the
repository, never a file outside it. See docs/design.md, "Architecture".
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LIBRARY = ("gdbn", "models", "inference", "datasets")
MAX_MODULE_LINES = 600
MAX_FUNCTION_LINES = 80


def library_modules() -> list[Path]:
    return sorted(p for d in LIBRARY for p in (ROOT / d).rglob("*.py"))


def long_functions(path: Path) -> list[tuple[str, int, int]]:
    """(qualified name, first line, length) of every function over the limit."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    found = []

    def visit(node: ast.AST, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            name = prefix
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                name = f"{prefix}{child.name}."
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                length = child.end_lineno - child.lineno + 1
                if length > MAX_FUNCTION_LINES:
                    found.append((name[:-1], child.lineno, length))
            visit(child, name)

    visit(tree, "")
    return found


def test_the_library_is_found():
    # Guards the other checks against passing vacuously on a moved tree.
    modules = library_modules()
    assert len(modules) > 30
    assert ROOT / "gdbn" / "base.py" in modules


@pytest.mark.parametrize("path", library_modules(), ids=lambda p: str(p.relative_to(ROOT)))
def test_module_is_short(path):
    n = len(path.read_text(encoding="utf-8").splitlines())
    assert n <= MAX_MODULE_LINES, (
        f"{path.relative_to(ROOT)} has {n} lines (at most {MAX_MODULE_LINES}); split it by "
        f"responsibility"
    )


@pytest.mark.parametrize("path", library_modules(), ids=lambda p: str(p.relative_to(ROOT)))
def test_functions_are_short(path):
    found = long_functions(path)
    assert not found, f"{path.relative_to(ROOT)}: functions over {MAX_FUNCTION_LINES} lines: " + (
        ", ".join(f"{name} (line {line}, {n} lines)" for name, line, n in found)
    )


def test_the_checker_sees_a_long_function(tmp_path):
    body = "\n".join(f"    x{i} = {i}" for i in range(MAX_FUNCTION_LINES))
    src = tmp_path / "m.py"
    src.write_text(f"class C:\n    def f(self):\n    {body.replace(chr(10), chr(10) + '    ')}\n")
    assert [(name, n) for name, _, n in long_functions(src)] == [("C.f", MAX_FUNCTION_LINES + 1)]


def test_design_references_stay_in_the_repository():
    assert (ROOT / "docs" / "design.md").is_file()
    outside = [
        str(p.relative_to(ROOT))
        for p in library_modules()
        if "DESIGN.md" in p.read_text(encoding="utf-8")
    ]
    assert not outside, f"cite docs/design.md instead of DESIGN.md in: {outside}"
