"""Shared helpers of the tests of CONTRACT.md 5.2-5.5 (tests/test_substeps.py, ...).

``compare`` holds a toolchain run (a SimulationResult) against the independent implementation
(tests/independent.py) as tests/test_against_independent.py does: the first samples tightly,
the run loosely up to the first sample at which a discrete decision is near flipping.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from independent import simulate as independent  # noqa: E402

STRICT = 200
MARGIN_MIN = 1e-9
GAP_MIN = 1e-5
FIELDS = ("t", "x", "x_final", "u", "s", "sigma", "vhat", "mode", "guard", "switched")


def clean_samples(mine: dict[str, Any]) -> int:
    bad = np.flatnonzero((mine["margin"] < MARGIN_MIN) | (mine["gap"] < GAP_MIN))
    return int(bad[0]) if bad.size else int(mine["N"])


def _close(a: np.ndarray, b: np.ndarray, rtol: float, atol: float, what: str) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    scale = np.max(np.abs(b), axis=0) if b.size else 1.0
    err = np.abs(a - b)
    tol = atol * scale + rtol * np.abs(b)
    if not np.all(err <= tol):
        k = int(np.argwhere(~(err <= tol))[0][0])
        raise AssertionError(f"{what} differs first at sample {k}: smcgen {a[k]!r}, independent {b[k]!r}")
    denom = np.maximum(np.abs(b), scale)
    with np.errstate(invalid="ignore", divide="ignore"):
        rel = np.where(denom > 0, err / denom, 0.0)
    return float(np.nanmax(rel)) if rel.size else 0.0


def compare(res: Any, mine: dict[str, Any], extra: dict[str, tuple[Any, Any]] | None = None) -> dict[str, float]:
    """Assert agreement; return the largest relative differences (first samples, whole clean run)."""
    assert res.status == "ok" and mine["status"] == "ok", (res.status, mine["status"])
    assert len(res.t) == mine["N"]
    K = clean_samples(mine)
    assert K >= min(STRICT, mine["N"]), "a decision is near flipping in the first samples"
    pairs = {
        "x": (res.x, mine["x"]),
        "u": (res.u, mine["u"]),
        "s": (res.s, mine["s"]),
        "sigma": (res.sigma, mine["sigma"]),
        "vhat": (res.vhat, mine["vhat"]),
        "mode": (res.mode, mine["mode"]),
        **(extra or {}),
    }
    out = {"strict": 0.0, "loose": 0.0, "clean": K}
    n0 = min(STRICT, mine["N"])
    for name, (a, b) in pairs.items():
        out["strict"] = max(out["strict"], _close(a[:n0], b[:n0], 1e-9, 1e-12, f"{name} (first {n0} samples)"))
        out["loose"] = max(out["loose"], _close(a[:K], b[:K], 1e-6, 1e-8, f"{name} (samples 0..{K - 1})"))
    if K == mine["N"]:
        _close(res.x_final[None, :], mine["x_final"][None, :], 1e-6, 1e-8, "x_final")
    return out


def same_bits(a: Any, b: Any, fields: tuple[str, ...] = FIELDS) -> None:
    """Two SimulationResults are equal bit for bit (summaries too, but engine, wall time and overrides)."""
    for f in fields:
        assert np.array_equal(getattr(a, f), getattr(b, f), equal_nan=True), f
    assert (a.status, a.failed_at) == (b.status, b.failed_at)
    sa, sb = a.summary(), b.summary()
    for k in ("engine", "wall_s_per_run", "overrides"):
        sa.pop(k), sb.pop(k)
    assert sa == sb


__all__ = ["FIELDS", "clean_samples", "compare", "independent", "same_bits"]
