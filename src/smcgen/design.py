"""Symbolic design of the controller: (4)-(6), (12), (13), (21)-(24), (29), and [1].

Everything numeric (plant parameters, F, P, gains, x1_ref, the switching
function's kind and boundary layer) is a SymPy symbol here, so that one set of
generated functions serves every scenario, sweep and ablation of the same
structure.  :attr:`Design.values` maps each symbol to the spec's number.

The controller sees the measurement y = x + n; the expressions below are
written in the state symbols and evaluated at y (CONTRACT.md section 3).
Every expression is kept as a SymPy object so that notebooks can print it and
:mod:`smcgen.verify` can check it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import sympy as sp

from .lyapunov import LyapunovSolution, implied_Q, solve_P
from .regform import RegularForm, regular_form
from .spec import Spec

__all__ = ["SWITCHING_CODES", "Design", "Parameter", "derive"]

#: numeric code of the switching function (a runtime parameter of the generated code)
SWITCHING_CODES = {"sign": 0, "sat": 1, "tanh": 2}
HALF = sp.Rational(1, 2)


@dataclass(frozen=True)
class Parameter:
    """One named entry of the generated functions' parameter vector ``p``.

    ``symbols`` lists the unique symbols in row-major order (upper triangle for
    a symmetric matrix); ``shape`` is the user's view (scalar: ``()``).
    """

    name: str
    shape: tuple[int, ...]
    symbols: tuple[sp.Symbol, ...]
    symmetric: bool = False


def _exact(v):
    """Spec numbers stay exact; floats (P from control.lyap) become 17-digit Floats."""
    if v is None or isinstance(v, sp.Basic):
        return v
    return sp.Integer(v) if isinstance(v, int) else sp.Float(float(v), 17)


def _sym(name: str) -> sp.Symbol:
    """A design symbol.  A Dummy never equals a spec symbol of the same name, so a plant
    parameter called ``k`` or ``mu`` cannot be confused with the gains; it prints as
    ``name`` in LaTeX."""
    return sp.Dummy(name, real=True)


def _mat(name: str, rows: int, cols: int) -> sp.Matrix:
    return sp.Matrix(rows, cols, lambda i, j: _sym(f"{name}_{i}_{j}"))


def _symmat(name: str, r: int) -> sp.Matrix:
    upper = {(i, j): _sym(f"{name}_{i}_{j}") for i in range(r) for j in range(i, r)}
    return sp.Matrix(r, r, lambda i, j: upper[(min(i, j), max(i, j))])


def _vec(name: str, k: int) -> sp.Matrix:
    return sp.Matrix(k, 1, lambda i, _j: _sym(f"{name}_{i}"))


def spow(z: sp.Expr, e: sp.Rational) -> sp.Expr:
    """Real odd power sig(z)^e = sign(z) |z|^e (the paper's s^(a/b))."""
    return sp.sign(z) * sp.Abs(z) ** e


def switching_function(z: sp.Expr, kind: sp.Expr, delta: sp.Expr) -> sp.Expr:
    """sgn (kind 0, the paper), sat(z/delta) (1) or tanh(z/delta) (2)."""
    return sp.Piecewise(
        (sp.sign(z), kind < HALF),
        (sp.Min(sp.Max(z / delta, -1), 1), kind < 3 * HALF),
        (sp.tanh(z / delta), True),
    )


@dataclass(frozen=True)
class Design:
    """The derived controller: every expression of section 3 as SymPy objects."""

    spec: Spec
    rf: RegularForm
    lyap: LyapunovSolution
    params: tuple[Parameter, ...]
    values: dict[sp.Symbol, sp.Expr]
    # symbols
    x: sp.Matrix
    I: sp.Matrix
    va: sp.Symbol
    mode: sp.Symbol
    vhat: sp.Symbol
    k: sp.Symbol
    dt: sp.Symbol
    t: sp.Symbol
    sym: dict[str, sp.Basic]
    # expressions (4)-(6), (12), (13), (21)-(24), (29)
    phi: sp.Matrix
    C1: sp.Matrix
    s: sp.Matrix
    x1dot: sp.Matrix
    phidot: sp.Matrix
    spow: sp.Matrix
    sigma: sp.Matrix
    norm_sigma: sp.Expr
    sw: sp.Matrix
    u_vhat: sp.Matrix  # u of (13)/(21) with vhat a free symbol
    v_psb: sp.Expr  # (24)
    laws: dict[str, dict[str, sp.Basic]] = field(repr=False)

    @property
    def n(self) -> int:
        return self.spec.plant.n

    @property
    def m(self) -> int:
        return self.spec.plant.m

    def numeric(self, expr: sp.Basic, exact: bool = False) -> sp.Basic:
        """``expr`` with the spec's numbers in place of the parameter symbols."""
        vals = self.values if exact else {k: sp.Float(float(v), 17) for k, v in self.values.items()}
        return expr.xreplace(vals)


def _reference_law(
    spec: Spec, rf: RegularForm, sym: dict, k: sp.Symbol, dt: sp.Symbol, kind: sp.Symbol, delta: sp.Symbol
) -> dict[str, sp.Basic]:
    """The comparison method of [1], reconstructed (docs/reference_method.md)."""
    G, beta, eta, rate = sym["G"], sym["beta"], sym["eta"], sym["rate"]
    p, q = spec.controller.reference.exponent
    e = sp.Rational(p, q)
    x1dot = rf.A11 * rf.x1 + rf.A12 * rf.x2
    zeta = G * rf.x1
    zdot = G * x1dot
    sigma_r = zeta + zdot.applyfunc(lambda z: spow(z, e)) / beta
    sw = sigma_r.applyfunc(lambda z: switching_function(z, kind, delta))
    r2 = rf.A21 * rf.x1 + rf.A22 * rf.x2 + rf.f
    target = -beta * sp.Rational(q, p) * zdot.applyfunc(lambda z: spow(z, 2 - e)) - (k + eta) * sw
    u = (G * rf.A12 * rf.B).inv() * (target - G * rf.A11 * x1dot - G * rf.A12 * r2)
    nsr = sp.sqrt(sum(z**2 for z in sigma_r))
    return {
        "u": u,
        "s": zeta,
        "sigma": sigma_r,
        "vhat": k,
        "zeta_dot": zdot,
        "state_next": sp.Matrix([k + dt * rate * nsr]),
    }


def derive(spec: Spec) -> Design:
    """Derive the symbolic controller of the paper for ``spec`` (any n, m)."""
    plant, c = spec.plant, spec.controller
    n, m = plant.n, plant.m
    r = n - m
    rf = regular_form(plant)
    theta_vals = plant.parameter_values
    A11 = np.array(rf.A11.subs(theta_vals), float)
    A12 = np.array(rf.A12.subs(theta_vals), float)
    Fn = np.array(c.F, float)
    lyap = (
        solve_P(A11, A12, Fn, np.array(c.Q, float))
        if c.Q is not None
        else implied_Q(A11, A12, Fn, np.array(c.P, float))
    )

    sym: dict[str, sp.Basic] = {
        "F": _mat("F", m, r),
        "P": _symmat("P", r),
        "gamma": _vec("gamma", m),
        "omega": _sym("omega"),
        "mu": _sym("mu"),
        "v": _sym("v"),
        "epsilon": _sym("epsilon"),
        "Gamma": _sym("Gamma"),
        "switch_fraction": _sym("switch_fraction"),
        "v_max": _sym("v_max"),
        "saturate": _sym("guard_saturate"),
        "x1_ref": _vec("x1_ref", r),
        "switching": _sym("switching"),
        "boundary_layer": _sym("boundary_layer"),
    }
    gains = set(sym) | {"G", "beta", "eta", "rate", "va0", "k0"}
    # a plant parameter named like a gain is addressed as "plant.<name>" in overrides
    params = [
        Parameter(f"plant.{name}" if name in gains else name, (), (s,))
        for name, s in zip(plant.parameters, plant.theta)
    ]
    values: dict[sp.Symbol, sp.Expr] = dict(theta_vals)

    def add(name: str, value, shape: tuple[int, ...], symmetric: bool = False) -> None:
        obj = sym[name]
        if isinstance(obj, sp.MatrixBase):
            if symmetric:
                syms = tuple(obj[i, j] for i in range(shape[0]) for j in range(i, shape[1]))
                vals = [value[i][j] for i in range(shape[0]) for j in range(i, shape[1])]
            else:
                syms = tuple(obj)
                vals = list(np.ravel(np.array(value, dtype=object)))
        else:
            syms, vals = (obj,), [value]
        params.append(Parameter(name, shape, syms, symmetric))
        for s_, v_ in zip(syms, vals):
            values[s_] = _exact(v_)

    add("F", c.F.tolist(), (m, r))
    add("P", lyap.P.tolist(), (r, r), symmetric=True)
    add("gamma", list(c.gamma), (m,))
    for name in ("omega", "mu", "v", "epsilon", "Gamma", "switch_fraction"):
        add(name, getattr(c, name), ())
    add("v_max", c.v_max if c.v_max is not None else 0, ())
    add("saturate", 1 if c.guard == "saturate" else 0, ())
    add("x1_ref", list(c.x1_ref) if c.x1_ref is not None else [None] * r, (r,))
    add("switching", SWITCHING_CODES[c.switching], ())
    add("boundary_layer", c.boundary_layer if c.boundary_layer is not None else 1, ())
    if c.reference is not None:
        ref = c.reference
        sym.update({"G": _mat("G", m, r), "beta": _sym("beta"), "eta": _sym("eta"), "rate": _sym("rate")})
        add("G", ref.G.tolist(), (m, r))
        for name in ("beta", "eta", "rate"):
            add(name, getattr(ref, name), ())
    x = sp.Matrix(plant.x)
    x1, x2 = rf.x1, rf.x2
    F, P, gamma, omega, mu = sym["F"], sym["P"], sym["gamma"], sym["omega"], sym["mu"]
    eps, x1_ref = sym["epsilon"], sym["x1_ref"]
    kind, delta = sym["switching"], sym["boundary_layer"]
    I = _vec("I", m)
    va, mode, vhat, k = _sym("v_a"), _sym("mode"), _sym("vhat"), _sym("k")
    dt, t = _sym("dt"), sp.Symbol("t", real=True)  # t: the spec's time symbol (reserved there)
    a, b = c.exponent
    e = sp.Rational(a, b)

    # (5)-(6): phi_i = -gamma_i exp(-|x1|^2 / |x1_ref|^2)
    ratio = (x1.T * x1)[0] / (x1_ref.T * x1_ref)[0]
    phi = sp.Matrix([-gamma[i] * sp.exp(-ratio) for i in range(m)])
    Phi = sp.diag(*phi)
    C1 = F - Phi * rf.A12.T * P  # (4)
    s = C1 * x1 + x2  # (4)
    x1dot = rf.A11 * x1 + rf.A12 * x2  # (1)
    phidot = sp.Matrix([(sp.Matrix([phi[i]]).jacobian(x1) * x1dot)[0] for i in range(m)])
    dPhi = sp.diag(*phidot)
    sp_ = s.applyfunc(lambda z: spow(z, e))
    sigma = s + omega * I  # (12), I = int_0^t s^(a/b)
    nsig = sp.sqrt(sum(z**2 for z in sigma))
    sw = sigma.applyfunc(lambda z: switching_function(z, kind, delta))
    # (13) / (21) with vhat free
    inner = (
        (C1 * rf.A11 + rf.A21 - dPhi * rf.A12.T * P) * x1
        + (C1 * rf.A12 + rf.A22) * x2
        + rf.f
        + omega * sp_
        + (vhat + mu) * sw
    )
    u_vhat = -rf.B.inv() * inner
    v_psb = nsig / (eps - nsig)  # (24)

    sf, vmax, sat, Gam = sym["switch_fraction"], sym["v_max"], sym["saturate"], sym["Gamma"]
    in_barrier = mode >= HALF
    guard = sp.Piecewise((1, sp.And(in_barrier, nsig >= eps)), (0, True))
    v_guard = sp.Piecewise((vmax, sat >= HALF), (va, True))  # the guard's gain: saturate | readapt
    vhat_ad = sp.Piecewise((va, mode < HALF), (v_psb, nsig < eps), (v_guard, True))
    fires = sp.And(mode < HALF, sf > 0, nsig <= sf * eps)
    switched = sp.Piecewise((1, fires), (0, True))
    mode_next = sp.Piecewise(
        (switched, mode < HALF),
        (sp.Piecewise((0, sp.And(nsig >= eps, sat < HALF)), (1, True)), True),
    )
    va_next = sp.Piecewise((va + dt * Gam * nsig, mode < HALF), (va, True))
    I_next = I + dt * sp_
    adaptive = {
        "u": u_vhat.xreplace({vhat: vhat_ad}),
        "vhat": vhat_ad,
        "guard": guard,
        "switched": switched,
        "state_next": I_next.col_join(sp.Matrix([va_next, mode_next])),
    }
    fixed = {
        "u": u_vhat.xreplace({vhat: sym["v"]}),
        "vhat": sym["v"],
        "guard": sp.Integer(0),
        "switched": sp.Integer(0),
        "state_next": I_next.col_join(sp.Matrix([va, mode])),
    }
    laws: dict[str, dict[str, sp.Basic]] = {"fixed": fixed, "adaptive": adaptive}
    for law in laws.values():
        law.update({"s": s, "sigma": sigma})
    if c.reference is not None:
        laws["reference"] = _reference_law(spec, rf, sym, k, dt, kind, delta)
        laws["reference"].update({"guard": sp.Integer(0), "switched": sp.Integer(0)})

    return Design(
        spec=spec,
        rf=rf,
        lyap=lyap,
        params=tuple(params),
        values=values,
        x=x,
        I=I,
        va=va,
        mode=mode,
        vhat=vhat,
        k=k,
        dt=dt,
        t=t,
        sym=sym,
        phi=phi,
        C1=C1,
        s=s,
        x1dot=x1dot,
        phidot=phidot,
        spow=sp_,
        sigma=sigma,
        norm_sigma=nsig,
        sw=sw,
        u_vhat=u_vhat,
        v_psb=v_psb,
        laws=laws,
    )
