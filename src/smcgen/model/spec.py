"""Loading and validating a plant/controller spec (CONTRACT.md section 1).

The spec is TOML.  Expressions are translated by the whitelist parser of
:mod:`smcgen.model.expr`; nothing in a spec is ever evaluated as Python.  Numbers
are kept exact (:class:`sympy.Rational` of the decimal text) so that the
symbolic checks of the verification stage are true identities.
"""

from __future__ import annotations

import ast
import keyword
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import sympy as sp

from ..core import rules
from ..core._hashing import spec_hash
from ..core._toml import read_toml
from ..core.errors import SpecError
from ..core.rules import MAX_NAME, MAX_STEPS, PROPOSED_KEYS
from .expr import FUNCTIONS, parse_expr
from .expr import MAX_LENGTH as MAX_EXPR_LENGTH

if TYPE_CHECKING:
    from ..laws.base import LawTable, Param
    from .normal_form import NormalForm
    from .observer import Observer

__all__ = [
    "MAX_NAME",
    "MAX_STATES",
    "MAX_STEPS",
    "Controller",
    "Noise",
    "Plant",
    "Scenario",
    "Spec",
    "Tracking",
    "load_spec",
    "parse_spec",
]

_RESERVED = frozenset({"t", "pi", "ifelse", "and", "or", "not"} | set(FUNCTIONS) | set(keyword.kwlist))
MAX_STATES = 64  # n: the derivation is symbolic; larger plants are out of scope


@dataclass(frozen=True)
class Plant:
    """The plant's ODEs and names.  ``dynamics[i]`` is dx_i/dt in :attr:`symbols`."""

    states: tuple[str, ...]
    inputs: tuple[str, ...]
    disturbances: tuple[str, ...]
    parameters: dict[str, sp.Rational]
    dynamics: tuple[sp.Expr, ...]
    dynamics_text: tuple[str, ...]

    @property
    def n(self) -> int:
        return len(self.states)

    @property
    def m(self) -> int:
        return len(self.inputs)

    @property
    def x(self) -> tuple[sp.Symbol, ...]:
        return tuple(sp.Symbol(s, real=True) for s in self.states)

    @property
    def u(self) -> tuple[sp.Symbol, ...]:
        return tuple(sp.Symbol(s, real=True) for s in self.inputs)

    @property
    def w(self) -> tuple[sp.Symbol, ...]:
        return tuple(sp.Symbol(s, real=True) for s in self.disturbances)

    @property
    def theta(self) -> tuple[sp.Symbol, ...]:
        """Plant parameter symbols, in the order of the spec."""
        return tuple(sp.Symbol(s, real=True) for s in self.parameters)

    @property
    def parameter_values(self) -> dict[sp.Symbol, sp.Rational]:
        return {sp.Symbol(k, real=True): v for k, v in self.parameters.items()}


@dataclass(frozen=True)
class Controller:
    """The ``[controller]`` table; symbols follow the paper (docs/glossary.md)."""

    law: str
    F: sp.Matrix
    Q: sp.Matrix | None
    P: sp.Matrix | None
    gamma: tuple[sp.Rational, ...]
    omega: sp.Rational | None  # None: not given (law "super_twisting" needs none of these six)
    exponent: tuple[int, int] | None
    mu: sp.Rational | None
    v: sp.Rational
    epsilon: sp.Rational | None
    Gamma: sp.Rational | None
    va0: sp.Rational | None
    switch_fraction: sp.Rational
    guard: str
    v_max: sp.Rational | None
    x1_ref: tuple[sp.Rational, ...] | None
    switching: str
    boundary_layer: sp.Rational | None
    #: each law's own ``[controller.<table>]`` given (smcgen.laws), exact: numbers Rational, matrices sp.Matrix
    tables: Mapping[str, LawTable] = field(default_factory=dict)
    anti_windup: str = "none"  # CONTRACT.md 5.3

    @property
    def proposed(self) -> bool:
        """The keys of the proposed laws (13), (21)-(24), (29) are all given (they can be derived)."""
        return all(getattr(self, k) is not None for k in PROPOSED_KEYS)


