"""The terminal manifold and reaching: (12)-(16), (21), (22)-(24), (29).

sigma of (12); the identity sigma' = -(vhat + mu) sw(sigma) + w for the laws of
(13), (21) and (29) (:func:`sigma_dot_residual`); the inequality (16); the switch rule (22)-(24).
"""

from __future__ import annotations

import math

import numpy as np
import sympy as sp

from ..design import Design, switching_function
from .base import (
    N_SAMPLES,
    SEED,
    Check,
    _fmt,
    _given,
    _sample_vectors,
    _short,
    _steps,
    _sw_np,
    _switching,
    _value,
    _zero_residual,
    check,
    numeric_values,
)

# --------------------------------------------------------------------------- (12)-(16), (21), (29)


def _spow_ind(d: Design) -> sp.Matrix:
    a, b = _given(d.spec.controller.exponent, "controller.exponent")
    e = sp.Rational(a, b)
    return d.s.applyfunc(lambda z: sp.sign(z) * sp.Abs(z) ** e)


def sigma_dot_residual(d: Design, u: sp.Matrix, vhat: sp.Expr) -> tuple[list[int], sp.Matrix]:
    """sigma' - (-(vhat + mu) sw(sigma) + w) with sigma' differentiated along the spec's ODEs.

    sigma = s + omega I (12) with I' = sig(s)^(a/b); s' = (ds/dx) x' where x' is
    the spec's dynamics with the law ``u`` substituted for the inputs.  The
    switching function and sig(.)^(a/b) are built here, independently of the
    design's own objects.
    """
    pl = d.spec.plant
    x = sp.Matrix(pl.x)
    xdot = sp.Matrix(pl.dynamics).xreplace(dict(zip(pl.u, list(u), strict=True)))
    sdot = d.s.jacobian(x) * xdot
    omega, mu = d.sym["omega"], d.sym["mu"]
    sigma = d.s + omega * d.I
    sigdot = sdot + omega * _spow_ind(d)
    kind, delta = d.sym["switching"], d.sym["boundary_layer"]
    sw = sigma.applyfunc(lambda z: switching_function(z, kind, delta))
    target = -(vhat + mu) * sw + sp.Matrix(pl.w)
    return _zero_residual(sigdot - target)


def _identity_check(d: Design, name: str, eq: str, u: sp.Matrix, vhat: sp.Expr, *, what: str, vname: str) -> Check:
    bad, R = sigma_dot_residual(d, u, vhat)
    kind = d.spec.controller.switching
    swname = "sgn(sigma)" if kind == "sign" else f"{kind}(sigma/delta) (the spec's switching; sgn in the paper)"
    if bad:
        i = bad[0]
        return Check(
            name,
            eq,
            False,
            f"with u from {what}, sigma'_{i + 1} - (-({vname} + mu) {swname} + w) = "
            f"{_short(R[i])} != 0: the law does not cancel the plant (sign error or a missing term, "
            "e.g. phi')",
            method="symbolic",
        )
    return Check(
        name,
        eq,
        True,
        f"with u from {what}, sigma' = -({vname} + mu) {swname} + w identically (sigma' "
        "differentiated along the spec's ODEs, symbolic in every gain and parameter)",
        residual=0.0,
        method="symbolic",
    )


@check
def terminal_manifold_12(d: Design) -> Check:
    """(12): sigma = s + omega int sig(s)^(a/b); the design's integrator state advances by dt sig(s)^(a/b)."""
    m = d.m
    problems = []
    sig_ind = d.s + d.sym["omega"] * d.I
    bad, R = _zero_residual(d.sigma - sig_ind)
    if bad:
        problems.append(f"sigma - (s + omega I) = {_short(R[bad[0]])}")
    bad, R = _zero_residual(d.spow - _spow_ind(d))
    if bad:
        problems.append(f"the design's s^(a/b) differs from sign(s)|s|^(a/b) by {_short(R[bad[0]])}")
    for law in ("fixed", "adaptive"):
        nxt = d.laws[law]["state_next"][:m, :]
        bad, R = _zero_residual((nxt - d.I) - d.dt * _spow_ind(d))
        if bad:
            problems.append(f"law {law}: I_next - I - dt sig(s)^(a/b) = {_short(R[bad[0]])}")
    if problems:
        return Check("terminal_manifold_12", "(12)", False, "; ".join(problems), method="symbolic")
    a, b = _given(d.spec.controller.exponent, "controller.exponent")
    return Check(
        "terminal_manifold_12",
        "(12)",
        True,
        f"sigma = s + omega I with I' = sign(s)|s|^({a}/{b}) (the real odd power s^(a/b)), and the "
        "controller state I advances by dt sign(s)|s|^(a/b) in every law",
        residual=0.0,
        method="symbolic",
    )


