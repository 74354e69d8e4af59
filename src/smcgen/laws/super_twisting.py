"""Law ``super_twisting``: Levant's super-twisting algorithm on the paper's surface s of (4) (CONTRACT.md 5.1).

From the measurement y: phi, C1, s and dphi/dt exactly as for the proposed laws, and

    u = -B^-1 [ (C1 A11 + A21 - dPhi A12^T P) y1 + (C1 A12 + A22) y2 + f(y)
                + k1 sig(s)^(1/2) - z ],          z_{k+1} = z_k - dt k2 sw(s_k)

with z (m values, z_0 = 0) the controller state.  sig(s)^(1/2) = sign(s) |s|^(1/2) elementwise;
sw is sign, or sat / tanh of s / boundary_layer with ``switching`` (only the z update changes).
On the surface the closed loop is ds/dt = -k1 sig(s)^(1/2) + z + w, dz/dt = -k2 sgn(s):
the gains must dominate |dw/dt| (k2 > L, the Lipschitz bound of w).  Rows record s = sigma = s_k,
vhat = |z_k| (Euclidean), mode = guard = switched = 0.

This is the practitioners' answer to chattering: u is continuous in s (the discontinuity sits
in dz/dt), which is what the paper's "no chattering" claim is held against.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any, ClassVar

from .base import ClosedLoop, Law, LawExpressions, Param

if TYPE_CHECKING:
    import numpy as np

    from .base import UpdatePoint
    from .context import DesignContext

__all__ = ["SuperTwisting"]


def _target(d: Any, ex: LawExpressions, s: Any) -> Any:
    """-k1 sig(s)^(1/2) + z of 5.1, from its definition (sign, abs, the square root)."""
    import sympy as sp

    k1 = d.sym["super_twisting.k1"]
    root = s.applyfunc(lambda e: sp.sign(e) * sp.sqrt(sp.Abs(e)))
    return -k1 * root + sp.Matrix(ex["state"])


class SuperTwisting(Law):
    name: ClassVar[str] = "super_twisting"
    title: ClassVar[str] = "Levant's super-twisting algorithm on s of (4) (needs [controller.super_twisting])"
    short: ClassVar[str] = "Levant's super-twisting algorithm"
    function: ClassVar[str] = "super_twisting"
    table: ClassVar[str | None] = "super_twisting"
    params: ClassVar[tuple[Param, ...]] = (
        Param("k1", "positive", "the square-root term k1 sig(s)^(1/2)"),
        Param("k2", "positive", "the integral term z' = -k2 sgn(s); k2 > L = sup |dw/dt|"),
    )
    needs: ClassVar[str] = "k1 and k2"
    identities: ClassVar[tuple[str, ...]] = ("super_twisting_5_1", "state_updates")
    closed_loop: ClassVar[ClosedLoop | None] = ClosedLoop(
        check="super_twisting_5_1",
        equation="CONTRACT 5.1",
        section="5.1",
        text="-k1 sig(s)^(1/2) + z",
        note="; the gains must dominate |dw/dt| (k2 > L)",
        target=_target,
        listed_when_absent=True,
    )
    update_text: ClassVar[tuple[str, ...]] = ("z -= dt k2 sw(s)",)

    def state_names(self, m: int) -> list[str]:
        return [f"z{i + 1}" for i in range(m)]

    def initial_state(self, m: int, values: Mapping[str, Any]) -> list[float]:
        return [0.0] * m

    def integrators(self, m: int) -> list[int]:
        return list(range(m))  # z

    def update_reference(self, pt: UpdatePoint) -> dict[str, np.ndarray]:
        """z_{k+1} = z_k - dt k2 sw(s_k) (CONTRACT.md 5.1); s logged as it is."""
        k2 = float(pt.controller.tables[self.table].k2)
        return {"s": pt.s, "state_next": pt.xc[: pt.s.size] - pt.dt * k2 * pt.sw(pt.s)}

    def expressions(self, ctx: DesignContext) -> LawExpressions:
        import sympy as sp

        from .symbolic import spow

        k1, k2 = ctx.sym[self.key("k1")], ctx.sym[self.key("k2")]
        z = ctx.symbols("z", ctx.m)
        s = ctx.s
        root = s.applyfunc(lambda e: spow(e, sp.Rational(1, 2)))
        u = -ctx.input_gain_inverse() * (ctx.model_part + k1 * root - z)
        z_next = z - ctx.dt * k2 * s.applyfunc(ctx.switching)
        return {
            "state": list(z),
            "u": u,
            "s": s,
            "sigma": s,
            "vhat": sp.sqrt(sum(e**2 for e in z)),
            "mode": sp.Integer(0),
            "guard": sp.Integer(0),
            "switched": sp.Integer(0),
            "state_next": z_next,
        }