@dataclass(frozen=True)
class Noise:
    """Band-limited white noise on the measured states (CONTRACT.md section 3)."""

    power: tuple[float, ...]
    sample_time: float
    seed: int


@dataclass(frozen=True)
class Tracking:
    """A scenario's reference x_r(t) (CONTRACT.md 5.2): expressions in t and the plant parameters.

    ``derivative`` is d/dt x_r (SymPy), ``residual`` the x1 equations' d/dt x1r - (A11 x1r + A12 x2r)
    as simplified, ``check`` how the reference was found consistent with them: ``"symbolic"``
    (the residual simplifies to 0: for every parameter value) or ``"numeric"`` (1e-9 relative at
    every sample time with the spec's numbers; re-checked at run time with other numbers).
    """

    expressions: tuple[sp.Expr, ...]
    text: tuple[str, ...]
    derivative: tuple[sp.Expr, ...]
    residual: tuple[sp.Expr, ...]
    check: str
    equations: tuple[str, ...] = ()  # per x1 equation: "d/dt y_r - z_r = <residual>" (for the messages)

    @property
    def zero(self) -> bool:
        """x_r = 0 identically: the run is the regulation run (CONTRACT.md 5.2), bit for bit."""
        return all(e == 0 for e in self.expressions)


@dataclass(frozen=True)
class Scenario:
    name: str
    t_final: float
    dt: float
    x0: tuple[float, ...]
    disturbance: tuple[sp.Expr, ...]
    disturbance_text: tuple[str, ...]
    noise: Noise | None
    plant_substeps: int = 1  # K: RK4 steps of dt / K per controller sample (CONTRACT.md 5.5)
    u_max: tuple[float, ...] | None = None  # actuator limits (CONTRACT.md 5.3)
    du_max: tuple[float, ...] | None = None
    reference: Tracking | None = None  # x_r(t) (CONTRACT.md 5.2)

    @property
    def steps(self) -> int:
        return round(self.t_final / self.dt)


@dataclass(frozen=True)
class Spec:
    """A validated spec.  ``raw`` is the TOML content, ``hash`` its content hash."""

    name: str
    plant: Plant
    controller: Controller
    scenarios: dict[str, Scenario]
    raw: dict[str, Any] = field(repr=False)
    hash: str = ""
    source: str | None = None
    #: CONTRACT.md 5.10: ``plant.output`` given; ``plant`` is then the z-plant, ``normal.physical`` the plant as written
    normal: NormalForm | None = field(default=None, repr=False)
    #: CONTRACT.md 5.10: ``[observer]`` given: the controller measures the outputs and differentiates them
    observer: Observer | None = field(default=None, repr=False)

    def scenario(self, name: str | None = None) -> Scenario:
        """The named scenario; default ``nominal``, else the first."""
        if name is None:
            name = "nominal" if "nominal" in self.scenarios else next(iter(self.scenarios))
        if name not in self.scenarios:
            raise SpecError(f"scenario: no scenario named {name!r}; the spec has {sorted(self.scenarios)}")
        return self.scenarios[name]


# --------------------------------------------------------------------------- readers


_kind, _count, _show, _check_keys = rules.kind, rules.count, rules.show, rules.check_keys


def _exact(value: rules.Number) -> sp.Rational:
    """A validated TOML number as an exact Rational of its decimal text."""
    return sp.Integer(value) if isinstance(value, int) else sp.Rational(repr(value))


def _exact_opt(value: rules.Number | None) -> sp.Rational | None:
    return None if value is None else _exact(value)


def _number(value: Any, where: str) -> sp.Rational:
    return _exact(rules.number(value, where))


def _nonneg_vector(value: Any, where: str, length: int) -> tuple[sp.Rational, ...]:
    return tuple(_exact(v) for v in rules.nonneg_vector(value, where, length))


