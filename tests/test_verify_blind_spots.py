"""Issue 26, "Verify": bugs that passed ``smcgen verify`` (or ``generate``) are now caught.

Each test plants one bug (a monkeypatch of the module under test) and shows that the check that
must see it fails, and that the same check passes on the unmutated code (docs/verification.md).
"""

from __future__ import annotations

import casadi as ca
import pytest
import sympy as sp

from conftest import ROOT, needs_cc
from smcgen.model import to_casadi


def _failed(checks, prefix: str = "code.") -> list[str]:
    return [c.name for c in checks if not c.passed and c.name.startswith(prefix)]


# ------------------------------------------------------------------ item 7: every switching code is evaluated


def test_code_checks_evaluate_every_switching_code(paper_design, paper_artifacts, monkeypatch) -> None:
    """sat translated with fmax for Min (sat(z) >= 1 everywhere): the paper spec runs sgn, yet
    code.controller fails, because the controller is evaluated with p's switching entry at 0..3."""
    from smcgen.verify.artifacts import code_checks

    # the unmutated code: the session's generation of the paper spec ran them (its manifest records them)
    recorded = {c["name"]: c for c in paper_artifacts.manifest["checks"]}
    assert recorded["code.controller"]["passed"] and recorded["code.controller"]["status"] == "pass"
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
    from smcgen.artifacts import cache
    from smcgen.artifacts.manifest import read_manifest
    from smcgen.build import pipeline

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


# ------------------------------------------------------------------ item 8: generate checks the C it writes


def _wrong_constant(produced: dict, manifest):
    """The rendered files with one constant of the C changed (5/3 -> 5/2 everywhere), the manifest
    resealed with the new file hash: C that disagrees with the functions in memory and the manifest."""
    import hashlib

    from smcgen.artifacts.manifest import Manifest

    (c_name,) = [f for f in produced if f.endswith(".c")]
    text = produced[c_name].decode()
    assert "1.6666666666666667e+00" in text
    bad = dict(produced)
    bad[c_name] = text.replace("1.6666666666666667e+00", "2.5000000000000000e+00").encode()
    data = manifest.as_dict()
    data["files"][c_name] = hashlib.sha256(bad[c_name]).hexdigest()
    return bad, Manifest.seal(data)


@needs_cc
def test_emitted_checks_see_a_wrong_constant_in_the_c(paper_design) -> None:
    from smcgen.emit.codegen import render_artifacts
    from smcgen.verify.artifacts import emitted_checks

    produced, manifest = render_artifacts(paper_design, checks=[], forced=False)
    good = emitted_checks(paper_design, produced, manifest)
    assert all(c.passed for c in good), [(c.name, c.detail) for c in good if not c.passed]
    assert {c.name for c in good if c.status == "pass"} >= {"emitted.controller", "emitted.step", "emitted.rhs"}
    failed = [c.name for c in emitted_checks(paper_design, *_wrong_constant(produced, manifest)) if not c.passed]
    assert "emitted.controller" in failed, failed


@needs_cc
def test_generate_refuses_c_that_fails_its_checks(paper_spec, tmp_path, monkeypatch) -> None:
    """The bug passed ``generate`` (only ``verify --artifacts`` saw it): now nothing is written."""
    from smcgen.artifacts import cache
    from smcgen.build.pipeline import generate
    from smcgen.core.errors import VerificationError
    from smcgen.emit import codegen

    render = codegen.render_artifacts
    monkeypatch.setattr(codegen, "render_artifacts", lambda *a, **k: _wrong_constant(*render(*a, **k)))
    monkeypatch.setattr(cache, "cached_generation", lambda gen_id: None)  # derived now, not found in the cache
    with pytest.raises(VerificationError, match=r"emitted C fails .*emitted\.controller"):
        generate(paper_spec, tmp_path / "art", quiet=True)
    assert not (tmp_path / "art").exists()


# ------------------------------------------------------------------ item 9: limits with freeze, sub-steps, tracking

VARIANT = ROOT / "tests" / "specs" / "plasma_verify.toml"


@pytest.fixture(scope="module")
def variant_design():
    """tests/specs/plasma_verify.toml: the paper's spec with sub-steps, limits that clip, freeze and tracking."""
    from smcgen.derivation.design import derive
    from smcgen.model.spec import load_spec

    return derive(load_spec(VARIANT))


