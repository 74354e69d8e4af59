"""SymPy building blocks the laws share: the real odd power sig(z)^e and the switching functions.

Imported by the laws' symbolic faces and by :mod:`smcgen.design` only (SymPy at import).
"""

from __future__ import annotations

import sympy as sp

__all__ = ["HALF", "spow", "switching_function"]

HALF = sp.Rational(1, 2)


def spow(z: sp.Expr, e: sp.Rational) -> sp.Expr:
    """Real odd power sig(z)^e = sign(z) |z|^e (the paper's s^(a/b))."""
    return sp.sign(z) * sp.Abs(z) ** e


def switching_function(z: sp.Expr, kind: sp.Expr, delta: sp.Expr) -> sp.Expr:
    """sgn (kind 0, the paper), sat(z/delta) (1) or tanh(z/delta) (2)."""
    return sp.Piecewise(
        (sp.sign(z), kind < HALF),
        (sp.Min(sp.Max(z / delta, -1), 1), kind < 3 * HALF),
        (sp.tanh(z / delta), True),
    )
