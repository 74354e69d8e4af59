"""A law is one room (issue 21): every registered law declares all its pieces, and nothing outside
``smcgen/laws/`` (and the paper app) knows a law by its name.

:func:`missing_pieces` lists what a law lacks of what the rest of smcgen reads from the registry:
its words, its controller state and what of it freezes (CONTRACT.md 5.3), its table's parameters
(rule, default, role, meaning) or the top-level keys it requires, its symbolic face, its update
semantics for ``state_updates``, its sampled-band analysis, its design checks and its verify
identities.  A law that lacks one fails here, not silently somewhere else; a deliberately
incomplete law shows that the test can fail.
"""

from __future__ import annotations

import ast
import copy
import inspect
import pickle
from collections.abc import Mapping
from pathlib import Path
from typing import Any, ClassVar

import pytest

import smcgen
from smcgen.core import rules
from smcgen.core.errors import SpecError
from smcgen.laws import LAW_NAMES, REGISTRY, Law
from smcgen.laws.base import PARAM_KINDS, PARAM_ROLES, QUASI_SLIDING, LawTable, Param
from smcgen.verify import CHECKS

SRC = Path(smcgen.__file__).resolve().parent
#: where a law may be known by its name: the laws themselves and the paper's own reproduction
EXEMPT = ("laws/", "apps/paper/")


def _overrides(law: Law, method: str) -> bool:
    return getattr(type(law), method) is not getattr(Law, method)


def _values(law: Law) -> dict[str, Any]:
    """Resolved values as the gate gives them, enough for :meth:`Law.initial_state`."""
    out: dict[str, Any] = {"va0": 0.25}
    for q in law.params:
        out[law.key(q.key)] = 0.5
    return out


def missing_pieces(law: Law) -> list[str]:
    """What ``law`` lacks (empty: it is a complete room)."""
    out: list[str] = []
    for attr in ("name", "title", "short", "function"):
        if not isinstance(getattr(law, attr, None), str) or not getattr(law, attr):
            out.append(attr)
    if out:
        return out
    if law.function not in REGISTRY or REGISTRY[law.function].function != law.function:
        out.append("function (a law of the registry that owns its functions)")
    owns = law.function == law.name
    for m in (1, 2):
        try:
            names = law.state_names(m)
            xc0 = law.initial_state(m, _values(law))
            held = law.integrators(m)
        except NotImplementedError:
            out.append("controller state (state_names, initial_state)")
            break
        if not names or len(set(names)) != len(names) or len(xc0) != len(names):
            out.append(f"controller state for m = {m} (names {names}, initial {xc0})")
        if not set(held) <= set(range(len(names))):
            out.append(f"integrators for m = {m} ({held} not in the state)")
    if law.table is None:
        if not law.requires or not set(law.requires) <= rules.CONTROLLER_KEYS:
            out.append("requires (the top-level [controller] keys a law without a table reads)")
    else:
        keys = [q.key for q in law.params]
        if not law.params or len(set(keys)) != len(keys):
            out.append("params (the keys of its table)")
        if not law.needs:
            out.append("needs (what the missing-table message says it needs)")
        for q in law.params:
            if not isinstance(q, Param) or q.kind not in PARAM_KINDS or q.role not in PARAM_ROLES or not q.doc:
                out.append(f"param {q!r} (kind, role, doc)")
        if not any(q.role == "gain" for q in law.params):
            out.append("params (at least one gain of p)")
    if owns:
        if not _overrides(law, "expressions"):
            out.append("expressions (its symbolic face)")
        if not _overrides(law, "update_reference"):
            out.append("update_reference (its update semantics for verify's state_updates)")
        if not law.update_text:
            out.append("update_text (the updates as state_updates words them)")
    if law.quasi_sliding is not None and law.quasi_sliding not in QUASI_SLIDING:
        out.append(f"quasi_sliding ({law.quasi_sliding!r} not in {QUASI_SLIDING})")
    for method in ("check_exact", "check_numeric"):  # the design checks (a no-op is a declaration too)
        if not callable(getattr(law, method, None)):
            out.append(method)
    registered = {fn.__name__ for fn in CHECKS}
    if not law.identities:
        out.append("identities (the verify checks that prove the law)")
    unknown = [name for name in law.identities if name not in registered]
    if unknown:
        out.append(f"identities {unknown} (not registered checks of smcgen.verify)")
    cl = law.closed_loop
    if cl is not None and (cl.check not in law.identities or cl.target is None or not cl.text):
        out.append("closed_loop (its check among its identities, a target and its text)")
    return out


@pytest.mark.parametrize("name", LAW_NAMES)
def test_every_law_declares_every_piece(name):
    law = REGISTRY[name]
    assert law.name == name
    assert missing_pieces(law) == []


def test_an_incomplete_law_is_reported():
    """The meta-test can fail: a law with a table but no update semantics, identities or state."""

    class Half(Law):
        name: ClassVar[str] = "half"
        title: ClassVar[str] = "half a law"
        short: ClassVar[str] = "half"
        function: ClassVar[str] = "half"
        table: ClassVar[str | None] = "half"

    got = " | ".join(missing_pieces(Half()))
    for piece in ("function", "controller state", "params", "needs", "expressions", "update_reference",
                  "update_text", "identities"):  # fmt: skip
        assert piece in got, piece


