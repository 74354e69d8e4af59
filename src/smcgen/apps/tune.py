"""``smcgen tune``: gains chosen by optimisation through the generated closed loop (CONTRACT.md 5.6, issue 16).

What is tuned, and how (docs/tune.md has the study on the paper plant):

* **Variables** are numbers of the design by their spec keys (``mu``, ``Gamma``, ``epsilon``, ``F``,
  ``gamma``, ``omega``, ``va0``, ``boundary_layer``, ``super_twisting.k1``, ...), each with optional
  bounds ``NAME=LO:HI`` (per entry for a vector or a matrix).  Every candidate is a set of
  overrides that goes through the gate (:mod:`smcgen.gate`: the spec's rules, the design checks,
  P re-solved from (3)).  The optimisers work on a reparametrisation that no candidate can leave
  the rules with: a positive (or non-negative) number by its logarithm, ``switch_fraction`` by its
  logit, and F, where m = 1 and n - m <= 2, through the coefficients of the characteristic
  polynomial of A11 - A12 F (affine in F for one input; all positive is Hurwitz for degree <= 2),
  by their logarithms.  Any other F is tuned entry by entry, and a candidate that fails a design
  check is an evaluation error for the solver (never simulated: refused by the gate, or NaN in the
  gradient method, where P > 0 from (3) is checked in the graph).
* **The objective** is an expression of the run metrics (:data:`METRICS`) in the spec's expression
  language (:func:`smcgen.expr.parse_expr`, a whitelist: nothing is evaluated as Python), where
  ``M_0`` is the baseline's value of metric M *on the same draw* (so the objective of every draw is
  normalised by its paired baseline run, and the default :data:`DEFAULT_OBJECTIVE` scores exactly 2
  at the baseline); ``tv`` is ``control_total_variation``; ``reach_time`` and ``switch_time`` are
  the run's t_final where null; ``final_error`` is the Euclidean norm of x_N.  It is averaged over
  the scenarios and, with ``samples``, over Monte Carlo draws (initial state, disturbance amplitude
  and frequency, noise seeds; :func:`smcgen.apps.sweep.monte_carlo_runs`, seed 0).
* **derivative-free** (the default): CMA-ES (a small NumPy implementation) in the box of the
  reparametrised variables, each generation's candidates evaluated in parallel batches through
  :func:`smcgen.apps.sweep.sweep` (local processes, or any executor: a Dask client too).  It tunes
  the controller as the spec has it (sgn included) and any objective (reach times too).
* **gradient**: IPOPT (shipped with CasADi) with the gradient from CasADi's automatic
  differentiation of the whole horizon: the serialized step of the manifest rolled with
  ``mapaccum``, the parameter vector built from the variables in the graph, P(F) solved from (3)
  in the graph (vec(P) from (I kron Acl^T + Acl^T kron I) vec(P) = -vec(Q)), the metrics and the
  objective.  sgn has no useful derivative (zero almost everywhere): where the spec uses sgn the
  problem is tuned with tanh(sigma / delta), delta = epsilon / 2 of the spec (the spec's
  ``boundary_layer`` where it already uses sat or tanh), tuned.toml carries that switching, and
  the sgn result of the tuned gains is reported beside it (``sign`` in tune.json).  The mode
  switch of (22) and the guard stay discrete: the gradient is that of the piecewise-smooth
  objective between switches.  Objectives with reach_time, switch_time or guard counts are
  refused (use derivative-free).
* **Output** (:func:`write_tune`): ``tuned.toml`` (the spec text with the tuned values, checked by
  re-reading it), ``tune.json`` (the schema of CONTRACT.md 5.6, plus a few keys documented in
  docs/tune.md), ``convergence.png``; and a held-out evaluation: the objective of baseline and
  tuned values on draws not used for tuning (seed ``samples``; with noise seeds the held-out seeds
  start after the tuning ones), normalised by the paired held-out baseline runs.

Nothing here prints but :func:`run_cli` (the command's report, as ``smcgen sweep``'s): progress goes through
tqdm, messages through ``logging`` (``smcgen.apps.tune``).
"""

from __future__ import annotations

import copy
import functools
import io
import json
import logging
import math
import os
import re
import time
import tomllib
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import casadi as ca
import numpy as np

from smcgen.apps.sweep import local_executor, max_workers, monte_carlo_runs, sweep
from smcgen.errors import SimulationError, SmcgenIOError, SpecError, VerificationError
from smcgen.files import atomic_write, json_safe
from smcgen.laws import REGISTRY, get_law
from smcgen.runtime import Artifacts
from smcgen.simulator import SimulationResult

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = [
    "DEFAULT_OBJECTIVE",
    "METHODS",
    "METRICS",
    "SMOOTH_METRICS",
    "Objective",
    "Problem",
    "TuneResult",
    "Variable",
    "convergence_figure",
    "parse_objective",
    "parse_vary",
    "run_cli",
    "tune",
    "tuned_spec_text",
    "write_tune",
]

log = logging.getLogger(__name__)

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
METHODS = ("derivative-free", "gradient")
#: default bounds of a positive variable: its baseline divided and multiplied by this factor
BOUND_FACTOR = 100.0
#: default bounds of switch_fraction
FRACTION_BOUNDS = (0.01, 0.99)
#: boundary layer of tanh where the spec uses sgn (gradient method): this fraction of the spec's epsilon
BOUNDARY_LAYER_FRACTION = 0.5
#: variables by domain: "positive" and "nonneg" are tuned by their logarithm, "fraction" by its logit
DOMAINS = {
    "mu": "positive",
    "epsilon": "positive",
    "omega": "positive",
    "v_max": "positive",
    "boundary_layer": "positive",
    "Gamma": "nonneg",
    "va0": "nonneg",
    "v": "nonneg",
    "gamma": "nonneg",
    "switch_fraction": "fraction",
    "F": "matrix",
    # each law's scalar table keys by their rule (smcgen.laws: reference.eta, super_twisting.k1, ...)
    **{
        law.key(q.key): {"positives": "positive"}.get(q.kind, q.kind)
        for law in REGISTRY.values()
        for q in law.params
        if q.role != "structural" and q.kind in ("positive", "positives", "nonneg")
    },
}
#: keys that set the initial controller state only (not an entry of p)
INITIAL_STATE_KEYS = ("va0", *(law.key(q.key) for law in REGISTRY.values() for q in law.params if q.role == "initial"))
#: the surface's numbers every law reads
SURFACE_KEYS = ("F", "gamma", "boundary_layer")
#: relative margin of the quasi-sliding-band condition (candidates; IPOPT's constraint uses BAND_MARGIN_IPOPT)
BAND_MARGIN = 1e-3
BAND_MARGIN_IPOPT = 0.05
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


# --------------------------------------------------------------------------- the objective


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

    from smcgen.expr import parse_expr
    from smcgen.to_casadi import to_casadi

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


# --------------------------------------------------------------------------- variables


