"""Loading and validating a plant/controller spec (CONTRACT.md section 1).

The spec is TOML.  Expressions are translated by the whitelist parser of
:mod:`smcgen.expr`; nothing in a spec is ever evaluated as Python.  Numbers
are kept exact (:class:`sympy.Rational` of the decimal text) so that the
symbolic checks of the verification stage are true identities.
"""

from __future__ import annotations

import ast
import difflib
import keyword
import math
import re
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import sympy as sp

from ._hashing import spec_hash
from ._toml import read_toml
from .errors import SpecError
from .expr import FUNCTIONS, parse_expr
from .expr import MAX_LENGTH as MAX_EXPR_LENGTH

__all__ = [
    "MAX_NAME",
    "MAX_STATES",
    "MAX_STEPS",
    "Controller",
    "Noise",
    "Plant",
    "Reference",
    "Scenario",
    "Spec",
    "load_spec",
    "parse_spec",
]

LAWS = ("fixed", "adaptive", "barrier", "reference")
GUARDS = ("readapt", "saturate")
SWITCHINGS = ("sign", "sat", "tanh")
_IDENT = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")
_RESERVED = {"t", "pi", "ifelse", "and", "or", "not"} | set(FUNCTIONS) | set(keyword.kwlist)
MAX_NAME = 64  # characters in a name (the spec name is a folder and a C identifier prefix)
MAX_STATES = 64  # n: the derivation is symbolic; larger plants are out of scope
MAX_STEPS = 10_000_000  # samples per scenario: the simulator keeps every sample in memory
_SHOW = 60  # characters of a found value quoted in a message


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
class Reference:
    """Parameters of the comparison method of [1] (``[controller.reference]``)."""

    G: sp.Matrix
    beta: sp.Rational
    exponent: tuple[int, int]
    eta: sp.Rational
    rate: sp.Rational
    k0: sp.Rational


@dataclass(frozen=True)
class Controller:
    """The ``[controller]`` table; symbols follow the paper (docs/glossary.md)."""

    law: str
    F: sp.Matrix
    Q: sp.Matrix | None
    P: sp.Matrix | None
    gamma: tuple[sp.Rational, ...]
    omega: sp.Rational
    exponent: tuple[int, int]
    mu: sp.Rational
    v: sp.Rational
    epsilon: sp.Rational
    Gamma: sp.Rational
    va0: sp.Rational
    switch_fraction: sp.Rational
    guard: str
    v_max: sp.Rational | None
    x1_ref: tuple[sp.Rational, ...] | None
    switching: str
    boundary_layer: sp.Rational | None
    reference: Reference | None


@dataclass(frozen=True)
class Noise:
    """Band-limited white noise on the measured states (CONTRACT.md section 3)."""

    power: tuple[float, ...]
    sample_time: float
    seed: int


@dataclass(frozen=True)
class Scenario:
    name: str
    t_final: float
    dt: float
    x0: tuple[float, ...]
    disturbance: tuple[sp.Expr, ...]
    disturbance_text: tuple[str, ...]
    noise: Noise | None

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

    def scenario(self, name: str | None = None) -> Scenario:
        """The named scenario; default ``nominal``, else the first."""
        if name is None:
            name = "nominal" if "nominal" in self.scenarios else next(iter(self.scenarios))
        if name not in self.scenarios:
            raise SpecError(f"scenario: no scenario named {name!r}; the spec has {sorted(self.scenarios)}")
        return self.scenarios[name]


# --------------------------------------------------------------------------- readers


def _kind(value: Any) -> str:
    return {"dict": "table", "list": "list", "str": "string", "bool": "boolean", "int": "integer"}.get(
        type(value).__name__, type(value).__name__
    )


def _count(k: int, noun: str) -> str:
    return f"{k} {noun}" if k == 1 else f"{k} {noun}s"


def _show(value: Any) -> str:
    """``repr(value)`` on one line, shortened for a message."""
    text = repr(value)
    return text if len(text) <= _SHOW else text[: _SHOW - 3] + "..."


