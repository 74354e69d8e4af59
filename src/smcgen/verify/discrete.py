"""Discrete time and the reaching time: the quasi-sliding band of the sampled controller, (17)-(20).

The band |sigma| of about (vhat + mu + |w|) dt against ``switch_fraction * epsilon``
and ``epsilon`` per scenario (:func:`barrier_fixed_point`), and (20) against the
exact solution of s' = -omega s^(a/b) on sigma = 0 (:func:`s_on_manifold`).
"""

from __future__ import annotations

from typing import Any, cast

import numpy as np
import sympy as sp

from ..derivation.design import Design
from ..laws import REGISTRY
from ..laws.base import QUASI_SLIDING
from .base import Check, _given, _short, _sigma0, _value, check, disturbance_bound, paper_kind


def barrier_fixed_point(dt: float, epsilon: float, mu: float, w_bound: float, start: float = 0.0) -> float | None:
    """Smallest b < epsilon with b = dt (b / (epsilon - b) + mu + w_bound), or None.

    The sampled barrier phase: at |sigma_k| = b the gain (24) is b/(epsilon - b)
    and one sample moves sigma by about (v_psb + mu + |w|) dt.  A fixed point
    below epsilon is a band the barrier phase can hold; none means the sampled
    controller cannot keep |sigma| < epsilon at this dt.
    """
    b = start
    for _ in range(10_000):
        if b >= epsilon:
            return None
        nb = dt * (b / (epsilon - b) + mu + w_bound)
        if abs(nb - b) <= 1e-15 * max(1.0, b):
            return nb if nb < epsilon else None
        b = nb
    return b if b < epsilon else None


# --------------------------------------------------------------------------- discrete time, (17)-(20)


@check
def quasi_sliding_band(d: Design) -> Check:
    """Sampling leaves a band |sigma| of about (vhat + mu + |w|) dt; compare with switch_fraction eps and eps.

    Per scenario (its dt and max |w|): reaching with the gain v_a(0) + mu, the
    switch of (22) fires at the first sample in the band if the band is below
    switch_fraction eps, within two samples if half the band is (the samples of
    a sign chatter straddle zero); the barrier phase holds if
    b = dt (b/(eps - b) + mu + |w|) has a solution b < eps.  The band is noise-free: for a
    scenario with measurement noise the check says so and how far the noise alone moves the
    measured s (a warning; under the paper's noise reading it exceeds epsilon, and the guard
    engages, docs/results.md).
    """
    c = d.spec.controller
    eps, mu = _value(d, "epsilon"), _value(d, "mu")
    v, va0 = float(c.v), float(_given(c.va0, "controller.va0"))
    law = REGISTRY[c.law]
    kind = law.quasi_sliding  # which analysis of (17)-(24) the spec's law has (smcgen.laws.Law.quasi_sliding)
    if kind is None:
        return Check(
            "quasi_sliding_band",
            "(22)-(24), dt",
            True,
            f"law {law.name} ({law.short}) has no barrier phase; its gains are not checked here",
            method="numeric",
        )
    if kind not in QUASI_SLIDING:
        raise ValueError(f"law {law.name}: quasi_sliding expected one of {QUASI_SLIDING} or None, found {kind!r}")
    barrier = kind in ("switch", "barrier_phase")
    lines, warn, fail = [], False, False
    for name, sc in d.spec.scenarios.items():
        W = disturbance_bound(d, name)
        gain = v if kind == "bound" else va0
        band = (gain + mu + W) * sc.dt
        if not barrier:
            lines.append(
                f"{name} (dt = {sc.dt:g}): band (v + mu + |w|) dt = {band:.4g} "
                f"{'<' if band < eps else '>='} epsilon = {eps:g}"
            )
            continue
        reach, unsure = _reach(d, kind, name, band)
        warn = warn or unsure
        b = barrier_fixed_point(sc.dt, eps, mu, W)
        if b is None:
            fail = True
            hold = f"the barrier phase CANNOT hold: (v_psb + mu + |w|) dt exceeds epsilon = {eps:g} at this dt"
        else:
            hold = f"the barrier phase can hold |sigma| <= {b:.4g} < epsilon = {eps:g}"
        noise = _noise(d, sc, eps)
        warn = warn or bool(noise)
        lines.append(f"{name} (dt = {sc.dt:g}, max |w| = {W:.4g}): {reach}; {hold}{noise}")
    status = "fail" if fail else "warning" if warn else "pass"
    prefix = "warning: " if status == "warning" else ""
    return Check(
        "quasi_sliding_band", "(22)-(24), dt", not fail, prefix + "; ".join(lines), status=status, method="numeric"
    )


