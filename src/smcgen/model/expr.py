"""Safe translation of spec expressions into SymPy.

Spec files hold expressions as strings, e.g. ``"a*x - b*y - z + u + w"`` or
``"ifelse(5 < t < 10, 7.5*sin(1.5*pi*t), 0.2*sin(1.5*pi*t))"``.  They are
parsed with ``ast.parse(text, mode="eval")`` and translated by a whitelist
visitor; the text is never handed to ``eval``, ``sympify`` or ``parse_expr``.
Anything not whitelisted is refused with a :class:`~smcgen.core.errors.SpecError`
that names the spec key, the column, the offending source and the reason.
"""

from __future__ import annotations

import ast
import math
import operator
import re
import unicodedata
import warnings
from collections.abc import Callable, Mapping
from typing import NoReturn

import sympy

from smcgen.core.errors import SpecError

__all__ = ["FUNCTIONS", "MAX_DEPTH", "MAX_EXPONENT", "MAX_LENGTH", "MAX_TERMS", "expanded_terms", "parse_expr"]

MAX_LENGTH = 2000  # characters
MAX_DEPTH = 60  # nesting depth; a flat chain a + b - c + ... or a * b / c ... is one level
_MAX_POWER_BITS = 10_000  # largest exact power of two constants, in bits
_MAX_CONSTANT_BITS = 3322  # largest constant in a result (about 1000 digits)
#: largest |exponent| of a number power on anything but a rational number (``x**1000``, ``sqrt(3)**1000``),
#: here and in the result (``(x**100)**100`` is x**10000): SymPy computes ``(3*x)**n``, ``sqrt(3)**n`` exactly
MAX_EXPONENT = 1000
#: largest number of terms of an expression multiplied out (``(x + y + z + 1)**60`` has 39,711): the
#: regular form expands the equations, and the design differentiates, simplifies and converts every term
MAX_TERMS = 1000

_UNARY: dict[str, Callable[[sympy.Expr], sympy.Expr]] = {
    "sin": sympy.sin,
    "cos": sympy.cos,
    "tan": sympy.tan,
    "exp": sympy.exp,
    "log": sympy.log,
    "sqrt": sympy.sqrt,
    "tanh": sympy.tanh,
    "abs": sympy.Abs,
    "sign": sympy.sign,
}
_VARIADIC = {"min": sympy.Min, "max": sympy.Max}
FUNCTIONS: frozenset[str] = frozenset({*_UNARY, *_VARIADIC, "ifelse"})

_BINARY: dict[type, Callable[[sympy.Expr, sympy.Expr], sympy.Expr]] = {
    ast.Add: operator.add,
    ast.Sub: operator.sub,
    ast.Mult: operator.mul,
    ast.Div: operator.truediv,
    ast.Pow: operator.pow,
}
_CHAINS = {op: group for group in ({ast.Add, ast.Sub}, {ast.Mult, ast.Div}) for op in group}
_COMPARE = {
    ast.Lt: sympy.Lt,
    ast.LtE: sympy.Le,
    ast.Gt: sympy.Gt,
    ast.GtE: sympy.Ge,
    ast.Eq: sympy.Eq,
    ast.NotEq: sympy.Ne,
}
_BITWISE = {ast.BitXor: "^", ast.BitAnd: "&", ast.BitOr: "|", ast.LShift: "<<", ast.RShift: ">>", ast.Invert: "~"}
_BAD_OPS: dict[type[ast.AST], str] = {op: f"bitwise operator {sym} is not allowed" for op, sym in _BITWISE.items()}
_BAD_OPS[ast.BitXor] += "; use ** for powers"
_BAD_OPS |= {
    ast.FloorDiv: "floor division // is not allowed",
    ast.Mod: "the modulo operator % is not allowed",
    ast.MatMult: "matrix multiplication @ is not allowed",
}
_REFUSED: dict[type[ast.AST], str] = {
    kind: reason
    for kinds, reason in [
        ((ast.Attribute,), "attribute access is not allowed"),
        ((ast.Subscript, ast.Slice), "subscripts are not allowed"),
        ((ast.Lambda,), "lambdas are not allowed"),
        ((ast.ListComp, ast.SetComp, ast.DictComp, ast.GeneratorExp), "comprehensions are not allowed"),
        ((ast.List, ast.Tuple, ast.Dict, ast.Set), "containers (list, tuple, dict, set) are not allowed"),
        ((ast.NamedExpr,), "assignment expressions (:=) are not allowed"),
        ((ast.IfExp,), "'a if cond else b' is not allowed; use ifelse(cond, a, b)"),
        ((ast.JoinedStr, ast.FormattedValue), "strings are not allowed"),
        ((ast.Starred,), "*args are not allowed"),
    ]
    for kind in kinds
}
_COND_HERE = "a condition (comparison, and, or, not) is only allowed as the first argument of ifelse(cond, a, b)"
_NOT_FINITE = (sympy.S.NaN, sympy.S.ComplexInfinity, sympy.S.Infinity, sympy.S.NegativeInfinity, sympy.S.ImaginaryUnit)
_UNDERSCORE = 'names starting with "_" are not allowed'


