"""Every number of a run goes through one gate: spec values plus overrides -> a checked parameter vector.

:func:`resolve` is what ``simulate``, the engines, sweeps, ``export`` and ``tune`` call; it is
the only place a parameter vector ``p`` is packed.  Given the artifacts' manifest (which
records the spec's TOML content), a law, a scenario and overrides (``--set``), it

1. applies the overrides to a copy of the spec's content (keys as in CONTRACT.md 5.6:
   controller keys ``mu``, ``F``, ``reference.G``, ``super_twisting.k1``; plant parameters as
   ``plant.<name>`` or the bare name where no controller key has it; scenario keys as
   ``scenario.dt``, ``scenario.x0``, ``scenario.noise.power``, ...), refusing structural keys
   (``exponent``, ``law``, expressions) with a message saying to edit the spec;
2. validates the result with the spec's own rules (:mod:`smcgen.rules`: the same
   :class:`~smcgen.errors.SpecError` messages, exit 2);
3. re-runs the design with the new numbers: A11, A12 and B from the generated
   ``<name>_blocks`` function, P re-solved from (3) by SciPy's Bartels-Stewart solver (the
   solver the spec path runs through ``control.lyap(..., method="scipy")``, so a spec and an
   override with the same numbers give the same bits), and the design checks numerically:
   Assumption 1, A11 - A12 F Hurwitz, Q symmetric positive definite, P positive definite and
   solving (3).  A failed check is a :class:`~smcgen.errors.VerificationError` (exit 1) unless
   ``force``; a forced run records the failed checks (``Resolved.forced``, summary.json);
4. packs ``p`` in the manifest's layout and the law's initial controller state.

P is always derived here (from Q, or given by the spec): it cannot be overridden where the
spec gives Q, and F cannot be overridden where the spec gives P (the pair would no longer
satisfy (3)).  NumPy and SciPy only: the runtime never imports SymPy or python-control.  The
rules that need the symbolic plant (an expression that is not finite with new parameter
values) run only on the spec path (``smcgen simulate --set`` re-parses the spec with them);
see docs/gate.md.
"""

from __future__ import annotations

import difflib
import json
import math
import threading
from collections import OrderedDict
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import rules
from .errors import SpecError, VerificationError
from .laws import LAW_NAMES, REGISTRY, get_law
from .manifest import Manifest

__all__ = [
    "RCOND_MIN",
    "DesignCheck",
    "Resolved",
    "apply_overrides",
    "parse_set",
    "rcond_1",
    "reference_grid",
    "reference_residual",
    "resolve",
    "singular_input_gain",
    "solve_lyapunov_3",
]

#: relative residual of (3) accepted for P (the solver reaches about 1e-15)
RESIDUAL_TOL = 1e-9
#: scenario keys an override may set (the rest are expressions: structural)
SCENARIO_OVERRIDES = (
    "t_final", "dt", "x0", "noise", "noise.power", "noise.sample_time", "noise.seed", "plant_substeps",
    "u_max", "du_max", "delay", "actuator_tau",
)  # fmt: skip
#: controller keys that are structure baked into the generated code
STRUCTURAL = {"exponent": "the exponents a/b are part of the generated code", "law": "choose the law with --law"}
SWITCHING_CODES = {"sign": 0, "sat": 1, "tanh": 2, "implicit": 3}
GUARD_CODES = {"readapt": 0, "saturate": 1}


@dataclass(frozen=True)
class DesignCheck:
    """One numeric design check of the gate (the runtime counterpart of ``smcgen verify``'s)."""

    name: str
    equation: str
    passed: bool
    detail: str


@dataclass(frozen=True)
class Resolved:
    """The checked numbers of one run."""

    law: str
    scenario: rules.ScenarioValues
    controller: rules.ControllerValues
    p: np.ndarray  # read-only
    xc0: np.ndarray  # read-only
    P: np.ndarray
    Q: np.ndarray
    checks: tuple[DesignCheck, ...]
    forced: tuple[str, ...]  # names of failed checks run anyway (force=True)
    overrides: dict[str, Any]
    values: dict[str, Any] = field(repr=False)  # every parameter by its manifest name, as packed
    reference: dict[str, Any] | None = None  # the scenario's reference (the manifest's entry; CONTRACT.md 5.2)
    theta: np.ndarray | None = None  # the plant parameters in the order of the generated functions
    #: CONTRACT.md 5.8: the simulated plant's parameter vector (p with the true plant's values), None: the model's
    p_true: np.ndarray | None = None
    scales: tuple[float, ...] | None = None  # CONTRACT.md 5.9: [plant] scales

    @property
    def tracks(self) -> bool:
        """The run tracks a non-zero reference (a zero one is the regulation run, bit for bit)."""
        return self.reference is not None and not self.reference["zero"]

    @property
    def epsilon(self) -> float:
        """epsilon of the controller (NaN where the spec gives none: then reach_time is null)."""
        eps = self.controller.epsilon
        return math.nan if eps is None else float(eps)


