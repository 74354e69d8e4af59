"""Chattering measured, not asserted (issue 24, CONTRACT.md 5.11): sgn, sat, tanh and implicit at three sample times.

For the paper's law (adaptive, (21)-(24)) in the paper's scenarios at dt = 10, 1 and 0.1 ms, each
switching function is run once on the fused engine:

* ``sign`` (the paper's), ``implicit`` (the backward-Euler multiplier of docs/laws.md (I3), no layer);
* ``sat`` and ``tanh`` with the *best* boundary layer of a sweep: per sample time and function, the
  layers :data:`LAYERS` are run on the nominal scenario and the one with the smallest residual |x1|
  among those whose u changes sign at fewer than 1 % of the samples (the "no chattering" criterion of
  claims.json) is kept; where none qualifies, the one with the smallest TV(u).

Per run: TV(u) = sum_k |u_k+1 - u_k|, the share of samples at which u changes sign, residual |x1|
(max over the last 2 s), max |sigma| after reaching, peak |u|.  "After reaching" starts two samples
after the first sample k_r at which |sigma_k| <= dt (vhat_k + mu), the layer inside which (I3) can
zero the prediction in one step (one sample to land, one to settle; the same definition for every
function).  The bound of the implicit scheme, |sigma| <= dt sup|w| + O(dt^2) after reaching (the
one-step prediction misses only the disturbance's integral over the sample), is checked against the
runs: ``bound_ratio`` = max |sigma| after reaching / (dt sup|w|).

:func:`chattering_study` runs it; :func:`write_chattering` writes ``chattering.md``,
``chattering.json`` and ``figures/chattering.png`` (u near t = 10 s at dt = 1 ms, and TV(u) against dt).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from smcgen import Artifacts, SimulationResult, atomic_write, json_safe, run_metrics, simulate

from .data import TRUE_BOUND
from .study import Run, make_run, run_many

__all__ = ["DTS", "LAYERS", "SCENARIOS", "ChatteringStudy", "chattering_study", "run_chattering", "write_chattering"]

#: the sample times of the table (s)
DTS = (0.01, 0.001, 0.0001)
#: the boundary layers swept for sat and tanh
LAYERS = (0.003, 0.01, 0.03, 0.1, 0.3, 1.0)
#: the paper's scenarios
SCENARIOS = ("nominal", "noise", "abrupt", "noise_abrupt")
LAW = "adaptive"
#: the "no chattering" criterion of claims.json (fig6_no_chattering)
CHATTER_FRACTION = 0.01
SWITCHINGS = ("sign", "sat", "tanh", "implicit")


@dataclass
class ChatteringStudy:
    """The measured table (rows), the layers chosen by the sweep and the figure's traces."""

    rows: list[dict[str, Any]]
    layers: dict[str, dict[str, float]]  # {f"{dt:g}": {"sat": delta, "tanh": delta}}
    sweep: list[dict[str, Any]]
    traces: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    wall_s: float = 0.0


def _overrides(dt: float, switching: str, layer: float | None) -> dict[str, Any]:
    ov: dict[str, Any] = {"scenario.dt": dt, "switching": switching}
    if layer is not None:
        ov["boundary_layer"] = layer
    return ov


def _best(rows: list[tuple[float, dict[str, Any]]]) -> float:
    """The layer with the smallest residual |x1| among the non-chattering runs, else the smallest TV(u)."""
    ok = [(d, r) for d, r in rows if r.get("status") == "ok"]
    quiet = [(d, r) for d, r in ok if float(r["u_sign_change_fraction"]) < CHATTER_FRACTION]
    if quiet:
        return min(quiet, key=lambda dr: (float(dr[1]["residual_x1"]), dr[0]))[0]
    pool = ok or rows
    return min(pool, key=lambda dr: float(dr[1].get("control_total_variation", math.inf)))[0]


def _after_reach(res: SimulationResult, mu: float) -> tuple[float | None, float | None]:
    """(t of the first sample with |sigma_k| <= dt (vhat_k + mu), max |sigma| from two samples later)."""
    ns = np.linalg.norm(np.asarray(res.sigma, float), axis=1)
    inside = ns <= res.dt * (np.asarray(res.vhat, float) + mu)
    if not inside.any():
        return None, None
    k = int(np.argmax(inside))
    tail = ns[k + 2 :]
    return float(res.t[k]), float(tail.max()) if tail.size else None