def _interval(text: str, what: str) -> tuple[float, float]:
    parts = text.split(":")
    if len(parts) != 2:
        raise SpecError(f"{what}: expected LO:HI, found {text!r}")
    try:
        lo, hi = float(parts[0]), float(parts[1])
    except ValueError:
        raise SpecError(f"{what}: expected LO:HI with numbers, found {text!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise SpecError(f"{what}: expected finite numbers with LO < HI, found {text!r}")
    return lo, hi


def parse_vary(items: Sequence[str] | str) -> dict[str, tuple[float, float] | None]:
    """``--vary NAME[=LO:HI][,NAME[=LO:HI]...]`` (one string or several) -> {name: bounds or None}."""
    out: dict[str, tuple[float, float] | None] = {}
    for item in [items] if isinstance(items, str) else items:
        for raw_part in item.split(","):
            part = raw_part.strip()
            name, sep, iv = part.partition("=")
            name = name.strip()
            if name.startswith("controller."):
                name = name[len("controller.") :]
            if not name:
                raise SpecError(f"--vary: expected NAME[=LO:HI][,NAME[=LO:HI]...], found {item!r}")
            if name in out:
                raise SpecError(f"--vary {name}: given twice")
            out[name] = _interval(iv.strip(), f"--vary {part}") if sep else None
    if not out:
        raise SpecError("--vary: expected at least one NAME")
    return out


def _logit(p: np.ndarray) -> np.ndarray:
    return np.log(p / (1 - p))


def _coefficients(A11: np.ndarray, A12: np.ndarray, F: np.ndarray) -> np.ndarray:
    """The coefficients c of det(sI - A11 + A12 F) = s^r + c_1 s^(r-1) + ... (r <= 2)."""
    Acl = A11 - A12 @ F
    if Acl.shape[0] == 1:
        return np.array([-Acl[0, 0]])
    return np.array([-np.trace(Acl), np.linalg.det(Acl)])


#: P from (3) in double precision must be this close to the exact P (relative, Frobenius), with margin under
#: the 1e-12 of the design assumption p_solves_3 of ``smcgen verify`` / ``generate`` (the gate accepts 1e-9)
P_EXACT_TOLERANCE = 5e-13


def _fraction_solve(A: list[list[Any]], b: list[Any]) -> list[Any] | None:
    """Gaussian elimination in exact rational arithmetic (``fractions.Fraction``); None if singular."""
    n = len(b)
    M = [[*row, rhs] for row, rhs in zip(A, b, strict=True)]
    for c in range(n):
        piv = next((r for r in range(c, n) if M[r][c] != 0), None)
        if piv is None:
            return None
        M[c], M[piv] = M[piv], M[c]
        for r in range(n):
            if r != c and M[r][c] != 0:
                f = M[r][c] / M[c][c]
                M[r] = [a - f * bb for a, bb in zip(M[r], M[c], strict=True)]
    return [M[i][n] / M[i][i] for i in range(n)]


def p_exact_error(A11: np.ndarray, A12: np.ndarray, F: np.ndarray, Q: np.ndarray, P: np.ndarray) -> float:
    """Relative (Frobenius) distance of ``P`` from the exact solution of (3) with the numbers as written (decimal).

    The numbers are read as the exact rationals of their shortest decimal form, as ``smcgen verify``
    reads a spec; ``inf`` where (3) is singular.
    """
    from fractions import Fraction

    def q(v: float) -> Fraction:
        return Fraction(repr(float(v)))

    r = A11.shape[0]
    Acl = [
        [q(A11[i, j]) - sum((q(A12[i, k]) * q(F[k, j]) for k in range(A12.shape[1])), Fraction(0)) for j in range(r)]
        for i in range(r)
    ]
    # vec(Acl^T P + P Acl) = (I kron Acl^T + Acl^T kron I) vec(P), column-major vec: P[i, j] at j * r + i
    K = [[Fraction(0)] * (r * r) for _ in range(r * r)]
    for i in range(r):
        for j in range(r):
            row = j * r + i
            for k in range(r):
                K[row][j * r + k] += Acl[k][i]  # (Acl^T P)[i, j] = sum_k Acl[k, i] P[k, j]
                K[row][k * r + i] += Acl[k][j]  # (P Acl)[i, j] = sum_k P[i, k] Acl[k, j]
    sol = _fraction_solve(K, [-q(Q[i, j]) for j in range(r) for i in range(r)])
    if sol is None:
        return math.inf
    num = sum((Fraction(float(P[i, j])) - sol[j * r + i]) ** 2 for i in range(r) for j in range(r))
    den = sum(v**2 for v in sol)
    if den == 0 or not np.all(np.isfinite(P)):
        return math.inf
    return math.sqrt(float(num / den))


@dataclass
class Variable:
    """One tuned number of the design and its reparametrisation theta (see the module docstring).

    ``kind``: "log" (a positive number: theta = log value), "logit" (in (0, 1)), "hurwitz" (F with
    m = 1, r <= 2: theta = log of the coefficients of the characteristic polynomial of A11 - A12 F,
    affine in F: c = c0 + M vec(F)), "direct" (F entry by entry).
    """

    name: str
    kind: str
    shape: tuple[int, ...]
    baseline: Any
    bounds: tuple[float, float] | None
    lower: np.ndarray
    upper: np.ndarray
    start: np.ndarray
    c0: np.ndarray | None = None
    M: np.ndarray | None = None
    exact_box: bool = True

    @property
    def size(self) -> int:
        return len(self.lower)

    def flat(self, theta: np.ndarray) -> np.ndarray:
        """The value's entries (row-major) at ``theta``."""
        theta = np.asarray(theta, float)
        if self.kind == "log":
            return np.exp(theta)
        if self.kind == "logit":
            return 1 / (1 + np.exp(-theta))
        if self.kind == "hurwitz":
            assert self.c0 is not None and self.M is not None
            return np.asarray(np.linalg.solve(self.M, np.exp(theta) - self.c0), float)
        return theta.copy()

    def flat_ca(self, theta: Any) -> Any:
        """:meth:`flat` in CasADi."""
        if self.kind == "log":
            return ca.exp(theta)
        if self.kind == "logit":
            return 1 / (1 + ca.exp(-theta))
        if self.kind == "hurwitz":
            assert self.c0 is not None and self.M is not None
            return ca.mtimes(ca.DM(np.linalg.inv(self.M)), ca.exp(theta) - ca.DM(self.c0))
        return theta

    def value(self, theta: np.ndarray) -> Any:
        """The value as an override (a number, a list, a matrix as nested lists)."""
        f = self.flat(theta)
        if not self.shape:
            return float(f[0])
        if len(self.shape) == 1:
            return [float(v) for v in f]
        return [[float(v) for v in row] for row in f.reshape(self.shape)]

    def feasible(self, theta: np.ndarray) -> bool:
        """Within the bounds of the value (only the box of a "hurwitz" F that is not exact can fail)."""
        if self.exact_box or self.bounds is None:
            return True
        f = self.flat(theta)
        lo, hi = self.bounds
        return bool(np.all(f >= lo - 1e-12 * abs(lo)) and np.all(f <= hi + 1e-12 * abs(hi)))

    def at_bound(self, theta: np.ndarray) -> list[str | None]:
        """Per coordinate of theta: "lower" or "upper" where it sits on its bound (within 1e-3 of the box)."""
        tol = 1e-3 * np.maximum(self.upper - self.lower, 1e-300)
        th = np.asarray(theta, float)
        return [
            "lower" if t - lo <= e else "upper" if hi - t <= e else None
            for t, lo, hi, e in zip(th, self.lower, self.upper, tol, strict=True)
        ]

    def describe(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "bounds": list(self.bounds) if self.bounds is not None else None,
            "parametrisation": {
                "log": "log(value)",
                "logit": "log(value / (1 - value))",
                "hurwitz": "log of the coefficients of det(sI - A11 + A12 F)",
                "direct": "the entries of F (a candidate that fails a design check is an evaluation error)",
            }[self.kind],
            "theta_bounds": [self.lower.tolist(), self.upper.tolist()],
        }


def _log_variable(
    name: str, kind: str, shape: tuple[int, ...], base: Any, bounds: tuple[float, float] | None
) -> Variable:
    flat = np.atleast_1d(np.asarray(base, float)).ravel()
    if kind == "fraction":
        if np.any(flat <= 0) or np.any(flat >= 1):
            raise SpecError(
                f"--vary {name}: the spec's value {base!r} is not inside (0, 1); {name} is tuned through its logit "
                "(give the spec a value strictly between 0 and 1)"
            )
        lo, hi = bounds if bounds is not None else FRACTION_BOUNDS
        if not 0 < lo < hi < 1:
            raise SpecError(f"--vary {name}={lo:g}:{hi:g}: expected 0 < LO < HI < 1 ({name} is a fraction)")
        lower, upper = np.full(flat.size, _logit(np.array(lo))), np.full(flat.size, _logit(np.array(hi)))
        start = np.clip(_logit(flat), lower, upper)
        return Variable(name, "logit", shape, base, bounds, lower, upper, start)
    if np.any(flat <= 0):
        what = "positive" if kind == "positive" else "non-negative, and tuned as positive"
        raise SpecError(
            f"--vary {name}: the spec's value {base!r} is not > 0; {name} is {what} and tuned through its logarithm "
            "(give the spec a positive value to start from)"
        )
    if bounds is not None:
        lo, hi = bounds
        if not lo > 0:
            raise SpecError(
                f"--vary {name}={lo:g}:{hi:g}: expected 0 < LO < HI ({name} is tuned as a positive number, through "
                "its logarithm)"
            )
        lower, upper = np.full(flat.size, math.log(lo)), np.full(flat.size, math.log(hi))
    else:
        lower, upper = np.log(flat / BOUND_FACTOR), np.log(flat * BOUND_FACTOR)
    start = np.clip(np.log(flat), lower, upper)
    return Variable(name, "log", shape, base, bounds, lower, upper, start)


def _F_variable(
    name: str, F: np.ndarray, A11: np.ndarray, A12: np.ndarray, bounds: tuple[float, float] | None
) -> Variable:
    m, r = F.shape
    if m == 1 and r <= 2:
        c0 = _coefficients(A11, A12, np.zeros((1, r)))
        M = np.column_stack([_coefficients(A11, A12, np.eye(r)[j : j + 1]) - c0 for j in range(r)])
        if abs(np.linalg.det(M)) < 1e-12 * max(1.0, float(np.abs(M).max())) ** r:
            raise SpecError(f"--vary {name}: (A11, A12) is not controllable: F cannot place the poles")
        cb = _coefficients(A11, A12, F)
        if np.any(cb <= 0):
            raise SpecError(f"--vary {name}: the spec's F does not make A11 - A12 F Hurwitz")
        exact = bool(np.all((np.abs(M) > 0).sum(axis=0) == 1) and np.all((np.abs(M) > 0).sum(axis=1) == 1))
        if bounds is not None:
            lo, hi = bounds
            # the range of each coefficient over the box of F (interval arithmetic on c = c0 + M f)
            cmin = c0 + np.minimum(M * lo, M * hi).sum(axis=1)
            cmax = c0 + np.maximum(M * lo, M * hi).sum(axis=1)
            if np.any(cmax <= 0):
                raise SpecError(
                    f"--vary {name}={lo:g}:{hi:g}: no F in this box makes A11 - A12 F Hurwitz (the coefficients of "
                    "its characteristic polynomial cannot all be positive)"
                )
            floor = np.maximum(cmin, cmax * 1e-9)
            lower, upper = np.log(floor), np.log(cmax)
        else:
            lower, upper = np.log(cb / BOUND_FACTOR), np.log(cb * BOUND_FACTOR)
        start = np.clip(np.log(cb), lower, upper)
        return Variable(name, "hurwitz", F.shape, F.tolist(), bounds, lower, upper, start, c0=c0, M=M, exact_box=exact)
    flat = F.ravel()
    if bounds is not None:
        lower, upper = np.full(flat.size, bounds[0]), np.full(flat.size, bounds[1])
    else:
        width = np.maximum(10 * np.abs(flat), 1.0)
        lower, upper = flat - width, flat + width
    return Variable(name, "direct", F.shape, F.tolist(), bounds, lower, upper, np.clip(flat, lower, upper))


# --------------------------------------------------------------------------- runs and metrics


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


def _metric_vector(row: dict[str, Any], t_final: float) -> np.ndarray:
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


def _nominal(row: dict[str, Any]) -> dict[str, Any]:
    return {k: row.get(k) for k in NOMINAL_KEYS}


# --------------------------------------------------------------------------- the problem


class Problem:
    """A tuning problem: the variables, the objective, the draws and their baseline runs.

    Built by :meth:`build` (every input checked first: :class:`SpecError` before anything runs).
    ``theta`` is the vector of all variables' reparametrised coordinates, in ``variables`` order.
    Use as a context manager (or call :meth:`close`) to shut its process pool down.
    """

    def __init__(self) -> None:
        self.art: Artifacts
        self.law: str
        self.scenarios: list[str]
        self.variables: list[Variable]
        self.objective: Objective
        self.fixed: dict[str, Any]
        self.spec_switching: str
        self.switching: dict[str, Any]
        self.draw_settings: dict[str, Any]
        self.draws: list[dict[str, Any]]
        self.t_final: dict[str, float]
        self.scales: tuple[float, ...] | None = None  # each state's scale in iae (issue 22; Problem._scales)
        self.worst_case = False  # the objective of the worst draw instead of the mean (robust tuning)
        self.baseline_overrides: dict[str, Any]
        self.baseline_rows: list[dict[str, Any]]
        self.baseline_M: np.ndarray
        self.A11: np.ndarray
        self.A12: np.ndarray
        self.Q: np.ndarray
        self.base_values: dict[str, Any]
        self.band: list[tuple[float, float]]
        self.workers: int
        self.progress = False
        self._executor: Any = None
        self._own_executor = False
        self.simulations = 0

    # ------------------------------------------------------------------ construction
    @classmethod
    def build(
        cls,
        art: Artifacts,
        vary: dict[str, tuple[float, float] | None] | Sequence[str] | str,
        *,
        objective: str | None = None,
        scenarios: Sequence[str] | None = None,
        law: str | None = None,
        samples: int = 0,
        x0_spread: float = 0.0,
        amplitude: tuple[float, float] | None = None,
        frequency: tuple[float, float] | None = None,
        noise_seeds: bool = False,
        true_plant: dict[str, tuple[float, float]] | None = None,
        worst_case: bool = False,
        method: str = "derivative-free",
        overrides: dict[str, Any] | None = None,
        workers: int | None = None,
        executor: Any = None,
        progress: bool = False,
    ) -> Problem:
        """Check every input, draw the Monte Carlo runs and simulate the baseline on each.

        ``overrides`` are fixed numbers of every run (e.g. ``{"scenario.t_final": 2.0}``), written
        into tuned.toml too.  ``workers`` (default: all cores; 1: this process) or ``executor``
        (any ``concurrent.futures.Executor``, or a Dask client) run the simulations.
        """
        self = cls()
        self.art = art
        self.progress = progress
        if method not in METHODS:
            raise SpecError(f"--method: expected one of {list(METHODS)}, found {method!r}")
        if isinstance(samples, bool) or not isinstance(samples, int) or samples < 0:
            raise SpecError(f"--samples: expected a positive integer, found {samples!r}")
        if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
            raise SpecError(f"--workers: expected a positive integer, found {workers!r}")
        vary_d = vary if isinstance(vary, dict) else parse_vary(vary)
        # issue 22: robust tuning over true-plant draws (CONTRACT.md 5.8), the mean or the worst draw
        true_plant = dict(true_plant or {})
        if true_plant and not samples:
            raise SpecError("--true-plant: draws of the plant need --samples N (N >= 1)")
        if true_plant and method == "gradient":
            raise SpecError(
                "--true-plant: the gradient method differentiates the model's own step; use --method derivative-free"
            )
        self.worst_case = bool(worst_case)
        self.objective = parse_objective(objective)
        if method == "gradient" and not self.objective.smooth:
            bad = [u for u in self.objective.used if u not in SMOOTH_METRICS]
            raise SpecError(
                f"--objective: {', '.join(bad)} is piecewise constant in the gains (no useful derivative); "
                "use --method derivative-free, or an objective of " + ", ".join(SMOOTH_METRICS)
            )
        self.law = art.resolve(law).law
        names = list(scenarios) if scenarios else [art.manifest.default_scenario]
        if len(set(names)) != len(names):
            raise SpecError(f"--scenario: a scenario is given twice in {names}")
        self.scenarios = [art.scenario(s)["name"] for s in names]
        self.fixed = dict(overrides or {})
        for key in self.fixed:
            if key.split(".")[-1] in vary_d or key in vary_d:
                raise SpecError(f"overrides: {key} is also a tuned variable")
        rv0 = art.resolve(self.law, self.scenarios[0], self.fixed)  # the rules on the fixed numbers
        self.spec_switching = rv0.controller.switching
        self.switching = {}
        if method == "gradient" and self.spec_switching == "sign":
            eps = rv0.controller.epsilon
            if eps is None:
                raise SpecError(
                    "--method gradient: the spec uses sgn, which has no useful derivative, and has no epsilon to "
                    'state a boundary layer from; write switching = "tanh" and boundary_layer = DELTA in the spec'
                )
            self.switching = {"switching": "tanh", "boundary_layer": BOUNDARY_LAYER_FRACTION * float(eps)}
        elif method == "gradient" and self.spec_switching == "sat":
            log.info("--method gradient: the spec's sat switching is differentiable almost everywhere; tuned as it is")
        elif method == "gradient" and self.spec_switching == "implicit":
            log.info(
                "--method gradient: the implicit multiplier sigma / max(|sigma|, dt K) is Lipschitz and smooth off "
                "|sigma| = dt K (docs/tune.md); tuned as it is"
            )
        self.fixed.update(self.switching)
        rv0 = art.resolve(self.law, self.scenarios[0], self.fixed)  # with the switching that is tuned
        for s in self.scenarios[1:]:
            art.resolve(self.law, s, self.fixed)
        blocks = art.function(f"{art.name}_blocks")
        r, m = art.n - art.m, art.m
        self.A11, self.A12 = (
            np.array(M, float).reshape(shape)
            for M, shape in zip(blocks(np.array(rv0.scenario.x0), rv0.p)[:2], ((r, r), (r, m)), strict=True)
        )
        self.Q = np.asarray(rv0.Q, float)
        self.variables = self._variables(vary_d, rv0)
        self.base_values = dict(rv0.values)
        self.band = self._band_terms() if {"mu", "epsilon"} & set(vary_d) else []
        self.baseline_overrides = {v.name: v.baseline for v in self.variables}
        # every value of the variables at the ends of their boxes must pass the spec's rules
        for v in self.variables:
            for th in (v.lower, v.upper):
                try:
                    art.resolve(self.law, self.scenarios[0], {**self.fixed, v.name: v.value(th)}, force=True)
                except SpecError as exc:
                    raise SpecError(f"--vary {v.name}: the bounds break a rule: {exc}") from None
        self.t_final = {s: art.resolve(self.law, s, self.fixed).scenario.t_final for s in self.scenarios}
        self.scales = self._scales(rv0)
        self.draw_settings = {
            "samples": samples,
            "seed": 0,
            "x0_spread": x0_spread,
            "amplitude": list(amplitude) if amplitude is not None else None,
            "frequency": list(frequency) if frequency is not None else None,
            "noise_seeds": bool(noise_seeds),
            "scenarios": list(self.scenarios),
            "true_plant": {k: list(v) for k, v in true_plant.items()},
            "worst_case": self.worst_case,
        }
        self.draws = self.make_draws(samples, 0)
        self.workers = min(workers or os.cpu_count() or 1, max_workers())
        if executor is not None:
            self._executor = executor
        elif self.workers > 1:
            # sweep's pool: at most the usable cores, its workers die with this process (docs/engines.md)
            self._executor = local_executor(self.workers)
            self._own_executor = True
        try:
            self.baseline_rows = self.run(self.baseline_overrides, self.draws)
            self.baseline_M = np.array(
                [_metric_vector(r, self.t_final[d["scenario"]]) for r, d in zip(self.baseline_rows, self.draws)]
            )
            settled = sum(r.get("verdict") == "settled" for r in self.baseline_rows)
            if not settled:
                log.warning(
                    "tune: the baseline settles on none of the %d tuning draws (CONTRACT.md 5.9 verdicts); "
                    "the objective scores them by their metrics alone",
                    len(self.draws),
                )
            failed = [i for i, r in enumerate(self.baseline_rows) if r.get("status") != "ok"]
            if failed:
                k = failed[0]
                raise SimulationError(
                    f"the baseline run of draw {k} ({self.draws[k]}) {self.baseline_rows[k]['status']}"
                )
            j0 = self.objective_of(self.baseline_M)
            if not math.isfinite(j0):
                raise SpecError(
                    f"--objective: {self.objective.text!r} is not a finite number at the baseline (a metric that is "
                    "0 at the baseline in a denominator?)"
                )
        except BaseException:
            self.close()
            raise
        return self

    def _scales(self, rv: Any) -> tuple[float, ...]:
        """Each state's scale for ``iae`` (issue 22): ``[plant] scales``, else the state's peak |error| in the
        baseline's nominal run of the first scenario (1 for a state that stays at 0)."""
        if rv.scales is not None:
            return tuple(float(v) for v in rv.scales)
        from smcgen.simulator import simulate

        res = simulate(self.art, self.scenarios[0], self.law, overrides={**self.fixed, **self.baseline_overrides})
        E = np.vstack([res.error, res.final_error])
        peak = np.max(np.abs(np.where(np.isfinite(E), E, 0.0)), axis=0)
        return tuple(float(v) if v > 0 else 1.0 for v in peak)

    def _variables(self, vary: dict[str, tuple[float, float] | None], rv: Any) -> list[Variable]:
        art, law = self.art, self.law
        entry = art.law_entry(law)
        usable = set(SURFACE_KEYS) | set(entry["parameters"])
        for k in INITIAL_STATE_KEYS:  # those that set this law's initial controller state
            v0 = rv.values.get(k)
            if isinstance(v0, (int, float)):
                other = art.resolve(law, self.scenarios[0], {**self.fixed, k: 2 * v0 + 1}, force=True).xc0
                if not np.array_equal(other, rv.xc0):
                    usable.add(k)
        usable = {k for k in usable if k in DOMAINS}
        if rv.controller.switching == "sign":
            usable.discard("boundary_layer")
        tunable = sorted(usable, key=str.lower)
        out = []
        for name, bounds in vary.items():
            if name not in DOMAINS or name not in usable:
                raise SpecError(f"--vary {name}: {self._why_not(name, law)}; tunable here: {tunable}")
            base = rv.values[name]
            if name == "F":
                try:
                    art.resolve(law, self.scenarios[0], {**self.fixed, "F": base}, force=True)
                except SpecError as exc:
                    raise SpecError(f"--vary F: {exc}") from None
                out.append(_F_variable(name, np.array(base, float), self.A11, self.A12, bounds))
            else:
                shape: tuple[int, ...] = () if np.ndim(base) == 0 else (len(base),)
                out.append(_log_variable(name, DOMAINS[name], shape, base, bounds))
        return out

    def _why_not(self, name: str, law: str) -> str:
        """Why ``name`` cannot be tuned: the gate's message for a key the spec lacks, or the reason."""
        from smcgen.gate import apply_overrides

        if name in DOMAINS:
            return "switching 'sign' does not use it" if name == "boundary_layer" else f"law {law!r} does not use it"
        try:
            apply_overrides(self.art.manifest.spec, {name: 0}, self.scenarios[0])
        except SpecError as exc:
            return str(exc).split("; expected")[0].removeprefix(f"{name}: ")
        reasons = {
            "P": "derived from (3) with Q (tune F)",
            "Q": "the weight of (3), not a gain (tune F)",
            "x1_ref": "the scale of (6), not a gain",
            "switching": "a choice, not a number",
            "guard": "a choice, not a number",
        }
        if name.startswith("scenario."):
            return "a number of the scenario, not of the controller"
        if name.startswith("plant.") or name in self.art.manifest.spec["plant"].get("parameters", {}):
            return "a plant parameter, not a number of the controller"
        return reasons.get(name, "not a tunable number of the design")

    # ------------------------------------------------------------------ theta
    @property
    def lower(self) -> np.ndarray:
        return np.concatenate([v.lower for v in self.variables])

    @property
    def upper(self) -> np.ndarray:
        return np.concatenate([v.upper for v in self.variables])

    @property
    def start(self) -> np.ndarray:
        """theta of the spec's values (clipped into the bounds)."""
        return np.concatenate([v.start for v in self.variables])

    def split(self, theta: np.ndarray) -> Iterator[tuple[Variable, np.ndarray]]:
        i = 0
        for v in self.variables:
            yield v, np.asarray(theta[i : i + v.size], float)
            i += v.size

    def values(self, theta: np.ndarray) -> dict[str, Any]:
        """The variables' values at ``theta``, as overrides."""
        return {v.name: v.value(th) for v, th in self.split(theta)}

    def feasible(self, theta: np.ndarray) -> bool:
        """Within the bounds, the barrier phase can hold at the sample time, and (where F varies) P of (3)
        is as accurate as ``smcgen generate`` requires."""
        if not all(v.feasible(th) for v, th in self.split(theta)):
            return False
        values = self.values(theta)
        return self.band_ok(values) and self.design_ok(values)

    def _band_terms(self) -> list[tuple[float, float]]:
        """(dt, max |w|) of every scenario of the spec, for the quasi-sliding band (laws adaptive, barrier).

        max |w| as ``smcgen verify`` takes it: over t_k and the half steps, the Euclidean norm over channels.
        """
        from smcgen.fused import disturbance_grid

        if get_law(self.law).quasi_sliding not in ("switch", "barrier_phase"):  # no barrier phase: no band to hold
            return []
        grid = disturbance_grid(self.art)
        scenario_keys = {k: v for k, v in self.fixed.items() if k.startswith("scenario.")}
        other = {k: v for k, v in self.fixed.items() if k not in scenario_keys}
        out = []
        for name in self.art.manifest.scenario_names:
            ov = self.fixed if name in self.scenarios else other
            rv = self.art.resolve(self.law, name, ov)
            sc = rv.scenario
            W3 = grid.grid(self.art.scenario(name)["function"], sc.steps, sc.dt, theta=rv.theta)
            m = self.art.m
            W = max(float(np.linalg.norm(W3[:, j * m : (j + 1) * m], axis=1).max()) for j in range(3))
            out.append((sc.dt, W))
        return out

    def band_ok(self, values: dict[str, Any], margin: float = BAND_MARGIN) -> bool:
        """``smcgen verify``'s quasi_sliding_band: b = dt (b / (epsilon - b) + mu + |w|) has a root b < epsilon.

        It has one iff epsilon >= dt (1 + sqrt(mu + |w|))^2 (the maximum of b - dt (b / (epsilon - b) + mu + |w|)
        over b, at b = epsilon - sqrt(dt epsilon), is (sqrt(epsilon) - sqrt(dt))^2 - dt (mu + |w|)).
        """
        if not self.band:
            return True
        mu = float(values.get("mu", self.base_values["mu"]))
        eps = float(values.get("epsilon", self.base_values["epsilon"]))
        return all(eps >= (1 + margin) * dt * (1 + math.sqrt(mu + W)) ** 2 for dt, W in self.band)

    def design_ok(self, values: dict[str, Any]) -> bool:
        """The gate accepts ``values`` and P of (3) is within :data:`P_EXACT_TOLERANCE` of the exact P.

        The second is the design assumption p_solves_3 of ``smcgen verify`` (1e-12): the gate accepts a
        residual of 1e-9, so an ill-conditioned F could pass the gate and yet not ``generate``.
        """
        if "F" not in values:
            return True
        try:
            rv = self.art.resolve(self.law, self.scenarios[0], {**self.fixed, **values})
        except (SpecError, VerificationError):
            return False
        err = p_exact_error(self.A11, self.A12, np.array(values["F"], float), self.Q, np.asarray(rv.P, float))
        return err <= P_EXACT_TOLERANCE

    # ------------------------------------------------------------------ draws and simulations
    def make_draws(self, samples: int, seed: int) -> list[dict[str, Any]]:
        """The runs of every scenario (without overrides): its nominal run, or ``samples`` Monte Carlo draws."""
        ds = self.draw_settings
        out: list[dict[str, Any]] = []
        for s in self.scenarios:
            if samples:
                amp, freq = ds["amplitude"], ds["frequency"]
                runs = monte_carlo_runs(
                    self.art,
                    samples,
                    seed=seed,
                    scenario=s,
                    x0_spread=ds["x0_spread"],
                    amplitude=tuple(amp) if amp is not None else None,
                    frequency=tuple(freq) if freq is not None else None,
                    noise_seeds=ds["noise_seeds"],
                    vary={f"true_plant.{k}": (float(v[0]), float(v[1])) for k, v in ds.get("true_plant", {}).items()},
                )
            else:
                runs = [{}]
            out.extend({**r, "scenario": s} for r in runs)
        return out

    def run(self, values: dict[str, Any], draws: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
        """The metrics of the runs ``draws`` with the variables at ``values`` (through the gate, via sweep)."""
        return self.run_many([values], draws)[0]

    def run_many(
        self, candidates: Sequence[dict[str, Any]], draws: Sequence[dict[str, Any]]
    ) -> list[list[dict[str, Any]]]:
        """:meth:`run` of several candidates in one parallel batch."""
        # a draw's own overrides (true-plant draws) under the fixed numbers and the candidate's
        runs = [{**d, "overrides": {**d.get("overrides", {}), **self.fixed, **c}} for c in candidates for d in draws]
        if not runs:
            return [[] for _ in candidates]
        rows = sweep(
            self.art,
            runs,
            law=self.law,
            engine="fused",
            executor=self._executor,
            workers=1 if self._executor is None else self.workers,
            metrics=functools.partial(run_metrics, scales=self.scales),
            progress=False,
        )
        self.simulations += len(runs)
        D = len(draws)
        return [rows[i * D : (i + 1) * D] for i in range(len(candidates))]

    def objective_of(self, M: np.ndarray, M0: np.ndarray | None = None) -> float:
        """Mean over the draws of the objective of metrics ``M`` (rows: draws) against their baselines ``M0``."""
        M0 = self.baseline_M if M0 is None else M0
        if np.isnan(M).any():
            return math.inf
        vals = [self.objective(m, m0) for m, m0 in zip(M, M0, strict=True)]
        j = float(np.max(vals) if self.worst_case else np.mean(vals))
        return j if math.isfinite(j) else math.inf

    def evaluate(self, thetas: Sequence[np.ndarray]) -> list[float]:
        """The objective at each theta (simulated; ``inf`` for a candidate refused by a check or that failed)."""
        ok = [i for i, th in enumerate(thetas) if self.feasible(th)]
        out = [math.inf] * len(thetas)
        results = self.run_many([self.values(thetas[i]) for i in ok], self.draws)
        for i, rows in zip(ok, results, strict=True):
            M = np.array([_metric_vector(r, self.t_final[d["scenario"]]) for r, d in zip(rows, self.draws)])
            out[i] = self.objective_of(settle_rule(M, rows, self.baseline_rows))
        return out

    def nominal(self, values: dict[str, Any], extra: dict[str, Any] | None = None) -> dict[str, dict[str, Any]]:
        """The nominal (undrawn) run of each scenario with ``values``: :data:`NOMINAL_KEYS` by scenario."""
        saved = self.fixed
        try:
            if extra is not None:
                self.fixed = {**self.fixed, **extra}
            rows = self.run(values, [{"scenario": s} for s in self.scenarios])
        finally:
            self.fixed = saved
        return {s: _nominal(r) for s, r in zip(self.scenarios, rows, strict=True)}

    def close(self) -> None:
        if self._own_executor and self._executor is not None:
            self._executor.shutdown(wait=True, cancel_futures=True)
        self._executor = None
        self._own_executor = False

    def __enter__(self) -> Problem:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ the gradient method
    def ad(self, threads: int | None = None) -> AdObjective:
        """The objective on the tuning draws as a CasADi graph of theta (for the gradient method)."""
        return AdObjective(self, threads=threads or self.workers)


# --------------------------------------------------------------------------- automatic differentiation


def lyapunov_P(A11: np.ndarray, A12: np.ndarray, F: Any, Q: np.ndarray) -> Any:
    """P of (3), Acl^T P + P Acl = -Q with Acl = A11 - A12 F, solved in CasADi (F symbolic), symmetrised.

    vec(P) from (I kron Acl^T + Acl^T kron I) vec(P) = -vec(Q) (column-major vec).
    """
    r = A11.shape[0]
    Acl = ca.DM(A11) - ca.mtimes(ca.DM(A12), F)
    eye = ca.DM.eye(r)
    K = ca.kron(eye, Acl.T) + ca.kron(Acl.T, eye)
    P = ca.reshape(ca.solve(K, -ca.vec(ca.DM(Q))), r, r)
    return 0.5 * (P + P.T)


class AdObjective:
    """The tuning objective of a :class:`Problem` as a differentiable CasADi function of theta.

    Per draw: the parameter vector p(theta) (the draw's p from the gate with the variables'
    entries replaced, and P(F) from (3) where F varies), the initial controller state, the
    disturbance grid and noise of the draw; the horizon is the manifest's serialized step
    rolled with ``mapaccum`` (MX), its metrics (:data:`SMOOTH_METRICS`) and the objective
    against the draw's baseline metrics; the mean over the draws.  A P that is not positive
    definite (A11 - A12 F not Hurwitz) makes the objective NaN: an evaluation error for IPOPT.

    At construction the p and xc0 it builds are checked against the gate's at the start and
    at a perturbed theta (P re-solved by the gate's SciPy solver): a mismatch is a bug.
    """

    def __init__(self, problem: Problem, threads: int = 1) -> None:
        self.problem = pb = problem
        art = pb.art
        man = art.manifest
        step = man.deserialize(art.law_entry(pb.law)["step"])
        n, m = art.n, art.m
        r = n - m
        nth = self.theta_size = len(pb.lower)
        theta = ca.MX.sym("theta", nth)
        layout = {e.name: e for e in man.parameters}
        npar = man.n_params
        keep = np.ones(npar)
        scatter: list[tuple[int, Any]] = []
        xc_terms: list[tuple[str, Any, float]] = []
        rv0 = art.resolve(pb.law, pb.scenarios[0], {**pb.fixed, **pb.baseline_overrides})
        i = 0
        F_expr = None
        for v in pb.variables:
            vals = v.flat_ca(theta[i : i + v.size])
            i += v.size
            if v.name == "F":
                F_expr = ca.reshape(vals, v.shape[1], v.shape[0]).T  # row-major entries -> m x r
            if v.name in layout:
                e = layout[v.name]
                for j in range(e.size):
                    keep[e.offset + j] = 0
                    scatter.append((e.offset + j, vals[j]))
            elif v.name in INITIAL_STATE_KEYS:
                xc_terms.append((v.name, vals[0], float(v.baseline)))
        self.Q = np.asarray(rv0.Q, float)
        self.P_fn = None
        if F_expr is not None:
            A11, A12 = pb.A11, pb.A12
            P = lyapunov_P(A11, A12, F_expr, self.Q)
            self.P_fn = ca.Function("tune_P", [theta], [P])
            e = layout["P"]
            iu = np.triu_indices(r)
            for j, (a, b) in enumerate(zip(*iu, strict=True)):
                keep[e.offset + j] = 0
                scatter.append((e.offset + j, P[int(a), int(b)]))
            minors = [ca.det(P[:k, :k]) for k in range(1, r + 1)]
            pd = minors[0] > 0
            for mn in minors[1:]:
                pd = ca.logic_and(pd, mn > 0)
        else:
            pd = ca.MX(1)
        rows = [s[0] for s in scatter]
        S = ca.DM(ca.Sparsity.triplet(npar, len(rows), rows, list(range(len(rows)))), 1.0)
        delta = ca.mtimes(S, ca.vertcat(*[s[1] for s in scatter])) if scatter else ca.MX.zeros(npar)
        self.p_fn = ca.Function("tune_p", [theta], [delta])
        self.keep = keep
        # the initial controller state: affine in the initial-state keys (checked against the gate)
        self.xc_slopes: dict[str, np.ndarray] = {}
        for name, _, base in xc_terms:
            xa = art.resolve(pb.law, pb.scenarios[0], {**pb.fixed, **pb.baseline_overrides, name: base}).xc0
            xb = art.resolve(pb.law, pb.scenarios[0], {**pb.fixed, **pb.baseline_overrides, name: 2 * base}).xc0
            self.xc_slopes[name] = (np.asarray(xb) - np.asarray(xa)) / base
        self.xc_fn = ca.Function(
            "tune_xc",
            [theta],
            [sum((ca.DM(self.xc_slopes[nm]) * (val - base) for nm, val, base in xc_terms), ca.MX.zeros(len(rv0.xc0)))],
        )
        # per draw: p (from the gate, with the draw's x0 and noise seed), xc0, disturbance grid, noise
        from smcgen.fused import disturbance_grid, scaling
        from smcgen.simulator import band_limited_noise

        grid = disturbance_grid(art)
        groups: dict[tuple[int, float], list[int]] = {}
        self.data: list[dict[str, Any]] = []
        for k, d in enumerate(pb.draws):
            rv = art.resolve(
                pb.law,
                d["scenario"],
                {**pb.fixed, **pb.baseline_overrides},
                x0=d.get("x0"),
                noise_seed=d.get("noise_seed"),
            )
            sc = rv.scenario
            N, dt = sc.steps, sc.dt
            amp = scaling(d.get("disturbance_amplitude", 1.0), m, "disturbance amplitude")
            freq = scaling(d.get("disturbance_frequency", 1.0), m, "disturbance frequency")
            W3 = grid.grid(art.scenario(sc.name)["function"], N, dt, amp, freq, theta=rv.theta)
            if sc.noise is None:
                NZ = np.zeros((N, n))
            else:
                NZ = band_limited_noise(N, n, dt, sc.noise.power, sc.noise.sample_time, sc.noise.seed)
            self.data.append(
                {
                    "p": np.asarray(rv.p, float),
                    "x0": np.asarray(sc.x0, float),
                    "xc0": np.asarray(rv.xc0),
                    "W": W3,
                    "NZ": NZ,
                }
            )
            groups.setdefault((N, dt), []).append(k)
        self.groups = groups
        self._check(theta_fn_inputs=pb.start)
        # the graph: theta -> per-draw metrics -> objective
        J: Any = 0
        p_delta = self.p_fn(theta)
        xc_delta = self.xc_fn(theta)
        self.metric_fns: dict[tuple[int, float], Any] = {}
        metrics_all = []
        for (N, dt), idx in groups.items():
            H = _horizon(step, n, m, N, dt, pb.scales)
            self.metric_fns[(N, dt)] = H
            D = len(idx)
            Hmap = H.map(D, "thread", max(1, min(threads, D))) if D > 1 else H
            PB = np.column_stack([self.data[k]["p"] * keep for k in idx])
            X0 = np.column_stack([self.data[k]["x0"] for k in idx])
            XC0 = np.column_stack([self.data[k]["xc0"] for k in idx])
            W = np.hstack([self.data[k]["W"].T for k in idx])
            NZ = np.hstack([self.data[k]["NZ"].T for k in idx])
            Mg = Hmap(
                ca.DM(PB) + ca.repmat(p_delta, 1, D),
                ca.DM(X0),
                ca.DM(XC0) + ca.repmat(xc_delta, 1, D),
                ca.DM(W),
                ca.DM(NZ),
            )
            K0 = len(METRICS) - len(SMOOTH_METRICS)
            full = ca.vertcat(Mg[:6, :], ca.MX.zeros(K0, D), Mg[6:, :])  # in the order of METRICS
            M0 = ca.DM(np.nan_to_num(pb.baseline_M[idx].T, nan=0.0))
            obj = pb.objective.function.map(D) if D > 1 else pb.objective.function
            J = J + ca.sum2(obj(full, M0))
            metrics_all.append((idx, Mg))
        J = J / len(pb.draws)
        J = ca.if_else(pd, J, np.nan)
        self.theta = theta
        self.J = J
        self.f = ca.Function("tune_J", [theta], [J])
        self.fg = ca.Function("tune_J_grad", [theta], [J, ca.gradient(J, theta)])
        order = [k for idx, _ in metrics_all for k in idx]
        Mcat = ca.horzcat(*[Mg for _, Mg in metrics_all])
        self._order = order
        self.metrics_fn = ca.Function("tune_metrics", [theta], [Mcat])

    def _check(self, theta_fn_inputs: np.ndarray) -> None:
        """p and xc0 built here equal the gate's (P re-solved by SciPy) at theta and at a perturbed theta."""
        pb = self.problem
        for th0 in (
            theta_fn_inputs,
            theta_fn_inputs + 0.05 * (pb.upper - pb.lower) * np.linspace(0.3, 1.0, len(pb.lower)),
        ):
            th = np.clip(th0, pb.lower, pb.upper)
            if not pb.feasible(th):
                continue
            vals = pb.values(th)
            d = pb.draws[0]
            try:
                rv = pb.art.resolve(
                    pb.law, d["scenario"], {**pb.fixed, **vals}, x0=d.get("x0"), noise_seed=d.get("noise_seed")
                )
            except VerificationError:
                continue
            p_ad = self.data[0]["p"] * self.keep + np.asarray(self.p_fn(th)).ravel()
            xc_ad = self.data[0]["xc0"] + np.asarray(self.xc_fn(th)).ravel()
            err = float(np.max(np.abs(p_ad - rv.p) / (1 + np.abs(rv.p))))
            if err > 1e-9 or not np.allclose(xc_ad, rv.xc0, rtol=1e-12, atol=1e-12):
                raise RuntimeError(
                    f"tune: the parameter vector built for the gradient differs from the gate's by {err:.3g} "
                    "(a bug in smcgen.apps.tune)"
                )

    def P(self, theta: np.ndarray) -> np.ndarray:
        """P(F(theta)) solved from (3) in CasADi (only where F varies)."""
        if self.P_fn is None:
            raise ValueError("F is not a tuned variable")
        return np.asarray(self.P_fn(np.asarray(theta, float)))

    def value(self, theta: np.ndarray) -> float:
        return float(self.f(np.asarray(theta, float)))

    def value_and_gradient(self, theta: np.ndarray) -> tuple[float, np.ndarray]:
        J, g = self.fg(np.asarray(theta, float))
        return float(J), np.asarray(g, float).ravel()

    def metrics(self, theta: np.ndarray) -> np.ndarray:
        """The :data:`SMOOTH_METRICS` of every draw at theta (rows: draws, in the problem's order)."""
        Mcat = np.asarray(self.metrics_fn(np.asarray(theta, float))).T
        out = np.empty_like(Mcat)
        out[self._order] = Mcat
        return out


def _horizon(step: Any, n: int, m: int, N: int, dt: float, scales: Sequence[float] | None = None) -> Any:
    """``(p, x0, xc0, W[3m x N], NZ[n x N]) -> SMOOTH_METRICS`` of one run of N samples (MX, mapaccum)."""
    acc = step.mapaccum(f"tune_acc_{N}", N, 2, {"base": 10})
    p = ca.MX.sym("p", step.size1_in(2))
    x0 = ca.MX.sym("x0", n)
    xc0 = ca.MX.sym("xc0", step.size1_in(1))
    W = ca.MX.sym("W", step.size1_in(3), N)
    NZ = ca.MX.sym("NZ", n, N)
    X, _, LOG = acc(x0, xc0, ca.repmat(p, 1, N), W, NZ, ca.repmat(dt, 1, N))
    Xk = ca.horzcat(x0, X[:, : N - 1]) if N > 1 else x0
    U = LOG[:m, :]
    iae = dt * ca.sum1(ca.sum2(ca.fabs(Xk)))
    sc = ca.DM(list(scales) if scales is not None else [1.0] * n)
    iae_scaled = dt * ca.sum1(ca.sum2(ca.fabs(Xk) / ca.repmat(sc, 1, N)))
    ise = dt * ca.sum1(ca.sum2(Xk * Xk))
    energy = dt * ca.sum1(ca.sum2(U * U))
    tv = ca.sum1(ca.sum2(ca.fabs(U[:, 1:] - U[:, : N - 1]))) if N > 1 else ca.MX(0)
    peak = ca.mmax(ca.fabs(U))
    final = ca.norm_2(X[:, N - 1])
    return ca.Function(
        f"tune_horizon_{N}",
        [p, x0, xc0, W, NZ],
        [ca.vertcat(iae, ise, energy, tv, peak, final, iae_scaled)],
        ["p", "x0", "xc0", "W", "NZ"],
        ["metrics"],
    )


# --------------------------------------------------------------------------- the optimisers


@dataclass
class _Trace:
    """The optimiser's history: (evaluations so far, objective, best so far) and theta per point."""

    points: list[tuple[int, float, float]] = field(default_factory=list)
    thetas: list[np.ndarray] = field(default_factory=list)
    best: float = math.inf
    best_theta: np.ndarray | None = None

    def add(self, evaluations: int, f: float, theta: np.ndarray) -> None:
        th = np.array(theta, float)
        if f < self.best:
            self.best, self.best_theta = f, th
        self.points.append((evaluations, f, self.best))
        self.thetas.append(th)

    def ranked(self) -> list[np.ndarray]:
        """Distinct thetas with a finite objective, best first."""
        order = sorted((f, i) for i, (_, f, _) in enumerate(self.points) if math.isfinite(f))
        seen: set[bytes] = set()
        out = []
        for _, i in order:
            key = self.thetas[i].tobytes()
            if key not in seen:
                seen.add(key)
                out.append(self.thetas[i])
        return out


def _reflect(z: np.ndarray) -> np.ndarray:
    """Mirror into [0, 1] (a box constraint handling that keeps the distribution's shape)."""
    z = np.mod(z, 2.0)
    return np.where(z > 1, 2 - z, z)


def _cmaes(
    f: Callable[[list[np.ndarray]], list[float]],
    z0: np.ndarray,
    budget: int,
    *,
    sigma0: float = 0.2,
    seed: int = 0,
    popsize: int | None = None,
    trace: _Trace,
    to_theta: Callable[[np.ndarray], np.ndarray],
    bar: Any = None,
) -> str:
    """(mu/mu_w, lambda)-CMA-ES (Hansen's tutorial, 2016) in the unit box; returns why it stopped."""
    d = len(z0)
    rng = np.random.default_rng(seed)
    lam = popsize or 4 + int(3 * math.log(d))
    mu = lam // 2
    w = math.log(mu + 0.5) - np.log(np.arange(1, mu + 1))
    w /= w.sum()
    mueff = 1 / float((w**2).sum())
    cc = (4 + mueff / d) / (d + 4 + 2 * mueff / d)
    cs = (mueff + 2) / (d + mueff + 5)
    c1 = 2 / ((d + 1.3) ** 2 + mueff)
    cmu = min(1 - c1, 2 * (mueff - 2 + 1 / mueff) / ((d + 2) ** 2 + mueff))
    damps = 1 + 2 * max(0.0, math.sqrt((mueff - 1) / (d + 1)) - 1) + cs
    chin = math.sqrt(d) * (1 - 1 / (4 * d) + 1 / (21 * d * d))
    mean, sigma = np.array(z0, float), sigma0
    C, pc, ps = np.eye(d), np.zeros(d), np.zeros(d)
    evals = 0
    f0 = f([mean])[0]
    evals += 1
    trace.add(evals, f0, to_theta(mean))
    if bar is not None:
        bar.update(1)
    gen = 0
    stall = 0
    while evals + lam <= budget:
        gen += 1
        vals, vecs = np.linalg.eigh(C)
        vals = np.maximum(vals, 1e-20)
        Dm = np.sqrt(vals)
        arz = rng.standard_normal((lam, d))
        ary = arz @ (vecs * Dm).T
        X = _reflect(mean + sigma * ary)
        Y = (X - mean) / sigma  # the repaired steps
        fs = f(list(X))
        for x, fx in zip(X, fs, strict=True):
            evals += 1
            trace.add(evals, fx, to_theta(x))
        if bar is not None:
            bar.update(lam)
        order = np.argsort(np.where(np.isfinite(fs), fs, np.inf), kind="stable")
        if not np.isfinite(fs[order[0]]):
            sigma *= 0.5  # every candidate was an evaluation error: look closer to the mean
            continue
        old = mean
        sel = order[:mu]
        yw = w @ Y[sel]
        mean = old + sigma * yw
        Cinvsqrt = (vecs / Dm) @ vecs.T
        ps = (1 - cs) * ps + math.sqrt(cs * (2 - cs) * mueff) * (Cinvsqrt @ yw)
        hsig = float(np.linalg.norm(ps) / math.sqrt(1 - (1 - cs) ** (2 * gen)) / chin < 1.4 + 2 / (d + 1))
        pc = (1 - cc) * pc + hsig * math.sqrt(cc * (2 - cc) * mueff) * yw
        rank_mu = (Y[sel].T * w) @ Y[sel]
        C = (1 - c1 - cmu) * C + c1 * (np.outer(pc, pc) + (1 - hsig) * cc * (2 - cc) * C) + cmu * rank_mu
        C = 0.5 * (C + C.T)
        sigma *= math.exp((cs / damps) * (np.linalg.norm(ps) / chin - 1))
        sigma = min(sigma, 1.0)
        if sigma * float(np.sqrt(vals.max())) < 1e-5:
            return "converged (step size below 1e-5 of the box)"
        recent = [p[2] for p in trace.points[-(20 * lam) :]]
        stall = stall + 1 if recent and recent[0] - recent[-1] <= 1e-9 * abs(recent[-1]) else 0
        if gen > 20 and len(trace.points) > 20 * lam and stall > 20:
            return "converged (no improvement in 20 generations)"
    return f"budget of {budget} evaluations reached"


class _IterationRecorder(ca.Callback):
    """IPOPT's iteration callback: records x and f of every iteration."""

    def __init__(self, nx: int, ng: int) -> None:
        ca.Callback.__init__(self)
        self.nx, self.ng = nx, ng
        self.history: list[tuple[float, np.ndarray]] = []
        self.construct("tune_iterations", {})

    def get_n_in(self) -> int:
        return int(ca.nlpsol_n_out())

    def get_n_out(self) -> int:
        return 1

    def get_name_in(self, i: int) -> str:
        return str(ca.nlpsol_out(i))

    def get_name_out(self, i: int) -> str:
        return "ret"

    def get_sparsity_in(self, i: int) -> Any:
        name = ca.nlpsol_out(i)
        if name == "f":
            return ca.Sparsity.scalar()
        if name in ("x", "lam_x"):
            return ca.Sparsity.dense(self.nx)
        if name in ("g", "lam_g"):
            return ca.Sparsity.dense(self.ng)
        return ca.Sparsity(0, 0)

    def eval(self, arg: Any) -> Any:
        self.history.append((float(arg[1]), np.asarray(arg[0], float).ravel()))
        return [0]


def _ipopt(
    ad: AdObjective, z0: np.ndarray, lo: np.ndarray, hi: np.ndarray, max_iter: int
) -> tuple[np.ndarray, dict[str, Any], list[tuple[float, np.ndarray]]]:
    """IPOPT (L-BFGS Hessian) on z in [0, 1]^d with theta = lo + z (hi - lo); the F-box where it is not exact."""
    pb = ad.problem
    d = len(z0)
    z = ca.MX.sym("z", d)
    theta = ca.DM(lo) + z * ca.DM(hi - lo)
    J = ad.f(theta)
    g, lbg, ubg = [], [], []
    i = 0
    for v in pb.variables:
        if not v.exact_box and v.bounds is not None:
            g.append(v.flat_ca(theta[i : i + v.size]))
            lbg += [v.bounds[0]] * v.size
            ubg += [v.bounds[1]] * v.size
        i += v.size
    if pb.band:
        vals: dict[str, Any] = {}
        i = 0
        for v in pb.variables:
            if v.name in ("mu", "epsilon"):
                vals[v.name] = v.flat_ca(theta[i : i + v.size])
            i += v.size
        mu = vals.get("mu", float(pb.base_values["mu"]))
        eps = vals.get("epsilon", float(pb.base_values["epsilon"]))
        for dt, W in pb.band:  # the quasi-sliding band of smcgen verify, with a margin (see Problem.band_ok)
            g.append(eps - (1 + BAND_MARGIN_IPOPT) * dt * (1 + ca.sqrt(mu + W)) ** 2)
            lbg.append(0.0)
            ubg.append(math.inf)
    gg = ca.vertcat(*g) if g else ca.MX(0, 1)
    rec = _IterationRecorder(d, gg.size1())
    opts: dict[str, Any] = {
        "ipopt.hessian_approximation": "limited-memory",
        "ipopt.max_iter": int(max_iter),
        "ipopt.tol": 1e-6,
        "ipopt.acceptable_tol": 1e-4,
        "ipopt.acceptable_iter": 5,
        "ipopt.print_level": 0,
        "ipopt.sb": "yes",
        "print_time": False,
        "show_eval_warnings": False,  # a NaN candidate is an evaluation error IPOPT handles, not news
        "iteration_callback": rec,
    }
    nlp: dict[str, Any] = {"x": z, "f": J, "g": gg}
    solver = ca.nlpsol("tune_ipopt", "ipopt", nlp, opts)
    res = solver(x0=z0, lbx=np.zeros(d), ubx=np.ones(d), lbg=lbg, ubg=ubg)
    stats = dict(solver.stats())
    info = {
        "return_status": stats.get("return_status"),
        "iterations": int(stats.get("iter_count", 0)),
        "objective_evaluations": int(stats.get("n_call_nlp_f", 0)),
        "gradient_evaluations": int(stats.get("n_call_nlp_grad_f", 0)),
    }
    return np.asarray(res["x"], float).ravel(), info, rec.history


# --------------------------------------------------------------------------- tune


@dataclass
class TuneResult:
    """What :func:`tune` found; :meth:`as_json` is tune.json (CONTRACT.md 5.6)."""

    problem: Problem = field(repr=False)
    method: str
    theta: np.ndarray
    tuned: dict[str, Any]
    baseline_objective: float
    tuned_objective: float
    baseline_metrics: dict[str, dict[str, Any]]
    tuned_metrics: dict[str, dict[str, Any]]
    heldout: dict[str, Any]
    evaluations: int
    wall_s: float
    history: list[tuple[int, float, float]]
    solver: dict[str, Any]
    sign: dict[str, Any] | None = None
    verify: dict[str, Any] | None = None

    @property
    def overrides(self) -> dict[str, Any]:
        """Everything tuned.toml changes in the spec: the tuned values, the switching, fixed numbers."""
        return {**self.problem.fixed, **self.tuned}

    def as_json(self) -> dict[str, Any]:
        pb = self.problem
        variables = []
        for v, th in pb.split(self.theta):
            variables.append({**v.describe(), "baseline": v.baseline, "tuned": v.value(th), "at_bound": v.at_bound(th)})
        out: dict[str, Any] = {
            "variables": variables,
            "method": self.method,
            "objective": pb.objective.text,
            "draws": {**pb.draw_settings, "runs": len(pb.draws)},
            "baseline": {"objective": self.baseline_objective, "metrics": self.baseline_metrics},
            "tuned": {"objective": self.tuned_objective, "metrics": self.tuned_metrics},
            "heldout": self.heldout,
            "evaluations": self.evaluations,
            "wall_s": self.wall_s,
            "law": pb.law,
            "switching": {
                "spec": pb.spec_switching,
                "tuned": pb.switching.get("switching", pb.spec_switching),
                "boundary_layer": pb.switching.get("boundary_layer"),
            },
            "fixed": {k: v for k, v in pb.fixed.items()},
            "simulations": pb.simulations,
            "solver": self.solver,
            "history": [list(p) for p in self.history],
        }
        if self.sign is not None:
            out["sign"] = self.sign
        if self.verify is not None:
            out["verify"] = self.verify
        return out


def _heldout(pb: Problem, tuned: dict[str, Any]) -> dict[str, Any]:
    """The objective of baseline and tuned values on draws not used for tuning, paired by draw."""
    N = int(pb.draw_settings["samples"])
    if not N:
        return {"baseline": None, "tuned": None, "draws": {"samples": 0, "seed": None, "runs": 0}}
    draws = pb.make_draws(N, N)  # seed N: other draws, and noise seeds N.. after the tuning seeds 0..N-1
    base_rows, tuned_rows = pb.run_many([pb.baseline_overrides, tuned], draws)
    M0 = np.array([_metric_vector(r, pb.t_final[d["scenario"]]) for r, d in zip(base_rows, draws)])
    M1 = np.array([_metric_vector(r, pb.t_final[d["scenario"]]) for r, d in zip(tuned_rows, draws)])
    per0 = [pb.objective(a, a) for a in M0]
    per1 = [pb.objective(b, a) for a, b in zip(M0, M1, strict=True)]
    jb, jt = float(np.mean(per0)), float(np.mean(per1))
    return {
        "baseline": jb,
        "tuned": jt,
        "draws": {"samples": N, "seed": N, "runs": len(draws)},
        # CONTRACT.md 5.9: on how many held-out draws each design does its job
        "settled": {
            "baseline": sum(r.get("verdict") == "settled" for r in base_rows),
            "tuned": sum(r.get("verdict") == "settled" for r in tuned_rows),
        },
        "relative_change": (jt - jb) / jb if jb else None,
        "tuned_better_on": int(sum(b < a for a, b in zip(per0, per1, strict=True))),
        "mean_metrics": {
            "baseline": dict(zip(METRICS, np.nanmean(M0, axis=0).tolist(), strict=True)),
            "tuned": dict(zip(METRICS, np.nanmean(M1, axis=0).tolist(), strict=True)),
        },
    }


def tune(
    problem: Problem,
    *,
    method: str = "derivative-free",
    max_evaluations: int | None = None,
    seed: int = 0,
    verify: bool = True,
) -> TuneResult:
    """Optimise the problem's objective; simulate baseline and tuned values nominally and on held-out draws.

    ``max_evaluations``: the derivative-free method's budget of objective evaluations (default
    100 per tuned coordinate, at least 100), or IPOPT's iteration limit (default 60).  With
    ``verify`` the tuned spec is run through every check of ``smcgen verify`` (SymPy); where one
    fails, the next best evaluated candidate is taken (at most :data:`VERIFY_TRIES` are tried) and
    tune.json says so.
    """
    from tqdm import tqdm

    pb = problem
    if method not in METHODS:
        raise SpecError(f"--method: expected one of {list(METHODS)}, found {method!r}")
    if method == "gradient" and not pb.objective.smooth:
        raise SpecError("--objective: not differentiable in the gains; use --method derivative-free")
    if max_evaluations is not None and (isinstance(max_evaluations, bool) or max_evaluations < 1):
        raise SpecError(f"--max-evaluations: expected a positive integer, found {max_evaluations!r}")
    t0 = time.perf_counter()
    lo, hi = pb.lower, pb.upper
    span = np.where(hi > lo, hi - lo, 1.0)
    z0 = (pb.start - lo) / span

    def to_theta(z: np.ndarray) -> np.ndarray:
        return np.asarray(lo + np.asarray(z) * span, float)

    trace = _Trace()
    j0 = pb.objective_of(pb.baseline_M)
    solver: dict[str, Any]
    simulated: dict[bytes, float] = {}
    if method == "derivative-free":
        d = len(z0)
        budget = max_evaluations or max(100, 100 * d)
        bar = tqdm(total=budget, unit="eval", desc="tune", disable=not pb.progress, mininterval=0.5)
        try:
            why = _cmaes(
                lambda zs: pb.evaluate([to_theta(z) for z in zs]),
                z0,
                budget,
                seed=seed,
                trace=trace,
                to_theta=to_theta,
                bar=bar,
            )
        finally:
            bar.close()
        evaluations = len(trace.points)
        solver = {"name": "CMA-ES", "stop": why, "seed": seed, "popsize": 4 + int(3 * math.log(d))}
        ranked = trace.ranked()
        simulated = {th.tobytes(): f for th, f in zip(trace.thetas, (p[1] for p in trace.points), strict=True)}
    else:
        ad = pb.ad()
        j_ad = ad.value(pb.start)
        if not math.isclose(j_ad, j0, rel_tol=1e-7, abs_tol=1e-9):
            raise RuntimeError(f"tune: the differentiated horizon gives {j_ad!r} at the baseline, the simulator {j0!r}")
        z, info, hist = _ipopt(ad, z0, lo, hi, max_evaluations or 60)
        for k, (fk, zk) in enumerate(hist):
            trace.add(k, fk, to_theta(zk))
        by_ad = trace.ranked()
        first = [to_theta(z), *by_ad[:1]]
        sims = pb.evaluate(first)
        simulated = {th.tobytes(): f for th, f in zip(first, sims, strict=True)}
        ranked = [first[i] for i in np.argsort(sims, kind="stable")] + by_ad[1:]
        evaluations = info["objective_evaluations"]
        solver = {"name": "IPOPT", **info, "objective_ad_baseline": j_ad}
    theta, checked = _accept(pb, ranked, verify)
    tuned = pb.values(theta)
    for v, th in pb.split(theta):
        sides = [b for b in v.at_bound(th) if b]
        if sides:
            log.warning(
                "%s: tuned to the %s bound of its box (%s); the optimum may lie beyond: widen --vary %s=LO:HI",
                v.name,
                "/".join(sorted(set(sides))),
                v.describe()["parametrisation"],
                v.name,
            )
    jt = simulated.get(theta.tobytes())
    if jt is None:
        jt = pb.evaluate([theta])[0]
    base_nom = pb.nominal(pb.baseline_overrides)
    tuned_nom = pb.nominal(tuned)
    heldout = _heldout(pb, tuned)
    sign = _sign_report(pb, tuned) if pb.switching else None
    if checked is not None:
        solver["verify_tries"] = checked.pop("tries")
    return TuneResult(
        problem=pb,
        method=method,
        theta=theta,
        tuned=tuned,
        baseline_objective=j0,
        tuned_objective=jt,
        baseline_metrics=base_nom,
        tuned_metrics=tuned_nom,
        heldout=heldout,
        evaluations=evaluations,
        wall_s=time.perf_counter() - t0,
        history=trace.points,
        solver=solver,
        sign=sign,
        verify=checked,
    )


#: candidates tried, best first, until one passes every check of ``smcgen verify``
VERIFY_TRIES = 5


def _accept(pb: Problem, ranked: list[np.ndarray], verify: bool) -> tuple[np.ndarray, dict[str, Any] | None]:
    """The best candidate (feasible) whose tuned spec passes ``smcgen verify`` (when ``verify``)."""
    good = []
    for th in ranked:
        if pb.feasible(th):
            good.append(th)
            if len(good) >= VERIFY_TRIES:
                break
    good = good or [pb.start]
    if not verify:
        return good[0], None
    first: dict[str, Any] | None = None
    for i, th in enumerate(good):
        res = verify_overrides(pb, {**pb.fixed, **pb.values(th)})
        res["tries"] = i + 1
        if res["passed"]:
            return th, res
        if first is None:
            first = res
        log.warning(
            "the tuned values fail %s of smcgen verify; trying the next best candidate", ", ".join(res["failed"])
        )
    assert first is not None
    first["tries"] = len(good)
    return good[0], first


def verify_overrides(pb: Problem, overrides: dict[str, Any]) -> dict[str, Any]:
    """Every check of ``smcgen verify`` on the spec with ``overrides`` (as tuned.toml has them)."""
    from smcgen.design import derive
    from smcgen.gate import apply_overrides
    from smcgen.spec import parse_spec
    from smcgen.verify import run_checks

    raw = pb.art.manifest.spec
    for s in pb.scenarios:
        raw = apply_overrides(raw, overrides, s)
    checks = run_checks(derive(parse_spec(raw, source="tuned.toml")))
    failed = [c.name for c in checks if not c.passed]
    return {"passed": not failed, "checks": len(checks), "failed": failed}


def _sign_report(pb: Problem, tuned: dict[str, Any]) -> dict[str, Any]:
    """The spec's sgn switching with the baseline and the tuned gains (the gradient method tuned with tanh)."""
    extra = {"switching": pb.spec_switching}
    saved_fixed, saved_M, saved_rows = pb.fixed, pb.baseline_M, pb.baseline_rows
    try:
        pb.fixed = {k: v for k, v in pb.fixed.items() if k not in ("switching", "boundary_layer")} | extra
        base_rows, tuned_rows = pb.run_many([pb.baseline_overrides, tuned], pb.draws)
        M0 = np.array([_metric_vector(r, pb.t_final[d["scenario"]]) for r, d in zip(base_rows, pb.draws)])
        M1 = np.array([_metric_vector(r, pb.t_final[d["scenario"]]) for r, d in zip(tuned_rows, pb.draws)])
        pb.baseline_M = M0
        out = {
            "switching": pb.spec_switching,
            "baseline": {"objective": pb.objective_of(M0, M0), "metrics": pb.nominal(pb.baseline_overrides)},
            "tuned": {"objective": pb.objective_of(M1, M0), "metrics": pb.nominal(tuned)},
            "heldout": _heldout(pb, tuned),
        }
    finally:
        pb.fixed, pb.baseline_M, pb.baseline_rows = saved_fixed, saved_M, saved_rows
    return out


# --------------------------------------------------------------------------- tuned.toml


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        f = float(v)
        if not math.isfinite(f):
            raise ValueError(f"not a finite number: {f}")
        return repr(f)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple, np.ndarray)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_toml_key(k)} = {_toml_value(x)}" for k, x in v.items()) + " }"
    raise ValueError(f"cannot write {type(v).__name__} as TOML")


