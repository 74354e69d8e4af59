"""P from the Lyapunov equation (3).

(3) as printed:  (A11 - A12 F)^T P + P (A11 - A12 F) = -Q.

``control.lyap(A, Q)`` solves ``A X + X A^T + Q = 0``; with ``A := (A11 - A12 F)^T``
that is exactly (3).  The residual is reported relative to ``|Q|``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np

if TYPE_CHECKING:
    import sympy as sp

__all__ = [
    "LyapunovSolution",
    "closed_loop_matrix",
    "implied_Q",
    "lyapunov_singular",
    "residual_3",
    "solve_3",
    "solve_P",
    "solve_P_exact",
]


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
    scale = max(1.0, float(np.abs(lam).max())) if lam.size else 1.0
    return bool(np.abs(lam[:, None] + lam[None, :]).min() <= rtol * scale)


def solve_3(Acl: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """P of (3), ``Acl^T P + P Acl = -Q``, symmetrised: smcgen's one solver of (3).

    The design (:func:`solve_P`), the gate (an override that moves A11, A12, F or Q) and the paper's
    applications call it. ``control.lyap(Acl^T, Q, method="scipy")`` (the design card's solver; method pinned:
    SciPy's Bartels-Stewart, so that a spec and an override with the same numbers give the same bits, which
    slycot would not); a non-symmetric Q (a failed design assumption, reported by the checks), which
    ``control.lyap`` refuses, by the same SciPy routine directly. NaN where (3) is singular. python-control and
    SciPy are imported here, when P is solved, never at import.
    """
    Q = np.asarray(Q, float)
    if lyapunov_singular(Acl):
        return np.full(Q.shape, np.nan)
    P: np.ndarray
    if np.allclose(Q, Q.T, rtol=0, atol=0):
        import control  # python-control; imported here so that the runtime imports it only to solve (3)

        P = np.asarray(control.lyap(Acl.T, Q, method="scipy"), float)
    else:
        import scipy.linalg

        P = np.asarray(scipy.linalg.solve_continuous_lyapunov(Acl.T, -Q), float)
    sym: np.ndarray = 0.5 * (P + P.T)
    return sym


def solve_P(A11: np.ndarray, A12: np.ndarray, F: np.ndarray, Q: np.ndarray) -> LyapunovSolution:
    """Solve (3) for P with :func:`solve_3` (``control.lyap``; see there).

    Where (3) is singular (eigenvalues of A11 - A12 F with lambda_i + lambda_j = 0), P is
    NaN and the residual infinite: the checks then fail with that reason instead of
    using a meaningless P.
    """
    Acl = closed_loop_matrix(A11, A12, F)
    Q = np.asarray(Q, float)
    if lyapunov_singular(Acl):
        return LyapunovSolution(np.full_like(Q, np.nan), Q, Acl, float("inf"), "singular")
    P = solve_3(Acl, Q)
    return LyapunovSolution(P, Q, Acl, residual_3(Acl, P, Q), "control.lyap")


def implied_Q(A11: np.ndarray, A12: np.ndarray, F: np.ndarray, P: np.ndarray) -> LyapunovSolution:
    """Where the spec gives P: the Q that (3) implies, Q = -(Acl^T P + P Acl)."""
    Acl = closed_loop_matrix(A11, A12, F)
    P = np.asarray(P, float)
    Q = -(Acl.T @ P + P @ Acl)
    return LyapunovSolution(P, Q, Acl, residual_3(Acl, P, Q), "spec")


def solve_P_exact(Acl: sp.Matrix, Q: sp.Matrix) -> sp.Matrix | None:
    """Exact rational solution of (3) by SymPy, or ``None`` if (3) is singular."""
    import sympy as sp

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
