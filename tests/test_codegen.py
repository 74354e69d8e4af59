"""Generated code = CasADi VM = SymPy; artifacts never drift from derivation/."""

from __future__ import annotations

import json
import subprocess
import sys

import casadi as ca
import numpy as np
import pytest
import sympy as sp

from conftest import PAPER_SPEC, ROOT, needs_cc
from smcgen.core.errors import CodegenError
from smcgen.emit.codegen import build_functions
from smcgen.laws import get_law
from smcgen.model.expr import FUNCTIONS, parse_expr
from smcgen.model.to_casadi import to_casadi


def _rand_inputs(design, law, rng):
    n, m = design.n, design.m
    y = rng.normal(scale=0.5, size=n)
    nc = len(get_law(law).state_names(m))
    xc = rng.normal(scale=0.3, size=nc)
    if law != "reference":
        xc[m] = abs(xc[m])
        xc[m + 1] = rng.integers(0, 2)
    return y, xc


def _subs_for(design, law, y, xc, pvec, dt):
    subs = dict(zip(design.spec.plant.x, map(sp.Float, y)))
    k = 0
    for par in design.params:
        for s in par.symbols:
            subs[s] = sp.Float(pvec[k], 30)
            k += 1
    subs[design.dt] = sp.Float(dt)
    if law == "reference":
        subs[design.laws["reference"]["state"][0]] = sp.Float(xc[0])
    else:
        subs.update(zip(list(design.I), map(sp.Float, xc[: design.m])))
        subs[design.va] = sp.Float(xc[design.m])
        subs[design.mode] = sp.Float(xc[design.m + 1])
    return subs


@pytest.mark.parametrize("law", ["fixed", "adaptive", "reference"])
def test_casadi_matches_sympy_at_random_points(paper_design, paper_artifacts, law):
    rng = np.random.default_rng(42)
    funcs = build_functions(paper_design)
    ctrl = funcs[f"plasma_torch_controller_{law}"]
    exprs = paper_design.laws[law]
    p = paper_artifacts.parameter_vector(x0=np.array([0.4, 0.2, 0.2]))
    for _ in range(20):
        y, xc = _rand_inputs(paper_design, law, rng)
        u, xcn, log = (np.asarray(v).ravel() for v in ctrl(y, xc, p, 1e-3))
        subs = _subs_for(paper_design, law, y, xc, p, 1e-3)
        u_ref = np.array([float(e.xreplace(subs).evalf(30)) for e in exprs["u"]])
        s_ref = np.array([float(e.xreplace(subs).evalf(30)) for e in exprs["sigma"]])
        nxt = np.array([float(e.xreplace(subs).evalf(30)) for e in exprs["state_next"]])
        np.testing.assert_allclose(u, u_ref, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(log[2 * paper_design.m : 3 * paper_design.m], s_ref, rtol=1e-12, atol=1e-13)
        np.testing.assert_allclose(xcn, nxt, rtol=1e-12, atol=1e-13)


@needs_cc
@pytest.mark.parametrize("law", ["fixed", "adaptive", "reference"])
def test_compiled_equals_vm(paper_artifacts, law):
    rng = np.random.default_rng(7)
    name = paper_artifacts.law_entry(law)["step"]
    compiled = paper_artifacts.function(name)
    vm = ca.Function.deserialize(paper_artifacts.manifest["functions"][name])
    p = paper_artifacts.parameter_vector(x0=np.array([0.4, 0.2, 0.2]))
    nc = compiled.size1_in(1)
    for _ in range(50):
        args = [
            rng.normal(size=3),
            np.abs(rng.normal(size=nc)),
            p,
            rng.normal(size=3),
            rng.normal(scale=0.01, size=3),
            1e-3,
        ]
        for a, b in zip(compiled(*args), vm(*args)):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-14, atol=1e-14)


