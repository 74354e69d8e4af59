"""The steps of the Lyapunov proofs of Theorems 3 and 4: (25)-(28) and (30)-(33).

Identity steps symbolically, inequality steps on samples; where a step of the
paper's proof fails for a correct design the check reports a finding.
"""

from __future__ import annotations

import math

import numpy as np
import sympy as sp

from ..derivation.design import Design
from .base import (
    N_SAMPLES,
    SEED,
    Check,
    _in_layer,
    _sample_vectors,
    _sigma0,
    _steps,
    _sw_np,
    _switching,
    _value,
    check,
    disturbance_bound,
    paper_kind,
)

# --------------------------------------------------------------------------- (25)-(28)


def _vec_syms(prefix: str, m: int) -> sp.Matrix:
    return sp.Matrix([sp.Symbol(f"{prefix}{i}", real=True) for i in range(m)])


def _describe(steps: list[tuple[str, np.ndarray]], conditions: list[tuple[np.ndarray, str]]) -> list[str]:
    """'<step> fails on k, all with <condition>' for each failing step (first condition that covers it)."""
    notes = []
    for lab, mask in steps:
        if not mask.any():
            continue
        cond = next((text for where, text in conditions if where[mask].all()), "")
        notes.append(f"{lab} fails on {int(mask.sum())}{cond}")
    return notes


def _v3_identities(d: Design) -> list[str]:
    """The identity steps of (25)-(28) on fresh symbols; a list of what fails.

    The design's parts of the proof are checked elsewhere: the cancellation of (21) that (27a) needs by
    ``sigma_dot_21``, v_a' = Gamma |sigma| of (23) that (26) needs by ``switch_rule_22``.
    """
    m = d.m
    problems = []
    sg, sgd = _vec_syms("sigma", m), _vec_syms("sigmadot", m)
    va, vad, v, kap = sp.symbols("v_a v_adot v kappa", positive=True)
    V3 = (sg.T * sg)[0] / 2 + (va - v) ** 2 / (2 * kap)
    chain = sum(sp.diff(V3, sg[i]) * sgd[i] for i in range(m)) + sp.diff(V3, va) * vad
    if sp.expand(chain - ((sg.T * sgd)[0] + (va - v) * vad / kap)) != 0:
        problems.append("(25) is not the derivative of V3")
    ns, nw, Gam = sp.symbols("n_sigma n_w Gamma", positive=True)
    L2 = nw * ns - va * ns + Gam * (va - v) * ns / kap + v * ns - v * ns
    L3 = -(v - nw) * ns - (1 - Gam / kap) * (va - v) * ns
    L4 = -sp.sqrt(2) * (v - nw) * ns / sp.sqrt(2) - sp.sqrt(2 * kap) * (1 - Gam / kap) * ns * (va - v) / sp.sqrt(
        2 * kap
    )
    if sp.expand(L2 - L3) != 0 or sp.expand(L3 - L4) != 0:
        problems.append("the algebraic lines of (27)-(28) do not agree")
    mu, Gv = _value(d, "mu"), _value(d, "Gamma")
    if mu <= 0 or Gv < 0:
        problems.append(f"Theorem 3 needs mu > 0 and Gamma >= 0; found mu = {mu:g}, Gamma = {Gv:g}")
    return problems