def _toml_key(k: str) -> str:
    return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else json.dumps(k)


_HEADER = re.compile(r"^\s*\[([^\[\]]+)\]\s*(#.*)?$")


def _value_end(text: str, start: int) -> int:
    """The end of the TOML value that starts at ``start`` (strings, nested brackets and braces, comments)."""
    depth, i, n = 0, start, len(text)
    while i < n:
        c = text[i]
        if c in "\"'":
            triple = text.startswith(c * 3, i)
            quote = c * 3 if triple else c
            i += len(quote)
            while i < n and not text.startswith(quote, i):
                i += 2 if (c == '"' and text[i] == "\\") else 1
            i += len(quote)
            continue
        if c in "[{":
            depth += 1
        elif c in "]}":
            depth -= 1
        elif c == "#":
            if depth == 0:
                break
            while i < n and text[i] != "\n":
                i += 1
            continue
        elif c == "\n" and depth <= 0:
            break
        i += 1
    while i > start and text[i - 1] in " \t":
        i -= 1
    return i


def _set_key(text: str, table: tuple[str, ...], key: str, value: Any) -> str:
    """``text`` with ``key = value`` in ``[table]`` (replaced where it is, else added after the table's last key)."""
    lines = text.splitlines(keepends=True)
    offsets = np.cumsum([0] + [len(s) for s in lines]).tolist()
    current: tuple[str, ...] = ()
    start_line = 0 if not table else None
    end_line = len(lines)
    key_re = re.compile(rf"^\s*(\"{re.escape(key)}\"|{re.escape(key)})\s*=\s*")
    found = None
    i = 0
    while i < len(lines):
        line = lines[i]
        h = _HEADER.match(line)
        if h:
            name = tuple(p.strip().strip('"') for p in h.group(1).split("."))
            if current == table and start_line is not None and name != table:
                end_line = i
                break
            current = name
            if name == table:
                start_line = i + 1
            i += 1
            continue
        if current == table and start_line is not None:
            km = key_re.match(line)
            if km:
                found = offsets[i] + km.end()
                break
        i += 1
    if found is not None:
        end = _value_end(text, found)
        new = _toml_value(value)
        gap = end
        while gap < len(text) and text[gap] in " \t":
            gap += 1
        was = " ".join(text[found:end].split())
        if gap < len(text) and text[gap] == "#" and "\n" not in text[found:end]:
            # the comment described the old value: it is replaced by what the value was (issue 22), in its column
            # where the new value leaves room (else one space before it)
            line_end = text.find("\n", gap)
            line_end = len(text) if line_end < 0 else line_end
            line_start = text.rfind("\n", 0, found) + 1
            pad = max(1, (gap - line_start) - (found - line_start) - len(new))
            return text[:found] + new + " " * pad + f"# smcgen tune: was {was}" + text[line_end:]
        if "\n" not in text[found:end] and key != "name":
            return text[:found] + new + f"  # smcgen tune: was {was}" + text[end:]
        return text[:found] + new + text[end:]
    if start_line is None:  # no such table: append it
        sep = "" if text.endswith("\n") else "\n"
        return f"{text}{sep}\n[{'.'.join(table)}]\n{_toml_key(key)} = {_toml_value(value)}\n"
    # after the last non-blank, non-comment line of the table
    last = start_line - 1
    for j in range(start_line, end_line):
        s = lines[j].strip()
        if s and not s.startswith("#"):
            last = j
    ins = offsets[last + 1] if last >= 0 else 0
    prefix = "" if ins == 0 or text[ins - 1] == "\n" else "\n"
    return text[:ins] + prefix + f"{_toml_key(key)} = {_toml_value(value)}\n" + text[ins:]


