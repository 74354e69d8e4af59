"""The draws of ``smcgen tune``: Monte Carlo and true-plant draws (robust tuning), the held-out evaluation."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from smcgen.apps.sweep import monte_carlo_runs
from smcgen.errors import SpecError
from smcgen.runtime import Artifacts

from .objective import METRICS, metric_vector

if TYPE_CHECKING:
    from .problem import Problem


def checked_true_plant(
    true_plant: dict[str, tuple[float, float]] | None, samples: int, method: str
) -> dict[str, tuple[float, float]]:
    """Issue 22: the ranges of the true plant's parameters (CONTRACT.md 5.8), drawn in ``samples`` draws."""
    true_plant = dict(true_plant or {})
    if true_plant and not samples:
        raise SpecError("--true-plant: draws of the plant need --samples N (N >= 1)")
    if true_plant and method == "gradient":
        raise SpecError(
            "--true-plant: the gradient method differentiates the model's own step; use --method derivative-free"
        )
    return true_plant


def make_draws(
    art: Artifacts, scenarios: Sequence[str], ds: dict[str, Any], samples: int, seed: int
) -> list[dict[str, Any]]:
    """The runs of every scenario (without overrides): its nominal run, or ``samples`` Monte Carlo draws."""
    out: list[dict[str, Any]] = []
    for s in scenarios:
        if samples:
            amp, freq = ds["amplitude"], ds["frequency"]
            runs = monte_carlo_runs(
                art,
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
