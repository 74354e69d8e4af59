"""Tests of smcgen.model.expr: whitelist translation of spec expressions to SymPy."""

from __future__ import annotations

import ast
import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pytest
import sympy
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from smcgen.core.errors import SpecError
from smcgen.model import expr as expr_module
from smcgen.model.expr import FUNCTIONS, MAX_DEPTH, MAX_LENGTH, parse_expr

a, b, c, t, u, w, x, y, z = sympy.symbols("a b c t u w x y z")
NAMES = {str(s): s for s in (a, b, c, t, u, w, x, y, z)}
WHERE = "plant.dynamics[2]"
R = sympy.Rational
PAPER_W = "ifelse(5 < t < 10, 7.5*sin(1.5*pi*t), 0.2*sin(1.5*pi*t))"


def parse(text: str) -> sympy.Expr:
    return parse_expr(text, NAMES, where=WHERE)


def refusal(text: str) -> str:
    with pytest.raises(SpecError) as info:
        parse(text)
    assert info.value.__cause__ is None and info.value.__suppress_context__
    message = str(info.value)
    assert message.startswith(f"{WHERE}: ") and "column " in message
    return message


# ---------------------------------------------------------------- allowed

ALLOWED = [
    ("a*x - b*y - z - c*x*y - x**3 + u + w", a * x - b * y - z - c * x * y - x**3 + u + w),
    ("0.2*sin(1.5*pi*t)", R(1, 5) * sympy.sin(R(3, 2) * sympy.pi * t)),
    (
        PAPER_W,
        sympy.Piecewise(
            (R(15, 2) * sympy.sin(R(3, 2) * sympy.pi * t), sympy.And(5 < t, t < 10)),
            (R(1, 5) * sympy.sin(R(3, 2) * sympy.pi * t), True),
        ),
    ),
    ("+x", x),
    ("-x", -x),
    ("x/y", x / y),
    ("x**2", x**2),
    ("2**-1", R(1, 2)),
    ("-x**2", -(x**2)),
    ("(-x)**2", x**2),
    ("x**y**2", x ** (y**2)),
    ("x - y - z", x - y - z),
    ("x / y / z", x / (y * z)),
    ("(x + y) * z", (x + y) * z),
    ("pi", sympy.pi),
    ("3", sympy.Integer(3)),
    ("1_000", sympy.Integer(1000)),
    ("0.1", R(1, 10)),
    ("1e-4", R(1, 10000)),
    ("2.5E3", sympy.Integer(2500)),
    ("1.5e-3", R(3, 2000)),
    ("1e22", sympy.Integer(10**22)),
    (".5", R(1, 2)),
    ("sin(x)", sympy.sin(x)),
    ("cos(x)", sympy.cos(x)),
    ("tan(x)", sympy.tan(x)),
    ("exp(x)", sympy.exp(x)),
    ("log(x)", sympy.log(x)),
    ("sqrt(x)", sympy.sqrt(x)),
    ("tanh(x)", sympy.tanh(x)),
    ("abs(x)", sympy.Abs(x)),
    ("sign(x)", sympy.sign(x)),
    ("min(x, y)", sympy.Min(x, y)),
    ("max(x, y, z)", sympy.Max(x, y, z)),
    ("ifelse(x < 1, x, y)", sympy.Piecewise((x, x < 1), (y, True))),
    ("ifelse(x <= 1, x, y)", sympy.Piecewise((x, x <= 1), (y, True))),
    ("ifelse(x > 1, x, y)", sympy.Piecewise((x, x > 1), (y, True))),
    ("ifelse(x >= 1, x, y)", sympy.Piecewise((x, x >= 1), (y, True))),
    ("ifelse(x == 1, x, y)", sympy.Piecewise((x, sympy.Eq(x, 1)), (y, True))),
    ("ifelse(x != 1, x, y)", sympy.Piecewise((x, sympy.Ne(x, 1)), (y, True))),
    ("ifelse(x < y <= z, 1, 0)", sympy.Piecewise((1, sympy.And(x < y, y <= z)), (0, True))),
    ("ifelse(x < 1 and y > 2, 1, 0)", sympy.Piecewise((1, sympy.And(x < 1, y > 2)), (0, True))),
    ("ifelse(x < 1 or not y > 2, 1, 0)", sympy.Piecewise((1, sympy.Or(x < 1, sympy.Not(y > 2))), (0, True))),
    ("ifelse(1 < 2, x, y)", x),
    ("ifelse(1 > 2, x, y)", y),
    (
        "ifelse(x < 1, ifelse(y < 1, 1, 2), 3)",
        sympy.Piecewise((sympy.Piecewise((1, y < 1), (2, True)), x < 1), (3, True)),
    ),
    ("(x +\n y)", x + y),
]


