"""The verification core: :class:`Check`, the ``@check`` registry, :func:`run_checks`,
:func:`format_table` and the helpers the topic modules share.

A topic module registers its checks with :func:`check` when it is imported;
:mod:`smcgen.verify` imports the topic modules in the order of ``smcgen verify``'s table.
"""

from __future__ import annotations

import threading
import weakref
from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from typing import Any, TypeVar, cast, overload

import numpy as np
import sympy as sp
from sympy.core.parameters import evaluate
from sympy.printing.str import StrPrinter

from ..core.lyapunov import solve_P_exact
from ..derivation.design import Design
from ..laws import REGISTRY
from ..model.normal_form import design_x0
from ..model.spec import reference_at_zero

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
#: checks listed only in some designs, by name: listed where the predicate holds (a law's own check
#: where the law is derived, smcgen.verify.closed_loop); every other check is listed in every design
LISTED: dict[str, Callable[[Design], bool]] = {}
#: the kind of every registered check, by name: ``design``, or ``paper`` for a check of the paper's
#: algebra (whose result is a ``note`` where it reports a finding)
KIND_OF: dict[str, str] = {}


@overload
def check(fn: CheckFn, *, kind: str = "design") -> CheckFn: ...
@overload
def check(fn: None = None, *, kind: str = "design") -> Callable[[CheckFn], CheckFn]: ...
def check(fn: CheckFn | None = None, *, kind: str = "design") -> CheckFn | Callable[[CheckFn], CheckFn]:
    """Register ``fn`` as a verification check (run in registration order): ``@check`` or ``@check(kind=...)``."""
    if kind not in KINDS:
        raise ValueError(f"check kind: expected one of {KINDS}, found {kind!r}")

    def register(f: CheckFn) -> CheckFn:
        CHECKS.append(f)
        KIND_OF[f.__name__] = kind
        return f

    return register if fn is None else register(fn)


def paper_kind(status: str) -> str:
    """The kind of a check of the paper's algebra with this status: a finding is a ``note``."""
    return "note" if status == "finding" else "paper"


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
            kind=KIND_OF.get(fn.__name__, "design"),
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
            kind=KIND_OF.get(fn.__name__, "design"),
        )


def run_checks(d: Design, *, assumptions_only: bool = False) -> list[Check]:
    """Run every registered check (or only the design assumptions)."""
    # sampled checks meet NaN/Inf on purpose (a disturbance outside its domain, a singular
    # design) and report it in their result; NumPy's floating-point warnings add nothing
    from ..core.progress import task

    todo = [fn for fn in CHECKS if fn.__name__ not in LISTED or LISTED[fn.__name__](d)]
    out = []
    with task("checks", len(todo)) as step, np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        for fn in todo:
            step(fn.__name__)  # on stderr where asked (smcgen.core.progress): the symbolic checks take seconds
            out.append(_run_one(fn, d))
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


class _Printer(StrPrinter):  # type: ignore[misc, unused-ignore]  # SymPy's printer has no types (mypy --strict)
    """sstr, with the design's Dummy symbols printed by their names."""

    def _print_Dummy(self, expr: sp.Dummy) -> str:
        return cast(str, expr.name)


def _short(expr: sp.Basic, limit: int = 240) -> str:
    text: str = _Printer().doprint(expr)
    return text if len(text) <= limit else text[:limit] + " ..."


def _rational(v: sp.Expr | float) -> sp.Rational:
    """A float or SymPy number as the exact rational it is (binary floats are rationals)."""
    if isinstance(v, sp.Rational):
        return v
    return sp.Rational(float(v))