def _matrix(value: list[list[rules.Number]]) -> sp.Matrix:
    return sp.Matrix([[_exact(v) for v in row] for row in value])


def _name(v: Any, where: str, *, reserved: bool = True) -> str:
    """:func:`smcgen.core.rules.name`: one rule for every name, what every backend accepts."""
    return rules.name(v, where, _RESERVED if reserved else frozenset())


def _names(value: Any, where: str, count: int | None = None) -> tuple[str, ...]:
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value) or not value:
        raise SpecError(f"{where}: expected a non-empty list of names, found {_show(value)}")
    if count is not None and len(value) != count:
        raise SpecError(f"{where}: expected {_count(count, 'name')}, found {len(value)}")
    return tuple(_name(v, where) for v in value)


# --------------------------------------------------------------------------- sections


def _plant(raw: Any) -> Plant:
    if not isinstance(raw, dict):
        raise SpecError(f"plant: expected a table, found {_kind(raw)} {_show(raw)}")
    _check_keys(
        raw,
        "plant",
        {"states", "inputs", "disturbances", "parameters", "dynamics", "scales", "units", "output"},
        {"states", "inputs", "disturbances", "dynamics"},
    )
    states, inputs = _states_and_inputs(raw)
    n, m = len(states), len(inputs)
    dist = _names(raw["disturbances"], "plant.disturbances", m)
    rules.plant_scales(raw, n)  # CONTRACT.md 5.9: validated here, read where a run's verdict is computed
    params_raw = raw.get("parameters", {})
    if not isinstance(params_raw, dict):
        raise SpecError(f"plant.parameters: expected a table of numbers, found {_kind(params_raw)} {_show(params_raw)}")
    params = {_name(k, "plant.parameters"): _number(v, f"plant.parameters.{k}") for k, v in params_raw.items()}
    seen: dict[str, str] = {}
    for where, group in (
        ("plant.states", states),
        ("plant.inputs", inputs),
        ("plant.disturbances", dist),
        ("plant.parameters", tuple(params)),
    ):
        for v in group:
            if v in seen:
                raise SpecError(
                    f"{where}: expected names used once in the plant, found {v!r}, already used in {seen[v]}"
                )
            seen[v] = where
    rules.plant_units(raw, tuple(seen))  # validated here; read from the manifest's spec where results are written
    dyn = raw["dynamics"]
    return Plant(states, inputs, dist, params, _dynamics(dyn, n, tuple(seen), params), tuple(dyn))


def _states_and_inputs(raw: dict[str, Any]) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """``plant.states`` and ``plant.inputs``: at most :data:`MAX_STATES` states, fewer inputs, and no state named
    like another column of trajectory.csv."""
    states = _names(raw["states"], "plant.states")
    n = len(states)
    if n > MAX_STATES:
        raise SpecError(f"plant.states: expected at most {MAX_STATES} states, found {n}")
    inputs = _names(raw["inputs"], "plant.inputs")
    m = len(inputs)
    if m >= n:
        raise SpecError(f"plant.inputs: expected fewer inputs than states (m < n = {n}), found {m}")
    columns = {f"{c}{i}" for c in ("u", "s", "sigma") for i in range(1, m + 1)} | {"vhat", "mode"}
    clash = [v for v in states if v in columns]
    if clash:
        raise SpecError(
            f"plant.states: expected state names that differ from the other columns of "
            f"trajectory.csv ({', '.join(sorted(columns))}), found {clash[0]!r}"
        )
    # the columns of actuator limits and of a reference (CONTRACT.md 5.2, 5.3): ucmd1..m, ref_<state>
    more = {f"ucmd{i}" for i in range(1, m + 1)} | {f"ref_{v}" for v in states}
    clash = [v for v in states if v in more]
    if clash:
        raise SpecError(
            f"plant.states: expected state names that differ from the columns of trajectory.csv with actuator "
            f"limits and a reference (ucmd1..ucmd{m}, ref_<state>), found {clash[0]!r}"
        )
    return states, inputs


