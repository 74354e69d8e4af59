"""The mutation suite of issue 10 in its fast form: a planted bug of each layer makes ``verify`` fail.

``tests/mutations.py`` has the catalogue and runs it whole (``python tests/mutations.py``, about
10 s a mutation; ``--tests`` adds the test suite's independent comparison). Here: :data:`FAST`,
one bug of each layer (a law, the SymPy -> CasADi visitor, the RK4 step, the switching function,
the parameter vector the generated code reads), each of which moves the paper scenario's closed loop, so ``verify`` must exit 1.
"""

from __future__ import annotations

import mutations as mt


def test_catalogue_applies_to_the_code() -> None:
    """Every mutation's snippet occurs exactly once where it says (the catalogue follows the code)."""
    for mut in mt.CATALOGUE:
        text = (mt.ROOT / "src" / "smcgen" / mut.file).read_text()
        assert text.count(mut.old) == 1, f"{mut.id}: {mut.old!r} occurs {text.count(mut.old)} times in {mut.file}"
    assert len({m.id for m in mt.CATALOGUE}) == len(mt.CATALOGUE)
    assert len(mt.CATALOGUE) >= 17
    assert set(mt.FAST) <= {m.id for m in mt.CATALOGUE}


def test_fast_mutations_are_caught() -> None:
    rows = mt.run_catalogue(list(mt.FAST), workers=2)
    assert [r["id"] for r in rows] == list(mt.FAST)
    for r in rows:
        assert r["changes_loop"], f"{r['id']} does not move the closed loop (moved {r['moved']:.3g})"
        assert r["caught"], f"{r['id']} moves the closed loop by {r['moved']:.3g} and verify exits {r['verify_exit']}"
        assert r["failed"], f"{r['id']}: verify names no failing check"
