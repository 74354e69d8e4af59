"""The plant's structure and the design assumptions: (1)-(2), Assumption 1 and (3).

``regular_form_1_2`` comes first (the table's first row); the other four are the
design assumptions (``assumption=True``) that ``generate`` refuses to violate unless forced.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import sympy as sp

from ..derivation.design import Design
from .base import (
    EXACT_MATCH_TOL,
    RESIDUAL_TOL,
    Check,
    _fmt,
    _is_pd_exact,
    _leading_minors,
    _P_design,
    _short,
    _zero_residual,
    acl_exact,
    check,
    exact_P,
    targets,
)

# --------------------------------------------------------------------------- (1)-(2), (3)


def _differs(A: sp.Matrix, B: sp.Matrix) -> list[int]:
    """Entries where A - B is not identically 0 (expanded; a rational or trigonometric rest is simplified)."""
    out = []
    for i, (a, b) in enumerate(zip(A, B, strict=True)):
        e = sp.expand(a - b)
        if e != 0 and sp.simplify(e) != 0:
            out.append(i)
    return out


def _nodelta(M: sp.Matrix) -> sp.Matrix:
    """d/dx sign(x) = 2 DiracDelta(x): its value at 0 taken as 0, the convention of docs/spec.md (the term in f
    whole)."""
    return M.replace(lambda e: isinstance(e, sp.DiracDelta), lambda e: sp.S.Zero)


@dataclass(frozen=True)
class _Plant:
    """The spec's plant as (1)-(2) reads it: x, its partition (x1, x2), the ODEs' right-hand sides, x = 0,
    the states and what a constant block must be free of (u, w and t)."""

    x: sp.Matrix
    x1: sp.Matrix
    x2: sp.Matrix
    rhs: sp.Matrix
    zero: dict[Any, int]
    states: set[Any]
    uw: set[Any]

    @classmethod
    def of(cls, d: Design) -> _Plant:
        pl, r = d.spec.plant, d.n - d.m
        x = sp.Matrix(pl.x)
        t = sp.Symbol("t", real=True)
        return cls(x=x, x1=x[:r, :], x2=x[r:, :], rhs=sp.Matrix(pl.dynamics), zero={v: 0 for v in pl.x},
                   states=set(pl.x), uw=set(pl.u) | set(pl.w) | {t})  # fmt: skip


def _rederived_blocks(d: Design, P: _Plant, problems: list[str]) -> dict[str, sp.Matrix]:
    """A11, A12, A21, A22, B and f re-derived from the spec's ODEs; where the ODEs are not of the form (1)-(2),
    the problems say so."""
    pl, r = d.spec.plant, d.n - d.m
    x1, x2 = P.x1, P.x2
    u, w = sp.Matrix(pl.u), sp.Matrix(pl.w)
    top, bot = P.rhs[:r, :], P.rhs[r:, :]
    A11, A12 = top.jacobian(x1), top.jacobian(x2)
    B = bot.jacobian(u)
    res = (bot - B * u - w).applyfunc(sp.expand)
    A21, A22 = _nodelta(res.jacobian(x1)).xreplace(P.zero), _nodelta(res.jacobian(x2)).xreplace(P.zero)
    f = res - A21 * x1 - A22 * x2
    for name, M in (("A11", A11), ("A12", A12)):
        if M.free_symbols & (P.states | P.uw):
            problems.append(f"{name} of the spec's x1 equations is not constant: {_short(M)}")
    if any(sp.expand(e) != 0 for e in top - A11 * x1 - A12 * x2):
        problems.append("the spec's x1 equations are not linear in the states (form (1))")
    if B.free_symbols & P.uw:
        problems.append(f"B = d(x2')/du depends on inputs, disturbances or t: {_short(B)}")
    if bot.jacobian(w) != sp.eye(d.m):
        problems.append(f"d(x2')/dw = {_short(bot.jacobian(w))}, not I")
    if res.free_symbols & (set(pl.u) | set(pl.w)):
        problems.append("x2' is not affine in u and w (r = x2' - B u - w still contains them)")
    return {"A11": A11, "A12": A12, "A21": A21, "A22": A22, "B": B, "f": f}


def _block_mismatches(d: Design, mine: dict[str, sp.Matrix], problems: list[str]) -> None:
    """The design's blocks against those re-derived (``mine``): shapes, then the first entry that differs."""
    rf = d.rf
    theirs_of = {"A11": rf.A11, "A12": rf.A12, "A21": rf.A21, "A22": rf.A22, "B": rf.B, "f": rf.f}
    for name, theirs in theirs_of.items():
        m = mine[name]
        if m.shape != theirs.shape:
            problems.append(f"the design's {name} has shape {theirs.shape}, expected {m.shape}")
            continue
        bad = _differs(theirs, m)
        if bad:
            i = bad[0]
            expect = {"A21": "dr/dx1 at x = 0", "A22": "dr/dx2 at x = 0", "f": "r - A21 x1 - A22 x2"}.get(
                name, f"{name} of the spec's ODEs"
            )
            problems.append(
                f"the design's {name}[{i}] = {_short(theirs[i], 120)} is not {expect} = {_short(m[i], 120)}"
            )