def _dynamics(dyn: Any, n: int, names: tuple[str, ...], params: dict[str, Any]) -> tuple[sp.Expr, ...]:
    """``plant.dynamics``: n autonomous expressions in the plant's ``names``, finite at the parameters' values."""
    if not isinstance(dyn, list) or not all(isinstance(d, str) for d in dyn):
        raise SpecError(f"plant.dynamics: expected a list of {n} expression strings, found {_show(dyn)}")
    if len(dyn) != n:
        raise SpecError(f"plant.dynamics: expected {_count(n, 'expression')} (one per state), found {len(dyn)}")
    symbols = {name: sp.Symbol(name, real=True) for name in names}
    exprs = []
    for i, d in enumerate(dyn):
        where = f"plant.dynamics[{i}]"
        e = _parse_without(
            d,
            symbols,
            {"t": "t"},
            where,
            "expected an autonomous equation (form (1)-(2) has no t), found t in {text}; "
            "a time-varying input belongs in a scenario's disturbance",
        )
        _check_values(e, params, where, d)
        exprs.append(e)
    return tuple(exprs)


def _names_used(text: str) -> set[str]:
    """Identifiers in ``text`` (parsed, never evaluated); empty if it does not parse."""
    if len(text) > MAX_EXPR_LENGTH:
        return set()
    try:
        tree = ast.parse(text, mode="eval")
    except (SyntaxError, ValueError, RecursionError, MemoryError):
        return set()
    return {node.id for node in ast.walk(tree) if isinstance(node, ast.Name)}


def _parse_without(
    text: str, names: dict[str, sp.Symbol], forbidden: dict[str, str], where: str, reason: str
) -> sp.Expr:
    """:func:`parse_expr`; a name of ``forbidden`` (name -> what it is) is refused with ``reason``."""
    try:
        return parse_expr(text, names, where=where)
    except SpecError:
        used = sorted(_names_used(text) & set(forbidden))
        if used:
            found = f"{forbidden[used[0]]} {used[0]!r}" if forbidden[used[0]] != used[0] else used[0]
            raise SpecError(f"{where}: " + reason.format(found=found, text=_show(text))) from None
        raise


def _check_values(e: sp.Expr, params: dict[str, sp.Rational], where: str, text: str) -> None:
    """Refuse an expression that is not real and finite once the parameter values are in."""
    vals = {sp.Symbol(k, real=True): v for k, v in params.items()}
    num = e.xreplace(vals)
    if num.has(sp.I, sp.zoo, sp.nan, sp.oo, -sp.oo):
        raise SpecError(
            f"{where}: expected a real, finite expression with the values of plant.parameters, "
            f"found {_show(text)}, which becomes {_show(str(num))}"
        )
    _constants_are_doubles(num, where, text)


def _constants_are_doubles(num: sp.Basic, where: str, text: str) -> None:
    """Every constant part of ``num`` (the parameters' values in) is a finite double, as the generated code
    computes it (CasADi's own conversion): ``1e308*1e308``, ``exp(10**300)``, ``a*a`` with a = 1e300 are
    finite for SymPy but infinite in C."""
    import math

    from .to_casadi import to_casadi

    stack = [num]
    while stack:
        node = stack.pop()
        if isinstance(node, sp.Expr) and not node.free_symbols:
            value = float(to_casadi(node, {}))
            if not math.isfinite(value):
                part = sp.sstr(node)
                part = f"{part!r} is" if len(part) <= 40 and part != text else "a constant part is"
                raise SpecError(
                    f"{where}: expected constants that are finite doubles (with the values of plant.parameters), "
                    f"found {_show(text)}, where {part} {value} in double precision"
                )
            continue
        stack.extend(node.args)


