"""smcgen verify: every check passes on the paper spec and fails when it should.

Wrong designs are built from the paper's design with ``dataclasses.replace``
(a wrong P, a law with a sign error, a law without the phi' term, a sign error
in C1, ...) or from specs that differ in one key; each test shows the check
failing with a message that says what is wrong.
"""

from __future__ import annotations

import copy
import dataclasses
import json

import numpy as np
import pytest
import sympy as sp

from conftest import PAPER_SPEC, ROOT, smcgen_run, with_P_scaled
from smcgen import verify
from smcgen.cli import main
from smcgen.core.errors import VerificationError
from smcgen.derivation.design import derive
from smcgen.model.spec import load_spec, parse_spec

SPECS = ROOT / "tests" / "specs"
PRINTED_P = SPECS / "paper_printed_P.toml"
ASSUMPTIONS = {"assumption_1_controllable", "closed_loop_hurwitz", "q_positive_definite", "p_solves_3"}
IDENTITIES = {
    "regular_form_1_2",
    "sliding_dynamics_7_8",
    "lyapunov_derivative_10",
    "terminal_manifold_12",
    "sigma_dot_13_14",
    "sigma_dot_21",
    "sigma_dot_29",
    "switch_rule_22",
}


def by_name(design) -> dict[str, verify.Check]:
    return {c.name: c for c in verify.run_checks(design)}


@pytest.fixture(scope="module")
def paper_checks(paper_design):
    return by_name(paper_design)


def with_law(d, law: str, **entries):
    laws = {k: dict(v) for k, v in d.laws.items()}
    laws[law].update(entries)
    return dataclasses.replace(d, laws=laws)


def with_values(d, **named):
    """Replace design parameter values by name (scalars) or symbol dict."""
    values = dict(d.values)
    for name, v in named.items():
        values[d.sym[name]] = sp.Rational(v)
    return dataclasses.replace(d, values=values)


def raw_paper() -> dict:
    from smcgen.core._toml import read_toml

    return read_toml(PAPER_SPEC)


# --------------------------------------------------------------------------- the paper spec passes


def test_paper_spec_passes_every_assumption_and_identity(paper_checks):
    failed = [c for c in paper_checks.values() if not c.passed]
    assert not failed, [(c.name, c.detail) for c in failed]
    assert {n for n, c in paper_checks.items() if c.assumption} == ASSUMPTIONS
    for name in IDENTITIES | ASSUMPTIONS:
        assert paper_checks[name].status == "pass", (name, paper_checks[name].detail)


def test_paper_P_exact_and_to_1e12(paper_checks, paper_design):
    c = paper_checks["p_solves_3"]
    assert c.method == "exact" and c.residual <= 1e-12
    assert "[[11/10, 1/10], [1/10, 3/25]]" in c.detail
    P, _, how = verify.exact_P(paper_design)
    assert P == sp.Matrix([[sp.Rational(11, 10), sp.Rational(1, 10)], [sp.Rational(1, 10), sp.Rational(3, 25)]])
    assert "exactly" in how
    assert paper_checks["lyapunov_derivative_10"].method == "exact"
    assert "identically 0" in paper_checks["lyapunov_derivative_10"].detail


def test_every_check_names_its_equation(paper_checks, paper_design):
    # every registered check, but a law's own check (smcgen.verify.closed_loop) only where the law is derived
    listed = [fn.__name__ for fn in verify.CHECKS if verify.base.LISTED.get(fn.__name__, lambda d: True)(paper_design)]
    assert list(paper_checks) == listed and "super_twisting_5_1" in listed
    for c in paper_checks.values():
        # the paper's equation numbers, its Assumption 1, or a section of the contract (super_twisting, 5.4)
        assert c.equation.startswith(("(", "Assumption", "CONTRACT", "5.")), c
        assert c.status in verify.STATUSES and c.passed == (c.status != "fail")
        assert c.detail


def test_paper_claim_findings_are_reported(paper_checks):
    assert paper_checks["decay_11"].status == "finding" and "strict" in paper_checks["decay_11"].detail
    v3 = paper_checks["lyapunov_v3_25_28"].detail
    assert "all with v_a < v" in v3 and "Omega -> 0" in v3
    v4 = paper_checks["lyapunov_v4_30_33"].detail
    assert "v_psb(0) = 0 needs sigma(0) = 0" in v4 and "is exact (m = 1)" in v4
    assert "negative" in paper_checks["reaching_time_17_20"].detail
    assert "lacks" not in paper_checks["paper_9_as_printed"].detail  # says what, not a canned phrase
    assert "first brace without its factor P" in paper_checks["paper_9_as_printed"].detail
    assert "-gamma/e" in paper_checks["phi_text_3_1"].detail