def numeric_values(d: Design, scenario: str | None = None, exact: bool = False) -> dict[sp.Symbol, sp.Expr]:
    """The design's parameter values, with x1_ref defaulted as the runtime does (CONTRACT.md 5.2).

    The default x1_ref is the x1 part of the scenario's x0, or of x0 - x_r(0) where the scenario
    tracks a reference x_r (the same doubles as :func:`smcgen.runtime.gate.resolve`).
    ``exact=True`` keeps the spec's rationals and turns floats (P from
    ``control.lyap``) into the exact rationals they are; otherwise 17-digit Floats.
    """
    vals = dict(d.values)
    r = d.n - d.m
    if any(vals.get(s) is None for s in d.sym["x1_ref"]):
        sc = d.spec.scenario(scenario)
        x0 = design_x0(d.spec, sc.x0)  # z = T(x0) with plant.output (CONTRACT.md 5.10)
        if sc.reference is None or sc.reference.zero:
            default = [sp.Rational(repr(x0[i])) for i in range(r)]
        else:
            ref0 = reference_at_zero(sc.reference.expressions, d.spec.plant, f"scenario.{sc.name}.reference")
            default = [sp.Rational(float(x0[i]) - ref0[i]) for i in range(r)]
        for i, s in enumerate(d.sym["x1_ref"]):
            vals[s] = default[i] if i < r else None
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
    """A11 - A12 F with the spec's exact numbers (A11, A12 of the spec's ODEs, :func:`targets`)."""
    F = sp.Matrix(d.spec.controller.F)
    T = targets(d)
    return _plant_exact(T.A11, d) - _plant_exact(T.A12, d) * F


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


#: the fields of the exact point test (:func:`_vanishes_at_points`): the Mersenne prime 2^61 - 1 and the
#: largest prime below 2^62, one random point in each
_PRIMES = (2**61 - 1, 2**62 - 57)


_NOT_FINITE = (sp.nan, sp.zoo, sp.oo, -sp.oo)


class _Undefined(Exception):
    """A denominator vanishes at this point (or a value is not a finite number): draw another point."""


class _FieldEval:
    """Exact evaluation of SymPy expressions in GF(p) at one random point, sub-trees evaluated once.

    Every symbol gets a random residue, except those ``env`` binds to an expression (evaluated in its
    place: the law's u for the plant's inputs, so the law is never substituted into the ODEs; an atom
    of bound symbols is substituted, the atom of their expressions).  Sums,
    products and integer powers are the field's; every other node (sgn, |.|, exp, sin, Piecewise, Min,
    Max, a non-integer power, pi) is an *atom*: a random residue of its own, the same for equal atoms.
    That is the structural identity of :func:`_atomize` (atoms as free symbols) and the rest as a
    rational function, evaluated instead of expanded.
    """

    def __init__(self, p: int, rng: np.random.Generator, env: dict[sp.Basic, sp.Basic]) -> None:
        self.p, self.rng, self.env = p, rng, env
        self.memo: dict[sp.Basic, int] = {}

    def _rand(self) -> int:
        return int(self.rng.integers(1, 2**62)) % self.p

    def _inv(self, v: int) -> int:
        if v == 0:
            raise _Undefined
        return pow(v, self.p - 2, self.p)

    def value(self, e: sp.Basic) -> int:
        hit = self.memo.get(e)
        if hit is not None:
            return hit
        v = self._evaluate(e)
        self.memo[e] = v
        return v

    def _evaluate(self, e: sp.Basic) -> int:
        p = self.p
        if e.is_Rational or e.is_Float:  # a binary float is the rational it is
            q = sp.Rational(e)
            return int(q.p % p * self._inv(q.q % p) % p)
        if e.is_Symbol:
            bound = self.env.get(e)
            return self.value(bound) if bound is not None else self._rand()
        if e.is_Add or e.is_Mul or (e.is_Pow and e.exp.is_Integer):
            return self._field(e)
        if e in _NOT_FINITE:
            raise _Undefined
        if self.env and not e.free_symbols.isdisjoint(self.env):
            # an atom of bound symbols is the atom of their expressions (sw(sigma) of the switching parameter's
            # value is sgn(sigma)): substituted, so that it is the same atom as one written with them
            return self.value(_bind(e, self.env))
        return self._rand()  # an atom

    def _field(self, e: sp.Basic) -> int:
        """A sum, a product or an integer power: the field's operation on its arguments' residues."""
        p = self.p
        if e.is_Add:
            v = 0
            for a in e.args:
                v += self.value(a)
            return v % p
        if e.is_Mul:
            v = 1
            for a in e.args:
                v = v * self.value(a) % p
            return v
        b, k = self.value(e.base), int(e.exp)
        return pow(b, k, p) if k >= 0 else pow(self._inv(b), -k, p)


