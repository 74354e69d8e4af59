"""A sweep run's overhead beside its simulation (issue 28): the faster summary, verdict and gate give the same
bits as the implementation before (kept here verbatim as the reference), for runs with random x0, mu, disturbance
amplitude and frequency, a failing run and refused ones."""

from __future__ import annotations

import math
import random
import struct
from collections.abc import Sequence
from typing import Any

import numpy as np
import pytest

from conftest import needs_cc
from smcgen.core._hashing import finite_or_none
from smcgen.core.errors import SpecError, VerificationError
from smcgen.core.metrics import DIVERGED, VERDICT_BAND, VERDICT_WINDOW, verdict
from smcgen.engines.simulator import _first, simulate
from smcgen.runtime.gate import resolver

pytestmark = needs_cc


def _bits(v: Any) -> Any:
    """A value with each float as its 8 bytes (NaN == NaN, 0.0 != -0.0) and dicts as their ordered items."""
    if isinstance(v, float):
        return ("f", struct.pack("<d", v))
    if isinstance(v, np.ndarray):
        return ("a", v.dtype.str, v.shape, v.tobytes())
    if isinstance(v, np.generic):
        return ("g", type(v).__name__, v.tobytes())
    if isinstance(v, dict):
        return ("d", tuple((k, _bits(x)) for k, x in v.items()))
    if isinstance(v, (list, tuple)):
        return (type(v).__name__, tuple(_bits(x) for x in v))
    return v


# --------------------------------------------------------------------------- the reference: the code before issue 28


def _old_summary(self: Any) -> dict[str, Any]:
    dt, t = self.dt, self.t
    sig = self.sigma
    ns = np.abs(sig[:, 0]) if sig.shape[1] == 1 else np.sqrt(np.add.reduce(sig * sig, axis=1))
    reach = _first(ns <= self.epsilon)
    sw = _first(self.switched > 0.5)
    g = self.guard > 0.5
    events = int(np.count_nonzero(g))
    episodes = int(np.count_nonzero(g[1:] & ~g[:-1]) + (1 if g.size and g[0] else 0)) if events else 0
    after = float(ns[sw:].max()) if sw is not None else None
    u = np.ascontiguousarray(self.u)
    du = np.abs(np.diff(u, axis=0)).sum() if len(u) > 1 else 0.0
    err = self.error
    st = self.settle
    verdict = _old_verdict(
        self.t, self.error, self.final_error, self.status, self.dt, self.states or
        [f"x{i + 1}" for i in range(self.x.shape[1])], self.scales,
        None if st is None else st.band, None if st is None else st.fraction,
        None if st is None else st.window, self.state_bound,
    )  # fmt: skip
    return {
        "law": self.law,
        "engine": self.engine,
        "backend": self.backend,
        "scenario": self.scenario,
        "inputs": list(self.inputs),
        "steps": len(t),
        "dt": dt,
        "plant_substeps": self.plant_substeps,
        "status": self.status,
        "failed_at": self.failed_at,
        "wall_s_per_run": self.wall_s_per_run,
        "reach_time": float(t[reach]) if reach is not None else None,
        "switch_time": float(t[sw]) if sw is not None else None,
        "final_state": [finite_or_none(v) for v in self.x_final],
        "max_abs_sigma_after_switch": after,
        "guard_events": events,
        "guard_episodes": episodes,
        "final_error": [finite_or_none(v) for v in self.final_error],
        "iae": float(dt * np.abs(err).sum()),
        "ise": float(dt * (err**2).sum()),
        "control_energy": float(dt * (u**2).sum()),
        "control_total_variation": float(du),
        "peak_abs_u": float(np.abs(u).max()) if u.size else None,
        "saturated_fraction": self.saturated_fraction,
        "limits": self.limits,
        "overrides": self.overrides,
        "forced": self.forced,
        "plant": self.plant,
        **verdict,
    }


