"""The laws' own closed loops on s (CONTRACT.md 5.1, 5.7): the sliding dynamics their u must produce.

A law that declares :attr:`smcgen.laws.Law.closed_loop` gets one check here, named by it (e.g.
``super_twisting_5_1``): with its u substituted in the spec's ODEs (no noise, y = x), s of (4) must obey

    s' = target + w                  (super-twisting: target = -k1 sig(s)^(1/2) + z)

identically in every gain and parameter, the disturbance entering unscaled.  s of (4) comes from
:func:`smcgen.verify.base.targets` (written from the spec, not the design's s); the target is the
law's declaration, built from the contract's definition (sign, abs, the square root) on the design's
symbols.  The check is listed where the law is derived (and, for a law with ``listed_when_absent``,
in every design, skipped where it is not).
"""

from __future__ import annotations

import sympy as sp

from ..derivation.design import Design
from ..laws import REGISTRY, Law
from ..laws.base import ClosedLoop
from .base import LISTED, Check, CheckFn, _short, check, identity_residual, targets

__all__ = ["CLOSED_LOOP_CHECKS", "closed_loop_check"]


def closed_loop_check(law: Law, cl: ClosedLoop) -> CheckFn:
    """The check of one law's closed loop (see the module docstring)."""

    def run(d: Design) -> Check:
        ex = d.laws.get(law.name)
        if ex is None:
            return Check(
                cl.check,
                cl.equation,
                True,
                f"not applicable: the spec has no [controller.{law.table}] table",
                status="skipped",
                method="-",
            )
        assert cl.target is not None
        pl = d.spec.plant
        x = sp.Matrix(pl.x)
        xdot = sp.Matrix(pl.dynamics).xreplace(dict(zip(pl.u, list(ex["u"]), strict=True)))
        s = targets(d).s  # (4) written from the spec, not the design's s
        sdot = s.jacobian(x) * xdot
        target = cl.target(d, ex, s) + sp.Matrix(pl.w)
        bad, R, how = identity_residual(sdot - target)
        if bad:
            i = bad[0]
            return Check(
                cl.check,
                cl.equation,
                False,
                f"s'_{i + 1} - ({cl.text} + w) = {_short(R[i])} != 0: the law does not cancel the plant",
                method="symbolic",
            )
        return Check(
            cl.check,
            cl.equation,
            True,
            f"s' = {cl.text} + w identically (s of (4) written from the spec, s' differentiated along "
            f"the spec's ODEs with u of {cl.section}, {how} in every gain and parameter){cl.note}",
            residual=0.0,
            method="symbolic",
        )

    run.__name__ = run.__qualname__ = cl.check
    run.__doc__ = f"{cl.section}: with u of law {law.name}, s' = {cl.text} + w identically."
    if not cl.listed_when_absent:
        LISTED[cl.check] = lambda d: law.name in d.laws
    return check(run)


#: the registered checks, by name, in the registry's order
CLOSED_LOOP_CHECKS: dict[str, CheckFn] = {
    law.closed_loop.check: closed_loop_check(law, law.closed_loop)
    for law in REGISTRY.values()
    if law.closed_loop is not None
}