def _edits(raw: dict[str, Any], expected: dict[str, Any]) -> list[tuple[tuple[str, ...], str, Any]]:
    """The (table, key, value) that turn the spec content ``raw`` into ``expected`` (tables one level deep)."""
    out: list[tuple[tuple[str, ...], str, Any]] = []

    def table(path: tuple[str, ...], old: dict[str, Any], new: dict[str, Any]) -> None:
        for k, v in new.items():
            if isinstance(v, dict) and isinstance(old.get(k), dict) and path == ("controller",):
                table((*path, k), old[k], v)
            elif old.get(k, _MISSING) != v:
                out.append((path, k, v))

    table(("controller",), raw.get("controller", {}), expected["controller"])
    table(("plant",), raw.get("plant", {}), expected["plant"])
    for s, scen in expected["scenario"].items():
        table(("scenario", s), raw["scenario"].get(s, {}), scen)
    return out


_MISSING = object()


def _dump_toml(data: dict[str, Any], head: str) -> str:
    """A whole TOML document of ``data`` (the fallback when the spec's text cannot be edited in place)."""
    lines = [head]
    plain = {k: v for k, v in data.items() if not isinstance(v, dict)}
    lines += [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in plain.items()]

    def tables(prefix: str, d: dict[str, Any]) -> None:
        for k, v in d.items():
            if not isinstance(v, dict):
                continue
            name = f"{prefix}.{_toml_key(k)}" if prefix else _toml_key(k)
            inner = {a: b for a, b in v.items() if not isinstance(b, dict) or a in ("parameters", "noise")}
            if inner or not any(isinstance(b, dict) for b in v.values()):
                lines.append(f"\n[{name}]")
                lines.extend(f"{_toml_key(a)} = {_toml_value(b)}" for a, b in inner.items())
            tables(name, {a: b for a, b in v.items() if isinstance(b, dict) and a not in ("parameters", "noise")})

    tables("", data)
    return "\n".join(lines) + "\n"


