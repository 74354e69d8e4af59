"""The house in layers (docs/design.md): no import circle, and the runtime never reaches the derivation.

The import graph is read from the source with :mod:`ast`, imports inside functions included (a lazy
import is still an arrow: it runs the first time the function does).
"""

from __future__ import annotations

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src"
PACKAGE = SRC / "smcgen"

#: the runtime: loading, the gate, the engines (what a shipped controller needs)
RUNTIME = ("smcgen.runtime.loader", "smcgen.runtime.gate", "smcgen.engines.simulator", "smcgen.engines.fused", "smcgen.engines.native", "smcgen.engines.steps",
           "smcgen.core.metrics", "smcgen.artifacts.manifest", "smcgen.artifacts.cache", "smcgen.core.rules")  # fmt: skip
#: the derivation and the build layer above it (SymPy, python-control, the checks, regeneration)
DERIVATION = ("smcgen.model.spec", "smcgen.derivation.design", "smcgen.model.regform", "smcgen.emit.codegen", "smcgen.verify",
              "smcgen.model.to_casadi", "smcgen.model.expr", "smcgen.build.provenance", "smcgen.build.pipeline")  # fmt: skip


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(SRC).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _face() -> dict[str, str]:
    """The public face's ``_LAZY`` (read from the source): public name -> the module that defines it."""
    tree = ast.parse((PACKAGE / "__init__.py").read_text())
    lazy = next(n.value for n in tree.body if isinstance(n, ast.Assign) and ast.unparse(n.targets[0]) == "_LAZY")
    return {k: v.partition(":")[0] for k, v in ast.literal_eval(lazy).items()}


def _graph(annotations: bool = False) -> dict[str, set[str]]:
    """Module -> the modules it imports; ``annotations``: imports under ``if TYPE_CHECKING`` too.

    The public face (``smcgen``) is a door, not a room: ``from smcgen import simulate`` is an arrow to the
    module that defines ``simulate`` (its ``_LAZY`` entry; the lookup runs when the name is used), and the
    face's own type-only re-exports are no arrows (they say ``_LAZY`` again, for mypy).
    """
    modules = {_module_name(p): p for p in PACKAGE.rglob("*.py")}
    face = _face()
    graph: dict[str, set[str]] = {m: set() for m in modules}
    for name, path in modules.items():
        if name == "smcgen":
            continue
        package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
        tree = ast.parse(path.read_text(), str(path))
        typing_only = {
            id(n)
            for node in ast.walk(tree)
            if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test)
            for stmt in node.body
            for n in ast.walk(stmt)
            if not annotations
        }  # annotations only: never run (an arrow for the reader, not for the interpreter)
        for node in ast.walk(tree):
            if id(node) in typing_only:
                continue
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")
                    base = base[: len(base) - node.level + 1]
                    stem = ".".join(base + ([node.module] if node.module else []))
                else:
                    stem = node.module or ""
                targets = [stem] + [f"{stem}.{a.name}" for a in node.names]
                if stem == "smcgen":  # through the face: to the defining module (__version__: the face itself)
                    targets = [face.get(a.name, stem) for a in node.names]
            for t in targets:
                while t and t not in modules:  # smcgen.verify.run_checks -> smcgen.verify
                    t = t.rpartition(".")[0]
                if t and t != name:
                    graph[name].add(t)
    return graph


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        stack.append(m)
        for n in sorted(graph[m]):
            if state.get(n) == 1:
                return [*stack[stack.index(n) :], n]
            if n not in state and (found := visit(n)):
                return found
        stack.pop()
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state and (found := visit(m)):
            return found
    return None


def _closure(graph: dict[str, set[str]], roots: tuple[str, ...]) -> set[str]:
    seen: set[str] = set()
    todo = [r for r in roots if r in graph]
    while todo:
        m = todo.pop()
        if m not in seen:
            seen.add(m)
            todo.extend(graph[m])
    return seen


