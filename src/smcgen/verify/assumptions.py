"""The plant's structure and the design assumptions: (1)-(2), Assumption 1 and (3).

``regular_form_1_2`` comes first (the table's first row); the other four are the
design assumptions (``assumption=True``) that ``generate`` refuses to violate unless forced.
"""

from __future__ import annotations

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


@check
def regular_form_1_2(d: Design) -> Check:
    """(1)-(2), CONTRACT section 2: the design's blocks are those of the spec's ODEs, re-derived here.

    x1' = A11 x1 + A12 x2 with A11, A12 constant; B = d(x2')/du free of u, w and t (it may depend on the
    states, 5.4); d(x2')/dw = I; r = x2' - B u - w free of u and w; A21 = dr/dx1 and A22 = dr/dx2 at
    x = 0; f = r - A21 x1 - A22 x2 with df/dx(0) = 0 (f(0) may be non-zero); the blocks re-assemble the ODEs.
    """
    rf, pl = d.rf, d.spec.plant
    r = d.n - d.m
    eq = "(1)-(2)"
    x = sp.Matrix(pl.x)
    x1, x2 = x[:r, :], x[r:, :]
    u, w = sp.Matrix(pl.u), sp.Matrix(pl.w)
    t = sp.Symbol("t", real=True)
    rhs = sp.Matrix(pl.dynamics)
    top, bot = rhs[:r, :], rhs[r:, :]
    zero = {v: 0 for v in pl.x}
    states, uw = set(pl.x), set(pl.u) | set(pl.w) | {t}
    A11, A12 = top.jacobian(x1), top.jacobian(x2)
    B = bot.jacobian(u)
    res = (bot - B * u - w).applyfunc(sp.expand)

    # d/dx sign(x) = 2 DiracDelta(x): its value at 0 taken as 0, the convention of docs/spec.md (the term in f whole)
    def nodelta(M: sp.Matrix) -> sp.Matrix:
        return M.replace(lambda e: isinstance(e, sp.DiracDelta), lambda e: sp.S.Zero)

    A21, A22 = nodelta(res.jacobian(x1)).xreplace(zero), nodelta(res.jacobian(x2)).xreplace(zero)
    f = res - A21 * x1 - A22 * x2
    problems: list[str] = []
    for name, M in (("A11", A11), ("A12", A12)):
        if M.free_symbols & (states | uw):
            problems.append(f"{name} of the spec's x1 equations is not constant: {_short(M)}")
    if any(sp.expand(e) != 0 for e in top - A11 * x1 - A12 * x2):
        problems.append("the spec's x1 equations are not linear in the states (form (1))")
    if B.free_symbols & uw:
        problems.append(f"B = d(x2')/du depends on inputs, disturbances or t: {_short(B)}")
    if bot.jacobian(w) != sp.eye(d.m):
        problems.append(f"d(x2')/dw = {_short(bot.jacobian(w))}, not I")
    if res.free_symbols & (set(pl.u) | set(pl.w)):
        problems.append("x2' is not affine in u and w (r = x2' - B u - w still contains them)")
    for name, mine, theirs in (
        ("A11", A11, rf.A11),
        ("A12", A12, rf.A12),
        ("A21", A21, rf.A21),
        ("A22", A22, rf.A22),
        ("B", B, rf.B),
        ("f", f, rf.f),
    ):
        if mine.shape != theirs.shape:
            problems.append(f"the design's {name} has shape {theirs.shape}, expected {mine.shape}")
            continue
        bad = _differs(theirs, mine)
        if bad:
            i = bad[0]
            expect = {"A21": "dr/dx1 at x = 0", "A22": "dr/dx2 at x = 0", "f": "r - A21 x1 - A22 x2"}.get(
                name, f"{name} of the spec's ODEs"
            )
            problems.append(
                f"the design's {name}[{i}] = {_short(theirs[i], 120)} is not {expect} = {_short(mine[i], 120)}"
            )
    for name, M in (("A11", rf.A11), ("A12", rf.A12), ("A21", rf.A21), ("A22", rf.A22)):
        if M.free_symbols & (states | uw):
            problems.append(f"the design's {name} depends on states, inputs, disturbances or t (must be constant)")
    if rf.B.free_symbols & uw:
        problems.append("the design's B depends on inputs, disturbances or t (CONTRACT 5.4: states only)")
    df0 = nodelta(rf.f.jacobian(x)).xreplace(zero)
    if any(sp.expand(e) != 0 for e in df0):
        problems.append(f"df/dx at x = 0 is {_short(df0, 160)}, not 0 (the linear part belongs in A21, A22)")
    bad_r, R = _zero_residual(rf.dynamics() - rhs)
    if bad_r:
        i = bad_r[0]
        problems.append(
            f"the blocks do not re-assemble dynamics[{i}] = {pl.dynamics_text[i]!r}: difference {_short(R[i])}"
        )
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
