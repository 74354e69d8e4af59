"""The sliding surface and the sliding dynamics: (4)-(11).

phi of (5)-(6), s = C1 x1 + x2 with the sliding dynamics (7)-(8), V1' of (9)-(10)
and the exponential decay of (11).  The design's phi, phi', C1 and s are compared with the
targets of :func:`smcgen.verify.base.targets`, written from the paper's equations.
"""

from __future__ import annotations

import math

import numpy as np
import sympy as sp

from ..derivation.design import Design
from .base import (
    EXACT_MATCH_TOL,
    N_SAMPLES,
    RESIDUAL_TOL,
    SEED,
    Check,
    Targets,
    _fmt,
    _P_design,
    _poly_rel_residual,
    _rational,
    _sample_vectors,
    _short,
    _steps,
    _zero_residual,
    check,
    exact_P,
    identity_residual,
    lambdify,
    memo,
    numeric_values,
    paper_kind,
    targets,
)

# --------------------------------------------------------------------------- (5)-(11)


@check
def phi_5_6(d: Design) -> Check:
    """(5)-(6): the design's phi and phi' are phi_i = -gamma_i exp(-|x1|^2/|x1_ref|^2) and (dphi/dx1) x1'.

    Symbolic: against the definitions written again here (:func:`targets`), in every gamma, x1_ref and
    plant parameter; the paper's (x1/x1_0)^2 for a vector x1 is read as |x1|^2 / |x1_0|^2
    (docs/paper_audit.md).  The design's values of gamma are the spec's and >= 0 (so phi <= 0), those
    of x1_ref the spec's (where it gives them) and not all 0.
    """
    T = targets(d)
    c = d.spec.controller
    eq = "(5)-(6)"
    problems: list[str] = []
    if d.phi.shape != T.phi.shape:
        return Check("phi_5_6", eq, False, f"phi has shape {d.phi.shape}, expected {T.phi.shape}", method="symbolic")
    bad, R, how = identity_residual(d.phi - T.phi)
    if bad:
        problems.append(f"phi_{bad[0] + 1} - (-gamma exp(-|x1|^2/|x1_ref|^2)) = {_short(R[bad[0]])} != 0 (not (5)-(6))")
    else:
        bad, R, how_d = identity_residual(d.phidot - T.phidot)
        how = how if how_d == "symbolic" else how_d
        if bad:
            problems.append(f"phi'_{bad[0] + 1} - (dphi/dx1)(A11 x1 + A12 x2) = {_short(R[bad[0]])} != 0")
    vals = d.values
    gam = [vals.get(g) for g in d.sym["gamma"]]
    spec_gam = list(c.gamma)
    if gam != spec_gam:
        problems.append(f"the design's gamma = {gam}, the spec's {spec_gam}")
    if any(g is None or g < 0 for g in gam):
        problems.append(f"gamma = {gam}: phi > 0 where gamma < 0 (needs gamma >= 0)")
    ref = [vals.get(v) for v in d.sym["x1_ref"]]
    if c.x1_ref is not None and ref != list(c.x1_ref):
        problems.append(f"the design's x1_ref = {ref}, the spec's {list(c.x1_ref)}")
    if c.x1_ref is not None and all(v == 0 for v in ref):
        problems.append("x1_ref = 0: (6) divides by |x1_ref|^2 = 0")
    if problems:
        return Check("phi_5_6", eq, False, "; ".join(problems), method="symbolic")
    return Check(
        "phi_5_6",
        eq,
        True,
        f"phi_i = -gamma_i exp(-|x1|^2/|x1_ref|^2) and phi' = (dphi/dx1)(A11 x1 + A12 x2) identically "
        f"({how}, in gamma, x1_ref and the plant parameters; (x1/x1_0)^2 read as |x1|^2/|x1_ref|^2); "
        f"gamma = {_fmt(sp.Matrix(gam).T)} >= 0, so phi <= 0",
        residual=0.0,
        method="symbolic",
    )


