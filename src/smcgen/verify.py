"""Verification checks of a design, each a named function with its equation number.

A check returns a :class:`Check`; :func:`run_checks` runs the registry in order.
What each check proves, its equation and whether it is exact or numeric is
written down in ``docs/verification.md``.

Kinds of checks
---------------
* **Design assumptions** (``assumption=True``, CONTRACT.md section 1):
  Assumption 1, A11 - A12 F Hurwitz, Q > 0, P solving (3).  ``generate``
  refuses a design that fails one of them unless forced.
* **Identities** of the derivation, checked symbolically on the design's own
  expressions (the generated code is built from the same objects): a non-zero
  residual is a failure (``status="fail"``).
* **Inequalities** the paper claims, checked numerically on samples.  Where a
  step of the paper's proof is false for a correct design, that is a finding
  about the paper, not a defect of the design: the check passes with
  ``status="finding"`` and says where the step holds.  The preconditions of the
  theorem (mu > 0, ...) are checked on the design's numbers and fail if violated.
* **Discrete time**: the quasi-sliding band of the sampled controller against
  ``switch_fraction * epsilon`` and ``epsilon`` per scenario; ``status="warning"``
  where the switch of (22) is not guaranteed, a failure where the barrier phase
  cannot hold at the scenario's dt.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass

import numpy as np
import sympy as sp
from sympy.printing.str import StrPrinter

from .design import SWITCHING_CODES, Design, switching_function
from .lyapunov import solve_P_exact

__all__ = [
    "CHECKS",
    "STATUSES",
    "Check",
    "acl_exact",
    "barrier_fixed_point",
    "check",
    "disturbance_bound",
    "exact_P",
    "format_table",
    "numeric_values",
    "run_checks",
    "s_on_manifold",
    "sigma_dot_residual",
]

RESIDUAL_TOL = 1e-9  # relative residual of (3) and of the numeric identity coefficients
EXACT_MATCH_TOL = 1e-12  # control.lyap's P against SymPy's exact P, relative
SAMPLE_TOL = 1e-9  # relative slack of an inequality on samples (rounding)
N_SAMPLES = 600
SEED = 20240611  # every sampled check draws from its own generator with this seed
STATUSES = ("pass", "fail", "finding", "warning")
_EXACT_MAX_R = 6  # exact SymPy solve of (3) up to this size of x1


@dataclass(frozen=True)
class Check:
    """The outcome of one check.

    ``status`` is ``"pass"``, ``"fail"``, ``"finding"`` (passed; the detail
    reports a step of the paper that holds only under a condition the paper
    does not state) or ``"warning"`` (passed; something to look at).
    ``passed`` is ``status != "fail"``.  ``method`` says how it was checked:
    ``exact`` (rational arithmetic), ``symbolic``, ``numeric`` or ``samples``.
    """

    name: str
    equation: str
    passed: bool
    detail: str
    residual: float | None = None
    assumption: bool = False
    status: str = ""
    method: str = "numeric"

    def __post_init__(self) -> None:
        if not self.status:
            object.__setattr__(self, "status", "pass" if self.passed else "fail")
        if self.status not in STATUSES:
            raise ValueError(f"Check.status: expected one of {STATUSES}, found {self.status!r}")
        if self.passed != (self.status != "fail"):
            raise ValueError(f"Check {self.name}: passed={self.passed} contradicts status {self.status!r}")

    def as_dict(self) -> dict:
        return asdict(self)


CheckFn = Callable[[Design], Check]
CHECKS: list[CheckFn] = []


def check(fn: CheckFn) -> CheckFn:
    """Register ``fn`` as a verification check (run in registration order)."""
    CHECKS.append(fn)
    return fn


_ASSUMPTIONS = {"assumption_1_controllable", "closed_loop_hurwitz", "q_positive_definite", "p_solves_3"}


def _run_one(fn: CheckFn, d: Design) -> Check:
    """Run one check; one that cannot be evaluated for this design fails, saying why."""
    try:
        return fn(d)
    except Exception as exc:
        if d.lyap.source == "singular" or not np.all(np.isfinite(d.lyap.P)):
            why = "P is undefined: (3) has no unique solution (eigenvalues of A11 - A12 F with lambda_i + lambda_j = 0)"
        else:
            why = f"{type(exc).__name__}: {exc}"
        doc = (fn.__doc__ or "").strip().splitlines()
        return Check(fn.__name__, doc[0][:40] if doc else "-", False, f"could not be evaluated: {why}",
                     assumption=fn.__name__ in _ASSUMPTIONS, status="fail")


def run_checks(d: Design, *, assumptions_only: bool = False) -> list[Check]:
    """Run every registered check (or only the design assumptions)."""
    # sampled checks meet NaN/Inf on purpose (a disturbance outside its domain, a singular
    # design) and report it in their result; NumPy's floating-point warnings add nothing
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        out = [_run_one(fn, d) for fn in CHECKS]
    return [c for c in out if c.assumption] if assumptions_only else out


# --------------------------------------------------------------------------- helpers


def _fmt(M) -> str:
    """A matrix or vector, short: exact entries as fractions, floats with 6 digits."""
    if isinstance(M, sp.MatrixBase):
        rows = [[_fmt(v) for v in M.row(i)] for i in range(M.rows)]
        return "[" + ", ".join("[" + ", ".join(r) + "]" for r in rows) + "]"
    if isinstance(M, np.ndarray):
        return np.array2string(M, precision=6, separator=", ", suppress_small=False).replace("\n", "")
    if isinstance(M, sp.Rational):
        return str(M)
    return f"{float(M):.6g}"


class _Printer(StrPrinter):
    """sstr, with the design's Dummy symbols printed by their names."""

    def _print_Dummy(self, expr: sp.Dummy) -> str:
        return expr.name


def _short(expr: sp.Basic, limit: int = 240) -> str:
    text = _Printer().doprint(expr)
    return text if len(text) <= limit else text[:limit] + " ..."


def _rational(v) -> sp.Rational:
    """A float or SymPy number as the exact rational it is (binary floats are rationals)."""
    if isinstance(v, sp.Rational):
        return v
    return sp.Rational(float(v))


def numeric_values(d: Design, scenario: str | None = None, exact: bool = False) -> dict[sp.Symbol, sp.Expr]:
    """The design's parameter values, with x1_ref defaulted to the scenario's x1(0).

    ``exact=True`` keeps the spec's rationals and turns floats (P from
    ``control.lyap``) into the exact rationals they are; otherwise 17-digit Floats.
    """
    vals = dict(d.values)
    r = d.n - d.m
    if any(vals.get(s) is None for s in d.sym["x1_ref"]):
        x0 = d.spec.scenario(scenario).x0
        for i, s in enumerate(d.sym["x1_ref"]):
            vals[s] = sp.Rational(repr(x0[i])) if i < r else None
    if exact:
        return {k: _rational(v) for k, v in vals.items() if v is not None}
    return {k: sp.Float(float(v), 17) for k, v in vals.items() if v is not None}


def _value(d: Design, name: str, scenario: str | None = None) -> float:
    return float(numeric_values(d, scenario)[d.sym[name]])


def _P_design(d: Design, exact: bool = False) -> sp.Matrix:
    """P as the generated code uses it (the design's parameter values)."""
    vals = d.values
    return d.sym["P"].applyfunc(lambda s: _rational(vals[s]) if exact else sp.Float(float(vals[s]), 17))


def _plant_exact(M: sp.Matrix, d: Design) -> sp.Matrix:
    return M.xreplace(d.spec.plant.parameter_values)


def acl_exact(d: Design) -> sp.Matrix:
    """A11 - A12 F with the spec's exact numbers."""
    F = sp.Matrix(d.spec.controller.F)
    return _plant_exact(d.rf.A11, d) - _plant_exact(d.rf.A12, d) * F


def _all_rational(M: sp.Matrix) -> bool:
    return all(isinstance(v, sp.Rational) for v in M)


def exact_P(d: Design) -> tuple[sp.Matrix | None, sp.Matrix | None, str]:
    """The exact (P, Q) of (3) where the spec's numbers allow it, and how it was obtained.

    Q given: P solved in rational arithmetic by SymPy.  P given: the exact Q it
    implies.  ``(None, None, reason)`` where the numbers are not rational or
    x1 is too large for the exact solve.
    """
    c = d.spec.controller
    Acl = acl_exact(d)
    if not _all_rational(Acl):
        return None, None, "A11 - A12 F is not rational (irrational plant parameters), so no exact solve"
    if c.P is not None:
        P = sp.Matrix(c.P)
        return P, -(Acl.T * P + P * Acl), "P given by the spec, Q = -(Acl^T P + P Acl) exactly"
    Q = sp.Matrix(c.Q)
    if Acl.rows > _EXACT_MAX_R:
        return None, Q, f"x1 has {Acl.rows} > {_EXACT_MAX_R} entries: no exact solve (numeric bound instead)"
    P = solve_P_exact(Acl, Q)
    if P is None:
        return None, Q, "(3) is singular in exact arithmetic (no unique P)"
    return P, Q, "P solved from (3) exactly by SymPy (rational arithmetic)"


