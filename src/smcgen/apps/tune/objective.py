"""The objective of ``smcgen tune``: metrics of a run, the expression language, the settle rule (issue 22)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from smcgen import SimulationResult, SpecError

#: the metrics an objective may use, in the order of the objective function's inputs
METRICS = (
    "iae",
    "ise",
    "control_energy",
    "control_total_variation",
    "peak_abs_u",
    "final_error",
    "reach_time",
    "switch_time",
    "guard_events",
    "guard_episodes",
    "iae_scaled",  # issue 22: dt sum_k sum_i |e_k,i| / scale_i (no mixed units; Problem._scales)
)
#: the metrics the gradient method differentiates (the others are piecewise constant in the gains), in the
#: order of the AD horizon's outputs
SMOOTH_METRICS = (*METRICS[:6], "iae_scaled")
ALIASES = {"tv": "control_total_variation"}
#: issue 22 / CONTRACT.md 5.9: the error integral with each state in units of its scale (the contract's
#: iae / iae_0 adds the states' numbers as they are: radians to volts); the baseline still scores 2
DEFAULT_OBJECTIVE = "iae_scaled / iae_scaled_0 + control_total_variation / tv_0"
#: the summary keys kept of each run (besides the metrics), for tune.json
NOMINAL_KEYS = (
    "status",
    "verdict",  # CONTRACT.md 5.9
    "reach_time",
    "switch_time",
    "final_state",
    "final_error",
    "max_abs_sigma_after_switch",
    "guard_events",
    "guard_episodes",
    "iae",
    "ise",
    "control_energy",
    "control_total_variation",
    "peak_abs_u",
)


@dataclass(frozen=True)
class Objective:
    """An objective expression compiled to a CasADi function ``(m[K], m0[K]) -> J`` (K = len(METRICS))."""

    text: str
    used: tuple[str, ...]
    function: Any = field(repr=False)  # casadi.Function

    @property
    def smooth(self) -> bool:
        """Uses only metrics with a useful derivative (:data:`SMOOTH_METRICS`)."""
        return all(u in SMOOTH_METRICS for u in self.used)

    def __call__(self, m: Sequence[float] | np.ndarray, m0: Sequence[float] | np.ndarray) -> float:
        with np.errstate(all="ignore"):
            return float(self.function(np.asarray(m, float), np.asarray(m0, float)))


def parse_objective(text: str | None) -> Objective:
    """The objective ``text`` (default :data:`DEFAULT_OBJECTIVE`) in the spec's expression language.

    Names: each metric of :data:`METRICS`, ``<metric>_0`` (its baseline on the same draw), ``tv``
    and ``tv_0`` (control_total_variation).  Raises :class:`SpecError` naming ``--objective``.
    """
    import sympy

    from smcgen import parse_expr, to_casadi

    text = DEFAULT_OBJECTIVE if text is None else text
    names: dict[str, Any] = {}
    for k in METRICS:
        names[k] = sympy.Symbol(k, real=True)
        names[f"{k}_0"] = sympy.Symbol(f"{k}_0", real=True)
    for alias, k in ALIASES.items():
        names[alias], names[f"{alias}_0"] = names[k], names[f"{k}_0"]
    expr = parse_expr(text, names, where="--objective")
    m, m0 = ca.SX.sym("m", len(METRICS)), ca.SX.sym("m0", len(METRICS))
    memo: dict[Any, Any] = {}
    for i, k in enumerate(METRICS):
        memo[names[k]], memo[names[f"{k}_0"]] = m[i], m0[i]
    value = to_casadi(expr, memo) if expr.free_symbols else ca.SX(float(expr))
    used = tuple(k for k in METRICS if {names[k], names[f"{k}_0"]} & expr.free_symbols)
    if not used:
        raise SpecError(f"--objective: {text!r} uses no metric; expected an expression of {list(METRICS)}")
    fn = ca.Function("tune_objective", [m, m0], [ca.SX(value)], ["m", "m0"], ["J"])
    return Objective(text, used, fn)


def run_metrics(res: SimulationResult, scales: Sequence[float] | None = None) -> dict[str, Any]:
    """What a tuning run keeps (module level: it pickles to sweep workers): :data:`NOMINAL_KEYS`.

    With ``scales`` (issue 22: no mixed units) also ``iae_scaled`` = dt sum_k sum_i |e_k,i| / scale_i, each
    state in units of its scale (:meth:`Problem._scales` says which scales).
    """
    s = res.summary()
    fe = s.get("final_error")
    fs = fe if fe is not None else s["final_state"]
    vals = [math.nan if v is None else float(v) for v in np.atleast_1d(np.asarray(fs, dtype=object))]
    out = {k: s.get(k) for k in NOMINAL_KEYS if k != "final_error"}
    out["final_error"] = float(np.linalg.norm(vals))
    out["t_final"] = float(len(res.t) * res.dt) if res.ok else None
    if scales is not None and out.get("iae") is not None:
        out["iae_scaled"] = float(res.dt * (np.abs(res.error) / np.asarray(scales, float)).sum())
    return out


def settle_rule(M: np.ndarray, rows: Sequence[dict[str, Any]], baseline: Sequence[dict[str, Any]]) -> np.ndarray:
    """Issue 22: a draw on which the baseline settles and the candidate does not counts as failed (NaN metrics).

    So the objective (inf where a draw failed) never rewards a design that does not do its job; a draw on
    which the baseline does not settle either is scored by its metrics alone.
    """
    M = np.array(M, float)
    for j, (r, b) in enumerate(zip(rows, baseline, strict=True)):
        if b.get("verdict") == "settled" and r.get("verdict") != "settled":
            M[j] = np.nan
    return M


def metric_vector(row: dict[str, Any], t_final: float) -> np.ndarray:
    """The run's :data:`METRICS` (reach and switch times: t_final where null); NaN if the run is not ok."""
    if row.get("status") != "ok":
        return np.full(len(METRICS), np.nan)
    out = []
    for k in METRICS:
        v = row.get(k)
        if v is None and k in ("reach_time", "switch_time"):
            v = t_final
        out.append(math.nan if v is None else float(v))
    return np.array(out)


def nominal_summary(row: dict[str, Any]) -> dict[str, Any]:
    return {k: row.get(k) for k in NOMINAL_KEYS}
