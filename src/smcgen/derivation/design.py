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
from typing import Any

import numpy as np
import sympy as sp

from ..core.lyapunov import LyapunovSolution, implied_Q, solve_P
from ..laws import REGISTRY, Law, LawExpressions
from ..laws.context import DesignContext
from ..laws.symbolic import spow, switching_function
from ..model.regform import RegularForm, regular_form
from ..model.spec import Spec

__all__ = [
    "GUARD_CODES",
    "SWITCHING_CODES",
    "Design",
    "DesignContext",
    "Parameter",
    "Tracking",
    "derive",
    "input_gain_inverse",
    "spow",
    "switching_function",
]

#: numeric code of the switching function (a runtime parameter of the generated code)
SWITCHING_CODES = {"sign": 0, "sat": 1, "tanh": 2, "implicit": 3}
#: numeric code of the guard policy (parameter ``guard``)
GUARD_CODES = {"readapt": 0, "saturate": 1}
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


def _exact(v: Any) -> Any:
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


def _law_symbols(m: int, r: int) -> dict[str, sp.Basic]:
    """One symbol (or matrix of symbols) per gain of every law's table, keyed ``<table>.<key>``.

    Made for every registered law, in the registry's order and the order of its parameters (so the
    symbols of the laws before a new one are made in the same order as without it); named by the key
    (``k1``, ``G_0_1``), which is how a notebook prints them.
    """
    out: dict[str, sp.Basic] = {}
    for law in REGISTRY.values():
        for q in law.params:
            if q.role != "gain":
                continue
            shape = q.shape(m, r)
            if len(shape) == 2:
                out[law.key(q.key)] = _mat(q.key, *shape)
            elif shape:
                out[law.key(q.key)] = _vec(q.key, shape[0])
            else:
                out[law.key(q.key)] = _sym(q.key)
    return out


@dataclass(frozen=True)
class Design:
    """The derived controller: every expression of section 3 as SymPy objects.

    ``laws`` maps each law that owns generated functions (see :mod:`smcgen.laws`) to its
    expressions.  The fields of the proposed laws' terminal manifold (``I``, ``sigma``,
    ``u_vhat``, ...) are ``None`` where the spec gives none of their keys (a spec for law
    ``super_twisting`` alone).
    """

    spec: Spec
    rf: RegularForm
    lyap: LyapunovSolution
    params: tuple[Parameter, ...]
    values: dict[sp.Symbol, sp.Expr]
    # symbols
    x: sp.Matrix
    I: sp.Matrix | None
    va: sp.Symbol | None
    mode: sp.Symbol | None
    vhat: sp.Symbol | None
    dt: sp.Symbol
    t: sp.Symbol
    sym: dict[str, sp.Basic]
    # expressions (4)-(6), (12), (13), (21)-(24), (29)
    phi: sp.Matrix
    C1: sp.Matrix
    s: sp.Matrix
    x1dot: sp.Matrix
    phidot: sp.Matrix
    spow: sp.Matrix | None
    sigma: sp.Matrix | None
    norm_sigma: sp.Expr | None
    sw: sp.Matrix | None
    u_vhat: sp.Matrix | None  # u of (13)/(21) with vhat a free symbol
    v_psb: sp.Expr | None  # (24)
    laws: dict[str, LawExpressions] = field(repr=False)
    tracking: Tracking | None = field(default=None, repr=False)  # CONTRACT.md 5.2: a scenario tracks x_r(t)
    B_inv: sp.Matrix | None = None  # B(x)^-1 where B depends on the states (CONTRACT.md 5.4)

    @property
    def n(self) -> int:
        return self.spec.plant.n

    @property
    def m(self) -> int:
        return self.spec.plant.m

    @property
    def law_names(self) -> list[str]:
        """Every law these functions can run (``barrier`` where ``adaptive`` is derived)."""
        return [name for name, law in REGISTRY.items() if law.function in self.laws]

    def numeric(self, expr: sp.Basic, exact: bool = False) -> sp.Basic:
        """``expr`` with the spec's numbers in place of the parameter symbols."""
        vals = self.values if exact else {k: sp.Float(float(v), 17) for k, v in self.values.items()}
        return expr.xreplace(vals)


@dataclass(frozen=True)
class Tracking:
    """The laws in the error coordinates e = y - x_r (CONTRACT.md 5.2), where a scenario tracks a reference.

    The error obeys (1)-(2) with f replaced by f~ = f(y) + A21 x1r + A22 x2r - d/dt x2r, provided
    d/dt x1r = A11 x1r + A12 x2r (checked per scenario, :class:`smcgen.model.spec.Tracking`).  ``e``, ``xr``
    and ``x2r_dot`` are symbols: the generated controller ``<name>_controller_<law>_track`` takes
    ``ref = [x_r (n), d/dt x2r (m)]`` and computes e = y - x_r; f~ and B are at the measured y.
    ``phi``, ``C1``, ``s``, ``x1dot`` and ``phidot`` are section 3's with e in place of y.
    """

    e: sp.Matrix
    xr: sp.Matrix
    x2r_dot: sp.Matrix
    f_tilde: sp.Matrix
    phi: sp.Matrix
    C1: sp.Matrix
    s: sp.Matrix
    x1dot: sp.Matrix
    phidot: sp.Matrix
    model_part: sp.Matrix
    laws: dict[str, LawExpressions] = field(repr=False)