def _leading_minors(M: sp.Matrix) -> list[sp.Expr]:
    return [M[:k, :k].det() for k in range(1, M.rows + 1)]


def _is_pd_exact(M: sp.Matrix) -> bool:
    """Sylvester's criterion in exact arithmetic (M symmetric)."""
    return M == M.T and all(m > 0 for m in _leading_minors(M))


_OPAQUE = (sp.Piecewise, sp.sign, sp.Abs, sp.exp, sp.Min, sp.Max, sp.tanh, sp.Heaviside)


def _atomize(M: sp.Matrix) -> tuple[sp.Matrix, dict[sp.Symbol, sp.Basic]]:
    """Replace non-polynomial atoms (sgn, |.|, exp, Piecewise, ...) by symbols.

    xreplace works top-down, so an outermost atom is replaced whole and equal
    sub-trees get the same symbol.  Differentiation must come before this.
    """
    atoms: set[sp.Basic] = set()
    for e in M:
        atoms |= e.atoms(*_OPAQUE)
    # Abs(z)**(a/b) and sign(z) stay separate atoms; powers of atoms are polynomial in them
    ordered = sorted(atoms, key=lambda a: (sp.count_ops(a), sp.default_sort_key(a)), reverse=True)
    rep = {a: sp.Dummy(f"A{k}") for k, a in enumerate(ordered)}
    out = M.xreplace(rep)
    back = {v: k for k, v in rep.items()}
    return out, back


def _zero_residual(M: sp.Matrix) -> tuple[list[int], sp.Matrix]:
    """Indices of entries of M that are not identically zero, and the simplified M.

    Entries are made polynomial by :func:`_atomize`, expanded and cancelled
    (the design builds every expression from the same sub-trees, so a correct
    identity cancels structurally; no heuristic ``simplify``).
    """
    A, back = _atomize(M)
    R = A.applyfunc(lambda e: sp.cancel(sp.expand(e)))
    return [i for i, e in enumerate(R) if e != 0], R.xreplace(back)


def _poly_rel_residual(expr: sp.Expr, gens: Sequence[sp.Symbol], scale_expr: sp.Expr) -> float:
    """max |coefficient of expr| / max |coefficient of scale_expr| as polynomials in gens."""
    def coeffs(e: sp.Expr) -> list[float]:
        e = sp.expand(e)
        if e == 0:
            return [0.0]
        return [abs(float(c)) for c in sp.Poly(e, *gens).coeffs()]

    num = max(coeffs(expr))
    den = max(*coeffs(scale_expr), 1e-300)
    return num / den


def _sw_np(z: np.ndarray, kind: int, delta: float) -> np.ndarray:
    """The switching function of the spec, in NumPy: sgn, sat(z/delta) or tanh(z/delta)."""
    if kind == SWITCHING_CODES["sign"]:
        return np.sign(z)
    if kind == SWITCHING_CODES["sat"]:
        return np.clip(z / delta, -1.0, 1.0)
    return np.tanh(z / delta)


def _switching(d: Design) -> tuple[int, float, str]:
    c = d.spec.controller
    return SWITCHING_CODES[c.switching], float(c.boundary_layer or 1), c.switching


def _sample_vectors(rng: np.random.Generator, dim: int, count: int, lo: float, hi: float) -> np.ndarray:
    """``count`` vectors in R^dim, random directions, norms log-uniform in [lo, hi]."""
    v = rng.standard_normal((count, dim))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    return v * np.exp(rng.uniform(np.log(lo), np.log(hi), size=(count, 1)))


def _steps(values: list[np.ndarray], labels: list[str], relations: list[str]) -> list[tuple[str, np.ndarray]]:
    """For each step ``values[i] REL values[i+1]``, the mask of samples where it fails."""
    scale = np.sum([np.abs(v) for v in values], axis=0) + 1e-300
    out = []
    for i, rel in enumerate(relations):
        a, b = values[i], values[i + 1]
        gap = (a - b) / scale
        bad = gap > SAMPLE_TOL if rel == "<=" else np.abs(gap) > SAMPLE_TOL
        out.append((f"{labels[i]} {rel} {labels[i + 1]}", bad))
    return out


def disturbance_bound(d: Design, scenario: str) -> float:
    """max_k |w(t_k)| over the scenario's sample grid (and the half steps RK4 uses)."""
    sc = d.spec.scenario(scenario)
    t = sp.Symbol("t", real=True)
    vals = d.spec.plant.parameter_values
    N = sc.steps
    tt = np.arange(2 * N + 1) * (sc.dt / 2)
    W = np.zeros((d.m, tt.size))
    for i, e in enumerate(sc.disturbance):
        f = sp.lambdify(t, e.xreplace(vals), "numpy")
        W[i] = np.broadcast_to(np.asarray(f(tt), float), tt.shape)
    return float(np.linalg.norm(W, axis=0).max())


def barrier_fixed_point(dt: float, epsilon: float, mu: float, w_bound: float, start: float = 0.0) -> float | None:
    """Smallest b < epsilon with b = dt (b / (epsilon - b) + mu + w_bound), or None.

    The sampled barrier phase: at |sigma_k| = b the gain (24) is b/(epsilon - b)
    and one sample moves sigma by about (v_psb + mu + |w|) dt.  A fixed point
    below epsilon is a band the barrier phase can hold; none means the sampled
    controller cannot keep |sigma| < epsilon at this dt.
    """
    b = start
    for _ in range(10_000):
        if b >= epsilon:
            return None
        nb = dt * (b / (epsilon - b) + mu + w_bound)
        if abs(nb - b) <= 1e-15 * max(1.0, b):
            return nb if nb < epsilon else None
        b = nb
    return b if b < epsilon else None


# --------------------------------------------------------------------------- (1)-(2), (3)


@check
def regular_form_1_2(d: Design) -> Check:
    """(1)-(2): A11 x1 + A12 x2 and A21 x1 + A22 x2 + f + B u + w re-assemble the spec's ODEs exactly."""
    rf, plant = d.rf, d.spec.plant
    diff = rf.dynamics() - sp.Matrix(plant.dynamics)
    bad, R = _zero_residual(diff)
    forbidden = set(plant.x) | set(plant.u) | set(plant.w)
    const = [name for name, M in (("A11", rf.A11), ("A12", rf.A12), ("A21", rf.A21), ("A22", rf.A22), ("B", rf.B))
             if M.free_symbols & forbidden]
    params = ", ".join(plant.parameters) or "none"
    if bad:
        i = bad[0]
        return Check("regular_form_1_2", "(1)-(2)", False,
                     f"the blocks do not re-assemble dynamics[{i}] = {plant.dynamics_text[i]!r}: "
                     f"difference {_short(R[i])}", method="symbolic")
    if const:
        return Check("regular_form_1_2", "(1)-(2)", False,
                     f"block(s) {const} depend on states, inputs or disturbances (must be constant)", method="symbolic")
    return Check("regular_form_1_2", "(1)-(2)", True,
                 f"A11 x1 + A12 x2 and A21 x1 + A22 x2 + f(x) + B u + w equal the spec's {plant.n} ODEs exactly "
                 f"(symbolic in the parameters: {params}); f(x) = {_short(list(rf.f), 120)} has m = {d.m} entr"
                 f"{'y' if d.m == 1 else 'ies'}", residual=0.0, method="symbolic")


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
    return Check("assumption_1_controllable", "Assumption 1", rank == r,
                 f"rank [A12, A11 A12, ...] = {rank}, need {r}", assumption=True)


@check
def closed_loop_hurwitz(d: Design) -> Check:
    """A11 - A12 F is Hurwitz (needed for a positive definite P in (3))."""
    eig = np.linalg.eigvals(d.lyap.Acl)
    worst = float(eig.real.max())
    return Check("closed_loop_hurwitz", "(3)", worst < 0,
                 f"max Re eig(A11 - A12 F) = {worst:.6g}", assumption=True)