@check
def sigma_dot_13_14(d: Design) -> Check:
    """(13)-(15): with u of (13), sigma' = -(v + mu) sgn(sigma) + w identically."""
    law = d.laws["fixed"]
    return _identity_check(d, "sigma_dot_13_14", "(13)-(15)", law["u"], law["vhat"], what="(13) (law fixed)", vname="v")


@check
def reaching_16(d: Design) -> Check:
    """(16): -sigma^T((v+mu) sgn sigma - w) <= -(v-|w|)|sigma| - mu|sigma| <= -mu|sigma| = -sqrt(2) mu V2^0.5.

    On samples of sigma and |w| <= v with the spec's switching function.  With
    sgn every step holds (sigma^T sgn sigma = |sigma|_1 >= |sigma|); with sat or
    tanh the first step fails inside the boundary layer (a finding).
    """
    v, mu = _value(d, "v"), _value(d, "mu")
    if mu <= 0 or v < 0:
        return Check(
            "reaching_16",
            "(16)",
            False,
            f"Theorem 2 needs mu > 0 and v >= 0; found mu = {mu:g}, v = {v:g}",
            method="samples",
        )
    kind, delta, kname = _switching(d)
    rng = np.random.default_rng(SEED + 16)
    m = d.m
    sig = _sample_vectors(rng, m, N_SAMPLES, 1e-4, 1e2)
    wdir = np.where(
        rng.uniform(size=(N_SAMPLES, 1)) < 0.5,
        sig / np.linalg.norm(sig, axis=1, keepdims=True),
        _sample_vectors(rng, m, N_SAMPLES, 1, 1),
    )
    w = wdir * v * rng.uniform(0, 1, size=(N_SAMPLES, 1))
    w[:10] = wdir[:10] * v  # |w| = v exactly
    ns, nw = np.linalg.norm(sig, axis=1), np.linalg.norm(w, axis=1)
    L0 = -np.einsum("ki,ki->k", sig, (v + mu) * _sw_np(sig, kind, delta) - w)
    L1 = -(v - nw) * ns - mu * ns
    L2 = -mu * ns
    L3 = -math.sqrt(2) * mu * np.sqrt(0.5 * ns**2)
    steps = _steps(
        [L0, L1, L2, L3], ["V2'", "-(v-|w|)|sigma| - mu|sigma|", "-mu|sigma|", "-sqrt(2) mu V2^0.5"], ["<=", "<=", "="]
    )
    failed = [(lab, mask) for lab, mask in steps if mask.any()]
    base = f"on {N_SAMPLES} samples (|sigma| from 1e-4 to 1e2, |w| <= v = {v:g}, switching {kname})"
    if not failed:
        return Check("reaching_16", "(16)", True, f"every step of (16) holds {base}", method="samples")
    parts = []
    for lab, mask in failed:
        inside = bool((np.abs(sig[mask]) < delta).any(axis=1).all()) if kname != "sign" else False
        cond = f", all with some |sigma_i| < delta = {delta:g} (inside the boundary layer)" if inside else ""
        parts.append(f"{lab} fails on {int(mask.sum())} samples{cond}")
    return Check(
        "reaching_16",
        "(16)",
        True,
        f"finding: {'; '.join(parts)} {base}; (16) is proved for sgn only",
        status="finding",
        method="samples",
    )


@check
def sigma_dot_21(d: Design) -> Check:
    """(21): with u of (21), sigma' = -(vhat + mu) sgn(sigma) + w identically, vhat from (22)."""
    law = d.laws["adaptive"]
    return _identity_check(
        d, "sigma_dot_21", "(21)", law["u"], law["vhat"], what="(21) (law adaptive, vhat of (22))", vname="vhat"
    )