def _design_form_problems(d: Design, P: _Plant, problems: list[str]) -> None:
    """The design's own blocks of the form (1)-(2): A constant, B of the states only, df/dx(0) = 0, and the
    blocks re-assembling the spec's ODEs."""
    rf, pl = d.rf, d.spec.plant
    for name, M in (("A11", rf.A11), ("A12", rf.A12), ("A21", rf.A21), ("A22", rf.A22)):
        if M.free_symbols & (P.states | P.uw):
            problems.append(f"the design's {name} depends on states, inputs, disturbances or t (must be constant)")
    if rf.B.free_symbols & P.uw:
        problems.append("the design's B depends on inputs, disturbances or t (CONTRACT 5.4: states only)")
    df0 = _nodelta(rf.f.jacobian(P.x)).xreplace(P.zero)
    if any(sp.expand(e) != 0 for e in df0):
        problems.append(f"df/dx at x = 0 is {_short(df0, 160)}, not 0 (the linear part belongs in A21, A22)")
    bad_r, R = _zero_residual(rf.dynamics() - P.rhs)
    if bad_r:
        i = bad_r[0]
        problems.append(
            f"the blocks do not re-assemble dynamics[{i}] = {pl.dynamics_text[i]!r}: difference {_short(R[i])}"
        )


@check
def regular_form_1_2(d: Design) -> Check:
    """(1)-(2), CONTRACT section 2: the design's blocks are those of the spec's ODEs, re-derived here.

    x1' = A11 x1 + A12 x2 with A11, A12 constant; B = d(x2')/du free of u, w and t (it may depend on the
    states, 5.4); d(x2')/dw = I; r = x2' - B u - w free of u and w; A21 = dr/dx1 and A22 = dr/dx2 at
    x = 0; f = r - A21 x1 - A22 x2 with df/dx(0) = 0 (f(0) may be non-zero); the blocks re-assemble the ODEs.
    """
    rf, pl = d.rf, d.spec.plant
    eq = "(1)-(2)"
    P = _Plant.of(d)
    problems: list[str] = []
    mine = _rederived_blocks(d, P, problems)
    _block_mismatches(d, mine, problems)
    _design_form_problems(d, P, problems)
    zero, states = P.zero, P.states
    if problems:
        return Check("regular_form_1_2", eq, False, "; ".join(problems), method="symbolic")
    params = ", ".join(pl.parameters) or "none"
    f0 = [sp.expand(e) for e in rf.f.xreplace(zero)]
    bx = "B depends on the states (CONTRACT 5.4)" if rf.B.free_symbols & states else "B constant"
    return Check(
        "regular_form_1_2",
        eq,
        True,
        f"A11, A12, A21 = dr/dx1(0), A22 = dr/dx2(0), B, f = r - A21 x1 - A22 x2 equal those re-derived from the "
        f"spec's {pl.n} ODEs and re-assemble them exactly (symbolic in the parameters: {params}); df/dx(0) = 0; "
        f"{bx}; f(x) = {_short(list(rf.f), 120)} has m = {d.m} entr{'y' if d.m == 1 else 'ies'}"
        + (f", f(0) = {_short(f0, 80)}" if any(e != 0 for e in f0) else ""),
        residual=0.0,
        method="symbolic",
    )


def _blocks(d: Design) -> tuple[np.ndarray, np.ndarray]:
    """A11, A12 of the spec's ODEs (:func:`targets`) with the spec's parameter values."""
    vals = d.spec.plant.parameter_values
    T = targets(d)
    return np.array(T.A11.subs(vals), float), np.array(T.A12.subs(vals), float)


@check
def assumption_1_controllable(d: Design) -> Check:
    """Assumption 1: (A11, A12) completely controllable (Kalman rank)."""
    A11, A12 = _blocks(d)
    r = A11.shape[0]
    blocks = [A12]
    for _ in range(r - 1):
        blocks.append(A11 @ blocks[-1])
    rank = int(np.linalg.matrix_rank(np.hstack(blocks)))
    return Check(
        "assumption_1_controllable",
        "Assumption 1",
        rank == r,
        f"rank [A12, A11 A12, ...] = {rank}, need {r}",
        assumption=True,
    )


@check
def closed_loop_hurwitz(d: Design) -> Check:
    """A11 - A12 F is Hurwitz (needed for a positive definite P in (3)); A11, A12 of the spec's ODEs."""
    A11, A12 = _blocks(d)
    eig = np.linalg.eigvals(A11 - A12 @ np.array(d.spec.controller.F, float))
    worst = float(eig.real.max())
    return Check("closed_loop_hurwitz", "(3)", worst < 0, f"max Re eig(A11 - A12 F) = {worst:.6g}", assumption=True)