def _quote(segment: str, limit: int = 40) -> str:
    """Return `segment` on one line, shortened to `limit` characters, in quotes."""
    flat = " ".join(segment.split())
    return '"' + (flat if len(flat) <= limit else flat[: limit - 3] + "...") + '"'


def _fail(where: str, line: int, column: int, segment: str, reason: str) -> NoReturn:
    """Raise the SpecError of one refusal, without exception chaining."""
    place = f"column {column}" if line <= 1 else f"line {line}, column {column}"
    raise SpecError(f"{where}: {place}: {_quote(segment)}: {reason}") from None


class _Translator:
    """Whitelist visitor from a parsed expression to SymPy."""

    def __init__(self, text: str, names: Mapping[str, sympy.Symbol], where: str) -> None:
        self.text, self.names, self.where = text, names, where
        self.lines = re.split(r"\r\n|\r|\n", text)

    def fail(self, node: ast.AST, reason: str) -> NoReturn:
        """Refuse `node` for `reason`; the column counts characters, not bytes."""
        line = getattr(node, "lineno", 1)
        raw = self.lines[line - 1].encode("utf-8")[: getattr(node, "col_offset", 0)]
        segment = ast.get_source_segment(self.text, node) or ""
        _fail(self.where, line, len(raw.decode("utf-8", "replace")) + 1, segment, reason)

    def build(self, node: ast.AST, func: Callable[..., sympy.Expr], *args: object) -> sympy.Expr:
        """Apply a SymPy constructor; refuse results that are not finite reals."""
        try:
            value = func(*args)
        except (TypeError, ValueError, ArithmeticError) as exc:
            self.fail(node, f"cannot be evaluated ({exc})")
        if value.has(*_NOT_FINITE):
            self.fail(node, "the value is not a finite real number (division by zero? log(0)? sqrt(-1)?)")
        return value

    def expr(self, node: ast.AST, depth: int) -> sympy.Expr:
        """Translate an arithmetic expression node at nesting `depth`."""
        self.check_depth(node, depth)
        if isinstance(node, ast.Constant):
            return self.number(node)
        if isinstance(node, ast.Name):
            return self.name(node)
        if isinstance(node, ast.UnaryOp):
            return self.unary(node, depth)
        if isinstance(node, ast.BinOp):
            return self.binary(node, depth)
        if isinstance(node, ast.Call):
            return self.call(node, depth)
        if isinstance(node, (ast.Compare, ast.BoolOp)):
            self.fail(node, _COND_HERE)
        self.fail(node, _REFUSED.get(type(node), f"{type(node).__name__} is not allowed"))

    def unary(self, node: ast.UnaryOp, depth: int) -> sympy.Expr:
        """Translate ``-a`` or ``+a``; refuse ``not`` (a condition) and ``~``."""
        if isinstance(node.op, ast.Not):
            self.fail(node, _COND_HERE)
        if isinstance(node.op, ast.Invert):
            self.fail(node, _BAD_OPS[ast.Invert])
        operand = self.expr(node.operand, depth + 1)
        return -operand if isinstance(node.op, ast.USub) else operand

    def binary(self, node: ast.BinOp, depth: int) -> sympy.Expr:
        """Translate a power (its size checked first), or a run of ``+ -`` or ``* /`` (:meth:`chain`)."""
        if type(node.op) not in _BINARY:
            self.fail(node, _BAD_OPS.get(type(node.op), "operator is not allowed"))
        if isinstance(node.op, ast.Pow):
            left, right = self.expr(node.left, depth + 1), self.expr(node.right, depth + 1)
            self.check_power(node, left, right)
            return self.build(node, _BINARY[ast.Pow], left, right)
        return self.chain(node, depth)

    def chain(self, node: ast.BinOp, depth: int) -> sympy.Expr:
        """Translate a left-nested run of ``+ -`` (or of ``* /``) iteratively, as one level.

        ``a + b - c + d`` parses as ``((a + b) - c) + d``: one BinOp per term.  A
        plant with many terms is a flat sum, not deep nesting, so the run counts
        as one level of `depth` and is walked without recursion; its operands
        (and anything parenthesised on the right) are nested one level deeper.
        """
        group = _CHAINS[type(node.op)]
        links: list[ast.BinOp] = []
        first: ast.AST = node
        while isinstance(first, ast.BinOp) and type(first.op) in group:
            links.append(first)
            first = first.left
        value = self.expr(first, depth + 1)
        for link in reversed(links):  # evaluation order: left to right
            right = self.expr(link.right, depth + 1)
            value = self.build(link, _BINARY[type(link.op)], value, right)
        return value

    def cond(self, node: ast.AST, depth: int) -> sympy.Basic:
        """Translate a condition node (comparisons, and, or, not) at nesting `depth`."""
        self.check_depth(node, depth)
        if isinstance(node, ast.Compare):
            sides = [self.expr(side, depth + 1) for side in [node.left, *node.comparators]]
            pairs = []
            for i, op in enumerate(node.ops):
                if type(op) not in _COMPARE:
                    self.fail(node, "only the comparisons < <= > >= == != are allowed")
                pairs.append(self.build(node, _COMPARE[type(op)], sides[i], sides[i + 1]))
            return pairs[0] if len(pairs) == 1 else sympy.And(*pairs)
        if isinstance(node, ast.BoolOp):
            parts = [self.cond(value, depth + 1) for value in node.values]
            return (sympy.And if isinstance(node.op, ast.And) else sympy.Or)(*parts)
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.Not):
            return sympy.Not(self.cond(node.operand, depth + 1))
        self.expr(node, depth)  # refuses with a specific reason if it can
        self.fail(node, "a condition (comparison, and, or, not) is required here")

    def number(self, node: ast.Constant) -> sympy.Expr:
        """Translate a numeric literal exactly; floats become decimal rationals."""
        value = node.value
        if isinstance(value, (str, bytes)):
            self.fail(node, "strings are not allowed")
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            kind = "complex numbers are" if isinstance(value, complex) else f"{value!r} is"
            self.fail(node, f"{kind} not allowed; only real numbers are")
        if isinstance(value, int):
            return sympy.Integer(value)
        if not math.isfinite(value):
            self.fail(node, "the number is not finite")
        return sympy.Rational(repr(value))

    def name(self, node: ast.Name) -> sympy.Expr:
        """Translate an identifier: ``pi`` or one of the known names."""
        ident = node.id
        if ident.startswith("_"):
            self.fail(node, _UNDERSCORE)
        if ident == "pi":
            return sympy.pi
        if ident in self.names:
            return self.names[ident]
        if ident in FUNCTIONS:
            self.fail(node, f"{ident} is a function; call it as {ident}(...)")
        known = ", ".join(sorted({*self.names, "pi"}))
        self.fail(node, f"unknown name {ident!r}; known names: {known}")

    def callee(self, node: ast.Call) -> str:
        """The name of the allowed function ``node`` calls with positional arguments only; refuse the rest."""
        func = node.func
        allowed = ", ".join(sorted(FUNCTIONS))
        if not isinstance(func, ast.Name):
            self.fail(func, _REFUSED.get(type(func), f"only the functions {allowed} may be called"))
        ident = func.id
        if ident.startswith("_"):
            self.fail(func, _UNDERSCORE)
        if ident not in FUNCTIONS:
            self.fail(func, f"unknown function {ident!r}; allowed functions: {allowed}")
        for keyword in node.keywords:
            self.fail(keyword, "keyword arguments are not allowed" if keyword.arg else "**kwargs are not allowed")
        for arg in node.args:
            if isinstance(arg, ast.Starred):
                self.fail(arg, "*args are not allowed")
        return ident

    def call(self, node: ast.Call, depth: int) -> sympy.Expr:
        """Translate a call of one of the allowed functions."""
        ident = self.callee(node)
        count = len(node.args)
        if ident == "ifelse":
            if count != 3:
                self.fail(node, f"ifelse(cond, a, b) takes exactly 3 arguments ({count} given)")
            condition = self.cond(node.args[0], depth + 1)
            then, other = (self.expr(arg, depth + 1) for arg in node.args[1:])
            return self.build(node, sympy.Piecewise, (then, condition), (other, True))
        if ident in _VARIADIC and count < 2:
            self.fail(node, f"{ident}() takes at least 2 arguments ({count} given)")
        if ident in _UNARY and count != 1:
            self.fail(node, f"{ident}() takes exactly 1 argument ({count} given)")
        args = [self.expr(arg, depth + 1) for arg in node.args]
        return self.build(node, _UNARY.get(ident) or _VARIADIC[ident], *args)

    def check_depth(self, node: ast.AST, depth: int) -> None:
        """Refuse `node` before recursing into it if it is nested too deeply."""
        if depth > MAX_DEPTH:
            self.fail(node, f"expression is nested too deeply (more than {MAX_DEPTH} levels)")

    def check_power(self, node: ast.AST, base: sympy.Expr, exponent: sympy.Expr) -> None:
        """Refuse, before SymPy computes it, a power too large to compute exactly.

        A rational number to a rational power (``10**300`` is fine, ``3**(10**12)`` is not); any other
        base to a number power of magnitude above :data:`MAX_EXPONENT` (SymPy multiplies out
        ``(3*x)**n`` and ``sqrt(3)**n``), and the rational numbers inside such a base, to that power.
        """
        if not exponent.is_Number:
            return
        if base.is_Rational:
            if exponent.is_Rational and max(abs(base.p), base.q) > 1:
                bits = max(abs(base.p).bit_length(), base.q.bit_length()) * abs(exponent.p)
                if bits > _MAX_POWER_BITS:
                    self.fail(node, "the constant power is too large to compute exactly")
            return
        size = abs(exponent)
        if size > MAX_EXPONENT:
            self.fail(
                node,
                f"expected an exponent of magnitude at most {MAX_EXPONENT} on an expression, "
                f"found {_quote(str(exponent))}",
            )
        bits = max((max(abs(r.p).bit_length(), r.q.bit_length()) for r in base.atoms(sympy.Rational)), default=0)
        if bits * math.ceil(size) > _MAX_POWER_BITS:
            self.fail(node, "the constant power is too large to compute exactly")