def test_table_parameters_are_validated_from_their_declaration():
    """A law's table is read by its parameters: required keys, rules naming the key, FromKey defaults."""
    law = REGISTRY["reference"]
    ctrl = {"exponent": (5, 3), "mu": 150, "Gamma": 0.3, "va0": 0.2}
    t = law.parse_table({"G": [[1, 1]]}, ctrl, 1, 2)
    assert isinstance(t, LawTable) and dict(t) == {
        "G": [[1, 1]], "beta": 1, "exponent": (5, 3), "eta": 150, "rate": 0.3, "k0": 0.2,
    }  # fmt: skip
    assert t.G == [[1, 1]]
    for again in (pickle.loads(pickle.dumps(t)), copy.deepcopy(t)):  # sweep workers and tune copy it
        assert again == t and again.G == [[1, 1]] and again.name == "reference"
    with pytest.raises(AttributeError):
        t.G = [[2, 2]]
    with pytest.raises(SpecError, match=r"controller\.reference\.beta: expected a positive number, found 0"):
        law.parse_table({"G": [[1, 1]], "beta": 0}, ctrl, 1, 2)
    with pytest.raises(SpecError, match=r"controller\.reference\.eta: missing required key \(controller\.mu"):
        law.parse_table({"G": [[1, 1]]}, {**ctrl, "mu": None}, 1, 2)
    with pytest.raises(SpecError, match=r"controller\.super_twisting: expected a table \{k1, k2\}"):
        REGISTRY["super_twisting"].parse_table(3, {}, 1, 2)


def test_law_symbols_are_namespaced_by_table(paper_design):
    """Two laws with a key of the same name never share a symbol: each gain is ``<table>.<key>``."""
    for law in REGISTRY.values():
        for q in law.params:
            if q.role == "gain":
                assert law.key(q.key) in paper_design.sym
    bare = {q.key for law in REGISTRY.values() for q in law.params if q.role == "gain"}
    assert not bare & set(paper_design.sym)  # no bare gain names in the shared dict
    gains = [paper_design.sym[law.key(q.key)] for law in REGISTRY.values() for q in law.params if q.role == "gain"]
    assert len({id(g) for g in gains}) == len(gains)


# --------------------------------------------------------------------------- no law names outside laws/


def _strings(node: ast.AST) -> set[str]:
    if isinstance(node, ast.Constant) and isinstance(node.value, str):
        return {node.value}
    if isinstance(node, (ast.Tuple, ast.List, ast.Set)):
        return {e.value for e in node.elts if isinstance(e, ast.Constant) and isinstance(e.value, str)}
    return set()


def law_name_comparisons(source: str, names: tuple[str, ...], keys: set[str] | frozenset[str]) -> list[str]:
    """Comparisons (``==``, ``!=``, ``in``, ``not in``) of something with a law's name.

    A comparison is reported where one side is a law name (or a literal tuple, list or set holding
    one) and either the other side mentions ``law`` (``c.law == "fixed"``, ``law_name in (...)``) or
    the name is no other key of a spec (``head in ("reference", "super_twisting")``; ``"reference"``
    alone is also a scenario key, so ``sub in ("disturbance", "reference")`` is not a law's name).
    """
    found = []
    for node in ast.walk(ast.parse(source)):
        if not isinstance(node, ast.Compare):
            continue
        parts = [node.left, *node.comparators]
        hit = set().union(*(_strings(p) for p in parts)) & set(names)
        if not hit:
            continue
        others = " ".join(ast.get_source_segment(source, p) or "" for p in parts if not _strings(p))
        if "law" in others.lower() or hit - keys:
            found.append(f"line {node.lineno}: {ast.get_source_segment(source, node)}")
    return found


KEYS = frozenset(rules.CONTROLLER_KEYS | rules.SCENARIO_KEYS)


def test_the_scan_finds_what_it_looks_for():
    """Not a no-op: the comparisons the laws' room replaced are found, the scenario key is not."""
    before = (
        'if law == "super_twisting":\n    pass\n'
        'barrier = c.law in ("adaptive", "barrier")\n'
        'x = head in ("reference", "super_twisting")\n'
        'y = sub in ("disturbance", "reference")\n'
        'z = kind == "switch"\n'
    )
    found = law_name_comparisons(before, LAW_NAMES, KEYS)
    assert [f.split(":")[0] for f in found] == ["line 1", "line 3", "line 4"]


def test_no_module_outside_laws_compares_a_law_name():
    offenders = []
    for path in sorted(SRC.rglob("*.py")):
        rel = path.relative_to(SRC).as_posix()
        if rel.startswith(EXEMPT):
            continue
        offenders += [f"{rel} {hit}" for hit in law_name_comparisons(path.read_text(), LAW_NAMES, KEYS)]
    assert offenders == [], "law names compared outside smcgen/laws/ (declare it on the Law instead):\n" + "\n".join(
        offenders
    )


def test_registry_is_read_by_the_generic_code():
    """The spec's rules, the gate and the tune domains take a law's table from the registry."""
    from smcgen.apps import tune

    for law in REGISTRY.values():
        for q in law.params:
            if q.role != "structural" and q.kind in ("positive", "nonneg"):
                assert tune.DOMAINS[law.key(q.key)] == q.kind
            if q.role == "initial":
                assert law.key(q.key) in tune.INITIAL_STATE_KEYS
    sig = inspect.signature(rules.controller_values)
    assert "laws" in sig.parameters
    assert isinstance(REGISTRY, Mapping)