def test_the_variant_verifies(variant_design) -> None:
    """The unmutated code: every code check of the variant passes, and the variant does run its paths."""
    from smcgen.verify.artifacts import code_checks

    spec = variant_design.spec
    assert {sc.plant_substeps for sc in spec.scenarios.values()} == {2}
    assert any(sc.reference is not None for sc in spec.scenarios.values())
    checks = code_checks(variant_design)
    assert not _failed(checks), [(c.name, c.detail) for c in checks if not c.passed]


def test_freeze_reference_is_the_contracts(variant_design, monkeypatch) -> None:
    """The law registry under test says super-twisting holds nothing under freeze (the generated code
    follows it); verify's reference is CONTRACT.md 5.3 (z held), so code.controller fails."""
    from smcgen.laws import REGISTRY
    from smcgen.verify.artifacts import code_checks, frozen_states

    assert frozen_states(["z1", "z2", "alpha1"], 2) == {0, 1} and frozen_states(["I1", "v_a", "mode"], 1) == {0}
    monkeypatch.setattr(type(REGISTRY["super_twisting"]), "integrators", lambda self, m: [])
    failed = _failed(code_checks(variant_design))
    assert "code.controller" in failed, failed


def test_substep_bug_is_seen(paper_design, variant_design, monkeypatch) -> None:
    """Sub-steps of length dt instead of dt / K: invisible with K = 1 (the paper spec), seen with K = 2."""
    from smcgen.engines import steps
    from smcgen.verify.artifacts import code_checks

    rk4 = steps._rk4
    monkeypatch.setattr(steps, "_rk4", lambda rhs, x, u, w0, wh, w1, p, h: rk4(rhs, x, u, w0, wh, w1, p, 2 * h))
    assert "code.step" not in _failed(code_checks(paper_design))
    assert "code.step" in _failed(code_checks(variant_design))


def _flip(v, sub):
    if isinstance(v, (list, tuple)):
        return type(v)(_flip(x, sub) for x in v)
    return v.xreplace(sub) if isinstance(v, sp.Basic | sp.MatrixBase) else v


def test_tracking_identity_sees_a_flipped_feed_forward(variant_design, monkeypatch) -> None:
    """f~ with + d/dt x2r: the code checks compare the code with these (wrong) expressions and pass;
    tracking_error_coordinates_5_2 compares them with the regulation law of e and fails."""
    import dataclasses

    from smcgen.derivation import design
    from smcgen.model.spec import load_spec
    from smcgen.verify.tracking import tracking_error_coordinates_5_2

    assert tracking_error_coordinates_5_2(variant_design).status == "pass"
    track = design._tracking

    def flipped(*args, **kwargs):
        tr = track(*args, **kwargs)
        sub = {z: -z for z in tr.x2r_dot}
        laws = {k: {key: _flip(v, sub) for key, v in ex.items()} for k, ex in tr.laws.items()}
        return dataclasses.replace(tr, laws=laws, f_tilde=tr.f_tilde.xreplace(sub))

    monkeypatch.setattr(design, "_tracking", flipped)
    c = tracking_error_coordinates_5_2(design.derive(load_spec(VARIANT)))
    assert not c.passed and "not the regulation law" in c.detail, c.detail


def test_override_path_sees_a_gate_that_keeps_the_specs_p(paper_design, monkeypatch) -> None:
    """The gate solving (3) with the spec's F whatever the override (so keeping the spec's P): the
    design checks see only the spec's numbers; gate_override_3 resolves F' = 1.5 F and fails."""
    from collections import OrderedDict

    import numpy as np

    from smcgen.runtime.gate import resolver as gate
    from smcgen.verify.override import gate_override_3

    assert gate_override_3(paper_design).status == "pass"
    design = gate._design
    F0 = np.array(paper_design.spec.controller.F.tolist(), float)
    monkeypatch.setattr(gate, "_design", lambda A11, A12, F, Q, P, P_design=None: design(A11, A12, F0, Q, P, P_design))
    monkeypatch.setattr(gate, "_CACHE", OrderedDict())
    monkeypatch.setattr(gate, "_DESIGNS", OrderedDict())
    c = gate_override_3(paper_design)
    assert not c.passed and "does not solve (3)" in c.detail, c.detail