def parse_expr(text: str, names: Mapping[str, sympy.Symbol], *, where: str) -> sympy.Expr:
    """Translate `text` into a SymPy expression through a whitelist.

    Parameters
    ----------
    text : str
        The expression as written in the spec, Python syntax.
    names : Mapping[str, sympy.Symbol]
        Every allowed identifier and its symbol; must not contain ``pi`` or a
        name of :data:`FUNCTIONS`.
    where : str
        The spec key for messages, e.g. ``"plant.dynamics[2]"``.

    Returns
    -------
    sympy.Expr
        The translated expression; float literals become exact rationals.

    Raises
    ------
    SpecError
        If `text` is empty, too long, too deeply nested, not valid syntax or
        uses anything not whitelisted.
    ValueError
        If `names` contains ``pi`` or a function name (a bug of the caller).
    """
    _check_text(text, names, where)
    tree = _parse(text, where)
    normalized = {unicodedata.normalize("NFKC", key): value for key, value in names.items()}
    translator = _Translator(text, normalized, where)
    result = translator.expr(tree.body, 1)
    _check_result(translator, tree, result)
    return result


def _check_text(text: str, names: Mapping[str, sympy.Symbol], where: str) -> None:
    """Refuse, before parsing, reserved names (a bug of the caller), a text that is not a string, is empty,
    too long, or holds a look-alike character."""
    reserved = sorted(key for key in names if unicodedata.normalize("NFKC", key) in FUNCTIONS | {"pi"})
    if reserved:
        raise ValueError(f"names must not contain the reserved names {reserved}")
    if not isinstance(text, str):
        raise SpecError(
            f"{where}: expected an expression string, got {type(text).__name__} {text!r:.40}; write it in quotes"
        )
    if not text.strip():
        _fail(where, 1, 1, text, "the expression is empty")
    if len(text) > MAX_LENGTH:
        _fail(where, 1, 1, text, f"the expression is longer than {MAX_LENGTH} characters ({len(text)})")
    other = next((i for i, ch in enumerate(text) if not ch.isascii() and unicodedata.normalize("NFKC", ch) != ch), None)
    if other is not None:  # Python folds look-alikes (fullwidth x, italic x) into other names (NFKC): never silently
        ch = text[other]
        folded = unicodedata.normalize("NFKC", ch)
        _fail(where, 1, other + 1, ch, f"{ch!r} (U+{ord(ch):04X}) is a look-alike that Python reads as {folded!r}; "
              "write the name as declared")  # fmt: skip