def input_gain_inverse(rf: RegularForm, plant: Any) -> sp.Matrix | None:
    """B(x)^-1 where B depends on the states (CONTRACT.md 5.4), simplified entry by entry up to m = 3; else None.

    (For a two-link arm written with B = M(q)^-1 this gives M(q) back.)  A constant B keeps the laws'
    own ``B.inv()`` (and so the generated code of every plant with a constant B).
    """
    if not rf.B.free_symbols & set(plant.x):
        return None
    inv = rf.B.inv()
    return inv.applyfunc(sp.simplify) if plant.m <= 3 else inv


def _tracking(ctx: DesignContext, rf: RegularForm, P: sp.Matrix, c: Any) -> Tracking:
    """The tracking design of every law that owns functions (see :class:`Tracking`)."""
    spec = ctx.spec
    plant = spec.plant
    r = plant.n - plant.m
    e = sp.Matrix([sp.Dummy(f"e_{name}", real=True) for name in plant.states])
    xr = sp.Matrix([sp.Dummy(f"{name}_r", real=True) for name in plant.states])
    x2r_dot = sp.Matrix([sp.Dummy(f"d{name}_r", real=True) for name in plant.states[r:]])
    sub = dict(zip(plant.x, e, strict=True))
    phi, C1, s, x1dot, phidot = (M.xreplace(sub) for M in (ctx.phi, ctx.C1, ctx.s, ctx.x1dot, ctx.phidot))
    e1, e2 = e[:r, :], e[r:, :]
    f_tilde = rf.f + rf.A21 * xr[:r, :] + rf.A22 * xr[r:, :] - x2r_dot
    dPhi = sp.diag(*phidot)
    model_part = (C1 * rf.A11 + rf.A21 - dPhi * rf.A12.T * P) * e1 + (C1 * rf.A12 + rf.A22) * e2 + f_tilde
    tctx = DesignContext(
        spec,
        rf,
        ctx.sym,
        ctx.dt,
        ctx.t,
        phi,
        C1,
        s,
        x1dot,
        phidot,
        model_part,
        error=(e1, e2),
        f_tilde=f_tilde,
        B_inv=ctx.B_inv,
    )
    laws = {
        law.name: law.expressions(tctx) for law in REGISTRY.values() if law.function == law.name and law.available(c)
    }
    return Tracking(e, xr, x2r_dot, f_tilde, phi, C1, s, x1dot, phidot, model_part, laws)


class _Table:
    """The parameter table being built: names (as in overrides), symbols and the spec's values."""

    def __init__(self) -> None:
        self.params: list[Parameter] = []
        self.values: dict[sp.Symbol, sp.Expr] = {}

    def add(self, name: str, obj: Any, value: Any, shape: tuple[int, ...], symmetric: bool = False) -> None:
        if isinstance(obj, sp.MatrixBase):
            if symmetric:
                syms = tuple(obj[i, j] for i in range(shape[0]) for j in range(i, shape[1]))
                vals = [value[i][j] for i in range(shape[0]) for j in range(i, shape[1])]
            else:
                syms = tuple(obj)
                vals = list(np.ravel(np.array(value, dtype=object)))
        else:
            syms, vals = (obj,), [value]
        self.params.append(Parameter(name, shape, syms, symmetric))
        for s_, v_ in zip(syms, vals, strict=True):
            self.values[s_] = _exact(v_)


#: the fields of :class:`Design` the proposed laws' core gives (None without a proposed law)
_NTSM_FIELDS = ("I", "va", "mode", "vhat", "spow", "sigma", "norm_sigma", "sw", "u_vhat", "v_psb")