@check(kind="paper")
def phi_text_3_1(d: Design) -> Check:
    """(6) against the text of 3.1: phi is -gamma at the origin and -gamma/e at x1 = x1_ref, never zero.

    The text says phi goes "from zero" at x1(0) to -gamma at the origin; (6) gives -gamma/e at x1(0)
    (the default x1_ref).  Algebra of (6) on the target phi (:func:`targets`), the spec's gamma.
    """
    T = targets(d)
    ref = list(d.sym["x1_ref"])
    at0 = T.phi.xreplace({v: 0 for v in T.x1})
    atref = T.phi.xreplace(dict(zip(list(T.x1), ref, strict=True)))
    gam = sp.Matrix(list(d.sym["gamma"]))
    if at0 != -gam or atref != -gam * sp.exp(-1):
        return Check(
            "phi_text_3_1",
            "(6)",
            False,
            f"phi(0) = {_short(at0)}, phi(x1_ref) = {_short(atref)}",
            method="symbolic",
            kind="paper",
        )
    g = np.array([float(v) for v in d.spec.controller.gamma])
    if (g > 0).any():
        return Check(
            "phi_text_3_1",
            "(6)",
            True,
            f"finding: phi(0) = -gamma = {_fmt(-g)}; at x1 = x1_ref (x1(0)) (6) gives phi = -gamma/e = "
            f"{_fmt(-g / math.e)}, not the zero the text of 3.1 says",
            status="finding",
            method="symbolic",
            kind="note",
        )
    return Check("phi_text_3_1", "(6)", True, "gamma = 0: phi = 0 everywhere, C1 = F", method="symbolic", kind="paper")


def _sliding_target(d: Design) -> tuple[sp.Matrix | None, str]:
    """:func:`_sliding` of the target s, once per design (three checks use it)."""
    T = targets(d)
    return memo(d, "x2 on s = 0", lambda: _sliding(T.s, T.x2))


def _sliding(s: sp.Matrix, x2: sp.Matrix) -> tuple[sp.Matrix | None, str]:
    """x2 on s = 0 (None if s is not C1 x1 + x2)."""
    J = s.jacobian(x2)
    if J != sp.eye(x2.rows):
        return None, f"(4): ds/dx2 = {_short(J)}, expected the identity (s = C1 x1 + x2)"
    return -s.xreplace({v: 0 for v in x2}), ""


@check
def sliding_dynamics_7_8(d: Design) -> Check:
    """(4), (7), (8): the design's C1 and s are F - phi A12^T P and C1 x1 + x2; on s = 0 (7) and (8) follow.

    Symbolic in F, P, gamma and the plant parameters, against the targets of :func:`targets`.
    """
    eq = "(4), (7)-(8)"
    T = targets(d)
    if d.C1.shape != T.C1.shape:
        return Check("sliding_dynamics_7_8", eq, False, f"C1 has shape {d.C1.shape}", method="symbolic")
    bad, R, how = identity_residual(d.C1 - T.C1)
    if bad:
        i, j = divmod(bad[0], T.C1.cols)
        return Check(
            "sliding_dynamics_7_8",
            eq,
            False,
            f"(4): C1[{i}, {j}] - (F - phi A12^T P)[{i}, {j}] = {_short(R[bad[0]])} != 0",
            method="symbolic",
        )
    x2s, why = _sliding(d.s, T.x2)
    if x2s is None:
        return Check("sliding_dynamics_7_8", eq, False, why, method="symbolic")
    P, F = d.sym["P"], d.sym["F"]
    Phi = sp.diag(*T.phi)
    printed7 = (Phi * T.A12.T * P - F) * T.x1
    printed8 = (T.A11 + T.A12 * (Phi * T.A12.T * P - F)) * T.x1
    bad7, R7, how7 = identity_residual(x2s - printed7)
    if bad7:
        return Check(
            "sliding_dynamics_7_8",
            eq,
            False,
            f"(7): x2 on the design's s = 0 differs from (phi A12^T P - F) x1 by {_short(R7[bad7[0]])} "
            "(s is not C1 x1 + x2 with C1 = F - phi A12^T P)",
            method="symbolic",
        )
    bad8, R8, _ = identity_residual(T.A11 * T.x1 + T.A12 * x2s - printed8)
    if bad8:
        return Check(
            "sliding_dynamics_7_8",
            eq,
            False,
            f"(8): the sliding dynamics differ by {_short(R8[bad8[0]])}",
            method="symbolic",
        )
    how = how if how7 == "symbolic" else how7
    return Check(
        "sliding_dynamics_7_8",
        eq,
        True,
        "C1 = F - phi A12^T P and s = C1 x1 + x2; on s = 0, x2 = (phi A12^T P - F) x1 (7) and "
        f"x1' = {{A11 + A12(phi A12^T P - F)}} x1 (8), identically ({how}, in F, P, gamma and the plant "
        "parameters)",
        residual=0.0,
        method="symbolic",
    )