def _v3_samples(d: Design) -> str:
    """The inequality steps of (27)-(28) on samples; a description of where they fail."""
    m, N = d.m, N_SAMPLES
    mu, Gv = _value(d, "mu"), _value(d, "Gamma")
    kname, delta = _switching(d)
    rng = np.random.default_rng(SEED + 25)
    sig = _sample_vectors(rng, m, N, 1e-3, 1e1)
    nsn = np.linalg.norm(sig, axis=1)
    vv = np.exp(rng.uniform(np.log(0.01), np.log(10), N))
    w = _sample_vectors(rng, m, N, 1, 1) * (vv * rng.uniform(0, 0.999, N))[:, None]
    nwn = np.linalg.norm(w, axis=1)
    van = vv * rng.uniform(0, 3, N)
    kappa = (Gv if Gv > 0 else 1.0) * rng.uniform(1.001, 10, N)
    g = Gv / kappa
    swv = _sw_np(sig, kname, delta, van + mu)
    E0 = np.einsum("ki,ki->k", sig, w - (van + mu)[:, None] * swv) + g * (van - vv) * nsn
    E1 = -mu * nsn + nsn * nwn - van * np.einsum("ki,ki->k", sig, swv) + g * (van - vv) * nsn
    E2 = nwn * nsn - van * nsn + g * (van - vv) * nsn
    E4 = -(vv - nwn) * nsn - (1 - g) * (van - vv) * nsn
    Om = np.minimum(math.sqrt(2) * (vv - nwn), np.sqrt(2 * kappa) * (1 - g) * nsn)
    E5 = -Om * (nsn / math.sqrt(2) + np.abs(van - vv) / np.sqrt(2 * kappa))
    E6 = -Om * np.sqrt(0.5 * (nsn**2 + (van - vv) ** 2 / kappa))
    steps = _steps(
        [E0, E1, E2, E4, E5, E6],
        ["V3' (27a)", "(27b)", "(27c)", "(28a)", "(28b)", "-Omega V3^0.5"],
        ["<=", "<=", "=", "<=", "<="],
    )
    conds = [(van < vv, ", all with v_a < v (the step replaces v_a - v by |v_a - v|)")]
    if kname != "sign":
        conds.append(_in_layer(sig, kname, delta, van + mu))
    notes = _describe(steps, conds)
    notes += _describe(_steps([E0, E6], ["the conclusion V3'", "-Omega V3^0.5"], ["<="]), conds[:1]) or [
        "the conclusion V3' <= -Omega V3^0.5 holds on every sample"
    ]
    notes.append("Omega contains |sigma|, so Omega -> 0 as sigma -> 0: (28) does not give a finite reaching time")
    return f"on {N} samples (|w| < v, v_a from 0 to 3v, kappa from Gamma to 10 Gamma, switching {kname}): " + "; ".join(
        notes
    )


@check(kind="paper")
def lyapunov_v3_25_28(d: Design) -> Check:
    """(25)-(28): the identity steps of V3' symbolically, the inequalities on samples.

    Identities on fresh symbols: (25) is the chain rule of V3 = (sigma^T sigma + (v_a - v)^2/kappa)/2;
    the third and fourth lines of (27)-(28) are algebra.  (26)-(27a) use v_a' = Gamma|sigma| and the (21)
    cancellation, the design's parts, checked by ``switch_rule_22`` and ``sigma_dot_21``.  Inequalities on
    samples (kappa > Gamma as the paper requires; kappa is never given).  The paper's algebra: a note.
    """
    problems = _v3_identities(d)
    if problems:
        return Check(
            "lyapunov_v3_25_28", "(25)-(28)", False, "; ".join(problems), method="symbolic+samples", kind="paper"
        )
    return Check(
        "lyapunov_v3_25_28",
        "(25)-(28)",
        True,
        "finding: identities (25), (27c)-(28a) hold symbolically ((26)-(27a) rest on sigma_dot_21 and "
        "switch_rule_22); " + _v3_samples(d),
        status="finding",
        method="symbolic+samples",
        kind=paper_kind("finding"),
    )


# --------------------------------------------------------------------------- (30)-(33)


