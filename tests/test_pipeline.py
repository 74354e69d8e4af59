"""Spec -> regular form -> P -> design: the paper plant and its numbers."""

from __future__ import annotations

import numpy as np
import pytest
import sympy as sp

from smcgen.core.errors import SpecError
from smcgen.core.lyapunov import solve_P, solve_P_exact
from smcgen.model.regform import regular_form
from smcgen.model.spec import parse_spec


def test_paper_regular_form_matches_35_36(paper_spec):
    rf = regular_form(paper_spec.plant)
    a, b, c = sp.symbols("a b c", real=True)
    x, y = sp.symbols("x y", real=True)
    assert rf.A11 == sp.Matrix([[0, 1], [0, 0]])
    assert rf.A12 == sp.Matrix([[0], [1]])
    assert rf.A21 == sp.Matrix([[a, -b]])
    assert rf.A22 == sp.Matrix([[-1]])
    assert rf.B == sp.Matrix([[1]])
    # f is a scalar (m = 1), not the 2-vector printed under (36)
    assert sp.simplify(rf.f[0] - (-c * x * y - x**3)) == 0


def test_regular_form_reassembles_dynamics(paper_spec):
    rf = regular_form(paper_spec.plant)
    diff = (rf.dynamics() - sp.Matrix(paper_spec.plant.dynamics)).applyfunc(sp.expand)
    assert diff == sp.zeros(3, 1)


def test_lyap_convention_is_3_as_printed():
    """control.lyap(A, Q) solves A X + X A^T + Q = 0: check we solve A^T P + P A = -Q."""
    rng = np.random.default_rng(0)
    A11 = rng.normal(size=(3, 3))
    A12 = rng.normal(size=(3, 1))
    F = np.array([[3.0, 2.0, 4.0]])
    # pick F so that A11 - A12 F is Hurwitz: shift with a large diagonal
    A11 = A11 - 6 * np.eye(3)
    Q = np.diag([1.0, 2.0, 3.0])
    sol = solve_P(A11, A12, F, Q)
    Acl = A11 - A12 @ F
    assert np.linalg.norm(Acl.T @ sol.P + sol.P @ Acl + Q) < 1e-12 * np.linalg.norm(Q) * 10
    # the other convention would not solve (3) for a non-normal Acl
    wrong = np.linalg.norm(Acl @ sol.P + sol.P @ Acl.T + Q)
    assert wrong > 1e-3


def test_paper_P_from_Q_identity(paper_design):
    P = paper_design.lyap.P
    assert paper_design.lyap.residual < 1e-12
    exact = solve_P_exact(sp.Matrix([[0, 1], [-5, -5]]), sp.eye(2))
    assert exact == sp.Matrix([[sp.Rational(11, 10), sp.Rational(1, 10)], [sp.Rational(1, 10), sp.Rational(3, 25)]])
    np.testing.assert_allclose(P, np.array(exact, float), rtol=1e-13, atol=1e-15)
    # the paper's printed P does not solve (3) for F = [5 5], Q = I
    Pp = np.array([[0.6, -0.5], [-0.5, 0.6]])
    Acl = np.array([[0.0, 1.0], [-5.0, -5.0]])
    assert np.linalg.norm(Acl.T @ Pp + Pp @ Acl + np.eye(2)) > 1


def _spec_with(**plant):
    base = {
        "name": "t",
        "plant": {"states": ["x", "y"], "inputs": ["u"], "disturbances": ["w"], "dynamics": ["y", "-x + u + w"]},
        "controller": {
            "law": "adaptive",
            "F": [[2]],
            "Q": [[1]],
            "gamma": [0.1],
            "omega": 0.1,
            "exponent": [5, 3],
            "mu": 5,
            "epsilon": 0.3,
            "Gamma": 0.3,
            "va0": 0.1,
        },
        "scenario": {"nominal": {"t_final": 1.0, "dt": 0.01, "x0": [1.0, 0.0], "disturbance": ["0"]}},
    }
    base["plant"].update(plant)
    return base


@pytest.mark.parametrize(
    ("dynamics", "message"),
    [
        (["y + u", "-x + u + w"], "may not contain inputs"),
        (["x*y", "-x + u + w"], "linear in the states"),
        (["y + 1", "-x + u + w"], "linear in the states"),
        (["y", "-x + (x - 1)*u + w"], "input gain B\\(x\\) is nonsingular"),  # B(x0) = 0 (CONTRACT.md 5.4)
        (["y", "-x + 0*u + w"], "nonsingular input matrix"),
        (["y", "-x + u + 2*w"], "unit gain"),
        (["y", "-x + u + w**2"], "unit gain"),
        (["y", "-x + u*u + w"], "affine in the inputs"),
    ],
)
def test_not_regular_form_is_refused(dynamics, message):
    with pytest.raises(SpecError, match=message):
        parse_spec(_spec_with(dynamics=dynamics))