def _old_verdict(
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
    # column by column (a reduction along axis 0 of an (N, n) array is ten times slower; a sweep computes
    # this for every run)
    A, aN = np.abs(X), np.abs(F)
    cols = [A[:, i] for i in range(n)]
    peak = _peaks(cols, aN, N)
    sc = peak if scales is None else np.asarray(scales, float)
    b = (VERDICT_BAND if fraction is None else fraction) * sc if band is None else np.asarray(band, float)
    w = VERDICT_WINDOW * N * dt if window is None else float(window)
    start = min(N, max(0, N - round(w / dt)))
    out_N = ~(aN <= b)
    outside = []
    per: dict[str, Any] = {}
    for i, name in enumerate(states):
        col = ~(cols[i] <= b[i])  # NaN counts as outside
        outside.append(col)
        over = _overshoot(X[0, i] if N else F[i], X[:, i], float(F[i]), float(peak[i]), N)
        per[name] = {
            "settling_time": None if out_N[i] else _settles_at(col, t, dt),
            "overshoot": max(0.0, over) if math.isfinite(over) else None,
            "final_error": float(F[i]) if math.isfinite(F[i]) else None,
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
        bad = [i for i in range(n) if bool(out_N[i]) or bool(outside[i][start:].any())]
        if not bad:
            kind = "settled"
            reason = f"every state within its band over the last {(N - start) * dt:.4g} s"
        else:
            i = bad[0]
            tail = np.append(A[start:, i], aN[i])
            k = start + int(np.argmax(np.where(np.isfinite(tail), tail, np.inf)))
            tk = float(t[k]) if k < N else N * dt
            kind = "not settled"
            reason = (f"{states[i]} outside its band {b[i]:.4g}: |error| = {tail[k - start]:.4g} at t = {tk:.4g} s"
                      + (f" (and {len(bad) - 1} more state(s))" if len(bad) > 1 else ""))  # fmt: skip
    return {"verdict": kind, "verdict_reason": reason, "settle_window": (N - start) * dt, "per_state": per}


def _peaks(cols: list[np.ndarray], aN: np.ndarray, N: int) -> np.ndarray:
    """Per state its peak |e_i| over k = 0..N (NaN ignored; 0 where nothing is finite): the default scale."""
    peak = np.zeros(len(cols))
    with np.errstate(invalid="ignore"):
        for i, col in enumerate(cols):
            v = max(float(col.max()), float(aN[i])) if N else float(aN[i])
            if not math.isfinite(v):  # a failed run: NaN ignored
                v = float(np.fmax(np.fmax.reduce(col), aN[i])) if N else float(aN[i])
            peak[i] = v if math.isfinite(v) else 0.0
    return peak


def _settles_at(outside: np.ndarray, t: np.ndarray, dt: float) -> float:
    """The first t_k from which a state stays within its band (``outside``: the samples k < N it is not;
    it is within at t_N)."""
    N = len(outside)
    if not outside.any():
        return float(t[0]) if N else 0.0
    last = N - 1 - int(np.argmax(outside[::-1]))
    return float(t[last + 1]) if last + 1 < N else N * dt


def _overshoot(e0: float, xi: np.ndarray, final: float, peak: float, N: int) -> float:
    """The largest excursion of e_i past zero against the sign of e_i,0 (for e_i,0 = 0 the peak |e_i|)."""
    with np.errstate(invalid="ignore"):
        if e0 > 0:
            return -min(float(xi.min()), final) if N else -final
        if e0 < 0:
            return max(float(xi.max()), final) if N else final
        return peak


# --------------------------------------------------------------------------- the runs


def _runs(n: int) -> list[dict[str, Any]]:
    rng = random.Random(28)
    runs: list[dict[str, Any]] = []
    for _ in range(n):
        x0 = [0.4 + rng.uniform(-0.1, 0.1), 0.2 + rng.uniform(-0.1, 0.1), 0.2 + rng.uniform(-0.1, 0.1)]
        runs.append({"overrides": {"mu": rng.uniform(100.0, 200.0)}, "x0": x0,
                     "disturbance_amplitude": rng.uniform(0.5, 2.0), "disturbance_frequency": rng.uniform(0.5, 2.0)})  # fmt: skip
    runs += [
        {"overrides": {"mu": 1e12}},  # leaves the state bound: failed, verdict diverged
        {"state_bound": 0.3},  # a tiny state bound
        {"overrides": {"epsilon": 1e-9, "Gamma": 0.0}},  # never reaches: reach_time None
        {"law": "reference", "overrides": {"reference.beta": 2.0}},
        {"scenario": "noise", "noise_seed": 3, "overrides": {"va0": 0.5}},
        {"overrides": {"scenario.u_max": [5.0], "mu": 130}},  # limits
        {"overrides": {"scenario.t_final": 4.0, "omega": 0.2}},  # not settled in a short horizon
    ]
    return runs


def _simulate(art: Any, run: dict[str, Any]) -> Any:
    return simulate(art, run.get("scenario"), run.get("law"), overrides=run.get("overrides"), engine="fused",
                    x0=run.get("x0"), state_bound=run.get("state_bound", 1e8), noise_seed=run.get("noise_seed"),
                    disturbance_amplitude=run.get("disturbance_amplitude", 1.0),
                    disturbance_frequency=run.get("disturbance_frequency", 1.0))  # fmt: skip


def test_summaries_are_the_old_ones_bit_for_bit(paper_artifacts):
    verdicts = set()
    for run in _runs(50):
        res = _simulate(paper_artifacts, run)
        got = res.summary()
        with np.errstate(over="ignore", invalid="ignore"):
            want = _old_summary(res)
        assert list(got) == list(want), run
        assert _bits(got) == _bits(want), run
        assert _bits(res.verdict()) == _bits({k: want[k] for k in ("verdict", "verdict_reason", "settle_window",
                                                                     "per_state")})  # fmt: skip
        verdicts.add(got["verdict"])
    assert {"settled", "not settled", "diverged"} <= verdicts


@pytest.mark.parametrize("N", [0, 1, 7])
def test_short_and_non_finite_errors_give_the_old_verdict(N):
    rng = np.random.default_rng(N)
    t = np.arange(N) * 0.1
    for case in range(6):
        X = rng.normal(size=(N, 3))
        F = rng.normal(size=3)
        if case == 1 and N:
            X[N // 2, 1] = math.nan
        if case == 2:
            F[0] = math.inf
        if case == 3 and N:
            X[:, 2] = 0.0
        if case == 4 and N:
            X[-1, 0] = -math.inf
        kw: dict[str, Any] = {} if case != 5 else {"scales": [1.0, 2.0, 3.0], "band": [0.5, 0.5, 0.5], "window": 0.2}
        for status in ("ok", "failed: state x2 is not finite at sample 3", "failed: u1 is nan at sample 2"):
            with np.errstate(invalid="ignore", over="ignore"):
                want = _old_verdict(t, X, F, status, 0.1, ["a", "b", "c"], **kw)
            assert _bits(verdict(t, X, F, status, 0.1, ["a", "b", "c"], **kw)) == _bits(want), (case, status)


def _full_rules(monkeypatch: pytest.MonkeyPatch) -> None:
    """The gate validating the whole [controller] table for every override (the code before issue 28)."""
    monkeypatch.setattr(resolver, "_changed_numbers", lambda spec, raw: [])


def _gate(art: Any, run: dict[str, Any]) -> Any:
    try:
        rv = art.resolve(run.get("law"), run.get("scenario"), run.get("overrides"), x0=run.get("x0"),
                         noise_seed=run.get("noise_seed"))  # fmt: skip
    except (SpecError, VerificationError) as exc:
        return (type(exc).__name__, str(exc))
    return _bits((rv.p, rv.P, rv.Q, rv.xc0, rv.p_true, rv.values, rv.controller.__dict__, rv.forced,
                  [ch.__dict__ for ch in rv.checks]))  # fmt: skip


REFUSED = [
    {"mu": -1.0}, {"mu": "a"}, {"mu": True}, {"mu": 10**400}, {"mu": math.inf}, {"mu": [1]},
    {"mu": -1, "epsilon": -1}, {"epsilon": -1, "mu": -1}, {"va0": -1, "omega": -1}, {"Gamma": -0.5},
    {"epsilon": 0}, {"mu": 150, "switch_fraction": 2}, {"mu": 1, "controller.mu": 2},
]  # fmt: skip


def test_the_gate_gives_the_same_numbers_and_messages(paper_artifacts, monkeypatch):
    runs = _runs(20) + [{"overrides": ov} for ov in REFUSED]
    runs += [{"overrides": {"mu": 150}}, {"overrides": {"mu": 150.0}}, {"overrides": {"omega": 0.2, "Gamma": 0.1}},
             {"law": "reference", "overrides": {"mu": 120}}, {"overrides": {"mu": 120, "F": [[4, 4]]}}]  # fmt: skip
    resolver._CACHE.clear()
    fast = [_gate(paper_artifacts, run) for run in runs]
    resolver._CACHE.clear()
    with monkeypatch.context() as mp:
        _full_rules(mp)
        full = [_gate(paper_artifacts, run) for run in runs]
    resolver._CACHE.clear()
    assert fast == full
    refused = [f for f in fast if isinstance(f, tuple) and f and f[0] in ("SpecError", "VerificationError")]
    assert len(refused) == len(REFUSED)
    assert ("SpecError", "controller.mu: expected a positive number, found -1") in refused
    assert ("SpecError", "controller.omega: expected a positive number, found -1") in refused
