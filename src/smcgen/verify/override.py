"""An override path through the gate (issue 26): a new F must come with the P that solves (3) for it.

``simulate --set F=...``, sweeps and ``tune`` change numbers after generation; :func:`smcgen.runtime.gate.resolve`
checks them and re-solves P from (3).  The design checks see only the spec's numbers, so a gate that
kept the spec's P for a new F passed them.  This check resolves one override of F (1.5 F: the same
closed-loop structure, other poles) through the gate on the design's own manifest and checks that the
P the generated code would read (the resolved parameter values) solves

    (A11 - A12 F')^T P + P (A11 - A12 F') = -Q                                            (3)

with A11, A12 the Jacobians of the spec's ODE text (not the regular form under test) and Q the spec's.
"""

from __future__ import annotations

import numpy as np

from ..derivation.design import Design
from .base import Check, check

TOL = 1e-9
SCALE = 1.5
NAME, EQ = "gate_override_3", "(3), CONTRACT 5.6"


@check
def gate_override_3(d: Design) -> Check:
    """(3) with an overridden F: the gate re-solves P (CONTRACT.md 5.6 overrides)."""
    from .independent import independent

    name, eq = NAME, EQ
    spec = d.spec
    if spec.controller.Q is None:
        return Check(name, eq, True, "not applicable: the spec gives P, not Q (P is kept)", status="skipped",
                     method="-")  # fmt: skip
    F = np.array(spec.controller.F.tolist(), float) * SCALE
    Q = np.array(spec.controller.Q.tolist(), float)
    ref = independent(d)
    p0 = np.array([float(d.values.get(s, 0.0) or 0.0) for s in ref.params])  # only the plant's entries matter
    A11, A12, _ = ref.blocks()(np.zeros(spec.plant.n), p0)
    F0 = np.array(spec.controller.F.tolist(), float)
    if not np.all(np.linalg.eigvals(A11 - A12 @ F0).real < 0):  # the spec's own design fails (3): its checks say so
        return Check(name, eq, True, "not applicable: A11 - A12 F of the spec is not Hurwitz (closed_loop_hurwitz)",
                     status="skipped", method="-")  # fmt: skip
    P = _resolved_P(d, F, A11 - A12 @ F0, Q)
    if isinstance(P, Check):
        return P
    if P.shape != Q.shape:
        return Check(name, eq, False, f"the resolved P has shape {P.shape}, Q {Q.shape}")
    res = _residual(A11 - A12 @ F, P, Q)
    ok = res <= TOL
    detail = (
        f"F overridden to {SCALE} F through smcgen.runtime.gate.resolve: the P packed for the run solves (3) with it, "
        f"relative residual {res:.2g} (need <= {TOL:g})"
        if ok
        else f"F overridden to {SCALE} F: the P packed for the run does not solve (3) with it, relative residual "
        f"{res:.3g} (the gate kept another F's P?)"
    )
    return Check(name, eq, ok, detail, residual=res, method="numeric")


def _resolved_P(d: Design, F: np.ndarray, Acl0: np.ndarray, Q: np.ndarray) -> np.ndarray | Check:
    """The P the gate packs for the override F (the check's outcome where it cannot be judged: the override
    refused, the spec's own P not solving (3) with Acl0 = A11 - A12 F of the spec, no unique P for F)."""
    from .artifacts import memory_artifacts

    name, eq = NAME, EQ
    try:
        art = memory_artifacts(d)
        P0 = np.asarray(art.resolve(None, None, {}, force=True).values["P"], float)
        rv = art.resolve(None, None, {"F": F.tolist()}, force=True)
    except Exception as exc:  # the override refused, or the gate fails: a finding of this check
        return Check(name, eq, False, f"F = {SCALE} F of the spec could not be resolved: {type(exc).__name__}: {exc}")
    if not _residual(Acl0, P0, Q) <= TOL:  # the premise: the spec's own numbers solve (3) (p_solves_3)
        return Check(name, eq, True, "not applicable: the spec's own P does not solve (3) (p_solves_3, "
                     "q_positive_definite say why)", status="skipped", method="-")  # fmt: skip
    P = np.asarray(rv.values["P"], float)
    if not np.all(np.isfinite(P)):
        return Check(name, eq, True, f"not applicable: (3) has no unique P for {SCALE} F", status="skipped",
                     method="-")  # fmt: skip
    return P


def _residual(Acl: np.ndarray, P: np.ndarray, Q: np.ndarray) -> float:
    """max |Acl^T P + P Acl + Q| / max |Q| (NaN where P is not finite)."""
    with np.errstate(all="ignore"):
        return float(np.abs(Acl.T @ P + P @ Acl + Q).max() / max(float(np.abs(Q).max()), 1e-300))
