"""Metrics of one closed-loop run (the tables of ``smcgen paper`` are :mod:`smcgen.apps.paper.tables`).

:meth:`smcgen.engines.simulator.SimulationResult.summary` gives the metrics of CONTRACT.md
section 4; this module adds what a comparison of control laws needs beyond
them (definitions below, also written into every table's notes):

- **settling time of x1** (``settling_time``): the first sample time after the
  last sample at which ``|x1_k|`` (Euclidean norm of the x1 part) is outside
  the band ``SETTLING_FRACTION * |x1(0)|`` (the 2 % criterion of step
  responses).  ``0`` if ``|x1|`` never leaves it, ``None`` if it is still
  outside at the last sample (not settled within the horizon).
- **max |sigma| after reaching** (``max_abs_sigma_after_reach``): max of
  ``|sigma_k|`` for ``t_k >= reach_time``; defined for every law, unlike
  ``max_abs_sigma_after_switch`` (which needs the switch of (22)).
- **residual |x1|**, **residual |x2|**: max of ``|x1_k|`` and ``|x2_k|`` over the
  last ``RESIDUAL_WINDOW`` seconds of the horizon (steady-state accuracy; the
  x2 residual shows the sampling-induced chattering of the jerk state).
- **u sign changes** (``u_sign_changes``): samples k at which ``sgn u_{k+1} !=
  sgn u_k`` (summed over the inputs); with ``control_total_variation`` the
  measure of chattering.  ``u_sign_change_fraction`` divides by N - 1.

Imports NumPy only.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np

__all__ = [
    "DEFINITIONS",
    "RESIDUAL_WINDOW",
    "SETTLING_FRACTION",
    "run_metrics",
    "settling_time",
    "sign_changes",
    "verdict",
]

#: settling band as a fraction of |x1(0)|
SETTLING_FRACTION = 0.02
#: CONTRACT.md 5.9 defaults: a state's band is this share of its scale, the window this share of the horizon,
#: and a run whose final error is more than DIVERGED times its initial one diverged
VERDICT_BAND = 0.05
VERDICT_WINDOW = 0.1
DIVERGED = 10.0
VERDICTS = ("settled", "not settled", "diverged", "failed")
#: seconds at the end of the horizon over which the residuals are taken
RESIDUAL_WINDOW = 5.0

DEFINITIONS = (
    "reach: first t with |sigma| <= epsilon; t-bar: first t at which the switch rule of (22) fires "
    "(never: no switch, e.g. fixed gain, reference, switch_fraction = 0); "
    f"settle: first t after which |x1| stays within {SETTLING_FRACTION:g} |x1(0)| "
    "(— : still outside at the end of the horizon); "
    "IAE = dt sum |x_i|, ISE = dt sum |x|^2 (all states); energy = dt sum |u|^2; "
    "TV(u) = sum |u_k+1 - u_k|; sign changes: samples with sgn u_k+1 != sgn u_k (fraction of N - 1); "
    "max|sigma| after t-bar / after reach: max |sigma_k| from that time on (the controller's sigma, "
    "computed from the measurement); "
    f"residual |x1|, |x2|, |s|, |sigma|: max over the last {RESIDUAL_WINDOW:g} s; "
    "guard: samples (episodes) with |sigma| >= epsilon in the barrier phase (CONTRACT.md section 3). "
    "For the reference method [1], sigma is sigma_r and the gain is k."
)


class _Run(Protocol):
    """What :func:`run_metrics` reads of a run (a :class:`smcgen.engines.simulator.SimulationResult`)."""

    @property
    def dt(self) -> float: ...
    @property
    def t(self) -> np.ndarray: ...
    @property
    def x(self) -> np.ndarray: ...
    @property
    def x_final(self) -> np.ndarray: ...
    @property
    def u(self) -> np.ndarray: ...
    @property
    def s(self) -> np.ndarray: ...
    @property
    def sigma(self) -> np.ndarray: ...
    @property
    def vhat(self) -> np.ndarray: ...
    def summary(self) -> dict[str, Any]: ...


def settling_time(t: np.ndarray, norm: np.ndarray, band: float) -> float | None:
    """First ``t_k`` after the last sample with ``norm > band`` (see the module docs)."""
    out = np.flatnonzero(~(norm <= band))  # NaN counts as outside
    if out.size == 0:
        return float(t[0]) if t.size else None
    last = int(out[-1])
    return float(t[last + 1]) if last + 1 < t.size else None


def verdict(  # noqa: PLR0913  a run, [plant] scales, [settle] (CONTRACT.md 5.9)
    t: np.ndarray,
    error: np.ndarray,
    final_error: np.ndarray,
    status: str,
    dt: float,
    states: Sequence[str],
    scales: Sequence[float] | None = None,
    band: Sequence[float] | None = None,
    fraction: float | None = None,
    window: float | None = None,
    state_bound: float = 1e8,
) -> dict[str, Any]:
    """Whether the controller did its job (CONTRACT.md 5.9; docs/robustness.md).

    ``error`` holds e_k = x_k - x_r(t_k) for the rows k < N (x_k without a reference), ``final_error``
    e_N.  Each state i has a scale (``scales``, else its peak |e_i| over k = 0..N) and a band (``band``,
    else ``fraction`` (default 5 %) of its scale).  The window is the samples k >= N - round(window / dt)
    and N (default window: the last 10 % of the horizon).  The verdict:

    - "failed": the run failed (status not ok) for another reason than a state (non-finite u, singular B);
    - "diverged": a state left the run's state bound or is not finite, or |e_N| > 10 |e_0| (with ``scales``
      the norms of e / scale, elementwise: a norm that does not add radians to volts);
    - "settled": every state's |e_i| <= band_i at every sample of the window;
    - "not settled": otherwise.

    Per state: ``settling_time`` (the first t_k from which |e_i| stays within the band up to t_N; None
    where it is outside at t_N), ``overshoot`` (the largest excursion of e_i past zero, against the
    sign of e_i,0, in the state's unit; for e_i,0 = 0 the peak |e_i|), ``final_error`` e_N,i, ``scale``
    and ``band``.  Returns ``{"verdict", "verdict_reason", "settle_window", "per_state": {name: ...}}``.
    """
    N = len(t)
    n = len(states)
    X = np.asarray(error, float).reshape(N, n)
    F = np.asarray(final_error, float).reshape(n)
    # the states as rows (one copy): each state's reductions and comparisons then run over contiguous memory,
    # one NumPy call for all states (a column of an (N, n) array is strided, a reduction along its axis 0
    # ten times slower; a sweep computes this for every run).  Extremes and comparisons are exact: the same
    # values as column by column, bit for bit
    XT = X.T.copy()
    AT, aN = np.abs(XT), np.abs(F)
    lo, hi = (XT.min(axis=1).tolist(), XT.max(axis=1).tolist()) if N else ([], [])
    # the peak |e_i,k| is |the least| or |the largest| e_i,k (NaN where a row holds one: both extremes are NaN)
    peak = _peaks(AT, [max(abs(a), abs(z)) for a, z in zip(lo, hi, strict=True)], aN, N)
    sc = peak if scales is None else np.asarray(scales, float)
    b = (VERDICT_BAND if fraction is None else fraction) * sc if band is None else np.asarray(band, float)
    w = VERDICT_WINDOW * N * dt if window is None else float(window)
    start = min(N, max(0, N - round(w / dt)))
    out_N = ~(aN <= b)
    outside = np.less_equal(AT, b.reshape(n, 1))  # NaN counts as outside
    np.logical_not(outside, out=outside)
    # per state the last sample k < N outside its band (-1: none), found from the end in the bytes of the rows
    # (True is the byte 1): whether it settles, when, and whether it is outside in the window
    flags = outside.tobytes()
    last = [flags.rfind(b"\x01", i * N, (i + 1) * N) - i * N if N else -1 for i in range(n)]
    last = [k if k >= 0 else -1 for k in last]
    per: dict[str, Any] = {}
    e0s, finals = (X[0] if N else F).tolist(), F.tolist()
    for i, name in enumerate(states):
        over = _overshoot(e0s[i], lo[i] if N else 0.0, hi[i] if N else 0.0, finals[i], float(peak[i]), N)
        per[name] = {
            "settling_time": None if out_N[i] else _settles_at(last[i], t, dt),
            "overshoot": max(0.0, over) if math.isfinite(over) else None,
            "final_error": finals[i] if math.isfinite(finals[i]) else None,
            "scale": float(sc[i]),
            "band": float(b[i]),
        }
    E0 = X[0] if N else F
    # with [plant] scales the norms are taken in scaled coordinates (e_i / scale_i: no mixed units)
    div = 1.0 if scales is None else np.asarray(scales, float)
    n0, nN = float(np.linalg.norm(E0 / div)), float(np.linalg.norm(F / div))
    if status != "ok":
        state_failed = status.startswith("failed: state ")
        kind = "diverged" if state_failed else "failed"
        reason = status
    elif not math.isfinite(nN) or bool((peak >= state_bound).any()):
        kind, reason = "diverged", f"a state reached the state bound {state_bound:g}"
    elif nN > DIVERGED * n0:
        what = "|final error|" if scales is None else "|final error / scales|"
        kind, reason = "diverged", f"{what} = {nN:.4g} > {DIVERGED:g} x its initial value {n0:.4g}"
    else:
        bad = [i for i in range(n) if bool(out_N[i]) or last[i] >= start]
        if not bad:
            kind = "settled"
            reason = f"every state within its band over the last {(N - start) * dt:.4g} s"
        else:
            i = bad[0]
            tail = np.append(AT[i, start:], aN[i])
            k = start + int(np.argmax(np.where(np.isfinite(tail), tail, np.inf)))
            tk = float(t[k]) if k < N else N * dt
            kind = "not settled"
            reason = (f"{states[i]} outside its band {b[i]:.4g}: |error| = {tail[k - start]:.4g} at t = {tk:.4g} s"
                      + (f" (and {len(bad) - 1} more state(s))" if len(bad) > 1 else ""))  # fmt: skip
    return {"verdict": kind, "verdict_reason": reason, "settle_window": (N - start) * dt, "per_state": per}


def _peaks(rows: np.ndarray, top: list[float], aN: np.ndarray, N: int) -> np.ndarray:
    """Per state its peak |e_i| over k = 0..N (NaN ignored; 0 where nothing is finite): the default scale.

    ``rows``: |e_i,k| per state (a row each), ``top``: their maxima (NaN where a row holds a NaN).
    """
    peak = np.zeros(len(aN))
    for i in range(len(aN)):
        v = max(top[i], float(aN[i])) if N else float(aN[i])
        if not math.isfinite(v):  # a failed run: NaN ignored
            with np.errstate(invalid="ignore"):
                v = float(np.fmax(np.fmax.reduce(rows[i]), aN[i])) if N else float(aN[i])
        peak[i] = v if math.isfinite(v) else 0.0
    return peak


def _settles_at(last: int, t: np.ndarray, dt: float) -> float:
    """The first t_k from which a state stays within its band (``last``: the last sample k < N it is not,
    -1 for none; it is within at t_N)."""
    N = len(t)
    if last < 0:
        return float(t[0]) if N else 0.0
    return float(t[last + 1]) if last + 1 < N else N * dt


def _overshoot(e0: float, lo: float, hi: float, final: float, peak: float, N: int) -> float:  # noqa: PLR0913  e_i,0, the extremes of e_i, e_N,i, the peak
    """The largest excursion of e_i past zero against the sign of e_i,0 (for e_i,0 = 0 the peak |e_i|);
    ``lo``, ``hi``: the least and the largest e_i,k, k < N."""
    if e0 > 0:
        return -min(lo, final) if N else -final
    if e0 < 0:
        return max(hi, final) if N else final
    return peak


def sign_changes(u: np.ndarray) -> int:
    """Number of (sample, input) pairs with ``sgn u_{k+1} != sgn u_k``."""
    u = np.asarray(u, float)
    if u.ndim == 1:
        u = u[:, None]
    s = np.sign(u)
    return int(np.count_nonzero(s[1:] != s[:-1]))


def run_metrics(res: _Run, window: tuple[float, float] | None = None) -> dict[str, Any]:
    """``res.summary()`` plus the metrics defined in the module docs.

    With ``window = (t0, t1)`` also the peaks of ``|x1|`` and of the gain
    ``vhat`` over ``t0 <= t_k < t1`` (``x1_peak_in_window``, ``vhat_peak_in_window``).
    """
    s = res.summary()
    t = res.t
    r = res.x.shape[1] - res.u.shape[1]
    x1 = np.linalg.norm(res.x[:, :r], axis=1)
    x2 = np.linalg.norm(res.x[:, r:], axis=1)
    band = SETTLING_FRACTION * float(x1[0]) if x1.size else math.nan
    ns = np.linalg.norm(res.sigma, axis=1)
    tail = t >= (t[-1] + res.dt - RESIDUAL_WINDOW) if t.size else np.zeros(0, bool)
    reach = s["reach_time"]
    after_reach = ns[t >= reach] if reach is not None else np.empty(0)
    n_changes = sign_changes(res.u)
    s.update(
        {
            "settling_band": band,
            "settling_time": settling_time(t, x1, band),
            "max_abs_sigma_after_reach": float(after_reach.max()) if after_reach.size else None,
            "residual_x1": float(x1[tail].max()) if tail.any() else None,
            "residual_x2": float(x2[tail].max()) if tail.any() else None,
            "u_sign_changes": n_changes,
            "u_sign_change_fraction": n_changes / max(1, (len(t) - 1) * res.u.shape[1]),
            "final_norm": float(np.linalg.norm(res.x_final)),
            "residual_s": float(np.linalg.norm(res.s, axis=1)[tail].max()) if tail.any() else None,
            "residual_sigma": float(ns[tail].max()) if tail.any() else None,
            "max_vhat": float(np.max(res.vhat)) if res.vhat.size else None,
            "final_vhat": float(res.vhat[-1]) if res.vhat.size else None,
            "s0": float(np.linalg.norm(res.s[0])) if len(res.s) else None,
            "sigma0": float(ns[0]) if ns.size else None,
        }
    )
    if window is not None:
        sel = (t >= window[0]) & (t < window[1])
        s["x1_peak_in_window"] = float(x1[sel].max()) if sel.any() else None
        s["vhat_peak_in_window"] = float(res.vhat[sel].max()) if sel.any() else None
    return s