def _row(  # noqa: PLR0913  the run, the four columns of its row the result does not hold, and mu
    res: SimulationResult, scenario: str, dt: float, switching: str, layer: float | None, mu: float
) -> dict[str, Any]:
    m = run_metrics(res)
    t_reach, sig_after = _after_reach(res, mu)
    w_sup = TRUE_BOUND.get(scenario, math.nan)
    bound = dt * w_sup
    return {
        "scenario": scenario,
        "dt": dt,
        "switching": switching,
        "boundary_layer": layer,
        "status": m["status"],
        "control_total_variation": m["control_total_variation"],
        "u_sign_change_fraction": m["u_sign_change_fraction"],
        "residual_x1": m["residual_x1"],
        "max_abs_sigma_after_reach": sig_after,
        "reach_sample_time": t_reach,
        "peak_abs_u": m["peak_abs_u"],
        "iae": m["iae"],
        "no_chattering": bool(m["u_sign_change_fraction"] < CHATTER_FRACTION),
        "dt_sup_w": bound,
        "bound_ratio": sig_after / bound if sig_after is not None and bound > 0 else None,
    }


def chattering_study(
    art: Artifacts, *, scenarios: tuple[str, ...] = SCENARIOS, dts: tuple[float, ...] = DTS
) -> ChatteringStudy:
    """Run the sweep of the layers (a process pool, fused engine) and the table's runs (fused, in this process)."""
    t0 = time.perf_counter()
    mu = float(art.resolve(LAW, "nominal").controller.mu or 0.0)
    sweep_runs: list[tuple[float, str, float, Run]] = [
        (dt, sw, d, make_run("nominal", LAW, **_overrides(dt, sw, d)))
        for dt in dts
        for sw in ("sat", "tanh")
        for d in LAYERS
    ]
    metrics = run_many(art, [r for *_, r in sweep_runs])
    layers: dict[str, dict[str, float]] = {}
    sweep_rows = []
    for dt in dts:
        chosen = {}
        for sw in ("sat", "tanh"):
            layer_rows = [(d, metrics[r.key]) for dt_, sw_, d, r in sweep_runs if dt_ == dt and sw_ == sw]
            chosen[sw] = _best(layer_rows)
            for d, mt in layer_rows:
                sweep_rows.append(
                    {
                        "dt": dt,
                        "switching": sw,
                        "boundary_layer": d,
                        "status": mt.get("status"),
                        "control_total_variation": mt.get("control_total_variation"),
                        "u_sign_change_fraction": mt.get("u_sign_change_fraction"),
                        "residual_x1": mt.get("residual_x1"),
                    }
                )
        layers[f"{dt:g}"] = chosen
    rows: list[dict[str, Any]] = []
    traces: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for scen in scenarios:
        for dt in dts:
            for sw in SWITCHINGS:
                layer = layers[f"{dt:g}"].get(sw)
                res = simulate(art, scen, LAW, engine="fused", overrides=_overrides(dt, sw, layer))
                rows.append(_row(res, scen, dt, sw, layer, mu))
                if scen == "nominal" and math.isclose(dt, 0.001):
                    sel = (res.t >= 10.0) & (res.t < 10.05)
                    traces[sw] = (res.t[sel].copy(), np.asarray(res.u, float)[sel, 0].copy())
    return ChatteringStudy(rows, layers, sweep_rows, traces, time.perf_counter() - t0)


def _fmt(v: Any) -> str:
    if v is None:
        return "—"
    if isinstance(v, float):
        if v == 0:
            return "0"
        return f"{v:.3g}"
    return str(v)


def table_markdown(study: ChatteringStudy) -> str:
    """The measured table (one row per scenario, dt and switching function)."""
    head = (
        "| scenario | dt [ms] | switching | TV(u) | u sign changes | residual abs x1 | max abs σ after reaching "
        "| dt·sup abs w | ratio | peak abs u | no chattering |\n"
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |\n"
    )
    lines = []
    for r in study.rows:
        name = r["switching"] + (f" (δ = {r['boundary_layer']:g})" if r["boundary_layer"] is not None else "")
        if r["status"] != "ok":
            name += f" [{r['status']}]"
        lines.append(
            f"| {r['scenario']} | {r['dt'] * 1e3:g} | {name} | {_fmt(r['control_total_variation'])} | "
            f"{r['u_sign_change_fraction']:.1%} | {_fmt(r['residual_x1'])} | {_fmt(r['max_abs_sigma_after_reach'])} | "
            f"{_fmt(r['dt_sup_w'])} | {_fmt(r['bound_ratio'])} | {_fmt(r['peak_abs_u'])} | "
            f"{'holds' if r['no_chattering'] else 'fails'} |"
        )
    return head + "\n".join(lines) + "\n"