@check
def q_positive_definite(d: Design) -> Check:
    """Q symmetric positive definite (given, or implied by a given P)."""
    Q = d.lyap.Q
    sym = float(np.abs(Q - Q.T).max())
    lam = float(np.linalg.eigvalsh(0.5 * (Q + Q.T)).min())
    ok = sym <= 1e-12 * max(1.0, float(np.abs(Q).max())) and lam > 0
    where = "given" if d.lyap.source == "control.lyap" else "implied by the spec's P"
    return Check("q_positive_definite", "(3)", ok, f"Q {where}: asymmetry {sym:.3g}, lambda_min = {lam:.6g}",
                 assumption=True)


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
        return Check("p_solves_3", "(3)", False, f"P given by the spec is not symmetric: {_fmt(sp.Matrix(Pspec))}",
                     assumption=True, method="exact")
    if drift > 0:
        return Check("p_solves_3", "(3)", False,
                     f"the design's parameter P differs from the P of (3) by {drift:.3g}: "
                     f"P in the code {_fmt(Pd)}, P of (3) {_fmt(d.lyap.P)}", assumption=True)
    if d.lyap.source == "spec":
        if Qex is not None:
            pd = _is_pd_exact(Qex)
            minors = ", ".join(_fmt(m) for m in _leading_minors(Qex))
            detail = (f"P given by the spec (checked, not solved): lambda_min(P) = {lam:.6g}; exactly, it solves (3) "
                      f"with Q = {_fmt(Qex)} (leading minors {minors}), which is "
                      f"{'positive definite' if pd else 'NOT positive definite: P solves (3) for no Q > 0'}")
            method = "exact"
        else:
            Qn = d.lyap.Q
            pd = bool(np.linalg.eigvalsh(0.5 * (Qn + Qn.T)).min() > 0)
            detail = (f"P given by the spec: lambda_min(P) = {lam:.6g}; ({how}) the Q it implies is {_fmt(Qn)}, "
                      f"{'positive definite' if pd else 'NOT positive definite'}")
            method = "numeric"
        ok = pd and lam > 0 and asym == 0
        return Check("p_solves_3", "(3)", ok, detail, assumption=True, method=method)
    res = d.lyap.residual
    Acl = acl_exact(d)
    if Pex is not None:
        Pr = _P_design(d, exact=True)
        R = Acl.T * Pr + Pr * Acl + Qex
        rel_res = float(sp.sqrt(sum(v**2 for v in R)) / sp.sqrt(sum(v**2 for v in Qex)))
        dP = Pr - Pex
        rel_dP = float(sp.sqrt(sum(v**2 for v in dP)) / sp.sqrt(sum(v**2 for v in Pex)))
        exact_ok = _is_pd_exact(Pex) and Acl.T * Pex + Pex * Acl + Qex == sp.zeros(*Qex.shape)
        ok = lam > 0 and asym == 0 and rel_res <= RESIDUAL_TOL and rel_dP <= EXACT_MATCH_TOL and exact_ok
        detail = (f"{how}: P = {_fmt(Pex)}; control.lyap's P differs from it by {rel_dP:.3g} (relative, need <= "
                  f"{EXACT_MATCH_TOL:g}); the residual of (3) for control.lyap's P, in exact arithmetic, is "
                  f"{rel_res:.3g} relative to |Q|; lambda_min(P) = {lam:.6g}")
        return Check("p_solves_3", "(3)", ok, detail, residual=max(rel_res, rel_dP), assumption=True, method="exact")
    ok = lam > 0 and asym == 0 and res <= RESIDUAL_TOL
    detail = (f"P from control.lyap ({how}): relative residual of (3) {res:.3g} (need <= {RESIDUAL_TOL:g}), "
              f"lambda_min(P) = {lam:.6g}")
    return Check("p_solves_3", "(3)", ok, detail, residual=res, assumption=True, method="numeric")


# --------------------------------------------------------------------------- (5)-(11)


@check
def phi_5_6(d: Design) -> Check:
    """(5)-(6): phi_i = -gamma_i exp(-|x1|^2/|x1_ref|^2) is non-positive, -gamma at 0, -gamma/e at x1_ref.

    The paper writes (x1/x1_0)^2 for a vector x1; the design reads it as
    |x1|^2 / |x1_0|^2 (docs/paper_audit.md).  The text says phi goes "from zero"
    at x1(0) to -gamma at the origin; (6) gives -gamma/e at x1(0).
    """
    r = d.n - d.m
    vals = numeric_values(d)
    gam = [float(vals[g]) for g in d.sym["gamma"]]
    x1 = list(d.rf.x1)
    ref = [float(vals[s]) for s in d.sym["x1_ref"]]
    phi = sp.lambdify(x1, list(d.phi.xreplace(vals)), "numpy")
    rng = np.random.default_rng(SEED)
    nref = float(np.linalg.norm(ref))
    pts = _sample_vectors(rng, r, N_SAMPLES, 1e-3 * nref, 1e2 * nref)
    vals_s = np.array([phi(*p) for p in pts], float).reshape(len(pts), d.m)
    at0 = np.array(phi(*([0.0] * r)), float).ravel()
    atref = np.array(phi(*ref), float).ravel()
    g = np.array(gam)
    problems = []
    if (vals_s > 1e-15).any():
        problems.append(f"phi > 0 at {int((vals_s > 1e-15).any(axis=1).sum())} samples (max {vals_s.max():.3g})")
    if not np.allclose(at0, -g, rtol=1e-14, atol=1e-300):
        problems.append(f"phi(0) = {_fmt(at0)}, expected -gamma = {_fmt(-g)}")
    if not np.allclose(atref, -g / math.e, rtol=1e-13, atol=1e-300):
        problems.append(f"phi(x1_ref) = {_fmt(atref)}, expected -gamma/e = {_fmt(-g / math.e)}")
    if problems:
        return Check("phi_5_6", "(5)-(6)", False, "; ".join(problems), method="samples")
    detail = (f"phi_i <= 0 on {len(pts)} samples; phi(0) = -gamma = {_fmt(-g)}; (x1/x1_0)^2 read as "
              f"|x1|^2/|x1_ref|^2 with x1_ref = {_fmt(np.array(ref))}")
    if (g > 0).any():
        return Check("phi_5_6", "(5)-(6)", True,
                     detail + f"; finding: at x1 = x1_ref (x1(0)) (6) gives phi = -gamma/e = {_fmt(atref)}, not the "
                     "zero the text of 3.1 says", status="finding", method="samples")
    return Check("phi_5_6", "(5)-(6)", True, detail + " (gamma = 0: phi = 0, C1 = F)", method="samples")


def _sliding(d: Design) -> tuple[sp.Matrix | None, str]:
    """x2 on s = 0 from the design's s (None if s is not C1 x1 + x2)."""
    x2 = d.rf.x2
    J = d.s.jacobian(x2)
    if J != sp.eye(d.m):
        return None, f"(4): ds/dx2 = {_short(J)}, expected the identity (s = C1 x1 + x2)"
    zero = {v: 0 for v in x2}
    return -d.s.xreplace(zero), ""


@check
def sliding_dynamics_7_8(d: Design) -> Check:
    """(4), (7), (8): s = 0 gives x2 = (phi A12^T P - F) x1 and x1' = {A11 + A12(phi A12^T P - F)} x1.

    Symbolic in F, P, gamma and the plant parameters: checks the design's C1.
    """
    x2s, why = _sliding(d)
    if x2s is None:
        return Check("sliding_dynamics_7_8", "(4), (7)-(8)", False, why, method="symbolic")
    rf, P, F = d.rf, d.sym["P"], d.sym["F"]
    Phi = sp.diag(*d.phi)
    printed7 = (Phi * rf.A12.T * P - F) * rf.x1
    printed8 = (rf.A11 + rf.A12 * (Phi * rf.A12.T * P - F)) * rf.x1
    bad7, R7 = _zero_residual(x2s - printed7)
    if bad7:
        return Check("sliding_dynamics_7_8", "(4), (7)-(8)", False,
                     f"(7): x2 on s = 0 differs from (phi A12^T P - F) x1 by {_short(R7[bad7[0]])} "
                     "(C1 of the design is not F - phi A12^T P)", method="symbolic")
    bad8, R8 = _zero_residual(rf.A11 * rf.x1 + rf.A12 * x2s - printed8)
    if bad8:
        return Check("sliding_dynamics_7_8", "(4), (7)-(8)", False,
                     f"(8): the sliding dynamics differ by {_short(R8[bad8[0]])}", method="symbolic")
    return Check("sliding_dynamics_7_8", "(4), (7)-(8)", True,
                 "s = C1 x1 + x2 with C1 = F - phi A12^T P; on s = 0, x2 = (phi A12^T P - F) x1 (7) and "
                 "x1' = {A11 + A12(phi A12^T P - F)} x1 (8), identically (symbolic in F, P, gamma and the plant "
                 "parameters)", residual=0.0, method="symbolic")


def _v1dot(d: Design, P: sp.Matrix, x2s: sp.Matrix) -> sp.Expr:
    x1 = d.rf.x1
    x1dot = d.rf.A11 * x1 + d.rf.A12 * x2s
    return (x1dot.T * P * x1 + x1.T * P * x1dot)[0]