def _parameter_table(spec: Spec, sym: dict[str, sp.Basic], lyap: LyapunovSolution) -> _Table:
    """The parameter vector's table: the plant's parameters, the surface (4)-(6), the proposed laws' numbers and
    every other law's gains, in the order of p."""
    plant, c = spec.plant, spec.controller
    m, r = plant.m, plant.n - plant.m
    table = _Table()
    for name, s_ in zip(plant.parameters, plant.theta, strict=True):
        table.add(f"plant.{name}", s_, plant.parameters[name], ())
    # the surface (4)-(6), shared by every law
    table.add("F", sym["F"], c.F.tolist(), (m, r))
    table.add("P", sym["P"], lyap.P.tolist(), (r, r), symmetric=True)
    table.add("gamma", sym["gamma"], list(c.gamma), (m,))
    table.add("x1_ref", sym["x1_ref"], list(c.x1_ref) if c.x1_ref is not None else [None] * r, (r,))
    table.add("switching", sym["switching"], SWITCHING_CODES[c.switching], ())
    table.add("boundary_layer", sym["boundary_layer"], c.boundary_layer if c.boundary_layer is not None else 1, ())
    if c.proposed:
        for name in ("omega", "mu", "v", "epsilon", "Gamma", "switch_fraction"):
            table.add(name, sym[name], getattr(c, name), ())
        table.add("v_max", sym["v_max"], c.v_max if c.v_max is not None else 0, ())
        table.add("guard", sym["saturate"], GUARD_CODES[c.guard], ())
    for law in REGISTRY.values():  # each law's gains, namespaced by its table: super_twisting.k1, reference.G
        if law.table is not None and law.table in c.tables:
            _add_gains(table, law, c.tables[law.table], sym, (m, r))
    return table


def _add_gains(table: _Table, law: Law, given: Any, sym: dict[str, sp.Basic], m_r: tuple[int, int]) -> None:
    """A law's gains (role "gain") from its table ``given``, namespaced: super_twisting.k1, reference.G."""
    m, r = m_r
    for q in law.params:
        if q.role == "gain":
            value = given[q.key]
            value = value.tolist() if isinstance(value, sp.MatrixBase) else value
            if q.kind == "positives" and not isinstance(value, (list, tuple)):
                value = [value] * m
            table.add(law.key(q.key), sym[law.key(q.key)], list(value) if isinstance(value, tuple) else value,
                      q.shape(m, r))  # fmt: skip


def derive(spec: Spec) -> Design:
    """Derive the symbolic controller of the paper for ``spec`` (any n, m), every available law."""
    plant, c = spec.plant, spec.controller
    m, r = plant.m, plant.n - plant.m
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
        "x1_ref": _vec("x1_ref", r),
        "switching": _sym("switching"),
        "boundary_layer": _sym("boundary_layer"),
        **{k: _sym(k) for k in ("omega", "mu", "v", "epsilon", "Gamma", "switch_fraction", "v_max")},
        "saturate": _sym("guard_saturate"),
        **_law_symbols(m, r),
    }
    table = _parameter_table(spec, sym, lyap)

    x1, x2 = rf.x1, rf.x2
    F, P, gamma, x1_ref = sym["F"], sym["P"], sym["gamma"], sym["x1_ref"]
    dt, t = _sym("dt"), sp.Symbol("t", real=True)  # t: the spec's time symbol (reserved there)
    # (5)-(6): phi_i = -gamma_i exp(-|x1|^2 / |x1_ref|^2)
    ratio = (x1.T * x1)[0] / (x1_ref.T * x1_ref)[0]
    phi = sp.Matrix([-gamma[i] * sp.exp(-ratio) for i in range(m)])
    Phi = sp.diag(*phi)
    C1 = F - Phi * rf.A12.T * P  # (4)
    s = C1 * x1 + x2  # (4)
    x1dot = rf.A11 * x1 + rf.A12 * x2  # (1)
    phidot = sp.Matrix([(sp.Matrix([phi[i]]).jacobian(x1) * x1dot)[0] for i in range(m)])
    dPhi = sp.diag(*phidot)
    model_part = (C1 * rf.A11 + rf.A21 - dPhi * rf.A12.T * P) * x1 + (C1 * rf.A12 + rf.A22) * x2 + rf.f
    B_inv = input_gain_inverse(rf, plant)
    ctx = DesignContext(spec, rf, sym, dt, t, phi, C1, s, x1dot, phidot, model_part, B_inv=B_inv)

    laws: dict[str, LawExpressions] = {}
    for law in REGISTRY.values():
        if law.function == law.name and law.available(c):
            laws[law.name] = law.expressions(ctx)
    ntsm = ctx.cache.get("ntsm")
    tracks = any(sc.reference is not None and not sc.reference.zero for sc in spec.scenarios.values())
    tracking = _tracking(ctx, rf, P, c) if tracks else None
    return Design(
        spec=spec,
        rf=rf,
        lyap=lyap,
        params=tuple(table.params),
        values=table.values,
        x=sp.Matrix(plant.x),
        dt=dt,
        t=t,
        sym=sym,
        phi=phi,
        C1=C1,
        s=s,
        x1dot=x1dot,
        phidot=phidot,
        laws=laws,
        tracking=tracking,
        B_inv=B_inv,
        **{k: None if ntsm is None else getattr(ntsm, k) for k in _NTSM_FIELDS},
    )