@pytest.mark.parametrize(("text", "expected"), ALLOWED)
def test_allowed_constructs_translate_as_built_by_hand(text: str, expected: sympy.Expr) -> None:
    result = parse(text)
    assert result == expected or sympy.simplify(result - expected) == 0


def test_every_function_is_covered() -> None:
    called = {text.split("(")[0] for text, _ in ALLOWED if "(" in text}
    assert FUNCTIONS <= called
    assert FUNCTIONS == {"sin", "cos", "tan", "exp", "log", "sqrt", "tanh", "abs", "sign", "min", "max", "ifelse"}


@pytest.mark.parametrize(
    ("text", "value"),
    [
        ("0.1", R(1, 10)),
        ("0.2", R(1, 5)),
        ("1.5", R(3, 2)),
        ("7.5", R(15, 2)),
        ("1e-4", R(1, 10000)),
        ("3.14159", R(314159, 100000)),
    ],
)
def test_floats_become_exact_decimal_rationals(text: str, value: sympy.Rational) -> None:
    result = parse(text)
    assert isinstance(result, sympy.Rational) and result == value


def test_relations_with_symbols_stay_symbolic() -> None:
    cond = parse("ifelse(x < 1, 1, 0)").args[0].cond
    assert cond == sympy.Lt(x, 1)


@pytest.mark.parametrize("tv", [0.0, 1.0, 3.3, 5.0, 5.5, 7.25, 9.99, 10.0, 12.1])
def test_paper_disturbance_numerically(tv: float) -> None:
    value = float(parse(PAPER_W).subs(t, R(repr(tv))))
    gain = 7.5 if 5 < tv < 10 else 0.2
    assert math.isclose(value, gain * math.sin(1.5 * math.pi * tv), rel_tol=1e-12, abs_tol=1e-12)


def test_paper_dynamics_numerically() -> None:
    env = {"a": 1.5, "b": -0.25, "c": 2.0, "x": 0.75, "y": -1.25, "z": 0.5, "u": 3.0, "w": -0.5}
    value = float(parse("a*x - b*y - z - c*x*y - x**3 + u + w").subs({NAMES[k]: R(repr(v)) for k, v in env.items()}))
    e = env
    want = e["a"] * e["x"] - e["b"] * e["y"] - e["z"] - e["c"] * e["x"] * e["y"] - e["x"] ** 3 + e["u"] + e["w"]
    assert math.isclose(value, want, rel_tol=1e-14)


def test_non_ascii_names_are_read_as_written() -> None:
    theta = sympy.Symbol("θ")
    assert parse_expr("2*θ", {"θ": theta}, where=WHERE) == 2 * theta


@pytest.mark.parametrize("text", ["2*\uff58", "\U0001d465 + 1", "\u2460 + x"])  # fullwidth x, italic x, circled 1
def test_look_alikes_python_would_fold_are_refused(text: str) -> None:
    """NFKC folds these into other names (x) or digits (1): never silently (issue 27, cause 8)."""
    with pytest.raises(SpecError, match="look-alike that Python reads as"):
        parse_expr(text, NAMES, where=WHERE)


# ---------------------------------------------------------------- refused