def test_the_graph_is_read() -> None:
    g = _graph()
    assert (
        "smcgen.artifacts.manifest" in g["smcgen.runtime.loader"]
        and "smcgen.emit.codegen" in g["smcgen.build.provenance"]
    )  # lazy too


def test_no_import_circle() -> None:
    assert _cycle(_graph()) is None, " -> ".join(_cycle(_graph()) or [])


def test_no_circle_even_through_annotations() -> None:
    """A reader follows a type-only import as an arrow too: a module annotated with a class of a module that
    imports it is a circle in the house (a protocol in the lower module, or the code moved up, breaks it)."""
    assert _cycle(_graph(annotations=True)) is None, " -> ".join(_cycle(_graph(annotations=True)) or [])


def test_a_planted_circle_is_found() -> None:
    g = {k: set(v) for k, v in _graph().items()}
    g["smcgen.artifacts.manifest"].add("smcgen.runtime.loader")
    assert _cycle(g) is not None


def test_the_runtime_never_reaches_the_derivation() -> None:
    reached = _closure(_graph(), RUNTIME)
    bad = sorted(m for m in reached if m.startswith(DERIVATION))
    assert not bad, f"the runtime imports (lazily or not) {bad}"


def _room(module: str) -> str:
    """The room of a module: its stage package (``smcgen.engines.fused`` -> ``engines``), or the module itself
    for a module directly under ``smcgen`` (``cli``, ``control``, ``__main__``; ``smcgen`` for the package's face)."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "smcgen"


def _rooms(annotations: bool = True) -> dict[str, set[str]]:
    """Stage package -> the stage packages it imports (every import, lazy and type-only ones included)."""
    rooms: dict[str, set[str]] = {}
    for m, targets in _graph(annotations).items():
        rooms.setdefault(_room(m), set()).update(_room(t) for t in targets if _room(t) != _room(m))
    return rooms


def _floors(rooms: dict[str, set[str]]) -> dict[str, int]:
    """Floor 1 imports nothing of the house; every other room stands one floor above the highest it imports."""
    floors: dict[str, int] = {}

    def floor(r: str) -> int:
        if r not in floors:
            floors[r] = 1 + max((floor(t) for t in rooms[r]), default=0)
        return floors[r]

    for r in rooms:
        floor(r)
    return floors


def test_the_stage_packages_stand_in_at_most_ten_floors() -> None:
    """Issue 21: the stage packages import one another without a circle (so no arrow runs back up) on at most
    ten floors; the pipeline's order is visible in them."""
    rooms = _rooms()
    assert _cycle(rooms) is None, " -> ".join(_cycle(rooms) or [])
    floors = _floors(rooms)
    assert max(floors.values()) <= 10, floors
    assert floors["core"] == 1 and floors["cli"] > floors["apps"] > floors["build"] > floors["runtime"] > floors["core"]
    assert floors["engines"] > floors["runtime"] and floors["emit"] > floors["derivation"] > floors["model"]


if __name__ == "__main__":  # `python tests/test_layers.py`: the house's rooms by floor, top down (docs/design.md)
    rooms = _rooms()
    circle = _cycle(rooms)
    floors = {} if circle else _floors(rooms)
    lines = {r: sum(len(p.read_text().splitlines()) for p in (SRC / "smcgen" / r).rglob("*.py")) for r in rooms}
    lines |= {r: len((PACKAGE / f"{r}.py").read_text().splitlines()) for r in rooms if (PACKAGE / f"{r}.py").exists()}
    lines["smcgen"] = len((PACKAGE / "__init__.py").read_text().splitlines())
    print(
        f"{len(rooms)} rooms, {max(floors.values(), default=0)} floors, circle: {' -> '.join(circle or []) or 'none'}"
    )
    for r in sorted(rooms, key=lambda r: (-floors.get(r, 0), r)):
        print(f"floor {floors.get(r, 0):2d}  {r:12s} {lines[r]:6d} lines  imports {', '.join(sorted(rooms[r])) or '-'}")