def _check_keys(table: dict[str, Any], where: str, allowed: set[str], required: set[str]) -> None:
    unknown = sorted(set(table) - allowed)
    if unknown:
        close = difflib.get_close_matches(unknown[0], sorted(allowed), n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        head = f"{where}: unknown key" if where else "unknown top-level key"
        raise SpecError(f"{head} {_show(unknown[0])}{hint}; expected one of {sorted(allowed)}")
    missing = sorted(required - set(table))
    if missing:
        also = f" (also missing: {', '.join(missing[1:])})" if len(missing) > 1 else ""
        raise SpecError(f"{where + '.' if where else ''}{missing[0]}: missing required key{also}")


def _number(value: Any, where: str) -> sp.Rational:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SpecError(f"{where}: expected a number, found {_kind(value)} {_show(value)}")
    if isinstance(value, float) and not math.isfinite(value):
        raise SpecError(f"{where}: expected a finite number, found {value!r}")
    if isinstance(value, int):
        if abs(value) > 2**1023:  # beyond a double: it could not reach the generated code
            raise SpecError(
                f"{where}: expected a finite number (a double), found an integer of {len(str(abs(value)))} digits"
            )
        return sp.Integer(value)
    return sp.Rational(repr(value))


def _positive(value: Any, where: str) -> sp.Rational:
    x = _number(value, where)
    if x <= 0:
        raise SpecError(f"{where}: expected a positive number, found {value!r}")
    return x


def _nonneg(value: Any, where: str) -> sp.Rational:
    x = _number(value, where)
    if x < 0:
        raise SpecError(f"{where}: expected a number >= 0, found {value!r}")
    return x


def _vector(value: Any, where: str, length: int) -> tuple[sp.Rational, ...]:
    if not isinstance(value, list):
        raise SpecError(f"{where}: expected a list of {length} numbers, found {_kind(value)} {_show(value)}")
    if len(value) != length:
        raise SpecError(f"{where}: expected {_count(length, 'number')}, found {len(value)}")
    return tuple(_number(v, f"{where}[{i}]") for i, v in enumerate(value))


def _nonneg_vector(value: Any, where: str, length: int) -> tuple[sp.Rational, ...]:
    vec = _vector(value, where, length)
    for i, v in enumerate(vec):
        if v < 0:
            raise SpecError(f"{where}[{i}]: expected a number >= 0, found {value[i]!r}")
    return vec


def _matrix(value: Any, where: str, rows: int, cols: int) -> sp.Matrix:
    shape = f"a {rows} x {cols} matrix (list of {rows} rows of {cols} numbers)"
    if not isinstance(value, list) or not all(isinstance(r, list) for r in value):
        raise SpecError(f"{where}: expected {shape}, found {_show(value)}")
    if len(value) != rows or any(len(r) != cols for r in value):
        found = f"{len(value)} rows of lengths {_show([len(r) for r in value])}"
        raise SpecError(f"{where}: expected {shape}, found {found}")
    return sp.Matrix([[_number(v, f"{where}[{i}][{j}]") for j, v in enumerate(r)] for i, r in enumerate(value)])


def _name(v: str, where: str, *, reserved: bool = True) -> str:
    if not _IDENT.match(v) or len(v) > MAX_NAME:
        raise SpecError(
            f"{where}: expected a name of letters, digits and _ starting with a letter "
            f"(at most {MAX_NAME} characters), found {_show(v)}"
        )
    if reserved and v in _RESERVED:
        raise SpecError(
            f"{where}: expected a name that is not reserved, found {v!r} (reserved: t, pi, "
            "and, or, not, Python keywords and the functions of expressions)"
        )
    return v


def _names(value: Any, where: str, count: int | None = None) -> tuple[str, ...]:
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value) or not value:
        raise SpecError(f"{where}: expected a non-empty list of names, found {_show(value)}")
    if count is not None and len(value) != count:
        raise SpecError(f"{where}: expected {_count(count, 'name')}, found {len(value)}")
    return tuple(_name(v, where) for v in value)


