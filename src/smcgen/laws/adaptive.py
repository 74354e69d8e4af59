"""Law ``adaptive``: (21)-(24), the adaptive gain (23) switching to the barrier function (24) by (22).

The v-hat selection, the guard and the mode / v_a updates of CONTRACT.md section 3 are
SymPy ``Piecewise`` expressions like the law, so notebooks print them too.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, ClassVar

from .base import LawExpressions
from .ntsm import ProposedLaw, core

if TYPE_CHECKING:
    from .context import DesignContext

__all__ = ["Adaptive"]


class Adaptive(ProposedLaw):
    name: ClassVar[str] = "adaptive"
    title: ClassVar[str] = "(21)-(24): adaptive gain, then the barrier function after the switch (22)"
    short: ClassVar[str] = "(21)-(24)"
    function: ClassVar[str] = "adaptive"
    adapts: ClassVar[bool] = True
    quasi_sliding: ClassVar[str | None] = "switch"
    identities: ClassVar[tuple[str, ...]] = ("sigma_dot_21", "switch_rule_22", "state_updates")
    update_text: ClassVar[tuple[str, ...]] = ("I += dt sig(s)^(a/b)", "v_a += dt Gamma |sigma| before the switch")

    def expressions(self, ctx: DesignContext) -> LawExpressions:
        import sympy as sp

        from .symbolic import replace

        half = sp.Rational(1, 2)
        k = core(ctx)
        sym = ctx.sym
        eps, sf, vmax, sat, Gam = sym["epsilon"], sym["switch_fraction"], sym["v_max"], sym["saturate"], sym["Gamma"]
        mode, va, nsig = k.mode, k.va, k.norm_sigma
        in_barrier = mode >= half
        guard = sp.Piecewise((1, sp.And(in_barrier, nsig >= eps)), (0, True))
        v_guard = sp.Piecewise((vmax, sat >= half), (va, True))  # the guard's gain: saturate | readapt
        vhat = sp.Piecewise((va, mode < half), (k.v_psb, nsig < eps), (v_guard, True))
        fires = sp.And(mode < half, sf > 0, nsig <= sf * eps)
        switched = sp.Piecewise((1, fires), (0, True))
        mode_next = sp.Piecewise(
            (switched, mode < half),
            (sp.Piecewise((0, sp.And(nsig >= eps, sat < half)), (1, True)), True),
        )
        va_next = sp.Piecewise((va + ctx.dt * Gam * nsig, mode < half), (va, True))
        I_next = k.I + ctx.dt * k.spow
        return {
            "state": [*k.I, va, mode],
            "u": replace(k.u_vhat, {k.vhat: vhat}),
            "s": ctx.s,
            "sigma": k.sigma,
            "vhat": vhat,
            "mode": mode,
            "guard": guard,
            "switched": switched,
            "state_next": I_next.col_join(sp.Matrix([va_next, mode_next])),
        }
