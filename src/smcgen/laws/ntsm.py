"""What the proposed laws (13), (21)-(24), (29) share: the terminal manifold (12) and (13)/(21) with a free gain.

sigma = s + omega I (12) with I = int sig(s)^(a/b), and

    u(vhat) = -B^-1 [ (C1 A11 + A21 - dPhi A12^T P) x1 + (C1 A12 + A22) x2 + f
                      + omega sig(s)^(a/b) + (vhat + mu) sw(sigma) ]           (13), (21)

built once per design (:func:`core`) and used by :mod:`.fixed`, :mod:`.adaptive` and
:mod:`.barrier`.  The controller state of these laws is ``xc = [I (m), v_a, mode]``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar, cast

from ..core.rules import PROPOSED_KEYS
from .base import Law

if TYPE_CHECKING:
    import numpy as np

    from .base import UpdatePoint
    from .context import DesignContext

__all__ = ["PROPOSED_KEYS", "PROPOSED_PARAMETERS", "NtsmCore", "ProposedLaw", "core"]

PROPOSED_PARAMETERS = ("omega", "mu", "v", "epsilon", "Gamma", "switch_fraction", "v_max", "guard")


@dataclass(frozen=True)
class NtsmCore:
    """The shared symbols and expressions (SymPy objects)."""

    I: Any  # Matrix m x 1: the integral states
    va: Any
    mode: Any
    vhat: Any  # a free symbol: the gain of (13)/(21) before it is chosen
    spow: Any  # sig(s)^(a/b)
    sigma: Any  # (12)
    norm_sigma: Any
    sw: Any  # the switching function of sigma
    u_vhat: Any  # (13)/(21) with vhat free
    v_psb: Any  # (24)


def core(ctx: DesignContext) -> NtsmCore:
    """The terminal manifold (12) and the law (13)/(21) with a free gain, built once per design."""
    cached = ctx.cache.get("ntsm")
    if cached is not None:
        return cast(NtsmCore, cached)
    import sympy as sp

    from .symbolic import implicit_ball, spow

    c = ctx.spec.controller
    assert c.exponent is not None  # available() checked it
    a, b = c.exponent
    sym = ctx.sym
    omega, mu, eps = sym["omega"], sym["mu"], sym["epsilon"]
    I = ctx.symbols("I", ctx.m)
    va, mode, vhat = ctx.symbol("v_a"), ctx.symbol("mode"), ctx.symbol("vhat")
    sp_ = ctx.s.applyfunc(lambda z: spow(z, sp.Rational(a, b)))
    sigma = ctx.s + omega * I  # (12), I = int_0^t s^(a/b)
    nsig = sp.sqrt(sum(z**2 for z in sigma))
    sw = sigma.applyfunc(ctx.switching)
    # switching code 3 (CONTRACT.md 5.11): the backward-Euler multiplier of sigma+ = sigma - dt K lam, K = vhat + mu
    sw = ctx.implicit(sw, implicit_ball(sigma, ctx.dt * (vhat + mu)))
    inner = ctx.model_part + omega * sp_ + (vhat + mu) * sw
    u_vhat = -ctx.input_gain_inverse() * inner
    out = NtsmCore(I, va, mode, vhat, sp_, sigma, nsig, sw, u_vhat, nsig / (eps - nsig))
    ctx.cache["ntsm"] = out
    return out


class ProposedLaw(Law):
    """Base of the paper's laws: ``xc = [I (m), v_a, mode]``, the proposed keys required."""

    surface_parameters: ClassVar[tuple[str, ...]] = PROPOSED_PARAMETERS
    requires: ClassVar[tuple[str, ...]] = PROPOSED_KEYS
    paper: ClassVar[bool] = True
    implicit: ClassVar[str | None] = "ball"
    initial_mode: ClassVar[float] = 0.0
    #: v_a adapts by (23) in mode 0 (laws adaptive, barrier); law fixed keeps v_a
    adapts: ClassVar[bool] = False

    def state_names(self, m: int) -> list[str]:
        return [f"I{i + 1}" for i in range(m)] + ["v_a", "mode"]

    def initial_state(self, m: int, values: Mapping[str, Any]) -> list[float]:
        return [0.0] * m + [float(values["va0"]), self.initial_mode]

    def integrators(self, m: int) -> list[int]:
        return list(range(m))  # I of (12); v_a still adapts

    def update_reference(self, pt: UpdatePoint) -> dict[str, np.ndarray]:
        """sigma = s + omega I (12), I += dt sig(s)^(a/b), v_a += dt Gamma |sigma| in mode 0 (CONTRACT.md 3, step 5)."""
        import numpy as np

        c, m = pt.controller, pt.s.size
        a, b = c.exponent
        I = pt.xc[:m]
        sigma = pt.s + float(c.omega) * I
        I_next = I + pt.dt * (np.sign(pt.s) * np.abs(pt.s) ** (a / b))
        nsig = float(np.sqrt(sigma @ sigma))
        va, mode = pt.xc[m], pt.xc[m + 1]
        va_next = va + pt.dt * float(c.Gamma) * nsig if self.adapts and mode < 0.5 else va
        return {"s": pt.s, "sigma": sigma, "state_next": np.concatenate([I_next, [va_next]])}