def _phi_atom(d: Design) -> tuple[dict[sp.Basic, sp.Symbol], list[sp.Symbol]]:
    """exp(-|x1|^2/|x1_ref|^2) -> a symbol E (the only transcendental atom of (10))."""
    atoms = set()
    for e in d.phi:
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
    x2s, why = _sliding(d)
    if x2s is None:
        return Check("lyapunov_derivative_10", "(8)-(10)", False, why, method="symbolic")
    x1 = list(d.rf.x1)
    Pex, Qex, how = exact_P(d)
    vals = numeric_values(d, exact=True)
    Q = Qex if Qex is not None else sp.Matrix(d.lyap.Q).applyfunc(_rational)
    A12 = d.rf.A12
    Phi = sp.diag(*d.phi)
    rep, E = _phi_atom(d)

    def residual_with(P: sp.Matrix) -> tuple[sp.Expr, sp.Expr]:
        sub = {k: v for k, v in vals.items() if k not in set(d.sym["P"])}
        sub.update(dict(zip(d.sym["P"], P, strict=True)))
        v1 = sp.expand(_v1dot(d, d.sym["P"], x2s).xreplace(rep).xreplace(sub))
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
            parts.append(f"with SymPy's exact P ({how}) the residual is {'identically 0' if res_x == 0 else 'NOT 0: '}"
                         f"{'' if res_x == 0 else _short(res_x)}")
        else:
            parts.append(f"the design's P differs from the exact P by {dP:.3g} (relative): no exact identity")
    else:
        parts.append(f"no exact P ({how})")
    parts.append(f"with the design's P the residual coefficients are {rel_d:.3g} relative to V1' "
                 f"(need <= {RESIDUAL_TOL:g})")
    if d.lyap.source == "spec":
        parts.append("P is given, so Q is the implied one and (10) holds with it by construction; whether that Q "
                     "is positive definite is the (3) check")
    if not ok:
        parts.insert(0, "V1' along (8) is not x1^T(2 P A12 phi A12^T P - Q) x1: P does not solve (3) with this Q "
                        "or C1 is wrong")
    return Check("lyapunov_derivative_10", "(8)-(10)", ok, "; ".join(parts), residual=rel_d, method=method)


@check
def paper_9_as_printed(d: Design) -> Check:
    """(9) as printed against V1' along (8), symbolic in F and P.

    The paper's (9) has x1^T({A11^T + (phi P A12 - F^T) A12^T} + P{...}) x1: the
    first brace lacks its right factor P (x1'^T P x1).  With it restored (9) is
    V1' exactly; as printed it is not (a finding; the check fails only if the
    corrected form does not match, i.e. the design's C1 is wrong).
    """
    x2s, why = _sliding(d)
    if x2s is None:
        return Check("paper_9_as_printed", "(9)", False, why, method="symbolic")
    rf, P, F = d.rf, d.sym["P"], d.sym["F"]
    x1 = rf.x1
    Phi = sp.diag(*d.phi)
    v1 = _v1dot(d, P, x2s)
    pbad: list[int] = []
    second = P * (rf.A11 + rf.A12 * (Phi * rf.A12.T * P - F))
    corrected = (rf.A11.T + (P * rf.A12 * Phi - F.T) * rf.A12.T) * P + second
    bad, R = _zero_residual(sp.Matrix([v1 - (x1.T * corrected * x1)[0]]))
    if bad:
        return Check("paper_9_as_printed", "(9)", False,
                     f"V1' along (8) differs from the corrected (9) by {_short(R[0])} (C1 of the design is wrong)",
                     method="symbolic")
    if d.m == 1:
        printed = (rf.A11.T + (Phi[0, 0] * P * rf.A12 - F.T) * rf.A12.T) + second
        pbad, PR = _zero_residual(sp.Matrix([v1 - (x1.T * printed * x1)[0]]))
        as_printed = ("as printed (first brace without its factor P) it differs from V1' by "
                      f"{_short(PR[0], 160)}" if pbad else "as printed it equals V1' for this plant")
    else:
        as_printed = (f"as printed it is not defined for m = {d.m} > 1 (phi P A12 multiplies an m x m matrix by an "
                      f"r x r one); the corrected form uses P A12 phi")
    status = "finding" if (d.m > 1 or pbad) else "pass"
    return Check("paper_9_as_printed", "(9)", True,
                 f"{'finding: ' if status == 'finding' else ''}with the factor P restored, "
                 f"x1^T({{A11^T + (P A12 phi - F^T) A12^T}} P + P{{A11 + A12(phi A12^T P - F)}}) x1 = V1' identically; "
                 + as_printed, residual=0.0, status=status, method="symbolic")


@check
def decay_11(d: Design) -> Check:
    """(11): V1' <= -x1^T Q x1 <= -rho V1 < 0, rho = lambda_min(Q)/lambda_max(P), on samples of x1.

    V1' is evaluated along the design's sliding dynamics (8) with its numbers.
    The paper's middle '<' is strict; it is an equality where x1 is an
    eigenvector of P for lambda_max(P) that is also one of Q for lambda_min(Q)
    (for Q = I: the top eigenvector of P).  That is reported as a finding.
    """
    x2s, why = _sliding(d)
    if x2s is None:
        return Check("decay_11", "(11)", False, why, method="samples")
    r = d.n - d.m
    vals = numeric_values(d)
    P = np.array(_P_design(d), float)
    Q = np.array(d.lyap.Q, float)
    lamQ = float(np.linalg.eigvalsh(0.5 * (Q + Q.T)).min())
    lamP_all, vecP = np.linalg.eigh(0.5 * (P + P.T))
    rho = lamQ / float(lamP_all.max())
    x1 = list(d.rf.x1)
    v1 = sp.lambdify(x1, _v1dot(d, d.sym["P"], x2s).xreplace(vals), "numpy")
    nref = float(np.linalg.norm([float(vals[s]) for s in d.sym["x1_ref"]]))
    rng = np.random.default_rng(SEED + 11)
    pts = _sample_vectors(rng, r, N_SAMPLES, 1e-2 * nref, 1e1 * nref)
    special = [vecP[:, -1] * nref * k for k in (0.1, 1.0, 3.0)] + [vecP[:, 0] * nref]
    pts = np.vstack([pts, np.array(special)])
    V1dot = np.array([float(v1(*p)) for p in pts])
    xQx = np.einsum("ki,ij,kj->k", pts, Q, pts)
    xPx = np.einsum("ki,ij,kj->k", pts, P, pts)
    steps = _steps([V1dot, -xQx, -rho * xPx, np.zeros_like(xPx)], ["V1'", "-x1'Qx1", "-rho V1", "0"],
                   ["<=", "<=", "<="])
    failed = [(lab, int(m.sum())) for lab, m in steps if m.any()]
    neg = bool((V1dot < 0).all())
    if failed or rho <= 0 or not neg:
        what = "; ".join([f"V1' >= 0 on {int((V1dot >= 0).sum())}/{len(pts)} samples"] * (not neg)
                         + [f"{lab} fails on {k}/{len(pts)} samples" for lab, k in failed])
        return Check("decay_11", "(11)", False,
                     f"rho = lambda_min(Q)/lambda_max(P) = {rho:.6g}; {what} (needs Q > 0, P solving (3), gamma >= 0)",
                     method="samples")
    strict_gap = (xQx - rho * xPx) / np.einsum("ki,ki->k", pts, pts)
    tight = float(strict_gap.min())
    first_gap = float(((-xQx - V1dot) / np.einsum("ki,ki->k", pts, pts)).min())
    detail = (f"rho = {rho:.6g}; V1' <= -x1^T Q x1 <= -rho V1 < 0 on {len(pts)} samples (|x1| from 0.01 to 10 "
              f"|x1_ref|, and the eigenvectors of P); min (x1^T Q x1 - rho V1)/|x1|^2 = {tight:.3g}, "
              f"min (-x1^T Q x1 - V1')/|x1|^2 = {first_gap:.3g}")
    if tight <= 1e-12 * (1 + abs(lamQ)):
        return Check("decay_11", "(11)", True,
                     "finding: the strict '-x1^T Q x1 < -rho V1' of (11) is an equality at the top eigenvector of P "
                     "(it holds as '<='; exponential decay V1 <= V1(0) exp(-rho t) still follows); " + detail,
                     status="finding", method="samples")
    return Check("decay_11", "(11)", True, detail, method="samples")


# --------------------------------------------------------------------------- (12)-(16), (21), (29)


def _spow_ind(d: Design) -> sp.Matrix:
    a, b = d.spec.controller.exponent
    e = sp.Rational(a, b)
    return d.s.applyfunc(lambda z: sp.sign(z) * sp.Abs(z) ** e)


