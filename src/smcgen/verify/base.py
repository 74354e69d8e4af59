"""The verification core: :class:`Check`, the ``@check`` registry, :func:`run_checks`,
:func:`format_table` and the helpers the topic modules share.

A topic module registers its checks with :func:`check` when it is imported;
:mod:`smcgen.verify` imports the topic modules in the order of ``smcgen verify``'s table.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from typing import Any, TypeVar

import numpy as np
import sympy as sp
from sympy.printing.str import StrPrinter

from ..design import SWITCHING_CODES, Design
from ..lyapunov import solve_P_exact

RESIDUAL_TOL = 1e-9  # relative residual of (3) and of the numeric identity coefficients
EXACT_MATCH_TOL = 1e-12  # control.lyap's P against SymPy's exact P, relative
SAMPLE_TOL = 1e-9  # relative slack of an inequality on samples (rounding)
N_SAMPLES = 600
SEED = 20240611  # every sampled check draws from its own generator with this seed
STATUSES = ("pass", "fail", "finding", "warning", "skipped")
#: what a check can say (CONTRACT.md section 5.6): ``design`` can fail on this spec (its numbers, its
#: expressions or its generated code); ``paper`` is a property of the paper's algebra, the same for every
#: design; ``note`` reports a finding and never fails
KINDS = ("design", "paper", "note")
_EXACT_MAX_R = 6  # exact SymPy solve of (3) up to this size of x1


@dataclass(frozen=True)
class Check:
    """The outcome of one check.

    ``status`` is ``"pass"``, ``"fail"``, ``"finding"`` (passed; the detail
    reports a step of the paper that holds only under a condition the paper
    does not state), ``"warning"`` (passed; something to look at) or ``"skipped"``
    (not applicable to this design: a check of the proposed laws' proofs on a spec that
    derives none of them, e.g. law ``super_twisting`` alone; counted apart).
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
    kind: str = "design"

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"Check.kind: expected one of {KINDS}, found {self.kind!r}")
        if not self.status:
            object.__setattr__(self, "status", "pass" if self.passed else "fail")
        if self.status not in STATUSES:
            raise ValueError(f"Check.status: expected one of {STATUSES}, found {self.status!r}")
        if self.passed != (self.status != "fail"):
            raise ValueError(f"Check {self.name}: passed={self.passed} contradicts status {self.status!r}")

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


CheckFn = Callable[[Design], Check]
CHECKS: list[CheckFn] = []


def check(fn: CheckFn) -> CheckFn:
    """Register ``fn`` as a verification check (run in registration order)."""
    CHECKS.append(fn)
    return fn


_ASSUMPTIONS = {"assumption_1_controllable", "closed_loop_hurwitz", "q_positive_definite", "p_solves_3"}


#: checks of the proposed laws (12)-(33): they need the terminal manifold (12), which a spec derives only
#: with the proposed laws' keys (omega, exponent, mu, epsilon, Gamma, va0; smcgen.laws.ntsm)
NEEDS_PROPOSED = {
    "terminal_manifold_12",
    "sigma_dot_13_14",
    "reaching_16",
    "sigma_dot_21",
    "sigma_dot_29",
    "switch_rule_22",
    "lyapunov_v3_25_28",
    "lyapunov_v4_30_33",
    "quasi_sliding_band",
    "reaching_time_17_20",
}


def _run_one(fn: CheckFn, d: Design) -> Check:
    """Run one check; one that cannot be evaluated for this design fails, saying why."""
    if fn.__name__ in NEEDS_PROPOSED and d.sigma is None:
        doc = (fn.__doc__ or "").strip().splitlines()
        return Check(
            fn.__name__,
            doc[0][:40] if doc else "-",
            True,
            f"not applicable: the design has no proposed law (the spec gives none of omega, exponent, mu, ...); "
            f"it runs {', '.join(d.law_names)}",
            status="skipped",
            method="-",
        )
    try:
        return fn(d)
    except Exception as exc:
        if d.lyap.source == "singular" or not np.all(np.isfinite(d.lyap.P)):
            why = "P is undefined: (3) has no unique solution (eigenvalues of A11 - A12 F with lambda_i + lambda_j = 0)"
        else:
            why = f"{type(exc).__name__}: {exc}"
        doc = (fn.__doc__ or "").strip().splitlines()
        return Check(
            fn.__name__,
            doc[0][:40] if doc else "-",
            False,
            f"could not be evaluated: {why}",
            assumption=fn.__name__ in _ASSUMPTIONS,
            status="fail",
        )


