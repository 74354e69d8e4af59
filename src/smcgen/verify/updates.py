"""The controller-state updates of every law against their definitions (sections 3, 5.1, 5.7; the method of [1]).

The identities of (12)-(33) prove the continuous-time laws; a law's *discrete* update of its
controller state (the adaptation of v_a, super-twisting's z, the gain k of [1]) enters none of
them.  This check evaluates each law's ``state_next`` and its logged s and sigma at random points
(both phases, both signs) against NumPy written here from the contract's definitions, with its own
primitives: s = C1 x1 + x2 with C1 = F - Phi A12^T P and phi_i = -gamma_i exp(-|x1|^2/|x1_ref|^2)
of (4)-(6), A12 the Jacobian of the spec's ODEs, the spec's switching function by its name.
What each law's s, sigma and next state must be at such a point is the law's own declaration
(:meth:`smcgen.laws.Law.update_reference`); a law that declares none fails this check.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import sympy as sp

from ..derivation.design import Design
from ..laws import REGISTRY, LogLayout
from ..laws.base import UpdatePoint
from ..model.normal_form import design_x0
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


@dataclass(frozen=True)
class _Numbers:
    """The design's numbers at the default scenario: p (x1_ref of (5) from x0 where the spec gives none), A11
    and A12 of the spec's ODEs, F, P, gamma of (4)-(6), the spec's switching function ``sw``, dt and x0."""

    p: np.ndarray
    x1_ref: np.ndarray
    A11: np.ndarray
    A12: np.ndarray
    F: np.ndarray
    P: np.ndarray
    gamma: np.ndarray
    sw: Callable[[np.ndarray], np.ndarray]
    dt: float
    x0: np.ndarray


def _numbers(d: Design) -> _Numbers:
    from .independent import independent

    spec, c = d.spec, d.spec.controller
    pl = spec.plant
    r = pl.n - pl.m
    ref = independent(d)
    vals: dict[sp.Symbol, Any] = {s: d.values.get(s) for s in ref.params}
    sc = spec.scenario()
    x0 = np.asarray(design_x0(spec, sc.x0), float)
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
    return _Numbers(p, x1_ref, A11, A12, F, P, gamma, sw, float(sc.dt), x0)


class _Worst:
    """The worst relative difference over the comparisons, and where."""

    def __init__(self) -> None:
        self.worst, self.where, self.count = 0.0, "", 0

    def compare(self, got: np.ndarray, want: np.ndarray, what: str) -> None:
        self.count += 1
        e = float(np.max(np.abs(got - want), initial=0.0) / (1.0 + np.max(np.abs(want), initial=0.0)))
        if not np.isfinite(e):
            e = np.inf
        if e > self.worst:
            self.worst, self.where = (
                e,
                f"{what}: {np.array2string(got, precision=10)} against {np.array2string(want, precision=10)}",
            )


@check
def state_updates(d: Design) -> Check:
    """Every law's controller-state update and its s, sigma against the contract's definitions (samples)."""
    from .artifacts import state_point
    from .independent import independent

    c = d.spec.controller
    n, m = d.spec.plant.n, d.spec.plant.m
    r = n - m
    ref = independent(d)
    nb = _numbers(d)
    rng = np.random.default_rng(SEED + 7)
    scale = max(float(np.abs(nb.x0).max(initial=0.0)), 0.1)
    tally = _Worst()
    for law, ex in d.laws.items():
        fn = ref.law(law, False)
        owner = REGISTRY[law]  # a law without update semantics raises: the check fails saying so
        state = [str(s) for s in ex["state"]]
        for j in range(N_POINTS):
            y = rng.standard_normal(n) * scale * (0.05, 0.5, 2.0)[j % 3]
            x1, x2 = y[:r], y[r:]
            phi = -nb.gamma * np.exp(-float(x1 @ x1) / float(nb.x1_ref @ nb.x1_ref))
            s = (nb.F - np.diag(phi) @ nb.A12.T @ nb.P) @ x1 + x2
            xc = state_point(rng, state, j)
            out = fn(y, xc, nb.p, nb.dt)
            lay = LogLayout(m)  # the reference law's vector: the log's fields, then state_next
            logged = {"s": out[lay.s], "sigma": out[lay.sigma], "state_next": out[lay.base :]}
            at = f"law {law} at y = {np.array2string(y, precision=4)}, xc = {np.array2string(xc, precision=4)}"
            want = owner.update_reference(UpdatePoint(x1, x2, s, xc, nb.dt, nb.A11, nb.A12, nb.sw, c))
            unknown = set(want) - set(logged)
            if unknown or not want:
                raise ValueError(f"law {law}: update_reference gave {sorted(want)}, expected keys of {sorted(logged)}")
            keys = [k for k in logged if k in want]
            got = np.concatenate([logged[k][: len(want[k])] for k in keys])
            tally.compare(got, np.concatenate([want[k] for k in keys]), at)
    worst, where, count = tally.worst, tally.where, tally.count
    words = ", ".join(dict.fromkeys(w for law in d.laws for w in REGISTRY[law].update_text))
    ok = worst <= TOL
    detail = (
        f"{count} evaluations of the laws {', '.join(d.laws)} (their s, sigma and controller-state updates: "
        f"{words}) agree with the contract's definitions, worst relative difference {worst:.2g} (need <= {TOL:g})"
        if ok
        else f"differs from the contract's definition by {worst:.3g} relative; {where}"
    )
    return Check("state_updates", "CONTRACT 3, 5.1, [1]", ok, detail, residual=worst, method="samples", kind="design")
