"""The spec's validation rules on plain Python values (CONTRACT.md sections 1 and 5).

One implementation of every rule about a *number* of the spec, used twice:

* by :mod:`smcgen.model.spec` when a spec is loaded (SymPy; the values then become exact
  Rationals), and
* by :mod:`smcgen.runtime.gate` when numbers are given at run time (``overrides=``, ``--set``,
  sweeps, ``tune``), on the runtime path that never imports SymPy.

So an override is refused with exactly the message a spec with that value gets
(:class:`~smcgen.core.errors.SpecError`, exit 2, naming the key).  Functions here take the
TOML value (``int``, ``float``, ``str``, ``list``, ``dict``) and return it validated, as
plain Python numbers: no SymPy, no NumPy.

Rules that need the symbolic plant (an expression that is not finite with the parameter
values, the regular form, a reference's consistency) stay in :mod:`smcgen.model.spec`; the
runtime path runs their numeric counterparts (docs/gate.md).
"""

from __future__ import annotations

import difflib
import math
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

from .errors import SpecError


class LawRules(Protocol):
    """What the spec's rules ask of a law (:class:`smcgen.laws.base.Law` has it): its table and required keys.

    A protocol, so that the rules never import the laws (which build on the rules: no circle, not even
    for annotations).
    """

    @property
    def name(self) -> str: ...

    @property
    def table(self) -> str | None: ...

    @property
    def needs(self) -> str: ...

    @property
    def requires(self) -> tuple[str, ...]: ...

    @property
    def requires_why(self) -> Mapping[str, str]: ...

    def parse_table(self, raw: Any, controller: Mapping[str, Any], m: int, r: int) -> Mapping[str, Any]: ...


__all__ = [
    "ANTI_WINDUP",
    "GUARDS",
    "MAX_EXPONENT",
    "MAX_NAME",
    "MAX_STEPS",
    "MAX_T_FINAL",
    "PROPOSED_KEYS",
    "SWITCHINGS",
    "ControllerValues",
    "NoiseValues",
    "ScenarioValues",
    "SettleValues",
    "check_keys",
    "controller_values",
    "name",
    "number",
    "plant_scales",
    "plant_substeps",
    "plant_units",
    "scenario_values",
]

GUARDS = ("readapt", "saturate")
#: controller.anti_windup (CONTRACT.md 5.3): what the integrators do while the actuator limits the input
ANTI_WINDUP = ("none", "freeze")
SWITCHINGS = ("sign", "sat", "tanh", "implicit")  # implicit: CONTRACT.md 5.11, no boundary layer
MAX_STEPS = 10_000_000  # samples per scenario: the simulator keeps every sample in memory
#: t_final at most 1e9 s (31.7 years): the time t of the disturbance and reference expressions is a
#: double (sin(1.5 pi t) has no correct digit at t = 1e16) and the verification integrates over [0, t_final]
MAX_T_FINAL = 1e9
#: the integers a, b of an exponent [a, b] (the terminal manifold's a/b): SymPy simplifies with them exactly
MAX_EXPONENT = 1000
#: characters in a name (the spec name is a folder and a C identifier prefix)
MAX_NAME = 64
#: CasADi refuses these as Function names (casadi::Function::check_name)
CASADI_KEYWORDS = ("null", "jac", "hess")
#: file names Windows reserves (with any extension): a spec or scenario name becomes a folder or file name
DEVICE_NAMES = frozenset(
    {"con", "prn", "aux", "nul", *(f"com{i}" for i in range(1, 10)), *(f"lpt{i}" for i in range(1, 10))}
)
#: scenarios in one spec: each is a generated function (2 000 of them took over 600 s to derive)
MAX_SCENARIOS = 64
#: what CasADi's code generator appends to a Function name for its C symbols: a scenario name must not be
#: another's with one of these appended (``<spec>_w_<scenario>`` is a Function of each scenario)
CASADI_SUFFIXES = (
    "SZ_ARG", "SZ_IW", "SZ_RES", "SZ_W", "alloc_mem", "checkout", "decref", "default_in", "free_mem",
    "incref", "init_mem", "n_in", "n_out", "name_in", "name_out", "release", "sparsity_in", "sparsity_out",
    "work", "work_bytes",
)  # fmt: skip
#: letters and digits, single underscores between them, a letter first: a CasADi Function name (no ``__``),
#: also once a suffix ``_rhs`` follows (no trailing ``_``), a C identifier, a file name, a CSV column
_NAME = re.compile(r"[A-Za-z][A-Za-z0-9]*(?:_[A-Za-z0-9]+)*")
#: keys the proposed laws (13), (21)-(24), (29) read; law "reference" takes its defaults from them
PROPOSED_KEYS = ("omega", "exponent", "mu", "epsilon", "Gamma", "va0")
#: the top-level [controller] keys; each law's own [controller.<table>] comes from the registry (smcgen.laws)
CONTROLLER_KEYS = {
    "law", "F", "Q", "P", "gamma", "omega", "exponent", "mu", "v", "epsilon", "Gamma", "va0",
    "switch_fraction", "guard", "v_max", "x1_ref", "switching", "boundary_layer", "anti_windup",
}  # fmt: skip
SCENARIO_KEYS = {"t_final", "dt", "x0", "disturbance", "noise", "plant_substeps", "u_max", "du_max", "reference",
                 "true_plant", "delay", "actuator_tau", "settle"}  # fmt: skip