def _vanishes_at_points(M: sp.Matrix, env: dict[sp.Basic, sp.Basic] | None = None) -> list[bool]:
    """For each entry of M: is it 0 at a random point of GF(p) for each of :data:`_PRIMES` (exactly)?

    The entries are rational functions of the symbols and the atoms of :class:`_FieldEval` (the
    structural identity of :func:`_zero_residual`).  One that is not identically 0 vanishes at a random
    point with probability at most deg / p (Schwartz-Zippel; deg, the degree, is below 1e3 here, p > 2e18),
    so two points in two fields leave it unnoticed with probability below 1e-30.  A value != 0 proves the
    entry is not 0 as a rational function of symbols and atoms (it may still be an identity of the atoms'
    functions: the caller expands it).
    """
    env = env or {}
    zero = [True] * len(M)
    rng = np.random.default_rng(SEED + 3)
    for p in _PRIMES:
        for _attempt in range(4):
            ev = _FieldEval(p, rng, env)
            try:
                vals = [ev.value(sp.sympify(e)) if zero[i] else 1 for i, e in enumerate(M)]
            except (_Undefined, RecursionError):
                continue
            zero = [z and v == 0 for z, v in zip(zero, vals, strict=True)]
            break
        else:  # no point where every entry is defined: decide all by expansion
            return [False] * len(M)
    return zero


def _bind(e: sp.Basic, env: dict[sp.Basic, sp.Basic]) -> sp.Basic:
    """``e`` with the symbols ``env`` binds replaced by their expressions (which may use bound symbols)."""
    memo: dict[sp.Basic, Any] = {}  # one rule for every pass: a sub-tree's substitution is the same in each
    for _ in range(len(env) + 1):
        if not (e.free_symbols & env.keys()):
            return e
        e = rename(e, env, memo)
    raise ValueError("env binds its symbols in a cycle")


def _zero_residual(M: sp.Matrix, env: dict[sp.Basic, sp.Basic] | None = None) -> tuple[list[int], sp.Matrix]:
    """Indices of entries of M that are not identically zero, and the simplified M.

    Entries are made polynomial by :func:`_atomize` (non-polynomial sub-terms as free symbols) and
    must vanish as rational functions of the symbols and atoms (the design builds every expression
    from the same sub-trees, so a correct identity cancels structurally; no heuristic ``simplify``).
    That is decided exactly at random points first (:func:`_vanishes_at_points`: no expansion, the
    cost of evaluating each sub-tree once); an entry that does not vanish there is expanded and
    cancelled, which is also the residual reported.  ``env`` binds symbols of M to expressions
    (substituted for the expansion).
    """
    zero = _vanishes_at_points(M, env)
    if all(zero):
        return [], sp.zeros(M.rows, M.cols)
    keep = [i for i, z in enumerate(zero) if not z]
    flat = [sp.sympify(e) for e in M]
    if env:
        flat = [e if zero[i] else _bind(e, env) for i, e in enumerate(flat)]
    sub = sp.Matrix([flat[i] for i in keep])
    A, back = _atomize(sub)
    R = A.applyfunc(lambda e: sp.cancel(sp.expand(e))).xreplace(back)
    out = [sp.Integer(0)] * len(flat)
    for i, e in zip(keep, R, strict=True):
        out[i] = e
    return [i for i in keep if out[i] != 0], sp.Matrix(M.rows, M.cols, out)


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


def _sw_np(z: np.ndarray, name: str, delta: float, gain: Any = None) -> np.ndarray:
    """The switching function named by the spec, in NumPy: sgn, sat(z/delta), tanh(z/delta) or implicit.

    ``implicit`` (CONTRACT.md 5.11): the samples' rows z are sigma, ``delta`` the sample time and ``gain``
    the law's gain K (a number or one per row); lam = z / max(|z|, dt K) row by row ((I3), docs/laws.md).
    """
    if name == "sign":
        return cast(np.ndarray, np.sign(z))
    if name == "sat":
        return np.clip(z / delta, -1.0, 1.0)
    if name == "tanh":
        return np.tanh(z / delta)
    if name == "implicit":
        layer = delta * np.broadcast_to(np.asarray(gain, float), (z.shape[0],))
        return cast(np.ndarray, z / np.maximum(np.linalg.norm(z, axis=1), layer)[:, None])
    raise ValueError(f"switching: expected sign, sat, tanh or implicit, found {name!r}")


