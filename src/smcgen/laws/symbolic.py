"""SymPy building blocks the laws share: the real odd power sig(z)^e and the switching functions.

Imported by the laws' symbolic faces and by :mod:`smcgen.derivation.design` only (SymPy at import).
"""

from __future__ import annotations

import sympy as sp

__all__ = [
    "HALF",
    "IMPLICIT_FLOOR",
    "implicit_ball",
    "implicit_channels",
    "replace",
    "sat",
    "spow",
    "switching_function",
    "with_implicit",
]

HALF = sp.Rational(1, 2)
#: the implicit multiplier's denominator is at least this (sigma = 0 with a zero layer gives 0, not 0/0;
#: above single precision's smallest normal number, so an exported float controller keeps it)
IMPLICIT_FLOOR = sp.Float("1e-30")


def spow(z: sp.Expr, e: sp.Rational) -> sp.Expr:
    """Real odd power sig(z)^e = sign(z) |z|^e (the paper's s^(a/b))."""
    return sp.sign(z) * sp.Abs(z) ** e


def replace(expr: sp.Basic, rule: dict[sp.Basic, sp.Basic]) -> sp.Basic:
    """``expr.xreplace(rule)`` that keeps the ``Min``/``Max`` built unevaluated (:func:`sat`, (I3)) unevaluated.

    SymPy's ``xreplace`` rebuilds every node it changes with ``func(*args)``, so a lattice is
    evaluated again and ``_find_localzeros`` factors the differences of its arguments: on a 6-state,
    3-input plant that was 4 s of one law's derivation, for the same tree (see :func:`sat`).  A
    lattice whose arguments became free of symbols is evaluated (a number), as :func:`sat` does.
    Matrices are replaced element by element.
    """
    if isinstance(expr, sp.MatrixBase):
        return expr.applyfunc(lambda e: replace(e, rule))
    memo: dict[sp.Basic, sp.Basic] = {}

    def walk(e: sp.Basic) -> sp.Basic:
        if e in rule:
            return rule[e]
        if not e.args:
            return e
        if e in memo:
            return memo[e]
        args = tuple(walk(a) for a in e.args)
        if all(a is b for a, b in zip(args, e.args, strict=True)):
            out = e
        elif isinstance(e, sp.Min | sp.Max):
            out = e.func(*args, evaluate=not any(a.free_symbols for a in args))
        else:
            out = e.func(*args)
        memo[e] = out
        return out

    return walk(expr)


def sat(z: sp.Expr) -> sp.Expr:
    """min(max(z, -1), 1), built as it reads.

    SymPy's ``Max`` and ``Min`` look for arguments they can drop by factoring the differences of every
    pair (``_find_localzeros``): for sigma of a 15-state plant that was 0.8 s of its derivation, and
    for an expression with free symbols it finds nothing to drop (the arguments are not comparable),
    so the unevaluated form is the same tree (SymPy orders a lattice's arguments either way).  An
    expression without free symbols is evaluated (a number).
    """
    fold = not z.free_symbols
    return sp.Min(sp.Max(z, -1, evaluate=fold), 1, evaluate=fold)


def switching_function(z: sp.Expr, kind: sp.Expr, delta: sp.Expr) -> sp.Expr:
    """sgn (kind 0, the paper), sat(z/delta) (1) or tanh(z/delta) (2)."""
    return sp.Piecewise(
        (sp.sign(z), kind < HALF),
        (sat(z / delta), kind < 3 * HALF),
        (sp.tanh(z / delta), True),
    )


def implicit_ball(sigma: sp.Matrix, layer: sp.Expr) -> sp.Matrix:
    """The implicit (backward Euler) multiplier of CONTRACT.md 5.11 for a scalar gain (docs/laws.md, (I1)-(I3)).

    With the one-step prediction sigma+ = sigma - layer lam (layer = dt K, K the law's gain), the
    inclusion lam in Sgn(sigma+) (the unit ball's normal cone: lam = sigma+/|sigma+| where
    sigma+ != 0, |lam| <= 1 where sigma+ = 0) has the one solution

        lam = sigma / max(|sigma|, dt K)                                              (I3)

    the projection of sigma / (dt K) on the unit ball: sigma+ = 0 where |sigma| <= dt K, sigma / |sigma|
    (the sign for m = 1) where it is not.  A closed form: no solver in the generated code.
    """
    norm = sp.sqrt(sum(z**2 for z in sigma))
    den = sp.Max(norm, layer, IMPLICIT_FLOOR, evaluate=False)
    return sigma.applyfunc(lambda z: z / den)


def implicit_channels(sigma: sp.Matrix, layers: sp.Matrix) -> sp.Matrix:
    """(I3) channel by channel, for a law whose gain differs per channel (the method of [1]): lam_i in Sgn(sigma_i+)."""
    return sp.Matrix(
        [z / sp.Max(sp.Abs(z), g, IMPLICIT_FLOOR, evaluate=False) for z, g in zip(sigma, layers, strict=True)]
    )


def with_implicit(sw: sp.Matrix, lam: sp.Matrix, kind: sp.Expr) -> sp.Matrix:
    """``sw`` (codes 0-2) with the implicit multiplier ``lam`` as code 3: one more branch around today's expression.

    Codes 0-2 select ``sw`` unchanged (CasADi adds the untaken branch's exact 0), so their results
    are the bits they were before the code existed.
    """
    return sp.Matrix([sp.Piecewise((a, kind < 5 * HALF), (b, True)) for a, b in zip(sw, lam, strict=True)])