@check
def q_positive_definite(d: Design) -> Check:
    """Q symmetric positive definite (given, or implied by a given P)."""
    c = d.spec.controller
    Q = np.array(c.Q, float) if c.Q is not None else d.lyap.Q
    sym = float(np.abs(Q - Q.T).max())
    lam = float(np.linalg.eigvalsh(0.5 * (Q + Q.T)).min())
    ok = sym <= 1e-12 * max(1.0, float(np.abs(Q).max())) and lam > 0
    where = "given" if c.Q is not None else "implied by the spec's P"
    return Check(
        "q_positive_definite", "(3)", ok, f"Q {where}: asymmetry {sym:.3g}, lambda_min = {lam:.6g}", assumption=True
    )


@check
def p_solves_3(d: Design) -> Check:
    """P symmetric positive definite and (A11 - A12F)^T P + P(A11 - A12F) = -Q.

    Q given: P from ``control.lyap`` (the design's P) against SymPy's exact
    solution where the numbers are rational, and the residual of (3) for the
    design's P computed in exact arithmetic.  P given: the Q it implies and
    whether that Q is positive definite (exactly, by Sylvester's criterion).
    """
    Pd = np.array(_P_design(d), float)
    lam = float(np.linalg.eigvalsh(0.5 * (Pd + Pd.T)).min())
    asym = float(np.abs(Pd - Pd.T).max())
    drift = float(np.abs(Pd - d.lyap.P).max())
    Pex, Qex, how = exact_P(d)
    Pspec = d.spec.controller.P
    if Pspec is not None and Pspec != Pspec.T:
        return Check(
            "p_solves_3",
            "(3)",
            False,
            f"P given by the spec is not symmetric: {_fmt(sp.Matrix(Pspec))}",
            assumption=True,
            method="exact",
        )
    if drift > 0:
        return Check(
            "p_solves_3",
            "(3)",
            False,
            f"the design's parameter P differs from the P of (3) by {drift:.3g}: "
            f"P in the code {_fmt(Pd)}, P of (3) {_fmt(d.lyap.P)}",
            assumption=True,
        )
    if d.lyap.source == "spec":
        if Qex is not None:
            pd = _is_pd_exact(Qex)
            minors = ", ".join(_fmt(m) for m in _leading_minors(Qex))
            detail = (
                f"P given by the spec (checked, not solved): lambda_min(P) = {lam:.6g}; exactly, it solves (3) "
                f"with Q = {_fmt(Qex)} (leading minors {minors}), which is "
                f"{'positive definite' if pd else 'NOT positive definite: P solves (3) for no Q > 0'}"
            )
            method = "exact"
        else:
            Qn = d.lyap.Q
            pd = bool(np.linalg.eigvalsh(0.5 * (Qn + Qn.T)).min() > 0)
            detail = (
                f"P given by the spec: lambda_min(P) = {lam:.6g}; ({how}) the Q it implies is {_fmt(Qn)}, "
                f"{'positive definite' if pd else 'NOT positive definite'}"
            )
            method = "numeric"
        ok = pd and lam > 0 and asym == 0
        return Check("p_solves_3", "(3)", ok, detail, assumption=True, method=method)
    res = d.lyap.residual
    Acl = acl_exact(d)
    if Pex is not None and Qex is not None:  # exact_P gives Q wherever it gives P
        Pr = _P_design(d, exact=True)
        R = Acl.T * Pr + Pr * Acl + Qex
        rel_res = float(sp.sqrt(sum(v**2 for v in R)) / sp.sqrt(sum(v**2 for v in Qex)))
        dP = Pr - Pex
        rel_dP = float(sp.sqrt(sum(v**2 for v in dP)) / sp.sqrt(sum(v**2 for v in Pex)))
        exact_ok = _is_pd_exact(Pex) and Acl.T * Pex + Pex * Acl + Qex == sp.zeros(*Qex.shape)
        ok = lam > 0 and asym == 0 and rel_res <= RESIDUAL_TOL and rel_dP <= EXACT_MATCH_TOL and exact_ok
        detail = (
            f"{how}: P = {_fmt(Pex)}; control.lyap's P differs from it by {rel_dP:.3g} (relative, need <= "
            f"{EXACT_MATCH_TOL:g}); the residual of (3) for control.lyap's P, in exact arithmetic, is "
            f"{rel_res:.3g} relative to |Q|; lambda_min(P) = {lam:.6g}"
        )
        return Check("p_solves_3", "(3)", ok, detail, residual=max(rel_res, rel_dP), assumption=True, method="exact")
    ok = lam > 0 and asym == 0 and res <= RESIDUAL_TOL
    detail = (
        f"P from control.lyap ({how}): relative residual of (3) {res:.3g} (need <= {RESIDUAL_TOL:g}), "
        f"lambda_min(P) = {lam:.6g}"
    )
    return Check("p_solves_3", "(3)", ok, detail, residual=res, assumption=True, method="numeric")
