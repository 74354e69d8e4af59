"""Verification checks of a design, each a named function with its equation number.

A check returns a :class:`Check`; :func:`run_checks` runs the registry.  The
design assumptions of CONTRACT.md section 1 (Assumption 1, Hurwitz, Q > 0,
P solving (3)) are ``assumption=True``: ``generate`` refuses a design that fails
one of them unless forced.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np

from .design import Design

__all__ = ["Check", "CHECKS", "check", "run_checks"]

RESIDUAL_TOL = 1e-9


@dataclass(frozen=True)
class Check:
    """The outcome of one check."""

    name: str
    equation: str
    passed: bool
    detail: str
    residual: float | None = None
    assumption: bool = False

    def as_dict(self) -> dict:
        return asdict(self)


CheckFn = Callable[[Design], Check]
CHECKS: list[CheckFn] = []


def check(fn: CheckFn) -> CheckFn:
    """Register ``fn`` as a verification check."""
    CHECKS.append(fn)
    return fn


def _blocks(d: Design) -> tuple[np.ndarray, np.ndarray]:
    vals = d.spec.plant.parameter_values
    return np.array(d.rf.A11.subs(vals), float), np.array(d.rf.A12.subs(vals), float)


@check
def assumption_1_controllable(d: Design) -> Check:
    """Assumption 1: (A11, A12) completely controllable (Kalman rank)."""
    A11, A12 = _blocks(d)
    r = A11.shape[0]
    blocks = [A12]
    for _ in range(r - 1):
        blocks.append(A11 @ blocks[-1])
    rank = int(np.linalg.matrix_rank(np.hstack(blocks)))
    return Check("assumption_1_controllable", "Assumption 1", rank == r,
                 f"rank [A12, A11 A12, ...] = {rank}, need {r}", assumption=True)


@check
def closed_loop_hurwitz(d: Design) -> Check:
    """A11 - A12 F is Hurwitz (needed for a positive definite P in (3))."""
    eig = np.linalg.eigvals(d.lyap.Acl)
    worst = float(eig.real.max())
    return Check("closed_loop_hurwitz", "(3)", worst < 0,
                 f"max Re eig(A11 - A12 F) = {worst:.6g}", assumption=True)


@check
def q_positive_definite(d: Design) -> Check:
    """Q symmetric positive definite (given, or implied by a given P)."""
    Q = d.lyap.Q
    sym = float(np.abs(Q - Q.T).max())
    lam = float(np.linalg.eigvalsh(0.5 * (Q + Q.T)).min())
    ok = sym <= 1e-12 * max(1.0, float(np.abs(Q).max())) and lam > 0
    where = "given" if d.lyap.source == "control.lyap" else "implied by the spec's P"
    return Check("q_positive_definite", "(3)", ok, f"Q {where}: asymmetry {sym:.3g}, lambda_min = {lam:.6g}",
                 assumption=True)


@check
def p_solves_3(d: Design) -> Check:
    """P symmetric positive definite and (A11 - A12F)^T P + P(A11 - A12F) = -Q."""
    P = d.lyap.P
    lam = float(np.linalg.eigvalsh(0.5 * (P + P.T)).min())
    res = d.lyap.residual
    if d.lyap.source == "spec":
        ok = lam > 0 and bool(np.linalg.eigvalsh(0.5 * (d.lyap.Q + d.lyap.Q.T)).min() > 0)
        detail = (f"P given by the spec: lambda_min(P) = {lam:.6g}; the Q it implies is "
                  f"{np.array2string(d.lyap.Q, precision=6)}")
    else:
        ok = lam > 0 and res <= RESIDUAL_TOL
        detail = f"P from control.lyap: relative residual {res:.3g}, lambda_min(P) = {lam:.6g}"
    return Check("p_solves_3", "(3)", ok, detail, residual=res, assumption=True)


def run_checks(d: Design, *, assumptions_only: bool = False) -> list[Check]:
    """Run every registered check (or only the design assumptions)."""
    out = [fn(d) for fn in CHECKS]
    return [c for c in out if c.assumption] if assumptions_only else out