def _in_layer(z: np.ndarray, name: str, delta: float, gain: Any = None) -> tuple[np.ndarray, str]:
    """Rows of ``z`` inside the switching function's layer (where it is not sgn), and how that reads."""
    if name == "implicit":
        layer = delta * np.broadcast_to(np.asarray(gain, float), (z.shape[0],))
        return np.linalg.norm(z, axis=1) < layer, f", all inside the implicit layer |sigma| < dt K (dt = {delta:g})"
    return (np.abs(z) < delta).any(axis=1), f", all inside the boundary layer delta = {delta:g}"


def _switching(d: Design) -> tuple[str, float]:
    """The spec's switching function (its name) and boundary layer; for ``implicit`` the smallest scenario dt."""
    c = d.spec.controller
    if c.switching == "implicit":
        return c.switching, min(float(sc.dt) for sc in d.spec.scenarios.values())
    return c.switching, float(c.boundary_layer or 1)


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
        f = lambdify([t], e.xreplace(vals))
        W[i] = np.broadcast_to(np.asarray(f(tt), float), tt.shape)
    return float(np.linalg.norm(W, axis=0).max())


def rename(e: sp.Basic, rep: dict[sp.Basic, sp.Basic], memo: dict[sp.Basic, Any] | None = None) -> sp.Basic:
    """``e.xreplace(rep)`` for a substitution of leaves (a renaming, numbers for symbols), each shared
    sub-expression visited once: the same expression, built by the same ``func(*args)`` calls.

    ``Basic.xreplace`` walks an expression as a tree: a sub-tree that a law uses many times (s, sigma,
    phi in u) is walked every time it occurs, and the laws of a 15-state plant share a lot
    (1 s of its verification).  Here every distinct sub-expression is visited once (``memo``, by
    SymPy's structural equality, may be shared between calls with the same ``rep``).  As ``xreplace``, a
    node is rebuilt only where something below it was replaced, from its own unchanged arguments: a copy of
    a sub-tree equal to one met before is not rebuilt (with evaluation on, rebuilding a Max evaluates it
    again).  Call it with evaluation off where the tree must stay as given.
    """
    memo = {} if memo is None else memo
    stack: list[tuple[sp.Basic, bool]] = [(e, False)]
    while stack:  # iterative post-order: deep expressions do not meet the recursion limit
        node, done = stack.pop()
        if node in memo:
            continue
        if node in rep:
            memo[node] = rep[node]
            continue
        args = node.args
        if not args:
            memo[node] = _SAME
            continue
        if not done:
            stack.append((node, True))
            stack.extend((a, False) for a in args if a not in memo)
            continue
        new = [memo[a] for a in args]
        if all(v is _SAME for v in new):
            memo[node] = _SAME
        else:
            memo[node] = node.func(*[a if v is _SAME else v for a, v in zip(args, new, strict=True)])
    out = memo[e]
    return e if out is _SAME else cast(sp.Basic, out)


#: :func:`rename`'s memo value of a sub-tree in which nothing was replaced
_SAME: Any = object()


