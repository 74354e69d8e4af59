"""How much model mismatch, delay and actuator lag the paper's design takes before it stops settling.

The worked example of CONTRACT.md 5.8 and 5.9 (docs/robustness.md).  The controller is the spec's
(law and numbers as designed, scenario ``nominal``); only the simulated plant changes:

- panel (a): the plant's own a and c of (34) (``true_plant.a``, ``true_plant.c``), the controller
  keeping a = 5, c = 0.1 and cancelling A21 x1 + f(x) with them;
- panel (b): a whole-sample delay of the input (``scenario.delay``) against a first-order actuator
  of time constant tau (``scenario.actuator_tau``; 0: none).

Each cell is one run (fused engine).  Its verdict is CONTRACT.md 5.9's with the defaults (bands 5 %
of each state's peak |x|, the last 10 % of the horizon); its *settling margin* is the largest
max |x_i| / band_i over that window, so that the verdict is "settled" exactly where the margin is
<= 1.  The figure colours log10 of the margin and draws its level 1 (the boundary); the cells say
the verdict (filled: settled, open: not settled, x: diverged or failed).  ``robustness.json``
holds every cell's numbers.
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from smcgen import Artifacts, atomic_write, json_safe

__all__ = ["GRID", "Grid", "robustness_figure", "settling_margin", "study", "write_robustness"]


@dataclass(frozen=True)
class Grid:
    """The values of the two panels (a: plant parameters; b: delay in samples and actuator tau in s, 0: none)."""

    a: tuple[float, ...] = (0.0, 5.0, 10.0, 20.0, 30.0, 40.0, 50.0, 70.0)
    c: tuple[float, ...] = (-10.0, -2.0, 0.1, 2.0, 10.0, 20.0)
    delay: tuple[int, ...] = (0, 1, 2, 4)
    tau: tuple[float, ...] = (0.0, 0.002, 0.005, 0.01, 0.02)
    scenario: str = "nominal"
    law: str | None = None  # the spec's


#: the paper's study: 48 + 20 runs, 8 compiled structures (measured in docs/robustness.md)
GRID = Grid()


@dataclass
class Panel:
    """One panel's cells: the x and y values, margins and verdicts as (len(y), len(x)) arrays."""

    x_name: str
    y_name: str
    x: list[float]
    y: list[float]
    margin: np.ndarray
    verdict: list[list[str]]
    reasons: list[list[str]] = field(default_factory=list)


def settling_margin(res: Any, summary: dict[str, Any]) -> float:
    """max over the states and the verdict's window of |e_i| / band_i (<= 1 exactly where every state settled).

    inf where the run failed or a band is 0 and its state is not; the window is ``summary["settle_window"]``.
    """
    if summary.get("status") != "ok":
        return float("inf")
    E = np.vstack([res.error, res.final_error])
    N = len(res.t)
    start = min(N, max(0, N - round(float(summary["settle_window"]) / res.dt)))
    worst = 0.0
    for i, name in enumerate(res.states):
        band = float(summary["per_state"][name]["band"])
        peak = float(np.max(np.abs(E[start:, i])))
        worst = max(worst, peak / band if band > 0 else (0.0 if peak == 0 else float("inf")))
    return worst


def _cell(art: Artifacts, grid: Grid, overrides: dict[str, Any]) -> tuple[float, str, str]:
    from smcgen import simulate

    res = simulate(art, grid.scenario, grid.law, overrides=overrides, engine="fused")
    s = res.summary()
    return settling_margin(res, s), str(s["verdict"]), str(s["verdict_reason"])


def study(art: Artifacts, grid: Grid = GRID) -> dict[str, Any]:
    """Run both panels; returns ``{"panels": [Panel, Panel], "runs", "wall_s", "model": {...}}``."""
    t0 = time.perf_counter()
    params = {k: float(v) for k, v in art.manifest["spec"]["plant"].get("parameters", {}).items()}
    panels = []
    for x_name, y_name, xs, ys in (("c", "a", grid.c, grid.a), ("actuator_tau", "delay", grid.tau, grid.delay)):
        M = np.zeros((len(ys), len(xs)))
        V: list[list[str]] = []
        R: list[list[str]] = []
        for iy, yv in enumerate(ys):
            V.append([])
            R.append([])
            for ix, xv in enumerate(xs):
                if x_name == "c":
                    ov: dict[str, Any] = {"true_plant.c": xv, "true_plant.a": yv}
                else:
                    ov = {"scenario.delay": int(yv)}
                    if xv > 0:
                        ov["scenario.actuator_tau"] = [float(xv)] * art.m
                M[iy, ix], v, why = _cell(art, grid, ov)
                V[-1].append(v)
                R[-1].append(why)
        panels.append(Panel(x_name, y_name, [float(v) for v in xs], [float(v) for v in ys], M, V, R))
    runs = sum(len(p.x) * len(p.y) for p in panels)
    return {"panels": panels, "runs": runs, "wall_s": time.perf_counter() - t0, "model": params,
            "law": grid.law or art.manifest.law, "scenario": grid.scenario}  # fmt: skip