def _v4_identities(d: Design) -> tuple[list[str], str]:
    """The identity steps of (30)-(32) on fresh symbols: (what fails, what the derivative of v_psb in (32) is).

    The cancellation of (29) that (32) needs is the design's part, checked by ``sigma_dot_29``.
    """
    m = d.m
    problems = []
    mu, eps = _value(d, "mu"), _value(d, "epsilon")
    if mu <= 0 or eps <= 0:
        problems.append(f"Theorem 4 needs mu > 0 and epsilon > 0; found mu = {mu:g}, epsilon = {eps:g}")
    sg, sgd = _vec_syms("sigma", m), _vec_syms("sigmadot", m)
    e_, p0 = sp.symbols("epsilon v_psb0", positive=True)
    N_ = sp.sqrt((sg.T * sg)[0])
    vp = N_ / (e_ - N_)
    dvp = sum(sp.diff(vp, sg[i]) * sgd[i] for i in range(m))
    V4 = (sg.T * sg)[0] / 2 + (vp - p0) ** 2 / 2
    chain = sum(sp.diff(V4, sg[i]) * sgd[i] for i in range(m))
    gap = sp.expand(chain - ((sg.T * sgd)[0] + (vp - p0) * dvp))
    if gap != 0 and sp.simplify(gap) != 0:
        problems.append("(30) is not the derivative of V4")
    printed = e_ / (e_ - N_) ** 2 * sum(sp.sign(sg[i]) * sgd[i] for i in range(m))
    if m == 1:
        q = sp.Symbol("q", positive=True)
        if any(sp.simplify((dvp - printed).xreplace({sg[0]: c})) != 0 for c in (q, -q)):
            problems.append("v_psb' as printed in (32) is NOT the derivative of (24)")
        return problems, "v_psb' = eps (eps - |sigma|)^-2 sgn(sigma) sigma' as in (32) is exact (m = 1)"
    pt = {sg[0]: sp.Rational(1, 10), sg[1]: sp.Rational(1, 20), sgd[0]: 1, sgd[1]: -1, e_: 1}
    pt.update({s: 0 for s in list(sg[2:]) + list(sgd[2:])})
    return problems, (
        f"v_psb' as printed in (32), eps (eps - |sigma|)^-2 sgn(sigma) sigma', is not the derivative "
        f"of (24) for m = {m} > 1 (e.g. {float(printed.xreplace(pt)):.4g} against "
        f"{float(dvp.xreplace(pt)):.4g}); the exact one is eps (eps - |sigma|)^-2 sigma^T "
        "sigma'/|sigma|"
    )


def _v4_zero_note(d: Design) -> str:
    """v_psb(0) = 0 against the spec: |sigma(0)| at the first scenario's x0, and v_psb at the switch."""
    eps, sf = _value(d, "epsilon"), _value(d, "switch_fraction")
    name = next(iter(d.spec.scenarios))
    n0 = float(np.linalg.norm(_sigma0(d, name)))
    at_switch = f"{sf / (1 - sf):.4g}" if sf < 1 else "infinity"
    return (
        f"v_psb(0) = 0 needs sigma(0) = 0: scenario {name}: |sigma(0)| = {n0:.4g}, v_psb(0) = "
        f"{n0 / (eps - n0):.4g}"
        + (" (negative: |sigma(0)| > epsilon, so (24) is not positive semi-definite at t = 0)" if n0 > eps else "")
        + f"; where the barrier starts (|sigma| <= switch_fraction eps) v_psb is up to {at_switch}"
    )