def _reach(d: Design, kind: str, name: str, band: float) -> tuple[str, bool]:
    """How scenario ``name`` reaches the barrier phase (the switch of (22) and its band, or the law barrier's
    |sigma(0)|), and whether the switch is not guaranteed to fire (a warning)."""
    c = d.spec.controller
    eps, sf = _value(d, "epsilon"), _value(d, "switch_fraction")
    if kind == "switch" and sf > 0:
        unsure = False
        if band <= sf * eps:
            sw = "fires at the first sample in the band"
        elif band / 2 <= sf * eps:
            sw = "fires within two samples of entering the band"
        else:
            sw = "is NOT guaranteed to fire (half the band exceeds switch_fraction eps)"
            unsure = True
        return (
            f"band (v_a(0) + mu + |w|) dt = {band:.4g} vs switch_fraction eps = {sf * eps:.4g}: the switch {sw}",
            unsure,
        )
    if kind == "barrier_phase":
        n0 = float(np.linalg.norm(_sigma0(d, name)))
        return f"law barrier from t = 0 with |sigma(0)| = {n0:.4g}" + (
            f" >= epsilon: the guard ({c.guard}) engages at k = 0" if n0 >= eps else " < epsilon"
        ), False
    return "no switch (switch_fraction = 0)", False


def _noise(d: Design, sc: Any, eps: float) -> str:
    """What the noise-free band does not cover where scenario ``sc`` has measurement noise ("" without)."""
    if sc.noise is None:
        return ""
    # the band above is noise-free: measurement noise moves the measured s by about
    # sqrt(sum_j C1_ij^2 sd_j^2 + sd_x2^2), C1 ~ F (|phi| <= gamma), sd = sqrt(power / sample_time)
    sd = np.sqrt(np.asarray(sc.noise.power, float) / sc.noise.sample_time)
    F = np.array(d.spec.controller.F, float)
    r = d.n - d.m
    s_sd = float(np.sqrt(((F * sd[:r]) ** 2).sum(axis=1) + sd[r:] ** 2).max())
    verdict = "the barrier phase cannot hold it" if s_sd >= eps else "compare it with the band"
    return (
        f"; NOT covered: measurement noise (sd {sd.max():.3g} per state) moves the measured s by about "
        f"{s_sd:.3g} per sample ({'>=' if s_sd >= eps else '<'} epsilon: {verdict}), which this noise-free "
        "band does not include"
    )


def s_on_manifold(s0: float, omega: float, e: float, t: np.ndarray | float) -> np.ndarray:
    """Exact solution of s' = -omega sign(s)|s|^e, s(0) = s0, for e > 1 (sigma = 0 in (17)).

    s(t) = sign(s0) (|s0|^(1-e) + omega (e-1) t)^(-1/(e-1)); it never reaches 0.
    """
    t = np.asarray(t, float)
    return cast(np.ndarray, np.sign(s0) * (abs(s0) ** (1 - e) + omega * (e - 1) * t) ** (-1 / (e - 1)))


