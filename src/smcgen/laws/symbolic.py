"""SymPy building blocks the laws share: the real odd power sig(z)^e and the switching functions.

Imported by the laws' symbolic faces and by :mod:`smcgen.design` only (SymPy at import).
"""

from __future__ import annotations

import sympy as sp

__all__ = ["HALF", "sat", "spow", "switching_function"]

HALF = sp.Rational(1, 2)


def spow(z: sp.Expr, e: sp.Rational) -> sp.Expr:
    """Real odd power sig(z)^e = sign(z) |z|^e (the paper's s^(a/b))."""
    return sp.sign(z) * sp.Abs(z) ** e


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
