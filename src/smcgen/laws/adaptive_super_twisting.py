"""Law ``adaptive_super_twisting``: the super-twisting algorithm with adaptive gains (CONTRACT.md 5.7).

Shtessel, Taleb and Plestan, "A novel adaptive-gain supertwisting sliding mode controller:
methodology and application", Automatica 48 (2012) 759-769, on the paper's surface s of (4).
From the measurement y: phi, C1, s and dphi/dt exactly as for the other laws, and

    u_k = -B^-1 [ (C1 A11 + A21 - dPhi A12^T P) y1 + (C1 A12 + A22) y2 + f(y)
                  + alpha_k * sig(s_k)^(1/2) - z_k ]                       (elementwise alpha_i)
    z_{k+1}       = z_k - dt beta_gain alpha_k * sw(s_k)                    (beta = beta_gain alpha)
    alpha_{k+1,i} = alpha_k,i + dt omega1 sqrt(gamma1 / 2) sign(|s_k,i| - band)   if alpha_k,i > alpha_min
                  = alpha_k,i + dt eta                                             otherwise

with the controller state ``xc = [z (m), alpha (m)]``, z_0 = 0, alpha_0 = alpha0.  sw is sign, or
sat / tanh of s / boundary_layer with ``switching`` (only the z update changes; the sign of the
adaptation is always sign).  On the surface the closed loop is ds/dt = -alpha sig(s)^(1/2) + z + w,
dz/dt = -beta sgn(s): the gains grow while |s_i| > band until they dominate dw/dt, so no bound on
dw/dt is needed (the point of the method), and shrink inside the band.  Rows record s = sigma = s_k,
vhat = |alpha_k| (Euclidean), mode = guard = switched = 0.  ``anti_windup = "freeze"`` holds z (the
integral term, as super-twisting's); alpha adapts (docs/laws.md).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any, ClassVar

from .base import ClosedLoop, Law, LawExpressions, Param

if TYPE_CHECKING:
    import numpy as np

    from .base import UpdatePoint
    from .context import DesignContext

__all__ = ["AdaptiveSuperTwisting"]

_GAINS = ("omega1", "gamma1", "band", "alpha_min", "eta", "beta_gain")


def _target(d: Any, ex: LawExpressions, s: Any) -> Any:
    """-alpha sig(s)^(1/2) + z of 5.7 (elementwise alpha_i), from its definition (sign, abs, the square root)."""
    import sympy as sp

    m = s.rows
    state = list(ex["state"])
    z, alpha = state[:m], state[m:]
    return sp.Matrix([-alpha[i] * sp.sign(s[i]) * sp.sqrt(sp.Abs(s[i])) + z[i] for i in range(m)])


class AdaptiveSuperTwisting(Law):
    name: ClassVar[str] = "adaptive_super_twisting"
    title: ClassVar[str] = (
        "the super-twisting algorithm with adaptive gains (Shtessel, Taleb, Plestan 2012) on s of (4) "
        "(needs [controller.adaptive_super_twisting])"
    )
    short: ClassVar[str] = "adaptive-gain super-twisting, Shtessel-Taleb-Plestan 2012"
    function: ClassVar[str] = "adaptive_super_twisting"
    table: ClassVar[str | None] = "adaptive_super_twisting"
    params: ClassVar[tuple[Param, ...]] = (
        Param("alpha0", "positives", "alpha(0) > 0: a number or m numbers", role="initial"),
        Param("omega1", "positive", "adaptation rate omega1 sqrt(gamma1 / 2)"),
        Param("gamma1", "positive", "adaptation rate omega1 sqrt(gamma1 / 2)"),
        Param("band", "positive", "alpha grows while |s_i| > band, shrinks inside it"),
        Param("alpha_min", "positive", "below it alpha grows at eta"),
        Param("eta", "positive", "the growth rate of alpha below alpha_min"),
        Param("beta_gain", "positive", "beta = beta_gain alpha (the paper's 2 epsilon)"),
    )
    needs: ClassVar[str] = "alpha0, omega1, gamma1, band, alpha_min, eta and beta_gain"
    identities: ClassVar[tuple[str, ...]] = ("adaptive_super_twisting_5_7", "state_updates")
    closed_loop: ClassVar[ClosedLoop | None] = ClosedLoop(
        check="adaptive_super_twisting_5_7",
        equation="CONTRACT 5.7",
        section="5.7",
        text="-alpha sig(s)^(1/2) + z",
        note="; alpha adapts until alpha and beta = beta_gain alpha dominate dw/dt (no bound on it needed)",
        target=_target,
    )
    update_text: ClassVar[tuple[str, ...]] = (
        "z -= dt beta_gain alpha sw(s)",
        "alpha += dt omega1 sqrt(gamma1/2) sign(|s| - band) above alpha_min, dt eta below",
    )
    implicit: ClassVar[str | None] = "twisting"

    def state_names(self, m: int) -> list[str]:
        return [f"z{i + 1}" for i in range(m)] + [f"alpha{i + 1}" for i in range(m)]

    def initial_state(self, m: int, values: Mapping[str, Any]) -> list[float]:
        a0 = values[self.key("alpha0")]
        alpha = [float(v) for v in a0] if isinstance(a0, (list, tuple)) else [float(a0)] * m
        return [0.0] * m + alpha

    def integrators(self, m: int) -> list[int]:
        return list(range(m))  # z; alpha adapts

    def expressions(self, ctx: DesignContext) -> LawExpressions:
        import sympy as sp

        from .symbolic import spow

        omega1, gamma1, band, alpha_min, eta, beta_gain = (ctx.sym[self.key(k)] for k in _GAINS)
        m, dt, s = ctx.m, ctx.dt, ctx.s
        z, alpha = ctx.symbols("z", m), ctx.symbols("alpha", m)
        root = s.applyfunc(lambda e: spow(e, sp.Rational(1, 2)))
        u = -ctx.input_gain_inverse() * (ctx.model_part + sp.Matrix([alpha[i] * root[i] for i in range(m)]) - z)
        sw = s.applyfunc(ctx.switching)
        z_next = sp.Matrix([z[i] - dt * beta_gain * alpha[i] * sw[i] for i in range(m)])
        # switching code 3 (CONTRACT.md 5.11): the implicit super-twisting step (docs/laws.md (I5)-(I7)) with the
        # sample's gains k1 = alpha_k, k2 = beta_gain alpha_k held over the sample; alpha adapts as in 5.7
        from .super_twisting import implicit_super_twisting

        u_imp, z_imp = implicit_super_twisting(ctx, z, list(alpha), [beta_gain * a_ for a_ in alpha])
        u = ctx.implicit(u, u_imp)
        z_next = ctx.implicit(z_next, z_imp)
        rate = omega1 * sp.sqrt(gamma1 / 2)
        alpha_next = sp.Matrix(
            [
                sp.Piecewise(
                    (alpha[i] + dt * rate * sp.sign(sp.Abs(s[i]) - band), alpha[i] > alpha_min),
                    (alpha[i] + dt * eta, True),
                )
                for i in range(m)
            ]
        )
        return {
            "state": [*z, *alpha],
            "u": u,
            "s": s,
            "sigma": s,
            "vhat": sp.sqrt(sum(a**2 for a in alpha)),
            "mode": sp.Integer(0),
            "guard": sp.Integer(0),
            "switched": sp.Integer(0),
            "state_next": z_next.col_join(alpha_next),
        }

    def update_reference(self, pt: UpdatePoint) -> dict[str, np.ndarray]:
        """z and alpha of CONTRACT.md 5.7 one sample on; s logged as it is."""
        import numpy as np

        g = pt.controller.tables[self.table]
        m = pt.s.size
        z, alpha = pt.xc[:m], pt.xc[m : 2 * m]
        if pt.controller.switching == "implicit":  # (I5)-(I6) with k2 = beta_gain alpha_k per channel
            k2 = float(g.beta_gain) * alpha
            pz = pt.s + pt.dt * z
            lam = np.where(np.abs(pz) <= pt.dt**2 * k2, pz / np.maximum(pt.dt**2 * k2, 1e-300), np.sign(pz))
            z_next = z - pt.dt * k2 * lam
        else:
            z_next = z - pt.dt * float(g.beta_gain) * alpha * pt.sw(pt.s)
        rate = float(g.omega1) * np.sqrt(float(g.gamma1) / 2)
        grow = alpha + pt.dt * rate * np.sign(np.abs(pt.s) - float(g.band))
        alpha_next = np.where(alpha > float(g.alpha_min), grow, alpha + pt.dt * float(g.eta))
        return {"s": pt.s, "state_next": np.concatenate([z_next, alpha_next])}

    def implicit_gains(self, table: Any, xc: np.ndarray, m: int) -> tuple[np.ndarray, np.ndarray]:
        """k1 = alpha_k and k2 = beta_gain alpha_k per channel at controller state ``xc`` ((I5) with 5.7's gains)."""
        import numpy as np

        alpha = np.asarray(xc[m : 2 * m], float)
        return alpha, float(table.beta_gain) * alpha