def _exact_param(param: Param, value: Any) -> Any:
    """A law's table value as exact SymPy numbers (a matrix as sp.Matrix, a vector as a tuple, exponents as given)."""
    if param.kind == "exponent":
        return value
    if param.kind == "matrix":
        return _matrix(value)
    if isinstance(value, list):
        return tuple(_exact(v) for v in value)
    return _exact(value)


def _controller(raw: Any, n: int, m: int) -> Controller:
    """The ``[controller]`` table: :func:`smcgen.core.rules.controller_values`, then exact numbers."""
    from ..laws import REGISTRY

    c = rules.controller_values(raw, n, m, REGISTRY)
    owners = {law.table: law for law in REGISTRY.values() if law.table is not None}
    return Controller(
        law=c.law,
        F=_matrix(c.F),
        Q=_matrix(c.Q) if c.Q is not None else None,
        P=_matrix(c.P) if c.P is not None else None,
        gamma=tuple(_exact(v) for v in c.gamma),
        omega=_exact_opt(c.omega),
        exponent=c.exponent,
        mu=_exact_opt(c.mu),
        v=_exact(c.v),
        epsilon=_exact_opt(c.epsilon),
        Gamma=_exact_opt(c.Gamma),
        va0=_exact_opt(c.va0),
        switch_fraction=_exact(c.switch_fraction),
        guard=c.guard,
        v_max=_exact_opt(c.v_max),
        x1_ref=tuple(_exact(v) for v in c.x1_ref) if c.x1_ref is not None else None,
        switching=c.switching,
        boundary_layer=_exact_opt(c.boundary_layer),
        tables={name: table.replace(_exact_param, owners[name].params) for name, table in c.tables.items()},
        anti_windup=c.anti_windup,
    )


def _scenario(name: str, raw: Any, plant: Plant, x1_ref_given: bool, rf: Any = None) -> Scenario:
    w = f"scenario.{name}"
    _name(name, "scenario", reserved=False)
    tracking = None
    ref_exprs = None
    if isinstance(raw, dict) and "reference" in raw:
        ref_exprs = _reference_expressions(w, raw["reference"], plant)
    ref0 = None if ref_exprs is None else reference_at_zero(ref_exprs, plant, f"{w}.reference")
    nums = rules.scenario_values(name, raw, plant.n, plant.m, x1_ref_given, ref0, tuple(plant.parameters))
    dist = raw["disturbance"]
    if not isinstance(dist, list) or not all(isinstance(d, str) for d in dist):
        raise SpecError(f"{w}.disturbance: expected a list of {plant.m} expression strings, found {_show(dist)}")
    if len(dist) != plant.m:
        raise SpecError(f"{w}.disturbance: expected {_count(plant.m, 'expression')} (one per input), found {len(dist)}")
    exprs = _signals_of_t(dist, f"{w}.disturbance", plant, "w(t) is an open-loop signal")
    if ref_exprs is not None:
        tracking = _tracking(w, (ref_exprs, tuple(raw["reference"])), plant, rf, nums)
    nz = nums.noise
    noise = None if nz is None else Noise(nz.power, nz.sample_time, nz.seed)
    return Scenario(
        name,
        nums.t_final,
        nums.dt,
        nums.x0,
        tuple(exprs),
        tuple(dist),
        noise,
        nums.plant_substeps,
        nums.u_max,
        nums.du_max,
        tracking,
    )


# --------------------------------------------------------------------------- a reference (CONTRACT.md 5.2)


def _reference_expressions(w: str, ref: Any, plant: Plant) -> tuple[sp.Expr, ...]:
    """``reference = [...]``: n expressions in t and the plant parameters, real and finite with their values."""
    n = plant.n
    if not isinstance(ref, list) or not all(isinstance(d, str) for d in ref):
        raise SpecError(
            f"{w}.reference: expected a list of {n} expression strings (x_r(t), one per state), found {_show(ref)}"
        )
    if len(ref) != n:
        raise SpecError(f"{w}.reference: expected {_count(n, 'expression')} (one per state), found {len(ref)}")
    return tuple(_signals_of_t(ref, f"{w}.reference", plant, "x_r(t) is the desired state, an open-loop signal"))