def test_every_expression_function_has_a_conversion():
    x = sp.Symbol("x", real=True)
    t = sp.Symbol("t", real=True)
    names = {"x": x, "t": t}
    calls = {f: f"{f}(x)" for f in FUNCTIONS}
    calls.update({"min": "min(x, 2, t)", "max": "max(x, t)", "ifelse": "ifelse(x < 1 and not t > 2 or x == t, x, 2)"})
    if "log" in calls:
        calls["log"] = "log(x + 3)"
    if "sqrt" in calls:
        calls["sqrt"] = "sqrt(x + 3)"
    X, T = ca.SX.sym("x"), ca.SX.sym("t")
    rng = np.random.default_rng(1)
    for fname, text in calls.items():
        e = parse_expr(text, names, where=fname)
        f = ca.Function("f", [X, T], [to_casadi(e, {x: X, t: T})])
        for _ in range(5):
            xv, tv = rng.uniform(-2, 2, 2)
            ref = float(e.subs({x: xv, t: tv}).evalf())
            assert float(f(xv, tv)) == pytest.approx(ref, rel=1e-12, abs=1e-14), text


def test_unknown_node_is_named():
    x = sp.Symbol("x")
    with pytest.raises(CodegenError, match="besselj"):
        to_casadi(sp.besselj(0, x), {x: ca.SX.sym("x")})
    with pytest.raises(CodegenError, match="symbol y"):
        to_casadi(sp.Symbol("y") + 1, {})


def test_generated_folder_does_not_drift(tmp_path):
    """Regenerating the committed artifacts gives the same bytes."""
    from smcgen.build.pipeline import generate

    committed = ROOT / "generated" / "plasma_torch"
    generate(PAPER_SPEC, tmp_path, quiet=True)
    hint = "differs from what derivation/plasma_torch.toml gives: run `smcgen generate derivation/plasma_torch.toml`"
    committed_files = [f for f in sorted(committed.iterdir()) if not f.name.startswith(".")]  # .source.json: local
    for f in committed_files:
        if f.name == "manifest.json":
            continue
        assert (tmp_path / f.name).read_bytes() == f.read_bytes(), f"generated/plasma_torch/{f.name} {hint}"
    assert sorted(p.name for p in tmp_path.iterdir() if not p.name.startswith(".")) == [f.name for f in committed_files]
    old = json.loads((committed / "manifest.json").read_text())
    new = json.loads((tmp_path / "manifest.json").read_text())
    # P comes from a floating-point solver: allow rounding-level differences between machines there
    for man in (old, new):
        man.pop("manifest_sha256")
    old_p, new_p = old.pop("parameters"), new.pop("parameters")
    old_l, new_l = old.pop("lyapunov"), new.pop("lyapunov")
    assert old == new, f"generated/plasma_torch/manifest.json {hint}"
    assert [{k: v for k, v in e.items() if k != "value"} for e in old_p] == [
        {k: v for k, v in e.items() if k != "value"} for e in new_p
    ]
    for a, b in zip(old_p, new_p):
        np.testing.assert_allclose(np.array(a["value"], float), np.array(b["value"], float), rtol=1e-13, atol=1e-15)
    for key in ("P", "Q"):
        np.testing.assert_allclose(old_l[key], new_l[key], rtol=1e-13, atol=1e-15)
    assert old_l["source"] == new_l["source"]


def test_manifest_records_versions_and_hash():
    man = json.loads((ROOT / "generated" / "plasma_torch" / "manifest.json").read_text())
    assert man["versions"]["casadi"] == ca.__version__
    assert man["compiler"]["flags"] == ["-O3", "-fPIC", "-shared"]
    from smcgen.core._hashing import spec_hash
    from smcgen.core._toml import read_toml

    assert man["spec_hash"] == spec_hash(read_toml(PAPER_SPEC))


@needs_cc
def test_runtime_path_imports_no_sympy(tmp_path):
    from smcgen.build.provenance import provenance

    # the committed artifacts verified once (docs/security.md: the first use on a machine derives); then trusted
    assert provenance(ROOT / "generated" / "plasma_torch")[0]
    code = (
        "import sys\n"
        "from smcgen.build.pipeline import ensure_artifacts\n"
        "from smcgen.engines.simulator import simulate\n"
        f"art = ensure_artifacts({str(PAPER_SPEC)!r}, {str(ROOT / 'generated' / 'plasma_torch')!r})\n"
        "res = simulate(art, 'nominal')\n"
        "assert res.ok\n"
        "bad = [m for m in sys.modules if m.split('.')[0] in ('sympy', 'control', 'mpmath')]\n"
        "assert not bad, bad\n"
        "print('clean')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path, check=False)
    assert out.returncode == 0, out.stderr
    assert "clean" in out.stdout
    assert "regenerating" not in out.stderr
