"""The regular form (1)-(2) of a plant written as plain ODEs (CONTRACT.md section 2).

``x1 = states[:n-m]``, ``x2 = states[n-m:]``::

    A11 = d(x1')/dx1, A12 = d(x1')/dx2            constant        (1)
    B   = d(x2')/du, d(x2')/dw = I       B may depend on the states (CONTRACT.md 5.4)
    r(x) = x2' - B(x) u - w
    A21 = dr/dx1 at x = 0, A22 = dr/dx2 at x = 0,
    f(x) = r(x) - A21 x1 - A22 x2                  exactly         (2)

The blocks may contain the plant's parameter symbols; A11, A12, A21, A22 may not contain
states, inputs or disturbances, B may contain states (not inputs or disturbances; a
time-varying gain is refused with t in the dynamics).  Numeric checks (B nonsingular; B(x0)
per scenario in :mod:`smcgen.model.spec`) use the spec's parameter values.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import sympy as sp

from ..core.errors import SpecError


class PlantLike(Protocol):
    """What the regular form reads of a plant (:class:`smcgen.model.spec.Plant` has it; not imported: the spec
    parser imports this module, so the pipeline's import graph stays one-way)."""

    @property
    def n(self) -> int: ...

    @property
    def m(self) -> int: ...

    @property
    def x(self) -> Sequence[sp.Symbol]: ...

    @property
    def u(self) -> Sequence[sp.Symbol]: ...

    @property
    def w(self) -> Sequence[sp.Symbol]: ...

    @property
    def parameter_values(self) -> Mapping[sp.Symbol, Any]: ...

    @property
    def dynamics(self) -> Sequence[sp.Expr]: ...

    @property
    def dynamics_text(self) -> Sequence[str]: ...

    @property
    def disturbances(self) -> Sequence[str]: ...


__all__ = ["PlantLike", "RegularForm", "regular_form"]


@dataclass(frozen=True)
class RegularForm:
    """Blocks of (1)-(2); every matrix is a SymPy Matrix in the plant parameters."""

    x1: sp.Matrix
    x2: sp.Matrix
    u: sp.Matrix
    w: sp.Matrix
    A11: sp.Matrix
    A12: sp.Matrix
    A21: sp.Matrix
    A22: sp.Matrix
    B: sp.Matrix
    f: sp.Matrix

    def dynamics(self) -> sp.Matrix:
        """Re-assembled right-hand side of (1)-(2) (for the exactness check)."""
        top = self.A11 * self.x1 + self.A12 * self.x2
        bot = self.A21 * self.x1 + self.A22 * self.x2 + self.f + self.B * self.u + self.w
        return top.col_join(bot)


def _constant(M: sp.Matrix, forbidden: set[sp.Symbol]) -> bool:
    return not (M.free_symbols & forbidden)


def _short(value: object, limit: int = 200) -> str:
    text = str(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


_NONSMOOTH = (sp.Abs, sp.sign, sp.Min, sp.Max, sp.Piecewise, sp.Heaviside)
_WARNED: set[str] = set()  # once per message and process (a spec is put in regular form more than once)


def _note_nonsmooth(res: sp.Matrix, states: set[sp.Symbol], plant: PlantLike, r: int) -> None:
    """Warn where an x2 equation holds a term that is not differentiable at x = 0 (abs, sign, min, max, ifelse).

    A21 and A22 are derivatives at the origin (CONTRACT.md section 2); SymPy differentiates abs(x)
    to sign(x), which is 0 at x = 0, so such a term contributes nothing to A21, A22 and all of itself
    to f(x).  That is the rule applied exactly, but silently surprising: say so.
    """
    import warnings

    from ..core.errors import SmcgenWarning

    for i in range(res.rows):
        terms = [a for a in res[i].atoms(*_NONSMOOTH) if a.free_symbols & states]
        if terms:
            shown = ", ".join(sorted(str(a) for a in terms)[:3])
            msg = (
                f"plant.dynamics[{r + i}]: {shown} is not differentiable at x = 0: A21 and A22 take its "
                "derivative there as 0, so the term goes into f(x) whole (CONTRACT.md section 2); "
                "write a smooth term if the linear part should see it"
            )
            if msg not in _WARNED:
                _WARNED.add(msg)
                warnings.warn(msg, SmcgenWarning, stacklevel=2)


def _x1_blocks(plant: PlantLike) -> tuple[sp.Matrix, sp.Matrix]:
    """A11, A12 of (1); :class:`SpecError` where an x1 equation has an input or a disturbance, or is not linear
    in the states with constant coefficients."""
    r = plant.n - plant.m
    x = sp.Matrix(plant.x)
    x1, x2 = x[:r, :], x[r:, :]
    top = sp.Matrix(plant.dynamics)[:r, :]
    states, uw = set(plant.x), set(plant.u) | set(plant.w)
    for i in range(r):
        bad = sorted(str(s) for s in top[i].free_symbols & uw)
        if bad:
            raise SpecError(
                f"plant.dynamics[{i}]: an x1 equation may not contain inputs or disturbances "
                f"(form (1)); found {bad[0]!r} in {plant.dynamics_text[i]!r}"
            )
    A11 = top.jacobian(x1)
    A12 = top.jacobian(x2)
    linear = (top - A11 * x1 - A12 * x2).applyfunc(sp.expand) == sp.zeros(r, 1)
    if not (_constant(A11, states) and _constant(A12, states) and linear):
        rows = [
            i
            for i in range(r)
            if not _constant(sp.Matrix([top[i]]).jacobian(x), states)
            or sp.expand(top[i] - (A11[i, :] * x1)[0] - (A12[i, :] * x2)[0]) != 0
        ]
        i = rows[0] if rows else 0
        raise SpecError(
            f"plant.dynamics[{i}]: expected an x1 equation linear in the states with constant "
            f"coefficients (form (1)), found {plant.dynamics_text[i]!r}"
        )
    return A11, A12


def _x2_gains(plant: PlantLike, bot: sp.Matrix) -> sp.Matrix:
    """B = d(x2')/du of (2); :class:`SpecError` where it depends on u or w, is singular (everywhere, for a B(x)),
    or where a disturbance does not enter its own x2 equation with unit gain."""
    m, r = plant.m, plant.n - plant.m
    states, uw = set(plant.x), set(plant.u) | set(plant.w)
    B = bot.jacobian(sp.Matrix(plant.u))
    if not _constant(B, uw):  # B may depend on the states and parameters (CONTRACT.md 5.4), not on u or w
        i = next(k for k in range(m) if not _constant(B[k, :], uw))
        raise SpecError(
            f"plant.dynamics[{r + i}]: expected x2' affine in the inputs, with a gain B that does not depend on "
            f"inputs or disturbances (form (2)), found d/du = {list(B[i, :])}"
        )
    vals = plant.parameter_values
    Bnum = B.subs(vals)
    if _constant(B, states):
        if Bnum.det() == 0:
            raise SpecError(
                f"plant.dynamics: expected a nonsingular input matrix B, found B = {Bnum.tolist()} (singular)"
            )
    elif sp.simplify(Bnum.det()) == 0:
        raise SpecError(
            f"plant.dynamics: expected an input matrix B(x) that is nonsingular somewhere, found det B(x) = 0 "
            f"for every x, B = {_short(Bnum.tolist())}"
        )
    Bw = bot.jacobian(sp.Matrix(plant.w))
    if Bw != sp.eye(m):
        i = next(k for k in range(m) if Bw[k, :] != sp.eye(m)[k, :])
        raise SpecError(
            f"plant.dynamics[{r + i}]: expected disturbance {plant.disturbances[i]!r} to enter "
            f"its own x2 equation with unit gain (d(x2')/dw = I), found d/dw = {list(Bw[i, :])}"
        )
    return B


def regular_form(plant: PlantLike) -> RegularForm:
    """Extract the blocks of (1)-(2) from ``plant``; :class:`SpecError` if it is not of that form."""
    n, m = plant.n, plant.m
    r = n - m
    x = sp.Matrix(plant.x)
    u = sp.Matrix(plant.u)
    w = sp.Matrix(plant.w)
    x1, x2 = x[:r, :], x[r:, :]
    bot = sp.Matrix(plant.dynamics)[r:, :]
    states, uw = set(plant.x), set(plant.u) | set(plant.w)
    allv = states | uw
    A11, A12 = _x1_blocks(plant)
    B = _x2_gains(plant, bot)
    res = (bot - B * u - w).applyfunc(sp.expand)
    if res.free_symbols & uw:
        i = next(k for k in range(m) if res[k].free_symbols & uw)
        raise SpecError(
            f"plant.dynamics[{r + i}]: expected inputs and disturbances to enter additively "
            f"(B u + w in (2)), found {plant.dynamics_text[r + i]!r}"
        )
    _note_nonsmooth(res, states, plant, r)
    zero = {s: 0 for s in plant.x}
    # the derivative of sign at 0 is taken as 0, as the warning above says (issue 27, cause 11): the term goes
    # into f(x) whole; DiracDelta is what SymPy gives for d/dx sign(x), undefined at the origin
    A21 = _no_delta(res.jacobian(x1)).subs(zero)
    A22 = _no_delta(res.jacobian(x2)).subs(zero)
    for name, M in (("A21", A21), ("A22", A22)):
        if M.free_symbols & allv or M.has(sp.nan, sp.zoo, sp.oo, sp.DiracDelta, sp.Subs, sp.Derivative):
            raise SpecError(
                f"plant.dynamics: the linear part {name} = d r/dx at x = 0 is not defined "
                f"(found {M.tolist()}); the x2 equations must be differentiable at the origin"
            )
    f = (res - A21 * x1 - A22 * x2).applyfunc(sp.expand)
    return RegularForm(x1, x2, u, w, A11, A12, A21, A22, B, f)


def _no_delta(M: sp.Matrix) -> sp.Matrix:
    """``M`` with every DiracDelta (the derivative of a sign term) replaced by 0."""
    return M.replace(lambda e: isinstance(e, sp.DiracDelta), lambda e: sp.S.Zero)