def run_checks(d: Design, *, assumptions_only: bool = False) -> list[Check]:
    """Run every registered check (or only the design assumptions)."""
    # sampled checks meet NaN/Inf on purpose (a disturbance outside its domain, a singular
    # design) and report it in their result; NumPy's floating-point warnings add nothing
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        out = [_run_one(fn, d) for fn in CHECKS]
    return [c for c in out if c.assumption] if assumptions_only else out


# --------------------------------------------------------------------------- helpers

_T = TypeVar("_T")


def _given(value: _T | None, what: str) -> _T:
    """``value``, or a :class:`ValueError` saying that the design has no ``what``.

    A spec for law ``super_twisting`` alone gives none of the proposed laws' keys (``omega``,
    ``exponent``, ``mu``, ...), so the design has no terminal manifold (12).  :func:`_run_one`
    skips the checks of :data:`NEEDS_PROPOSED` on such a design; this narrows the optional
    fields they read, and a check run on one anyway fails saying so, not with a ``TypeError``.
    """
    if value is None:
        raise ValueError(f"{what} is not defined: the spec gives no keys of the proposed laws (12)-(24)")
    return value


def _fmt(M: sp.MatrixBase | np.ndarray | sp.Expr | float) -> str:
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


def _rational(v: sp.Expr | float) -> sp.Rational:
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


def _sigma0(d: Design, scenario: str) -> np.ndarray:
    vals = numeric_values(d, scenario)
    x0 = d.spec.scenario(scenario).x0
    sub = dict(zip(d.spec.plant.x, [sp.Float(v, 17) for v in x0], strict=True))
    sub.update({s: 0 for s in _given(d.I, "the integrator state I of (12)")})
    sigma = _given(d.sigma, "sigma of (12)")
    return np.array(sigma.xreplace(vals).xreplace(sub).evalf(17), float).ravel()


# --------------------------------------------------------------------------- the table

_LABEL = {"pass": "PASS", "fail": "FAIL", "finding": "NOTE", "warning": "WARN", "skipped": "SKIP"}


def format_table(checks: Sequence[Check], *, law: str | None = None, width: int = 100) -> str:
    """The ``smcgen verify`` table, lines at most ``width`` columns; then the paper's notes; then a summary.

    One row per check (status, name, equation, method, residual) with its detail wrapped below
    it.  The findings about the paper's own proofs (NOTE) are the same for every plant: their
    rows point to a numbered note, and the notes are printed once, after the table, where they
    apply, i.e. where ``law`` (the spec's law) is one of the paper's (fixed, adaptive, barrier)
    or not given.
    """
    import textwrap

    wn = max(len(c.name) for c in checks)
    we = min(max(len(c.equation) for c in checks), 24)
    wm = max(len(c.method) for c in checks)
    indent = " " * 8
    paper_law = law is None or law in ("fixed", "adaptive", "barrier")
    lines = [f"{'STATUS':<6}  {'CHECK':<{wn}}  {'EQUATION':<{we}}  {'METHOD':<{wm}}  RESIDUAL"]
    notes: list[Check] = []
    for c in checks:
        res = "-" if c.residual is None else f"{c.residual:.2g}"
        eq = c.equation if len(c.equation) <= we else c.equation[: we - 3] + "..."
        lines.append(f"{_LABEL[c.status]:<6}  {c.name:<{wn}}  {eq:<{we}}  {c.method:<{wm}}  {res}"[:width])
        if c.status == "finding":
            notes.append(c)
            text = (
                f"a finding about the paper's own proof: note {len(notes)} below"
                if paper_law
                else "a finding about the paper's proof of its own laws (not this spec's law)"
            )
        else:
            text = c.detail
        lines += textwrap.wrap(text, width, initial_indent=indent, subsequent_indent=indent, break_on_hyphens=False)
    if notes and paper_law:
        lines += [
            "",
            "Notes on the paper's own proofs (they hold for every plant; docs/paper_audit.md has the evidence):",
        ]
        for k, c in enumerate(notes, 1):
            head = f"{k}. {c.name} {c.equation}: "
            lines += textwrap.wrap(
                head + c.detail.removeprefix("finding: "), width, subsequent_indent="   ", break_on_hyphens=False
            )
    count = {k: sum(c.status == k for c in checks) for k in STATUSES}
    summary = (
        f"{len(checks)} checks: {count['pass']} PASS, {count['finding']} NOTE (passed; a finding about the "
        f"paper's own claim), {count['warning']} WARN (passed), {count['fail']} FAIL"
        + (f", {count['skipped']} SKIP (not applicable to this design)" if count["skipped"] else "")
    )
    lines.append("")
    lines += textwrap.wrap(summary, width)
    return "\n".join(lines)