def lambdify(
    args: Sequence[sp.Symbol], expr: Any, modules: Any = "numpy", *, cse: bool = False, printer: Any = None
) -> Callable[..., Any]:
    """``sympy.lambdify(args, expr, modules, cse=cse)``, the arguments renamed to plain names first.

    ``sympy.lambdify`` renames every argument itself when one is a Dummy (the design's symbols are), one
    argument at a time, each a full ``xreplace`` of ``expr``: quadratic in the design's size (7 s of the
    verification of a 15-state plant).  Here the arguments are replaced in one pass by symbols of the
    same assumptions (so the expression is rebuilt the same) and printable names; SymPy's printer and
    its ``cse`` are used as they are.  The renaming is done with SymPy's evaluation off: only leaves change,
    so the tree is the one given (evaluating it again, Max's and Piecewise's simplifications, costs more than
    the printing).  ``use_imps=False``: no ``implemented_function`` is ever in a design, and looking for one
    walks the expression as a tree, not a DAG (0.5-0.7 s of the verification of a 15-state plant).
    The common sub-expressions are found in the order the expressions are stored (:func:`_cse_as_built`).
    ``printer``: SymPy's ``lambdify`` printer (default its own for ``modules``).
    """
    names = [sp.Symbol(f"_smcgen_arg{k}", **a.assumptions0) for k, a in enumerate(args)]
    rep: dict[sp.Basic, sp.Basic] = dict(zip(args, names, strict=True))
    memo: dict[sp.Basic, Any] = {}
    with evaluate(False):  # a renaming: the same tree, not evaluated again (Max's and Piecewise's eval are slow)
        if isinstance(expr, (list, tuple)):
            body: Any = [rename(sp.sympify(e), rep, memo) for e in expr]
        else:
            body = rename(sp.sympify(expr), rep, memo)
    key = _lambdified_key(names, body, memo, (modules, bool(cse), printer))
    if key is not None:
        with _LAMBDIFIED_LOCK:
            hit = _LAMBDIFIED.get(key)
            if hit is not None:
                _LAMBDIFIED.move_to_end(key)
                return hit[0]
    common: Any = _cse_as_built if cse else False
    fn = cast(
        Callable[..., Any],
        sp.lambdify(names, body, modules=modules, cse=common, dummify=False, use_imps=False, printer=printer),
    )
    if key is not None:
        with _LAMBDIFIED_LOCK:
            _LAMBDIFIED[key] = (fn, modules)  # the modules held: their id in the key is never another object's
            while len(_LAMBDIFIED) > _LAMBDIFIED_MAX:
                _LAMBDIFIED.popitem(last=False)
    return fn


#: :func:`lambdify`'s functions by what they are made of (issue 28): the renamed expressions (the design's
#: symbols are fresh Dummies, the renamed ones are not, so two designs of one plant structure, which differ in
#: their numbers only, give equal expressions), every Float with its precision (what the printer prints),
#: the modules object, ``cse`` and the printer's class and settings.  The functions are pure: a generation of a
#: spec whose structure this process has verified before (the suite's variants, a notebook's edits, a
#: ``generate`` after ``verify``) reuses them instead of SymPy's CSE and printing (0.4 s of a paper variant's
#: 3.6 s).  At most :data:`_LAMBDIFIED_MAX` of them, least recently used first out.
_LAMBDIFIED: OrderedDict[tuple[Any, ...], tuple[Callable[..., Any], Any]] = OrderedDict()
_LAMBDIFIED_MAX = 512
_LAMBDIFIED_LOCK = threading.Lock()


def clear_lambdified() -> None:
    """Forget :func:`lambdify`'s functions (a cold measurement: benchmarks/run.py)."""
    with _LAMBDIFIED_LOCK:
        _LAMBDIFIED.clear()


def _lambdified_key(
    names: list[sp.Symbol], body: Any, seen: dict[sp.Basic, Any], how: tuple[Any, bool, Any]
) -> tuple[Any, ...] | None:
    """The key of :data:`_LAMBDIFIED` (None: not memoised, an unhashable expression such as a Matrix); ``seen``:
    every node of the expressions (:func:`rename`'s memo), ``how``: lambdify's modules, cse and printer."""
    modules, cse, printer = how
    floats = tuple(sorted({(f._mpf_, f._prec) for f in seen if isinstance(f, sp.Float)}))
    style = None if printer is None else (id(type(printer)), repr(sorted(printer._settings.items())))
    where = modules if isinstance(modules, str) else id(modules)
    key = (tuple(names), tuple(body) if isinstance(body, list) else body, floats, where, cse, style)
    try:
        hash(key)
    except TypeError:
        return None
    return key


def _cse_as_built(exprs: Any) -> tuple[Any, Any]:
    """SymPy's ``cse`` with the arguments in the order they are stored (``order="none"``), for lambdify.

    The canonical order sorts the arguments of every Add and Mul by a key that counts the nodes of the
    sub-tree as a tree (about a quarter of the CSE of a 15-state plant's laws); the expressions are the
    same either way, only the evaluation order of a sum's terms can differ (rounding-level).
    """
    return cast(tuple[Any, Any], sp.cse(exprs, list=False, order="none"))


