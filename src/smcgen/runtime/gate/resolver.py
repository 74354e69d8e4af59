"""The gate itself, :func:`resolve`: overrides -> the spec's rules -> the design checks -> ``p`` and the initial
controller state, memoised per artifacts and overrides (the steps in :mod:`smcgen.runtime.gate`'s docstring)."""

from __future__ import annotations

import dataclasses
import json
import math
import threading
from collections import OrderedDict
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ...artifacts.manifest import Manifest
from ...core import rules
from ...core.errors import SpecError, VerificationError
from ...core.lyapunov import solve_3
from ...core.numeric import RCOND_MIN, rcond_1, singular_input_gain
from ...laws import LAW_NAMES, REGISTRY, Law, get_law
from ...laws.base import FromKey
from .checks import (
    DesignCheck,
    _check_plant_finite,
    _check_reference,
    design_checks,
)
from .overrides import _plain, apply_overrides
from .packing import GUARD_CODES, SWITCHING_CODES, _pack, _pack_entry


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


# --------------------------------------------------------------------------- resolve

_CACHE: OrderedDict[tuple[Any, ...], Resolved] = OrderedDict()


_LOCK = threading.Lock()


_CACHE_SIZE = 256


def resolve(  # noqa: PLR0913  public: keyword-only x0, noise_seed, force as simulate's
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


def _design(  # noqa: PLR0913  the numbers of (3): A11, A12, F, Q or the spec's P, and the design's P
    A11: np.ndarray,
    A12: np.ndarray,
    F: np.ndarray,
    Q: np.ndarray | None,
    P_given: np.ndarray | None,
    P_design: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, list[DesignCheck]]:
    """P (solved from (3), or the spec's with the Q it implies), Q and the design checks, for these numbers.

    ``P_design``: the design's P (the manifest's), given where no override moved A11, A12, F or Q: it is what
    :func:`~smcgen.core.lyapunov.solve_3` returns for them, bit for bit (the design solved it so), without
    importing python-control.

    A pure function of its inputs, memoised on their bytes (a sweep over gains that leave A11, A12, F and Q
    alone solves (3) once): the same inputs give the same bits either way.
    """
    # P_design in the key too: two manifests with the same A11, A12, F and Q may carry different P (one edited
    # and trusted, forced, or solved elsewhere), and each run must read its own manifest's
    key = b"|".join(
        a.tobytes() + str(a.shape).encode() if a is not None else b"-" for a in (A11, A12, F, Q, P_given, P_design)
    )
    with _LOCK:
        hit = _DESIGNS.get(key)
        if hit is not None:
            _DESIGNS.move_to_end(key)
            return hit
    Acl = A11 - A12 @ F
    if Q is not None:
        P = P_design if P_design is not None else solve_3(Acl, Q)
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


#: the keys of an override that move the numbers of (3): F and Q (P is the gate's, never an override's input)
_KEYS_OF_3 = frozenset({"F", "Q", "P", "controller.F", "controller.Q", "controller.P"})


def _design_P(man: Manifest, ov: dict[str, Any], plant_values: dict[str, float]) -> np.ndarray | None:
    """The design's P of the manifest where no override moves (3) (no plant parameter, F, Q or P), else None
    (solve again). A11 and A12 are the constant linear part of (1) (CONTRACT.md section 2): x0 leaves them."""
    if any(k in _KEYS_OF_3 or k.startswith("plant.") or k in plant_values for k in ov):
        return None
    with _LOCK:
        if man.digest in _DESIGN_PS:  # read once per manifest (read-only: the runs share it)
            return _DESIGN_PS[man.digest]
    lyap = man["lyapunov"]
    P = np.array(lyap["P"], float) if lyap.get("source") == "control.lyap" else None
    if P is not None and not np.all(np.isfinite(P)):
        P = None
    if P is not None:
        P.flags.writeable = False
    with _LOCK:
        _DESIGN_PS[man.digest] = P
    return P


_DESIGN_PS: dict[str, np.ndarray | None] = {}


def _law(man: Manifest, law: str | None) -> str:
    name = law or man.law
    if name not in LAW_NAMES:
        raise SpecError(f"--law: expected one of {list(LAW_NAMES)}, found {name!r}")
    if name not in man["laws"]:
        table = REGISTRY[name].table
        extra = f" (add a [controller.{table}] table to the spec)" if table else ""
        raise SpecError(f"--law: the artifacts have no law {name!r}; they have {man.law_names}{extra}")
    return name


def _resolve(  # noqa: PLR0913  resolve()'s arguments, after its memo lookup
    man: Manifest, law: str | None, scenario: str | None, ov: dict[str, Any], noise_seed: int | None, force: bool
) -> Resolved:
    law_name = _law(man, law)
    scen_name, raw = _overridden_spec(man, scenario, ov, noise_seed)
    n, m = man.n, man.m
    # 2. the spec's rules
    plant_values = {
        k: float(rules.number(v, f"plant.parameters.{k}")) for k, v in raw["plant"].get("parameters", {}).items()
    }
    c = _controller_values(man, raw["controller"])
    # CONTRACT.md 5.2: a reference (its expressions are compiled: the generated <name>_ref_<scenario>)
    ref_entry = man["scenarios"][scen_name].get("reference")
    theta = np.array([plant_values[e.name[len("plant.") :]] for e in man.parameters if e.name.startswith("plant.")])
    ref0 = _reference_start(man, ref_entry, theta)
    sc = rules.scenario_values(
        scen_name, raw["scenario"][scen_name], n, m, c.x1_ref is not None, ref0, tuple(plant_values)
    )
    law_obj = get_law(law_name)
    if not law_obj.available(c):
        raise SpecError(f"--law {law_name}: the controller table no longer has what the law needs")
    # 3. the design with these numbers
    x0_design = _design_x0(man, sc.x0, theta)  # z = T(x0) with plant.output (CONTRACT.md 5.10)
    values = _parameter_values(man, c, plant_values, _default_x1_ref(x0_design[: n - m], ref_entry, ref0))
    p = _pack(man, values)
    A11, A12, B, cond_B = _blocks(man, np.array(sc.x0, float), p)
    changed = sorted(k for k in ov if k.startswith("plant.") or k in plant_values)
    if changed:  # the spec's symbolic rule "real and finite with these values", numerically (issue 27, cause 3)
        _check_plant_finite(man, changed, np.array(sc.x0, float), p, (A11, A12, B))
    F = np.array(c.F, float)
    P, Q, checks = _design(A11, A12, F, None if c.Q is None else np.array(c.Q, float), None if c.P is None else
                           np.array(c.P, float), _design_P(man, ov, plant_values))  # fmt: skip
    values["P"] = P
    _pack_entry(man, p, "P", P)  # the rest of p is packed already
    _check_input_gain(man, scen_name, B, cond_B)
    if law_obj.table is not None:  # the numeric design rules of the law's own table (e.g. G A12 nonsingular)
        law_obj.check_numeric(c.tables[law_obj.table], A11, A12)
    if ref_entry is not None and not ref_entry["zero"] and ref_entry["check"] != "symbolic" and ov:
        _check_reference(man, sc, theta, A11, A12)
    failed = _failed_checks(man, checks, bool(ov) or noise_seed is not None, force)
    xc0 = _controller_start(man, law_obj, values, sc)
    p_true = _true_parameters(man, p, sc)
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


_SPEC_CONTROLLERS: dict[str, rules.ControllerValues | None] = {}


def _controller_values(man: Manifest, raw: dict[str, Any]) -> rules.ControllerValues:
    """:func:`smcgen.core.rules.controller_values` of the overridden ``[controller]`` table ``raw``.

    Where the overrides changed only numbers of :data:`~smcgen.core.rules.SCALAR_RULES` (``mu``, ``epsilon``, ...;
    every other entry the spec's own object, as :func:`apply_overrides` leaves it) and no law table's default
    reads them: the spec's validated table (validated once per manifest) with just their rules run on the new
    numbers, in the order of ``controller_values``: the same values and the same message as validating the whole
    table (a sweep over gains validated the laws' tables for every run).
    """
    spec = man["spec"]["controller"]
    changed = _changed_numbers(spec, raw)
    if changed:
        with _LOCK:
            hit = _SPEC_CONTROLLERS.get(man.digest, False)
        if hit is False:
            try:
                hit = rules.controller_values(spec, man.n, man.m, REGISTRY)
            except SpecError:  # the spec's own table refused (a hand-made manifest): always the whole rules
                hit = None
            with _LOCK:
                _SPEC_CONTROLLERS[man.digest] = hit
        if isinstance(hit, rules.ControllerValues):
            numbers: dict[str, Any] = {k: rules.SCALAR_RULES[k](raw[k], f"controller.{k}") for k in changed}
            return dataclasses.replace(hit, **numbers)
    return rules.controller_values(raw, man.n, man.m, REGISTRY)


def _changed_numbers(spec: dict[str, Any], raw: dict[str, Any]) -> list[str]:
    """The keys of :data:`~smcgen.core.rules.SCALAR_RULES` (in its order) whose value in ``raw`` is not the spec's,
    where nothing else differs and no law table's default reads them; else ``[]`` (validate the whole table)."""
    if raw.keys() != spec.keys():
        return []
    changed = [k for k in rules.SCALAR_RULES if k in raw and raw[k] is not spec[k]]
    if not changed or any(raw[k] is not spec[k] for k in raw if k not in rules.SCALAR_RULES):
        return []
    for owner in REGISTRY.values():  # a default FromKey("mu") of a key the table does not give reads the new mu
        table = raw.get(owner.table) if owner.table is not None else None
        if isinstance(table, dict) and any(
            isinstance(q.default, FromKey) and q.default.key in changed and q.key not in table for q in owner.params
        ):
            return []
    return changed


def _overridden_spec(
    man: Manifest, scenario: str | None, ov: dict[str, Any], noise_seed: int | None
) -> tuple[str, dict[str, Any]]:
    """The scenario's name and the spec's raw tables with the overrides (and the noise seed) in place."""
    scen_name = scenario if scenario is not None else man.default_scenario
    if scen_name not in man["spec"]["scenario"]:
        raise SpecError(f"--scenario: no scenario named {scen_name!r}; the spec has {man.scenario_names}")
    raw = apply_overrides(man["spec"], ov, scen_name)
    if noise_seed is not None:
        nz = raw["scenario"][scen_name].get("noise")
        if not nz:
            raise SpecError(f"noise seed: scenario {scen_name!r} has no noise table to seed")
        if isinstance(noise_seed, bool) or not isinstance(noise_seed, (int, np.integer)) or noise_seed < 0:
            raise SpecError(f"noise seed: expected a non-negative integer, found {noise_seed!r}")
        nz["seed"] = int(noise_seed)
    return scen_name, raw


def _reference_start(man: Manifest, ref_entry: Any, theta: np.ndarray) -> list[float] | None:
    """x_r(0) of the scenario's reference (CONTRACT.md 5.2): zeros for a zero one, None without a reference."""
    if ref_entry is None:
        return None
    if ref_entry["zero"]:
        return [0.0] * man.n
    r0, _ = man.deserialize(ref_entry["function"])(0.0, theta)
    ref0: list[float] = np.asarray(r0, float).ravel().tolist()
    return ref0


def _parameter_values(
    man: Manifest, c: rules.ControllerValues, plant_values: dict[str, float], default_x1_ref: list[float]
) -> dict[str, Any]:
    """Every parameter by its manifest name (P zero: solved after the blocks are evaluated with these)."""
    n, m = man.n, man.m
    values: dict[str, Any] = {f"plant.{k}": v for k, v in plant_values.items()}
    values.update(
        {
            "F": c.F,
            "gamma": c.gamma,
            "x1_ref": c.x1_ref if c.x1_ref is not None else default_x1_ref,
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
    return values


def _check_input_gain(man: Manifest, scen_name: str, B: np.ndarray, cond_B: float) -> None:
    """B nonsingular: B(x0) by its rcond where it depends on x (CONTRACT.md 5.4), else by its condition number."""
    if man.get("input_gain") == "state-dependent":  # B(x) (CONTRACT.md 5.4): nonsingular at x0
        rc = rcond_1(B)
        if rc < RCOND_MIN:
            raise SpecError(singular_input_gain(scen_name, B, rc))
    elif not (cond_B < 1e12):
        raise SpecError(f"plant.dynamics: expected a nonsingular input matrix B, found B = {B.tolist()} (singular)")


def _failed_checks(man: Manifest, checks: list[DesignCheck], changed: bool, force: bool) -> list[DesignCheck]:
    """The design checks that fail; raises unless forced (or the spec's own numbers were emitted with --force).

    ``changed``: the run has overrides or a noise seed (then the numbers are no longer the spec's own).
    """
    failed = [ch for ch in checks if not ch.passed]
    if not failed:
        return failed
    recorded = {ch.get("name") for ch in man.get("checks", []) if not ch.get("passed", True)}
    # the spec's own numbers, emitted with --force: the manifest says so and loading warns
    spec_forced = bool(man.get("forced")) and not changed
    if not (force or (spec_forced and {f.name for f in failed} <= recorded)):
        lines = "; ".join(f"{ch.name} {ch.equation}: {ch.detail}" for ch in failed)
        raise VerificationError(
            f"the design fails {len(failed)} check(s) with these numbers, nothing run: {lines} "
            "(use --force to run anyway; summary.json will say so)"
        )
    return failed


def _controller_start(man: Manifest, law_obj: Law, values: dict[str, Any], sc: rules.ScenarioValues) -> np.ndarray:
    """The controller's initial state: the law's, then z-hat = 0 and started = 0 with [observer] (CONTRACT.md 5.10)."""
    n, m = man.n, man.m
    xc0 = np.array(law_obj.initial_state(m, values), float)
    if man.get("observer") is not None:  # CONTRACT.md 5.10: z-hat = 0 and started = 0 after the law's state
        xc0 = np.concatenate([xc0, np.zeros(n + 1)])
        if sc.u_max is not None or sc.du_max is not None:
            key = "u_max" if sc.u_max is not None else "du_max"
            raise SpecError(f"scenario.{key}: actuator limits are not supported with [observer] (yet)")
    return xc0


def _true_parameters(man: Manifest, p: np.ndarray, sc: rules.ScenarioValues) -> np.ndarray | None:
    """CONTRACT.md 5.8: the model's parameters with the true plant's values in their place (None: the model's)."""
    if not sc.true_plant:
        return None
    p_true = p.copy()
    for k, v in sc.true_plant:
        _pack_entry(man, p_true, f"plant.{k}", v)
    p_true.flags.writeable = False
    return p_true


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
