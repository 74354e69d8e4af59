"""The design context a law's symbolic face builds on (no SymPy at import: its fields hold SymPy objects)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, cast

if TYPE_CHECKING:
    import sympy as sp


__all__ = ["DesignContext"]


@dataclass
class DesignContext:
    """What every law's symbolic face builds on (:meth:`smcgen.laws.Law.expressions`).

    The surface (4)-(6) and the model part of the equivalent control are computed once::

        model_part = (C1 A11 + A21 - dPhi A12^T P) x1 + (C1 A12 + A22) x2 + f(x)

    ``sym`` holds the design's parameter symbols (Dummies: a plant parameter called ``mu``
    never collides with the gain), ``cache`` what laws share (:func:`smcgen.laws.ntsm.core`).
    """

    spec: Any  # smcgen.model.spec.Spec (not imported: the spec module imports the law registry)
    rf: Any  # smcgen.model.regform.RegularForm
    sym: dict[str, sp.Basic]
    dt: sp.Symbol
    t: sp.Symbol
    phi: sp.Matrix
    C1: sp.Matrix
    s: sp.Matrix
    x1dot: sp.Matrix
    phidot: sp.Matrix
    model_part: sp.Matrix
    cache: dict[str, Any] = field(default_factory=dict)
    #: reference tracking (CONTRACT.md 5.2): the error e = y - x_r (e1, e2) in place of (x1, x2), and
    #: f~ = f(y) + A21 x1r + A22 x2r - d/dt x2r in place of f; None: regulation (x1, x2 and f)
    error: tuple[sp.Matrix, sp.Matrix] | None = None
    f_tilde: sp.Matrix | None = None
    #: B(x)^-1 where B depends on the states (CONTRACT.md 5.4), simplified once; None: B is constant
    B_inv: sp.Matrix | None = None

    def input_gain_inverse(self) -> sp.Matrix:
        """B^-1 of the laws, at the measured y: the constant B's inverse, or B(y)^-1 (CONTRACT.md 5.4)."""
        return self.rf.B.inv() if self.B_inv is None else self.B_inv

    @property
    def input_gain_varies(self) -> bool:
        return self.B_inv is not None

    @property
    def error1(self) -> sp.Matrix:
        """x1 of the laws: the plant's x1 (regulation) or e1 = y1 - x1r (tracking)."""
        return self.rf.x1 if self.error is None else self.error[0]

    @property
    def error2(self) -> sp.Matrix:
        """x2 of the laws: the plant's x2 (regulation) or e2 = y2 - x2r (tracking)."""
        return self.rf.x2 if self.error is None else self.error[1]

    @property
    def f_model(self) -> sp.Matrix:
        """f of (2) (regulation) or f~ of the error dynamics (tracking)."""
        return self.rf.f if self.f_tilde is None else self.f_tilde

    @property
    def n(self) -> int:
        return cast(int, self.spec.plant.n)

    @property
    def m(self) -> int:
        return cast(int, self.spec.plant.m)

    def switching(self, z: sp.Expr) -> sp.Expr:
        """The switching function of the spec (a runtime parameter: sign, sat or tanh; implicit: :meth:`implicit`)."""
        from .symbolic import switching_function

        return switching_function(z, self.sym["switching"], self.sym["boundary_layer"])

    def implicit(self, sw: sp.Matrix, lam: sp.Matrix) -> sp.Matrix:
        """``sw`` of :meth:`switching` with the implicit multiplier ``lam`` as switching code 3 (CONTRACT.md 5.11)."""
        from .symbolic import with_implicit

        return with_implicit(sw, lam, self.sym["switching"])

    def symbol(self, name: str) -> sp.Symbol:
        """A new design symbol (a Dummy: never equal to a spec name)."""
        import sympy as sp

        return sp.Dummy(name, real=True)

    def symbols(self, name: str, k: int) -> sp.Matrix:
        """k new design symbols as a column."""
        import sympy as sp

        return sp.Matrix(k, 1, lambda i, _j: sp.Dummy(f"{name}_{i}", real=True))