def robustness_figure(result: dict[str, Any]) -> Any:
    """The two verdict maps with the settling boundary (margin = 1)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.colors import TwoSlopeNorm
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11.0, 4.6), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    model = result["model"]
    titles = {
        "c": "(a) plant parameters (controller: a = {:g}, c = {:g})".format(
            model.get("a", float("nan")), model.get("c", float("nan"))
        ),
        "actuator_tau": "(b) input delay and actuator lag (dt = 1 sample)",
    }
    labels = {"c": "plant c", "a": "plant a", "actuator_tau": "actuator time constant tau [s] (0: none)",
              "delay": "input delay [samples]"}  # fmt: skip
    mesh = None
    for k, p in enumerate(result["panels"]):
        ax = fig.add_subplot(1, 2, k + 1)
        X, Y = np.arange(len(p.x)), np.arange(len(p.y))
        L = np.log10(np.clip(np.where(np.isfinite(p.margin), p.margin, 1e3), 1e-3, 1e3))
        mesh = ax.pcolormesh(X, Y, L, cmap="RdYlGn_r", norm=TwoSlopeNorm(0.0, -1.5, 1.5), shading="nearest")
        if np.nanmin(L) < 0 < np.nanmax(L):
            ax.contour(X, Y, L, levels=[0.0], colors="k", linewidths=2.0)
        for iy in range(len(p.y)):
            for ix in range(len(p.x)):
                v = p.verdict[iy][ix]
                style = {"settled": ("o", "k"), "not settled": ("o", "none")}.get(v, ("x", "k"))
                ax.scatter([ix], [iy], marker=style[0], facecolors=style[1], edgecolors="k", color="k", s=28,
                           linewidths=1.0)  # fmt: skip
        ax.set_xticks(X, [f"{v:g}" for v in p.x])
        ax.set_yticks(Y, [f"{v:g}" for v in p.y])
        ax.set_xlabel(labels[p.x_name])
        ax.set_ylabel(labels[p.y_name])
        ax.set_title(titles[p.x_name], fontsize=10)
    if mesh is not None:
        bar = fig.colorbar(mesh, ax=fig.axes, shrink=0.85)
        bar.set_label("log10 settling margin; black line: margin 1, the boundary")
    fig.suptitle(
        f"Where the paper's design ({result['law']}, scenario {result['scenario']}) stops settling: "
        "o settled, open o not settled, x diverged/failed",
        fontsize=11,
    )
    return fig


def _json(result: dict[str, Any]) -> dict[str, Any]:
    panels = []
    for p in result["panels"]:
        cells = [
            {p.x_name: p.x[ix], p.y_name: p.y[iy], "verdict": p.verdict[iy][ix], "margin": float(p.margin[iy, ix]),
             "reason": p.reasons[iy][ix]}
            for iy in range(len(p.y)) for ix in range(len(p.x))
        ]  # fmt: skip
        panels.append({"x": p.x_name, "y": p.y_name, "cells": cells, "boundary": _boundary(p)})
    return {"law": result["law"], "scenario": result["scenario"], "model": result["model"], "runs": result["runs"],
            "wall_s": result["wall_s"], "panels": panels}  # fmt: skip


def _boundary(p: Panel) -> list[dict[str, Any]]:
    """Per row (y value): the first x at which the run stops settling going away from the model, as a list."""
    out = []
    for iy, yv in enumerate(p.y):
        row = p.verdict[iy]
        settled = [p.x[ix] for ix, v in enumerate(row) if v == "settled"]
        out.append({p.y_name: yv, "settled_at": settled})
    return out


def write_robustness(out: str | Path, art: Artifacts, grid: Grid = GRID, copies: Sequence[Path] = ()) -> dict[str, Any]:
    """Run :func:`study` and write ``out/robustness.png``, ``out/robustness.json`` (and the PNG into ``copies``)."""
    out = Path(out)
    result = study(art, grid)
    fig = robustness_figure(result)
    png = out / "robustness.png"
    fig.savefig(png, dpi=110)
    for folder in copies:
        fig.savefig(Path(folder) / "robustness.png", dpi=110)
    data = _json(result)
    atomic_write(out / "robustness.json", json.dumps(json_safe(data), indent=1, allow_nan=False) + "\n")
    return data
