"""The normal form of a plant given with ``plant.output`` (CONTRACT.md 5.10).

Listed only where the spec has ``plant.output`` (:mod:`smcgen.model.normal_form`):

* ``normal_form_5_10``: z' = dT/dx x' of the physical ODE, identically in x, u and w: the z-plant the
  design works on is the physical plant in other coordinates.  The part in w is the disturbance as
  the spec writes it; it must be the z-plant's, w entering z_i,r_i' with unit gain (section 2).
  Where it is not (w in an earlier derivative of an output, or with a gain other than the identity)
  the check fails and says where: the disturbance is not matched in z, and the design's robustness
  argument (mu > |w|) does not cover it.
* ``normal_form_region_5_10``: the map is a change of coordinates where the plant runs: at x0 of
  every scenario and at every sample of its simulated trajectory (the spec's law, the design's own
  functions in CasADi's VM), rcond_1(dT/dx) >= 1e-12 and T^-1(T(x)) = x to 1e-9 relative.
"""

from __future__ import annotations

import numpy as np
import sympy as sp

from ..derivation.design import Design
from .base import LISTED, Check, check, lambdify

#: the relative error of T^-1(T(x)) against x that the region check accepts
ROUNDTRIP_TOL = 1e-9


def _identically_zero(e: sp.Expr) -> bool:
    e = sp.cancel(sp.expand(e))
    return bool(e == 0 or sp.simplify(e) == 0)


@check
def normal_form_5_10(d: Design) -> Check:
    """5.10: z' = dT/dx x' identically; w enters z_i,r_i' with unit gain only (matched in z)."""
    nf = d.spec.normal
    assert nf is not None
    phys, zp = nf.physical, d.spec.plant
    x = sp.Matrix(list(phys.x))
    rhs = sp.Matrix(list(phys.dynamics))
    J = sp.Matrix(list(nf.T)).jacobian(x)
    image = J * rhs  # d/dt T(x) along the physical plant
    model = sp.Matrix(list(zp.dynamics)).xreplace(nf.to_physical())
    w = list(phys.w)
    no_w = dict.fromkeys(w, 0)
    bad_rest, bad_w = [], []
    for k in range(zp.n):
        diff = model[k] - image[k]
        if not _identically_zero(diff.xreplace(no_w)):
            bad_rest.append(f"{zp.states[k]}': residual {sp.sstr(sp.simplify(diff.xreplace(no_w)))[:120]}")
        dw = [sp.diff(image[k], v) for v in w]
        want = [sp.diff(model[k], v) for v in w]
        if any(not _identically_zero(a - b) for a, b in zip(dw, want, strict=True)):
            got = ", ".join(sp.sstr(sp.simplify(a))[:60] for a in dw)
            bad_w.append(f"{zp.states[k]}' = ... + ({got}) w where the z-plant has {[sp.sstr(b) for b in want]}")
    eq = "z' = dT/dx (f(x) + G(x) u + D(x) w)"
    degrees = ", ".join(f"{t!r}: {r}" for t, r in zip(nf.output_text, nf.degrees, strict=True))
    if bad_rest:
        return Check(
            "normal_form_5_10", "5.10", False, f"{eq} does not hold: " + "; ".join(bad_rest), method="symbolic"
        )
    if bad_w:
        return Check(
            "normal_form_5_10",
            "5.10",
            False,
            f"{eq} holds without w, but the disturbance is not matched in z (section 2 needs d(x2')/dw = I and no w "
            "in x1'): " + "; ".join(bad_w) + "; write w where it reaches the outputs' r-th derivatives with unit gain",
            method="symbolic",
        )
    return Check(
        "normal_form_5_10",
        "5.10",
        True,
        f"{eq} holds identically (relative degrees {degrees}, z = {list(nf.names)} = "
        f"{[sp.sstr(e) for e in nf.T]}); w enters z_r' with unit gain only",
        method="symbolic",
    )


