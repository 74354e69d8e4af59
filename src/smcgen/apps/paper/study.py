"""The runs of ``smcgen paper``: run plans, the metrics kept per run, sweeps, and the matched-effort bisection.

* :class:`Run` is one call of :func:`smcgen.engines.simulator.simulate` (scenario, law, overrides through the
  public override API); its :attr:`Run.key` names it in ``runs.json``.
* :func:`paper_metrics` is what is kept of a run: :func:`smcgen.core.metrics.run_metrics` with the window of
  the abrupt change, plus the reaching quantities that Figure 4 and Theorem 2 need and where the peak of
  |u| happens (the spikes of Figure 10).  A module-level function, so that sweep workers can run it.
* :func:`run_many` runs a list of runs through :func:`smcgen.apps.sweep.sweep` (a process pool over the
  local cores, the fused engine: the same numbers as the loop engine, bit for bit) and returns their
  metrics by key; a run whose values break a rule or a design check comes back ``refused``.
* :func:`match_effort` scales a baseline's gains by a short bisection until its control energy or its peak
  |u| equals the proposed law's: the comparison at matched control effort.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from collections import OrderedDict
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from smcgen import Artifacts, SimulationResult, run_metrics, simulate
from smcgen.apps.sweep import sweep

from .data import ABRUPT_WINDOW

__all__ = [
    "EFFORT_MEASURES",
    "Match",
    "PaperMetrics",
    "Run",
    "disturbance_on_grid",
    "freeze",
    "make_run",
    "match_effort",
    "paper_metrics",
    "run_many",
    "thaw",
    "warm_up",
]

#: the effort measures of the matched comparison (summary keys): energy, peak, total variation of u, and
#: the accuracy (IAE: matched where the baseline reaches the proposed law's error)
EFFORT_MEASURES = ("control_energy", "peak_abs_u", "control_total_variation", "iae")
#: ``sigma_tenth_time``: the first sample with |sigma| <= TENTH |sigma(0)| (a distance in each surface's own scale)
TENTH = 0.1
#: at most this many samples of v-hat and |w| are compared (a stride over finer grids)
COVER_SAMPLES = 200_000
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


def _disturbance_metrics(
    res: SimulationResult, w_of: Callable[[np.ndarray], np.ndarray], P: np.ndarray | None, t_zero: float | None
) -> dict[str, Any]:
    """What the gain v-hat does against |w(t_k)| (the estimate of the bound, section 3.3) and how fast
    V1 = x1^T P x1 falls once sigma has reached 0 (Theorem 1)."""
    t = res.t
    out: dict[str, Any] = {}
    n = t.size
    stride = max(1, -(-n // COVER_SAMPLES))
    idx = np.arange(0, n, stride)
    tk = t[idx]
    w = np.asarray(w_of(tk), float).reshape(len(idx), -1)
    aw = np.linalg.norm(w, axis=1)
    vh = np.asarray(res.vhat, float)[idx]
    win = (tk >= ABRUPT_WINDOW[0]) & (tk < ABRUPT_WINDOW[1])
    out["w_peak"] = float(aw.max()) if aw.size else None
    out["w_peak_in_window"] = float(aw[win].max()) if win.any() else None
    # the estimate is judged once the gain law has done its first job: after t-bar (the switch of (22)),
    # or, for a law without a switch, after sigma first reaches 0 (the end of the reaching phase)
    sw = np.asarray(res.switched, float).reshape(-1) if np.size(res.switched) == n else None
    start: float | None = None
    if sw is not None and np.any(sw > 0):
        start = float(t[int(np.flatnonzero(sw > 0)[0])])
    else:
        ns = np.linalg.norm(np.asarray(res.sigma, float), axis=1)
        if n > 1 and ns[0] > 0:
            k = _first(np.asarray(res.sigma, float) @ np.asarray(res.sigma, float)[0] <= 0)
            start = None if k is None else float(t[k])
    out["estimate_from"] = start
    if start is None:
        out.update(vhat_cover_fraction=None, vhat_cover_fraction_window=None, vhat_mean_over_w_window=None)
    else:
        after = tk >= start
        cover = vh >= aw
        out["vhat_cover_fraction"] = float(cover[after].mean()) if after.any() else None
        wa = after & win
        out["vhat_cover_fraction_window"] = float(cover[wa].mean()) if wa.any() else None
        out["vhat_mean_over_w_window"] = float(vh[wa].mean() / aw[wa].max()) if wa.any() and aw[wa].max() > 0 else None
    out.update(v1_rate=None, v1_decay_from=None)
    if P is not None and n > 1:
        r = P.shape[0]
        x1 = np.asarray(res.x, float)[:, :r]
        v1 = np.einsum("ki,ij,kj->k", x1, P, x1)
        t0 = t_zero if t_zero is not None else start
        if t0 is not None:
            k0 = int(np.searchsorted(t, t0))
            floor = 1e-3 * v1[k0] if v1[k0] > 0 else 0.0
            below = np.flatnonzero(v1[k0:] <= floor)
            k1 = k0 + int(below[0]) if below.size else n - 1
            if k1 > k0 and v1[k0] > 0 and v1[k1] > 0:
                out["v1_rate"] = float(math.log(v1[k0] / v1[k1]) / (t[k1] - t[k0]))
                out["v1_decay_from"] = float(t[k0])
    return out


def paper_metrics(
    res: SimulationResult,
    w_of: Callable[[np.ndarray], np.ndarray] | None = None,
    P: np.ndarray | None = None,
) -> dict[str, Any]:
    """:func:`run_metrics` over the abrupt change's window, plus:

    - ``sigma_zero_time``: when sigma first reaches 0 (sigma_k . sigma_0 <= 0), interpolated linearly
      between the two samples around it (u is held over a sample, so sigma is nearly linear there), and
      ``sigma_zero_sample``, the sample time t_k itself: the end of the reaching phase (Theorem 2 bounds it by
      |sigma(0)|/mu), which Figure 4's comparison of two different surfaces needs, and ``sigma_tenth_time``,
      the first sample with |sigma| <= 0.1 |sigma(0)| (the same share of each surface's own initial value);
    - ``peak_u_time``, ``vhat_at_peak_u``, ``sigma_at_peak_u``, ``mode_at_peak_u``: where the peak of |u|
      is and what the gain and |sigma| were there (the spikes of Figure 10);
    - with ``w_of`` (t -> w(t) on a grid, (N, m)): ``w_peak``, ``w_peak_in_window``, ``estimate_from`` (t-bar,
      or the end of the reaching phase for a law without a switch), ``vhat_cover_fraction`` (the share of the
      samples from then on with v-hat_k >= |w(t_k)|: the gain covers the disturbance, as the estimate of its
      bound must), the same over the abrupt change's window (``vhat_cover_fraction_window``) and the mean
      v-hat over the window relative to max |w| there (``vhat_mean_over_w_window``);
    - with ``P`` (the P of (3)): ``v1_rate``, the mean decay rate -d ln V1/dt of V1 = x1^T P x1 from the
      sample where sigma reaches 0 until V1 is 1e-3 of its value there (or the end): Theorem 1's rate, which
      (11) bounds below by rho = lambda_min(Q)/lambda_max(P) on s = 0.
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
    tenth = _first(ns <= TENTH * ns[0]) if len(t) and ns[0] > 0 else None
    m.update(
        sigma_zero_time=zero, sigma_zero_sample=zero_sample, sigma_tenth_time=None if tenth is None else float(t[tenth])
    )
    if res.u.size:
        au = np.abs(np.asarray(res.u, float)).max(axis=1)
        k = int(np.argmax(au))
        m.update(
            peak_u_time=float(t[k]),
            vhat_at_peak_u=float(res.vhat[k]),
            sigma_at_peak_u=float(ns[k]),
            mode_at_peak_u=float(res.mode[k]),
        )
    if w_of is not None and res.status == "ok" and t.size:
        m.update(_disturbance_metrics(res, w_of, P, zero_sample))
    return m


#: the artifacts a sweep worker's :class:`PaperMetrics` loaded (one load per process)
_LOADED: dict[str, Artifacts] = {}


@dataclass(frozen=True)
class PaperMetrics:
    """:func:`paper_metrics` with the scenario's w(t) from the artifacts in ``folder`` and ``P`` (picklable,
    for the sweep's worker processes; each loads the artifacts once)."""

    folder: str
    P: tuple[tuple[float, ...], ...]

    @classmethod
    def of(cls, art: Artifacts, P: tuple[tuple[float, ...], ...]) -> PaperMetrics:
        """The metrics of runs of ``art`` (loaded here already: this process does not load them again)."""
        _LOADED.setdefault(str(art.folder), art)
        return cls(str(art.folder), P)

    def __call__(self, res: SimulationResult) -> dict[str, Any]:
        art = _LOADED.get(self.folder)
        if art is None:
            from smcgen import load_artifacts

            art = _LOADED[self.folder] = load_artifacts(self.folder)
        return paper_metrics(res, disturbance_on_grid(art, res.scenario), np.asarray(self.P, float))


def disturbance_on_grid(art: Artifacts, scenario: str) -> Callable[[np.ndarray], np.ndarray]:
    """t (N,) -> w(t) (N, m) of ``scenario`` (the spec's own plant parameters), read-only.

    w depends on the scenario and the times only (no override enters it), and the paper's runs of one
    scenario share their grid: each grid is evaluated once per process (:data:`_W_GRIDS`), not once per run
    (CasADi's ``map`` on its VM: a paper run's metrics took 12.6 ms with it, 3.3 ms without).
    """
    fw = art.disturbance(scenario)
    where = (art.manifest.digest, scenario)  # the manifest's content: a folder generated again is another key

    def w_of(tt: np.ndarray) -> np.ndarray:
        tt = np.ascontiguousarray(tt, float).reshape(1, -1)
        key = (*where, tt.shape[1], hashlib.blake2b(tt.data, digest_size=16).digest())
        w = _W_GRIDS.get(key)
        if w is None:
            w = np.asarray(fw.map(tt.shape[1])(tt), float).T
            w.setflags(write=False)
            _W_GRIDS[key] = w
            while len(_W_GRIDS) > _W_GRIDS_MAX:
                _W_GRIDS.popitem(last=False)
        else:
            _W_GRIDS.move_to_end(key)
        return w

    return w_of


#: :func:`disturbance_on_grid`'s grids by the artifacts' manifest digest, scenario and the times' bytes, least
#: recently used first out
_W_GRIDS: OrderedDict[tuple[str, str, int, bytes], np.ndarray] = OrderedDict()
_W_GRIDS_MAX = 32


# -- many runs -----------------------------------------------------------------------------------------


def warm_up(art: Artifacts, laws: Iterable[str], scenario: str = "nominal") -> None:
    """Build the fused engine of each law once here (a 10-sample run), so that sweep workers find it compiled."""
    if art.backend != "compiled":
        return
    dt = float(art.scenario(scenario)["dt"])
    for law in dict.fromkeys(laws):
        simulate(art, scenario, law, engine="fused", overrides={"scenario.t_final": 10 * dt})


def run_many(
    art: Artifacts,
    runs: Sequence[Run],
    *,
    workers: int | None = None,
    metrics: Callable[[SimulationResult], dict[str, Any]] = paper_metrics,
) -> dict[str, dict[str, Any]]:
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
        metrics=metrics,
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


def match_effort(  # noqa: PLR0913  public API: the measure, the gains, the target, bisection keywords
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
    ``target`` to ``rtol``; the measure is assumed monotone in lambda (growing or falling: the ends of the
    bracket say which).

    ``measure_of(overrides)`` runs the baseline with those overrides and returns the measure;
    ``gains(lambda)`` gives the overrides of the baseline's gains at scale lambda.  The result's gains are
    rounded to 4 significant digits and the measure is re-evaluated there, so that the reported numbers are
    the ones ``--set`` with the printed gains reproduces.
    """
    lo, hi = bracket
    f_lo, f_hi = measure_of(gains(lo)), measure_of(gains(hi))
    n = 2
    increasing = f_hi >= f_lo  # effort grows with the gains; an error measure (IAE) may fall instead
    if not min(f_lo, f_hi) <= target <= max(f_lo, f_hi):
        return Match(law, measure, target, None, {}, None, bracket, (f_lo, f_hi), n)
    mid = math.sqrt(lo * hi)
    for _ in range(max_steps):
        mid = math.sqrt(lo * hi)
        f = measure_of(gains(mid))
        n += 1
        if abs(f / target - 1) <= rtol:
            break
        if (f < target) == increasing:
            lo = mid
        else:
            hi = mid
    ov = {k: _round(float(v)) for k, v in gains(mid).items()}
    achieved = measure_of(ov)
    return Match(law, measure, target, mid, ov, achieved, bracket, (f_lo, f_hi), n + 1)