# --------------------------------------------------------------------------- overrides


def parse_set(items: list[str]) -> dict[str, Any]:
    """``--set KEY=VALUE`` items -> overrides; VALUE is a TOML value, a bare word is a string."""
    import tomllib

    out: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise SpecError(f"--set: expected KEY=VALUE, found {rules.show(item)}")
        if any(ch in item for ch in "\n\r\x00"):  # TOML would read a second key after the line break
            raise SpecError(f"--set {key}: expected one KEY=VALUE on one line, found a line break in {item!r}")
        if key in out:
            raise SpecError(f"--set {key}: given twice; give each key once")
        text = text.strip()
        try:
            value = tomllib.loads(f"v = {text}")["v"]
        except ValueError as exc:  # TOMLDecodeError, or an integer of more than 4300 digits
            if "digits" in str(exc) and not isinstance(exc, tomllib.TOMLDecodeError):
                raise SpecError(f"--set {key}: an integer of more than 4300 digits is not a number") from None
            if text.replace("_", "").replace("-", "").isalnum():
                value = text  # a bare word: switching=tanh
            else:
                raise SpecError(
                    f'--set {key}: expected a TOML value (a number, [list], "string"), found {text!r}'
                ) from None
        out[key] = value
    return out


def _plain(value: Any) -> Any:
    """NumPy values and tuples as the plain lists and numbers of TOML."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    return value


def _law_tables() -> dict[str, Any]:
    """Each law's ``[controller.<table>]`` name -> the law (the registry's, smcgen.laws)."""
    return {law.table: law for law in REGISTRY.values() if law.table is not None}


def _known_keys(raw: dict[str, Any]) -> list[str]:
    ctrl = raw.get("controller", {})
    keys = sorted((rules.CONTROLLER_KEYS - {"law", "exponent"}) - {"P" if "Q" in ctrl else "Q"})
    for table, law in _law_tables().items():
        if isinstance(ctrl.get(table), dict):
            structural = {q.key for q in law.params if q.role == "structural"}
            keys += [f"{table}.{k}" for k in sorted(ctrl[table]) if k not in structural]
    keys += [f"plant.{k}" for k in raw["plant"].get("parameters", {})]
    keys += [f"true_plant.{k}" for k in raw["plant"].get("parameters", {})]
    keys += [f"scenario.{k}" for k in SCENARIO_OVERRIDES]
    return keys


def _copy_plain(v: Any) -> Any:
    """A copy of TOML content (tables, arrays, scalars): what ``copy.deepcopy`` gives, without its memo."""
    if isinstance(v, dict):
        return {k: _copy_plain(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_copy_plain(x) for x in v]
    return v


def _refuse_aliases(overrides: Mapping[str, Any], params: Mapping[str, Any]) -> None:
    """Two keys that name one number (``mu`` and ``controller.mu``, ``k`` and ``plant.k``) are refused, never
    resolved silently by their order (issue 27, cause 8)."""
    seen: dict[str, str] = {}
    for key in overrides:
        if not isinstance(key, str):
            continue
        target = key.removeprefix("controller.")
        if "." not in target and target in params and target not in rules.CONTROLLER_KEYS:
            target = f"plant.{target}"
        if target in seen:
            raise SpecError(f"{seen[target]} and {key}: the same number given twice; give it once")
        seen[target] = key


def apply_overrides(raw: dict[str, Any], overrides: Mapping[str, Any], scenario: str) -> dict[str, Any]:
    """A copy of the spec content ``raw`` with ``overrides`` applied to it and to ``[scenario.<scenario>]``.

    Raises :class:`SpecError` for an unknown or structural key (nothing is validated here:
    :func:`resolve` then runs the spec's rules on the result).
    """
    # a copy of the tables an override may change; the rest is shared (read only): a sweep resolves
    # thousands of runs and a deep copy of the whole spec was a fifth of its time
    out = dict(raw)
    out["controller"] = dict(raw["controller"])  # its sub-tables copied when an override writes into them
    out["plant"] = dict(raw["plant"])
    if "parameters" in raw["plant"]:
        out["plant"]["parameters"] = dict(raw["plant"]["parameters"])
    out["scenario"] = dict(raw["scenario"])
    if scenario in raw["scenario"]:
        out["scenario"][scenario] = _copy_plain(raw["scenario"][scenario])
    ctrl: dict[str, Any] = out["controller"]
    params: dict[str, Any] = out["plant"].setdefault("parameters", {})
    scen: dict[str, Any] = out["scenario"][scenario]
    _refuse_aliases(overrides, params)
    tables = _law_tables()
    for key, given in overrides.items():
        if not isinstance(key, str):
            raise SpecError(f"override: expected a key as in the spec (a string), found {key!r}")
        value = _plain(given)
        path = key.split(".")
        if path[0] == "controller" and len(path) > 1:
            path = path[1:]
        head = path[0]
        if head == "plant":
            if len(path) != 2 or path[1] not in params:
                raise SpecError(
                    f"{key}: the plant has no parameter {'.'.join(path[1:])!r}; its parameters are {sorted(params)}"
                )
            params[path[1]] = value
        elif head == "true_plant":  # CONTRACT.md 5.8: the simulated plant alone
            if len(path) != 2 or path[1] not in params:
                raise SpecError(
                    f"{key}: the plant has no parameter {'.'.join(path[1:])!r}; its parameters are {sorted(params)}"
                )
            true = scen.get("true_plant", {})
            scen["true_plant"] = dict(true) if isinstance(true, dict) else {}
            scen["true_plant"][path[1]] = value
        elif head == "scenario":
            sub = ".".join(path[1:])
            if sub not in SCENARIO_OVERRIDES:
                what = "is an expression: part of the generated code" if sub in ("disturbance", "reference") else ""
                hint = f" ({sub} {what}; edit the spec)" if what else ""
                raise SpecError(
                    f"{key}: not a scenario key that can be set{hint}; expected one of {list(SCENARIO_OVERRIDES)}"
                )
            if path[1] == "noise" and len(path) == 3:
                noise = scen.setdefault("noise", {})
                if not isinstance(noise, dict):
                    raise SpecError(f"scenario.{scenario}.noise: expected a table, found {rules.show(noise)}")
                noise[path[2]] = value
            else:
                scen[path[1]] = value
        elif head in tables:
            owner = tables[head]
            table = ctrl.get(head)
            if not isinstance(table, dict):
                raise SpecError(
                    f"{key}: the spec has no [controller.{head}] table, so the artifacts have no law "
                    f"{owner.name!r}; add the table to the spec"
                )
            if len(path) != 2:
                raise SpecError(f"{key}: expected {head}.<key>, e.g. {head}.{next(iter(table), owner.params[0].key)}")
            structural = {q.key: q.doc for q in owner.params if q.role == "structural"}
            if path[1] in structural:
                raise SpecError(f"{key}: structural ({structural[path[1]]}); edit the spec")
            table = ctrl[head] = dict(table)
            table[path[1]] = value
        elif len(path) == 1 and head in STRUCTURAL:
            raise SpecError(f"{key}: structural ({STRUCTURAL[head]}); edit the spec")
        elif len(path) == 1 and head in rules.CONTROLLER_KEYS:
            if head == "P" and "Q" in ctrl:
                raise SpecError("P: derived from (3) with the spec's Q, never set; override Q or F instead")
            if head == "F" and "P" in ctrl:
                raise SpecError(
                    "F: the spec gives P, which (3) ties to F: F cannot change without it; "
                    "give Q in the spec instead of P"
                )
            ctrl[head] = value
        elif len(path) == 1 and head in params:
            params[head] = value  # a plant parameter by its bare name (no controller key has it)
        else:
            known = _known_keys(raw)
            close = difflib.get_close_matches(key, known, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise SpecError(f"{key}: not a key of this spec{hint}; expected one of {known}")
    return out


# --------------------------------------------------------------------------- the design with new numbers


def solve_lyapunov_3(Acl: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """P of (3), Acl^T P + P Acl = -Q, symmetrised (SciPy's Bartels-Stewart; the spec path's solver)."""
    import scipy.linalg

    P = np.asarray(scipy.linalg.solve_continuous_lyapunov(Acl.T, -Q), float)
    return 0.5 * (P + P.T)


def _singular_3(Acl: np.ndarray, rtol: float = 1e-10) -> bool:
    lam = np.linalg.eigvals(Acl)
    scale = max(1.0, float(np.abs(lam).max())) if lam.size else 1.0
    return bool(np.abs(lam[:, None] + lam[None, :]).min() <= rtol * scale)


def _fmt(a: np.ndarray) -> str:
    return np.array2string(np.asarray(a), precision=4, separator=", ", suppress_small=False).replace("\n", "")


def design_checks(A11: np.ndarray, A12: np.ndarray, F: np.ndarray, Q: np.ndarray, P: np.ndarray) -> list[DesignCheck]:
    """The design assumptions of CONTRACT.md section 1, numerically."""
    r = A11.shape[0]
    ctrb = np.hstack([np.linalg.matrix_power(A11, k) @ A12 for k in range(r)])
    rank = int(np.linalg.matrix_rank(ctrb))
    Acl = A11 - A12 @ F
    lam = np.linalg.eigvals(Acl)
    sym_q = bool(np.array_equal(Q, Q.T))
    q_eig = np.linalg.eigvalsh(0.5 * (Q + Q.T))
    finite_p = bool(np.all(np.isfinite(P)))
    p_eig = np.linalg.eigvalsh(P) if finite_p else np.array([math.nan])
    res = (
        float(np.linalg.norm(Acl.T @ P + P @ Acl + Q)) / max(float(np.linalg.norm(Q)), 1e-300) if finite_p else math.inf
    )
    return [
        DesignCheck(
            "assumption_1_controllable", "Assumption 1", rank == r, f"rank [A12, A11 A12, ...] = {rank} of {r}"
        ),
        DesignCheck(
            "closed_loop_hurwitz", "(3)", bool(np.all(lam.real < 0)), f"eigenvalues of A11 - A12 F: {_fmt(lam)}"
        ),
        DesignCheck(
            "q_positive_definite",
            "(3)",
            sym_q and bool(q_eig.min() > 0),
            f"Q {'symmetric' if sym_q else 'not symmetric'}, eigenvalues {_fmt(q_eig)}",
        ),
        DesignCheck(
            "p_solves_3",
            "(3)",
            finite_p and bool(p_eig.min() > 0) and bool(res <= RESIDUAL_TOL),
            f"P eigenvalues {_fmt(p_eig)}, relative residual of (3) {res:.2e}"
            + ("" if finite_p else " ((3) is singular: eigenvalues of A11 - A12 F sum to zero)"),
        ),
    ]


# --------------------------------------------------------------------------- the input gain B(x) (CONTRACT.md 5.4)

#: B(y) with a reciprocal condition number (1-norm) below this is singular (CONTRACT.md 5.4)
RCOND_MIN = 1e-12


def rcond_1(B: Any) -> float:
    """The reciprocal condition number of B in the 1-norm, 1 / (|B|_1 |B^-1|_1); 0 where B is singular or not finite.

    What the generated controllers of a plant with a state-dependent B compute at every sample
    (:data:`RCOND_MIN`), and what the gate checks at x0.
    """
    B = np.atleast_2d(np.asarray(B, float))
    if B.size == 0:
        return 1.0
    if not np.all(np.isfinite(B)):
        return 0.0
    try:
        inv = np.linalg.inv(B)
    except np.linalg.LinAlgError:
        return 0.0
    nb, ni = float(np.linalg.norm(B, 1)), float(np.linalg.norm(inv, 1))
    if not (np.isfinite(ni) and nb > 0):
        return 0.0
    return 1.0 / (nb * ni)


def singular_input_gain(scenario: str, B: Any, rc: float) -> str:
    """The one message of an initial state at which B(x) is singular (spec path and gate alike)."""
    rows = "[" + ", ".join("[" + ", ".join(f"{v:.6g}" for v in row) + "]" for row in np.atleast_2d(B)) + "]"
    return (
        f"scenario.{scenario}.x0: expected an initial state at which the input gain B(x) is nonsingular "
        f"(reciprocal condition number in the 1-norm >= {RCOND_MIN:g}), found B(x0) = {rows} with rcond {rc:.3g}"
    )


# --------------------------------------------------------------------------- a reference against the x1 equations


def reference_residual(
    R: np.ndarray, RD: np.ndarray, A11: np.ndarray, A12: np.ndarray
) -> tuple[bool, int, int, float, float]:
    """d/dt x1r - (A11 x1r + A12 x2r) at every sample (CONTRACT.md 5.2), relative to 1e-9.

    ``R`` and ``RD`` are x_r and d/dt x_r at the sample times, shape ``(N, n)``.  The residual of
    equation i at sample k may be at most 1e-9 times the size of its terms there,
    max(|d/dt x1r_i|, sum_j |A11_ij x1r_j| + sum_j |A12_ij x2r_j|).  Returns ``(ok, k, i, residual,
    scale)`` of the worst sample.
    """
    r = A11.shape[0]
    x1, x2, d1 = R[:, :r], R[:, r:], RD[:, :r]
    rhs = x1 @ A11.T + x2 @ A12.T
    res = np.abs(d1 - rhs)
    scale = np.maximum(np.abs(d1), np.abs(x1) @ np.abs(A11).T + np.abs(x2) @ np.abs(A12).T)
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = np.where(res == 0, 0.0, res / np.maximum(scale, 1e-300))
    ratio = np.where(np.isfinite(ratio), ratio, np.inf)
    k, i = np.unravel_index(int(np.argmax(ratio)), ratio.shape) if ratio.size else (0, 0)
    ok = bool(ratio.size == 0 or ratio[k, i] <= rules.REFERENCE_TOL)
    return ok, int(k), int(i), float(res[k, i]) if ratio.size else 0.0, float(scale[k, i]) if ratio.size else 0.0


# --------------------------------------------------------------------------- resolve

_CACHE: OrderedDict[tuple[Any, ...], Resolved] = OrderedDict()
_LOCK = threading.Lock()
_CACHE_SIZE = 256


def resolve(
    man: Manifest,
    law: str | None = None,
    scenario: str | None = None,
    overrides: Mapping[str, Any] | None = None,
    *,
    x0: Any = None,
    noise_seed: int | None = None,
    force: bool = False,
) -> Resolved:
    """The checked numbers of one run: see the module docstring.

    Parameters
    ----------
    man : Manifest
        The artifacts' manifest (``Artifacts.manifest``).
    law, scenario : str, optional
        Default: the spec's law and the default scenario (``nominal``, else the first).
    overrides : mapping, optional
        Keys as in CONTRACT.md 5.6 (see :func:`apply_overrides`).
    x0 : array, optional
        Initial state instead of the scenario's (as ``scenario.x0``).
    noise_seed : int, optional
        Seed of the scenario's noise instead of the spec's (the scenario must have noise).
    force : bool
        Run even if a design check fails (recorded in ``Resolved.forced``).

    Raises
    ------
    SpecError
        An unknown or structural key, or a value the spec's rules refuse (exit 2).
    VerificationError
        A design check fails with the new numbers and ``force`` is false (exit 1).
    """
    ov = dict(overrides or {})
    if x0 is not None:
        ov["scenario.x0"] = x0
    key = (man.digest, law, scenario, json.dumps(_plain(ov), sort_keys=True, default=repr), noise_seed, force)
    with _LOCK:
        hit = _CACHE.get(key)
        if hit is not None:
            _CACHE.move_to_end(key)
            return hit
    out = _resolve(man, law, scenario, ov, noise_seed, force)
    with _LOCK:
        _CACHE[key] = out
        while len(_CACHE) > _CACHE_SIZE:
            _CACHE.popitem(last=False)
    return out


_BLOCKS: dict[str, tuple[Any, np.ndarray, np.ndarray]] = {}
_BLOCK_VALUES: OrderedDict[tuple[str, bytes, bytes], tuple[np.ndarray, np.ndarray, np.ndarray, float]] = OrderedDict()
_DESIGNS: OrderedDict[bytes, tuple[np.ndarray, np.ndarray, list[DesignCheck]]] = OrderedDict()


def _blocks_function(man: Manifest) -> tuple[Any, np.ndarray, np.ndarray]:
    """``<name>_blocks`` of the manifest, deserialized once per manifest, with the entries of x and p it
    depends on (CasADi's structural dependency: the plant parameters, and x where B depends on x)."""
    with _LOCK:
        hit = _BLOCKS.get(man.digest)
    if hit is None:
        fn = man.deserialize(f"{man.name}_blocks")
        outs = [fn.name_out(i) for i in range(fn.n_out())]
        on_x = np.flatnonzero(np.array(fn.which_depends("x", outs, 1, False), bool))
        on_p = np.flatnonzero(np.array(fn.which_depends("p", outs, 1, False), bool))
        hit = (fn, on_x, on_p)
        with _LOCK:
            _BLOCKS[man.digest] = hit
    return hit


def _blocks(man: Manifest, x0: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """A11, A12, B(x0) and cond(B) with these numbers: memoised on the entries of x0 and p the blocks depend
    on (a sweep over gains or the initial state evaluates them once), the same bits either way."""
    fn, on_x, on_p = _blocks_function(man)
    key = (man.digest, x0[on_x].tobytes(), p[on_p].tobytes())
    with _LOCK:
        hit = _BLOCK_VALUES.get(key)
        if hit is not None:
            _BLOCK_VALUES.move_to_end(key)
            return hit
    r, m = man.n - man.m, man.m
    A11, A12, B = (
        np.array(M, float).reshape(shape) for M, shape in zip(fn(x0, p), ((r, r), (r, m), (m, m)), strict=True)
    )
    for a in (A11, A12, B):
        a.flags.writeable = False
    out = (A11, A12, B, float(np.linalg.cond(B)))
    with _LOCK:
        _BLOCK_VALUES[key] = out
        while len(_BLOCK_VALUES) > _CACHE_SIZE:
            _BLOCK_VALUES.popitem(last=False)
    return out


def _check_plant_finite(
    man: Manifest, changed: list[str], x0: np.ndarray, p: np.ndarray, blocks: tuple[np.ndarray, ...]
) -> None:
    """A plant parameter override must leave the plant's equations real and finite (SpecError otherwise).

    What the spec's rule checks symbolically (``sqrt(a)`` with ``a < 0``, a division by zero), checked
    on every entry of a number (``--set``, ``--vary``, a runs file, ``export --set``, ``overrides=``):
    the blocks A11, A12, B of (1)-(2) at x0 and the plant's right-hand side at x0 with u = w = 0.
    """
    fine = all(bool(np.all(np.isfinite(b))) for b in blocks)
    if fine:
        rhs = man.deserialize(f"{man.name}_rhs")
        xdot = np.asarray(rhs(x0, np.zeros(man.m), np.zeros(man.m), p), float)
        fine = bool(np.all(np.isfinite(xdot)))
    if not fine:
        shown = ", ".join(changed)
        raise SpecError(
            f"{shown}: expected values with which the plant's equations are real and finite, found a NaN or "
            "an infinity in the plant at x0 with these values (e.g. the square root of a negative number)"
        )


def _design(
    A11: np.ndarray, A12: np.ndarray, F: np.ndarray, Q: np.ndarray | None, P_given: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray, list[DesignCheck]]:
    """P (solved from (3), or the spec's with the Q it implies), Q and the design checks, for these numbers.

    A pure function of its inputs, memoised on their bytes (a sweep over gains that leave A11, A12, F and Q
    alone solves (3) once): the same inputs give the same bits either way.
    """
    key = b"|".join(a.tobytes() + str(a.shape).encode() if a is not None else b"-" for a in (A11, A12, F, Q, P_given))
    with _LOCK:
        hit = _DESIGNS.get(key)
        if hit is not None:
            _DESIGNS.move_to_end(key)
            return hit
    r = A11.shape[0]
    Acl = A11 - A12 @ F
    if Q is not None:
        P = np.full((r, r), np.nan) if _singular_3(Acl) else solve_lyapunov_3(Acl, Q)
    else:
        assert P_given is not None
        P = P_given
        Q = -(Acl.T @ P + P @ Acl)
    checks = design_checks(A11, A12, F, Q, P)
    P.flags.writeable = False
    Q.flags.writeable = False
    out = (P, Q, checks)
    with _LOCK:
        _DESIGNS[key] = out
        while len(_DESIGNS) > _CACHE_SIZE:
            _DESIGNS.popitem(last=False)
    return out


def _law(man: Manifest, law: str | None) -> str:
    name = law or man.law
    if name not in LAW_NAMES:
        raise SpecError(f"--law: expected one of {list(LAW_NAMES)}, found {name!r}")
    if name not in man["laws"]:
        table = REGISTRY[name].table
        extra = f" (add a [controller.{table}] table to the spec)" if table else ""
        raise SpecError(f"--law: the artifacts have no law {name!r}; they have {man.law_names}{extra}")
    return name


def _resolve(
    man: Manifest, law: str | None, scenario: str | None, ov: dict[str, Any], noise_seed: int | None, force: bool
) -> Resolved:
    law_name = _law(man, law)
    raw0 = man["spec"]
    scen_name = scenario if scenario is not None else man.default_scenario
    if scen_name not in raw0["scenario"]:
        raise SpecError(f"--scenario: no scenario named {scen_name!r}; the spec has {man.scenario_names}")
    raw = apply_overrides(raw0, ov, scen_name)
    if noise_seed is not None:
        nz = raw["scenario"][scen_name].get("noise")
        if not nz:
            raise SpecError(f"noise seed: scenario {scen_name!r} has no noise table to seed")
        if isinstance(noise_seed, bool) or not isinstance(noise_seed, (int, np.integer)) or noise_seed < 0:
            raise SpecError(f"noise seed: expected a non-negative integer, found {noise_seed!r}")
        nz["seed"] = int(noise_seed)
    n, m = man.n, man.m
    r = n - m
    # 2. the spec's rules
    plant_values = {
        k: float(rules.number(v, f"plant.parameters.{k}")) for k, v in raw["plant"].get("parameters", {}).items()
    }
    c = rules.controller_values(raw["controller"], n, m, REGISTRY)
    # CONTRACT.md 5.2: a reference (its expressions are compiled: the generated <name>_ref_<scenario>)
    ref_entry = man["scenarios"][scen_name].get("reference")
    theta = np.array([plant_values[e.name[len("plant.") :]] for e in man.parameters if e.name.startswith("plant.")])
    ref0 = None
    if ref_entry is not None:
        if ref_entry["zero"]:
            ref0 = [0.0] * n
        else:
            r0, _ = man.deserialize(ref_entry["function"])(0.0, theta)
            ref0 = np.asarray(r0, float).ravel().tolist()
    sc = rules.scenario_values(
        scen_name, raw["scenario"][scen_name], n, m, c.x1_ref is not None, ref0, tuple(plant_values)
    )
    law_obj = get_law(law_name)
    if not law_obj.available(c):
        raise SpecError(f"--law {law_name}: the controller table no longer has what the law needs")
    # 3. the design with these numbers
    x0_design = _design_x0(man, sc.x0, theta)  # z = T(x0) with plant.output (CONTRACT.md 5.10)
    values: dict[str, Any] = {f"plant.{k}": v for k, v in plant_values.items()}
    values.update(
        {
            "F": c.F,
            "gamma": c.gamma,
            "x1_ref": c.x1_ref if c.x1_ref is not None else _default_x1_ref(x0_design[:r], ref_entry, ref0),
            "switching": SWITCHING_CODES[c.switching],
            "boundary_layer": c.boundary_layer if c.boundary_layer is not None else 1,
            "omega": c.omega,
            "mu": c.mu,
            "v": c.v,
            "epsilon": c.epsilon,
            "Gamma": c.Gamma,
            "switch_fraction": c.switch_fraction,
            "v_max": c.v_max if c.v_max is not None else 0,
            "guard": GUARD_CODES[c.guard],
            "va0": c.va0,
        }
    )
    for owner in REGISTRY.values():  # each law's table: its gains (entries of p) and initial-state keys
        if owner.table is not None and owner.table in c.tables:
            given = c.tables[owner.table]
            for q in owner.params:
                if q.role == "gain" and q.kind == "positives" and not isinstance(given[q.key], list):
                    values[owner.key(q.key)] = [given[q.key]] * m  # a number for every input
                elif q.role != "structural":
                    values[owner.key(q.key)] = given[q.key]
    rr = n - m
    values["P"] = np.zeros((rr, rr))
    p = _pack(man, values)
    A11, A12, B, cond_B = _blocks(man, np.array(sc.x0, float), p)
    changed = sorted(k for k in ov if k.startswith("plant.") or k in plant_values)
    if changed:  # the spec's symbolic rule "real and finite with these values", numerically (issue 27, cause 3)
        _check_plant_finite(man, changed, np.array(sc.x0, float), p, (A11, A12, B))
    F = np.array(c.F, float)
    P, Q, checks = _design(A11, A12, F, None if c.Q is None else np.array(c.Q, float), None if c.P is None else
                           np.array(c.P, float))  # fmt: skip
    values["P"] = P
    _pack_entry(man, p, "P", P)  # the rest of p is packed already
    if man.get("input_gain") == "state-dependent":  # B(x) (CONTRACT.md 5.4): nonsingular at x0
        rc = rcond_1(B)
        if rc < RCOND_MIN:
            raise SpecError(singular_input_gain(scen_name, B, rc))
    elif not (cond_B < 1e12):
        raise SpecError(f"plant.dynamics: expected a nonsingular input matrix B, found B = {B.tolist()} (singular)")
    if law_obj.table is not None:  # the numeric design rules of the law's own table (e.g. G A12 nonsingular)
        law_obj.check_numeric(c.tables[law_obj.table], A11, A12)
    if ref_entry is not None and not ref_entry["zero"] and ref_entry["check"] != "symbolic" and ov:
        _check_reference(man, scen_name, ref_entry, sc, theta, A11, A12)
    failed = [ch for ch in checks if not ch.passed]
    recorded = {ch.get("name") for ch in man.get("checks", []) if not ch.get("passed", True)}
    # the spec's own numbers, emitted with --force: the manifest says so and loading warns
    spec_forced = bool(man.get("forced")) and not ov and noise_seed is None
    if failed and not (force or (spec_forced and {f.name for f in failed} <= recorded)):
        lines = "; ".join(f"{ch.name} {ch.equation}: {ch.detail}" for ch in failed)
        raise VerificationError(
            f"the design fails {len(failed)} check(s) with these numbers, nothing run: {lines} "
            "(use --force to run anyway; summary.json will say so)"
        )
    xc0 = np.array(law_obj.initial_state(m, values), float)
    if man.get("observer") is not None:  # CONTRACT.md 5.10: z-hat = 0 and started = 0 after the law's state
        xc0 = np.concatenate([xc0, np.zeros(n + 1)])
        if sc.u_max is not None or sc.du_max is not None:
            key = "u_max" if sc.u_max is not None else "du_max"
            raise SpecError(f"scenario.{key}: actuator limits are not supported with [observer] (yet)")
    p_true = None
    if sc.true_plant:  # CONTRACT.md 5.8: the model's parameters with the true plant's values in their place
        p_true = p.copy()
        for k, v in sc.true_plant:
            _pack_entry(man, p_true, f"plant.{k}", v)
        p_true.flags.writeable = False
    p.flags.writeable = False
    xc0.flags.writeable = False
    return Resolved(
        law=law_name,
        scenario=sc,
        controller=c,
        p=p,
        xc0=xc0,
        P=P,
        Q=Q,
        checks=tuple(checks),
        forced=tuple(ch.name for ch in failed),
        overrides=_plain(ov),
        values=values,
        reference=None if ref_entry is None else dict(ref_entry),
        theta=theta,
        p_true=p_true,
        scales=rules.plant_scales(raw["plant"], n),
    )


def _design_x0(man: Manifest, x0: Any, theta: np.ndarray) -> list[float]:
    """x0 in the design's coordinates: z = T(x0) with ``plant.output`` (CONTRACT.md 5.10), else x0."""
    entry = man.get("normal_form")
    if entry is None:
        return list(x0)
    z = man.deserialize(entry["function"])(np.asarray(x0, float), theta)
    return np.asarray(z, float).ravel().tolist()


def _default_x1_ref(x1: Any, ref_entry: Any, ref0: Any) -> list[float]:
    """The default x1_ref: the x1 part of x0, or of x0 - x_r(0) where the scenario tracks x_r (CONTRACT.md 5.2)."""
    if ref_entry is None or ref_entry["zero"]:
        return list(x1)
    return [a - b for a, b in zip(x1, ref0, strict=False)]


def reference_grid(man: Manifest, function: str, theta: np.ndarray, N: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """x_r and d/dt x_r at t_k = k dt, k = 0..N: two ``(N + 1, n)`` arrays (the generated ``<name>_ref_<scenario>``)."""
    fr = man.deserialize(function).map(N + 1)
    T = np.arange(N + 1) * dt
    R, RD = fr(T.reshape(1, -1), np.repeat(np.asarray(theta, float).reshape(-1, 1), N + 1, axis=1))
    return np.asarray(R, float).T, np.asarray(RD, float).T


def _check_reference(
    man: Manifest, scen: str, ref_entry: Any, sc: rules.ScenarioValues, theta: np.ndarray, A11: Any, A12: Any
) -> None:
    """Re-check a reference that simplification could not prove against the x1 equations, with these numbers."""
    R, RD = reference_grid(man, ref_entry["function"], theta, sc.steps, sc.dt)
    ok, k, i, res, _ = reference_residual(R, RD, A11, A12)
    if not ok:  # the message of the spec path (smcgen.spec.reference_message)
        raise SpecError(
            f"scenario.{scen}.reference: the x1 equations are not satisfied: {ref_entry['equations'][i]} "
            f"(|residual| = {res:.3g} at t = {k * sc.dt:g})"
        )


_LAYOUTS: dict[str, list[tuple[str, int, int, Any]]] = {}


def _layout(man: Manifest) -> list[tuple[str, int, int, Any]]:
    """(name, offset, size, upper-triangle index or None) of every entry of p: built once per manifest."""
    hit = _LAYOUTS.get(man.digest)
    if hit is None:
        hit = [(e.name, e.offset, e.size, np.triu_indices(e.shape[0]) if e.symmetric else None) for e in man.parameters]
        _LAYOUTS[man.digest] = hit
    return hit


def _pack_entry(man: Manifest, p: np.ndarray, name: str, value: Any) -> None:
    """Write one parameter's value into its slots of ``p`` (a symmetric matrix: its upper triangle)."""
    for e_name, offset, size, triu in _layout(man):
        if e_name == name:
            arr = np.asarray(value, float)
            p[offset : offset + size] = (arr if triu is None else arr[triu]).ravel()


def _pack(man: Manifest, values: Mapping[str, Any]) -> np.ndarray:
    """The parameter vector in the manifest's layout (a symmetric matrix: its upper triangle)."""
    p = np.empty(man.n_params)
    for name, offset, size, triu in _layout(man):
        v = values.get(name)
        if v is None:
            raise SpecError(f"{name}: no value for this parameter of the artifacts")
        if triu is None and size == 1 and isinstance(v, (int, float)):
            p[offset] = v  # a scalar: no array
            continue
        arr = np.asarray(v, float)
        p[offset : offset + size] = (arr if triu is None else arr[triu]).ravel()
    return p