def test_check_rejects_contradictory_status():
    with pytest.raises(ValueError, match="contradicts"):
        verify.Check("x", "(1)", True, "d", status="fail")


# --------------------------------------------------------------------------- the command line


def test_cli_table_exit_0(capsys, shared_verify):
    assert main(["verify", str(PAPER_SPEC)]) == 0
    out = capsys.readouterr().out
    for name in ASSUMPTIONS | IDENTITIES:
        assert name in out
    summary = " ".join(out.split("\n\n")[-1].split())
    assert "design checks:" in summary and " 0 FAIL" in summary and "FAIL" not in summary.replace("0 FAIL", ""), summary
    assert max(len(line) for line in out.splitlines()) <= 100
    assert out.count("Notes on the paper's own proofs") == 1  # the paper's notes once, after the table


def test_cli_json_is_the_contract_object(capsys, shared_verify):
    assert main(["verify", str(PAPER_SPEC), "--json"]) == 0
    obj = json.loads(capsys.readouterr().out)
    assert set(obj) == {"P", "Q", "checks"}
    np.testing.assert_allclose(obj["P"], [[1.1, 0.1], [0.1, 0.12]], rtol=1e-12, atol=1e-14)
    assert obj["Q"] == [[1.0, 0.0], [0.0, 1.0]]
    for c in obj["checks"]:
        assert {"name", "passed", "detail"} <= set(c) and isinstance(c["passed"], bool)


def test_printed_P_fails_and_names_3(capsys, shared_verify):
    assert main(["verify", str(PRINTED_P)]) == 1
    text = capsys.readouterr().out
    assert max(len(line) for line in text.splitlines()) <= 100  # wrapped at 100 columns
    blocks = [" ".join(b.split()) for b in text.split("\nFAIL")[1:]]  # a FAIL row and its wrapped detail
    assert any(b.split()[0] == "p_solves_3" and "(3)" in b and "NOT positive definite" in b for b in blocks)
    assert main(["verify", str(PRINTED_P), "--json"]) == 1
    obj = json.loads(capsys.readouterr().out)
    np.testing.assert_allclose(obj["Q"], [[-5, -0.1], [-0.1, 7]], atol=1e-12)
    failed = {c["name"]: c for c in obj["checks"] if not c["passed"]}
    assert {"p_solves_3", "q_positive_definite"} <= set(failed)
    assert all(c["equation"] in ("(3)", "(11)") for c in failed.values())