def _v1dot(T: Targets, P: sp.Matrix, x2s: sp.Matrix) -> sp.Expr:
    x1 = T.x1
    x1dot = T.A11 * x1 + T.A12 * x2s
    return (x1dot.T * P * x1 + x1.T * P * x1dot)[0]


def _exp_atoms(*exprs: sp.Basic) -> tuple[dict[sp.Basic, sp.Symbol], list[sp.Symbol]]:
    """exp(...) -> a symbol E (the only transcendental atoms of (10))."""
    atoms: set[sp.Basic] = set()
    for e in exprs:
        atoms |= e.atoms(sp.exp)
    rep = {a: sp.Dummy(f"E{k}") for k, a in enumerate(sorted(atoms, key=sp.default_sort_key))}
    return rep, list(rep.values())


@check
def lyapunov_derivative_10(d: Design) -> Check:
    """(8)-(10): V1' - x1^T(2 P A12 phi A12^T P - Q) x1 = 0 along the sliding dynamics (8).

    With the plant's own matrices and the design's numbers substituted.  Where
    SymPy's exact P exists and the design's P matches it, the residual is
    computed with the exact P and must vanish identically; it is also computed
    with the design's P (the control.lyap floats, as exact rationals) and its
    coefficients bounded relative to those of V1'.
    """
    T = targets(d)
    x2s, why = _sliding(d.s, T.x2)
    if x2s is None:
        return Check("lyapunov_derivative_10", "(8)-(10)", False, why, method="symbolic")
    x1 = list(T.x1)
    Pex, Qex, how = exact_P(d)
    vals = numeric_values(d, exact=True)
    Q = Qex if Qex is not None else sp.Matrix(d.lyap.Q).applyfunc(_rational)
    A12 = T.A12
    Phi = sp.diag(*T.phi)
    v1_sym = _v1dot(T, d.sym["P"], x2s)
    rep, E = _exp_atoms(v1_sym, T.phi)

    def residual_with(P: sp.Matrix) -> tuple[sp.Expr, sp.Expr]:
        sub = {k: v for k, v in vals.items() if k not in set(d.sym["P"])}
        sub.update(dict(zip(d.sym["P"], P, strict=True)))
        v1 = sp.expand(v1_sym.xreplace(rep).xreplace(sub))
        target = (sp.Matrix(x1).T * (2 * P * A12 * Phi * A12.T * P - Q) * sp.Matrix(x1))[0]
        target = target.xreplace(rep).xreplace(sub)
        return sp.expand(v1 - target), v1

    gens = x1 + E
    Pd = _P_design(d, exact=True)
    res_d, v1 = residual_with(Pd)
    rel_d = _poly_rel_residual(res_d, gens, v1)
    parts = []
    ok = rel_d <= RESIDUAL_TOL
    method = "numeric"
    if Pex is not None:
        dP = float(max(abs(a - b) for a, b in zip(Pd, Pex, strict=True)) / max(abs(v) for v in Pex))
        if dP <= EXACT_MATCH_TOL:
            res_x, _ = residual_with(Pex)
            ok = ok and res_x == 0
            method = "exact"
            parts.append(
                f"with SymPy's exact P ({how}) the residual is {'identically 0' if res_x == 0 else 'NOT 0: '}"
                f"{'' if res_x == 0 else _short(res_x)}"
            )
        else:
            parts.append(f"the design's P differs from the exact P by {dP:.3g} (relative): no exact identity")
    else:
        parts.append(f"no exact P ({how})")
    parts.append(
        f"with the design's P the residual coefficients are {rel_d:.3g} relative to V1' (need <= {RESIDUAL_TOL:g})"
    )
    if d.lyap.source == "spec":
        parts.append(
            "P is given, so Q is the implied one and (10) holds with it by construction; whether that Q "
            "is positive definite is the (3) check"
        )
    if not ok:
        parts.insert(
            0, "V1' along (8) is not x1^T(2 P A12 phi A12^T P - Q) x1: P does not solve (3) with this Q or C1 is wrong"
        )
    return Check("lyapunov_derivative_10", "(8)-(10)", ok, "; ".join(parts), residual=rel_d, method=method)


