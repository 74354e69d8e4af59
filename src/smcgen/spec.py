"""Loading and validating a plant/controller spec (CONTRACT.md section 1).

The spec is TOML.  Expressions are translated by the whitelist parser of
:mod:`smcgen.expr`; nothing in a spec is ever evaluated as Python.  Numbers
are kept exact (:class:`sympy.Rational` of the decimal text) so that the
symbolic checks of the verification stage are true identities.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import sympy as sp

from ._hashing import spec_hash
from ._toml import read_toml
from .errors import SpecError
from .expr import FUNCTIONS, parse_expr

__all__ = ["Spec", "Plant", "Controller", "Reference", "Scenario", "Noise", "load_spec", "parse_spec"]

LAWS = ("fixed", "adaptive", "barrier", "reference")
GUARDS = ("readapt", "saturate")
SWITCHINGS = ("sign", "sat", "tanh")
_IDENT = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")
_RESERVED = {"t", "pi", "ifelse", "and", "or", "not"} | set(FUNCTIONS)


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
            raise SpecError(
                f"scenario: no scenario named {name!r}; the spec has {sorted(self.scenarios)}"
            )
        return self.scenarios[name]


# --------------------------------------------------------------------------- readers


def _kind(value: Any) -> str:
    return type(value).__name__


def _check_keys(table: dict[str, Any], where: str, allowed: set[str], required: set[str]) -> None:
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise SpecError(f"{where}: unknown key {unknown[0]!r}; expected one of {sorted(allowed)}")
    missing = sorted(required - set(table))
    if missing:
        raise SpecError(f"{where}.{missing[0]}: missing required key")


def _number(value: Any, where: str) -> sp.Rational:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SpecError(f"{where}: expected a number, found {_kind(value)} {value!r}")
    if isinstance(value, float) and not math.isfinite(value):
        raise SpecError(f"{where}: expected a finite number, found {value!r}")
    return sp.Integer(value) if isinstance(value, int) else sp.Rational(repr(value))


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
        raise SpecError(f"{where}: expected a list of {length} numbers, found {_kind(value)}")
    if len(value) != length:
        raise SpecError(f"{where}: expected {length} numbers, found {len(value)}")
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
        raise SpecError(f"{where}: expected {shape}, found {value!r}")
    if len(value) != rows or any(len(r) != cols for r in value):
        found = f"{len(value)} rows of lengths {[len(r) for r in value]}"
        raise SpecError(f"{where}: expected {shape}, found {found}")
    return sp.Matrix([[_number(v, f"{where}[{i}][{j}]") for j, v in enumerate(r)] for i, r in enumerate(value)])


def _names(value: Any, where: str, count: int | None = None) -> tuple[str, ...]:
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value) or not value:
        raise SpecError(f"{where}: expected a non-empty list of names, found {value!r}")
    if count is not None and len(value) != count:
        raise SpecError(f"{where}: expected {count} names, found {len(value)}")
    for v in value:
        if not _IDENT.match(v) or v in _RESERVED:
            raise SpecError(
                f"{where}: {v!r} is not a usable name (letters, digits and _, starting with a "
                f"letter; not one of {sorted(_RESERVED)})"
            )
    return tuple(value)


def _exponent(value: Any, where: str) -> tuple[int, int]:
    if (
        not isinstance(value, list)
        or len(value) != 2
        or not all(isinstance(v, int) and not isinstance(v, bool) for v in value)
    ):
        raise SpecError(f"{where}: expected two odd positive integers [a, b], found {value!r}")
    a, b = value
    if a <= 0 or b <= 0 or a % 2 == 0 or b % 2 == 0 or not (1 < a / b < 2):
        raise SpecError(f"{where}: expected odd positive integers a, b with 1 < a/b < 2, found {value!r}")
    return a, b


def _choice(value: Any, where: str, options: tuple[str, ...]) -> str:
    if value not in options:
        raise SpecError(f"{where}: expected one of {list(options)}, found {value!r}")
    return value


# --------------------------------------------------------------------------- sections


def _plant(raw: Any) -> Plant:
    if not isinstance(raw, dict):
        raise SpecError(f"plant: expected a table, found {_kind(raw)}")
    _check_keys(raw, "plant", {"states", "inputs", "disturbances", "parameters", "dynamics"},
                {"states", "inputs", "disturbances", "dynamics"})
    states = _names(raw["states"], "plant.states")
    n = len(states)
    inputs = _names(raw["inputs"], "plant.inputs")
    m = len(inputs)
    if m >= n:
        raise SpecError(f"plant.inputs: expected fewer inputs than states (m < n = {n}), found {m}")
    dist = _names(raw["disturbances"], "plant.disturbances", m)
    params_raw = raw.get("parameters", {})
    if not isinstance(params_raw, dict):
        raise SpecError(f"plant.parameters: expected a table of numbers, found {_kind(params_raw)}")
    for k in params_raw:
        if not _IDENT.match(k) or k in _RESERVED:
            raise SpecError(f"plant.parameters: {k!r} is not a usable name")
    params = {k: _number(v, f"plant.parameters.{k}") for k, v in params_raw.items()}
    seen: dict[str, str] = {}
    for where, group in (("plant.states", states), ("plant.inputs", inputs),
                         ("plant.disturbances", dist), ("plant.parameters", tuple(params))):
        for v in group:
            if v in seen:
                raise SpecError(f"{where}: name {v!r} is already used in {seen[v]}")
            seen[v] = where
    dyn = raw["dynamics"]
    if not isinstance(dyn, list) or not all(isinstance(d, str) for d in dyn):
        raise SpecError(f"plant.dynamics: expected a list of {n} expression strings, found {dyn!r}")
    if len(dyn) != n:
        raise SpecError(f"plant.dynamics: expected {n} expressions (one per state), found {len(dyn)}")
    symbols = {name: sp.Symbol(name, real=True) for name in seen}
    exprs = tuple(parse_expr(d, symbols, where=f"plant.dynamics[{i}]") for i, d in enumerate(dyn))
    return Plant(states, inputs, dist, params, exprs, tuple(dyn))


_CONTROLLER_KEYS = {
    "law", "F", "Q", "P", "gamma", "omega", "exponent", "mu", "v", "epsilon", "Gamma", "va0",
    "switch_fraction", "guard", "v_max", "x1_ref", "switching", "boundary_layer", "reference",
}


def _reference(raw: Any, n: int, m: int, ctrl: dict[str, Any]) -> Reference:
    if not isinstance(raw, dict):
        raise SpecError(f"controller.reference: expected a table, found {_kind(raw)}")
    w = "controller.reference"
    _check_keys(raw, w, {"G", "beta", "exponent", "eta", "rate", "k0"}, {"G"})
    return Reference(
        G=_matrix(raw["G"], f"{w}.G", m, n - m),
        beta=_positive(raw.get("beta", 1), f"{w}.beta"),
        exponent=_exponent(raw.get("exponent", ctrl["exponent"]), f"{w}.exponent"),
        eta=_positive(raw.get("eta", ctrl["mu"]), f"{w}.eta"),
        rate=_nonneg(raw.get("rate", ctrl["Gamma"]), f"{w}.rate"),
        k0=_nonneg(raw.get("k0", ctrl["va0"]), f"{w}.k0"),
    )


def _controller(raw: Any, n: int, m: int) -> Controller:
    if not isinstance(raw, dict):
        raise SpecError(f"controller: expected a table, found {_kind(raw)}")
    required = {"law", "F", "gamma", "omega", "exponent", "mu", "epsilon", "Gamma", "va0"}
    _check_keys(raw, "controller", _CONTROLLER_KEYS, required)
    law = _choice(raw["law"], "controller.law", LAWS)
    if ("Q" in raw) == ("P" in raw):
        raise SpecError("controller.Q: expected exactly one of Q (P is solved from (3)) or P (checked against (3))")
    r = n - m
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
    x1_ref = _vector(raw["x1_ref"], "controller.x1_ref", r) if "x1_ref" in raw else None
    if x1_ref is not None and all(v == 0 for v in x1_ref):
        raise SpecError("controller.x1_ref: expected a non-zero vector (|x1_ref| = 0 divides by zero in (6))")
    ref = None
    if "reference" in raw:
        ref = _reference(raw["reference"], n, m, raw)
    elif law == "reference":
        raise SpecError("controller.reference: missing required table (law 'reference' needs at least G)")
    return Controller(
        law=law,
        F=_matrix(raw["F"], "controller.F", m, r),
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
        x1_ref=x1_ref,
        switching=switching,
        boundary_layer=_positive(raw["boundary_layer"], "controller.boundary_layer") if "boundary_layer" in raw else None,
        reference=ref,
    )


def _is_multiple(a: float, b: float) -> bool:
    q = a / b
    return abs(q - round(q)) <= 1e-9 * max(1.0, abs(q)) and round(q) >= 1


def _scenario(name: str, raw: Any, plant: Plant, x1_ref_given: bool) -> Scenario:
    w = f"scenario.{name}"
    if not _IDENT.match(name):
        raise SpecError(f"{w}: scenario names must be letters, digits and _, starting with a letter")
    if not isinstance(raw, dict):
        raise SpecError(f"{w}: expected a table, found {_kind(raw)}")
    _check_keys(raw, w, {"t_final", "dt", "x0", "disturbance", "noise"}, {"t_final", "dt", "x0", "disturbance"})
    t_final = float(_positive(raw["t_final"], f"{w}.t_final"))
    dt = float(_positive(raw["dt"], f"{w}.dt"))
    if not _is_multiple(t_final, dt):
        raise SpecError(f"{w}.t_final: expected an integer multiple of dt = {dt}, found t_final / dt = {t_final / dt!r}")
    x0 = tuple(float(v) for v in _vector(raw["x0"], f"{w}.x0", plant.n))
    r = plant.n - plant.m
    if not x1_ref_given and all(v == 0 for v in x0[:r]):
        raise SpecError(f"{w}.x0: the x1 part is zero, so the default x1_ref = x1(0) gives |x1_ref| = 0 in (6); set controller.x1_ref")
    dist = raw["disturbance"]
    if not isinstance(dist, list) or not all(isinstance(d, str) for d in dist):
        raise SpecError(f"{w}.disturbance: expected a list of {plant.m} expression strings, found {dist!r}")
    if len(dist) != plant.m:
        raise SpecError(f"{w}.disturbance: expected {plant.m} expressions (one per input), found {len(dist)}")
    tsym = {"t": sp.Symbol("t", real=True)}
    tsym.update({k: sp.Symbol(k, real=True) for k in plant.parameters})
    exprs = tuple(parse_expr(d, tsym, where=f"{w}.disturbance[{i}]") for i, d in enumerate(dist))
    noise = None
    if "noise" in raw:
        nz = raw["noise"]
        wn = f"{w}.noise"
        if not isinstance(nz, dict):
            raise SpecError(f"{wn}: expected a table {{power, sample_time, seed}}, found {_kind(nz)}")
        _check_keys(nz, wn, {"power", "sample_time", "seed"}, {"power", "sample_time", "seed"})
        pw = nz["power"]
        power = (tuple(float(p) for p in _nonneg_vector(pw, f"{wn}.power", plant.n))
                 if isinstance(pw, list) else (float(_nonneg(pw, f"{wn}.power")),) * plant.n)
        st = float(_positive(nz["sample_time"], f"{wn}.sample_time"))
        if not _is_multiple(st, dt):
            raise SpecError(f"{wn}.sample_time: expected an integer multiple of dt = {dt}, found sample_time / dt = {st / dt!r}")
        seed = nz["seed"]
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise SpecError(f"{wn}.seed: expected a non-negative integer, found {seed!r}")
        noise = Noise(power, st, seed)
    return Scenario(name, t_final, dt, x0, exprs, tuple(dist), noise)


def parse_spec(raw: dict[str, Any], source: str | None = None) -> Spec:
    """Validate parsed TOML content and build a :class:`Spec`.

    Raises
    ------
    SpecError
        With one message naming the key, what was expected and what was found.
    """
    _check_keys(raw, "spec", {"name", "plant", "controller", "scenario"}, {"name", "plant", "controller", "scenario"})
    name = raw["name"]
    if not isinstance(name, str) or not _IDENT.match(name):
        raise SpecError(f"name: expected a name of letters, digits and _ starting with a letter, found {name!r}")
    plant = _plant(raw["plant"])
    ctrl = _controller(raw["controller"], plant.n, plant.m)
    scen_raw = raw["scenario"]
    if not isinstance(scen_raw, dict) or not scen_raw:
        raise SpecError("scenario: expected at least one [scenario.NAME] table")
    scenarios = {k: _scenario(k, v, plant, ctrl.x1_ref is not None) for k, v in scen_raw.items()}
    spec = Spec(name, plant, ctrl, scenarios, raw, spec_hash(raw), source)
    from .regular_form import regular_form  # the x1/x2 structure rules of section 2

    regular_form(spec.plant)
    return spec


def load_spec(path: str | Path) -> Spec:
    """Load and validate the spec at ``path`` (CONTRACT.md section 1)."""
    return parse_spec(read_toml(path), source=str(path))
