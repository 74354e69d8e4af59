"""Property-based tests (Hypothesis) over random controllable plants in the form (1)-(2).

A plant is drawn with n - m = r in 1..3 and m in 1..3 (n <= 6): integer A11, A12
(A12 of full rank, (A11, A12) controllable), A21, A22, a nonsingular integer B, and
for each x2 equation a nonlinearity from a small menu (some with a linear part at 0,
which the regular form must move into A21/A22). F places the sliding dynamics
A11 - A12 F at -1, -2, ..., Q = I. The plant is written as plain ODE text, exactly as
a user would, and goes through parse_spec like any spec. Checked:

1. the regular form finds the blocks it was built from, re-assembles the dynamics
   exactly, and f has neither a constant nor a linear part at 0 (CONTRACT.md section 2);
2. P solves (3): the control.lyap solution agrees with the exact rational solution
   and its residual is at rounding level; P is symmetric positive definite;
3. sigma' cancels as (14)-(16) say: differentiating s (4) directly along the spec's
   ODEs (not the design's phi') with u of (21), sigma' = s' + omega sig(s)^(a/b)
   equals -(vhat + mu) sgn(sigma) + w at random points, to 30 digits;
4. the generated C (compiled), CasADi's VM (the serialized functions) and SymPy
   agree on the controller and the step at random points.

Examples are few (each is a symbolic derivation, and in 4 a C compilation) so the
file runs in well under a minute.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from fractions import Fraction

import casadi as ca
import mpmath
import numpy as np
import sympy as sp
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from conftest import needs_cc
from smcgen.core.lyapunov import solve_P_exact
from smcgen.derivation.design import derive
from smcgen.emit.codegen import write_artifacts
from smcgen.laws.symbolic import replace
from smcgen.model.regform import regular_form
from smcgen.model.spec import parse_spec
from smcgen.runtime.loader import load_artifacts

# menu of nonlinearities: (template, linear coefficient of {a} at 0); {k} a nonzero integer,
# {a}, {b} state names, c a plant parameter
MENU = [
    ("0", 0),
    ("{k}*{a}*{b}", 0),
    ("{k}*{a}**3", 0),
    ("{k}*sin({a})", 1),  # linear part k*a: belongs to A21/A22
    ("{k}*{a}**2*{b}", 0),
    ("{k}*tanh({a})*{b}", 0),
    ("{k}*(cos({a}) - 1)", 0),
    ("c*{a}*{b}**2", 0),
    ("{k}*(exp({a}) - 1)", 1),  # linear part k*a
]


@dataclass
class RandomPlant:
    r: int
    m: int
    A11: sp.Matrix
    A12: sp.Matrix
    A21: sp.Matrix  # expected, including the linear parts of the nonlinearities
    A22: sp.Matrix
    B: sp.Matrix
    F: sp.Matrix
    spec: dict

    @property
    def n(self) -> int:
        return self.r + self.m


def _ints(draw, rows: int, cols: int, lo: int = -3, hi: int = 3) -> sp.Matrix:
    return sp.Matrix(rows, cols, lambda i, j: draw(st.integers(lo, hi)))


def _controllable(A11: sp.Matrix, A12: sp.Matrix) -> bool:
    r = A11.shape[0]
    blocks, cur = [A12], A12
    for _ in range(r - 1):
        cur = A11 * cur
        blocks.append(cur)
    return sp.Matrix.hstack(*blocks).rank() == r


def _place(A11: sp.Matrix, A12: sp.Matrix) -> sp.Matrix | None:
    """F (exact rationals) with eig(A11 - A12 F) = -1, ..., -r, or None."""
    r, m = A12.shape
    if m >= r:  # A12 has full row rank: A11 - A12 F = -diag(1..r) with F = A12^+ (A11 + diag(1..r))
        return A12.T * (A12 * A12.T).inv() * (A11 + sp.diag(*range(1, r + 1)))
    from scipy.signal import place_poles

    try:
        F = place_poles(np.array(A11, float), np.array(A12, float), -np.arange(1.0, r + 1)).gain_matrix
    except (ValueError, np.linalg.LinAlgError):
        return None
    Fq = sp.Matrix(m, r, lambda i, j: sp.Rational(Fraction(float(F[i, j])).limit_denominator(10**6)))
    eig = np.linalg.eigvals(np.array(A11 - A12 * Fq, float))
    return Fq if eig.real.max() < -0.5 else None


def _term(coef, name: str) -> str:
    return f"({coef})*{name}"


@st.composite
def random_plants(draw) -> RandomPlant:
    r = draw(st.integers(1, 3))
    m = draw(st.integers(1, 3))
    n = r + m
    A11 = _ints(draw, r, r)
    A12 = _ints(draw, r, m)
    assume(A12.rank() == min(r, m) and _controllable(A11, A12))
    F = _place(A11, A12)
    assume(F is not None)
    A21 = _ints(draw, m, r)
    A22 = _ints(draw, m, m)
    B = _ints(draw, m, m, -2, 2)
    assume(B.det() != 0)
    states = [f"x{i + 1}" for i in range(n)]
    inputs = [f"f{i + 1}" for i in range(m)]
    dists = [f"w{i + 1}" for i in range(m)]
    A21e, A22e = A21.copy(), A22.copy()
    dyn = []
    for i in range(r):
        terms = [_term(A11[i, j], states[j]) for j in range(r) if A11[i, j] != 0]
        terms += [_term(A12[i, j], states[r + j]) for j in range(m) if A12[i, j] != 0]
        dyn.append(" + ".join(terms) or "0")
    for i in range(m):
        terms = [_term(A21[i, j], states[j]) for j in range(r) if A21[i, j] != 0]
        terms += [_term(A22[i, j], states[r + j]) for j in range(m) if A22[i, j] != 0]
        template, linear = draw(st.sampled_from(MENU))
        k = draw(st.sampled_from([-2, -1, 1, 2]))
        a, b = draw(st.integers(0, n - 1)), draw(st.integers(0, n - 1))
        if template != "0":
            terms.append(template.format(k=k, a=states[a], b=states[b]))
        if linear:
            (A21e if a < r else A22e)[i, a if a < r else a - r] += k * linear
        terms += [_term(B[i, j], inputs[j]) for j in range(m) if B[i, j] != 0]
        terms.append(dists[i])
        dyn.append(" + ".join(terms))
    x0 = [0.3 + 0.1 * i for i in range(n)]
    spec = {
        "name": f"rand{n}x{m}",
        "plant": {"states": states, "inputs": inputs, "disturbances": dists, "parameters": {"c": 0.5}, "dynamics": dyn},
        "controller": {
            "law": "adaptive",
            "F": [[float(F[i, j]) for j in range(r)] for i in range(m)],
            "Q": np.eye(r).tolist(),
            "gamma": [0.1 * (i + 1) for i in range(m)],
            "omega": 0.2,
            "exponent": [5, 3],
            "mu": 20,
            "v": 0.3,
            "epsilon": 0.3,
            "Gamma": 0.3,
            "va0": 0.2,
            "switch_fraction": 0.5,
            "x1_ref": x0[:r],
        },
        "scenario": {
            "nominal": {"t_final": 0.1, "dt": 0.001, "x0": x0, "disturbance": [f"0.1*sin({i + 1}*t)" for i in range(m)]}
        },
    }
    return RandomPlant(r, m, A11, A12, A21e, A22e, B, F, spec)


def _exact_F(plant: RandomPlant) -> sp.Matrix:
    """F as the spec holds it (float text -> decimal rational), for exact checks."""
    return sp.Matrix([[sp.Rational(repr(v)) for v in row] for row in plant.spec["controller"]["F"]])


SETTINGS = settings(
    max_examples=8,
    deadline=None,
    derandomize=False,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much, HealthCheck.function_scoped_fixture],
)


@SETTINGS
@given(random_plants())
def test_regular_form_finds_the_blocks_and_reassembles(plant: RandomPlant) -> None:
    spec = parse_spec(plant.spec)
    rf = regular_form(spec.plant)
    assert rf.A11 == plant.A11 and rf.A12 == plant.A12 and rf.B == plant.B
    assert rf.A21 == plant.A21 and rf.A22 == plant.A22  # linear parts of sin/exp moved here
    diff = (rf.dynamics() - sp.Matrix(spec.plant.dynamics)).applyfunc(sp.expand)
    assert diff == sp.zeros(plant.n, 1)
    x = sp.Matrix(spec.plant.x)
    zero = {s: 0 for s in spec.plant.x}
    assert rf.f.subs(zero).applyfunc(sp.simplify) == sp.zeros(plant.m, 1)
    assert rf.f.jacobian(x).subs(zero).applyfunc(sp.simplify) == sp.zeros(plant.m, plant.n)


@SETTINGS
@given(random_plants())
def test_P_solves_3(plant: RandomPlant) -> None:
    design = derive(parse_spec(plant.spec))
    P = design.lyap.P
    Acl = plant.A11 - plant.A12 * _exact_F(plant)
    exact = solve_P_exact(Acl, sp.eye(plant.r))
    assert exact is not None
    Pe = np.array(exact, float)
    np.testing.assert_allclose(P, Pe, rtol=1e-9, atol=1e-12 * np.abs(Pe).max())
    assert np.array_equal(P, P.T)
    assert np.linalg.eigvalsh(P).min() > 0
    A = np.array(Acl, float)
    assert np.linalg.norm(A.T @ P + P @ A + np.eye(plant.r)) <= 1e-10 * max(1.0, np.linalg.norm(P))
    # the exact P solves (3) exactly
    assert (Acl.T * exact + exact * Acl + sp.eye(plant.r)).applyfunc(sp.simplify) == sp.zeros(plant.r, plant.r)


@SETTINGS
@given(plant=random_plants(), rnd=st.randoms(use_true_random=False))
def test_sigma_dot_cancels_as_14_to_16(plant: RandomPlant, rnd) -> None:
    spec = parse_spec(plant.spec)
    design = derive(spec)
    c = spec.controller
    # every number exact (P's binary doubles too), so that 40-digit arithmetic is 40-digit
    vals = {k: sp.Rational(v) for k, v in design.values.items() if v is not None}
    x = sp.Matrix(spec.plant.x)
    u_sym = sp.Matrix(spec.plant.u)
    # s (4) with the spec's numbers; differentiated directly along the spec's ODE text
    s = replace(design.s, vals)
    u = replace(design.u_vhat, vals)
    xdot = sp.Matrix(spec.plant.dynamics).xreplace(spec.plant.parameter_values)
    sigma = replace(design.sigma, vals)
    # compiled once per plant to mpmath at 40 digits (xreplace on these trees costs seconds a point)
    xs, Is, ws = list(spec.plant.x), list(design.I), list(spec.plant.w)
    at = [*xs, *Is, design.vhat]
    s_f = sp.lambdify(at, list(s), "mpmath")
    ds_f = sp.lambdify(at, s.jacobian(x).tolist(), "mpmath")
    u_f = sp.lambdify(at, list(u), "mpmath")
    sigma_f = sp.lambdify(at, list(sigma), "mpmath")
    flow_f = sp.lambdify([*xs, *u_sym, *ws], list(xdot), "mpmath")
    with mpmath.workdps(40):
        e = mpmath.mpf(c.exponent[0]) / c.exponent[1]
        mu, omega = (mpmath.mpf(sp.Rational(v).p) / sp.Rational(v).q for v in (c.mu, c.omega))
        for _ in range(3):
            xv = [mpmath.mpf(rnd.uniform(-0.8, 0.8)) for _ in xs]
            iv = [mpmath.mpf(rnd.uniform(-0.5, 0.5)) for _ in Is]
            vh = mpmath.mpf(rnd.uniform(0, 3))
            wv = [mpmath.mpf(rnd.uniform(-0.3, 0.3)) for _ in ws]
            point = [*xv, *iv, vh]
            flow = mpmath.matrix(flow_f(*xv, *u_f(*point), *wv))
            s_dot = mpmath.matrix(ds_f(*point)) * flow
            s_at = s_f(*point)
            sig_at = sigma_f(*point)
            for i in range(plant.m):
                sigma_dot = s_dot[i] + omega * mpmath.sign(s_at[i]) * abs(s_at[i]) ** e  # I' = sig(s)^(a/b)
                target = -(vh + mu) * mpmath.sign(sig_at[i]) + wv[i]
                scale = 1 + max(abs(float(v)) for v in (target, s_dot[i]))
                assert abs(float(sigma_dot - target)) <= 1e-25 * scale, (sigma_dot, target)


@needs_cc
@settings(
    max_examples=4,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much, HealthCheck.function_scoped_fixture],
)
@given(plant=random_plants(), rnd=st.randoms(use_true_random=False))
def test_compiled_equals_vm_equals_sympy(plant: RandomPlant, rnd, tmp_path_factory) -> None:
    spec = parse_spec(plant.spec)
    design = derive(spec)
    folder = write_artifacts(design, tmp_path_factory.mktemp("rand"))
    art = load_artifacts(folder, allow_vm=False)
    assert art.backend == "compiled"
    man = json.loads((folder / "manifest.json").read_text())
    n, m = plant.n, plant.m
    p = art.parameter_vector(x0=np.array(plant.spec["scenario"]["nominal"]["x0"]))
    psubs = {}
    k = 0
    for par in design.params:
        for s_ in par.symbols:
            psubs[s_] = sp.Float(p[k], 30)
            k += 1
    exprs = design.laws["adaptive"]
    for _ in range(4):
        y = np.array([rnd.uniform(-0.8, 0.8) for _ in range(n)])
        xc = np.array([rnd.uniform(-0.3, 0.3) for _ in range(m)] + [rnd.uniform(0, 2), float(rnd.randint(0, 1))])
        dt = 1e-3
        name = art.law_entry("adaptive")["controller"]
        compiled = [np.asarray(v, float).ravel() for v in art.function(name)(y, xc, p, dt)]
        vm = [np.asarray(v, float).ravel() for v in ca.Function.deserialize(man["functions"][name])(y, xc, p, dt)]
        for a, b in zip(compiled, vm, strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-13)
        subs = dict(psubs)
        subs.update(zip(spec.plant.x, map(sp.Float, y), strict=True))
        subs.update(zip(list(design.I), map(sp.Float, xc[:m]), strict=True))
        subs[design.va], subs[design.mode], subs[design.dt] = sp.Float(xc[m]), sp.Float(xc[m + 1]), sp.Float(dt)
        u_ref = np.array([float(e.xreplace(subs).evalf(30)) for e in exprs["u"]])
        next_ref = np.array([float(e.xreplace(subs).evalf(30)) for e in exprs["state_next"]])
        sigma_ref = np.array([float(e.xreplace(subs).evalf(30)) for e in exprs["sigma"]])
        scale = 1 + np.abs(u_ref).max()
        if np.abs(sigma_ref).min() < 1e-9:
            continue  # on the switching surface sgn(sigma) jumps: double and 30-digit sigma may differ in sign
        np.testing.assert_allclose(compiled[0], u_ref, rtol=1e-11, atol=1e-11 * scale)
        np.testing.assert_allclose(compiled[1], next_ref, rtol=1e-11, atol=1e-12)
        np.testing.assert_allclose(compiled[2][2 * m : 3 * m], sigma_ref, rtol=1e-11, atol=1e-12)
        # the step: compiled = VM
        step = art.law_entry("adaptive")["step"]
        args = [y, xc, p, np.array([rnd.uniform(-0.2, 0.2) for _ in range(3 * m)]), np.zeros(n), dt]
        for a, b in zip(art.function(step)(*args), ca.Function.deserialize(man["functions"][step])(*args), strict=True):
            np.testing.assert_allclose(np.asarray(a, float), np.asarray(b, float), rtol=1e-13, atol=1e-13)


def test_menu_templates_parse() -> None:
    """Every text of the menu is a valid expression for the parser (guards the strategy itself)."""
    for template, _ in MENU:
        text = template.format(k=2, a="x1", b="x2")
        spec = {
            "name": "m",
            "plant": {
                "states": ["x1", "x2"],
                "inputs": ["f1"],
                "disturbances": ["w1"],
                "parameters": {"c": 0.5},
                "dynamics": ["x2", f"{text} + f1 + w1"],
            },
            "controller": {
                "law": "adaptive",
                "F": [[1.0]],
                "Q": [[1.0]],
                "gamma": [0.1],
                "omega": 0.1,
                "exponent": [5, 3],
                "mu": 1,
                "epsilon": 0.3,
                "Gamma": 0.3,
                "va0": 0.0,
            },
            "scenario": {"s": {"t_final": 0.1, "dt": 0.01, "x0": [1.0, 0.0], "disturbance": ["0"]}},
        }
        assert len(parse_spec(spec).plant.dynamics) == 2


def test_replace_is_xreplace_without_re_evaluating_the_lattices(paper_design) -> None:
    """The laws' ``replace`` gives the tree SymPy's ``xreplace`` gives (it only skips re-evaluating Min/Max)."""
    d = paper_design
    rule = {d.vhat: sp.Symbol("v_test", positive=True)}
    assert replace(d.u_vhat, rule) == d.u_vhat.xreplace(rule)
    vals = {k: sp.Rational(v) for k, v in d.values.items() if v is not None}
    assert replace(d.sigma, vals) == d.sigma.xreplace(vals)
    z = sp.Symbol("z")
    lattice = sp.Max(z, -1, evaluate=False)
    assert replace(lattice, {z: sp.Integer(3)}) == 3  # free of symbols: evaluated, as sat() does
    assert replace(lattice, {z: 2 * z}).args == sp.Max(2 * z, -1, evaluate=False).args