@check(kind="paper")
def paper_9_as_printed(d: Design) -> Check:
    """(9) as printed against V1' along (8), symbolic in F and P.

    The paper's (9) has x1^T({A11^T + (phi P A12 - F^T) A12^T} + P{...}) x1: the
    first brace lacks its right factor P (x1'^T P x1).  With it restored (9) is
    V1' exactly; as printed it is not (a finding; the check fails only if the
    corrected form does not match).  The paper's algebra on the targets of (4)-(6) (:func:`targets`),
    not on the design (whose s is checked by ``sliding_dynamics_7_8``).
    """
    T = targets(d)
    x2s, why = _sliding_target(d)
    if x2s is None:
        return Check("paper_9_as_printed", "(9)", False, why, method="symbolic", kind="paper")
    rf, P, F = T, d.sym["P"], d.sym["F"]
    x1 = rf.x1
    Phi = sp.diag(*T.phi)
    v1 = _v1dot(T, P, x2s)
    pbad: list[int] = []
    # the quadratic forms x1^T M x1 of (9), multiplied out from the left (row vector times matrix: r^2
    # products per factor, not the r^3 of forming M)
    Px1 = P * x1
    second = (x1.T * P) * (rf.A11 * x1 + rf.A12 * (Phi * (rf.A12.T * Px1) - F * x1))
    corrected = (x1.T * rf.A11.T + ((x1.T * P) * rf.A12 * Phi - x1.T * F.T) * rf.A12.T) * Px1 + second
    bad, R = _zero_residual(sp.Matrix([v1 - corrected[0]]))
    if bad:
        return Check(
            "paper_9_as_printed",
            "(9)",
            False,
            f"V1' along (8) differs from the corrected (9) by {_short(R[0])}",
            method="symbolic",
            kind="paper",
        )
    if d.m == 1:
        printed = (x1.T * rf.A11.T + (Phi[0, 0] * (x1.T * P) * rf.A12 - x1.T * F.T) * rf.A12.T) * x1 + second
        pbad, PR = _zero_residual(sp.Matrix([v1 - printed[0]]))
        as_printed = (
            f"as printed (first brace without its factor P) it differs from V1' by {_short(PR[0], 160)}"
            if pbad
            else "as printed it equals V1' for this plant"
        )
    else:
        as_printed = (
            f"as printed it is not defined for m = {d.m} > 1 (phi P A12 multiplies an m x m matrix by an "
            f"r x r one); the corrected form uses P A12 phi"
        )
    status = "finding" if (d.m > 1 or pbad) else "pass"
    return Check(
        "paper_9_as_printed",
        "(9)",
        True,
        f"{'finding: ' if status == 'finding' else ''}with the factor P restored, "
        f"x1^T({{A11^T + (P A12 phi - F^T) A12^T}} P + P{{A11 + A12(phi A12^T P - F)}}) x1 = V1' identically; "
        + as_printed,
        residual=0.0,
        status=status,
        method="symbolic",
        kind=paper_kind(status),
    )


