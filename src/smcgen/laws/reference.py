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

from ..core import rules
from ..core.errors import SpecError
from ..core.rules import PROPOSED_KEYS
from .base import FromKey, Law, LawExpressions, LawTable, Param

if TYPE_CHECKING:
    import numpy as np

    from .base import UpdatePoint
    from .context import DesignContext

__all__ = ["Reference"]


class Reference(Law):
    name: ClassVar[str] = "reference"
    title: ClassVar[str] = "the comparison method of [1] (reconstructed; needs [controller.reference])"
    short: ClassVar[str] = "the method of [1]"
    function: ClassVar[str] = "reference"
    table: ClassVar[str | None] = "reference"
    implicit: ClassVar[str | None] = "channels"
    params: ClassVar[tuple[Param, ...]] = (
        Param("G", "matrix", "zeta = G x1 (m x (n-m)), G A12 nonsingular"),
        Param("beta", "positive", "sigma_r = zeta + sig(zeta')^(p/q) / beta", default=1),
        Param(
            "exponent",
            "exponent",
            "the exponents p/q are part of the generated code",
            default=FromKey("exponent"),
            role="structural",
        ),
        Param("eta", "positive", "the switching gain (default: mu)", default=FromKey("mu")),
        Param("rate", "nonneg", "k' = rate |sigma_r| (default: Gamma)", default=FromKey("Gamma")),
        Param("k0", "nonneg", "k(0) (default: va0)", default=FromKey("va0"), role="initial"),
    )
    needs: ClassVar[str] = "at least G"
    requires: ClassVar[tuple[str, ...]] = PROPOSED_KEYS
    identities: ClassVar[tuple[str, ...]] = ("state_updates",)
    update_text: ClassVar[tuple[str, ...]] = ("k += dt rate |sigma_r|",)

    def state_names(self, m: int) -> list[str]:
        return ["k"]

    def initial_state(self, m: int, values: Mapping[str, Any]) -> list[float]:
        return [float(values[self.key("k0")])]

    def check_exact(self, table: LawTable, rf: Any, plant: Any) -> None:
        GA12 = (table.G * rf.A12).xreplace(plant.parameter_values)
        if GA12.det() == 0:
            raise SpecError(
                f"controller.reference.G: expected G A12 nonsingular (the method of [1] divides by "
                f"G A12 B), found G A12 = {rules.show(GA12.tolist())}"
            )

    def check_numeric(self, table: LawTable, A11: np.ndarray, A12: np.ndarray) -> None:
        import numpy as np

        GA12 = np.array(table.G, float) @ A12
        if abs(np.linalg.det(GA12)) == 0:
            raise SpecError(
                "controller.reference.G: expected G A12 nonsingular (the method of [1] divides by "
                f"G A12 B), found G A12 = {rules.show(GA12.tolist())}"
            )

    def update_reference(self, pt: UpdatePoint) -> dict[str, np.ndarray]:
        """zeta = G x1, sigma_r = zeta + sig(zeta')^(p/q) / beta, k += dt rate |sigma_r| (the method of [1])."""
        import numpy as np

        rt = pt.controller.tables[self.table]
        G = np.array(rt.G.tolist(), float)
        pe, qe = rt.exponent
        zeta = G @ pt.x1
        zdot = G @ (pt.A11 @ pt.x1 + pt.A12 @ pt.x2)
        sigma_r = zeta + np.sign(zdot) * np.abs(zdot) ** (pe / qe) / float(rt.beta)
        k_next = pt.xc[0] + pt.dt * float(rt.rate) * float(np.sqrt(sigma_r @ sigma_r))
        return {"s": zeta, "sigma": sigma_r, "state_next": np.array([k_next])}

    def expressions(self, ctx: DesignContext) -> LawExpressions:
        import sympy as sp

        from .symbolic import implicit_channels, spow

        rf, sym = ctx.rf, ctx.sym
        ref = ctx.spec.controller.tables[self.table]
        G, beta, eta, rate = (sym[self.key(k)] for k in ("G", "beta", "eta", "rate"))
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
