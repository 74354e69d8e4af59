"""Issue 26, "Verify": bugs that passed ``smcgen verify`` (or ``generate``) are now caught.

Each test plants one bug (a monkeypatch of the module under test) and shows that the check that
must see it fails, and that the same check passes on the unmutated code (docs/verification.md).
"""

from __future__ import annotations

import casadi as ca
import pytest
import sympy as sp

from smcgen import to_casadi


def _failed(checks, prefix: str = "code.") -> list[str]:
    return [c.name for c in checks if not c.passed and c.name.startswith(prefix)]


# ------------------------------------------------------------------ item 7: every switching code is evaluated


def test_code_checks_evaluate_every_switching_code(paper_design, monkeypatch) -> None:
    """sat translated with fmax for Min (sat(z) >= 1 everywhere): the paper spec runs sgn, yet
    code.controller fails, because the controller is evaluated with p's switching entry at 0..3."""
    from smcgen.verify.artifacts import code_checks

    assert not _failed(code_checks(paper_design)), "the unmutated design's code checks fail"
    monkeypatch.setitem(to_casadi.HANDLERS, sp.Min, to_casadi._fold(ca.fmax))
    failed = _failed(code_checks(paper_design))
    assert "code.controller" in failed, failed
    monkeypatch.setattr("smcgen.verify.artifacts.SWITCHING_CODES", (0,))  # the spec's code only: the bug passed
    assert "code.controller" not in _failed(code_checks(paper_design))


# ------------------------------------------------------------------ item 10: "nothing to do" is this smcgen's


def test_noop_generate_compares_the_code_digest(tmp_path, monkeypatch) -> None:
    """A trusted, current folder made by another smcgen (another source digest) is not served by
    ``generate``'s "nothing to do": it is generated anew, and the trust record names this code."""
    import json

    from conftest import PAPER_SPEC
    from smcgen import cache, pipeline
    from smcgen.manifest import read_manifest

    out = tmp_path / "art"
    pipeline.generate(PAPER_SPEC, out, quiet=True)
    assert pipeline._current(PAPER_SPEC, out) == out  # the unmutated case: nothing to do
    record = cache.trust_record(read_manifest(out).digest)
    assert record is not None and record["code"] == cache.code_digest()

    monkeypatch.setattr(cache, "code_digest", lambda: "another smcgen")
    assert pipeline._current(PAPER_SPEC, out) is None  # the bug: a changed smcgen served the old folder
    pipeline.generate(PAPER_SPEC, out, quiet=True)  # derived and verified by "another smcgen", recorded so
    record = json.loads(cache._trust_path(read_manifest(out).digest).read_text())
    assert record["code"] == "another smcgen"
    assert pipeline._current(PAPER_SPEC, out) == out