@check(kind="paper")
def decay_11(d: Design) -> Check:
    """(11): V1' <= -x1^T Q x1 <= -rho V1 < 0, rho = lambda_min(Q)/lambda_max(P), on samples of x1.

    V1' is evaluated along the sliding dynamics (8) of the target s (:func:`targets`) with the design's
    numbers (P, gamma, x1_ref): a property of (10) and phi <= 0 at this spec's P and Q.
    The paper's middle '<' is strict; it is an equality where x1 is an
    eigenvector of P for lambda_max(P) that is also one of Q for lambda_min(Q)
    (for Q = I: the top eigenvector of P).  That is reported as a finding.
    """
    T = targets(d)
    x2s, why = _sliding_target(d)
    if x2s is None:
        return Check("decay_11", "(11)", False, why, method="samples", kind="paper")
    r = d.n - d.m
    vals = numeric_values(d)
    P = np.array(_P_design(d), float)
    Q = np.array(d.lyap.Q, float)
    lamQ = float(np.linalg.eigvalsh(0.5 * (Q + Q.T)).min())
    lamP_all, vecP = np.linalg.eigh(0.5 * (P + P.T))
    rho = lamQ / float(lamP_all.max())
    x1 = list(T.x1)
    v1 = lambdify(x1, _v1dot(T, d.sym["P"], x2s).xreplace(vals))
    nref = float(np.linalg.norm([float(vals[s]) for s in d.sym["x1_ref"]]))
    rng = np.random.default_rng(SEED + 11)
    pts = _sample_vectors(rng, r, N_SAMPLES, 1e-2 * nref, 1e1 * nref)
    special = [vecP[:, -1] * nref * k for k in (0.1, 1.0, 3.0)] + [vecP[:, 0] * nref]
    pts = np.vstack([pts, np.array(special)])
    V1dot = np.array([float(v1(*p)) for p in pts])
    xQx = np.einsum("ki,ij,kj->k", pts, Q, pts)
    xPx = np.einsum("ki,ij,kj->k", pts, P, pts)
    steps = _steps(
        [V1dot, -xQx, -rho * xPx, np.zeros_like(xPx)], ["V1'", "-x1'Qx1", "-rho V1", "0"], ["<=", "<=", "<="]
    )
    failed = [(lab, int(m.sum())) for lab, m in steps if m.any()]
    neg = bool((V1dot < 0).all())
    if failed or rho <= 0 or not neg:
        what = "; ".join(
            [f"V1' >= 0 on {int((V1dot >= 0).sum())}/{len(pts)} samples"] * (not neg)
            + [f"{lab} fails on {k}/{len(pts)} samples" for lab, k in failed]
        )
        return Check(
            "decay_11",
            "(11)",
            False,
            f"rho = lambda_min(Q)/lambda_max(P) = {rho:.6g}; {what} (needs Q > 0, P solving (3), gamma >= 0)",
            method="samples",
            kind="paper",
        )
    strict_gap = (xQx - rho * xPx) / np.einsum("ki,ki->k", pts, pts)
    tight = float(strict_gap.min())
    first_gap = float(((-xQx - V1dot) / np.einsum("ki,ki->k", pts, pts)).min())
    detail = (
        f"rho = {rho:.6g}; V1' <= -x1^T Q x1 <= -rho V1 < 0 on {len(pts)} samples (|x1| from 0.01 to 10 "
        f"|x1_ref|, and the eigenvectors of P); min (x1^T Q x1 - rho V1)/|x1|^2 = {tight:.3g}, "
        f"min (-x1^T Q x1 - V1')/|x1|^2 = {first_gap:.3g}"
    )
    if tight <= 1e-12 * (1 + abs(lamQ)):
        return Check(
            "decay_11",
            "(11)",
            True,
            "finding: the strict '-x1^T Q x1 < -rho V1' of (11) is an equality at the top eigenvector of P "
            "(it holds as '<='; exponential decay V1 <= V1(0) exp(-rho t) still follows); " + detail,
            status="finding",
            method="samples",
            kind="note",
        )
    return Check("decay_11", "(11)", True, detail, method="samples", kind="paper")