def _v4_samples(d: Design) -> tuple[str, list[str]]:
    """The steps of (31)-(33) on samples with |sigma| < epsilon; (what was sampled, notes)."""
    m, Ns = d.m, N_SAMPLES
    mu, eps = _value(d, "mu"), _value(d, "epsilon")
    W = max(disturbance_bound(d, k) for k in d.spec.scenarios)
    kname, delta = _switching(d)
    rng = np.random.default_rng(SEED + 30)
    sig = _sample_vectors(rng, m, Ns, 1e-4 * eps, 0.999 * eps)
    ns = np.linalg.norm(sig, axis=1)
    w = _sample_vectors(rng, m, Ns, 1, 1) * (W * rng.uniform(0, 1, Ns))[:, None]
    nw = np.linalg.norm(w, axis=1)
    vp = ns / (eps - ns)
    k = eps / (eps - ns) ** 2
    sgn = np.sign(sig)
    sdot = w - (vp + mu)[:, None] * _sw_np(sig, kname, delta, vp + mu)
    T = np.einsum("ki,ki->k", sig, sdot) * (1 + vp * k / ns)  # exact V4' with v_psb(0) = 0
    P1 = np.einsum("ki,ki->k", sig, sdot) + vp * k * np.einsum("ki,ki->k", sgn, sdot)
    P2 = -mu * ns + nw * ns - vp * ns + vp * k * np.einsum("ki,ki->k", sgn, w - (vp + mu)[:, None] * sgn)
    P3 = -mu * (ns + vp * k) - (vp - nw) * ns - k * (vp - nw) * vp
    P4 = -(vp - nw) * ns - k * (vp - nw) * vp
    Xi = math.sqrt(2) * (vp - nw) * np.minimum(1, k)
    P5 = -Xi * (ns / math.sqrt(2) + vp / math.sqrt(2))
    P6 = -Xi * np.sqrt(0.5 * (ns**2 + vp**2))
    steps = _steps(
        [T, P1, P2, P3, P4, P5, P6],
        ["V4' (31)", "(32a)", "(32b)", "(32c)", "(33a)", "(33b)", "-Xi V4^0.5"],
        ["=", "<=", "<=", "<=", "<=", "<="],
    )
    conds = [(vp < nw, ", all with v_psb < |w|"), (np.full(Ns, m > 1), f" (m = {m} > 1)")]
    if kname != "sign":
        conds.append(_in_layer(sig, kname, delta, vp + mu))
    notes = _describe(steps, conds)
    notes += _describe(_steps([T, P6], ["the conclusion V4'", "-Xi V4^0.5"], ["<="]), conds[:1]) or [
        "the conclusion V4' <= -Xi V4^0.5 holds on every sample"
    ]
    notes.append(
        f"'v_psb > |w|' of (33) holds only for |sigma| > eps |w|/(1 + |w|) = {eps * W / (1 + W):.4g} at "
        f"the scenarios' max |w| = {W:.4g}"
    )
    dec = bool((T < 0).all())
    notes.append(
        f"V4' < 0 on {'all' if dec else int((T < 0).sum())} of {Ns} samples"
        + (f" (mu = {mu:g} > max |w| suffices, not v_psb > |w|)" if dec and mu > W else "")
    )
    if eps <= 1:
        notes.append(f"min{{1, eps (eps - |sigma|)^-2}} = 1 for every |sigma| < eps since eps = {eps:g} <= 1")
    return (
        f"on {Ns} samples (|sigma| < epsilon = {eps:g}, |w| <= {W:.4g}, switching {kname}, v_psb(0) taken as 0 "
        "as the paper does)"
    ), notes


@check(kind="paper")
def lyapunov_v4_30_33(d: Design) -> Check:
    """(30)-(33): the identity steps of V4' symbolically, the inequalities on samples.

    Identities: (30) is the chain rule of V4 = (sigma^T sigma + (v_psb - v_psb(0))^2)/2;
    (31) drops (v_psb - v_psb(0)) only if v_psb(0) = 0, i.e. sigma(0) = 0; the
    derivative of v_psb used in (32), eps (eps - |sigma|)^-2 sgn(sigma) sigma', is
    the exact one for m = 1 only (for m > 1 it is eps (eps-|sigma|)^-2 sigma^T sigma'/|sigma|).
    Inequalities on samples with |sigma| < epsilon and |w| up to the scenarios' bound.  The cancellation
    of (29) that (32) needs is the design's part, checked by ``sigma_dot_29``.  The paper's algebra: a note.
    """
    problems, deriv = _v4_identities(d)
    if problems:
        return Check(
            "lyapunov_v4_30_33", "(30)-(33)", False, "; ".join(problems), method="symbolic+samples", kind="paper"
        )
    base, notes = _v4_samples(d)
    return Check(
        "lyapunov_v4_30_33",
        "(30)-(33)",
        True,
        f"finding: {base}: " + "; ".join([deriv, _v4_zero_note(d), *notes]),
        status="finding",
        method="symbolic+samples",
        kind=paper_kind("finding"),
    )