@check
def normal_form_region_5_10(d: Design) -> Check:
    """5.10: rcond_1(dT/dx) >= 1e-12 and T^-1(T(x)) = x at x0 and along every scenario's simulated trajectory."""
    from ..core.numeric import RCOND_MIN
    from ..engines.simulator import simulate
    from .artifacts import memory_artifacts
    from .base import rcond_many
    from .independent import independent

    nf = d.spec.normal
    assert nf is not None
    phys = nf.physical
    ref = independent(d)
    x = sp.Matrix(list(phys.x))
    J = sp.Matrix(list(nf.T)).jacobian(x)
    args = [*phys.x, *ref.params]
    fJ = lambdify(args, list(J), modules="numpy")
    fT = lambdify(args, list(nf.T), modules="numpy")
    fI = lambdify([*nf.z, *ref.params], list(nf.inverse), modules="numpy")
    art = memory_artifacts(d)
    worst_rc, worst_rt, parts = np.inf, 0.0, []
    for name, sc in d.spec.scenarios.items():
        rv = art.resolve(d.spec.controller.law, name, force=True)
        with np.errstate(all="ignore"):
            res = simulate(art, name, d.spec.controller.law, force=True)
        X = np.vstack([np.asarray(sc.x0, float), res.x, res.x_final[None, :]])
        X = X[np.all(np.isfinite(X), axis=1)]
        p = np.asarray(rv.p, float)
        n = phys.n

        def col(vals: list[object], rows: int) -> np.ndarray:
            return np.stack([np.broadcast_to(np.asarray(v, float), (rows,)) for v in vals], axis=1)

        with np.errstate(all="ignore"):
            Js = col(fJ(*X.T, *p), len(X)).reshape(-1, n, n)
            Z = col(fT(*X.T, *p), len(X))
            Xb = col(fI(*Z.T, *p), len(X))
        rc = float(rcond_many(Js).min())
        rt = float(np.max(np.abs(Xb - X) / (1.0 + np.abs(X)), initial=0.0))
        rt = rt if np.isfinite(rt) else np.inf
        parts.append(
            f"{name}: min rcond {rc:.3g}, max round trip {rt:.2g} at x0 and {len(X) - 1} samples ({res.status})"
        )
        worst_rc, worst_rt = min(worst_rc, rc), max(worst_rt, rt)
    ok = worst_rc >= RCOND_MIN and worst_rt <= ROUNDTRIP_TOL
    return Check(
        "normal_form_region_5_10",
        "5.10",
        ok,
        f"z = T(x) is a change of coordinates where the plant runs (rcond_1(dT/dx) >= {RCOND_MIN:g}, |T^-1(T(x)) - x| "
        f"<= {ROUNDTRIP_TOL:g} (1 + |x|)): " + "; ".join(parts),
        residual=worst_rt,
        method="samples",
    )


LISTED["normal_form_5_10"] = lambda d: d.spec.normal is not None
LISTED["normal_form_region_5_10"] = lambda d: d.spec.normal is not None


#: the measured orders of the differentiator may fall short of the theory's by this much
ORDER_TOL = 0.3


@check
def observer_differentiator_5_10(d: Design) -> Check:
    """5.10: the discrete differentiator (order k = r - 1, the spec's L, the scenario's dt) on polynomials."""
    import math

    from ..model.observer import accuracy

    ob, nf = d.spec.observer, d.spec.normal
    assert ob is not None and nf is not None
    dt = float(d.spec.scenario().dt)
    ok, parts = True, []
    for i, (k, L) in enumerate(zip(ob.orders, ob.L, strict=True)):
        T = max(2.0, 10.0 / L ** (1 / (k + 1)))  # past the convergence time, which scales as L^(-1/(k+1))
        # without noise: |z_j - f^(j)| = O(L dt^(k+1-j)) after convergence, for f of degree k and k + 1
        a = accuracy(k, L, dt, [(0.0, k + 1), (0.0, k)], T)
        b = accuracy(k, L, dt / 2, [(0.0, k + 1), (0.0, k)], T)
        dt_order = [math.log2(a[0][j] / b[0][j]) if b[0][j] > 0 else math.inf for j in range(k + 1)]
        exact = [a[1][j] <= a[0][j] * 1.5 + 1e-14 for j in range(k + 1)]
        # with noise eps >> L dt^(k+1): |z_j - f^(j)| = O(L^(j/(k+1)) eps^((k+1-j)/(k+1)))
        e1, e2 = 1e3 * L * dt ** (k + 1), 1e5 * L * dt ** (k + 1)
        c = accuracy(k, L, dt, [(e1, k + 1), (e2, k + 1)], T)
        noise_order = [math.log(c[1][j] / c[0][j]) / math.log(100.0) for j in range(k + 1)]
        good = all(dt_order[j] >= k + 1 - j - ORDER_TOL for j in range(k + 1)) and all(exact)
        good = good and all(abs(noise_order[j] - (k + 1 - j) / (k + 1)) <= ORDER_TOL for j in range(1, k + 1))
        ok = ok and good
        parts.append(
            f"output {nf.output_text[i]!r} (k = {k}, L = {L:g}, dt = {dt:g}): errors after convergence "
            f"{', '.join(f'{v:.2g}' for v in a[0])} for f^({k + 1}) = L/2 and {', '.join(f'{v:.2g}' for v in a[1])} "
            f"for a polynomial of degree {k}; order in dt {', '.join(f'{v:.2f}' for v in dt_order)} (theory "
            f"{', '.join(str(k + 1 - j) for j in range(k + 1))}); order in the noise "
            f"{', '.join(f'{v:.2f}' for v in noise_order)} (theory "
            f"{', '.join(f'{(k + 1 - j) / (k + 1):.2f}' for j in range(k + 1))}, eps {e1:.2g} to {e2:.2g})"
        )
    return Check(
        "observer_differentiator_5_10",
        "5.10",
        ok,
        "Levant's differentiator as discretised in the controller (Livne-Levant 2014), on polynomial inputs: "
        + "; ".join(parts)
        + f" (orders to within {ORDER_TOL})",
        method="samples",
    )


LISTED["observer_differentiator_5_10"] = lambda d: d.spec.observer is not None