def test_invalid_spec_exit_2(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    import tomllib

    text = PAPER_SPEC.read_text().replace("exponent = [5, 3]                   # a/b", "exponent = [4, 3]  # a/b")
    bad.write_text(text)
    assert tomllib.loads(text)["controller"]["exponent"] == [4, 3]
    assert main(["verify", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "controller.exponent" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_generate_refuses_failed_assumption_and_force_marks_manifest(tmp_path):
    from smcgen.build.pipeline import generate

    spec = load_spec(PRINTED_P)
    out = tmp_path / "refused"
    with pytest.raises(VerificationError, match=r"p_solves_3 \(3\)"):
        generate(spec, out, quiet=True)
    assert not out.exists() or not any(out.iterdir())
    forced = generate(spec, tmp_path / "forced", force=True, quiet=True)
    manifest = json.loads((forced / "manifest.json").read_text())
    assert manifest["forced"] is True
    assert {c["name"] for c in manifest["checks"] if not c["passed"] and c["assumption"]} >= {"p_solves_3"}
    from smcgen.artifacts.cache import cached_generation

    assert cached_generation(spec.hash) is None  # a refused or forced generation is never kept: derived every time


# --------------------------------------------------------------------------- each check fails when it should


def test_wrong_P_fails_3_and_10(paper_design):
    bad = with_P_scaled(paper_design, 1.01)
    c = by_name(bad)
    assert not c["p_solves_3"].passed and "residual of (3)" in c["p_solves_3"].detail
    assert c["p_solves_3"].residual > 1e-3
    assert not c["lyapunov_derivative_10"].passed
    assert "P does not solve (3)" in c["lyapunov_derivative_10"].detail


def test_P_in_the_code_differing_from_3_fails(paper_design):
    d = paper_design
    values = dict(d.values)
    values[d.sym["P"][0, 1]] = sp.Float(0.2, 17)
    c = verify.p_solves_3(dataclasses.replace(d, values=values))
    assert not c.passed and "differs from the P of (3)" in c.detail


def _law_without_phidot(d, vhat):
    rf = d.rf
    inner = (
        (d.C1 * rf.A11 + rf.A21) * rf.x1
        + (d.C1 * rf.A12 + rf.A22) * rf.x2
        + rf.f
        + d.sym["omega"] * d.spow
        + (vhat + d.sym["mu"]) * d.sw
    )
    return -rf.B.inv() * inner


def test_missing_phidot_fails_the_sigma_identities(paper_design):
    d = paper_design
    bad = with_law(d, "fixed", u=_law_without_phidot(d, d.sym["v"]))
    c = verify.sigma_dot_13_14(bad)
    assert not c.passed and "does not cancel" in c.detail and "gamma_0" in c.detail
    ad = d.laws["adaptive"]
    bad = with_law(d, "adaptive", u=_law_without_phidot(d, ad["vhat"]))
    for fn in (verify.sigma_dot_21, verify.sigma_dot_29):
        c = fn(bad)
        assert not c.passed, c.name
    # the proofs of Theorems 3 and 4 are the paper's algebra: they do not repeat the design's identity
    assert verify.lyapunov_v3_25_28(bad).passed and verify.lyapunov_v4_30_33(bad).passed


def test_sign_error_in_the_law_fails(paper_design):
    d = paper_design
    flip = 2 * d.rf.B.inv() * d.rf.f  # u = -B^-1(... + f ...) -> -B^-1(... - f ...)
    bad = with_law(d, "fixed", u=d.laws["fixed"]["u"] + flip)
    c = verify.sigma_dot_13_14(bad)
    assert not c.passed and "x**3" in c.detail
    bad = with_law(d, "adaptive", u=d.laws["adaptive"]["u"] - 2 * d.rf.B.inv() * d.sym["omega"] * d.spow)
    assert not verify.sigma_dot_21(bad).passed
    assert not verify.sigma_dot_29(bad).passed
    assert verify.sigma_dot_13_14(bad).passed  # the fixed law is untouched


def test_sign_error_in_C1_fails_7_10_and_11(paper_design):
    d = paper_design
    Phi = sp.diag(*d.phi)
    C1 = d.sym["F"] + Phi * d.rf.A12.T * d.sym["P"]
    bad = dataclasses.replace(d, C1=C1, s=C1 * d.rf.x1 + d.rf.x2)
    c = by_name(bad)
    assert not c["sliding_dynamics_7_8"].passed and "(4): C1" in c["sliding_dynamics_7_8"].detail
    assert not c["lyapunov_derivative_10"].passed
    # (9) and (11) are the paper's algebra on the target s, not on the design: they do not double-count it
    assert c["paper_9_as_printed"].passed and c["decay_11"].passed
    only_s = dataclasses.replace(d, s=C1 * d.rf.x1 + d.rf.x2)  # C1 right, s built with the wrong one
    bad_s = verify.sliding_dynamics_7_8(only_s)
    assert not bad_s.passed and "(7)" in bad_s.detail


def test_wrong_regular_form_fails(paper_design):
    d = paper_design
    bad = dataclasses.replace(d, rf=dataclasses.replace(d.rf, f=2 * d.rf.f))
    c = verify.regular_form_1_2(bad)
    assert not c.passed and "dynamics[2]" in c.detail


def test_positive_phi_fails_6_and_11(paper_design):
    d = paper_design
    values = dict(d.values)
    values[d.sym["gamma"][0]] = sp.Rational(-1, 10)
    bad = dataclasses.replace(d, values=values)
    c = verify.phi_5_6(bad)
    assert not c.passed and "phi > 0" in c.detail
    assert not verify.decay_11(bad).passed


def test_nonpositive_mu_fails_the_theorems(paper_design):
    bad = with_values(paper_design, mu=-1)
    for fn in (verify.reaching_16, verify.lyapunov_v3_25_28, verify.lyapunov_v4_30_33):
        c = fn(bad)
        assert not c.passed and "mu > 0" in c.detail, c.name


def test_wrong_switch_rule_fails(paper_design):
    d = paper_design
    ad = d.laws["adaptive"]
    bad = with_law(d, "adaptive", vhat=d.v_psb)  # the barrier gain from t = 0, no v_a
    c = verify.switch_rule_22(bad)
    assert not c.passed and "mode 0" in c.detail
    nxt = ad["state_next"].copy()
    nxt[d.m + 1] = sp.Integer(0)  # never switches
    assert not verify.switch_rule_22(with_law(d, "adaptive", state_next=nxt)).passed


def test_spow_without_sign_fails_12(paper_design):
    d = paper_design
    a, b = d.spec.controller.exponent
    bad = dataclasses.replace(d, spow=d.s.applyfunc(lambda z: sp.Abs(z) ** sp.Rational(a, b)))
    c = verify.terminal_manifold_12(bad)
    assert not c.passed and "sign(s)|s|^(a/b)" in c.detail


def test_reaching_time_check_fails_on_a_wrong_closed_form(paper_design, monkeypatch):
    import smcgen.verify.discrete

    # the module's own name (looked up per call): the package re-exports it
    monkeypatch.setattr(
        smcgen.verify.discrete, "s_on_manifold", lambda s0, omega, e, t: s0 * np.exp(-omega * np.asarray(t))
    )
    c = verify.reaching_time_17_20(paper_design)
    assert not c.passed and "numerical integration" in c.detail


def test_dt_too_large_fails_the_barrier_phase():
    raw = raw_paper()
    for sc in raw["scenario"].values():
        sc["dt"] = 0.005  # (v_psb + mu) dt > epsilon
    d = derive(parse_spec(raw))
    c = verify.quasi_sliding_band(d)
    assert not c.passed and "CANNOT hold" in c.detail
    b = verify.barrier_fixed_point(0.005, 0.3, 150.0, 0.2)
    assert b is None
    b = verify.barrier_fixed_point(0.001, 0.3, 150.0, 0.2)
    assert b is not None and abs(b - 0.001 * (b / (0.3 - b) + 150.2)) < 1e-12


def test_small_switch_fraction_warns():
    raw = raw_paper()
    raw["controller"]["switch_fraction"] = 0.1
    c = verify.quasi_sliding_band(derive(parse_spec(raw)))
    assert c.passed and c.status == "warning" and "NOT guaranteed" in c.detail


def test_sat_switching_identities_hold_and_16_is_a_finding():
    raw = raw_paper()
    raw["controller"].update(switching="sat", boundary_layer=0.05)
    c = by_name(derive(parse_spec(raw)))
    for name in ("sigma_dot_13_14", "sigma_dot_21", "sigma_dot_29"):
        assert c[name].status == "pass" and "sat(sigma/delta)" in c[name].detail
    assert c["reaching_16"].status == "finding" and "boundary layer" in c["reaching_16"].detail


# --------------------------------------------------------------------------- other plants


def test_two_input_plant_reports_the_m1_only_steps():
    c = by_name(derive(load_spec(SPECS / "coupled4.toml")))
    assert all(x.passed for x in c.values())
    assert "not the derivative of (24) for m = 2" in c["lyapunov_v4_30_33"].detail
    assert "not defined for m = 2" in c["paper_9_as_printed"].detail
    assert c["p_solves_3"].method == "exact"


def test_spec_giving_P_implies_Q_exactly():
    c = verify.p_solves_3(derive(load_spec(SPECS / "dcmotor.toml")))
    assert c.passed and c.method == "exact" and "[[2, 0], [0, 5/2]]" in c.detail


def test_irrational_blocks_use_the_numeric_bound():
    raw = raw_paper()
    raw["plant"]["dynamics"][0] = "y + 0.5*sin(pi/4)*x"  # A11 has sqrt(2): no exact solve
    raw["controller"]["F"] = [[6, 5]]
    d = derive(parse_spec(raw))
    assert verify.exact_P(d)[0] is None
    c = by_name(d)
    assert c["p_solves_3"].passed and c["p_solves_3"].method == "numeric"
    assert c["lyapunov_derivative_10"].passed and c["lyapunov_derivative_10"].method == "numeric"
    assert "no exact P" in c["lyapunov_derivative_10"].detail


def test_tables_and_json_keep_every_field(paper_checks):
    text = verify.format_table(list(paper_checks.values()))
    assert text.splitlines()[0].split()[:3] == ["STATUS", "CHECK", "EQUATION"]
    for c in paper_checks.values():
        assert set(c.as_dict()) == {
            "name",
            "equation",
            "passed",
            "detail",
            "residual",
            "assumption",
            "status",
            "method",
            "kind",
        }
    json.dumps([c.as_dict() for c in paper_checks.values()])
    assert copy.deepcopy(paper_checks)  # frozen dataclasses, plain data


@pytest.mark.parametrize(
    ("edit", "failing"),
    [
        (lambda r: r["plant"]["dynamics"].__setitem__(0, "-x"), {"assumption_1_controllable"}),
        (lambda r: r["controller"].__setitem__("F", [[-5, 5]]), {"closed_loop_hurwitz", "p_solves_3"}),
        (lambda r: r["controller"].__setitem__("Q", [[1, 0], [0, -1]]), {"q_positive_definite", "p_solves_3"}),
    ],
    ids=["uncontrollable", "not_hurwitz", "Q_indefinite"],
)
def test_each_design_assumption_can_fail(edit, failing):
    raw = raw_paper()
    edit(raw)
    c = by_name(derive(parse_spec(raw)))
    assert failing <= {n for n, x in c.items() if not x.passed and x.assumption}, {n: x.detail for n, x in c.items()}


def test_verify_json_is_strict_json_for_a_singular_design(tmp_path):
    """(3) singular: P is undefined; --json still is strict JSON (null, not NaN) and exit 1."""
    import json as _json
    import sys as _sys

    spec = tmp_path / "singular.toml"
    spec.write_text(PAPER_SPEC.read_text().replace("F = [[5, 5]]", "F = [[0, 0]]"))
    out = smcgen_run(
        [_sys.executable, "-m", "smcgen", "verify", str(spec), "--json"], capture_output=True, text=True, check=False
    )
    assert out.returncode == 1, out.stderr

    def refuse(constant):
        raise ValueError(f"not strict JSON: {constant}")

    obj = _json.loads(out.stdout, parse_constant=refuse)
    assert obj["P"] == [[None, None], [None, None]]
    failed = {c["name"] for c in obj["checks"] if not c["passed"]}
    assert {"closed_loop_hurwitz", "p_solves_3"} <= failed


# --------------------------------------------------------------------------- planted bugs (issue 10)
#
# Each design check against a design with one real bug; the targets of the checks are written from the
# paper's equations (smcgen.verify.base.targets), so a bug in the design module is not also in the target.


def test_every_check_has_a_kind_and_findings_are_notes(paper_checks):
    assert set(verify.KIND_OF) == {fn.__name__ for fn in verify.CHECKS}
    assert set(verify.KIND_OF.values()) <= set(verify.KINDS)
    for c in paper_checks.values():
        assert c.kind in verify.KINDS, c
        assert (c.kind == "note") == (c.status == "finding"), c
        assert verify.KIND_OF[c.name] == ("paper" if c.kind == "note" else c.kind), c
    design = {n for n, c in paper_checks.items() if c.kind == "design"}
    assert ASSUMPTIONS | IDENTITIES | {"phi_5_6", "quasi_sliding_band"} <= design
    assert not {"paper_9_as_printed", "decay_11", "reaching_16", "lyapunov_v3_25_28"} & design


def test_summary_counts_design_checks_apart(paper_checks):
    checks = list(paper_checks.values())
    line = verify.summary_line(checks)
    n = {k: sum(c.kind == k for c in checks) for k in verify.KINDS}
    assert line.startswith(f"{n['design']} design checks: ")
    assert f"; {n['paper']} propert" in line and "of the paper's algebra (all hold)" in line
    assert f"; {n['note']} notes on the paper's own claims (NOTE)" in line
    assert n["note"] >= 5 and n["paper"] >= 1
    text = verify.format_table(checks)
    assert " ".join(text.split("\n\n")[-1].split()) == line


def test_adaptive_law_built_from_the_fixed_law_fails(paper_design):
    d = paper_design
    bad = with_law(d, "adaptive", u=d.laws["fixed"]["u"])
    for fn in (verify.sigma_dot_21, verify.sigma_dot_29):
        c = fn(bad)
        assert not c.passed and "does not cancel" in c.detail, (c.name, c.detail)
    whole = dataclasses.replace(d, laws={**d.laws, "adaptive": d.laws["fixed"]})  # gain v, no v_a
    assert not verify.sigma_dot_21(whole).passed
    assert not verify.switch_rule_22(whole).passed


def _flipped_switching(monkeypatch):
    import smcgen.derivation.design
    import smcgen.laws.symbolic

    original = smcgen.laws.symbolic.switching_function

    def flipped(z, kind, delta):
        return -original(z, kind, delta)

    monkeypatch.setattr(smcgen.laws.symbolic, "switching_function", flipped)
    monkeypatch.setattr(smcgen.derivation.design, "switching_function", flipped)


@pytest.mark.parametrize("switching", ["sign", "tanh"])
def test_switching_sign_flipped_in_the_design_fails(monkeypatch, switching):
    raw = raw_paper()
    if switching != "sign":
        raw["controller"].update(switching=switching, boundary_layer=0.05)
    _flipped_switching(monkeypatch)
    bad = derive(parse_spec(raw))
    for fn in (verify.sigma_dot_13_14, verify.sigma_dot_21, verify.sigma_dot_29):
        c = fn(bad)
        assert not c.passed and "does not cancel" in c.detail, (c.name, c.detail)


def test_switching_parameter_of_another_function_fails(paper_design):
    bad = with_values(paper_design, switching=2)  # the code runs tanh, the spec says sign
    assert not verify.sigma_dot_13_14(bad).passed
    assert not verify.sigma_dot_21(bad).passed


def test_equivalent_law_written_differently_passes_at_points():
    raw = raw_paper()
    raw["controller"].update(switching="sat", boundary_layer=0.05)
    d = derive(parse_spec(raw))
    law = d.laws["fixed"]
    mins = {}
    for a in law["u"].atoms(sp.Min):
        inner = [b for b in a.args if isinstance(b, sp.Max)]
        if inner:
            z = next(b for b in inner[0].args if b != -1)
            mins[a] = sp.Max(sp.Min(z, 1), -1)  # sat(z) with the clips the other way round
    assert mins
    c = verify.sigma_dot_13_14(with_law(d, "fixed", u=law["u"].xreplace(mins)))
    assert c.passed and "symbolic+points" in c.detail


def _unsquared(d):
    x1, ref = d.rf.x1, d.sym["x1_ref"]
    ratio = sp.sqrt((x1.T * x1)[0]) / sp.sqrt((ref.T * ref)[0])  # |x1|/|x1_ref|, not squared
    phi = sp.Matrix([-d.sym["gamma"][i] * sp.exp(-ratio) for i in range(d.m)])
    C1 = d.sym["F"] - sp.diag(*phi) * d.rf.A12.T * d.sym["P"]
    phidot = sp.Matrix([(sp.Matrix([phi[i]]).jacobian(x1) * d.x1dot)[0] for i in range(d.m)])
    return dataclasses.replace(d, phi=phi, phidot=phidot, C1=C1, s=C1 * x1 + d.rf.x2)


def test_phi_with_unsquared_norm_fails(paper_design):
    bad = _unsquared(paper_design)
    c = verify.phi_5_6(bad)
    assert not c.passed and "not (5)-(6)" in c.detail
    assert not verify.sliding_dynamics_7_8(bad).passed
    wrong_dot = dataclasses.replace(paper_design, phidot=2 * paper_design.phidot)
    c = verify.phi_5_6(wrong_dot)
    assert not c.passed and "phi'" in c.detail


def test_guard_mapping_inverted_fails(paper_design, monkeypatch):
    import smcgen.derivation.design

    sat = paper_design.values[paper_design.sym["saturate"]]
    c = verify.switch_rule_22(with_values(paper_design, saturate=1 - sat))
    assert not c.passed and "guard" in c.detail
    monkeypatch.setattr(smcgen.derivation.design, "GUARD_CODES", {"readapt": 1, "saturate": 0})
    c = verify.switch_rule_22(derive(load_spec(PAPER_SPEC)))
    assert not c.passed and "runtime's code" in c.detail and "points differ" in c.detail


def test_guard_expression_inverted_fails(paper_design):
    d = paper_design
    ad = d.laws["adaptive"]
    vhat = ad["vhat"]
    flip = {a: sp.Piecewise((a.args[1].expr, a.args[0].cond), (a.args[0].expr, True)) for a in vhat.atoms(sp.Piecewise)}
    inner = [a for a in flip if a.has(d.sym["v_max"]) and not a.has(d.mode)]
    assert inner
    c = verify.switch_rule_22(with_law(d, "adaptive", vhat=vhat.xreplace({inner[0]: flip[inner[0]]})))
    assert not c.passed and "guard" in c.detail


def test_switch_rule_sees_sigma_of_both_signs(paper_design):
    d = paper_design
    ad = d.laws["adaptive"]
    signed = {d.norm_sigma: d.sigma[0]}  # sigma_1 in place of |sigma|: right for sigma >= 0 only
    bad = with_law(d, "adaptive", vhat=ad["vhat"].xreplace(signed), state_next=ad["state_next"].xreplace(signed))
    c = verify.switch_rule_22(bad)
    assert not c.passed and "sigma = [-" in c.detail, c.detail


def test_switch_rule_for_two_inputs():
    d = derive(load_spec(SPECS / "coupled4.toml"))
    assert verify.switch_rule_22(d).passed
    ad = d.laws["adaptive"]
    one_axis = {d.norm_sigma: sp.Abs(d.sigma[0])}  # the norm of the first channel only
    c = verify.switch_rule_22(with_law(d, "adaptive", vhat=ad["vhat"].xreplace(one_axis)))
    assert not c.passed and "points differ" in c.detail


def test_barrier_gain_wrong_fails_29(paper_design):
    d = paper_design
    half = sp.Rational(1, 2)
    eps = d.sym["epsilon"]
    vhat = sp.Piecewise((d.va, d.mode < half), (2 * d.v_psb, d.norm_sigma < eps), (d.va, True))
    bad = with_law(d, "adaptive", vhat=vhat, u=d.u_vhat.xreplace({d.vhat: vhat}))
    c = verify.sigma_dot_29(bad)
    assert not c.passed and "v_psb" in c.detail
    assert verify.sigma_dot_21(bad).passed  # the cancellation holds for any gain
    assert not verify.switch_rule_22(bad).passed


def test_A21_sign_flip_absorbed_into_f_fails(paper_design):
    d = paper_design
    rf = d.rf
    bad = dataclasses.replace(d, rf=dataclasses.replace(rf, A21=-rf.A21, f=rf.f + 2 * rf.A21 * rf.x1))
    assert (bad.rf.dynamics() - rf.dynamics()).applyfunc(sp.expand) == sp.zeros(d.n, 1)  # re-assembles
    c = verify.regular_form_1_2(bad)
    assert not c.passed and "A21" in c.detail and "df/dx at x = 0" in c.detail


def test_state_dependent_input_gain_passes_the_regular_form():
    d = derive(load_spec(ROOT / "derivation" / "two_link_arm.toml"))
    c = verify.regular_form_1_2(d)
    assert c.passed and "B depends on the states" in c.detail and "f(0)" in c.detail, c.detail
    rf = d.rf
    bad = dataclasses.replace(d, rf=dataclasses.replace(rf, B=rf.B.xreplace({d.x[1]: d.x[1] + rf.u[0]})))
    c = verify.regular_form_1_2(bad)
    assert not c.passed and "inputs" in c.detail


def test_wrong_C1_alone_fails(paper_design):
    d = paper_design
    bad = dataclasses.replace(d, C1=d.sym["F"])  # phi left out of C1
    c = verify.sliding_dynamics_7_8(bad)
    assert not c.passed and "(4): C1" in c.detail


def test_wrong_P_value_in_the_code_fails(paper_design):
    d = paper_design
    values = dict(d.values)
    values[d.sym["P"][1, 1]] = values[d.sym["P"][1, 1]] * 2  # the generated code's P, lyap's P untouched
    bad = dataclasses.replace(d, values=values)
    assert not verify.p_solves_3(bad).passed
    assert not verify.lyapunov_derivative_10(bad).passed


def test_wrong_sigma_and_integrator_fail_12(paper_design):
    d = paper_design
    bad = dataclasses.replace(d, sigma=d.s - d.sym["omega"] * d.I)
    c = verify.terminal_manifold_12(bad)
    assert not c.passed and "sigma - (s + omega I)" in c.detail