def sigma_dot_residual(d: Design, u: sp.Matrix, vhat: sp.Expr) -> tuple[list[int], sp.Matrix]:
    """sigma' - (-(vhat + mu) sw(sigma) + w) with sigma' differentiated along the spec's ODEs.

    sigma = s + omega I (12) with I' = sig(s)^(a/b); s' = (ds/dx) x' where x' is
    the spec's dynamics with the law ``u`` substituted for the inputs.  The
    switching function and sig(.)^(a/b) are built here, independently of the
    design's own objects.
    """
    pl = d.spec.plant
    x = sp.Matrix(pl.x)
    xdot = sp.Matrix(pl.dynamics).xreplace(dict(zip(pl.u, list(u), strict=True)))
    sdot = d.s.jacobian(x) * xdot
    omega, mu = d.sym["omega"], d.sym["mu"]
    sigma = d.s + omega * d.I
    sigdot = sdot + omega * _spow_ind(d)
    kind, delta = d.sym["switching"], d.sym["boundary_layer"]
    sw = sigma.applyfunc(lambda z: switching_function(z, kind, delta))
    target = -(vhat + mu) * sw + sp.Matrix(pl.w)
    return _zero_residual(sigdot - target)


def _identity_check(d: Design, name: str, eq: str, u: sp.Matrix, vhat: sp.Expr, *, what: str, vname: str
                    ) -> Check:
    bad, R = sigma_dot_residual(d, u, vhat)
    kind = d.spec.controller.switching
    swname = "sgn(sigma)" if kind == "sign" else f"{kind}(sigma/delta) (the spec's switching; sgn in the paper)"
    if bad:
        i = bad[0]
        return Check(name, eq, False,
                     f"with u from {what}, sigma'_{i + 1} - (-({vname} + mu) {swname} + w) = "
                     f"{_short(R[i])} != 0: the law does not cancel the plant (sign error or a missing term, "
                     "e.g. phi')", method="symbolic")
    return Check(name, eq, True,
                 f"with u from {what}, sigma' = -({vname} + mu) {swname} + w identically (sigma' "
                 "differentiated along the spec's ODEs, symbolic in every gain and parameter)",
                 residual=0.0, method="symbolic")


@check
def terminal_manifold_12(d: Design) -> Check:
    """(12): sigma = s + omega int sig(s)^(a/b); the design's integrator state advances by dt sig(s)^(a/b)."""
    m = d.m
    problems = []
    sig_ind = d.s + d.sym["omega"] * d.I
    bad, R = _zero_residual(d.sigma - sig_ind)
    if bad:
        problems.append(f"sigma - (s + omega I) = {_short(R[bad[0]])}")
    bad, R = _zero_residual(d.spow - _spow_ind(d))
    if bad:
        problems.append(f"the design's s^(a/b) differs from sign(s)|s|^(a/b) by {_short(R[bad[0]])}")
    for law in ("fixed", "adaptive"):
        nxt = d.laws[law]["state_next"][:m, :]
        bad, R = _zero_residual((nxt - d.I) - d.dt * _spow_ind(d))
        if bad:
            problems.append(f"law {law}: I_next - I - dt sig(s)^(a/b) = {_short(R[bad[0]])}")
    if problems:
        return Check("terminal_manifold_12", "(12)", False, "; ".join(problems), method="symbolic")
    a, b = d.spec.controller.exponent
    return Check("terminal_manifold_12", "(12)", True,
                 f"sigma = s + omega I with I' = sign(s)|s|^({a}/{b}) (the real odd power s^(a/b)), and the "
                 "controller state I advances by dt sign(s)|s|^(a/b) in every law", residual=0.0, method="symbolic")


@check
def sigma_dot_13_14(d: Design) -> Check:
    """(13)-(15): with u of (13), sigma' = -(v + mu) sgn(sigma) + w identically."""
    law = d.laws["fixed"]
    return _identity_check(d, "sigma_dot_13_14", "(13)-(15)", law["u"], law["vhat"], what="(13) (law fixed)", vname="v")


@check
def reaching_16(d: Design) -> Check:
    """(16): -sigma^T((v+mu) sgn sigma - w) <= -(v-|w|)|sigma| - mu|sigma| <= -mu|sigma| = -sqrt(2) mu V2^0.5.

    On samples of sigma and |w| <= v with the spec's switching function.  With
    sgn every step holds (sigma^T sgn sigma = |sigma|_1 >= |sigma|); with sat or
    tanh the first step fails inside the boundary layer (a finding).
    """
    v, mu = _value(d, "v"), _value(d, "mu")
    if mu <= 0 or v < 0:
        return Check("reaching_16", "(16)", False, f"Theorem 2 needs mu > 0 and v >= 0; found mu = {mu:g}, v = {v:g}",
                     method="samples")
    kind, delta, kname = _switching(d)
    rng = np.random.default_rng(SEED + 16)
    m = d.m
    sig = _sample_vectors(rng, m, N_SAMPLES, 1e-4, 1e2)
    wdir = np.where(rng.uniform(size=(N_SAMPLES, 1)) < 0.5, sig / np.linalg.norm(sig, axis=1, keepdims=True),
                    _sample_vectors(rng, m, N_SAMPLES, 1, 1))
    w = wdir * v * rng.uniform(0, 1, size=(N_SAMPLES, 1))
    w[:10] = wdir[:10] * v  # |w| = v exactly
    ns, nw = np.linalg.norm(sig, axis=1), np.linalg.norm(w, axis=1)
    L0 = -np.einsum("ki,ki->k", sig, (v + mu) * _sw_np(sig, kind, delta) - w)
    L1 = -(v - nw) * ns - mu * ns
    L2 = -mu * ns
    L3 = -math.sqrt(2) * mu * np.sqrt(0.5 * ns**2)
    steps = _steps([L0, L1, L2, L3], ["V2'", "-(v-|w|)|sigma| - mu|sigma|", "-mu|sigma|", "-sqrt(2) mu V2^0.5"],
                   ["<=", "<=", "="])
    failed = [(lab, mask) for lab, mask in steps if mask.any()]
    base = f"on {N_SAMPLES} samples (|sigma| from 1e-4 to 1e2, |w| <= v = {v:g}, switching {kname})"
    if not failed:
        return Check("reaching_16", "(16)", True, f"every step of (16) holds {base}", method="samples")
    parts = []
    for lab, mask in failed:
        inside = bool((np.abs(sig[mask]) < delta).any(axis=1).all()) if kname != "sign" else False
        cond = f", all with some |sigma_i| < delta = {delta:g} (inside the boundary layer)" if inside else ""
        parts.append(f"{lab} fails on {int(mask.sum())} samples{cond}")
    return Check("reaching_16", "(16)", True, f"finding: {'; '.join(parts)} {base}; (16) is proved for sgn only",
                 status="finding", method="samples")


@check
def sigma_dot_21(d: Design) -> Check:
    """(21): with u of (21), sigma' = -(vhat + mu) sgn(sigma) + w identically, vhat from (22)."""
    law = d.laws["adaptive"]
    return _identity_check(d, "sigma_dot_21", "(21)", law["u"], law["vhat"],
                           what="(21) (law adaptive, vhat of (22))", vname="vhat")


@check
def sigma_dot_29(d: Design) -> Check:
    """(29): the adaptive law with vhat = v_psb of (24): sigma' = -(v_psb + mu) sgn(sigma) + w identically."""
    law = d.laws["adaptive"]
    nsig = sp.sqrt(sum(z**2 for z in d.s + d.sym["omega"] * d.I))
    v_psb = nsig / (d.sym["epsilon"] - nsig)
    u = law["u"].xreplace({law["vhat"]: v_psb})
    return _identity_check(d, "sigma_dot_29", "(24), (29)", u, v_psb,
                           what="(29) (the adaptive law's u with vhat = v_psb = |sigma|/(epsilon - |sigma|))",
                           vname="v_psb")


