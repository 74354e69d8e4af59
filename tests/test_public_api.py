"""Issue 21, item 5: a small public face.  The applications (``src/smcgen/apps``) use the library only
through the curated namespace ``smcgen`` (docs/design.md, "The public face"), and that namespace stays
lazy: each name resolves, and importing ``smcgen`` imports nothing heavy.

The imports are read from the source with :mod:`ast`, imports inside functions and under
``if TYPE_CHECKING`` included.
"""

from __future__ import annotations

import ast
import importlib
import json
import subprocess
import sys
from pathlib import Path

import smcgen

SRC = Path(__file__).resolve().parents[1] / "src"
APPS = SRC / "smcgen" / "apps"
#: what ``import smcgen`` must not import (the derivation, the runtime's numerics, python-control)
HEAVY = ("sympy", "casadi", "numpy", "control")


def _allowed(module: str) -> bool:
    """The face itself, the apps' own modules, and anything outside smcgen (the standard library, NumPy...)."""
    return (
        module in ("smcgen", "smcgen.apps") or module.startswith("smcgen.apps.") or module.partition(".")[0] != "smcgen"
    )


def violations(source: str, module: str, is_package: bool = False, where: str = "<source>") -> list[str]:
    """``where:line: import`` for each import in ``source`` (the module ``module``) of a smcgen module other
    than the face or the apps, and each ``smcgen.X`` outside the face's names; a relative import is resolved first (``from ...core.errors import x`` in
    ``smcgen.apps.paper.runner`` is ``smcgen.core.errors``), and from the face only its public names count
    (``from smcgen import engines`` is the stage package, not the face)."""
    package = module.split(".") if is_package else module.split(".")[:-1]
    out: list[str] = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            out += [f"{where}:{node.lineno}: import {a.name}" for a in node.names if not _allowed(a.name)]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            names = [a.name for a in node.names]
            bad = not _allowed(target) or (target == "smcgen" and not set(names) <= set(smcgen.__all__))
            if bad:
                out.append(f"{where}:{node.lineno}: from {target} import {', '.join(names)}")
        elif isinstance(node, ast.Attribute) and ast.unparse(node.value) == "smcgen":
            if node.attr not in smcgen.__all__ and node.attr != "apps":  # smcgen.engines.simulator.simulate
                out.append(f"{where}:{node.lineno}: smcgen.{node.attr}")
    return out


def _apps() -> list[tuple[Path, str]]:
    out = []
    for path in sorted(APPS.rglob("*.py")):
        parts = list(path.relative_to(SRC).with_suffix("").parts)
        out.append((path, ".".join(parts[:-1] if parts[-1] == "__init__" else parts)))
    return out


def test_the_apps_import_the_library_only_through_the_face() -> None:
    found = [
        v
        for path, module in _apps()
        for v in violations(path.read_text(), module, path.name == "__init__.py", str(path.relative_to(SRC)))
    ]
    assert found == [], "imports of smcgen modules other than `smcgen` (the face) and `smcgen.apps...`:\n" + "\n".join(
        found
    )


def test_a_planted_internal_import_is_found() -> None:
    src = (
        "from smcgen import simulate\n"
        "from .study import run_many\n"
        "def f():\n"
        "    from smcgen.engines.simulator import simulate\n"
        "    from ...core.errors import SpecError\n"
        "    import smcgen.runtime.loader\n"
        "    from .. import sweep\n"
        "    from ... import engines, simulate\n"
        "    import smcgen\n"
        "    return smcgen.simulate, smcgen.core.errors.SpecError, smcgen.apps\n"
    )
    found = violations(src, "smcgen.apps.paper.runner", where="runner.py")
    assert found == [
        "runner.py:4: from smcgen.engines.simulator import simulate",
        "runner.py:5: from smcgen.core.errors import SpecError",
        "runner.py:6: import smcgen.runtime.loader",
        "runner.py:8: from smcgen import engines, simulate",
        "runner.py:10: smcgen.core",
    ]


def test_every_public_name_resolves_to_its_module() -> None:
    assert set(smcgen._LAZY) == set(smcgen.__all__) - {"__version__"}
    assert len(smcgen.__all__) == len(set(smcgen.__all__))
    assert dir(smcgen) == sorted(smcgen.__all__)
    for name, target in smcgen._LAZY.items():
        module, _, attribute = target.partition(":")
        assert getattr(smcgen, name) is getattr(importlib.import_module(module), attribute or name), name
    assert smcgen.__version__


def test_the_type_only_re_exports_say_what_lazy_says() -> None:
    """mypy reads the ``if TYPE_CHECKING`` block of the face (a lazy ``__getattr__`` is ``Any`` to it): the
    block must import exactly ``_LAZY``'s names from the same modules."""
    tree = ast.parse((SRC / "smcgen" / "__init__.py").read_text())
    block = next(n for n in tree.body if isinstance(n, ast.If) and ast.unparse(n.test) == "TYPE_CHECKING")
    seen: dict[str, str] = {}
    for node in block.body:
        assert isinstance(node, ast.ImportFrom) and node.module, ast.unparse(node)
        for a in node.names:
            public = a.asname or a.name
            assert public not in seen, public
            seen[public] = node.module if public == a.name else f"{node.module}:{a.name}"
    assert seen == smcgen._LAZY


def test_importing_smcgen_imports_nothing_heavy() -> None:
    code = f"import json, sys, smcgen; print(json.dumps([m for m in {HEAVY!r} if m in sys.modules]))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert json.loads(out.stdout) == []