@check
def sigma_dot_29(d: Design) -> Check:
    """(29): the adaptive law with vhat = v_psb of (24): sigma' = -(v_psb + mu) sgn(sigma) + w identically."""
    law = d.laws["adaptive"]
    nsig = sp.sqrt(sum(z**2 for z in d.s + d.sym["omega"] * d.I))
    v_psb = nsig / (d.sym["epsilon"] - nsig)
    u = law["u"].xreplace({law["vhat"]: v_psb})
    return _identity_check(
        d,
        "sigma_dot_29",
        "(24), (29)",
        u,
        v_psb,
        what="(29) (the adaptive law's u with vhat = v_psb = |sigma|/(epsilon - |sigma|))",
        vname="v_psb",
    )


@check
def switch_rule_22(d: Design) -> Check:
    """(22)-(24) and CONTRACT section 3 step 2 and 5: the design's vhat, mode and v_a updates on samples.

    Evaluates the generated expressions at points with a chosen |sigma| (x = 0,
    I = sigma/omega) in both modes, with both guard policies.
    """
    law = d.laws["adaptive"]
    m = d.m
    vals = numeric_values(d)
    fv = {k: float(v) for k, v in vals.items()}
    eps, sf, Gam, vmax = fv[d.sym["epsilon"]], fv[d.sym["switch_fraction"]], fv[d.sym["Gamma"]], fv[d.sym["v_max"]]
    om = fv[d.sym["omega"]]
    sat_sym = d.sym["saturate"]
    exprs = [law["vhat"], law["guard"], law["switched"], *list(law["state_next"])]
    free = [sat_sym, d.va, d.mode, d.dt, *list(_given(d.I, "the integrator state I of (12)"))]
    zero_x = {s: 0 for s in d.spec.plant.x}
    sub = {k: v for k, v in vals.items() if k != sat_sym}
    fns = sp.lambdify(free, [sp.sympify(e).xreplace(zero_x).xreplace(sub) for e in exprs], "numpy")
    qs = sorted(
        {0.0, 0.25 * sf * eps, 0.999 * sf * eps, min(1.001 * sf * eps, 0.99 * eps), 0.999 * eps, 1.001 * eps, 2 * eps}
    )
    bad = []
    n_pts = 0
    for sat in (0, 1):
        for mode in (0, 1):
            for q in qs:
                va, dt = 0.7, 1e-3
                Ivec = [q / om] + [0.0] * (m - 1)
                out = [float(v) for v in fns(sat, va, mode, dt, *Ivec)]
                vh, guard, switched, va_n, mode_n = out[0], out[1], out[2], out[m + 3], out[m + 4]
                n_pts += 1
                if mode == 0:
                    fires = sf > 0 and q <= sf * eps
                    exp_ = (va, 0, int(fires), va + dt * Gam * q, int(fires))
                elif q < eps:
                    exp_ = (q / (eps - q), 0, 0, va, 1)
                else:
                    exp_ = (vmax if sat else va, 1, 0, va, 1 if sat else 0)
                got = (vh, guard, switched, va_n, mode_n)
                if not np.allclose(got, exp_, rtol=1e-12, atol=1e-12):
                    bad.append(
                        f"mode {mode}, |sigma| = {q:.4g}, guard {'saturate' if sat else 'readapt'}: "
                        f"(vhat, guard, switched, va_next, mode_next) = {_fmt(np.array(got))}, "
                        f"expected {_fmt(np.array(exp_))}"
                    )
    if bad:
        return Check(
            "switch_rule_22", "(22)-(24)", False, f"{len(bad)} of {n_pts} points differ: {bad[0]}", method="samples"
        )
    return Check(
        "switch_rule_22",
        "(22)-(24)",
        True,
        f"at {n_pts} points (both modes, both guards, |sigma| around switch_fraction*epsilon and epsilon) the "
        "design gives vhat = v_a before the switch, v_psb = |sigma|/(epsilon - |sigma|) after it, "
        f"v_a' = Gamma |sigma| (23) and the switch at |sigma| <= switch_fraction epsilon = {sf * eps:g}",
        residual=0.0,
        method="samples",
    )
