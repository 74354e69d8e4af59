"""The runs of ``smcgen paper``: run plans, the metrics kept per run, sweeps, and the matched-effort bisection.

* :class:`Run` is one call of :func:`smcgen.simulator.simulate` (scenario, law, overrides through the
  public override API); its :attr:`Run.key` names it in ``runs.json``.
* :func:`paper_metrics` is what is kept of a run: :func:`smcgen.metrics.run_metrics` with the window of
  the abrupt change, plus the reaching quantities that Figure 4 and Theorem 2 need and where the peak of
  |u| happens (the spikes of Figure 10).  A module-level function, so that sweep workers can run it.
* :func:`run_many` runs a list of runs through :func:`smcgen.apps.sweep.sweep` (a process pool over the
  local cores, the fused engine: the same numbers as the loop engine, bit for bit) and returns their
  metrics by key; a run whose values break a rule or a design check comes back ``refused``.
* :func:`match_effort` scales a baseline's gains by a short bisection until its control energy or its peak
  |u| equals the proposed law's: the comparison at matched control effort.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from smcgen.apps.sweep import sweep
from smcgen.metrics import run_metrics
from smcgen.runtime import Artifacts
from smcgen.simulator import SimulationResult, simulate

from .data import ABRUPT_WINDOW

__all__ = [
    "EFFORT_MEASURES",
    "Match",
    "Run",
    "freeze",
    "make_run",
    "match_effort",
    "paper_metrics",
    "run_many",
    "thaw",
    "warm_up",
]

#: the effort measures of the matched comparison (summary keys)
EFFORT_MEASURES = ("control_energy", "peak_abs_u")
#: below this many runs a process pool costs more than it saves (start-up, one artifact load per worker)
POOL_MIN_RUNS = 16


def freeze(value: Any) -> Any:
    """Lists to tuples, recursively (a hashable override value)."""
    if isinstance(value, (list, tuple)):
        return tuple(freeze(v) for v in value)
    return value


def thaw(value: Any) -> Any:
    """Tuples to lists, recursively (the override value as the spec writes it)."""
    if isinstance(value, (list, tuple)):
        return [thaw(v) for v in value]
    return value


@dataclass(frozen=True)
class Run:
    """One call of :func:`simulate`: scenario, law and parameter overrides (sorted by key)."""

    scenario: str
    law: str
    overrides: tuple[tuple[str, Any], ...] = ()

    @property
    def key(self) -> str:
        ov = ",".join(f"{k}={json.dumps(thaw(v))}" for k, v in self.overrides)
        return f"{self.scenario}/{self.law}" + (f"[{ov}]" if ov else "")

    def as_dict(self) -> dict[str, Any]:
        return {k: thaw(v) for k, v in self.overrides}

    def with_overrides(self, extra: dict[str, Any]) -> Run:
        return make_run(self.scenario, self.law, **(self.as_dict() | extra))


def make_run(scenario: str, law: str, **overrides: Any) -> Run:
    """The :class:`Run` of ``scenario``, ``law`` and ``overrides``."""
    return Run(scenario, law, tuple(sorted((k, freeze(v)) for k, v in overrides.items())))


# -- what is kept of a run ---------------------------------------------------------------------------


def _first(mask: np.ndarray) -> int | None:
    idx = np.flatnonzero(mask)
    return int(idx[0]) if idx.size else None


def paper_metrics(res: SimulationResult) -> dict[str, Any]:
    """:func:`run_metrics` over the abrupt change's window, plus:

    - ``sigma_zero_time``: when sigma first reaches 0 (sigma_k . sigma_0 <= 0), interpolated linearly
      between the two samples around it (u is held over a sample, so sigma is nearly linear there), and
      ``sigma_zero_sample``, the sample time t_k itself: the end of the reaching phase (Theorem 2 bounds it by
      |sigma(0)|/mu), which Figure 4's comparison of two different surfaces needs;
    - ``peak_u_time``, ``vhat_at_peak_u``, ``sigma_at_peak_u``, ``mode_at_peak_u``: where the peak of |u|
      is and what the gain and |sigma| were there (the spikes of Figure 10).
    """
    m = run_metrics(res, window=ABRUPT_WINDOW)
    t, sig = res.t, np.asarray(res.sigma, float)
    ns = np.linalg.norm(sig, axis=1)
    zero = zero_sample = None
    if len(t) > 1 and ns[0] > 0:
        proj = sig @ sig[0]
        k = _first(proj <= 0)
        if k is not None:
            zero_sample = float(t[k])
            a, b = float(proj[k - 1]), float(proj[k])
            zero = float(t[k - 1] + res.dt * a / (a - b)) if a != b else zero_sample
    m.update(sigma_zero_time=zero, sigma_zero_sample=zero_sample)
    if res.u.size:
        au = np.abs(np.asarray(res.u, float)).max(axis=1)
        k = int(np.argmax(au))
        m.update(
            peak_u_time=float(t[k]),
            vhat_at_peak_u=float(res.vhat[k]),
            sigma_at_peak_u=float(ns[k]),
            mode_at_peak_u=float(res.mode[k]),
        )
    return m


# -- many runs -----------------------------------------------------------------------------------------


def warm_up(art: Artifacts, laws: Iterable[str], scenario: str = "nominal") -> None:
    """Build the fused engine of each law once here (a 10-sample run), so that sweep workers find it compiled."""
    if art.backend != "compiled":
        return
    dt = float(art.scenario(scenario)["dt"])
    for law in dict.fromkeys(laws):
        simulate(art, scenario, law, engine="fused", overrides={"scenario.t_final": 10 * dt})


def run_many(art: Artifacts, runs: Sequence[Run], *, workers: int | None = None) -> dict[str, dict[str, Any]]:
    """The :func:`paper_metrics` of every run, by key, through :func:`smcgen.apps.sweep.sweep`.

    A process pool over ``workers`` processes (default: the local cores) where there are enough runs to
    pay for it, this process otherwise.  A refused run (a value that breaks a rule of the spec or a design
    check) maps to ``{"status": "refused: ..."}``.
    """
    if not runs:
        return {}
    n = workers or os.cpu_count() or 1
    if len(runs) < POOL_MIN_RUNS:
        n = 1
    warm_up(art, (r.law for r in runs))
    rows = sweep(
        art,
        [{"scenario": r.scenario, "law": r.law, "overrides": r.as_dict()} for r in runs],
        engine="fused",
        workers=n,
        metrics=paper_metrics,
        progress=False,
    )
    out = {}
    for r, row in zip(runs, rows, strict=True):
        out[r.key] = {k: v for k, v in row.items() if k != "run"}
    return out


# -- matched control effort ------------------------------------------------------------------------------


@dataclass(frozen=True)
class Match:
    """A baseline's gains scaled until one effort measure equals the proposed law's (nominal scenario)."""

    law: str
    measure: str
    target: float
    scale: float | None  # the gain scale lambda (None: the target is outside what the bracket reaches)
    overrides: dict[str, Any]  # the baseline's gains at lambda, rounded to 4 significant digits
    achieved: float | None  # the measure at the rounded gains
    bracket: tuple[float, float]
    reach: tuple[float, float]  # the measure at the ends of the bracket
    evaluations: int

    @property
    def ok(self) -> bool:
        return self.scale is not None


def _round(v: float, digits: int = 4) -> float:
    if v == 0 or not math.isfinite(v):
        return v
    return float(f"{v:.{digits}g}")


def match_effort(
    measure_of: Callable[[dict[str, Any]], float],
    gains: Callable[[float], dict[str, Any]],
    target: float,
    *,
    law: str,
    measure: str,
    bracket: tuple[float, float],
    rtol: float = 1e-3,
    max_steps: int = 40,
) -> Match:
    """Bisect the gain scale lambda (geometrically, in ``bracket``) until ``measure_of(gains(lambda))`` is
    ``target`` to ``rtol``; the measure is assumed to grow with lambda.

    ``measure_of(overrides)`` runs the baseline with those overrides and returns the measure;
    ``gains(lambda)`` gives the overrides of the baseline's gains at scale lambda.  The result's gains are
    rounded to 4 significant digits and the measure is re-evaluated there, so that the reported numbers are
    the ones ``--set`` with the printed gains reproduces.
    """
    lo, hi = bracket
    f_lo, f_hi = measure_of(gains(lo)), measure_of(gains(hi))
    n = 2
    if not f_lo <= target <= f_hi:
        return Match(law, measure, target, None, {}, None, bracket, (f_lo, f_hi), n)
    mid = math.sqrt(lo * hi)
    for _ in range(max_steps):
        mid = math.sqrt(lo * hi)
        f = measure_of(gains(mid))
        n += 1
        if abs(f / target - 1) <= rtol:
            break
        if f < target:
            lo = mid
        else:
            hi = mid
    ov = {k: _round(float(v)) for k, v in gains(mid).items()}
    achieved = measure_of(ov)
    return Match(law, measure, target, mid, ov, achieved, bracket, (f_lo, f_hi), n + 1)
