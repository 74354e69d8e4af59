"""The output of ``smcgen tune``: OUT/tuned.toml, OUT/tune.json and OUT/convergence.png."""

from __future__ import annotations

import io
import json
import os
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from smcgen import SmcgenIOError, atomic_write, json_safe

from .core import TuneResult
from .spec_text import tuned_spec_text

if TYPE_CHECKING:
    from matplotlib.figure import Figure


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