def _figure(study: ChatteringStudy, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    for sw in SWITCHINGS:
        if sw in study.traces:
            t, u = study.traces[sw]
            lab = sw
            layer = study.layers.get("0.001", {}).get(sw)
            if layer is not None:
                lab += f" (δ = {layer:g})"
            a.plot(t, u, lw=0.9, label=lab)
    a.set_xlabel("t [s]")
    a.set_ylabel("u")
    a.set_title("nominal, dt = 1 ms: u over 50 ms")
    if study.traces:
        a.legend(fontsize=8)
    for sw in SWITCHINGS:
        rows = [r for r in study.rows if r["scenario"] == "nominal" and r["switching"] == sw]
        dts = [r["dt"] * 1e3 for r in rows]
        tv = [max(float(r["control_total_variation"]), 1e-3) for r in rows]
        b.loglog(dts, tv, "o-", label=sw)
    b.set_xlabel("dt [ms]")
    b.set_ylabel("TV(u) over 20 s")
    b.set_title("nominal: total variation of u")
    b.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def headline(study: ChatteringStudy) -> dict[str, Any]:
    """The issue's acceptance numbers: scenario 1 at 1 ms (implicit against sgn) and whether 10 ms settles."""

    def get(scen: str, dt: float, sw: str) -> dict[str, Any]:
        return next(
            r for r in study.rows if r["scenario"] == scen and math.isclose(r["dt"], dt) and r["switching"] == sw
        )

    out: dict[str, Any] = {}
    if any(math.isclose(r["dt"], 0.001) for r in study.rows):
        s, i = get("nominal", 0.001, "sign"), get("nominal", 0.001, "implicit")
        out["tv_ratio_1ms"] = float(i["control_total_variation"]) / float(s["control_total_variation"])
        out["residual_x1_1ms"] = {"sign": s["residual_x1"], "implicit": i["residual_x1"]}
    if any(math.isclose(r["dt"], 0.01) for r in study.rows):
        i10 = get("nominal", 0.01, "implicit")
        out["implicit_10ms"] = {"status": i10["status"], "residual_x1": i10["residual_x1"]}
    return out


def write_chattering(out: Path, study: ChatteringStudy) -> None:
    """``out/chattering.md``, ``out/chattering.json`` and ``out/figures/chattering.png``."""
    _figure(study, out / "figures" / "chattering.png")
    layers = ", ".join(
        f"dt = {float(k) * 1e3:g} ms: sat δ = {v['sat']:g}, tanh δ = {v['tanh']:g}" for k, v in study.layers.items()
    )
    text = (
        "# Chattering: sgn, sat, tanh and implicit (issue 24, CONTRACT.md 5.11)\n\n"
        f"Law `{LAW}` (21)-(24) with the paper's gains; every run on the fused engine. Layers of sat and tanh "
        f"chosen by the sweep (smallest residual |x1| among the runs whose u changes sign at < 1 % of the samples, "
        f"nominal scenario): {layers}. 'max abs σ after reaching' from two samples after the first |σ_k| <= "
        "dt (v̂_k + μ); 'ratio' = that / (dt sup|w|), the implicit scheme's bound O(dt sup|w|). "
        f"'no chattering' = the criterion of claims.json (u changes sign at < 1 % of the samples). "
        f"Wall time of this study: {study.wall_s:.1f} s.\n\n"
        + table_markdown(study)
        + "\n![u and TV(u)](figures/chattering.png)\n"
    )
    atomic_write(out / "chattering.md", text)
    payload = {"rows": study.rows, "layers": study.layers, "sweep": study.sweep, "headline": headline(study)}
    atomic_write(out / "chattering.json", json.dumps(json_safe(payload), indent=1, allow_nan=False) + "\n")


def run_chattering(out: Path, art: Artifacts) -> ChatteringStudy:
    """The study on ``art`` written into ``out`` (what ``smcgen paper`` calls)."""
    study = chattering_study(art)
    write_chattering(out, study)
    return study
