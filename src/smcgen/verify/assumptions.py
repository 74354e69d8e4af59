"""The plant's structure and the design assumptions: (1)-(2), Assumption 1 and (3).

``regular_form_1_2`` comes first (the table's first row); the other four are the
design assumptions (``assumption=True``) that ``generate`` refuses to violate unless forced.
"""

from __future__ import annotations

import numpy as np
import sympy as sp

from ..design import Design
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
)

# --------------------------------------------------------------------------- (1)-(2), (3)


@check
def regular_form_1_2(d: Design) -> Check:
    """(1)-(2): A11 x1 + A12 x2 and A21 x1 + A22 x2 + f + B u + w re-assemble the spec's ODEs exactly."""
    rf, plant = d.rf, d.spec.plant
    diff = rf.dynamics() - sp.Matrix(plant.dynamics)
    bad, R = _zero_residual(diff)
    forbidden = set(plant.x) | set(plant.u) | set(plant.w)
    const = [
        name
        for name, M in (("A11", rf.A11), ("A12", rf.A12), ("A21", rf.A21), ("A22", rf.A22), ("B", rf.B))
        if M.free_symbols & forbidden
    ]
    params = ", ".join(plant.parameters) or "none"
    if bad:
        i = bad[0]
        return Check(
            "regular_form_1_2",
            "(1)-(2)",
            False,
            f"the blocks do not re-assemble dynamics[{i}] = {plant.dynamics_text[i]!r}: difference {_short(R[i])}",
            method="symbolic",
        )
    if const:
        return Check(
            "regular_form_1_2",
            "(1)-(2)",
            False,
            f"block(s) {const} depend on states, inputs or disturbances (must be constant)",
            method="symbolic",
        )
    return Check(
        "regular_form_1_2",
        "(1)-(2)",
        True,
        f"A11 x1 + A12 x2 and A21 x1 + A22 x2 + f(x) + B u + w equal the spec's {plant.n} ODEs exactly "
        f"(symbolic in the parameters: {params}); f(x) = {_short(list(rf.f), 120)} has m = {d.m} entr"
        f"{'y' if d.m == 1 else 'ies'}",
        residual=0.0,
        method="symbolic",
    )


def _blocks(d: Design) -> tuple[np.ndarray, np.ndarray]:
    vals = d.spec.plant.parameter_values
    return np.array(d.rf.A11.subs(vals), float), np.array(d.rf.A12.subs(vals), float)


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
    """A11 - A12 F is Hurwitz (needed for a positive definite P in (3))."""
    eig = np.linalg.eigvals(d.lyap.Acl)
    worst = float(eig.real.max())
    return Check("closed_loop_hurwitz", "(3)", worst < 0, f"max Re eig(A11 - A12 F) = {worst:.6g}", assumption=True)


@check
def q_positive_definite(d: Design) -> Check:
    """Q symmetric positive definite (given, or implied by a given P)."""
    Q = d.lyap.Q
    sym = float(np.abs(Q - Q.T).max())
    lam = float(np.linalg.eigvalsh(0.5 * (Q + Q.T)).min())
    ok = sym <= 1e-12 * max(1.0, float(np.abs(Q).max())) and lam > 0
    where = "given" if d.lyap.source == "control.lyap" else "implied by the spec's P"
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