def _sigma0(d: Design, scenario: str) -> np.ndarray:
    """sigma(0) of (12) (I = 0) at the scenario's x0, from the target s (:func:`targets`)."""
    vals = numeric_values(d, scenario)
    x0 = design_x0(d.spec, d.spec.scenario(scenario).x0)
    sub = dict(zip(d.spec.plant.x, [sp.Float(v, 17) for v in x0], strict=True))
    return np.array(targets(d).s.xreplace(vals).xreplace(sub).evalf(17), float).ravel()


# --------------------------------------------------------------------------- independent targets
#
# The objects a check compares the design with are written here again from the paper's equations,
# with their own primitives (sign, sat, tanh, phi of (5)-(6), the Euclidean norm), from the spec's ODEs,
# names and numbers and the design's parameter *symbols* (the names of the generated code's parameter
# vector, so that an identity holds for every value).  Nothing here is taken from smcgen.derivation.design, the
# laws or smcgen.model.regform: a bug there cannot also be in the target.


def switching_target(name: str, z: sp.Expr, delta: sp.Expr) -> sp.Expr:
    """The switching function the spec names: sgn(z) (the paper), sat(z/delta) or tanh(z/delta).

    ``implicit`` is not elementwise: :func:`implicit_target`.
    """
    if name == "sign":
        return sp.sign(z)
    if name == "sat":
        q = z / delta  # min(max(q, -1), 1) as written (SymPy's evaluation of Max/Min factors pairs: slow)
        fold = not q.free_symbols
        return sp.Min(sp.Max(q, -1, evaluate=fold), 1, evaluate=fold)
    if name == "tanh":
        return sp.tanh(z / delta)
    raise ValueError(f"switching: expected sign, sat or tanh, found {name!r}")


def implicit_target(sigma: sp.Matrix, layer: sp.Expr) -> sp.Matrix:
    """The implicit multiplier of CONTRACT.md 5.11 written from its two cases (docs/laws.md, (I2)).

    sigma+ = sigma - layer lam is 0 where that needs |lam| <= 1 (|sigma| <= layer: lam = sigma / layer);
    elsewhere lam = sigma / |sigma|, the unit vector sigma+ points along.
    """
    norm = sp.sqrt(sum(z**2 for z in sigma))
    return sigma.applyfunc(lambda z: sp.Piecewise((z / layer, norm <= layer), (z / norm, True)))


@dataclass(frozen=True)
class Targets:
    """The paper's objects rebuilt from the spec: (1) blocks, phi (5)-(6), C1 and s (4), (12), (24).

    ``A11``, ``A12`` are d(x1')/dx1, d(x1')/dx2 of the spec's ODEs; ``phi_i = -gamma_i exp(-|x1|^2 /
    |x1_ref|^2)``; ``C1 = F - Phi A12^T P``; ``s = C1 x1 + x2``; ``phidot = (dphi/dx1)(A11 x1 + A12 x2)``;
    ``sigma = s + omega I`` with the design's integrator symbols ``I``; ``spow = sign(s)|s|^(a/b)``;
    ``v_psb = |sigma|/(epsilon - |sigma|)``.  The proposed laws' fields are None without their keys.
    """

    x: sp.Matrix
    x1: sp.Matrix
    x2: sp.Matrix
    u: sp.Matrix
    w: sp.Matrix
    A11: sp.Matrix
    A12: sp.Matrix
    phi: sp.Matrix
    C1: sp.Matrix
    s: sp.Matrix
    x1dot: sp.Matrix
    phidot: sp.Matrix
    sigma: sp.Matrix | None
    spow: sp.Matrix | None
    norm_sigma: sp.Expr | None
    v_psb: sp.Expr | None
    switching: str
    delta: sp.Expr

    def sw(self, z: sp.Expr) -> sp.Expr:
        return switching_target(self.switching, z, self.delta)

    def sw_vector(self, sigma: sp.Matrix, layer: sp.Expr) -> sp.Matrix:
        """sw of every entry of ``sigma``; ``implicit``: :func:`implicit_target` with ``layer`` = dt K."""
        if self.switching == "implicit":
            return implicit_target(sigma, layer)
        return sigma.applyfunc(self.sw)