def test_regular_form_keeps_parameters_symbolic():
    spec = parse_spec(_spec_with(parameters={"k": 2.5, "g": 0.5}, dynamics=["y", "-k*x - g*y + g*u + w"]))
    rf = regular_form(spec.plant)
    k, g = sp.symbols("k g", real=True)
    assert rf.A21 == sp.Matrix([[-k]]) and rf.A22 == sp.Matrix([[-g]]) and rf.B == sp.Matrix([[g]])
    assert spec.plant.parameters["k"] == sp.Rational(5, 2)


def test_plant_names_never_collide_with_design_symbols():
    """A plant parameter called k or mu and a state called v stay distinct from the gains."""
    from smcgen.derivation.design import derive

    raw = _spec_with(parameters={"k": 2.0, "mu": 3.0}, states=["v", "y"], dynamics=["y", "-k*v - mu*y + u + w"])
    raw["controller"]["reference"] = {"G": [[1]]}
    raw["scenario"]["nominal"]["x0"] = [1.0, 0.0]
    d = derive(parse_spec(raw))
    k_plant, mu_plant, v_state = (sp.Symbol(s, real=True) for s in ("k", "mu", "v"))
    u_ref = d.laws["reference"]["u"][0]
    k_gain = d.laws["reference"]["state"][0]  # the gain k of [1], the law's controller state
    assert k_gain in u_ref.free_symbols and k_plant in u_ref.free_symbols and k_gain != k_plant
    u_fixed = d.laws["fixed"]["u"][0]
    assert {d.sym["mu"], mu_plant, d.sym["v"], v_state} <= u_fixed.free_symbols
    names = [p.name for p in d.params]
    # plant parameters are always plant.<name> in the table; overrides may use a bare name no controller key has
    assert names[:2] == ["plant.k", "plant.mu"] and names.count("mu") == 1


def test_generate_with_nothing_changed_does_not_derive(tmp_path):
    """A second `generate` of the same spec checks the hash and returns: no SymPy, no derivation."""
    import json
    import subprocess
    import sys

    from conftest import PAPER_SPEC
    from smcgen.build.pipeline import generate

    folder = generate(PAPER_SPEC, tmp_path / "art", quiet=True)
    mtime = (folder / "manifest.json").stat().st_mtime_ns
    code = (
        "import sys, json; from smcgen.build.pipeline import generate; "
        f"generate({str(PAPER_SPEC)!r}, {str(folder)!r}, quiet=True); "
        "print(json.dumps('sympy' in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert json.loads(out.stdout) is False
    assert (folder / "manifest.json").stat().st_mtime_ns == mtime
    # forced artifacts are never "current" for a generation without --force
    man = json.loads((folder / "manifest.json").read_text())
    assert man["forced"] is False


def test_a_term_not_differentiable_at_0_gets_a_note():
    """abs(x) in an x2 equation: A21 takes its derivative at 0 as 0 (the term goes into f), and the tool says so."""
    import pytest

    from smcgen.core.errors import SmcgenWarning

    raw = _spec_with(dynamics=["y", "-abs(x) - 2*sin(x) - y + u + w"])
    with pytest.warns(SmcgenWarning, match=r"Abs\(x\) is not differentiable at x = 0"):
        spec = parse_spec(raw)
    rf = regular_form(spec.plant)
    assert rf.A21[0, 0] == -2  # abs contributes nothing to the linear part


def test_generated_design_hands_on_the_generations_design_and_checks(tmp_path, monkeypatch):
    """``smcgen.generated_design``: after a generation in this process, the design it derived and its design
    checks (those ``run_checks(derive(spec))`` gives anew); None for a spec this process has not derived (another
    key order is another generation)."""
    import smcgen
    from conftest import ROOT
    from smcgen.artifacts import cache
    from smcgen.model.spec import load_spec

    text = (ROOT / "tests" / "specs" / "double_integrator.toml").read_text()
    path = tmp_path / "double_integrator.toml"
    path.write_text(text + "\n# generated_design\n")  # content of its own: not in the generation cache
    spec = load_spec(path)
    assert smcgen.generated_design(spec) is None
    monkeypatch.setattr(cache, "cached_generation", lambda gen_id: None)  # derived here, whatever the cache holds
    smcgen.generate(spec, tmp_path / "art", quiet=True)
    design, checks = smcgen.generated_design(spec)
    again = smcgen.run_checks(smcgen.derive(spec))
    assert [c.as_dict() for c in checks] == [c.as_dict() for c in again]
    assert design.spec.hash == spec.hash and design.laws.keys() == smcgen.derive(spec).laws.keys()
    # the same content with the plant's keys in another order: the same hash, another generation
    swapped = (text + "\n# generated_design\n").replace(
        'states = ["x", "v"]\ninputs = ["u"]', 'inputs = ["u"]\nstates = ["x", "v"]'
    )
    assert swapped != path.read_text()
    reordered = tmp_path / "reordered" / "double_integrator.toml"
    reordered.parent.mkdir()
    reordered.write_text(swapped)
    other = load_spec(reordered)
    assert other.hash == spec.hash and smcgen.generated_design(other) is None
