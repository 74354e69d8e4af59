"""Law ``super_twisting`` (CONTRACT.md 5.1): the closed loop on s that the gains must dominate.

With u of 5.1 substituted in the spec's ODEs (no noise, y = x), s of (4) must obey

    s' = -k1 sig(s)^(1/2) + z + w            (and z' = -k2 sw(s) by construction)

identically in every gain and parameter: the super-twisting algorithm on s, with the
disturbance entering unscaled.  The target is built here from its definition (sign, abs,
the square root) and s of (4) from :func:`smcgen.verify.base.targets`, nothing taken from the law
module or the design under test.
"""

from __future__ import annotations

import sympy as sp

from ..design import Design
from .base import Check, _short, check, identity_residual, targets


@check
def super_twisting_5_1(d: Design) -> Check:
    """5.1: with u of the super-twisting law, s' = -k1 sig(s)^(1/2) + z + w identically."""
    eq = "CONTRACT 5.1"
    law = d.laws.get("super_twisting")
    if law is None:
        return Check(
            "super_twisting_5_1",
            eq,
            True,
            "not applicable: the spec has no [controller.super_twisting] table",
            status="skipped",
            method="-",
        )
    pl = d.spec.plant
    x = sp.Matrix(pl.x)
    xdot = sp.Matrix(pl.dynamics).xreplace(dict(zip(pl.u, list(law["u"]), strict=True)))
    s = targets(d).s  # (4) written from the spec, not the design's s
    sdot = s.jacobian(x) * xdot
    z = sp.Matrix(law["state"])
    k1 = d.sym["k1"]
    root = s.applyfunc(lambda e: sp.sign(e) * sp.sqrt(sp.Abs(e)))
    target = -k1 * root + z + sp.Matrix(pl.w)
    bad, R, how = identity_residual(sdot - target)
    if bad:
        i = bad[0]
        return Check(
            "super_twisting_5_1",
            eq,
            False,
            f"s'_{i + 1} - (-k1 sig(s)^(1/2) + z + w) = {_short(R[i])} != 0: the law does not cancel the plant",
            method="symbolic",
        )
    return Check(
        "super_twisting_5_1",
        eq,
        True,
        "s' = -k1 sig(s)^(1/2) + z + w identically (s of (4) written from the spec, s' differentiated along "
        f"the spec's ODEs with u of 5.1, {how} in every gain and parameter); the gains must dominate |dw/dt| "
        "(k2 > L)",
        residual=0.0,
        method="symbolic",
    )