@check
def switch_rule_22(d: Design) -> Check:
    """(22)-(24) and CONTRACT section 3 step 2 and 5: the design's vhat, mode and v_a updates on samples.

    Evaluates the generated expressions at points with a chosen |sigma| (x = 0,
    I = sigma/omega) in both modes, with both guard policies.
    """
    law = d.laws["adaptive"]
    m = d.m
    vals = numeric_values(d)
    fv = {k: float(v) for k, v in vals.items()}
    eps, sf, Gam, vmax = fv[d.sym["epsilon"]], fv[d.sym["switch_fraction"]], fv[d.sym["Gamma"]], fv[d.sym["v_max"]]
    om = fv[d.sym["omega"]]
    sat_sym = d.sym["saturate"]
    exprs = [law["vhat"], law["guard"], law["switched"], *list(law["state_next"])]
    free = [sat_sym, d.va, d.mode, d.dt, *list(d.I)]
    zero_x = {s: 0 for s in d.spec.plant.x}
    sub = {k: v for k, v in vals.items() if k != sat_sym}
    fns = sp.lambdify(free, [sp.sympify(e).xreplace(zero_x).xreplace(sub) for e in exprs], "numpy")
    qs = sorted({0.0, 0.25 * sf * eps, 0.999 * sf * eps, min(1.001 * sf * eps, 0.99 * eps), 0.999 * eps,
                 1.001 * eps, 2 * eps})
    bad = []
    n_pts = 0
    for sat in (0, 1):
        for mode in (0, 1):
            for q in qs:
                va, dt = 0.7, 1e-3
                Ivec = [q / om] + [0.0] * (m - 1)
                out = [float(v) for v in fns(sat, va, mode, dt, *Ivec)]
                vh, guard, switched, va_n, mode_n = out[0], out[1], out[2], out[m + 3], out[m + 4]
                n_pts += 1
                if mode == 0:
                    fires = sf > 0 and q <= sf * eps
                    exp_ = (va, 0, int(fires), va + dt * Gam * q, int(fires))
                elif q < eps:
                    exp_ = (q / (eps - q), 0, 0, va, 1)
                else:
                    exp_ = (vmax if sat else va, 1, 0, va, 1 if sat else 0)
                got = (vh, guard, switched, va_n, mode_n)
                if not np.allclose(got, exp_, rtol=1e-12, atol=1e-12):
                    bad.append(f"mode {mode}, |sigma| = {q:.4g}, guard {'saturate' if sat else 'readapt'}: "
                               f"(vhat, guard, switched, va_next, mode_next) = {_fmt(np.array(got))}, "
                               f"expected {_fmt(np.array(exp_))}")
    if bad:
        return Check("switch_rule_22", "(22)-(24)", False, f"{len(bad)} of {n_pts} points differ: {bad[0]}",
                     method="samples")
    return Check("switch_rule_22", "(22)-(24)", True,
                 f"at {n_pts} points (both modes, both guards, |sigma| around switch_fraction*epsilon and epsilon) the "
                 "design gives vhat = v_a before the switch, v_psb = |sigma|/(epsilon - |sigma|) after it, "
                 f"v_a' = Gamma |sigma| (23) and the switch at |sigma| <= switch_fraction epsilon = {sf * eps:g}",
                 residual=0.0, method="samples")


# --------------------------------------------------------------------------- (25)-(28)


def _vec_syms(prefix: str, m: int) -> sp.Matrix:
    return sp.Matrix([sp.Symbol(f"{prefix}{i}", real=True) for i in range(m)])


def _describe(steps: list[tuple[str, np.ndarray]], conditions: list[tuple[np.ndarray, str]]) -> list[str]:
    """'<step> fails on k, all with <condition>' for each failing step (first condition that covers it)."""
    notes = []
    for lab, mask in steps:
        if not mask.any():
            continue
        cond = next((text for where, text in conditions if where[mask].all()), "")
        notes.append(f"{lab} fails on {int(mask.sum())}{cond}")
    return notes


def _v3_identities(d: Design) -> list[str]:
    """The identity steps of (25)-(28); a list of what fails."""
    m = d.m
    problems = []
    sg, sgd = _vec_syms("sigma", m), _vec_syms("sigmadot", m)
    va, vad, v, kap = sp.symbols("v_a v_adot v kappa", positive=True)
    V3 = (sg.T * sg)[0] / 2 + (va - v) ** 2 / (2 * kap)
    chain = sum(sp.diff(V3, sg[i]) * sgd[i] for i in range(m)) + sp.diff(V3, va) * vad
    if sp.expand(chain - ((sg.T * sgd)[0] + (va - v) * vad / kap)) != 0:
        problems.append("(25) is not the derivative of V3")
    law = d.laws["adaptive"]
    va_rate = (law["state_next"][m] - d.va) / d.dt
    rate_res = sp.simplify(va_rate.xreplace({d.mode: 0}) - d.sym["Gamma"] * d.norm_sigma)
    if rate_res != 0:
        problems.append(f"the design's v_a' is not Gamma |sigma| (23): difference {_short(rate_res)}")
    if sigma_dot_residual(d, law["u"], law["vhat"])[0]:
        problems.append("(27a) needs the cancellation of (21), which fails (see sigma_dot_21)")
    ns, nw, Gam = sp.symbols("n_sigma n_w Gamma", positive=True)
    L2 = nw * ns - va * ns + Gam * (va - v) * ns / kap + v * ns - v * ns
    L3 = -(v - nw) * ns - (1 - Gam / kap) * (va - v) * ns
    L4 = (-sp.sqrt(2) * (v - nw) * ns / sp.sqrt(2)
          - sp.sqrt(2 * kap) * (1 - Gam / kap) * ns * (va - v) / sp.sqrt(2 * kap))
    if sp.simplify(L2 - L3) != 0 or sp.simplify(L3 - L4) != 0:
        problems.append("the algebraic lines of (27)-(28) do not agree")
    mu, Gv = _value(d, "mu"), _value(d, "Gamma")
    if mu <= 0 or Gv < 0:
        problems.append(f"Theorem 3 needs mu > 0 and Gamma >= 0; found mu = {mu:g}, Gamma = {Gv:g}")
    return problems


def _v3_samples(d: Design) -> str:
    """The inequality steps of (27)-(28) on samples; a description of where they fail."""
    m, N = d.m, N_SAMPLES
    mu, Gv = _value(d, "mu"), _value(d, "Gamma")
    kind, delta, kname = _switching(d)
    rng = np.random.default_rng(SEED + 25)
    sig = _sample_vectors(rng, m, N, 1e-3, 1e1)
    nsn = np.linalg.norm(sig, axis=1)
    vv = np.exp(rng.uniform(np.log(0.01), np.log(10), N))
    w = _sample_vectors(rng, m, N, 1, 1) * (vv * rng.uniform(0, 0.999, N))[:, None]
    nwn = np.linalg.norm(w, axis=1)
    van = vv * rng.uniform(0, 3, N)
    kappa = (Gv if Gv > 0 else 1.0) * rng.uniform(1.001, 10, N)
    g = Gv / kappa
    swv = _sw_np(sig, kind, delta)
    E0 = np.einsum("ki,ki->k", sig, w - (van + mu)[:, None] * swv) + g * (van - vv) * nsn
    E1 = -mu * nsn + nsn * nwn - van * np.einsum("ki,ki->k", sig, swv) + g * (van - vv) * nsn
    E2 = nwn * nsn - van * nsn + g * (van - vv) * nsn
    E4 = -(vv - nwn) * nsn - (1 - g) * (van - vv) * nsn
    Om = np.minimum(math.sqrt(2) * (vv - nwn), np.sqrt(2 * kappa) * (1 - g) * nsn)
    E5 = -Om * (nsn / math.sqrt(2) + np.abs(van - vv) / np.sqrt(2 * kappa))
    E6 = -Om * np.sqrt(0.5 * (nsn**2 + (van - vv) ** 2 / kappa))
    steps = _steps([E0, E1, E2, E4, E5, E6], ["V3' (27a)", "(27b)", "(27c)", "(28a)", "(28b)", "-Omega V3^0.5"],
                   ["<=", "<=", "=", "<=", "<="])
    conds = [(van < vv, ", all with v_a < v (the step replaces v_a - v by |v_a - v|)")]
    if kname != "sign":
        conds.append(((np.abs(sig) < delta).any(axis=1), f", all inside the boundary layer delta = {delta:g}"))
    notes = _describe(steps, conds)
    notes += _describe(_steps([E0, E6], ["the conclusion V3'", "-Omega V3^0.5"], ["<="]), conds[:1]) or [
        "the conclusion V3' <= -Omega V3^0.5 holds on every sample"]
    notes.append("Omega contains |sigma|, so Omega -> 0 as sigma -> 0: (28) does not give a finite reaching time")
    return (f"on {N} samples (|w| < v, v_a from 0 to 3v, kappa from Gamma to 10 Gamma, switching {kname}): "
            + "; ".join(notes))


@check
def lyapunov_v3_25_28(d: Design) -> Check:
    """(25)-(28): the identity steps of V3' symbolically, the inequalities on samples.

    Identities: (25) is the chain rule of V3 = (sigma^T sigma + (v_a - v)^2/kappa)/2;
    (26)-(27a) use v_a' = Gamma|sigma| from the design and the (21) cancellation;
    the third and fourth lines of (27)-(28) are algebra.  Inequalities on samples
    (kappa > Gamma as the paper requires; kappa is never given).
    """
    problems = _v3_identities(d)
    if problems:
        return Check("lyapunov_v3_25_28", "(25)-(28)", False, "; ".join(problems), method="symbolic+samples")
    return Check("lyapunov_v3_25_28", "(25)-(28)", True,
                 "finding: identities (25)-(27a), (27c)-(28a) hold symbolically; " + _v3_samples(d),
                 status="finding", method="symbolic+samples")


# --------------------------------------------------------------------------- (30)-(33)


