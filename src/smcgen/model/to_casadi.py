"""SymPy -> CasADi by a small visitor, one handler per SymPy node type.

``lambdify`` with a casadi module silently mistranslates ``sign``,
``Piecewise`` and ``math.exp``; this visitor converts exactly the node types
the design produces and names any other one loudly.  The caller owns the memo
dict, so that shared sub-expressions become shared CasADi nodes.
"""

from __future__ import annotations

from collections.abc import Callable, MutableMapping
from typing import Any

import casadi as ca
import sympy as sp

from ..core.errors import CodegenError

__all__ = ["HANDLERS", "to_casadi"]

Memo = MutableMapping[sp.Basic, Any]


def _args(e: sp.Basic, memo: Memo) -> list[Any]:
    return [to_casadi(a, memo) for a in e.args]


def _add(e: sp.Basic, memo: Memo) -> Any:
    out = None
    for a in _args(e, memo):
        out = a if out is None else out + a
    return out


def _mul(e: sp.Basic, memo: Memo) -> Any:
    out = None
    for a in _args(e, memo):
        out = a if out is None else out * a
    return out


def _pow(e: sp.Basic, memo: Memo) -> Any:
    base, ex = e.args
    b = to_casadi(base, memo)
    if ex == sp.Rational(1, 2):
        return ca.sqrt(b)
    if ex == -1:
        return 1 / b
    if ex.is_Integer:
        return _integer_pow(b, int(ex))
    if ex.is_number:
        return ca.constpow(b, float(ex))
    return ca.power(b, to_casadi(ex, memo))


def _integer_pow(b: Any, k: int) -> Any:
    """b**k for an integer k other than -1: a product for the square, else CasADi's constpow."""
    if k == 2:
        return b * b
    if k > 0:
        return ca.constpow(b, k)
    return 1 / ca.constpow(b, -k)


def _piecewise(e: sp.Basic, memo: Memo) -> Any:
    out = None
    for expr, cond in reversed(e.args):
        val = to_casadi(expr, memo)
        if cond is sp.true or cond == True:  # noqa: E712 - SymPy BooleanTrue
            out = val
        else:
            if out is None:  # no default branch: SymPy gives nan there
                out = ca.SX(float("nan")) if isinstance(val, ca.SX) else ca.DM(float("nan"))
            out = ca.if_else(to_casadi(cond, memo), val, out)
    return out


def _fold(op: Callable[[Any, Any], Any]) -> Callable[[sp.Basic, Memo], Any]:
    def handler(e: sp.Basic, memo: Memo) -> Any:
        args = _args(e, memo)
        out = args[0]
        for a in args[1:]:
            out = op(out, a)
        return out

    return handler


def _unary(fn: Callable[[Any], Any]) -> Callable[[sp.Basic, Memo], Any]:
    return lambda e, memo: fn(to_casadi(e.args[0], memo))


def _binary(fn: Callable[[Any, Any], Any]) -> Callable[[sp.Basic, Memo], Any]:
    return lambda e, memo: fn(to_casadi(e.args[0], memo), to_casadi(e.args[1], memo))


def _number(e: sp.Basic, memo: Memo) -> Any:
    return ca.DM(float(e))


HANDLERS: dict[type, Callable[[sp.Basic, Memo], Any]] = {
    sp.Add: _add,
    sp.Mul: _mul,
    sp.Pow: _pow,
    sp.Piecewise: _piecewise,
    sp.sin: _unary(ca.sin),
    sp.cos: _unary(ca.cos),
    sp.tan: _unary(ca.tan),
    sp.exp: _unary(ca.exp),
    sp.log: _unary(ca.log),
    sp.tanh: _unary(ca.tanh),
    sp.Abs: _unary(ca.fabs),
    sp.sign: _unary(ca.sign),
    sp.Min: _fold(ca.fmin),
    sp.Max: _fold(ca.fmax),
    sp.StrictLessThan: _binary(lambda a, b: a < b),
    sp.LessThan: _binary(lambda a, b: a <= b),
    sp.StrictGreaterThan: _binary(lambda a, b: a > b),
    sp.GreaterThan: _binary(lambda a, b: a >= b),
    sp.Equality: _binary(lambda a, b: a == b),
    sp.Unequality: _binary(lambda a, b: a != b),
    sp.And: _fold(ca.logic_and),
    sp.Or: _fold(ca.logic_or),
    sp.Not: _unary(ca.logic_not),
}


def to_casadi(expr: sp.Basic, memo: Memo) -> Any:
    """Convert ``expr``; ``memo`` maps every free symbol to its CasADi value.

    Raises
    ------
    CodegenError
        For a free symbol missing from ``memo`` or a node type without a handler.
    """
    hit = memo.get(expr)
    if hit is not None:
        return hit
    if expr.is_Symbol:
        raise CodegenError(f"to_casadi: symbol {expr} has no CasADi value (not an input of the function)")
    if expr is sp.true or expr is sp.false:
        out: Any = ca.DM(1.0 if expr is sp.true else 0.0)
    elif expr.is_Number or expr.is_NumberSymbol:
        if not expr.is_finite:
            raise CodegenError(f"to_casadi: non-finite constant {expr}")
        out = _number(expr, memo)
    else:
        handler = HANDLERS.get(type(expr))
        if handler is None:
            for cls, h in HANDLERS.items():
                if isinstance(expr, cls):
                    handler = h
                    break
        if handler is None:
            raise CodegenError(f"to_casadi: no CasADi conversion for SymPy node {type(expr).__name__}: {expr}")
        out = handler(expr, memo)
    memo[expr] = out
    return out