@check(kind="paper")
def reaching_time_17_20(d: Design) -> Check:
    """(17)-(20): on sigma = 0, s' = -omega s^(a/b); what (20) gives against the exact solution.

    The closed form :func:`s_on_manifold` is verified symbolically by SymPy and
    numerically against an independent integration of the scalar ODE
    (``scipy.integrate.solve_ivp``).  For e = a/b > 1 it never reaches 0
    (|s| ~ t^(-1/(e-1))); (20) then gives t_s < t0.  (18) does not follow from
    (17) either: int s^e != (int s)^e.
    """
    from scipy.integrate import solve_ivp

    c = d.spec.controller
    a, b = _given(c.exponent, "controller.exponent")
    e = sp.Rational(a, b)
    t, om, q = sp.symbols("t omega q", positive=True)
    sol = (q ** (1 - e) + om * (e - 1) * t) ** (-1 / (e - 1))
    for sgn_ in (1, -1):
        s_t = sgn_ * sol
        ode = sp.diff(s_t, t) + om * sp.sign(s_t) * sp.Abs(s_t) ** e
        if sp.simplify(ode) != 0 or sp.simplify(s_t.subs(t, 0) - sgn_ * q) != 0:
            return Check(
                "reaching_time_17_20",
                "(17)-(20)",
                False,
                f"the closed form does not solve s' = -omega s^({a}/{b}) (SymPy residual {_short(ode)})",
                method="symbolic",
                kind="paper",
            )
    omega = _value(d, "omega")
    sc = d.spec.scenario()
    sig0 = _sigma0(d, sc.name)  # sigma(0) = s(0) since I(0) = 0
    s0v = float(np.abs(sig0).max())
    ef = float(e)
    if s0v == 0:
        return Check(
            "reaching_time_17_20",
            "(17)-(20)",
            True,
            f"finding: on sigma = 0, s' = -omega s^({a}/{b}) has the exact solution s(t) = sign(s0)(|s0|^(1-e) + "
            f"omega (e-1) t)^(-1/(e-1)) (SymPy), which tends to 0 only as t^(-{1 / (ef - 1):.4g}), never in "
            f"finite time; scenario {sc.name} starts on s = 0 (s(0) = 0), so (20) is not evaluated for it",
            status="finding",
            method="symbolic",
            kind=paper_kind("finding"),
        )
    tt = np.linspace(0.0, sc.t_final, 11)
    ref = solve_ivp(
        lambda _t, y: -omega * np.sign(y) * np.abs(y) ** ef,
        (0.0, sc.t_final),
        [s0v],
        t_eval=tt,
        rtol=1e-11,
        atol=1e-14,
        method="DOP853",
    )
    closed = s_on_manifold(s0v, omega, ef, tt)
    err = float(np.max(np.abs(ref.y[0] - closed)) / abs(s0v))
    if not ref.success or err > 1e-7:
        return Check(
            "reaching_time_17_20",
            "(17)-(20)",
            False,
            f"the closed form of s' = -omega s^({a}/{b}) differs from a numerical integration by {err:.3g} "
            f"(relative to |s(0)| = {s0v:.4g})",
            residual=err,
            method="symbolic+numeric",
            kind="paper",
        )
    ts20 = s0v ** (1 - ef) / (omega * (1 - ef))
    s_end = float(abs(s_on_manifold(s0v, omega, ef, sc.t_final)))
    t_half = s0v ** (1 - ef) * (2 ** (ef - 1) - 1) / (omega * (ef - 1))
    ef_inv = 1 / ef
    ts_inv = s0v ** (1 - ef_inv) / (omega * (1 - ef_inv))
    which = "|s(0)|" if d.m == 1 else "max_i |s_i(0)|"
    detail = (
        f"finding: on sigma = 0, s' = -omega s^({a}/{b}) has the exact solution s(t) = sign(s0)(|s0|^(1-e) + "
        f"omega (e-1) t)^(-1/(e-1)) (SymPy; a numerical integration agrees to {err:.1g}), which tends to 0 only "
        f"as t^(-{1 / (ef - 1):.4g}), never in finite time; scenario {sc.name}: {which} = {s0v:.4g}, omega = "
        f"{omega:g}: (20) gives t_s - t0 = {ts20:.4g} (negative, since 1 - a/b < 0), while the exact |s| halves "
        f"in {t_half:.4g} and is {s_end:.4g} at t_final = {sc.t_final:g} if sigma = 0 from t = 0; with b/a in "
        f"place of a/b (20) would give {ts_inv:.4g}; (18) does not follow from (17) (int s^(a/b) != "
        "(int s)^(a/b)) and with h(t0) = 0 at t0 = 0 the first form of (20) is 0^(1-a/b), infinite"
    )
    return Check(
        "reaching_time_17_20",
        "(17)-(20)",
        True,
        detail,
        residual=err,
        status="finding",
        method="symbolic+numeric",
        kind=paper_kind("finding"),
    )