def tuned_name(name: str) -> str:
    """The name of a tuned spec: ``<name>_tuned`` (shortened to the name limit where needed)."""
    from smcgen.rules import MAX_NAME

    return name[: MAX_NAME - len("_tuned")].rstrip("_") + "_tuned"


def tuned_spec_text(spec_text: str, overrides: dict[str, Any], scenarios: Sequence[str]) -> str:
    """The spec text with ``overrides`` written in (comments and layout kept), checked by re-reading it.

    ``scenario.<key>`` overrides are written into every scenario of ``scenarios``.
    """
    from smcgen.gate import apply_overrides

    raw = tomllib.loads(spec_text)
    expected = copy.deepcopy(raw)
    for s in scenarios:
        expected = apply_overrides(expected, overrides, s)
    # a spec of its own name (issue 22): its artifacts go to generated/<name>_tuned, never over the spec's
    name = str(raw.get("name", ""))
    expected["name"] = name if name.endswith("_tuned") else tuned_name(name)
    text = spec_text
    try:
        if expected["name"] != name:
            text = _set_key(text, (), "name", expected["name"])
        for table, key, value in _edits(raw, expected):
            text = _set_key(text, table, key, value)
        if tomllib.loads(text) == expected:
            return text
    except tomllib.TOMLDecodeError:
        pass
    log.warning("tuned.toml: the spec's layout could not be edited in place; written without its comments")
    text = _dump_toml(expected, "# the spec with the values chosen by smcgen tune (its comments could not be kept)")
    if tomllib.loads(text) != expected:
        raise RuntimeError("tune: tuned.toml does not read back as the spec with the tuned values (a bug)")
    return text