def _signals_of_t(texts: list[str], key: str, plant: Plant, what: str) -> list[sp.Expr]:
    """Expressions in t and the plant parameters only (a disturbance, a reference), each real and finite."""
    names = {k: sp.Symbol(k, real=True) for k in plant.parameters}
    names["t"] = sp.Symbol("t", real=True)
    signals = {
        **{k: "the state" for k in plant.states},
        **{k: "the input" for k in plant.inputs},
        **{k: "the disturbance" for k in plant.disturbances},
    }
    out = []
    for i, d in enumerate(texts):
        where = f"{key}[{i}]"
        e = _parse_without(
            d,
            names,
            signals,
            where,
            f"expected an expression in t and the plant parameters only ({what}), found {{found}} in {{text}}",
        )
        _check_values(e, plant.parameters, where, d)
        out.append(e)
    return out


def _numeric(exprs: Any, plant: Plant) -> Any:
    """``t -> exprs`` with the parameters' values, as a CasADi function (the code generator's conversion)."""
    import casadi as ca

    from .to_casadi import to_casadi

    tsym = ca.SX.sym("t")
    memo: dict[sp.Basic, Any] = {sp.Symbol("t", real=True): tsym}
    vals = plant.parameter_values
    return ca.Function("f", [tsym], [ca.vertcat(*[to_casadi(e.xreplace(vals), memo) for e in exprs])])


def reference_at_zero(exprs: tuple[sp.Expr, ...], plant: Plant, where: str) -> tuple[float, ...]:
    """The signals' values at t = 0 with the plant's parameter values (x_r(0) of CONTRACT.md 5.2)."""
    vals = plant.parameter_values
    t = sp.Symbol("t", real=True)
    out = []
    for i, e in enumerate(exprs):
        v = e.xreplace(vals).subs(t, 0)
        if not (v.is_real and v.is_finite):
            raise SpecError(f"{where}[{i}]: expected a real, finite value at t = 0, found {_show(str(v))}")
        out.append(float(v))
    return tuple(out)


def _tracking(
    w: str, reference: tuple[tuple[sp.Expr, ...], tuple[str, ...]], plant: Plant, rf: Any, nums: Any
) -> Tracking:
    """Differentiate x_r (``reference``: its expressions and their text), refuse impulses and jumps, and check it
    against the x1 equations (CONTRACT.md 5.2), symbolically, else at every sample time of the scenario's
    ``nums`` (t_final, dt)."""
    import numpy as np

    exprs, text = reference
    t_final, dt = nums.t_final, nums.dt
    where = f"{w}.reference"
    t = sp.Symbol("t", real=True)
    r = plant.n - plant.m
    deriv = tuple(sp.diff(e, t) for e in exprs)
    for i, d in enumerate(deriv):
        if d.has(sp.DiracDelta, sp.Heaviside):
            kind = "DiracDelta" if d.has(sp.DiracDelta) else "Heaviside"
            raise SpecError(
                f"{where}[{i}]: expected a reference whose derivative has no {kind} (x_r must be continuous, "
                f"with a piecewise continuous derivative, and no sign, min or max of t), found d/dt "
                f"({_show(text[i])}) = {_show(str(d))}"
            )
        if d.has(sp.Derivative, sp.Subs):
            raise SpecError(f"{where}[{i}]: the derivative of {_show(text[i])} cannot be formed, found {_show(str(d))}")
    _continuous(where, exprs, text, plant)
    xr = sp.Matrix(exprs)
    residual = sp.Matrix(deriv[:r]) - (rf.A11 * xr[:r, :] + rf.A12 * xr[r:, :])
    residual = residual.applyfunc(sp.simplify)
    equations = tuple(_consistency_text(plant, rf, residual, i) for i in range(r))
    if all(e == 0 for e in residual):
        return Tracking(exprs, text, deriv, tuple(residual), "symbolic", equations)
    # simplification cannot decide: every sample time, with the spec's numbers
    N = round(t_final / dt)
    f = _numeric((*exprs, *deriv), plant).map(N + 1)
    T = np.arange(N + 1) * dt
    V = np.asarray(f(T.reshape(1, -1))).T
    vals = plant.parameter_values
    A11 = np.array(rf.A11.xreplace(vals), float)
    A12 = np.array(rf.A12.xreplace(vals), float)
    from ..core.numeric import reference_residual

    ok, k, i, res, _ = reference_residual(V[:, : plant.n], V[:, plant.n :], A11, A12)
    if not ok:
        raise SpecError(reference_message(where, equations[i], res, float(T[k])))
    return Tracking(exprs, text, deriv, tuple(residual), "numeric", equations)


