"""The draws of ``smcgen tune``: Monte Carlo and true-plant draws (robust tuning); the held-out evaluation is
:mod:`.heldout`, above :mod:`.problem`."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from smcgen import Artifacts, SpecError
from smcgen.apps.sweep import monte_carlo_runs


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