_MEMO: dict[int, tuple[weakref.ref[Design], dict[str, Any]]] = {}


def memo(d: Design, key: str, make: Callable[[], _T]) -> _T:
    """``make()`` once per design object and key (checks that share a target or a residual)."""
    hit = _MEMO.get(id(d))
    if hit is None or hit[0]() is not d:
        for k in [k for k, (ref, _) in _MEMO.items() if ref() is None]:
            del _MEMO[k]
        hit = (weakref.ref(d), {})
        _MEMO[id(d)] = hit
    table = hit[1]
    if key not in table:
        table[key] = make()
    out: _T = table[key]
    return out


def targets(d: Design) -> Targets:
    """The independent targets of ``d`` (:class:`Targets`), built once per design."""
    return memo(d, "targets", lambda: _build_targets(d))


def _build_targets(d: Design) -> Targets:
    pl, c = d.spec.plant, d.spec.controller
    n, m = pl.n, pl.m
    r = n - m
    x = sp.Matrix(pl.x)
    x1, x2 = x[:r, :], x[r:, :]
    top = sp.Matrix(pl.dynamics[:r])
    A11, A12 = top.jacobian(x1), top.jacobian(x2)
    F, P, gam, ref = d.sym["F"], d.sym["P"], d.sym["gamma"], d.sym["x1_ref"]
    assert isinstance(F, sp.MatrixBase) and isinstance(P, sp.MatrixBase)
    assert isinstance(gam, sp.MatrixBase) and isinstance(ref, sp.MatrixBase)
    ratio = sum(v**2 for v in x1) / sum(v**2 for v in ref)  # |x1|^2 / |x1_ref|^2, (6)
    phi = sp.Matrix([-gam[i] * sp.exp(-ratio) for i in range(m)])  # (5)-(6)
    C1 = F - sp.diag(*phi) * A12.T * P  # (4)
    s = C1 * x1 + x2  # (4)
    x1dot = A11 * x1 + A12 * x2  # (1)
    phidot = phi.jacobian(x1) * x1dot
    sigma = spow = nsig = v_psb = None
    if d.I is not None and c.exponent is not None:
        a, b = c.exponent
        e = sp.Rational(a, b)
        sigma = s + d.sym["omega"] * d.I  # (12)
        spow = s.applyfunc(lambda z: sp.sign(z) * sp.Abs(z) ** e)
        nsig = sp.sqrt(sum(z**2 for z in sigma))
        v_psb = nsig / (d.sym["epsilon"] - nsig)  # (24)
    return Targets(
        x, x1, x2, sp.Matrix(pl.u), sp.Matrix(pl.w), A11, A12, phi, C1, s, x1dot, phidot,
        sigma, spow, nsig, v_psb, c.switching, d.sym["boundary_layer"],
    )  # fmt: skip


IDENTITY_DIGITS = 30
IDENTITY_TOL = 1e-18  # a residual at the exact sample points, 30 digits (a true identity gives ~1e-28)


