"""Issue 21: the modules of the folders in CHECKED stay small, so they cannot regrow into a 2 000-line file.

A module (a .py file, counted in lines) has at most MAX_MODULE_LINES, a function or method (from its ``def``
line, or its first decorator, to its last line, docstring included) at most MAX_FUNCTION_LINES.  Extend
CHECKED with a folder once it meets both limits.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: the folders (relative to the repository root) whose every module is held to the limits, sub-folders included
CHECKED = ("src/smcgen/apps/tune",)
MAX_MODULE_LINES = 800
MAX_FUNCTION_LINES = 80


def _modules() -> list[Path]:
    return sorted(p for folder in CHECKED for p in (ROOT / folder).rglob("*.py"))


def function_lengths(source: str) -> list[tuple[str, int, int]]:
    """(qualified name, first line, number of lines) of every function and method of ``source``, nested ones too."""
    out: list[tuple[str, int, int]] = []

    def visit(node: ast.AST, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                first = min([child.lineno, *(d.lineno for d in child.decorator_list)])
                assert child.end_lineno is not None
                out.append((f"{prefix}{child.name}", first, child.end_lineno - first + 1))
                visit(child, f"{prefix}{child.name}.")
            elif isinstance(child, ast.ClassDef):
                visit(child, f"{prefix}{child.name}.")
            else:
                visit(child, prefix)

    visit(ast.parse(source), "")
    return out


def test_the_checked_folders_exist_and_hold_modules():
    for folder in CHECKED:
        assert (ROOT / folder).is_dir(), folder
        assert list((ROOT / folder).rglob("*.py")), folder


@pytest.mark.parametrize("path", _modules(), ids=lambda p: str(p.relative_to(ROOT)))
def test_module_and_function_sizes(path):
    text = path.read_text()
    lines = len(text.splitlines())
    assert lines <= MAX_MODULE_LINES, f"{path.relative_to(ROOT)}: {lines} lines (> {MAX_MODULE_LINES}): split it"
    long = [f"{name} (line {first}): {n} lines" for name, first, n in function_lengths(text) if n > MAX_FUNCTION_LINES]
    assert long == [], f"{path.relative_to(ROOT)}: functions over {MAX_FUNCTION_LINES} lines: {long}"


def test_the_counter_counts_what_it_should():
    """The measure itself: decorators, docstrings, nested functions and methods are counted; a long one is found."""
    body = "\n".join(f"    x{i} = {i}" for i in range(MAX_FUNCTION_LINES))
    src = f"@decorator\ndef f():\n{body}\n\n\nclass C:\n    def m(self):\n        def inner():\n            pass\n        return 1\n"
    got = {name: n for name, _, n in function_lengths(src)}
    assert got == {"f": MAX_FUNCTION_LINES + 2, "C.m": 4, "C.m.inner": 2}
