"""P from the Lyapunov equation (3).

(3) as printed:  (A11 - A12 F)^T P + P (A11 - A12 F) = -Q.

``control.lyap(A, Q)`` solves ``A X + X A^T + Q = 0``; with ``A := (A11 - A12 F)^T``
that is exactly (3).  The residual is reported relative to ``|Q|``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import sympy as sp

__all__ = ["LyapunovSolution", "closed_loop_matrix", "implied_Q", "residual_3", "solve_P", "solve_P_exact"]


@dataclass(frozen=True)
class LyapunovSolution:
    """P and Q of (3), the closed-loop matrix, and how P was obtained."""

    P: np.ndarray
    Q: np.ndarray
    Acl: np.ndarray
    residual: float  # |Acl^T P + P Acl + Q|_F / |Q|_F
    source: Literal["control.lyap", "spec", "singular"]  # P solved from Q, P given (Q implied), or (3) singular


def closed_loop_matrix(A11: np.ndarray, A12: np.ndarray, F: np.ndarray) -> np.ndarray:
    """A11 - A12 F, the sliding-mode design matrix of (3)."""
    Acl: np.ndarray = np.asarray(A11, float) - np.asarray(A12, float) @ np.asarray(F, float)
    return Acl


def residual_3(Acl: np.ndarray, P: np.ndarray, Q: np.ndarray) -> float:
    """Relative residual of (3): |Acl^T P + P Acl + Q|_F / max(|Q|_F, 1e-300)."""
    R = Acl.T @ P + P @ Acl + Q
    return float(np.linalg.norm(R)) / max(float(np.linalg.norm(Q)), 1e-300)


def lyapunov_singular(Acl: np.ndarray, rtol: float = 1e-10) -> bool:
    """True if (3) has no unique solution: two eigenvalues of Acl sum to (nearly) zero."""
    lam = np.linalg.eigvals(Acl)
    scale = max(1.0, float(np.abs(lam).max()))
    return bool(np.abs(lam[:, None] + lam[None, :]).min() <= rtol * scale)


def solve_P(A11: np.ndarray, A12: np.ndarray, F: np.ndarray, Q: np.ndarray) -> LyapunovSolution:
    """Solve (3) for P with ``control.lyap`` (symmetrised; see module docstring).

    Where (3) is singular (eigenvalues of A11 - A12 F with lambda_i + lambda_j = 0), P is
    NaN and the residual infinite: the checks then fail with that reason instead of
    using a meaningless P.  A non-symmetric Q (a failed design assumption, reported by
    the checks) is solved by SciPy, since ``control.lyap`` refuses it.
    """
    import control  # python-control; imported here so the runtime never needs it
    import scipy.linalg

    Acl = closed_loop_matrix(A11, A12, F)
    Q = np.asarray(Q, float)
    if lyapunov_singular(Acl):
        P = np.full_like(Q, np.nan)
        return LyapunovSolution(P, Q, Acl, float("inf"), "singular")
    if np.allclose(Q, Q.T, rtol=0, atol=0):
        # method="scipy" pinned: SciPy's Bartels-Stewart, the solver smcgen.runtime.gate runs on the runtime
        # path, so a spec and an override with the same numbers give the same bits (slycot would not)
        P = np.asarray(control.lyap(Acl.T, Q, method="scipy"), float)
    else:
        P = np.asarray(scipy.linalg.solve_continuous_lyapunov(Acl.T, -Q), float)
    P = 0.5 * (P + P.T)
    return LyapunovSolution(P, Q, Acl, residual_3(Acl, P, Q), "control.lyap")


def implied_Q(A11: np.ndarray, A12: np.ndarray, F: np.ndarray, P: np.ndarray) -> LyapunovSolution:
    """Where the spec gives P: the Q that (3) implies, Q = -(Acl^T P + P Acl)."""
    Acl = closed_loop_matrix(A11, A12, F)
    P = np.asarray(P, float)
    Q = -(Acl.T @ P + P @ Acl)
    return LyapunovSolution(P, Q, Acl, residual_3(Acl, P, Q), "spec")


def solve_P_exact(Acl: sp.Matrix, Q: sp.Matrix) -> sp.Matrix | None:
    """Exact rational solution of (3) by SymPy, or ``None`` if (3) is singular."""
    r = Acl.shape[0]
    syms = sp.symbols(f"p0:{r * (r + 1) // 2}")
    it = iter(syms)
    P = sp.zeros(r, r)
    for i in range(r):
        for j in range(i, r):
            P[i, j] = P[j, i] = next(it)
    eqs = list(Acl.T * P + P * Acl + Q)
    sol = sp.solve(eqs, syms, dict=True)
    if len(sol) != 1 or len(sol[0]) != len(syms):
        return None
    return P.subs(sol[0])