def identity_residual(
    M: sp.Matrix, points: int = 8, env: dict[sp.Basic, sp.Basic] | None = None
) -> tuple[list[int], sp.Matrix, str]:
    """Entries of ``M`` that are not identically 0, ``M`` simplified, and how it was decided.

    Structural cancellation first (:func:`_zero_residual`; a target written like the design cancels
    exactly, ``"symbolic"``).  Entries it leaves are evaluated at ``points`` random points (every free
    symbol an exact rational in +-[0.3, 1.7], positive ones positive; SymPy's adaptive evalf to 30
    digits, so cancellation inside the expression does not lose them): an identity written differently
    from the design holds there (``"symbolic+points"``), a wrong design does not.  Fixed seed; every
    second point mirrors the one before (signed symbols negated), so s and sigma take both signs.  ``env``
    binds symbols of ``M`` to expressions (:func:`_zero_residual`).
    """
    bad, R = _zero_residual(M, env)
    if not bad:
        return [], R, "symbolic"
    if env:
        M = sp.Matrix(M.rows, M.cols, [_bind(sp.sympify(e), env) if i in bad else e for i, e in enumerate(M)])
    rng = np.random.default_rng(SEED + 1)
    syms = sorted(set().union(*(M[i].free_symbols for i in bad)), key=sp.default_sort_key)
    still: set[int] = set()
    done = 0
    prev: dict[sp.Symbol, sp.Rational] = {}
    for _ in range(4 * points):
        if done == points:
            break
        if done % 2 and prev:  # the mirror point: every signed symbol negated (s and sigma change sign)
            pt = {v: (val if v.is_nonnegative else -val) for v, val in prev.items()}
        else:
            pt = {}
            for v in syms:
                sgn = 1 if v.is_nonnegative else int(rng.choice([-1, 1]))
                pt[v] = sp.Rational(sgn * int(rng.integers(300, 1700)), 1000)
        prev = pt
        vals = {}
        at: dict[sp.Basic, Any] = {}  # the entries at this point, their shared sub-trees substituted once
        for i in bad:
            z = complex(rename(M[i], pt, at).evalf(IDENTITY_DIGITS))
            if not np.isfinite(z):
                break
            vals[i] = abs(z)
        else:
            done += 1
            still |= {i for i, z in vals.items() if z > IDENTITY_TOL}
    if done < points:
        return bad, R, "symbolic"
    return sorted(still), R, "symbolic+points"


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
    paper_law = law is None or (law in REGISTRY and REGISTRY[law].paper)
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
    summary = summary_line(checks)
    lines.append("")
    lines += textwrap.wrap(summary, width)
    return "\n".join(lines)


def summary_line(checks: Sequence[Check]) -> str:
    """The counts of ``smcgen verify``'s last line: design checks apart from the paper's algebra and the notes.

    e.g. ``12 design checks: 11 PASS, 1 WARN (passed), 0 FAIL; 5 properties of the paper's algebra (all
    hold); 6 notes on the paper's own claims (NOTE)``.  Only design checks say something about this spec's
    controller; a property of the paper's algebra or a note that fails (a defect of the check, or a design
    outside the theorem's preconditions) is counted as FAIL in its group.
    """

    def count(kind: str, status: str) -> int:
        return sum(c.kind == kind and c.status == status for c in checks)

    n = {k: sum(c.kind == k for c in checks) for k in KINDS}
    design = (
        f"{n['design']} design check{'s' * (n['design'] != 1)}: {count('design', 'pass')} PASS, "
        f"{count('design', 'warning')} WARN (passed), {count('design', 'fail')} FAIL"
        + (f", {count('design', 'skipped')} SKIP (not applicable to this design)" if count("design", "skipped") else "")
    )
    extra: list[str] = []
    for kind in ("paper", "note"):
        fail, skip = count(kind, "fail"), count(kind, "skipped")
        if fail:
            extra.append(f"{fail} FAIL")
        if skip:
            extra.append(f"{skip} SKIP")
        if kind == "paper":
            what = f"{n['paper']} propert{'y' if n['paper'] == 1 else 'ies'} of the paper's algebra"
            extra_ok = "all hold" if not (fail or skip) else ", ".join(extra)
        else:
            what = f"{n['note']} note{'s' * (n['note'] != 1)} on the paper's own claims (NOTE)"
            extra_ok = "" if not (fail or skip) else ", ".join(extra)
        extra.clear()
        design += f"; {what}" + (f" ({extra_ok})" if extra_ok else "")
    return design


def rcond_many(B: np.ndarray) -> np.ndarray:
    """rcond_1 of every matrix of a stack (:func:`smcgen.runtime.gate.rcond_1`, vectorised): 0 where singular."""
    with np.errstate(all="ignore"):
        finite = np.all(np.isfinite(B), axis=(1, 2))
        Bf = np.where(finite[:, None, None], B, 0.0)
        det_ok = np.abs(np.linalg.det(Bf)) > 0
        inv = np.linalg.inv(np.where(det_ok[:, None, None], Bf, np.eye(B.shape[1])))
        nb = np.abs(Bf).sum(axis=1).max(axis=1)
        ni = np.abs(inv).sum(axis=1).max(axis=1)
        rc = 1.0 / (nb * ni)
    return np.where(finite & det_ok & np.isfinite(rc) & (nb > 0), rc, 0.0)