def _sigma0(d: Design, scenario: str) -> np.ndarray:
    vals = numeric_values(d, scenario)
    x0 = d.spec.scenario(scenario).x0
    sub = dict(zip(d.spec.plant.x, [sp.Float(v, 17) for v in x0], strict=True))
    sub.update({s: 0 for s in d.I})
    return np.array(d.sigma.xreplace(vals).xreplace(sub).evalf(17), float).ravel()


def _v4_identities(d: Design) -> tuple[list[str], str]:
    """The identity steps of (30)-(32): (what fails, what the derivative of v_psb in (32) is)."""
    m = d.m
    problems = []
    law = d.laws["adaptive"]
    nsig = sp.sqrt(sum(z**2 for z in d.s + d.sym["omega"] * d.I))
    v_psb = nsig / (d.sym["epsilon"] - nsig)
    if sigma_dot_residual(d, law["u"].xreplace({law["vhat"]: v_psb}), v_psb)[0]:
        problems.append("(32) needs the cancellation of (29), which fails (see sigma_dot_29)")
    mu, eps = _value(d, "mu"), _value(d, "epsilon")
    if mu <= 0 or eps <= 0:
        problems.append(f"Theorem 4 needs mu > 0 and epsilon > 0; found mu = {mu:g}, epsilon = {eps:g}")
    sg, sgd = _vec_syms("sigma", m), _vec_syms("sigmadot", m)
    e_, p0 = sp.symbols("epsilon v_psb0", positive=True)
    N_ = sp.sqrt((sg.T * sg)[0])
    vp = N_ / (e_ - N_)
    dvp = sum(sp.diff(vp, sg[i]) * sgd[i] for i in range(m))
    V4 = (sg.T * sg)[0] / 2 + (vp - p0) ** 2 / 2
    chain = sum(sp.diff(V4, sg[i]) * sgd[i] for i in range(m))
    if sp.simplify(chain - ((sg.T * sgd)[0] + (vp - p0) * dvp)) != 0:
        problems.append("(30) is not the derivative of V4")
    printed = e_ / (e_ - N_) ** 2 * sum(sp.sign(sg[i]) * sgd[i] for i in range(m))
    if m == 1:
        q = sp.Symbol("q", positive=True)
        if any(sp.simplify((dvp - printed).xreplace({sg[0]: c})) != 0 for c in (q, -q)):
            problems.append("v_psb' as printed in (32) is NOT the derivative of (24)")
        return problems, "v_psb' = eps (eps - |sigma|)^-2 sgn(sigma) sigma' as in (32) is exact (m = 1)"
    pt = {sg[0]: sp.Rational(1, 10), sg[1]: sp.Rational(1, 20), sgd[0]: 1, sgd[1]: -1, e_: 1}
    pt.update({s: 0 for s in list(sg[2:]) + list(sgd[2:])})
    return problems, (f"v_psb' as printed in (32), eps (eps - |sigma|)^-2 sgn(sigma) sigma', is not the derivative "
                      f"of (24) for m = {m} > 1 (e.g. {float(printed.xreplace(pt)):.4g} against "
                      f"{float(dvp.xreplace(pt)):.4g}); the exact one is eps (eps - |sigma|)^-2 sigma^T "
                      "sigma'/|sigma|")


def _v4_zero_note(d: Design) -> str:
    """v_psb(0) = 0 against the spec: |sigma(0)| at the first scenario's x0, and v_psb at the switch."""
    eps, sf = _value(d, "epsilon"), _value(d, "switch_fraction")
    name = next(iter(d.spec.scenarios))
    n0 = float(np.linalg.norm(_sigma0(d, name)))
    at_switch = f"{sf / (1 - sf):.4g}" if sf < 1 else "infinity"
    return (f"v_psb(0) = 0 needs sigma(0) = 0: scenario {name}: |sigma(0)| = {n0:.4g}, v_psb(0) = "
            f"{n0 / (eps - n0):.4g}"
            + (" (negative: |sigma(0)| > epsilon, so (24) is not positive semi-definite at t = 0)" if n0 > eps else "")
            + f"; where the barrier starts (|sigma| <= switch_fraction eps) v_psb is up to {at_switch}")


def _v4_samples(d: Design) -> tuple[str, list[str]]:
    """The steps of (31)-(33) on samples with |sigma| < epsilon; (what was sampled, notes)."""
    m, Ns = d.m, N_SAMPLES
    mu, eps = _value(d, "mu"), _value(d, "epsilon")
    W = max(disturbance_bound(d, k) for k in d.spec.scenarios)
    kind, delta, kname = _switching(d)
    rng = np.random.default_rng(SEED + 30)
    sig = _sample_vectors(rng, m, Ns, 1e-4 * eps, 0.999 * eps)
    ns = np.linalg.norm(sig, axis=1)
    w = _sample_vectors(rng, m, Ns, 1, 1) * (W * rng.uniform(0, 1, Ns))[:, None]
    nw = np.linalg.norm(w, axis=1)
    vp = ns / (eps - ns)
    k = eps / (eps - ns) ** 2
    sgn = np.sign(sig)
    sdot = w - (vp + mu)[:, None] * _sw_np(sig, kind, delta)
    T = np.einsum("ki,ki->k", sig, sdot) * (1 + vp * k / ns)  # exact V4' with v_psb(0) = 0
    P1 = np.einsum("ki,ki->k", sig, sdot) + vp * k * np.einsum("ki,ki->k", sgn, sdot)
    P2 = -mu * ns + nw * ns - vp * ns + vp * k * np.einsum("ki,ki->k", sgn, w - (vp + mu)[:, None] * sgn)
    P3 = -mu * (ns + vp * k) - (vp - nw) * ns - k * (vp - nw) * vp
    P4 = -(vp - nw) * ns - k * (vp - nw) * vp
    Xi = math.sqrt(2) * (vp - nw) * np.minimum(1, k)
    P5 = -Xi * (ns / math.sqrt(2) + vp / math.sqrt(2))
    P6 = -Xi * np.sqrt(0.5 * (ns**2 + vp**2))
    steps = _steps([T, P1, P2, P3, P4, P5, P6], ["V4' (31)", "(32a)", "(32b)", "(32c)", "(33a)", "(33b)",
                                                 "-Xi V4^0.5"], ["=", "<=", "<=", "<=", "<=", "<="])
    conds = [(vp < nw, ", all with v_psb < |w|"), (np.full(Ns, m > 1), f" (m = {m} > 1)")]
    if kname != "sign":
        conds.append(((np.abs(sig) < delta).any(axis=1), f", all inside the boundary layer delta = {delta:g}"))
    notes = _describe(steps, conds)
    notes += _describe(_steps([T, P6], ["the conclusion V4'", "-Xi V4^0.5"], ["<="]), conds[:1]) or [
        "the conclusion V4' <= -Xi V4^0.5 holds on every sample"]
    notes.append(f"'v_psb > |w|' of (33) holds only for |sigma| > eps |w|/(1 + |w|) = {eps * W / (1 + W):.4g} at "
                 f"the scenarios' max |w| = {W:.4g}")
    dec = bool((T < 0).all())
    notes.append(f"V4' < 0 on {'all' if dec else int((T < 0).sum())} of {Ns} samples"
                 + (f" (mu = {mu:g} > max |w| suffices, not v_psb > |w|)" if dec and mu > W else ""))
    if eps <= 1:
        notes.append(f"min{{1, eps (eps - |sigma|)^-2}} = 1 for every |sigma| < eps since eps = {eps:g} <= 1")
    return (f"on {Ns} samples (|sigma| < epsilon = {eps:g}, |w| <= {W:.4g}, switching {kname}, v_psb(0) taken as 0 "
            "as the paper does)"), notes


@check
def lyapunov_v4_30_33(d: Design) -> Check:
    """(30)-(33): the identity steps of V4' symbolically, the inequalities on samples.

    Identities: (30) is the chain rule of V4 = (sigma^T sigma + (v_psb - v_psb(0))^2)/2;
    (31) drops (v_psb - v_psb(0)) only if v_psb(0) = 0, i.e. sigma(0) = 0; the
    derivative of v_psb used in (32), eps (eps - |sigma|)^-2 sgn(sigma) sigma', is
    the exact one for m = 1 only (for m > 1 it is eps (eps-|sigma|)^-2 sigma^T sigma'/|sigma|).
    Inequalities on samples with |sigma| < epsilon and |w| up to the scenarios' bound.
    """
    problems, deriv = _v4_identities(d)
    if problems:
        return Check("lyapunov_v4_30_33", "(30)-(33)", False, "; ".join(problems), method="symbolic+samples")
    base, notes = _v4_samples(d)
    return Check("lyapunov_v4_30_33", "(30)-(33)", True,
                 f"finding: {base}: " + "; ".join([deriv, _v4_zero_note(d), *notes]),
                 status="finding", method="symbolic+samples")


# --------------------------------------------------------------------------- discrete time, (17)-(20)