# --------------------------------------------------------------------------- output


def convergence_figure(result: TuneResult) -> Figure:
    """The objective per evaluation (derivative-free) or per IPOPT iteration (gradient), and the best so far."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7.0, 4.0), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    pts = np.array(result.history, float) if result.history else np.zeros((0, 3))
    label_x = "objective evaluation" if result.method == "derivative-free" else "IPOPT iteration"
    if len(pts):
        finite = np.isfinite(pts[:, 1])
        ax.plot(
            pts[finite, 0],
            pts[finite, 1],
            ".",
            ms=3,
            color="0.6",
            label="candidate" if result.method == "derivative-free" else "iterate (AD objective)",
        )
        ax.plot(pts[:, 0], pts[:, 2], "-", color="C0", lw=1.5, label="best so far")
    ax.axhline(result.baseline_objective, color="C3", ls="--", lw=1, label=f"baseline {result.baseline_objective:.4g}")
    ax.axhline(result.tuned_objective, color="C2", ls=":", lw=1, label=f"tuned {result.tuned_objective:.4g}")
    ax.set_xlabel(label_x)
    ax.set_ylabel("objective")
    if len(pts):
        vals = pts[np.isfinite(pts[:, 1]), 1]
        if vals.size:
            top = min(float(np.percentile(vals, 95)), 4 * max(result.baseline_objective, 1e-300))
            bottom = min(float(vals.min()), result.tuned_objective)
            if top > bottom:
                pad = 0.05 * (top - bottom)
                ax.set_ylim(bottom - pad, top + pad)
    pb = result.problem
    ax.set_title(f"{pb.art.name}: {result.method}, {len(pb.variables)} variable(s), {pb.objective.text}", fontsize=9)
    ax.legend(fontsize=8)
    ax.grid(True, alpha=0.3)
    return fig


def write_tune(result: TuneResult, out: str | os.PathLike[str], spec_text: str) -> list[Path]:
    """Write OUT/tuned.toml (``spec_text`` with the tuned values), OUT/tune.json and OUT/convergence.png."""
    out = Path(out)
    text = tuned_spec_text(spec_text, result.overrides, result.problem.scenarios)
    fig = convergence_figure(result)
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    try:
        atomic_write(out / "tuned.toml", text)
        atomic_write(out / "tune.json", json.dumps(json_safe(result.as_json()), indent=1, allow_nan=False) + "\n")
        atomic_write(out / "convergence.png", buf.getvalue())
    except OSError as exc:
        raise SmcgenIOError(f"cannot write the results into {out}: {exc.strerror or exc}") from None
    return [out / "tuned.toml", out / "tune.json", out / "convergence.png"]


# --------------------------------------------------------------------------- the command line


def _cli_interval(text: str | None, what: str) -> tuple[float, float] | None:
    if text is None:
        return None
    parts = text.split(":")
    if len(parts) != 2:
        raise SpecError(f"{what}: expected LO:HI, found {text!r}")
    try:
        lo, hi = float(parts[0]), float(parts[1])
    except ValueError:
        raise SpecError(f"{what}: expected LO:HI with numbers, found {text!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
        raise SpecError(f"{what}: expected finite LO <= HI, found {text!r}")
    return lo, hi


def run_cli(a: Any) -> int:
    """``smcgen tune SPEC --vary ... -o OUT`` (see ``smcgen tune --help`` and docs/tune.md)."""
    from smcgen.pipeline import resolve_artifacts

    out = Path(a.out)
    if out.exists() and not out.is_dir():
        raise SpecError(f"-o: expected a folder for the results, found the file {out}")
    vary = parse_vary(a.vary)
    if a.samples is not None and a.samples < 1:
        raise SpecError(f"--samples: expected a positive integer, found {a.samples}")
    if a.x0_spread < 0 or not math.isfinite(a.x0_spread):
        raise SpecError(f"--x0-spread: expected a finite number >= 0, found {a.x0_spread}")
    if a.max_evaluations is not None and a.max_evaluations < 1:
        raise SpecError(f"--max-evaluations: expected a positive integer, found {a.max_evaluations}")
    amplitude = _cli_interval(a.amplitude, "--amplitude")
    frequency = _cli_interval(a.frequency, "--frequency")
    true_plant: dict[str, tuple[float, float]] = {}
    for item in getattr(a, "true_plant", None) or []:
        for part in item.split(","):
            name, sep, rng = part.partition("=")
            iv = _cli_interval(rng, f"--true-plant {name.strip()}") if sep else None
            if iv is None or not name.strip():
                raise SpecError(f"--true-plant: expected NAME=LO:HI (a plant parameter's range), found {part!r}")
            true_plant[name.strip()] = iv
    try:
        spec_text = Path(a.spec).read_text()
    except OSError as exc:
        raise SmcgenIOError(f"cannot read the spec {a.spec}: {exc.strerror or exc}") from None
    parse_objective(a.objective)  # a bad objective before any artifact is looked up
    art = resolve_artifacts(a.spec, a.artifacts, write=False)
    t0 = time.perf_counter()
    pb = Problem.build(
        art,
        vary,
        objective=a.objective,
        scenarios=a.scenario or None,
        samples=a.samples or 0,
        x0_spread=a.x0_spread,
        amplitude=amplitude,
        frequency=frequency,
        noise_seeds=a.noise_seeds,
        true_plant=true_plant,
        worst_case=bool(getattr(a, "worst_case", False)),
        method=a.method,
        workers=a.workers,
        progress=not a.no_progress,
    )
    with pb:
        res = tune(pb, method=a.method, max_evaluations=a.max_evaluations)
    res.wall_s = time.perf_counter() - t0
    write_tune(res, out, spec_text)
    names = ", ".join(f"{k} = {_short(v)}" for k, v in res.tuned.items())
    print(f"{art.name}: {a.method} over {len(pb.draws)} run(s) of {', '.join(pb.scenarios)}, law {pb.law}")
    print(f"  objective {pb.objective.text}: baseline {res.baseline_objective:.6g}, tuned {res.tuned_objective:.6g}")
    if res.heldout["tuned"] is not None:
        print(
            f"  held-out ({res.heldout['draws']['runs']} draws): baseline {res.heldout['baseline']:.6g}, "
            f"tuned {res.heldout['tuned']:.6g}"
        )
    # CONTRACT.md 5.9: whether the designs do their job, nominally and on the held-out draws
    verdicts = {sc: str(m.get("verdict")) for sc, m in res.tuned_metrics.items()}
    print("  tuned verdicts: " + ", ".join(f"{sc} {v}" for sc, v in verdicts.items()))
    if res.heldout.get("settled") is not None:
        st = res.heldout["settled"]
        runs = res.heldout["draws"]["runs"]
        print(f"  settled on held-out draws: baseline {st['baseline']}, tuned {st['tuned']} of {runs}")
    if all(v != "settled" for v in verdicts.values()) and not (res.heldout.get("settled") or {}).get("tuned"):
        log.warning("tune: no settling design was found (the tuned design settles in no scenario and on no draw)")
    if res.sign is not None:
        print(
            f"  with the spec's sgn switching: baseline {res.sign['baseline']['objective']:.6g}, "
            f"tuned {res.sign['tuned']['objective']:.6g}"
        )
    print(f"  tuned: {names}")
    print(f"  {res.evaluations} evaluations, {pb.simulations} simulations, {res.wall_s:.1f} s")
    print(f"results: {out}")
    if res.verify is not None and not res.verify["passed"]:
        log.error("tuned.toml fails the check(s) %s of smcgen verify", ", ".join(res.verify["failed"]))
        return 1
    return 0


def _short(v: Any) -> str:
    if isinstance(v, list):
        return "[" + ", ".join(_short(x) for x in v) + "]"
    return f"{v:.6g}" if isinstance(v, float) else str(v)
