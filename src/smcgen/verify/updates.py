"""The controller-state updates of every law against their definitions (sections 3 and 5.1; the method of [1]).

The identities of (12)-(33) prove the continuous-time laws; a law's *discrete* update of its
controller state (the adaptation of v_a, super-twisting's z, the gain k of [1]) enters none of
them.  This check evaluates each law's ``state_next`` and its logged s and sigma at random points
(both phases, both signs) against NumPy written here from the contract's definitions, with its own
primitives: s = C1 x1 + x2 with C1 = F - Phi A12^T P and phi_i = -gamma_i exp(-|x1|^2/|x1_ref|^2)
of (4)-(6), A12 the Jacobian of the spec's ODEs, the spec's switching function by its name.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import sympy as sp

from ..design import Design
from .base import SEED, Check, check

TOL = 1e-9
N_POINTS = 48


def _switch(name: str, delta: float) -> Callable[[np.ndarray], np.ndarray]:
    if name == "sign":
        return np.sign
    if name == "sat":
        return lambda z: np.clip(z / delta, -1.0, 1.0)
    if name == "tanh":
        return lambda z: np.tanh(z / delta)
    if name == "implicit":
        return np.sign  # not used: super-twisting's implicit z update is written out below (5.11, (I5)-(I7))
    raise ValueError(f"unknown switching function {name!r}")


def _spow(z: np.ndarray, e: float) -> np.ndarray:
    return np.sign(z) * np.abs(z) ** e


@check
def state_updates(d: Design) -> Check:
    """Every law's controller-state update and its s, sigma against the contract's definitions (samples)."""
    from .artifacts import reference, state_point

    spec, c = d.spec, d.spec.controller
    pl = spec.plant
    n, m = pl.n, pl.m
    r = n - m
    ref = reference(d)
    vals: dict[sp.Symbol, Any] = {s: d.values.get(s) for s in ref.params}
    sc = spec.scenario()
    x0 = np.asarray(sc.x0, float)
    x1_ref = np.asarray([float(v) for v in c.x1_ref], float) if c.x1_ref is not None else x0[:r]
    for i, s in enumerate(sorted((s for s in ref.params if str(s).startswith("_x1_ref")), key=str)):
        vals[s] = float(x1_ref[i])
    p = np.array([float(v) if v is not None else 0.0 for v in vals.values()])
    theta = {s: float(v) for s in pl.theta if (v := vals.get(s)) is not None}
    dyn = sp.Matrix(list(pl.dynamics)).xreplace(theta)
    A11 = np.array(dyn[:r, :].jacobian(sp.Matrix(pl.x[:r])), float)
    A12 = np.array(dyn[:r, :].jacobian(sp.Matrix(pl.x[r:])), float)
    F = np.array([[float(v) for v in row] for row in sp.Matrix(c.F).tolist()], float)
    P = np.asarray(d.lyap.P, float)
    if not np.all(np.isfinite(P)):
        raise ValueError("P is undefined")  # run_checks says why: (3) has no unique solution
    gamma = np.array([float(g) for g in c.gamma], float)
    sw = _switch(c.switching, float(c.boundary_layer) if c.boundary_layer is not None else 1.0)
    dt = float(sc.dt)
    rng = np.random.default_rng(SEED + 7)
    scale = max(float(np.abs(x0).max(initial=0.0)), 0.1)
    worst, where, count = 0.0, "", 0

    def compare(got: np.ndarray, want: np.ndarray, what: str) -> None:
        nonlocal worst, where, count
        count += 1
        e = float(np.max(np.abs(got - want), initial=0.0) / (1.0 + np.max(np.abs(want), initial=0.0)))
        if not np.isfinite(e):
            e = np.inf
        if e > worst:
            worst, where = (
                e,
                f"{what}: {np.array2string(got, precision=10)} against {np.array2string(want, precision=10)}",
            )

    for law, ex in d.laws.items():
        fn = ref.law(law, False)
        state = [str(s) for s in ex["state"]]
        for j in range(N_POINTS):
            y = rng.standard_normal(n) * scale * (0.05, 0.5, 2.0)[j % 3]
            x1, x2 = y[:r], y[r:]
            phi = -gamma * np.exp(-float(x1 @ x1) / float(x1_ref @ x1_ref))
            s = (F - np.diag(phi) @ A12.T @ P) @ x1 + x2
            xc = state_point(rng, state, j)
            out = fn(y, xc, p, dt)
            s_got, sig_got, xcn = out[m : 2 * m], out[2 * m : 3 * m], out[4 + 3 * m :]
            at = f"law {law} at y = {np.array2string(y, precision=4)}, xc = {np.array2string(xc, precision=4)}"
            if law in ("fixed", "adaptive"):
                a, b = c.exponent  # type: ignore[misc]
                omega = float(c.omega)  # type: ignore[arg-type]
                I = xc[:m]
                sigma = s + omega * I
                I_next = I + dt * _spow(s, a / b)
                nsig = float(np.sqrt(sigma @ sigma))
                va, mode = xc[m], xc[m + 1]
                if law == "adaptive":
                    va_next = va + dt * float(c.Gamma) * nsig if mode < 0.5 else va  # type: ignore[arg-type]
                else:
                    va_next = va
                compare(np.concatenate([s_got, sig_got, xcn[:m], xcn[m : m + 1]]),
                        np.concatenate([s, sigma, I_next, [va_next]]), at)  # fmt: skip
            elif law == "super_twisting":
                st = c.super_twisting
                assert st is not None
                z = xc[:m]
                k2 = float(st.k2)
                if c.switching == "implicit":  # (I5)-(I6): lam = p / max(|p|, dt^2 k2) per channel, p = s + dt z
                    pz = s + dt * z
                    want_z = z - dt * k2 * np.where(np.abs(pz) <= dt**2 * k2, pz / (dt**2 * k2), np.sign(pz))
                else:
                    want_z = z - dt * k2 * sw(s)
                compare(np.concatenate([s_got, xcn]), np.concatenate([s, want_z]), at)
            elif law == "reference":
                rt = c.reference
                assert rt is not None
                G = np.array(rt.G.tolist(), float)
                pe, qe = rt.exponent
                zeta = G @ x1
                zdot = G @ (A11 @ x1 + A12 @ x2)
                sigma_r = zeta + _spow(zdot, pe / qe) / float(rt.beta)
                k_next = xc[0] + dt * float(rt.rate) * float(np.sqrt(sigma_r @ sigma_r))
                compare(np.concatenate([s_got, sig_got, xcn]), np.concatenate([zeta, sigma_r, [k_next]]), at)
    ok = worst <= TOL
    detail = (
        f"{count} evaluations of the laws {', '.join(d.laws)} (their s, sigma and controller-state updates: "
        f"I += dt sig(s)^(a/b), v_a += dt Gamma |sigma| before the switch, z -= dt k2 sw(s), k += dt rate "
        f"|sigma_r|) agree with the contract's definitions, worst relative difference {worst:.2g} (need <= {TOL:g})"
        if ok
        else f"differs from the contract's definition by {worst:.3g} relative; {where}"
    )
    return Check("state_updates", "CONTRACT 3, 5.1, [1]", ok, detail, residual=worst, method="samples", kind="design")