@check
def quasi_sliding_band(d: Design) -> Check:
    """Sampling leaves a band |sigma| of about (vhat + mu + |w|) dt; compare with switch_fraction eps and eps.

    Per scenario (its dt and max |w|): reaching with the gain v_a(0) + mu, the
    switch of (22) fires at the first sample in the band if the band is below
    switch_fraction eps, within two samples if half the band is (the samples of
    a sign chatter straddle zero); the barrier phase holds if
    b = dt (b/(eps - b) + mu + |w|) has a solution b < eps.
    """
    c = d.spec.controller
    eps, mu, sf = _value(d, "epsilon"), _value(d, "mu"), _value(d, "switch_fraction")
    v, va0 = float(c.v), float(c.va0)
    if c.law == "reference":
        return Check("quasi_sliding_band", "(22)-(24), dt", True,
                     "law reference (the method of [1]) has no barrier phase; its gains are not checked here",
                     method="numeric")
    barrier = c.law in ("adaptive", "barrier")
    lines, warn, fail = [], False, False
    for name, sc in d.spec.scenarios.items():
        W = disturbance_bound(d, name)
        gain = v if c.law == "fixed" else va0
        band = (gain + mu + W) * sc.dt
        if not barrier:
            lines.append(f"{name} (dt = {sc.dt:g}): band (v + mu + |w|) dt = {band:.4g} "
                         f"{'<' if band < eps else '>='} epsilon = {eps:g}")
            continue
        if c.law == "adaptive" and sf > 0:
            if band <= sf * eps:
                sw = "fires at the first sample in the band"
            elif band / 2 <= sf * eps:
                sw = "fires within two samples of entering the band"
            else:
                sw = "is NOT guaranteed to fire (half the band exceeds switch_fraction eps)"
                warn = True
            reach = (f"band (v_a(0) + mu + |w|) dt = {band:.4g} vs switch_fraction eps = {sf * eps:.4g}: the switch "
                     f"{sw}")
        elif c.law == "barrier":
            n0 = float(np.linalg.norm(_sigma0(d, name)))
            reach = (f"law barrier from t = 0 with |sigma(0)| = {n0:.4g}"
                     + (f" >= epsilon: the guard ({c.guard}) engages at k = 0" if n0 >= eps else " < epsilon"))
        else:
            reach = "no switch (switch_fraction = 0)"
        b = barrier_fixed_point(sc.dt, eps, mu, W)
        if b is None:
            fail = True
            hold = f"the barrier phase CANNOT hold: (v_psb + mu + |w|) dt exceeds epsilon = {eps:g} at this dt"
        else:
            hold = f"the barrier phase can hold |sigma| <= {b:.4g} < epsilon = {eps:g}"
        lines.append(f"{name} (dt = {sc.dt:g}, max |w| = {W:.4g}): {reach}; {hold}")
    status = "fail" if fail else "warning" if warn else "pass"
    prefix = "warning: " if status == "warning" else ""
    return Check("quasi_sliding_band", "(22)-(24), dt", not fail, prefix + "; ".join(lines), status=status,
                 method="numeric")


def s_on_manifold(s0: float, omega: float, e: float, t: np.ndarray | float) -> np.ndarray:
    """Exact solution of s' = -omega sign(s)|s|^e, s(0) = s0, for e > 1 (sigma = 0 in (17)).

    s(t) = sign(s0) (|s0|^(1-e) + omega (e-1) t)^(-1/(e-1)); it never reaches 0.
    """
    t = np.asarray(t, float)
    return np.sign(s0) * (abs(s0) ** (1 - e) + omega * (e - 1) * t) ** (-1 / (e - 1))


@check
def reaching_time_17_20(d: Design) -> Check:
    """(17)-(20): on sigma = 0, s' = -omega s^(a/b); what (20) gives against the exact solution.

    The closed form :func:`s_on_manifold` is verified symbolically by SymPy and
    numerically against an independent integration of the scalar ODE
    (``scipy.integrate.solve_ivp``).  For e = a/b > 1 it never reaches 0
    (|s| ~ t^(-1/(e-1))); (20) then gives t_s < t0.  (18) does not follow from
    (17) either: int s^e != (int s)^e.
    """
    from scipy.integrate import solve_ivp

    c = d.spec.controller
    a, b = c.exponent
    e = sp.Rational(a, b)
    t, om, q = sp.symbols("t omega q", positive=True)
    sol = (q ** (1 - e) + om * (e - 1) * t) ** (-1 / (e - 1))
    for sgn_ in (1, -1):
        s_t = sgn_ * sol
        ode = sp.diff(s_t, t) + om * sp.sign(s_t) * sp.Abs(s_t) ** e
        if sp.simplify(ode) != 0 or sp.simplify(s_t.subs(t, 0) - sgn_ * q) != 0:
            return Check("reaching_time_17_20", "(17)-(20)", False,
                         f"the closed form does not solve s' = -omega s^({a}/{b}) (SymPy residual {_short(ode)})",
                         method="symbolic")
    omega = _value(d, "omega")
    sc = d.spec.scenario()
    sig0 = _sigma0(d, sc.name)  # sigma(0) = s(0) since I(0) = 0
    s0v = float(np.abs(sig0).max())
    ef = float(e)
    tt = np.linspace(0.0, sc.t_final, 11)
    ref = solve_ivp(lambda _t, y: -omega * np.sign(y) * np.abs(y) ** ef, (0.0, sc.t_final), [s0v], t_eval=tt,
                    rtol=1e-11, atol=1e-14, method="DOP853")
    closed = s_on_manifold(s0v, omega, ef, tt)
    err = float(np.max(np.abs(ref.y[0] - closed)) / abs(s0v))
    if not ref.success or err > 1e-7:
        return Check("reaching_time_17_20", "(17)-(20)", False,
                     f"the closed form of s' = -omega s^({a}/{b}) differs from a numerical integration by {err:.3g} "
                     f"(relative to |s(0)| = {s0v:.4g})", residual=err, method="symbolic+numeric")
    ts20 = s0v ** (1 - ef) / (omega * (1 - ef))
    s_end = float(abs(s_on_manifold(s0v, omega, ef, sc.t_final)))
    t_half = s0v ** (1 - ef) * (2 ** (ef - 1) - 1) / (omega * (ef - 1))
    ef_inv = 1 / ef
    ts_inv = s0v ** (1 - ef_inv) / (omega * (1 - ef_inv))
    which = "|s(0)|" if d.m == 1 else "max_i |s_i(0)|"
    detail = (f"finding: on sigma = 0, s' = -omega s^({a}/{b}) has the exact solution s(t) = sign(s0)(|s0|^(1-e) + "
              f"omega (e-1) t)^(-1/(e-1)) (SymPy; a numerical integration agrees to {err:.1g}), which tends to 0 only "
              f"as t^(-{1 / (ef - 1):.4g}), never in finite time; scenario {sc.name}: {which} = {s0v:.4g}, omega = "
              f"{omega:g}: (20) gives t_s - t0 = {ts20:.4g} (negative, since 1 - a/b < 0), while the exact |s| halves "
              f"in {t_half:.4g} and is {s_end:.4g} at t_final = {sc.t_final:g} if sigma = 0 from t = 0; with b/a in "
              f"place of a/b (20) would give {ts_inv:.4g}; (18) does not follow from (17) (int s^(a/b) != "
              "(int s)^(a/b)) and with h(t0) = 0 at t0 = 0 the first form of (20) is 0^(1-a/b), infinite")
    return Check("reaching_time_17_20", "(17)-(20)", True, detail, residual=err, status="finding",
                 method="symbolic+numeric")


# --------------------------------------------------------------------------- the table

_LABEL = {"pass": "PASS", "fail": "FAIL", "finding": "NOTE", "warning": "WARN"}


def format_table(checks: Sequence[Check]) -> str:
    """The ``smcgen verify`` table: status, name, equation, method, residual, detail; then a summary."""
    wn = max(len(c.name) for c in checks)
    we = max(len(c.equation) for c in checks)
    wm = max(len(c.method) for c in checks)
    lines = [f"{'STATUS':<6}  {'CHECK':<{wn}}  {'EQUATION':<{we}}  {'METHOD':<{wm}}  {'RESIDUAL':<8}  DETAIL"]
    for c in checks:
        res = "-" if c.residual is None else f"{c.residual:.2g}"
        lines.append(f"{_LABEL[c.status]:<6}  {c.name:<{wn}}  {c.equation:<{we}}  {c.method:<{wm}}  {res:<8}  "
                     f"{c.detail}")
    count = {k: sum(c.status == k for c in checks) for k in STATUSES}
    lines.append(f"{len(checks)} checks: {count['pass']} PASS, {count['finding']} NOTE (passed; a finding about the "
                 f"paper's own claim), {count['warning']} WARN (passed), {count['fail']} FAIL")
    return "\n".join(lines)
