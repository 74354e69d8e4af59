"""Law ``reference``: the comparison method of [1], reconstructed (docs/reference_method.md).

zeta = G x1, zeta' = G (A11 x1 + A12 x2) from the model, and

    sigma_r = zeta + sig(zeta')^(p/q) / beta,
    u = (G A12 B)^-1 [ -beta (q/p) sig(zeta')^(2 - p/q) - (k + eta) sw(sigma_r) - G A11 zeta'... ]

with the adaptive gain k' = rate |sigma_r| (controller state ``xc = [k]``, k_0 = k0).
Its rows record s = zeta, sigma = sigma_r, vhat = k, mode = 0.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any, ClassVar

from .base import Law, LawExpressions

if TYPE_CHECKING:
    from .base import Tables
    from .context import DesignContext

__all__ = ["Reference"]


class Reference(Law):
    name: ClassVar[str] = "reference"
    title: ClassVar[str] = "the comparison method of [1] (reconstructed; needs [controller.reference])"
    function: ClassVar[str] = "reference"
    table: ClassVar[str | None] = "reference"
    parameters: ClassVar[tuple[str, ...]] = ("reference.G", "reference.beta", "reference.eta", "reference.rate")

    def state_names(self, m: int) -> list[str]:
        return ["k"]

    def initial_state(self, m: int, values: Mapping[str, Any]) -> list[float]:
        return [float(values["reference.k0"])]

    def available(self, c: Tables) -> bool:
        return c.reference is not None

    def expressions(self, ctx: DesignContext) -> LawExpressions:
        import sympy as sp

        from .symbolic import implicit_channels, spow

        rf, sym = ctx.rf, ctx.sym
        ref = ctx.spec.controller.reference
        assert ref is not None
        G, beta, eta, rate = sym["G"], sym["beta"], sym["eta"], sym["rate"]
        k = ctx.symbol("k")
        p, q = ref.exponent
        e = sp.Rational(p, q)
        x1, x2 = ctx.error1, ctx.error2  # the plant's x1, x2; tracking: the error e1, e2 (CONTRACT.md 5.2)
        x1dot = rf.A11 * x1 + rf.A12 * x2
        zeta = G * x1
        zdot = G * x1dot
        sigma_r = zeta + zdot.applyfunc(lambda z: spow(z, e)) / beta
        sw = sigma_r.applyfunc(ctx.switching)
        # switching code 3 (CONTRACT.md 5.11): sigma_r' = -(e / beta) |zeta'_i|^(e - 1) (k + eta) sw_i per channel
        # (the zeta' terms cancel), so sigma_r+ = sigma_r - dt g_i lam_i with that gain g_i (docs/laws.md, (I4))
        layers = zdot.applyfunc(lambda z: ctx.dt * e / beta * sp.Abs(z) ** (e - 1) * (k + eta))
        sw = ctx.implicit(sw, implicit_channels(sigma_r, layers))
        r2 = rf.A21 * x1 + rf.A22 * x2 + ctx.f_model
        target = -beta * sp.Rational(q, p) * zdot.applyfunc(lambda z: spow(z, 2 - e)) - (k + eta) * sw
        # (G A12 B)^-1; with B(x) (CONTRACT.md 5.4): B(y)^-1 (G A12)^-1
        gain = ctx.B_inv * (G * rf.A12).inv() if ctx.input_gain_varies else (G * rf.A12 * rf.B).inv()
        u = gain * (target - G * rf.A11 * x1dot - G * rf.A12 * r2)
        nsr = sp.sqrt(sum(z**2 for z in sigma_r))
        return {
            "state": [k],
            "u": u,
            "s": zeta,
            "sigma": sigma_r,
            "vhat": k,
            "mode": sp.Integer(0),
            "guard": sp.Integer(0),
            "switched": sp.Integer(0),
            "state_next": sp.Matrix([k + ctx.dt * rate * nsr]),
            "zeta_dot": zdot,
        }