def _exponent(value: Any, where: str) -> tuple[int, int]:
    if (
        not isinstance(value, list)
        or len(value) != 2
        or not all(isinstance(v, int) and not isinstance(v, bool) for v in value)
    ):
        raise SpecError(f"{where}: expected two odd positive integers [a, b], found {_show(value)}")
    a, b = value
    if a <= 0 or b <= 0 or a % 2 == 0 or b % 2 == 0 or not (1 < a / b < 2):
        raise SpecError(f"{where}: expected odd positive integers a, b with 1 < a/b < 2, found {value!r}")
    return a, b


def _choice(value: Any, where: str, options: tuple[str, ...]) -> str:
    if not isinstance(value, str) or value not in options:
        raise SpecError(f"{where}: expected one of {list(options)}, found {_show(value)}")
    return value


# --------------------------------------------------------------------------- sections


def _plant(raw: Any) -> Plant:
    if not isinstance(raw, dict):
        raise SpecError(f"plant: expected a table, found {_kind(raw)} {_show(raw)}")
    _check_keys(
        raw,
        "plant",
        {"states", "inputs", "disturbances", "parameters", "dynamics"},
        {"states", "inputs", "disturbances", "dynamics"},
    )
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
    dist = _names(raw["disturbances"], "plant.disturbances", m)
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
    dyn = raw["dynamics"]
    if not isinstance(dyn, list) or not all(isinstance(d, str) for d in dyn):
        raise SpecError(f"plant.dynamics: expected a list of {n} expression strings, found {_show(dyn)}")
    if len(dyn) != n:
        raise SpecError(f"plant.dynamics: expected {_count(n, 'expression')} (one per state), found {len(dyn)}")
    symbols = {name: sp.Symbol(name, real=True) for name in seen}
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
    return Plant(states, inputs, dist, params, tuple(exprs), tuple(dyn))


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


_CONTROLLER_KEYS = {
    "law",
    "F",
    "Q",
    "P",
    "gamma",
    "omega",
    "exponent",
    "mu",
    "v",
    "epsilon",
    "Gamma",
    "va0",
    "switch_fraction",
    "guard",
    "v_max",
    "x1_ref",
    "switching",
    "boundary_layer",
    "reference",
}


def _reference(raw: Any, m: int, r: int, ctrl: Controller) -> Reference:
    w = "controller.reference"
    if not isinstance(raw, dict):
        raise SpecError(f"{w}: expected a table, found {_kind(raw)} {_show(raw)}")
    _check_keys(raw, w, {"G", "beta", "exponent", "eta", "rate", "k0"}, {"G"})
    return Reference(
        G=_matrix(raw["G"], f"{w}.G", m, r),
        beta=_positive(raw.get("beta", 1), f"{w}.beta"),
        exponent=_exponent(raw["exponent"], f"{w}.exponent") if "exponent" in raw else ctrl.exponent,
        eta=_positive(raw["eta"], f"{w}.eta") if "eta" in raw else ctrl.mu,
        rate=_nonneg(raw["rate"], f"{w}.rate") if "rate" in raw else ctrl.Gamma,
        k0=_nonneg(raw["k0"], f"{w}.k0") if "k0" in raw else ctrl.va0,
    )


def _x1_ref(value: Any, r: int) -> tuple[sp.Rational, ...]:
    x1_ref = _vector(value, "controller.x1_ref", r)
    if not sum(float(v) ** 2 for v in x1_ref) > 0:
        raise SpecError(
            f"controller.x1_ref: expected a vector with |x1_ref|^2 > 0 in double precision "
            f"((6) divides by it), found {_show(value)}"
        )
    return x1_ref


