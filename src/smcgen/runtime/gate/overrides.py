"""The gate's first step (docs/gate.md): ``--set`` parsed and the overrides applied to a copy of the spec's
content, structural keys refused; :func:`smcgen.runtime.gate.resolve` then validates the result by the spec's own
rules."""

from __future__ import annotations

import difflib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from ...core import rules
from ...core.errors import SpecError
from ...laws import REGISTRY

#: scenario keys an override may set (the rest are expressions: structural)
SCENARIO_OVERRIDES = (
    "t_final", "dt", "x0", "noise", "noise.power", "noise.sample_time", "noise.seed", "plant_substeps",
    "u_max", "du_max", "delay", "actuator_tau",
)  # fmt: skip


#: controller keys that are structure baked into the generated code
STRUCTURAL = {"exponent": "the exponents a/b are part of the generated code", "law": "choose the law with --law"}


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


@dataclass(frozen=True)
class _Target:
    """The copy an override writes into: its controller table, plant parameters and ``[scenario.<scenario>]``."""

    raw: dict[str, Any]  # the spec content as given (for the known keys of an error message)
    scenario: str
    ctrl: dict[str, Any]
    params: dict[str, Any]
    scen: dict[str, Any]
    tables: dict[str, Any]  # each law's table name -> the law


def apply_overrides(raw: dict[str, Any], overrides: Mapping[str, Any], scenario: str) -> dict[str, Any]:
    """A copy of the spec content ``raw`` with ``overrides`` applied to it and to ``[scenario.<scenario>]``.

    Raises :class:`SpecError` for an unknown or structural key (nothing is validated here:
    :func:`resolve` then runs the spec's rules on the result).
    """
    out = _writable_copy(raw, scenario)
    target = _Target(
        raw=raw,
        scenario=scenario,
        ctrl=out["controller"],
        params=out["plant"].setdefault("parameters", {}),
        scen=out["scenario"][scenario],
        tables=_law_tables(),
    )
    _refuse_aliases(overrides, target.params)
    for key, given in overrides.items():
        if not isinstance(key, str):
            raise SpecError(f"override: expected a key as in the spec (a string), found {key!r}")
        value = _plain(given)
        path = key.split(".")
        if path[0] == "controller" and len(path) > 1:
            path = path[1:]
        _apply_one(target, key, path, value)
    return out


def _writable_copy(raw: dict[str, Any], scenario: str) -> dict[str, Any]:
    """A copy of the tables an override may change; the rest is shared (read only).

    A sweep resolves thousands of runs and a deep copy of the whole spec was a fifth of its time.
    """
    out = dict(raw)
    out["controller"] = dict(raw["controller"])  # its sub-tables copied when an override writes into them
    out["plant"] = dict(raw["plant"])
    if "parameters" in raw["plant"]:
        out["plant"]["parameters"] = dict(raw["plant"]["parameters"])
    out["scenario"] = dict(raw["scenario"])
    if scenario in raw["scenario"]:
        out["scenario"][scenario] = _copy_plain(raw["scenario"][scenario])
    return out


def _apply_one(t: _Target, key: str, path: list[str], value: Any) -> None:
    """One override (``path``: its key split at the dots, ``controller.`` dropped) written into the copy."""
    head = path[0]
    setter = _SETTERS.get(head)
    if setter is not None:
        setter(t, key, path, value)
    elif head in t.tables:
        _set_law_key(t, key, path, value)
    elif len(path) == 1 and head in STRUCTURAL:
        raise SpecError(f"{key}: structural ({STRUCTURAL[head]}); edit the spec")
    elif len(path) == 1 and head in rules.CONTROLLER_KEYS:
        _set_controller_key(t, head, value)
    elif len(path) == 1 and head in t.params:
        t.params[head] = value  # a plant parameter by its bare name (no controller key has it)
    else:
        known = _known_keys(t.raw)
        close = difflib.get_close_matches(key, known, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise SpecError(f"{key}: not a key of this spec{hint}; expected one of {known}")


def _plant_parameter(t: _Target, key: str, path: list[str]) -> str:
    """The parameter ``plant.<name>`` or ``true_plant.<name>`` names; refused unless the plant has it."""
    if len(path) != 2 or path[1] not in t.params:
        raise SpecError(
            f"{key}: the plant has no parameter {'.'.join(path[1:])!r}; its parameters are {sorted(t.params)}"
        )
    return path[1]


def _set_plant(t: _Target, key: str, path: list[str], value: Any) -> None:
    t.params[_plant_parameter(t, key, path)] = value


def _set_true_plant(t: _Target, key: str, path: list[str], value: Any) -> None:
    """CONTRACT.md 5.8: a parameter of the simulated plant alone."""
    name = _plant_parameter(t, key, path)
    true = t.scen.get("true_plant", {})
    t.scen["true_plant"] = dict(true) if isinstance(true, dict) else {}
    t.scen["true_plant"][name] = value


def _set_scenario(t: _Target, key: str, path: list[str], value: Any) -> None:
    sub = ".".join(path[1:])
    if sub not in SCENARIO_OVERRIDES:
        what = "is an expression: part of the generated code" if sub in ("disturbance", "reference") else ""
        hint = f" ({sub} {what}; edit the spec)" if what else ""
        raise SpecError(f"{key}: not a scenario key that can be set{hint}; expected one of {list(SCENARIO_OVERRIDES)}")
    if path[1] == "noise" and len(path) == 3:
        noise = t.scen.setdefault("noise", {})
        if not isinstance(noise, dict):
            raise SpecError(f"scenario.{t.scenario}.noise: expected a table, found {rules.show(noise)}")
        noise[path[2]] = value
    else:
        t.scen[path[1]] = value


#: the overrides by their first key that are not the controller's: a setter each
_SETTERS: dict[str, Callable[[_Target, str, list[str], Any], None]] = {
    "plant": _set_plant,
    "true_plant": _set_true_plant,
    "scenario": _set_scenario,
}


def _set_law_key(t: _Target, key: str, path: list[str], value: Any) -> None:
    """A key of a law's own table ``[controller.<table>]`` (its structural keys refused)."""
    head = path[0]
    owner = t.tables[head]
    table = t.ctrl.get(head)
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
    table = t.ctrl[head] = dict(table)
    table[path[1]] = value


def _set_controller_key(t: _Target, head: str, value: Any) -> None:
    """A key of ``[controller]``; P and F where (3) ties them to the spec's Q or P are refused."""
    if head == "P" and "Q" in t.ctrl:
        raise SpecError("P: derived from (3) with the spec's Q, never set; override Q or F instead")
    if head == "F" and "P" in t.ctrl:
        raise SpecError(
            "F: the spec gives P, which (3) ties to F: F cannot change without it; give Q in the spec instead of P"
        )
    t.ctrl[head] = value
