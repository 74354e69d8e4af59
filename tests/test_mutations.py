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
    assert set(mt.FAST) | set(mt.FAST_26) | set(mt.FAST_26_MORE) <= {m.id for m in mt.CATALOGUE}
    # what CI covers (issue 26 item 11): every path the paper spec does not run has a bug in the CI subsets
    ci = [m for m in mt.CATALOGUE if m.id in set(mt.FAST) | set(mt.FAST_26) | set(mt.FAST_26_MORE)]
    files = {m.file for m in ci}
    for path in (
        "engines/steps.py",
        "runtime/gate/resolver.py",
        "laws/adaptive_super_twisting.py",
        "laws/ntsm.py",
        "derivation/design.py",
    ):
        assert path in files, path
    specs = {m.spec for m in ci}
    assert {mt.VARIANT, mt.AST_SPEC, mt.BX_SPEC} <= specs
    assert any("tracking" in m.id for m in ci) and any("implicit" in m.id for m in ci)
    # a bug verify does not catch alone names the tests that do
    assert all(m.verify_alone or m.suite for m in mt.CATALOGUE)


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


@pytest.fixture(scope="session")
def spec_baselines(tmp_path_factory, baseline, variant_baseline):
    """The unmutated run of each spec a mutation of the CI subsets names, once per session."""
    out = {str(mt.SPEC.relative_to(mt.ROOT)): baseline, mt.VARIANT: variant_baseline}

    def get(spec: str) -> dict:
        if spec not in out:
            base = run_once(
                tmp_path_factory, "mutation_baseline_" + spec.replace("/", "_"), lambda w: mt.baseline(w, spec)
            )
            assert "error" not in base and base["verify_exit"] == 0, (
                f"the unmutated package does not verify {spec}: {base.get('error') or base['failed']}"
            )
            out[spec] = base
        return out[spec]

    return get


# issue 26: each bug's loop move as catalogued, and verify alone catches it exactly where the catalogue says
# (the report of `python tests/mutations.py`, column "verify alone")
@pytest.mark.parametrize("mutation", mt.FAST_26 + mt.FAST_26_MORE)
def test_issue_26_mutations_are_caught(mutation, spec_baselines, tmp_path) -> None:
    (mut,) = [m for m in mt.CATALOGUE if m.id == mutation]
    r = mt.run_mutation(mut, spec_baselines(mut.spec), tmp_path)
    assert r["changes_loop"] == mut.loop, f"{r['id']} moved the loop by {r['moved']:.3g}, expected loop={mut.loop}"
    assert r["caught"] == mut.verify_alone, f"{r['id']}: verify exits {r['verify_exit']}, failing {r['failed']}"
    if mut.verify_alone:
        assert r["failed"], f"{r['id']}: verify exits 1 and names no failing check"