def _controller(raw: Any, n: int, m: int) -> Controller:
    if not isinstance(raw, dict):
        raise SpecError(f"controller: expected a table, found {_kind(raw)} {_show(raw)}")
    required = {"law", "F", "gamma", "omega", "exponent", "mu", "epsilon", "Gamma", "va0"}
    _check_keys(raw, "controller", _CONTROLLER_KEYS, required)
    law = _choice(raw["law"], "controller.law", LAWS)
    r = n - m
    F = _matrix(raw["F"], "controller.F", m, r)
    if ("Q" in raw) == ("P" in raw):
        found = "both" if "Q" in raw else "neither"
        raise SpecError(
            f"controller.Q: expected exactly one of Q (P is solved from (3)) or P (checked against (3)), found {found}"
        )
    Q = _matrix(raw["Q"], "controller.Q", r, r) if "Q" in raw else None
    P = _matrix(raw["P"], "controller.P", r, r) if "P" in raw else None
    if law == "fixed" and "v" not in raw:
        raise SpecError("controller.v: missing required key (law 'fixed' needs the known bound v)")
    guard = _choice(raw.get("guard", "readapt"), "controller.guard", GUARDS)
    if guard == "saturate" and "v_max" not in raw:
        raise SpecError("controller.v_max: missing required key (guard 'saturate' needs v_max)")
    switching = _choice(raw.get("switching", "sign"), "controller.switching", SWITCHINGS)
    if switching != "sign" and "boundary_layer" not in raw:
        raise SpecError(f"controller.boundary_layer: missing required key (switching {switching!r} needs it)")
    sf = _nonneg(raw.get("switch_fraction", 1), "controller.switch_fraction")
    if sf > 1:
        raise SpecError(f"controller.switch_fraction: expected a number in [0, 1], found {raw['switch_fraction']!r}")
    ctrl = Controller(
        law=law,
        F=F,
        Q=Q,
        P=P,
        gamma=_nonneg_vector(raw["gamma"], "controller.gamma", m),
        omega=_positive(raw["omega"], "controller.omega"),
        exponent=_exponent(raw["exponent"], "controller.exponent"),
        mu=_positive(raw["mu"], "controller.mu"),
        v=_nonneg(raw.get("v", 0), "controller.v"),
        epsilon=_positive(raw["epsilon"], "controller.epsilon"),
        Gamma=_nonneg(raw["Gamma"], "controller.Gamma"),
        va0=_nonneg(raw["va0"], "controller.va0"),
        switch_fraction=sf,
        guard=guard,
        v_max=_positive(raw["v_max"], "controller.v_max") if "v_max" in raw else None,
        x1_ref=_x1_ref(raw["x1_ref"], r) if "x1_ref" in raw else None,
        switching=switching,
        boundary_layer=(
            _positive(raw["boundary_layer"], "controller.boundary_layer") if "boundary_layer" in raw else None
        ),
        reference=None,
    )
    if "reference" in raw:
        return replace(ctrl, reference=_reference(raw["reference"], m, r, ctrl))
    if law == "reference":
        raise SpecError("controller.reference: missing required table (law 'reference' needs at least G)")
    return ctrl


def _is_multiple(a: float, b: float) -> bool:
    q = a / b
    return abs(q - round(q)) <= 1e-9 * max(1.0, abs(q)) and round(q) >= 1


