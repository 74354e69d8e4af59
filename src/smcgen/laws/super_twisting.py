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

__all__ = ["SuperTwisting", "implicit_super_twisting"]


def implicit_super_twisting(ctx: DesignContext, z: Any, k1: Any = None, k2: Any = None) -> tuple[Any, Any]:
    """u and z_{k+1} of the implicit super-twisting step (Brogliato, Polyakov, Efimov, IEEE TAC 2020), closed form.

    Per channel, with h = dt and the nominal one-step prediction of the loop s' = v + w held over the
    sample (the model part cancelled), the backward-Euler step

        s+ = s + h (-k1 sig(s+)^(1/2) + z+),   z+ = z - h k2 lam,   lam in Sgn(s+)              (I5)

    gives with p = s + h z:  lam = p / max(|p|, h^2 k2);  s+ = 0 where |p| <= h^2 k2, else
    s+ = sign(p) r^2 with r = (-h k1 + sqrt(h^2 k1^2 + 4 (|p| - h^2 k2))) / 2, the root >= 0 of
    r^2 + h k1 r = |p| - h^2 k2 (I6).  The control applies v = -k1 sig(s+)^(1/2) + z+ over the sample:

        u = -B^-1 [model part + k1 sign(p) r - z+],   z_{k+1} = z+                            (I7)
    """
    import sympy as sp

    from .symbolic import implicit_channels

    h, m = ctx.dt, ctx.m
    # the gains per channel: the law's constants (super_twisting), or the adapted ones held over the sample
    g1 = [ctx.sym["super_twisting.k1"]] * m if k1 is None else list(k1)
    g2 = [ctx.sym["super_twisting.k2"]] * m if k2 is None else list(k2)
    pred = ctx.s + h * z
    thr = [h**2 * g for g in g2]
    lam = implicit_channels(pred, sp.Matrix(thr))
    z_next = sp.Matrix([z[i] - h * g2[i] * lam[i] for i in range(m)])
    excess = [sp.Max(sp.Abs(q) - t, 0, evaluate=False) for q, t in zip(pred, thr, strict=True)]
    r = [(-h * g + sp.sqrt(h**2 * g**2 + 4 * ex)) / 2 for g, ex in zip(g1, excess, strict=True)]
    root = sp.Matrix([g1[i] * sp.sign(pred[i]) * r[i] for i in range(m)])
    u = -ctx.input_gain_inverse() * (ctx.model_part + root - z_next)
    return u, z_next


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
    implicit: ClassVar[str | None] = "twisting"

    def state_names(self, m: int) -> list[str]:
        return [f"z{i + 1}" for i in range(m)]

    def initial_state(self, m: int, values: Mapping[str, Any]) -> list[float]:
        return [0.0] * m

    def integrators(self, m: int) -> list[int]:
        return list(range(m))  # z

    def update_reference(self, pt: UpdatePoint) -> dict[str, np.ndarray]:
        """z_{k+1} = z_k - dt k2 sw(s_k) (CONTRACT.md 5.1); s logged as it is.  Implicit (5.11, (I5)-(I6)):
        lam = p / max(|p|, dt^2 k2) per channel with p = s + dt z in place of sw(s)."""
        import numpy as np

        k2 = float(pt.controller.tables[self.table].k2)
        z = pt.xc[: pt.s.size]
        if pt.controller.switching == "implicit":
            pz = pt.s + pt.dt * z
            lam = np.where(np.abs(pz) <= pt.dt**2 * k2, pz / (pt.dt**2 * k2), np.sign(pz))
            return {"s": pt.s, "state_next": z - pt.dt * k2 * lam}
        return {"s": pt.s, "state_next": z - pt.dt * k2 * pt.sw(pt.s)}

    def implicit_gains(self, table: Any, xc: np.ndarray, m: int) -> tuple[np.ndarray, np.ndarray]:
        """k1 and k2 per channel at controller state ``xc`` (verify's implicit inclusion, (I5))."""
        import numpy as np

        return np.full(m, float(table.k1)), np.full(m, float(table.k2))

    def expressions(self, ctx: DesignContext) -> LawExpressions:
        import sympy as sp

        from .symbolic import spow

        k1, k2 = ctx.sym[self.key("k1")], ctx.sym[self.key("k2")]
        z = ctx.symbols("z", ctx.m)
        s = ctx.s
        root = s.applyfunc(lambda e: spow(e, sp.Rational(1, 2)))
        u = -ctx.input_gain_inverse() * (ctx.model_part + k1 * root - z)
        z_next = z - ctx.dt * k2 * s.applyfunc(ctx.switching)
        # switching code 3 (CONTRACT.md 5.11): the implicit super-twisting of Brogliato, Polyakov and Efimov
        # (docs/laws.md, (I5)-(I7)); u and z_next as a whole get the extra branch, so codes 0-2 keep their bits
        u_imp, z_imp = implicit_super_twisting(ctx, z)
        u = ctx.implicit(u, u_imp)
        z_next = ctx.implicit(z_next, z_imp)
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
