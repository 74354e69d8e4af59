"""The mutation suite of issue 10 in its fast form: a planted bug of each layer makes ``verify`` fail.

``tests/mutations.py`` has the catalogue and runs it whole (``python tests/mutations.py``, about
10 s a mutation; ``--tests`` adds the test suite's independent comparison). Here: :data:`FAST`,
one bug of each layer (a law, the SymPy -> CasADi visitor, the RK4 step, the switching function,
the parameter vector the generated code reads), each of which moves the paper scenario's closed loop, so ``verify`` must exit 1.
"""

from __future__ import annotations

import pytest

import mutations as mt
from conftest import run_once


def test_catalogue_applies_to_the_code() -> None:
    """Every mutation's snippet occurs exactly once where it says (the catalogue follows the code)."""
    for mut in mt.CATALOGUE:
        text = (mt.ROOT / "src" / "smcgen" / mut.file).read_text()
        assert text.count(mut.old) == 1, f"{mut.id}: {mut.old!r} occurs {text.count(mut.old)} times in {mut.file}"
    assert len({m.id for m in mt.CATALOGUE}) == len(mt.CATALOGUE)
    assert len(mt.CATALOGUE) >= 17
    assert set(mt.FAST) | set(mt.FAST_26) <= {m.id for m in mt.CATALOGUE}


@pytest.fixture(scope="session")
def baseline(tmp_path_factory):
    """The unmutated run, once per session (conftest.run_once): what each mutation's run is compared with."""
    base = run_once(tmp_path_factory, "mutation_baseline", mt.baseline)
    assert "error" not in base and base["verify_exit"] == 0, (
        f"the unmutated package does not verify: {base.get('error') or base['failed']}"
    )
    return base


# one test per mutation (the same rows as mt.run_catalogue(list(mt.FAST))): pytest-xdist shares them out
@pytest.mark.parametrize("mutation", mt.FAST)
def test_fast_mutations_are_caught(mutation, baseline, tmp_path) -> None:
    (mut,) = [m for m in mt.CATALOGUE if m.id == mutation]
    r = mt.run_mutation(mut, baseline, tmp_path)
    assert r["id"] == mutation
    assert r["changes_loop"], f"{r['id']} does not move the closed loop (moved {r['moved']:.3g})"
    assert r["caught"], f"{r['id']} moves the closed loop by {r['moved']:.3g} and verify exits {r['verify_exit']}"
    assert r["failed"], f"{r['id']}: verify names no failing check"


@pytest.fixture(scope="session")
def variant_baseline(tmp_path_factory):
    """The unmutated run of the variant spec (sub-steps, limits with freeze, tracking), once per session."""
    base = run_once(tmp_path_factory, "mutation_baseline_variant", lambda w: mt.baseline(w, mt.VARIANT))
    assert "error" not in base and base["verify_exit"] == 0, (
        f"the unmutated package does not verify {mt.VARIANT}: {base.get('error') or base['failed']}"
    )
    return base


# issue 26: caught by verify alone, whether or not the bug moves the spec's nominal loop
@pytest.mark.parametrize("mutation", mt.FAST_26)
def test_issue_26_mutations_are_caught(mutation, baseline, variant_baseline, tmp_path) -> None:
    (mut,) = [m for m in mt.CATALOGUE if m.id == mutation]
    r = mt.run_mutation(mut, variant_baseline if mut.spec == mt.VARIANT else baseline, tmp_path)
    assert r["changes_loop"] == mut.loop, f"{r['id']} moved the loop by {r['moved']:.3g}, expected loop={mut.loop}"
    assert r["caught"] and r["failed"], f"{r['id']}: verify exits {r['verify_exit']}, failing {r['failed']}"
