"""The held-out evaluation of ``smcgen tune`` and its sgn report: a tuned design on draws it was not tuned on."""

from __future__ import annotations

from typing import Any

import numpy as np

from .objective import METRICS, metric_vector
from .problem import Problem


def heldout(pb: Problem, tuned: dict[str, Any]) -> dict[str, Any]:
    """The objective of baseline and tuned values on draws not used for tuning, paired by draw."""
    N = int(pb.draw_settings["samples"])
    if not N:
        return {"baseline": None, "tuned": None, "draws": {"samples": 0, "seed": None, "runs": 0}}
    draws = pb.make_draws(N, N)  # seed N: other draws, and noise seeds N.. after the tuning seeds 0..N-1
    base_rows, tuned_rows = pb.run_many([pb.baseline_overrides, tuned], draws)
    M0 = np.array([metric_vector(r, pb.t_final[d["scenario"]]) for r, d in zip(base_rows, draws)])
    M1 = np.array([metric_vector(r, pb.t_final[d["scenario"]]) for r, d in zip(tuned_rows, draws)])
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


def sign_report(pb: Problem, tuned: dict[str, Any]) -> dict[str, Any]:
    """The spec's sgn switching with the baseline and the tuned gains (the gradient method tuned with tanh)."""
    extra = {"switching": pb.spec_switching}
    saved_fixed, saved_M, saved_rows = pb.fixed, pb.baseline_M, pb.baseline_rows
    try:
        pb.fixed = {k: v for k, v in pb.fixed.items() if k not in ("switching", "boundary_layer")} | extra
        base_rows, tuned_rows = pb.run_many([pb.baseline_overrides, tuned], pb.draws)
        M0 = np.array([metric_vector(r, pb.t_final[d["scenario"]]) for r, d in zip(base_rows, pb.draws)])
        M1 = np.array([metric_vector(r, pb.t_final[d["scenario"]]) for r, d in zip(tuned_rows, pb.draws)])
        pb.baseline_M = M0
        out = {
            "switching": pb.spec_switching,
            "baseline": {"objective": pb.objective_of(M0, M0), "metrics": pb.nominal(pb.baseline_overrides)},
            "tuned": {"objective": pb.objective_of(M1, M0), "metrics": pb.nominal(tuned)},
            "heldout": heldout(pb, tuned),
        }
    finally:
        pb.fixed, pb.baseline_M, pb.baseline_rows = saved_fixed, saved_M, saved_rows
    return out