#: CONTRACT.md 5.8: whole samples of input delay at most (the delay line is part of the compiled step's state)
MAX_DELAY = 1000
#: CONTRACT.md 5.9: the keys of [scenario.X.settle]
SETTLE_KEYS = {"band", "fraction", "window"}
#: relative tolerance of the numeric check of a reference against the x1 equations (CONTRACT.md 5.2)
REFERENCE_TOL = 1e-9
#: plant RK4 steps per scenario, t_final / dt * plant_substeps: the disturbance is tabulated at every stage time
MAX_PLANT_STEPS = MAX_STEPS
_SHOW = 60  # characters of a found value quoted in a message

Number = int | float


# --------------------------------------------------------------------------- messages


def kind(value: Any) -> str:
    """The TOML word for the type of ``value``."""
    return {"dict": "table", "list": "list", "str": "string", "bool": "boolean", "int": "integer"}.get(
        type(value).__name__, type(value).__name__
    )


def count(k: int, noun: str) -> str:
    return f"{k} {noun}" if k == 1 else f"{k} {noun}s"


def show(value: Any) -> str:
    """``repr(value)`` on one line, shortened for a message."""
    text = repr(value)
    return text if len(text) <= _SHOW else text[: _SHOW - 3] + "..."


def check_keys(table: dict[str, Any], where: str, allowed: set[str], required: set[str]) -> None:
    """Unknown keys (with a close match suggested) and missing required keys."""
    unknown = sorted(set(table) - allowed)
    if unknown:
        close = difflib.get_close_matches(unknown[0], sorted(allowed), n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        head = f"{where}: unknown key" if where else "unknown top-level key"
        raise SpecError(f"{head} {show(unknown[0])}{hint}; expected one of {sorted(allowed)}")
    missing = sorted(required - set(table))
    if missing:
        also = f" (also missing: {', '.join(missing[1:])})" if len(missing) > 1 else ""
        raise SpecError(f"{where + '.' if where else ''}{missing[0]}: missing required key{also}")


# --------------------------------------------------------------------------- names


def name(value: Any, where: str, reserved: frozenset[str] | set[str] = frozenset()) -> str:
    """A name every backend accepts (CONTRACT.md section 1; docs/spec.md, Limits).

    Names become CasADi Function names with a prefix and a suffix (``<name>_rhs``,
    ``<name>_controller_barrier_track``, ``<name>_w_<scenario>``), C identifiers and macros of the
    generated and exported code (``<NAME>_ADAPTIVE_P_plant_<parameter>``), folder and file names and
    CSV columns.  So: letters and digits with single underscores between them, a letter first, at
    most :data:`MAX_NAME` characters, not one of CasADi's keywords ``null``, ``jac``, ``hess``.  The
    whole text must match (a trailing newline is not let through); ``reserved`` are refused too.
    """
    if not isinstance(value, str):
        raise SpecError(f"{where}: expected a name (a string), found {kind(value)} {show(value)}")
    if _NAME.fullmatch(value) is None or len(value) > MAX_NAME:
        raise SpecError(
            f"{where}: expected a name of letters and digits with single underscores between them, starting "
            f"with a letter (at most {MAX_NAME} characters; it becomes a CasADi function name, a C identifier "
            f"and a file name), found {show(value)}"
        )
    if value in CASADI_KEYWORDS:
        raise SpecError(f"{where}: expected a name that is not a CasADi keyword (null, jac, hess), found {value!r}")
    if value.lower() in DEVICE_NAMES:
        raise SpecError(
            f"{where}: expected a name that is not a reserved device name on Windows (con, prn, aux, nul, com1-9, "
            f"lpt1-9: it becomes a folder or file name), found {value!r}"
        )
    if value in reserved:
        raise SpecError(
            f"{where}: expected a name that is not reserved, found {value!r} (reserved: t, pi, "
            "and, or, not, Python keywords and the functions of expressions)"
        )
    return value


def scenario_names(names: Sequence[str]) -> None:
    """Scenario names that stay distinct as file names and as C symbols (see :data:`CASADI_SUFFIXES`),
    at most :data:`MAX_SCENARIOS` of them (each is a generated disturbance function: issue 27)."""
    if len(names) > MAX_SCENARIOS:
        raise SpecError(
            f"scenario: expected at most {MAX_SCENARIOS} scenarios (each is generated code), found {len(names)}; "
            "vary numbers with --set or smcgen sweep instead"
        )
    folded: dict[str, str] = {}
    for s in names:
        if s.lower() in folded:
            raise SpecError(
                f"scenario.{s}: expected scenario names that differ in more than letter case (they are folder "
                f"names, and some file systems ignore case), found {s!r} and {folded[s.lower()]!r}"
            )
        folded[s.lower()] = s
    given = set(names)
    for s in names:
        for suffix in CASADI_SUFFIXES:
            stem = s[: -len(suffix) - 1]
            if s.endswith("_" + suffix) and stem in given:
                raise SpecError(
                    f"scenario.{s}: expected a scenario name that is not another's with _{suffix} appended (the "
                    f"generated C would define <name>_w_{stem}_{suffix} twice), found {s!r} and {stem!r}"
                )


# --------------------------------------------------------------------------- numbers


def number(value: Any, where: str) -> Number:
    """A finite number that a double can hold."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SpecError(f"{where}: expected a number, found {kind(value)} {show(value)}")
    if isinstance(value, float) and not math.isfinite(value):
        raise SpecError(f"{where}: expected a finite number, found {value!r}")
    if isinstance(value, int) and abs(value) > 2**1023:  # beyond a double: it could not reach the generated code
        raise SpecError(
            f"{where}: expected a finite number (a double), found an integer of {len(str(abs(value)))} digits"
        )
    return value


def positive(value: Any, where: str) -> Number:
    x = number(value, where)
    if x <= 0:
        raise SpecError(f"{where}: expected a positive number, found {value!r}")
    return x


def nonneg(value: Any, where: str) -> Number:
    x = number(value, where)
    if x < 0:
        raise SpecError(f"{where}: expected a number >= 0, found {value!r}")
    return x


#: the ``[controller]`` numbers whose rule reads that key's value alone: no other rule of
#: :func:`controller_values` reads their values (only whether they are given), so where an override changes only
#: these keys the gate re-runs just their rules on the spec's validated table (in this order: the order in which
#: :func:`controller_values` checks them, so the first message is the same); a law table's default may read them
#: (the gate then validates the whole table)
SCALAR_RULES: dict[str, Callable[[Any, str], Number]] = {
    "omega": positive,
    "mu": positive,
    "epsilon": positive,
    "Gamma": nonneg,
    "va0": nonneg,
}


def vector(value: Any, where: str, length: int) -> list[Number]:
    if not isinstance(value, list):
        raise SpecError(f"{where}: expected a list of {length} numbers, found {kind(value)} {show(value)}")
    if len(value) != length:
        raise SpecError(f"{where}: expected {count(length, 'number')}, found {len(value)}")
    return [number(v, f"{where}[{i}]") for i, v in enumerate(value)]


def nonneg_vector(value: Any, where: str, length: int) -> list[Number]:
    vec = vector(value, where, length)
    for i, v in enumerate(vec):
        if v < 0:
            raise SpecError(f"{where}[{i}]: expected a number >= 0, found {value[i]!r}")
    return vec


def positive_vector(value: Any, where: str, length: int) -> list[Number]:
    vec = vector(value, where, length)
    for i, v in enumerate(vec):
        if v <= 0:
            raise SpecError(f"{where}[{i}]: expected a positive number, found {value[i]!r}")
    return vec


def matrix(value: Any, where: str, rows: int, cols: int) -> list[list[Number]]:
    shape = f"a {rows} x {cols} matrix (list of {rows} rows of {cols} numbers)"
    if not isinstance(value, list) or not all(isinstance(r, list) for r in value):
        raise SpecError(f"{where}: expected {shape}, found {show(value)}")
    if len(value) != rows or any(len(r) != cols for r in value):
        found = f"{len(value)} rows of lengths {show([len(r) for r in value])}"
        raise SpecError(f"{where}: expected {shape}, found {found}")
    return [[number(v, f"{where}[{i}][{j}]") for j, v in enumerate(r)] for i, r in enumerate(value)]


def exponent(value: Any, where: str) -> tuple[int, int]:
    if (
        not isinstance(value, list)
        or len(value) != 2
        or not all(isinstance(v, int) and not isinstance(v, bool) for v in value)
    ):
        raise SpecError(f"{where}: expected two odd positive integers [a, b], found {show(value)}")
    a, b = value
    if a > MAX_EXPONENT or b > MAX_EXPONENT:
        raise SpecError(
            f"{where}: expected odd positive integers a, b of at most {MAX_EXPONENT} (the design simplifies "
            f"with a/b exactly), found {show(value)}"
        )
    if a <= 0 or b <= 0 or a % 2 == 0 or b % 2 == 0 or not (1 < a / b < 2):
        raise SpecError(f"{where}: expected odd positive integers a, b with 1 < a/b < 2, found {value!r}")
    return a, b


def choice(value: Any, where: str, options: Sequence[str]) -> str:
    if not isinstance(value, str) or value not in options:
        raise SpecError(f"{where}: expected one of {list(options)}, found {show(value)}")
    return value


def is_multiple(a: float, b: float) -> bool:
    """``a / b`` is a positive integer (to 1e-9 relative)."""
    q = a / b
    return abs(q - round(q)) <= 1e-9 * max(1.0, abs(q)) and round(q) >= 1


def x1_ref(value: Any, r: int) -> list[Number]:
    ref = vector(value, "controller.x1_ref", r)
    if not sum(float(v) ** 2 for v in ref) > 0:
        raise SpecError(
            "controller.x1_ref: expected a vector with |x1_ref|^2 > 0 in double precision "
            f"((6) divides by it), found {show(value)}"
        )
    return ref


# --------------------------------------------------------------------------- the controller table


@dataclass(frozen=True)
class ControllerValues:
    """The ``[controller]`` table, validated, as plain Python numbers (``None``: not given)."""

    law: str
    F: list[list[Number]]
    Q: list[list[Number]] | None
    P: list[list[Number]] | None
    gamma: list[Number]
    omega: Number | None
    exponent: tuple[int, int] | None
    mu: Number | None
    v: Number
    epsilon: Number | None
    Gamma: Number | None
    va0: Number | None
    switch_fraction: Number
    guard: str
    v_max: Number | None
    x1_ref: list[Number] | None
    switching: str
    boundary_layer: Number | None
    #: the laws' own ``[controller.<table>]`` tables given, validated by each law's parameters (smcgen.laws)
    tables: Mapping[str, Any] = field(default_factory=dict)  # smcgen.laws.base.LawTable by table name
    anti_windup: str = "none"  # CONTRACT.md 5.3: "freeze" holds the integrators while the input is limited

    @property
    def proposed(self) -> bool:
        """The keys of the proposed laws (13), (21)-(24), (29) are all given."""
        return all(getattr(self, k) is not None for k in PROPOSED_KEYS)


def controller_values(raw: Any, n: int, m: int, laws: Mapping[str, LawRules]) -> ControllerValues:
    """Validate the ``[controller]`` table of a plant with n states and m inputs.

    ``laws`` is the registry (:data:`smcgen.laws.REGISTRY`): the law names the spec may choose, the
    ``[controller.<table>]`` tables they own and the rules of those tables' keys.
    """
    if not isinstance(raw, dict):
        raise SpecError(f"controller: expected a table, found {kind(raw)} {show(raw)}")
    tables = {law.table: law for law in laws.values() if law.table is not None}
    allowed = CONTROLLER_KEYS | set(tables)
    check_keys(raw, "controller", allowed, {"law", "F", "gamma"})
    law = laws[choice(raw["law"], "controller.law", list(laws))]
    check_keys(raw, "controller", allowed, {"law", "F", "gamma", *law.requires})
    if law.table is not None and law.table not in raw:
        raise SpecError(f"controller.{law.table}: missing required table (law {law.name!r} needs {law.needs})")
    r = n - m
    F = matrix(raw["F"], "controller.F", m, r)
    Q, P = _q_or_p(raw, r)
    for key, why in law.requires_why.items():
        if key not in raw:
            raise SpecError(f"controller.{key}: missing required key (law {law.name!r} needs {why})")
    guard = choice(raw.get("guard", "readapt"), "controller.guard", GUARDS)
    if guard == "saturate" and "v_max" not in raw:
        raise SpecError("controller.v_max: missing required key (guard 'saturate' needs v_max)")
    switching = choice(raw.get("switching", "sign"), "controller.switching", SWITCHINGS)
    if switching in ("sat", "tanh") and "boundary_layer" not in raw:
        raise SpecError(f"controller.boundary_layer: missing required key (switching {switching!r} needs it)")
    sf = nonneg(raw.get("switch_fraction", 1), "controller.switch_fraction")
    if sf > 1:
        raise SpecError(f"controller.switch_fraction: expected a number in [0, 1], found {raw['switch_fraction']!r}")

    def opt(key: str, rule: Any) -> Any:
        return rule(raw[key], f"controller.{key}") if key in raw else None

    ctrl: dict[str, Any] = {
        "omega": opt("omega", SCALAR_RULES["omega"]),
        "exponent": opt("exponent", exponent),
        "mu": opt("mu", SCALAR_RULES["mu"]),
        "epsilon": opt("epsilon", SCALAR_RULES["epsilon"]),
        "Gamma": opt("Gamma", SCALAR_RULES["Gamma"]),
        "va0": opt("va0", SCALAR_RULES["va0"]),
    }
    gamma = nonneg_vector(raw["gamma"], "controller.gamma", m)
    return ControllerValues(
        law=law.name,
        F=F,
        Q=Q,
        P=P,
        gamma=gamma,
        v=nonneg(raw.get("v", 0), "controller.v"),
        switch_fraction=sf,
        guard=guard,
        v_max=opt("v_max", positive),
        x1_ref=x1_ref(raw["x1_ref"], r) if "x1_ref" in raw else None,
        switching=switching,
        boundary_layer=opt("boundary_layer", positive),
        tables={t: owner.parse_table(raw[t], ctrl, m, r) for t, owner in tables.items() if t in raw},
        anti_windup=choice(raw.get("anti_windup", "none"), "controller.anti_windup", ANTI_WINDUP),
        **ctrl,
    )


def _q_or_p(raw: dict[str, Any], r: int) -> tuple[Any, Any]:
    """``controller.Q`` or ``controller.P`` (exactly one; P symmetric), the other None."""
    if ("Q" in raw) == ("P" in raw):
        found = "both" if "Q" in raw else "neither"
        raise SpecError(
            f"controller.Q: expected exactly one of Q (P is solved from (3)) or P (checked against (3)), found {found}"
        )
    Q = matrix(raw["Q"], "controller.Q", r, r) if "Q" in raw else None
    P = matrix(raw["P"], "controller.P", r, r) if "P" in raw else None
    if P is not None and any(P[i][j] != P[j][i] for i in range(r) for j in range(i)):
        # the generated code takes P's upper triangle (P of (3) is symmetric): a non-symmetric P
        # would be recorded as given and run as another matrix, so it is refused (docs/security.md)
        raise SpecError(f"controller.P: expected a symmetric matrix (P of (3) is symmetric), found {show(raw['P'])}")
    return Q, P


# --------------------------------------------------------------------------- a scenario's numbers


@dataclass(frozen=True)
class NoiseValues:
    """Band-limited white noise on the measured states (CONTRACT.md section 3)."""

    power: tuple[float, ...]
    sample_time: float
    seed: int


@dataclass(frozen=True)
class SettleValues:
    """``[scenario.X.settle]`` (CONTRACT.md 5.9): the settling bands and window of a scenario's verdict.

    ``band``: n absolute band half-widths (the states' units); else ``fraction`` of each state's scale
    (``[plant] scales`` or the peak |error| of the run).  ``window``: seconds at the end of the horizon.
    """

    band: tuple[float, ...] | None = None
    fraction: float | None = None
    window: float | None = None


@dataclass(frozen=True)
class ScenarioValues:
    """The numbers of one ``[scenario.NAME]`` table (its expressions are :mod:`smcgen.model.spec`'s)."""

    name: str
    t_final: float
    dt: float
    x0: tuple[float, ...]
    noise: NoiseValues | None
    plant_substeps: int = 1  # K: RK4 steps of dt / K per controller sample (CONTRACT.md 5.5)
    u_max: tuple[float, ...] | None = None  # CONTRACT.md 5.3: |applied u_i| <= u_max_i
    du_max: tuple[float, ...] | None = None  # CONTRACT.md 5.3: |ubar_k,i - ubar_k-1,i| <= du_max_i
    # CONTRACT.md 5.8: the simulated plant's own parameter values (name, value), a whole-sample delay of the
    # applied input, a first-order actuator of time constants tau (m values)
    true_plant: tuple[tuple[str, float], ...] = ()
    delay: int = 0
    actuator_tau: tuple[float, ...] | None = None
    settle: SettleValues | None = None  # CONTRACT.md 5.9: [scenario.X.settle] (None: the defaults)

    @property
    def steps(self) -> int:
        return round(self.t_final / self.dt)

    @property
    def limited(self) -> bool:
        """The actuator has limits (``u_max`` or ``du_max``): the plant receives the limited input."""
        return self.u_max is not None or self.du_max is not None


def scenario_values(  # noqa: PLR0913  the table and what its rules need of the plant
    name: str,
    raw: Any,
    n: int,
    m: int,
    x1_ref_given: bool,
    reference0: Sequence[float] | None = None,
    parameters: Sequence[str] = (),
) -> ScenarioValues:
    """Validate the numbers of ``[scenario.<name>]`` (keys, t_final, dt, x0, noise, limits, sub-steps).

    ``reference0`` is x_r(0) where the scenario tracks a reference (CONTRACT.md 5.2): the default
    x1_ref is then the x1 part of x0 - x_r(0).  ``parameters`` are the plant's parameter names (the
    names ``true_plant`` may give, CONTRACT.md 5.8).
    """
    w = f"scenario.{name}"
    if not isinstance(raw, dict):
        raise SpecError(f"{w}: expected a table, found {kind(raw)} {show(raw)}")
    check_keys(raw, w, SCENARIO_KEYS, {"t_final", "dt", "x0", "disturbance"})
    t_final, dt, steps = _horizon(raw, w)
    x0 = tuple(float(v) for v in vector(raw["x0"], f"{w}.x0", n))
    _check_default_x1_ref(x0[: n - m], reference0, x1_ref_given, w)
    noise = _noise_values(raw["noise"], f"{w}.noise", n, t_final, dt) if "noise" in raw else None
    K = plant_substeps(raw.get("plant_substeps", 1), f"{w}.plant_substeps", steps)
    u_max, du_max = (
        tuple(float(v) for v in positive_vector(raw[key], f"{w}.{key}", m)) if key in raw else None
        for key in ("u_max", "du_max")
    )
    true, delay, tau = _true_plant_values(raw, w, m, steps, parameters)
    settle = _settle_values(raw["settle"], f"{w}.settle", n, t_final) if "settle" in raw else None
    return ScenarioValues(name, t_final, dt, x0, noise, K, u_max, du_max, true, delay, tau, settle)


def _horizon(raw: dict[str, Any], w: str) -> tuple[float, float, int]:
    """t_final, dt and the number of samples t_final / dt of a scenario (bounded: the simulator keeps them all)."""
    t_final = float(positive(raw["t_final"], f"{w}.t_final"))
    if t_final > MAX_T_FINAL:
        raise SpecError(
            f"{w}.t_final: expected at most {MAX_T_FINAL:g} s (t is a double in the disturbance and reference "
            f"expressions, and the verification integrates over [0, t_final]), found {raw['t_final']!r}"
        )
    dt = float(positive(raw["dt"], f"{w}.dt"))
    ratio = t_final / dt  # inf where it overflows (t_final = 1e9, dt = 1e-320)
    if ratio > MAX_STEPS + 0.5:
        raise SpecError(
            f"{w}.t_final: expected at most {MAX_STEPS:,} samples t_final / dt (the simulator keeps "
            f"every sample in memory), found {ratio:,.0f}; use a larger dt or a shorter t_final"
        )
    if not is_multiple(t_final, dt):
        raise SpecError(f"{w}.t_final: expected an integer multiple of dt = {dt}, found t_final / dt = {ratio!r}")
    return t_final, dt, round(ratio)


def _check_default_x1_ref(
    x1: tuple[float, ...], reference0: Sequence[float] | None, x1_ref_given: bool, w: str
) -> None:
    """Without ``controller.x1_ref`` its default (x1(0), or x1(0) - x1r(0) with a reference) must be non-zero:
    |x1_ref| divides in (6)."""
    if reference0 is not None:
        e0 = [a - float(b) for a, b in zip(x1, reference0[: len(x1)], strict=True)]
        if not x1_ref_given and not sum(v * v for v in e0) > 0:
            raise SpecError(
                f"{w}.x0: expected x0 - x_r(0) with a non-zero x1 part, found {e0}: the default x1_ref = "
                "x1(0) - x1r(0) gives |x1_ref| = 0 in (6); set controller.x1_ref"
            )
    elif not x1_ref_given and not sum(v * v for v in x1) > 0:
        raise SpecError(
            f"{w}.x0: expected a non-zero x1 part, found {list(x1)}: the default x1_ref = x1(0) "
            "gives |x1_ref| = 0 in (6); set controller.x1_ref"
        )


def _noise_values(nz: Any, wn: str, n: int, t_final: float, dt: float) -> NoiseValues:
    """``[scenario.X.noise]``: power (one number or n), sample_time (a multiple of dt up to t_final), seed."""
    if not isinstance(nz, dict):
        raise SpecError(f"{wn}: expected a table {{power, sample_time, seed}}, found {kind(nz)} {show(nz)}")
    check_keys(nz, wn, {"power", "sample_time", "seed"}, {"power", "sample_time", "seed"})
    pw = nz["power"]
    power = (
        tuple(float(p) for p in nonneg_vector(pw, f"{wn}.power", n))
        if isinstance(pw, list)
        else (float(nonneg(pw, f"{wn}.power")),) * n
    )
    st = float(positive(nz["sample_time"], f"{wn}.sample_time"))
    if st > t_final:
        raise SpecError(
            f"{wn}.sample_time: expected at most t_final = {t_final:g} (one noise sample per sample_time), "
            f"found {nz['sample_time']!r}"
        )
    if not is_multiple(st, dt):
        raise SpecError(
            f"{wn}.sample_time: expected an integer multiple of dt = {dt}, found sample_time / dt = {st / dt!r}"
        )
    seed = nz["seed"]
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise SpecError(f"{wn}.seed: expected a non-negative integer, found {show(seed)}")
    return NoiseValues(power, st, seed)


def _true_plant_values(
    raw: dict[str, Any], w: str, m: int, steps: int, parameters: Sequence[str]
) -> tuple[tuple[tuple[str, float], ...], int, tuple[float, ...] | None]:
    """``true_plant``, ``delay`` and ``actuator_tau`` of a scenario (CONTRACT.md 5.8)."""
    true: tuple[tuple[str, float], ...] = ()
    if "true_plant" in raw:
        tp = raw["true_plant"]
        if not isinstance(tp, dict):
            raise SpecError(
                f"{w}.true_plant: expected a table of plant parameter names and numbers, found {kind(tp)} {show(tp)}"
            )
        for key in tp:
            if key not in parameters:
                close = difflib.get_close_matches(str(key), list(parameters), n=1)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                raise SpecError(
                    f"{w}.true_plant.{key}: not a plant parameter{hint}; expected one of {sorted(parameters)}"
                )
        true = tuple((str(k), float(number(v, f"{w}.true_plant.{k}"))) for k, v in tp.items())
    delay = raw.get("delay", 0)
    what = f"{w}.delay: expected an integer >= 0 (whole samples of input delay)"
    if isinstance(delay, bool) or not isinstance(delay, int):
        raise SpecError(f"{what}, found {kind(delay)} {show(delay)}")
    if delay < 0:
        raise SpecError(f"{what}, found {delay}")
    if delay > MAX_DELAY or delay >= max(steps, 1):
        raise SpecError(
            f"{what} below the {steps:,} samples of the horizon and at most {MAX_DELAY} (the delay line is "
            f"part of the compiled step's state), found {delay}"
        )
    tau = (
        tuple(float(v) for v in positive_vector(raw["actuator_tau"], f"{w}.actuator_tau", m))
        if "actuator_tau" in raw
        else None
    )
    return true, delay, tau


def plant_scales(raw_plant: dict[str, Any], n: int) -> tuple[float, ...] | None:
    """``[plant] scales`` (CONTRACT.md 5.9): n numbers > 0, each state's scale in its own unit (None: not given)."""
    if "scales" not in raw_plant:
        return None
    return tuple(float(v) for v in positive_vector(raw_plant["scales"], "plant.scales", n))


#: the longest unit string ``[plant] units`` accepts (a plot label, not a paragraph)
MAX_UNIT = 32


def plant_units(raw_plant: Mapping[str, Any], names: Sequence[str] | None = None) -> dict[str, str] | None:
    """``[plant] units``: a table of unit strings by name, e.g. ``{ th = "rad", om = "rad/s", V = "V" }``.

    Optional and partial: any of the plant's states, inputs, disturbances and parameters (``names``, the spec's
    order; None: the names are not checked) may be given a unit; a unit is a non-empty string of at most
    :data:`MAX_UNIT` printable characters.  Carried to summary.json, sweep.json, the plots and ``analyze``; never
    into the CSV headers (CONTRACT.md section 4) or the generated code.  None where not given.
    """
    if "units" not in raw_plant:
        return None
    table = raw_plant["units"]
    if not isinstance(table, Mapping):
        raise SpecError(
            f'plant.units: expected a table of unit strings by name (e.g. {{ x = "m", u = "N" }}), found '
            f"{kind(table)} {show(table)}"
        )
    out: dict[str, str] = {}
    for key, unit in table.items():
        where = f"plant.units.{key}"
        if names is not None and key not in names:
            close = difflib.get_close_matches(str(key), list(names), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise SpecError(
                f"{where}: not a name of the plant{hint}; expected one of its states, inputs, disturbances or "
                f"parameters {list(names)}"
            )
        if not isinstance(unit, str):
            raise SpecError(f'{where}: expected a unit string such as "rad/s", found {kind(unit)} {show(unit)}')
        if not unit.strip() or len(unit) > MAX_UNIT or not unit.isprintable():
            raise SpecError(
                f"{where}: expected a non-empty unit of at most {MAX_UNIT} printable characters, found {show(unit)}"
            )
        out[str(key)] = unit.strip()
    return out


def _settle_values(raw: Any, w: str, n: int, t_final: float) -> SettleValues:
    """``[scenario.X.settle]``: band (n numbers > 0) or fraction (0 < f <= 1), window (0 < window <= t_final)."""
    if not isinstance(raw, dict):
        raise SpecError(f"{w}: expected a table {{band, fraction, window}}, found {kind(raw)} {show(raw)}")
    check_keys(raw, w, SETTLE_KEYS, set())
    if "band" in raw and "fraction" in raw:
        raise SpecError(f"{w}: expected band (absolute) or fraction (of the scales), not both")
    band = tuple(float(v) for v in positive_vector(raw["band"], f"{w}.band", n)) if "band" in raw else None
    fraction = None
    if "fraction" in raw:
        fraction = float(positive(raw["fraction"], f"{w}.fraction"))
        if fraction > 1:
            raise SpecError(f"{w}.fraction: expected a number in (0, 1] (a share of each state's scale), found "
                            f"{raw['fraction']!r}")  # fmt: skip
    window = None
    if "window" in raw:
        window = float(positive(raw["window"], f"{w}.window"))
        if window > t_final:
            raise SpecError(f"{w}.window: expected at most t_final = {t_final:g} s, found {raw['window']!r}")
    return SettleValues(band, fraction, window)


def plant_substeps(value: Any, where: str, steps: int) -> int:
    """K of CONTRACT.md 5.5: an integer >= 1 (not 2.0, not true), with N K plant steps in the memory bound."""
    what = f"{where}: expected an integer >= 1 (RK4 steps of the plant per controller sample)"
    if isinstance(value, bool) or not isinstance(value, int):
        raise SpecError(f"{what}, found {kind(value)} {show(value)}")
    if value < 1:
        raise SpecError(f"{what}, found {value}")
    if steps * value > MAX_PLANT_STEPS:
        raise SpecError(
            f"{where}: expected at most {MAX_PLANT_STEPS:,} plant steps t_final / dt * plant_substeps (the "
            f"disturbance is tabulated at every RK4 stage), found {steps:,} * {value:,} = {steps * value:,}; "
            "use fewer sub-steps or a shorter t_final"
        )
    return value
