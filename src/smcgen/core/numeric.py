"""Numeric facts both the spec path and the gate state the same way (CONTRACT.md 5.2, 5.4): the input gain's
conditioning and the residual of a reference against the x1 equations.

They live below both (issue 21: the spec no longer imports the runtime's gate to share them).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from . import rules

__all__ = ["RCOND_MIN", "rcond_1", "reference_residual", "singular_input_gain"]


# --------------------------------------------------------------------------- the input gain B(x) (CONTRACT.md 5.4)

#: B(y) with a reciprocal condition number (1-norm) below this is singular (CONTRACT.md 5.4)
RCOND_MIN = 1e-12


def rcond_1(B: Any) -> float:
    """The reciprocal condition number of B in the 1-norm, 1 / (|B|_1 |B^-1|_1); 0 where B is singular or not finite.

    What the generated controllers of a plant with a state-dependent B compute at every sample
    (:data:`RCOND_MIN`), and what the gate checks at x0.
    """
    B = np.atleast_2d(np.asarray(B, float))
    if B.size == 0:
        return 1.0
    if not np.all(np.isfinite(B)):
        return 0.0
    try:
        inv = np.linalg.inv(B)
    except np.linalg.LinAlgError:
        return 0.0
    nb, ni = float(np.linalg.norm(B, 1)), float(np.linalg.norm(inv, 1))
    if not (np.isfinite(ni) and nb > 0):
        return 0.0
    return 1.0 / (nb * ni)


def singular_input_gain(scenario: str, B: Any, rc: float) -> str:
    """The one message of an initial state at which B(x) is singular (spec path and gate alike)."""
    rows = "[" + ", ".join("[" + ", ".join(f"{v:.6g}" for v in row) + "]" for row in np.atleast_2d(B)) + "]"
    return (
        f"scenario.{scenario}.x0: expected an initial state at which the input gain B(x) is nonsingular "
        f"(reciprocal condition number in the 1-norm >= {RCOND_MIN:g}), found B(x0) = {rows} with rcond {rc:.3g}"
    )


# --------------------------------------------------------------------------- a reference against the x1 equations


def reference_residual(
    R: np.ndarray, RD: np.ndarray, A11: np.ndarray, A12: np.ndarray
) -> tuple[bool, int, int, float, float]:
    """d/dt x1r - (A11 x1r + A12 x2r) at every sample (CONTRACT.md 5.2), relative to 1e-9.

    ``R`` and ``RD`` are x_r and d/dt x_r at the sample times, shape ``(N, n)``.  The residual of
    equation i at sample k may be at most 1e-9 times the size of its terms there,
    max(|d/dt x1r_i|, sum_j |A11_ij x1r_j| + sum_j |A12_ij x2r_j|).  Returns ``(ok, k, i, residual,
    scale)`` of the worst sample.
    """
    r = A11.shape[0]
    x1, x2, d1 = R[:, :r], R[:, r:], RD[:, :r]
    rhs = x1 @ A11.T + x2 @ A12.T
    res = np.abs(d1 - rhs)
    scale = np.maximum(np.abs(d1), np.abs(x1) @ np.abs(A11).T + np.abs(x2) @ np.abs(A12).T)
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = np.where(res == 0, 0.0, res / np.maximum(scale, 1e-300))
    ratio = np.where(np.isfinite(ratio), ratio, np.inf)
    k, i = np.unravel_index(int(np.argmax(ratio)), ratio.shape) if ratio.size else (0, 0)
    ok = bool(ratio.size == 0 or ratio[k, i] <= rules.REFERENCE_TOL)
    return ok, int(k), int(i), float(res[k, i]) if ratio.size else 0.0, float(scale[k, i]) if ratio.size else 0.0
