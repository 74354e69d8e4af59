"""Tracking in error coordinates (CONTRACT.md 5.2): the tracking law is the regulation law of e = y - x_r.

The code checks compare the generated tracking controller with the design's tracking expressions,
so a wrong feed-forward in those expressions (d/dt x2r with the wrong sign, say) passes them.  This
identity compares the tracking law with the design's *regulation* law instead, through f~ written
here again from the spec's ODE text:

    f~(y) = f(y) + A21 x1r + A22 x2r - d/dt x2r,      f(x) = r(x) - A21 x1 - A22 x2,
    r(x) = x2'(x, u = 0, w = 0),  A21 = dr/dx1 (0),  A22 = dr/dx2 (0)                       (2), 5.2

Every output but u (s, sigma, v_hat, mode, guard, switched, the controller's next state) of the
tracking law at (y, x_r, d/dt x2r) equals the regulation law's at x = e; and, as the law cancels
f through B^-1, B u_track(y) + f~(y) = B u_reg(e) + f(e).  Checked at random points, every law and
every tracking scenario's reference; a plant with a state-dependent B is skipped (B(y) != B(e): the
second identity holds only where the law adds nothing outside B^-1).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import sympy as sp

from ..derivation.design import Design
from .base import SEED, Check, check, lambdify
from .independent import _NUMPY

N_POINTS = 16
TOL = 1e-9


def _outs(x: dict[str, object], sub: dict[sp.Basic, sp.Basic] | None) -> list[sp.Expr]:
    """A law's outputs but u: s, sigma, v_hat, mode, guard, switched, the controller's next state."""
    rest = [*x["s"], *x["sigma"], x["vhat"], x["mode"], x["guard"], x["switched"], *x["state_next"]]  # type: ignore[misc]
    exprs = [sp.sympify(o) for o in rest]
    return [o.xreplace(sub) for o in exprs] if sub else exprs


@dataclass(frozen=True)
class _Blocks:
    """B and f~ of the spec's ODE text (2), 5.2: f the regulation's, ft = f + A21 x1r + A22 x2r - d/dt x2r."""

    B: sp.Matrix
    f: sp.Matrix
    ft: sp.Matrix


def _blocks(d: Design) -> _Blocks | None:
    """The blocks written here again from the spec's ODEs; None where B depends on the states (5.4)."""
    pl, tr = d.spec.plant, d.tracking
    assert tr is not None
    r = pl.n - pl.m
    dyn = sp.Matrix(list(pl.dynamics))
    zero_uw = {**dict.fromkeys(pl.u, 0), **dict.fromkeys(pl.w, 0)}
    B = dyn[r:, :].jacobian(sp.Matrix(pl.u)).xreplace(zero_uw)
    if B.free_symbols & set(pl.x):
        return None
    res = dyn[r:, :].xreplace(zero_uw)
    x1, x2 = sp.Matrix(pl.x[:r]), sp.Matrix(pl.x[r:])
    at0 = dict.fromkeys(pl.x, 0)
    A21, A22 = res.jacobian(x1).xreplace(at0), res.jacobian(x2).xreplace(at0)
    f = res - A21 * x1 - A22 * x2
    xr, xrd = tr.xr, tr.x2r_dot
    return _Blocks(B, f, f + A21 * xr[:r, :] + A22 * xr[r:, :] - xrd)


def _difference(d: Design, law: str, bl: _Blocks) -> tuple[Callable[..., Any], int]:
    """``(y, e, x_r, d/dt x2r, xc, p, dt) -> [differences, the regulation law's values]`` of ``law`` (B u + f~
    and the tracking law's other outputs against the regulation law's at x = e) and the differences' count.

    The regulation law is evaluated at x = e as it is written, in x (its own function, called with e), not
    substituted symbolically: substituting e for x in u re-evaluates every Max and Min of the laws, which
    took 3.2 s of a four-state tracking plant's verification (1.1 s now; issue 28); the difference is taken of
    the two values."""
    pl, tr = d.spec.plant, d.tracking
    assert tr is not None
    params = [s for par in d.params for s in par.symbols]
    ex, reg = tr.laws[law], d.laws[law]
    state = list(ex["state"])
    lhs = [*(bl.B * sp.Matrix(list(ex["u"])) + bl.ft), *_outs(ex, None)]
    rhs_ = [*(bl.B * sp.Matrix(list(reg["u"])) + bl.f), *_outs(reg, None)]
    tracking = lambdify([*pl.x, *tr.e, *tr.xr, *tr.x2r_dot, *state, *params, d.dt], lhs, modules=_NUMPY, cse=True)
    regulation = lambdify([*pl.x, *reg["state"], *params, d.dt], rhs_, modules=_NUMPY, cse=True)
    n, k = pl.n, len(lhs)

    def fn(*v: float) -> list[float]:
        e, rest = v[n : 2 * n], v[3 * n + pl.m :]  # (y, e, x_r, d/dt x2r | xc, p, dt)
        a = [float(z) for z in tracking(*v)]
        b = [float(z) for z in regulation(*e, *rest)]
        return [x - y for x, y in zip(a, b, strict=True)] + b

    return fn, k


@check
def tracking_error_coordinates_5_2(d: Design) -> Check:
    """5.2: the tracking law equals the regulation law of e = y - x_r, with f~ from the spec's ODEs."""
    name, eq = "tracking_error_coordinates_5_2", "5.2, (2)"
    tr = d.tracking
    if tr is None:
        return Check(name, eq, True, "not applicable: no scenario tracks a reference", status="skipped", method="-")
    bl = _blocks(d)
    if bl is None:
        return Check(name, eq, True, "not applicable: B depends on the states (5.4)", status="skipped", method="-")
    n, m = d.spec.plant.n, d.spec.plant.m
    params = [s for par in d.params for s in par.symbols]
    # the design's numbers; a default the runtime takes from the scenario (x1_ref of 5.2) at 0.3
    theta = [float(d.values[s]) if d.values.get(s) is not None else 0.3 for s in params]
    dt = float(d.spec.scenario().dt)
    worst, where, count = 0.0, "", 0
    rng = np.random.default_rng(SEED + 11)
    for law, ex in tr.laws.items():
        state = list(ex["state"])
        fn, k = _difference(d, law, bl)
        for j in range(N_POINTS):
            yv = rng.standard_normal(n) * (0.05, 0.5, 2.0)[j % 3]
            rv = rng.standard_normal(n) * 0.3
            rd = rng.standard_normal(m)
            xc = [float(j % 2) if "mode" in str(s).lower() else abs(rng.standard_normal()) for s in state]
            with np.errstate(all="ignore"):
                out = np.array([float(v) for v in fn(*yv, *(yv - rv), *rv, *rd, *xc, *theta, dt)])
            dv, scale = out[:k], 1.0 + float(np.max(np.abs(out[k:][np.isfinite(out[k:])]), initial=0.0))
            err = float(np.max(np.where(np.isnan(dv), 0.0, np.abs(dv)), initial=0.0)) / scale
            count += 1
            if err > worst:
                worst, where = err, f"law {law} at y = {yv}, x_r = {rv}, d/dt x2r = {rd}"
    ok = worst <= TOL
    detail = (
        f"{count} points of {len(tr.laws)} law(s): B u + f~ and every other output of the tracking law equal the "
        f"regulation law's at e = y - x_r, worst {worst:.2g} relative (need <= {TOL:g})"
        if ok
        else f"the tracking law is not the regulation law of e = y - x_r: {worst:.3g} relative at {where}"
    )
    return Check(name, eq, ok, detail, residual=worst, method="samples")