def _parse(text: str, where: str) -> ast.Expression:
    """The syntax tree of ``text``; a syntax error refused with its place."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            tree = ast.parse(text, mode="eval")
    except SyntaxError as exc:
        source = (exc.text or text).rstrip("\r\n")
        start = (exc.offset or 0) - 1
        if not 0 <= start < len(source):  # the error is at the end of the text
            start = max(len(source) - 1, 0)
        end = exc.end_offset - 1 if exc.end_offset and exc.end_offset - 1 > start else start + 20
        _fail(where, exc.lineno or 1, start + 1, source[start:end], f"syntax error ({exc.msg})")
    except ValueError as exc:  # null bytes, on some Python versions
        _fail(where, 1, 1, text, f"invalid text ({exc})")
    except (RecursionError, MemoryError):
        _fail(where, 1, 1, text, "the expression is nested too deeply")
    return tree


def _check_result(translator: _Translator, tree: ast.Expression, result: sympy.Expr) -> None:
    """Refuse a translation with a constant too large, a too large exponent on an expression, or more terms
    multiplied out than :data:`MAX_TERMS`."""
    if any(max(abs(r.p), r.q).bit_length() > _MAX_CONSTANT_BITS for r in result.atoms(sympy.Rational)):
        translator.fail(tree.body, "a constant is too large (more than about 1000 digits)")
    for power in result.atoms(sympy.Pow):
        if power.exp.is_Number and abs(power.exp) > MAX_EXPONENT and not power.base.is_Number:
            translator.fail(
                tree.body, f"expected exponents of magnitude at most {MAX_EXPONENT}, found {_quote(str(power), 60)}"
            )
    terms = expanded_terms(result)
    if terms > MAX_TERMS:
        translator.fail(
            tree.body,
            f"expected at most {MAX_TERMS:,} terms multiplied out (the regular form expands the equations), "
            "found " + (f"about {terms:,}" if terms < 10**12 else "more than 10**12"),
        )


def expanded_terms(expr: sympy.Basic) -> int:
    """The largest number of terms ``sympy.expand`` can give ``expr`` or one of its sub-expressions
    (an upper bound, computed without expanding).

    A sum has the terms of its parts, a product their product, ``(a + b + ...)**n`` (T terms,
    integer part n of the exponent) the ``C(n + T - 1, T - 1)`` monomials of the multinomial;
    a function of an expression is one term where it is multiplied, but its argument is expanded
    too, so it counts on its own.  The count stops growing at 10**12.
    """
    cap = 10**12
    memo: dict[sympy.Basic, int] = {}

    def terms(e: sympy.Basic) -> int:
        if e in memo:
            return memo[e]
        if not e.args:
            out = 1
        elif isinstance(e, sympy.Add):
            out = min(cap, sum(terms(a) for a in e.args))
        elif isinstance(e, sympy.Mul):
            out = 1
            for a in e.args:
                out = min(cap, out * terms(a))
        elif isinstance(e, sympy.Pow):
            t = terms(e.base)
            terms(e.exp)
            n = int(abs(e.exp)) if e.exp.is_Number else 0
            out = 1 if t == 1 or n <= 1 else min(cap, math.comb(n + t - 1, t - 1))
            out = max(out, t) if n else out
        else:
            for a in e.args:
                terms(a)
            out = 1
        memo[e] = out
        return out

    return max(terms(expr), *memo.values())