def reference_message(where: str, equation: str, residual: float, t: float) -> str:
    """The one message of a reference that does not satisfy the x1 equations (spec and run time alike)."""
    return f"{where}: the x1 equations are not satisfied: {equation} (|residual| = {residual:.3g} at t = {t:g})"


def _consistency_text(plant: Plant, rf: Any, residual: sp.Matrix, i: int) -> str:
    """``the x1 equations are not satisfied: d/dt y_r - z_r = cos(t) - 1`` for equation i."""
    sub = {s: sp.Symbol(f"{s.name}_r", real=True) for s in plant.x}
    rhs = (rf.A11[i, :] * rf.x1 + rf.A12[i, :] * rf.x2)[0].xreplace(sub)
    text = sp.sstr(rhs)
    lhs = f"d/dt {plant.states[i]}_r - " + (f"({text})" if rhs.is_Add else text)
    res = sp.sstr(residual[i])
    return f"{lhs} = {res if len(res) <= 120 else res[:117] + '...'}"


def _continuous(where: str, exprs: tuple[sp.Expr, ...], text: tuple[str, ...], plant: Plant) -> None:
    """An ``ifelse`` of a reference must switch at constant times and join continuously there.

    SymPy differentiates a Piecewise branch by branch, so a jump would vanish from d/dt x_r
    instead of being refused as an impulse: each condition must be a comparison of t with
    a number (after the parameters' values), and x_r must take the same value on both sides.
    """
    import math

    t = sp.Symbol("t", real=True)
    vals = plant.parameter_values
    for i, e in enumerate(exprs):
        pieces = list(e.atoms(sp.Piecewise))
        if not pieces:
            continue
        times: set[float] = set()
        for pw in pieces:
            for _, cond in pw.args:
                for rel in cond.atoms(sp.core.relational.Relational):
                    diff = sp.expand((rel.lhs - rel.rhs).xreplace(vals))
                    if not diff.has(t) or not diff.is_polynomial(t) or sp.degree(diff, t) != 1:
                        raise SpecError(
                            f"{where}[{i}]: expected ifelse conditions that compare t with a number (so that the "
                            f"reference's continuity can be checked), found {_show(str(rel))} in {_show(text[i])}"
                        )
                    times.update(float(v) for v in sp.solve(diff, t))
        f = _numeric((e,), plant)
        for tc in sorted(times):
            h = 1e-9 * max(1.0, abs(tc))
            left, right = float(f(tc - h)), float(f(tc + h))
            at = float(f(tc))
            size = max(1.0, abs(left), abs(right))
            if (
                not (math.isfinite(left) and math.isfinite(right))
                or max(abs(left - right), abs(at - left)) > 1e-6 * size
            ):
                raise SpecError(
                    f"{where}[{i}]: expected a continuous reference (a jump in x_r is an impulse in its derivative), "
                    f"found {_show(text[i])} jumping from {left:.6g} to {right:.6g} at t = {tc:g}"
                )


