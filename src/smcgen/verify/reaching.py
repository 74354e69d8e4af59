"""The terminal manifold and reaching: (12)-(16), (21), (22)-(24), (29).

sigma of (12); the identity sigma' = -(vhat + mu) sw(sigma) + w for the laws of
(13), (21) and (29) (:func:`sigma_dot_residual`); the inequality (16); the switch rule (22)-(24).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import sympy as sp
from sympy.core.parameters import evaluate

from ..derivation.design import Design
from ..laws import LogLayout
from .base import (
    N_SAMPLES,
    SEED,
    Check,
    _fmt,
    _given,
    _in_layer,
    _sample_vectors,
    _short,
    _steps,
    _sw_np,
    _switching,
    _value,
    check,
    identity_residual,
    lambdify,
    memo,
    numeric_values,
    paper_kind,
    targets,
)

# --------------------------------------------------------------------------- (12)-(16), (21), (29)


def _sdot(d: Design) -> sp.Matrix:
    """s' of the target s along the spec's ODEs, in the ODEs' input symbols (bound to a law by the caller).

    s = C1 x1 + x2 with C1 = F - Phi A12^T P (4): where A12 is constant (x1' linear in x2, form (1)),
    s' = C1' x1 + C1 x1' + x2' with C1' = -diag(phi') A12^T P and phi' = (dphi/dx1) x1' (the product
    rule: m x r derivatives of phi, not m x n of s); otherwise the Jacobian of s times x'.
    """
    T = targets(d)
    pl = d.spec.plant
    xdot = sp.Matrix(pl.dynamics)
    if T.A12.free_symbols & set(T.x):
        return T.s.jacobian(T.x) * xdot
    r = d.n - d.m
    x1dot, x2dot = xdot[:r, :], xdot[r:, :]
    P = d.sym["P"]
    assert isinstance(P, sp.MatrixBase)
    phidot = T.phi.jacobian(T.x1) * x1dot
    C1dot = -sp.diag(*phidot) * T.A12.T * P
    return C1dot * T.x1 + T.C1 * x1dot + x2dot


def sigma_dot_residual(d: Design, u: sp.Matrix, gain: sp.Expr) -> tuple[list[int], sp.Matrix, str]:
    """sigma' - (-(gain + mu) sw(sigma) + w) with sigma' differentiated along the spec's ODEs.

    sigma, s and sig(s)^(a/b) are the targets of :func:`targets` (sigma = s + omega I, I' = sig(s)^(a/b));
    sw is the switching function the spec names, written here (sign, sat, tanh); the law ``u`` (with the
    design's switching parameter at the spec's value) is substituted for the inputs of the spec's ODEs.
    Returns the entries that are not 0, the residual and how it was decided (:func:`identity_residual`).
    """
    T = targets(d)
    pl = d.spec.plant
    kind = d.sym["switching"]
    # the law's u for the ODEs' inputs and the switching parameter's value, bound rather than substituted
    env: dict[sp.Basic, sp.Basic] = {kind: sp.sympify(d.values[kind])}
    env.update(zip(pl.u, list(u), strict=True))
    sdot = memo(d, "sdot", lambda: _sdot(d))
    omega, mu = d.sym["omega"], d.sym["mu"]
    sigma = _given(T.sigma, "sigma of (12)")
    sigdot = sdot + omega * _given(T.spow, "sig(s)^(a/b) of (12)")
    target = -(gain + mu) * T.sw_vector(sigma, d.dt * (gain + mu)) + T.w
    return identity_residual(sigdot - target, env=env)


def _swname(d: Design) -> str:
    kind = d.spec.controller.switching
    if kind == "implicit":
        return (
            "lam (the implicit multiplier of (I3): sigma / max(|sigma|, dt K), the spec's switching; sgn in the paper)"
        )
    return "sgn(sigma)" if kind == "sign" else f"{kind}(sigma/delta) (the spec's switching; sgn in the paper)"


def _identity_check(
    d: Design, name_eq: tuple[str, str], result: tuple[list[int], sp.Matrix, str], *, what: str, vname: str
) -> Check:
    """The check ``name_eq`` (its name, its equation) of the identity sigma' = -(``vname`` + mu) sw + w with u
    from ``what``, from ``result`` (:func:`identity_residual`'s)."""
    name, eq = name_eq
    bad, R, how = result
    swname = _swname(d)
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
        f"differentiated along the spec's ODEs, {how} in every gain and parameter)",
        residual=0.0,
        method="symbolic",
    )


@check
def terminal_manifold_12(d: Design) -> Check:
    """(12): sigma = s + omega int sig(s)^(a/b); the design's integrator state advances by dt sig(s)^(a/b)."""
    m = d.m
    T = targets(d)
    problems = []
    target_sigma, target_spow = _given(T.sigma, "sigma of (12)"), _given(T.spow, "sig(s)^(a/b)")
    bad, R, _ = identity_residual(_given(d.sigma, "sigma") - target_sigma)
    if bad:
        problems.append(f"sigma - (s + omega I) = {_short(R[bad[0]])}")
    bad, R, _ = identity_residual(_given(d.spow, "spow") - target_spow)
    if bad:
        problems.append(f"the design's s^(a/b) differs from sign(s)|s|^(a/b) by {_short(R[bad[0]])}")
    for law in ("fixed", "adaptive"):
        nxt = d.laws[law]["state_next"][:m, :]
        bad, R, _ = identity_residual((nxt - d.I) - d.dt * target_spow)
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
    res = sigma_dot_residual(d, law["u"], d.sym["v"])
    return _identity_check(d, ("sigma_dot_13_14", "(13)-(15)"), res, what="(13) (law fixed)", vname="v")


@check(kind="paper")
def reaching_16(d: Design) -> Check:
    """(16): -sigma^T((v+mu) sgn sigma - w) <= -(v-|w|)|sigma| - mu|sigma| <= -mu|sigma| = -sqrt(2) mu V2^0.5.

    On samples of sigma and |w| <= v with the spec's switching function: the paper's algebra at the
    spec's v and mu, independent of the design (whose law is checked by (13)-(15)).  With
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
            kind="paper",
        )
    kname, delta = _switching(d)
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
    L0 = -np.einsum("ki,ki->k", sig, (v + mu) * _sw_np(sig, kname, delta, v + mu) - w)
    L1 = -(v - nw) * ns - mu * ns
    L2 = -mu * ns
    L3 = -math.sqrt(2) * mu * np.sqrt(0.5 * ns**2)
    steps = _steps(
        [L0, L1, L2, L3], ["V2'", "-(v-|w|)|sigma| - mu|sigma|", "-mu|sigma|", "-sqrt(2) mu V2^0.5"], ["<=", "<=", "="]
    )
    failed = [(lab, mask) for lab, mask in steps if mask.any()]
    base = f"on {N_SAMPLES} samples (|sigma| from 1e-4 to 1e2, |w| <= v = {v:g}, switching {kname})"
    if not failed:
        return Check("reaching_16", "(16)", True, f"every step of (16) holds {base}", method="samples", kind="paper")
    parts = []
    for lab, mask in failed:
        layer, how = _in_layer(sig[mask], kname, delta, v + mu)
        inside = bool(layer.all()) if kname != "sign" else False
        cond = how if inside else ""
        parts.append(f"{lab} fails on {int(mask.sum())} samples{cond}")
    return Check(
        "reaching_16",
        "(16)",
        True,
        f"finding: {'; '.join(parts)} {base}; (16) is proved for sgn only",
        status="finding",
        method="samples",
        kind=paper_kind("finding"),
    )


def adaptive_identity(d: Design) -> tuple[list[int], sp.Matrix, str]:
    """The (21) residual with the adaptive law's gain vhat replaced by a free symbol (any gain; so (29) too)."""

    def make() -> tuple[list[int], sp.Matrix, str]:
        law = d.laws["adaptive"]
        gain = sp.Dummy("vhat_gain", real=True)
        # the law's tree with the gain's sub-tree cut out, not evaluated again: rebuilding its ancestors with
        # evaluation on re-ran every Piecewise of the implicit switching and every Max around the gain (0.2 s of a
        # two-input design); the residual below is decided exactly whatever the form of the tree
        with evaluate(False):
            u = law["u"].xreplace({law["vhat"]: gain})
        return sigma_dot_residual(d, u, gain)

    return memo(d, "sigma_dot_21", make)


@check
def sigma_dot_21(d: Design) -> Check:
    """(21): with u of (21), sigma' = -(vhat + mu) sgn(sigma) + w identically, for the gain vhat of (22).

    The adaptive law's gain (its ``vhat``, checked against (22)-(24) by ``switch_rule_22``) is replaced by
    a free symbol in u, so the identity holds for every value of the gain, v_psb of (29) included.
    """
    law = d.laws["adaptive"]
    if d.va is None or d.va not in sp.sympify(law["vhat"]).free_symbols:
        return Check(
            "sigma_dot_21",
            "(21)",
            False,
            f"the adaptive law's gain vhat = {_short(law['vhat'])} does not use v_a (23): not the gain of (22)",
            method="symbolic",
        )
    return _identity_check(
        d, ("sigma_dot_21", "(21)"), adaptive_identity(d), what="(21) (law adaptive, any gain vhat)", vname="vhat"
    )


def _decide(e: sp.Basic) -> sp.Basic:
    """Decide the comparisons in ``e`` whose sides differ by a term of known sign (|sigma| < |sigma| + eta)."""

    def one(rel: sp.Basic) -> sp.Basic:
        assert isinstance(rel, sp.core.relational.Relational)
        return rel.func(sp.expand(rel.lhs - rel.rhs), 0)

    return e.replace(lambda a: isinstance(a, sp.core.relational.Relational), one)


@check
def sigma_dot_29(d: Design) -> Check:
    """(24), (29): in the barrier phase the design's gain is v_psb = |sigma|/(epsilon - |sigma|), and (21) cancels.

    The gain of the adaptive law in mode 1 with |sigma| < epsilon (epsilon written as |sigma| + eta,
    eta > 0) against (24) built here from the Euclidean norm of the target sigma, symbolically; the
    cancellation for any gain is that of ``sigma_dot_21`` (the same residual).
    """
    eq = "(24), (29)"
    law = d.laws["adaptive"]
    T = targets(d)
    nsig, v_psb = _given(T.norm_sigma, "|sigma|"), _given(T.v_psb, "v_psb of (24)")
    eta = sp.Dummy("eta", positive=True)
    sub = {_given(d.mode, "mode"): sp.Integer(1), d.sym["epsilon"]: nsig + eta}
    gain = _decide(sp.sympify(law["vhat"]).xreplace(sub))
    bad, R, how = identity_residual(sp.Matrix([gain - v_psb.xreplace(sub)]))
    if bad:
        return Check(
            "sigma_dot_29",
            eq,
            False,
            f"in the barrier phase (mode 1, |sigma| < epsilon) the design's gain differs from v_psb = "
            f"|sigma|/(epsilon - |sigma|) of (24) by {_short(R[0])}",
            method="symbolic",
        )
    res = adaptive_identity(d)
    if res[0]:
        return _identity_check(
            d, ("sigma_dot_29", eq), res, what="(29) (the adaptive law's u; see sigma_dot_21)", vname="v_psb"
        )
    return Check(
        "sigma_dot_29",
        eq,
        True,
        f"in the barrier phase (mode 1, |sigma| < epsilon) the design's gain is v_psb = |sigma|/(epsilon - "
        f"|sigma|) of (24) identically ({how}), and with it sigma' = -(v_psb + mu) {_swname(d)} + w (the "
        "identity of (21) for any gain)",
        residual=0.0,
        method="symbolic",
    )


def _directions(rng: np.random.Generator, m: int) -> list[np.ndarray]:
    """Unit vectors of sigma: both signs of each axis (up to 2), of the diagonal and of a random direction."""
    base = [np.eye(m)[i] for i in range(min(m, 2))] + [np.ones(m) / np.sqrt(m)]
    v = rng.standard_normal(m)
    base.append(v / np.linalg.norm(v))
    out: list[np.ndarray] = []
    for b in base:
        for sgn in (1.0, -1.0):
            if not any(np.allclose(sgn * b, o) for o in out):
                out.append(sgn * b)
    return out


@dataclass(frozen=True)
class _SwitchRule:
    """The numbers of (22)-(24): epsilon, switch_fraction, Gamma and v_max."""

    eps: float
    sf: float
    Gam: float
    vmax: float

    def expected(self, mode: int, q: float, va: float, dt: float, saturate: bool) -> tuple[float, ...]:
        """(vhat, guard, switched, va_next, mode_next) at |sigma| = q by the policy names of CONTRACT section 3."""
        eps, sf = self.eps, self.sf
        if mode == 0:
            fires = sf > 0 and q <= sf * eps
            return (va, 0, int(fires), va + dt * self.Gam * q, int(fires))
        if q < eps:
            return (q / (eps - q), 0, 0, va, 1)
        return (self.vmax if saturate else va, 1, 0, va, 1 if saturate else 0)


def _guard_policies(d: Design, problems: list[str]) -> list[tuple[str, float]]:
    """(name, code) of each guard policy: the spec's with the design's guard parameter first, then the others
    with the runtime's code (``smcgen.runtime.gate.GUARD_CODES``); a design parameter that is not the runtime's
    code for the spec's policy is a problem."""
    from ..runtime.gate import GUARD_CODES  # the runtime's encoding of the guard names (overrides pass it)

    c = d.spec.controller
    spec_code = float(d.values[d.sym["saturate"]])
    if float(GUARD_CODES[c.guard]) != spec_code:
        problems.append(
            f"the design's guard parameter for the spec's {c.guard!r} is {spec_code:g}, the runtime's code "
            f"for it {GUARD_CODES[c.guard]}"
        )
    return [(c.guard, spec_code)] + [(g, float(k)) for g, k in GUARD_CODES.items() if g != c.guard]


def _adaptive_outputs(
    d: Design, policies: list[tuple[str, float]], fv: dict[Any, float], va: float, dt: float
) -> Callable[[float, float, np.ndarray, np.ndarray], list[float]]:
    """``(code, mode, x, I) -> [vhat, guard, switched, va_next, mode_next]`` of the adaptive law at v_a = ``va``
    and step ``dt``, as SymPy's lambdify evaluates its expressions (the evaluation of the code checks:
    smcgen.verify.artifacts), with the guard parameter set to ``code``."""
    from .independent import independent

    law = d.laws["adaptive"]
    sat_sym = d.sym["saturate"]
    I = list(_given(d.I, "the integrator state I of (12)"))
    ref = independent(d)
    law_fn = ref.law("adaptive", False)
    state = list(law["state"])
    slot = {sym: k for k, sym in enumerate(state)}
    if set(slot) != {*I, d.va, d.mode}:
        raise ValueError(f"the adaptive law's state is {state}: expected I, v_a and the mode")
    p_of = {k: [k if sym == sat_sym else fv.get(sym, 0.0) for sym in ref.params] for _, k in policies}
    lay = LogLayout(d.m)  # [u, s, sigma, vhat, mode, guard, switched, state_next] of reference().law
    va_at, mode_at = lay.base + slot[d.va], lay.base + slot[d.mode]

    def fns(code: float, mode: float, xs: np.ndarray, Ivec: np.ndarray) -> list[float]:
        xc = np.zeros(len(state))
        xc[[slot[v] for v in I]] = Ivec
        xc[slot[d.va]], xc[slot[d.mode]] = va, mode
        out = law_fn(xs, xc, p_of[code], dt)
        return [float(out[lay.vhat]), float(out[lay.guard]), float(out[lay.switched]), float(out[va_at]),
                float(out[mode_at])]  # fmt: skip

    return fns


@check
def switch_rule_22(d: Design) -> Check:
    """(22)-(24) and CONTRACT section 3 steps 2 and 5: the design's vhat, guard, mode and v_a updates.

    Evaluates the design's expressions at states x drawn at random and I = (sigma - s(x))/omega (s the
    target of (4)) for sigma of chosen norms around switch_fraction epsilon and epsilon, in several
    directions and both signs, in both modes, for both guard policies: the spec's policy with the design's
    guard parameter, the other with the code the runtime passes for it (``smcgen.runtime.gate.GUARD_CODES``); the
    expected values follow the policy *names* of CONTRACT section 3.
    """
    m = d.m
    T = targets(d)
    vals = numeric_values(d)
    fv = {k: float(v) for k, v in vals.items()}
    rule = _SwitchRule(fv[d.sym["epsilon"]], fv[d.sym["switch_fraction"]], fv[d.sym["Gamma"]], fv[d.sym["v_max"]])
    eps, sf = rule.eps, rule.sf
    om = fv[d.sym["omega"]]
    problems: list[str] = []
    policies = _guard_policies(d, problems)
    va, dt = 0.7, 1e-3
    fns = _adaptive_outputs(d, policies, fv, va, dt)
    s_of_x = lambdify(list(d.spec.plant.x), list(T.s.xreplace(vals)))
    rng = np.random.default_rng(SEED + 22)
    dirs = _directions(rng, m)
    qs = sorted(
        {0.0, 0.25 * sf * eps, 0.999 * sf * eps, min(1.001 * sf * eps, 0.99 * eps), 0.999 * eps, 1.001 * eps, 2 * eps}
    )
    nref = float(np.linalg.norm([fv[v] for v in d.sym["x1_ref"]])) or 1.0
    bad = []
    n_pts = 0
    for (gname, code), mode, q, u_ in itertools.product(policies, (0, 1), qs, dirs):
        xs = rng.uniform(-1, 1, d.n) * nref * (0 if n_pts % 5 == 0 else 1)
        sig = q * u_
        Ivec = (sig - np.array(s_of_x(*xs), float).ravel()) / om
        got = tuple(fns(code, mode, xs, Ivec))
        n_pts += 1
        exp_ = rule.expected(mode, q, va, dt, gname == "saturate")
        if not np.allclose(got, exp_, rtol=1e-9, atol=1e-9):
            bad.append(
                f"mode {mode}, sigma = {_fmt(sig)}, guard {gname!r}: (vhat, guard, switched, va_next, "
                f"mode_next) = {_fmt(np.array(got))}, expected {_fmt(np.array(exp_))}"
            )
    if bad:
        problems.append(f"{len(bad)} of {n_pts} points differ: {bad[0]}")
    if problems:
        return Check("switch_rule_22", "(22)-(24)", False, "; ".join(problems), method="samples")
    return Check(
        "switch_rule_22",
        "(22)-(24)",
        True,
        f"at {n_pts} points (both modes, guard policies {', '.join(g for g, _ in policies)}, |sigma| around "
        f"switch_fraction*epsilon and epsilon, {len(dirs)} directions of sigma, random x) the design gives vhat = "
        "v_a before the switch, v_psb = |sigma|/(epsilon - |sigma|) after it, the guard's gain and mode by the "
        f"policy's name, v_a' = Gamma |sigma| (23) and the switch at |sigma| <= switch_fraction epsilon = "
        f"{sf * eps:g}",
        residual=0.0,
        method="samples",
    )
