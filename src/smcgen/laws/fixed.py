"""Law ``fixed``: (13) with the known disturbance bound v as the gain (vhat = v)."""

from __future__ import annotations

from typing import TYPE_CHECKING, ClassVar

from .base import LawExpressions
from .ntsm import ProposedLaw, core

if TYPE_CHECKING:
    from .context import DesignContext

__all__ = ["Fixed"]


class Fixed(ProposedLaw):
    name: ClassVar[str] = "fixed"
    title: ClassVar[str] = "(13): the NTSM law with the known disturbance bound v"
    short: ClassVar[str] = "(13) with the known bound v"
    function: ClassVar[str] = "fixed"
    requires_why: ClassVar[dict[str, str]] = {"v": "the known bound v"}
    quasi_sliding: ClassVar[str | None] = "bound"
    identities: ClassVar[tuple[str, ...]] = ("sigma_dot_13_14", "reaching_16", "state_updates")
    update_text: ClassVar[tuple[str, ...]] = ("I += dt sig(s)^(a/b)",)

    def expressions(self, ctx: DesignContext) -> LawExpressions:
        import sympy as sp

        from .symbolic import replace

        k = core(ctx)
        v = ctx.sym["v"]
        I_next = k.I + ctx.dt * k.spow
        return {
            "state": [*k.I, k.va, k.mode],
            "u": replace(k.u_vhat, {k.vhat: v}),
            "s": ctx.s,
            "sigma": k.sigma,
            "vhat": v,
            "mode": k.mode,
            "guard": sp.Integer(0),
            "switched": sp.Integer(0),
            "state_next": I_next.col_join(sp.Matrix([k.va, k.mode])),
        }
