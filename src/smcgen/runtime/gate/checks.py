"""The gate's design checks with the run's numbers (docs/gate.md): P re-solved from (3), Assumption 1,
A11 - A12 F Hurwitz, Q and P positive definite; the input gain's conditioning (CONTRACT.md 5.4); the
reference's grid and consistency (5.2)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ...artifacts.manifest import Manifest
from ...core import rules
from ...core.errors import SpecError
from ...core.numeric import reference_residual

#: relative residual of (3) accepted for P (the solver reaches about 1e-15)
RESIDUAL_TOL = 1e-9


@dataclass(frozen=True)
class DesignCheck:
    """One numeric design check of the gate (the runtime counterpart of ``smcgen verify``'s)."""

    name: str
    equation: str
    passed: bool
    detail: str


# --------------------------------------------------------------------------- the design with new numbers


def _fmt(a: np.ndarray) -> str:
    return np.array2string(np.asarray(a), precision=4, separator=", ", suppress_small=False).replace("\n", "")


def design_checks(A11: np.ndarray, A12: np.ndarray, F: np.ndarray, Q: np.ndarray, P: np.ndarray) -> list[DesignCheck]:
    """The design assumptions of CONTRACT.md section 1, numerically."""
    r = A11.shape[0]
    ctrb = np.hstack([np.linalg.matrix_power(A11, k) @ A12 for k in range(r)])
    rank = int(np.linalg.matrix_rank(ctrb))
    Acl = A11 - A12 @ F
    lam = np.linalg.eigvals(Acl)
    sym_q = bool(np.array_equal(Q, Q.T))
    q_eig = np.linalg.eigvalsh(0.5 * (Q + Q.T))
    finite_p = bool(np.all(np.isfinite(P)))
    p_eig = np.linalg.eigvalsh(P) if finite_p else np.array([math.nan])
    res = (
        float(np.linalg.norm(Acl.T @ P + P @ Acl + Q)) / max(float(np.linalg.norm(Q)), 1e-300) if finite_p else math.inf
    )
    return [
        DesignCheck(
            "assumption_1_controllable", "Assumption 1", rank == r, f"rank [A12, A11 A12, ...] = {rank} of {r}"
        ),
        DesignCheck(
            "closed_loop_hurwitz", "(3)", bool(np.all(lam.real < 0)), f"eigenvalues of A11 - A12 F: {_fmt(lam)}"
        ),
        DesignCheck(
            "q_positive_definite",
            "(3)",
            sym_q and bool(q_eig.min() > 0),
            f"Q {'symmetric' if sym_q else 'not symmetric'}, eigenvalues {_fmt(q_eig)}",
        ),
        DesignCheck(
            "p_solves_3",
            "(3)",
            finite_p and bool(p_eig.min() > 0) and bool(res <= RESIDUAL_TOL),
            f"P eigenvalues {_fmt(p_eig)}, relative residual of (3) {res:.2e}"
            + ("" if finite_p else " ((3) is singular: eigenvalues of A11 - A12 F sum to zero)"),
        ),
    ]


def _check_plant_finite(
    man: Manifest, changed: list[str], x0: np.ndarray, p: np.ndarray, blocks: tuple[np.ndarray, ...]
) -> None:
    """A plant parameter override must leave the plant's equations real and finite (SpecError otherwise).

    What the spec's rule checks symbolically (``sqrt(a)`` with ``a < 0``, a division by zero), checked
    on every entry of a number (``--set``, ``--vary``, a runs file, ``export --set``, ``overrides=``):
    the blocks A11, A12, B of (1)-(2) at x0 and the plant's right-hand side at x0 with u = w = 0.
    """
    fine = all(bool(np.all(np.isfinite(b))) for b in blocks)
    if fine:
        rhs = man.deserialize(f"{man.name}_rhs")
        xdot = np.asarray(rhs(x0, np.zeros(man.m), np.zeros(man.m), p), float)
        fine = bool(np.all(np.isfinite(xdot)))
    if not fine:
        shown = ", ".join(changed)
        raise SpecError(
            f"{shown}: expected values with which the plant's equations are real and finite, found a NaN or "
            "an infinity in the plant at x0 with these values (e.g. the square root of a negative number)"
        )


def reference_grid(man: Manifest, function: str, theta: np.ndarray, N: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """x_r and d/dt x_r at t_k = k dt, k = 0..N: two ``(N + 1, n)`` arrays (the generated ``<name>_ref_<scenario>``)."""
    fr = man.deserialize(function).map(N + 1)
    T = np.arange(N + 1) * dt
    R, RD = fr(T.reshape(1, -1), np.repeat(np.asarray(theta, float).reshape(-1, 1), N + 1, axis=1))
    return np.asarray(R, float).T, np.asarray(RD, float).T


def _check_reference(man: Manifest, sc: rules.ScenarioValues, theta: np.ndarray, A11: Any, A12: Any) -> None:
    """Re-check the reference of scenario ``sc`` that simplification could not prove against the x1 equations,
    with these numbers."""
    scen, ref_entry = sc.name, man["scenarios"][sc.name]["reference"]
    R, RD = reference_grid(man, ref_entry["function"], theta, sc.steps, sc.dt)
    ok, k, i, res, _ = reference_residual(R, RD, A11, A12)
    if not ok:  # the message of the spec path (smcgen.model.spec.reference_message)
        raise SpecError(
            f"scenario.{scen}.reference: the x1 equations are not satisfied: {ref_entry['equations'][i]} "
            f"(|residual| = {res:.3g} at t = {k * sc.dt:g})"
        )