def _input_gain_at_x0(plant: Plant, rf: Any, scenarios: dict[str, Scenario]) -> None:
    """B(x) must be nonsingular at every scenario's x0 (CONTRACT.md 5.4): rcond in the 1-norm >= 1e-12."""
    if not rf.B.free_symbols & set(plant.x):
        return
    import casadi as ca
    import numpy as np

    from ..core.numeric import RCOND_MIN, rcond_1, singular_input_gain
    from .to_casadi import to_casadi

    xs = ca.SX.sym("x", plant.n)
    memo: dict[sp.Basic, Any] = dict(zip(plant.x, ca.vertsplit(xs), strict=True))
    vals = plant.parameter_values
    B = rf.B.xreplace(vals)
    fB = ca.Function("B", [xs], [ca.vertcat(*[ca.horzcat(*[to_casadi(B[i, j], memo) for j in range(plant.m)])
                                              for i in range(plant.m)])])  # fmt: skip
    for name, sc in scenarios.items():
        Bx0 = np.array(fB(np.array(sc.x0)), float).reshape(plant.m, plant.m)
        rc = rcond_1(Bx0)
        if rc < RCOND_MIN:
            raise SpecError(singular_input_gain(name, Bx0, rc))


def parse_spec(raw: dict[str, Any], source: str | None = None) -> Spec:
    """Validate parsed TOML content and build a :class:`Spec`.

    Raises
    ------
    SpecError
        With one message naming the key, what was expected and what was found.
    """
    from .regform import regular_form

    if not isinstance(raw, dict):
        raise SpecError(f"spec: expected a table, found {_kind(raw)}")
    _check_keys(
        raw, "", {"name", "plant", "controller", "scenario", "observer"}, {"name", "plant", "controller", "scenario"}
    )
    name = raw["name"]
    _name(name, "name", reserved=False)
    plant = _plant(raw["plant"])
    normal = None
    if "output" in raw["plant"]:  # CONTRACT.md 5.10: design in the coordinates of the outputs
        from .normal_form import normal_form, refuse_reference, scenario_x0s

        refuse_reference(raw.get("scenario"))
        normal, zfields = normal_form(plant, raw["plant"]["output"], scenario_x0s(raw.get("scenario"), plant.n))
        plant = Plant(*zfields)  # the z-plant: what the design works on
    observer = None
    if "observer" in raw:  # CONTRACT.md 5.10: measured outputs, the differentiator in the controller
        from .observer import parse_observer, refuse_limits

        observer = parse_observer(raw["observer"], plant if normal is None else normal.physical, normal)
        refuse_limits(raw.get("scenario"))
    rf = regular_form(plant)
    ctrl = _controller(raw["controller"], plant.n, plant.m)
    from ..laws import REGISTRY

    for law in REGISTRY.values():  # the design rules of each law's table that need the regular form
        if law.table is not None and law.table in ctrl.tables:
            law.check_exact(ctrl.tables[law.table], rf, plant)
    scen_raw = raw["scenario"]
    if not isinstance(scen_raw, dict) or not scen_raw:
        raise SpecError(f"scenario: expected at least one [scenario.NAME] table, found {_show(scen_raw)}")
    rules.scenario_names([_name(k, "scenario", reserved=False) for k in scen_raw])
    scenarios = {k: _scenario(k, v, plant, ctrl.x1_ref is not None, rf) for k, v in scen_raw.items()}
    if normal is not None:
        from .normal_form import check_scenarios

        _input_gain_at_x0(plant, rf, check_scenarios(normal, scenarios))
    else:
        _input_gain_at_x0(plant, rf, scenarios)
    return Spec(name, plant, ctrl, scenarios, raw, spec_hash(raw), source, normal, observer)


def load_spec(path: str | Path) -> Spec:
    """Load and validate the spec at ``path`` (CONTRACT.md section 1)."""
    return parse_spec(read_toml(path), source=str(path))
