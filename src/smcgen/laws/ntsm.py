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
from typing import TYPE_CHECKING, Any, ClassVar

from .base import Law

if TYPE_CHECKING:
    from .base import Tables
    from .context import DesignContext

__all__ = ["PROPOSED_PARAMETERS", "NtsmCore", "ProposedLaw", "core"]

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
        return cached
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

    parameters: ClassVar[tuple[str, ...]] = PROPOSED_PARAMETERS
    initial_mode: ClassVar[float] = 0.0

    def state_names(self, m: int) -> list[str]:
        return [f"I{i + 1}" for i in range(m)] + ["v_a", "mode"]

    def initial_state(self, m: int, values: Mapping[str, Any]) -> list[float]:
        return [0.0] * m + [float(values["va0"]), self.initial_mode]

    def available(self, c: Tables) -> bool:
        return c.proposed

    def integrators(self, m: int) -> list[int]:
        return list(range(m))  # I of (12); v_a still adapts