REFUSED = [
    ("os.system", "attribute access is not allowed"),
    ("x.real", "attribute access is not allowed"),
    ("x[0]", "subscripts are not allowed"),
    ("foo(x)", "unknown function 'foo'"),
    ("eval('1')", "unknown function 'eval'"),
    ("sympify('x')", "unknown function 'sympify'"),
    ("x(1)", "unknown function 'x'"),
    ("f(x)(y)", "only the functions"),
    ("(lambda: 1)()", "lambdas are not allowed"),
    ("lambda: 1", "lambdas are not allowed"),
    ("sin(x=1)", "keyword arguments are not allowed"),
    ("max(x, **y)", "**kwargs are not allowed"),
    ("max(*x)", "*args are not allowed"),
    ("[i for i in x]", "comprehensions are not allowed"),
    ("sum(i for i in x)", "unknown function 'sum'"),
    ("max(x, [i for i in y])", "comprehensions are not allowed"),
    ("{i: 1 for i in x}", "comprehensions are not allowed"),
    ("__import__", 'names starting with "_" are not allowed'),
    ("_x + 1", 'names starting with "_" are not allowed'),
    ("__builtins__", 'names starting with "_" are not allowed'),
    ("q + 1", "unknown name 'q'; known names: a, b, c, pi, t, u, w, x, y, z"),
    ("sin + 1", "sin is a function"),
    ("'a'", "strings are not allowed"),
    ("b'a'", "strings are not allowed"),
    ("f'{x}'", "strings are not allowed"),
    ("[x, y]", "containers"),
    ("(x, y)", "containers"),
    ("{x: 1}", "containers"),
    ("{x}", "containers"),
    ("x, y", "containers"),
    ("(x := 1)", "assignment expressions (:=) are not allowed"),
    ("x if y else z", "use ifelse(cond, a, b)"),
    ("x ^ 2", "use ** for powers"),
    ("x & y", "bitwise operator & is not allowed"),
    ("x | y", "bitwise operator | is not allowed"),
    ("x << 1", "bitwise operator <<"),
    ("x >> 1", "bitwise operator >>"),
    ("~x", "bitwise operator ~"),
    ("x // 2", "floor division // is not allowed"),
    ("x % 2", "modulo operator %"),
    ("x @ y", "matrix multiplication @"),
    ("sin(x, y)", "sin() takes exactly 1 argument (2 given)"),
    ("exp()", "exp() takes exactly 1 argument (0 given)"),
    ("min(x)", "min() takes at least 2 arguments (1 given)"),
    ("max()", "max() takes at least 2 arguments (0 given)"),
    ("ifelse(x < 1, 2)", "takes exactly 3 arguments (2 given)"),
    ("ifelse(x < 1, 2, 3, 4)", "takes exactly 3 arguments (4 given)"),
    ("x < 1", "only allowed as the first argument of ifelse"),
    ("x < 1 and y < 2", "only allowed as the first argument of ifelse"),
    ("not x", "only allowed as the first argument of ifelse"),
    ("x + (y < 1)", "only allowed as the first argument of ifelse"),
    ("ifelse(x, 1, 2)", "a condition (comparison, and, or, not) is required here"),
    ("ifelse(1, 1, 2)", "a condition (comparison, and, or, not) is required here"),
    ("ifelse(x < 1 and y, 1, 2)", "a condition (comparison, and, or, not) is required"),
    ("ifelse(x.y, 1, 2)", "attribute access is not allowed"),
    ("ifelse(x is y, 1, 2)", "only the comparisons < <= > >= == != are allowed"),
    ("ifelse(x in y, 1, 2)", "only the comparisons"),
    ("ifelse(x < 1, y < 1, 2)", "only allowed as the first argument of ifelse"),
    ("True", "True is not allowed"),
    ("None", "None is not allowed"),
    ("...", "Ellipsis is not allowed"),
    ("1j", "complex numbers are not allowed"),
    ("1e999", "the number is not finite"),
    ("-1e400 + x", "the number is not finite"),
    ("1/0", "not a finite real number"),
    ("log(0)", "not a finite real number"),
    ("sqrt(-1)", "not a finite real number"),
    ("x/(1 - 1)", "not a finite real number"),
    ("9**9**9", "too large to compute exactly"),
    ("10**1001", "too large"),
    ("", "the expression is empty"),
    ("  \n ", "the expression is empty"),
    ("x +", "syntax error"),
    ("sin(x", "syntax error ('(' was never closed)"),
    ("import os", "syntax error"),
    ("x = 1", "syntax error"),
    ("x; y", "syntax error"),
    ("a\0b", "syntax error"),
    ("await x", "Await is not allowed"),
]


