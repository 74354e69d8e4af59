"""The applications (``smcgen.apps``) use the public API only.

Every import of an ``smcgen`` module in ``src/smcgen/apps/paper`` names a public module (no
component with a leading underscore) and, from it, only names in its ``__all__`` (or, for a
module without ``__all__``, names without a leading underscore); ``smcgen.X`` attribute
access uses only the top-level namespace's ``__all__``.  Imports between the modules of one
application are allowed.
"""

from __future__ import annotations

import ast
import importlib
import importlib.util
from pathlib import Path

import pytest

import smcgen

APPS = Path(smcgen.__file__).resolve().parent / "apps"
CHECKED = sorted(APPS.rglob("*.py"))  # every application: paper, sweep, export, plot


def _module_name(path: Path) -> str:
    rel = path.relative_to(APPS.parent.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _resolve(node: ast.ImportFrom, module: str, is_package: bool) -> str:
    if node.level == 0:
        return node.module or ""
    base = module.split(".")
    if not is_package:
        base = base[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join([*base, node.module] if node.module else base)


def _public_names(module: str) -> set[str]:
    mod = importlib.import_module(module)
    names = getattr(mod, "__all__", None)
    if names is not None:
        return set(names)
    return {n for n in vars(mod) if not n.startswith("_")}


def _violations(path: Path, text: str | None = None) -> list[str]:
    """What in ``path`` (or ``text``, parsed as if it were that file) is not the public API."""
    module = _module_name(path)
    app = ".".join(module.split(".")[:3])  # smcgen.apps.<app>
    tree = ast.parse(path.read_text() if text is None else text, str(path))
    bad = []
    top = set(smcgen.__all__)
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            target = _resolve(node, module, path.name == "__init__.py")
            if not target.startswith("smcgen") or target == app or target.startswith(app + "."):
                continue  # third-party, or a module of the same application
            if any(part.startswith("_") for part in target.split(".")):
                bad.append(f"line {node.lineno}: from {target} (a private module)")
                continue
            if target == "smcgen":
                for a in node.names:
                    if a.name not in top and not _is_public_submodule(a.name):
                        bad.append(f"line {node.lineno}: from smcgen import {a.name} (not in smcgen.__all__)")
                continue
            public = _public_names(target)
            bad += [
                f"line {node.lineno}: from {target} import {a.name} (not in its __all__)"
                for a in node.names
                if a.name not in public
            ]
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith("smcgen") and any(p.startswith("_") for p in a.name.split(".")):
                    bad.append(f"line {node.lineno}: import {a.name} (a private module)")
        elif isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id == "smcgen":
            if node.attr not in top and not _is_public_submodule(node.attr):
                bad.append(f"line {node.lineno}: smcgen.{node.attr} (not in smcgen.__all__)")
    return bad


def _is_public_submodule(name: str) -> bool:
    return not name.startswith("_") and importlib.util.find_spec(f"smcgen.{name}") is not None


def test_the_paper_application_is_checked():
    names = {p.name for p in CHECKED}
    assert {"__init__.py", "runner.py", "audit.py", "claims.py", "figures.py", "chaos.py"} <= names


@pytest.mark.parametrize("path", CHECKED, ids=[p.name for p in CHECKED])
def test_app_module_uses_only_the_public_api(path):
    assert _violations(path) == []


def test_the_check_catches_private_imports():
    text = (
        "from smcgen.core._hashing import atomic_write\n"
        "from smcgen.runtime.loader import read_manifest\n"
        "from ...derivation.design import derive\n"
        "from ...core._toml import read_toml\n"
        "from .runner import run_paper\n"
        "import smcgen\n"
        "smcgen._LAZY\n"
    )
    bad = _violations(APPS / "paper" / "probe.py", text)
    joined = "\n".join(bad)
    assert "from smcgen.core._hashing" in joined and "from smcgen.core._toml" in joined
    assert "from smcgen.runtime.loader import read_manifest" in joined
    assert "smcgen._LAZY" in joined
    assert len(bad) == 4, bad  # smcgen.derivation.design.derive is public, .runner is the same application