def _scenario(name: str, raw: Any, plant: Plant, x1_ref_given: bool) -> Scenario:
    w = f"scenario.{name}"
    _name(name, "scenario", reserved=False)
    if not isinstance(raw, dict):
        raise SpecError(f"{w}: expected a table, found {_kind(raw)} {_show(raw)}")
    _check_keys(raw, w, {"t_final", "dt", "x0", "disturbance", "noise"}, {"t_final", "dt", "x0", "disturbance"})
    t_final = float(_positive(raw["t_final"], f"{w}.t_final"))
    dt = float(_positive(raw["dt"], f"{w}.dt"))
    if not _is_multiple(t_final, dt):
        raise SpecError(
            f"{w}.t_final: expected an integer multiple of dt = {dt}, found t_final / dt = {t_final / dt!r}"
        )
    steps = round(t_final / dt)
    if steps > MAX_STEPS:
        raise SpecError(
            f"{w}.t_final: expected at most {MAX_STEPS:,} samples t_final / dt (the simulator keeps "
            f"every sample in memory), found {steps:,}; use a larger dt or a shorter t_final"
        )
    x0 = tuple(float(v) for v in _vector(raw["x0"], f"{w}.x0", plant.n))
    r = plant.n - plant.m
    if not x1_ref_given and not sum(v * v for v in x0[:r]) > 0:
        raise SpecError(
            f"{w}.x0: expected a non-zero x1 part, found {list(x0[:r])}: the default x1_ref = x1(0) "
            "gives |x1_ref| = 0 in (6); set controller.x1_ref"
        )
    dist = raw["disturbance"]
    if not isinstance(dist, list) or not all(isinstance(d, str) for d in dist):
        raise SpecError(f"{w}.disturbance: expected a list of {plant.m} expression strings, found {_show(dist)}")
    if len(dist) != plant.m:
        raise SpecError(f"{w}.disturbance: expected {_count(plant.m, 'expression')} (one per input), found {len(dist)}")
    names = {k: sp.Symbol(k, real=True) for k in plant.parameters}
    names["t"] = sp.Symbol("t", real=True)
    signals = {
        **{k: "the state" for k in plant.states},
        **{k: "the input" for k in plant.inputs},
        **{k: "the disturbance" for k in plant.disturbances},
    }
    exprs = []
    for i, d in enumerate(dist):
        where = f"{w}.disturbance[{i}]"
        e = _parse_without(
            d,
            names,
            signals,
            where,
            "expected an expression in t and the plant parameters only "
            "(w(t) is an open-loop signal), found {found} in {text}",
        )
        _check_values(e, plant.parameters, where, d)
        exprs.append(e)
    noise = None
    if "noise" in raw:
        nz = raw["noise"]
        wn = f"{w}.noise"
        if not isinstance(nz, dict):
            raise SpecError(f"{wn}: expected a table {{power, sample_time, seed}}, found {_kind(nz)} {_show(nz)}")
        _check_keys(nz, wn, {"power", "sample_time", "seed"}, {"power", "sample_time", "seed"})
        pw = nz["power"]
        power = (
            tuple(float(p) for p in _nonneg_vector(pw, f"{wn}.power", plant.n))
            if isinstance(pw, list)
            else (float(_nonneg(pw, f"{wn}.power")),) * plant.n
        )
        st = float(_positive(nz["sample_time"], f"{wn}.sample_time"))
        if not _is_multiple(st, dt):
            raise SpecError(
                f"{wn}.sample_time: expected an integer multiple of dt = {dt}, found sample_time / dt = {st / dt!r}"
            )
        seed = nz["seed"]
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise SpecError(f"{wn}.seed: expected a non-negative integer, found {_show(seed)}")
        noise = Noise(power, st, seed)
    return Scenario(name, t_final, dt, x0, tuple(exprs), tuple(dist), noise)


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
    _check_keys(raw, "", {"name", "plant", "controller", "scenario"}, {"name", "plant", "controller", "scenario"})
    name = raw["name"]
    if not isinstance(name, str):
        raise SpecError(
            f"name: expected a name of letters, digits and _ starting with a letter, found {_kind(name)} {_show(name)}"
        )
    _name(name, "name", reserved=False)
    plant = _plant(raw["plant"])
    rf = regular_form(plant)
    ctrl = _controller(raw["controller"], plant.n, plant.m)
    if ctrl.reference is not None:
        GA12 = (ctrl.reference.G * rf.A12).xreplace(plant.parameter_values)
        if GA12.det() == 0:
            raise SpecError(
                f"controller.reference.G: expected G A12 nonsingular (the method of [1] divides by "
                f"G A12 B), found G A12 = {_show(GA12.tolist())}"
            )
    scen_raw = raw["scenario"]
    if not isinstance(scen_raw, dict) or not scen_raw:
        raise SpecError(f"scenario: expected at least one [scenario.NAME] table, found {_show(scen_raw)}")
    scenarios = {k: _scenario(k, v, plant, ctrl.x1_ref is not None) for k, v in scen_raw.items()}
    return Spec(name, plant, ctrl, scenarios, raw, spec_hash(raw), source)


def load_spec(path: str | Path) -> Spec:
    """Load and validate the spec at ``path`` (CONTRACT.md section 1)."""
    return parse_spec(read_toml(path), source=str(path))