@pytest.mark.parametrize(("text", "reason"), REFUSED)
def test_refused_constructs_name_the_reason(text: str, reason: str) -> None:
    assert reason in refusal(text)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("1 + os.system", f'{WHERE}: column 5: "os.system": attribute access is not allowed'),
        ("x ^ 2", f'{WHERE}: column 1: "x ^ 2": bitwise operator ^ is not allowed; use ** for powers'),
        ("θ + x.y", f'{WHERE}: column 5: "x.y": attribute access is not allowed'),
        ("(x +\n  y.z)", f'{WHERE}: line 2, column 3: "y.z": attribute access is not allowed'),
        ("x +* 2", f'{WHERE}: column 4: "*": syntax error (invalid syntax)'),
    ],
)
def test_message_format(text: str, message: str) -> None:
    names = {**NAMES, "θ": sympy.Symbol("θ")}
    with pytest.raises(SpecError) as info:
        parse_expr(text, names, where=WHERE)
    assert str(info.value) == message


def test_long_segments_are_shortened_in_messages() -> None:
    message = refusal("x + " + "[" + ", ".join(["x"] * 100) + "]")
    assert '..."' in message and len(message) < 200


@pytest.mark.parametrize(
    "payload",
    [
        "__import__('os').system('touch {marker}')",
        "__import__('os').system",
        "().__class__.__bases__[0].__subclasses__()",
        "open('{marker}', 'w').write('x')",
        "exec(\"open('{marker}', 'w')\")",
        "getattr(__import__('os'), 'system')('touch {marker}')",
        "(lambda: __import__('os').system('touch {marker}'))()",
        "[__import__('os').system('touch {marker}') for _ in x]",
        "ifelse(x < 1, __import__('os').system('touch {marker}'), 0)",
    ],
)
def test_payloads_run_nothing(payload: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    marker = tmp_path / "pwned_smcgen"
    calls: list[object] = []
    monkeypatch.setattr(os, "system", lambda *args: calls.append(args) or 0)
    existed = os.path.exists("/tmp/pwned_smcgen")
    for target in (str(marker), "/tmp/pwned_smcgen"):
        with pytest.raises(SpecError):
            parse(payload.format(marker=target))
    assert not marker.exists() and not calls
    assert existed or not os.path.exists("/tmp/pwned_smcgen")


def test_the_module_never_evaluates_strings() -> None:
    tree = ast.parse(Path(expr_module.__file__).read_text(encoding="utf-8"))
    called = {
        node.func.id if isinstance(node.func, ast.Name) else node.func.attr
        for node in ast.walk(tree)
        if isinstance(node, ast.Call) and isinstance(node.func, (ast.Name, ast.Attribute))
    }
    assert "parse" in called  # ast.parse is the only parser
    assert not called & {"eval", "exec", "compile", "sympify", "parse_expr", "S", "__import__"}


# ---------------------------------------------------------------- limits


@pytest.mark.parametrize(
    "text",
    [
        "(" * 10_000 + "1" + ")" * 10_000,
        "-" * 100_000 + "1",
        "x" + "+x" * 5_000,
        "sin(" * 100_000 + "x" + ")" * 100_000,
    ],
)
def test_huge_inputs_are_refused_by_length(text: str) -> None:
    assert f"longer than {MAX_LENGTH} characters" in refusal(text)


@pytest.mark.parametrize(
    "text",
    [
        "-" * (MAX_LENGTH - 1) + "1",
        "sin(" * 300 + "x" + ")" * 300,
        "x*(" * 150 + "x" + ")" * 150,  # genuine nesting; a flat x + x + ... is one level (test_spec_validation.py)
        "ifelse(" + "not " * 400 + "x < 1, 1, 0)",
        "(" * 300 + "1" + ")" * 300,
    ],
)
def test_deep_nesting_is_refused_cleanly(text: str) -> None:
    assert len(text) <= MAX_LENGTH
    message = refusal(text)
    assert "nested too deeply" in message or "too many nested parentheses" in message


def test_depth_limit_is_exact() -> None:
    assert parse("-" * (MAX_DEPTH - 1) + "x") == -x  # depth MAX_DEPTH
    assert "nested too deeply" in refusal("-" * MAX_DEPTH + "x")
    assert parse("(" * 150 + "x" + ")" * 150) == x  # parentheses add no AST depth


@pytest.mark.parametrize("error", [RecursionError, MemoryError])
def test_parser_exhaustion_becomes_spec_error(error: type[BaseException], monkeypatch: pytest.MonkeyPatch) -> None:
    def exhausted(*args: object, **kwargs: object) -> None:
        raise error()

    monkeypatch.setattr(expr_module.ast, "parse", exhausted)
    assert "nested too deeply" in refusal("x + 1")


def test_exactly_max_length_is_accepted() -> None:
    assert parse("x" + " " * (MAX_LENGTH - 1)) == x
    assert "longer than" in refusal("x" + " " * MAX_LENGTH)


@pytest.mark.parametrize("bad", ["pi", "sin", "ifelse", "max"])
def test_reserved_names_in_mapping_are_a_caller_bug(bad: str) -> None:
    with pytest.raises(ValueError, match="reserved") as info:
        parse_expr("x", {"x": x, bad: sympy.Symbol(bad)}, where=WHERE)
    assert not isinstance(info.value, SpecError)


@pytest.mark.parametrize("value", [1, 0.5, None, ["x"]])
def test_non_string_is_a_spec_error(value: object) -> None:
    with pytest.raises(SpecError, match="expected an expression string"):
        parse_expr(value, NAMES, where=WHERE)  # type: ignore[arg-type]


@settings(max_examples=300, deadline=None)
@given(st.text(alphabet="xyt0123456789.e()+-*/<=>!, _^%~[]'abc sinotmaxfl", max_size=40))
def test_arbitrary_text_gives_expr_or_spec_error(text: str) -> None:
    try:
        result = parse(text)
    except SpecError:
        return
    assert isinstance(result, sympy.Expr)


# ---------------------------------------------------------------- random trees
# Each generated node carries its text and a reference evaluation in Python
# floats that returns (value, bound on its rounding error).  Conditions and
# sign() whose outcome the rounding error could flip are rejected.

EPS = 2.0**-52
VARS = {"x": x, "y": y, "t": t}


class Reject(Exception):
    """The reference evaluation is out of range or too close to a jump."""


@dataclass(frozen=True)
class Node:
    text: str
    prec: int  # 100 atom, 90 **, 80 unary, 70 * /, 60 + -; conditions 50..20
    ev: Callable[[dict[str, float]], tuple[float, float]]


def wrap(node: Node, need: int, extra: bool = False) -> str:
    return f"({node.text})" if node.prec < need or extra else node.text


def rounded(value: float, err: float) -> tuple[float, float]:
    if not math.isfinite(value) or abs(value) > 1e8 or err > 1e-3:
        raise Reject
    return value, err + EPS * abs(value)


def literal(text: str) -> Node:
    value = float(text)
    return Node(text, 100, lambda env: (value, EPS * abs(value)))


def variable(name: str) -> Node:
    return Node(name, 100, lambda env: (env[name], 0.0))


def unary(op: str, a: Node, extra: bool) -> Node:
    sign = -1.0 if op == "-" else 1.0

    def ev(env: dict[str, float]) -> tuple[float, float]:
        va, ea = a.ev(env)
        return sign * va, ea

    return Node(op + wrap(a, 80, extra), 80, ev)


def binary(l: Node, op: str, r: Node, extra: bool) -> Node:
    prec = 60 if op in "+-" else 70

    def ev(env: dict[str, float]) -> tuple[float, float]:
        (va, ea), (vb, eb) = l.ev(env), r.ev(env)
        if op == "*":
            return rounded(va * vb, abs(va) * eb + abs(vb) * ea + ea * eb)
        return rounded(va + vb if op == "+" else va - vb, ea + eb)

    return Node(f"{wrap(l, prec, extra)} {op} {wrap(r, prec + 10)}", prec, ev)


def divide(l: Node, r: Node) -> Node:
    def ev(env: dict[str, float]) -> tuple[float, float]:
        (va, ea), (vb, eb) = l.ev(env), r.ev(env)
        d = 1.0 + vb**2
        ed = 2 * abs(vb) * eb + eb**2 + 3 * EPS * d
        q = va / d
        return rounded(q, (ea + abs(q) * ed) / (d - ed))

    return Node(f"{wrap(l, 70)} / (1 + {wrap(r, 100)}**2)", 70, ev)


def power(base: Node, n: int) -> Node:
    def ev(env: dict[str, float]) -> tuple[float, float]:
        va, ea = base.ev(env)
        value = va**n
        return rounded(value, (abs(va) + ea) ** n - abs(va) ** n + 2 * EPS * abs(value))

    return Node(f"{wrap(base, 100)}**{n}", 90, ev)


def function(name: str, a: Node) -> Node:
    def ev(env: dict[str, float]) -> tuple[float, float]:
        va, ea = a.ev(env)
        if name in ("sin", "cos", "tanh"):
            return rounded(getattr(math, name)(va), ea + 2 * EPS)
        if name == "abs":
            return abs(va), ea
        if name == "exp":
            if abs(va) > 30:
                raise Reject
            value = math.exp(va)
            return rounded(value, value * math.expm1(ea) * 1.01 + 2 * EPS * value)
        if name == "sqrt":
            value = math.sqrt(abs(va))
            spread = math.sqrt(abs(va) + ea) - math.sqrt(max(abs(va) - ea, 0.0))
            return rounded(value, spread + 2 * EPS * value)
        if name == "log":
            s, es = 1.0 + abs(va), ea + EPS * (1.0 + abs(va))
            return rounded(math.log(s), es / (s - es) + 2 * EPS * math.log(s))
        if name == "tan":
            v1, e1 = math.tanh(va), ea + 2 * EPS
            return rounded(math.tan(v1), 3.5 * e1 + 2 * EPS * abs(math.tan(v1)))
        assert name == "sign"
        if ea > 0 and abs(va) <= ea:
            raise Reject
        return float((va > 0) - (va < 0)), 0.0

    text = {"sqrt": "sqrt(abs({}))", "log": "log(1 + abs({}))", "tan": "tan(tanh({}))"}.get(name, name + "({})").format(
        a.text
    )
    return Node(text, 100, ev)


def extremum(name: str, args: list[Node]) -> Node:
    pick = min if name == "min" else max

    def ev(env: dict[str, float]) -> tuple[float, float]:
        results = [arg.ev(env) for arg in args]
        return pick(v for v, _ in results), max(e for _, e in results)

    return Node(f"{name}({', '.join(arg.text for arg in args)})", 100, ev)


COMPARE: dict[str, Callable[[float, float], bool]] = {
    "<": lambda p, q: p < q,
    "<=": lambda p, q: p <= q,
    ">": lambda p, q: p > q,
    ">=": lambda p, q: p >= q,
    "==": lambda p, q: p == q,
    "!=": lambda p, q: p != q,
}


def compare(operands: list[Node], ops: list[str]) -> Node:
    ops = (ops * len(operands))[: len(operands) - 1]

    def ev(env: dict[str, float]) -> tuple[float, float]:
        values = [operand.ev(env) for operand in operands]
        outcome = True
        for op, (vl, el), (vr, er) in zip(ops, values, values[1:], strict=False):
            if el + er > 0 and abs(vl - vr) <= el + er:
                raise Reject
            outcome = COMPARE[op](vl, vr) and outcome
        return float(outcome), 0.0

    text = wrap(operands[0], 60)
    for op, operand in zip(ops, operands[1:], strict=True):
        text += f" {op} {wrap(operand, 60)}"
    return Node(text, 50, ev)


def logic(op: str, parts: list[Node]) -> Node:
    if op == "not":
        return Node(f"not {wrap(parts[0], 40)}", 40, lambda env: (float(not parts[0].ev(env)[0]), 0.0))
    prec = 30 if op == "and" else 20
    pick = all if op == "and" else any
    return Node(
        f" {op} ".join(wrap(part, prec + 1) for part in parts),
        prec,
        lambda env: (float(pick([bool(p.ev(env)[0]) for p in parts])), 0.0),
    )


def ifelse(cond: Node, then: Node, other: Node) -> Node:
    def ev(env: dict[str, float]) -> tuple[float, float]:
        chosen = then if cond.ev(env)[0] else other
        return chosen.ev(env)

    return Node(f"ifelse({cond.text}, {then.text}, {other.text})", 100, ev)


LEAVES = st.one_of(
    st.integers(0, 9).map(lambda n: literal(str(n))),
    st.sampled_from(["0.5", "1.25", "0.1", "2.5e-1", "1e1", "3.75", "0.3"]).map(literal),
    st.sampled_from(sorted(VARS)).map(variable),
)


def conditions(exprs: st.SearchStrategy[Node]) -> st.SearchStrategy[Node]:
    base = st.builds(
        compare,
        st.lists(exprs, min_size=2, max_size=3),
        st.lists(st.sampled_from(sorted(COMPARE)), min_size=2, max_size=2),
    )
    return st.recursive(
        base,
        lambda cs: st.one_of(
            st.builds(logic, st.sampled_from(["and", "or"]), st.lists(cs, min_size=2, max_size=3)),
            st.builds(logic, st.just("not"), st.lists(cs, min_size=1, max_size=1)),
        ),
        max_leaves=3,
    )


def extend(children: st.SearchStrategy[Node]) -> st.SearchStrategy[Node]:
    return st.one_of(
        st.builds(unary, st.sampled_from("+-"), children, st.booleans()),
        st.builds(binary, children, st.sampled_from("+-*"), children, st.booleans()),
        st.builds(divide, children, children),
        st.builds(power, children, st.integers(0, 3)),
        st.builds(function, st.sampled_from(sorted(_UNARY_NAMES)), children),
        st.builds(extremum, st.sampled_from(["min", "max"]), st.lists(children, min_size=2, max_size=3)),
        st.builds(ifelse, conditions(children), children, children),
    )


_UNARY_NAMES = FUNCTIONS - {"min", "max", "ifelse"}
TREES = st.recursive(LEAVES, extend, max_leaves=12)


@pytest.mark.filterwarnings("ignore:Generating overly large repr")
@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(tree=TREES, quarters=st.tuples(*[st.integers(-8, 8)] * len(VARS)))
def test_random_trees_match_python_arithmetic(tree: Node, quarters: tuple[int, ...]) -> None:
    env = {name: q / 4 for name, q in zip(sorted(VARS), quarters, strict=True)}
    try:
        want, err = tree.ev(env)
    except Reject:
        assume(False)
    result = parse(tree.text)
    exact = result.subs({VARS[name]: R(q, 4) for name, q in zip(sorted(VARS), quarters, strict=True)})
    got = float(sympy.N(exact, 30))
    assert abs(got - want) <= 2 * err + 4 * EPS * abs(want) + 1e-300, (tree.text, got, want, err)
