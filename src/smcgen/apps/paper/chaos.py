"""Open-loop case check: is the plant chaotic from the scenario's initial state?

The paper calls the plasma torch plant (34) chaotic; with the parameters the
spec chooses (the paper never gives c) that is a claim to measure, not to trust.

* **Largest Lyapunov exponent and the full spectrum** by Benettin's method: the
  state and the n x n tangent matrix Y (Y' = J(x, t) Y, with J the *symbolic*
  Jacobian of the spec's ODEs, u = 0) advance together by classic RK4; every
  ``renorm_steps`` steps Y is re-orthonormalised by Gram-Schmidt and log |r_ii|
  accumulated.  The whole horizon is one CasADi ``mapaccum`` call (SX, built
  once), so a 500-time-unit run takes a fraction of a second.
* **Escape**: the first sample with |x| >= ``escape_radius`` (RK4 at dt and at
  dt/2), against an independent integration (``scipy.integrate.solve_ivp``,
  DOP853 with a terminal event) at two tolerances.  Exponents are averaged only
  over the horizon where the orbit stays in |x| <= ``box_radius``.
* **Trace check**: the divergence tr J, integrated along the orbit as an extra
  RK4 state, time-averaged, against the sum of all n exponents (Liouville:
  log det Y(T) = int_0^T tr J dt for any T, so they agree up to the RK4 error).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np
import sympy as sp

from smcgen import Spec, to_casadi

__all__ = ["OpenLoopResult", "lyapunov_spectrum", "open_loop", "open_loop_rhs"]


@dataclass(frozen=True)
class OpenLoopResult:
    """Exponents, escape and divergence of the open-loop orbit from ``x0``."""

    name: str
    forced: bool
    disturbance: str
    parameters: dict[str, float]
    x0: tuple[float, ...]
    t_final: float
    dt: float
    renorm: float
    escape_radius: float
    box_radius: float
    escape_times: dict[str, float | None]  # integrator -> first t with |x| >= escape_radius (None: bounded)
    horizon: float  # exponents are averaged over [0, horizon]
    times: np.ndarray  # renormalisation times in (0, horizon]
    running: np.ndarray  # (len(times), n): running exponents (1/t) sum log |r_ii|
    divergence_mean: float  # (1/horizon) int_0^horizon tr J dt
    state_max: float  # max |x| over [0, horizon]
    wall_s: float

    @property
    def escape_time(self) -> float | None:
        """The earliest escape over the integrators, or None if every one stays bounded."""
        ts = [t for t in self.escape_times.values() if t is not None]
        return min(ts) if ts else None

    def escape_summary(self) -> str:
        """The escape times of the four integrations, and whether they agree."""
        ts = [t for t in self.escape_times.values() if t is not None]
        each = ", ".join(f"{k}: {'bounded' if t is None else f'{t:.4g}'}" for k, t in self.escape_times.items())
        if not ts:
            return f"bounded up to t = {self.t_final:g} in every integration ({each})"
        if len(ts) < len(self.escape_times):
            return f"escapes in some integrations and not in others ({each})"
        lo, hi = min(ts), max(ts)
        if hi - lo <= 0.05 * lo:
            return f"escapes at t = {lo:.4g} to {hi:.4g} in every integration ({each})"
        keys = list(self.escape_times)
        fine = [keys[1], keys[-1]]  # RK4 at dt/2 and DOP853 at the tightest rtol
        a, b = (self.escape_times[k] for k in fine)
        agree = (
            f"the two most accurate ({fine[0]}: {a:.4g}, {fine[1]}: {b:.4g}) agree within "
            f"{100 * abs(a - b) / min(a, b):.2g} %"
            if a is not None and b is not None
            else ""
        )
        return (
            f"escapes in every integration, at times from {lo:.4g} to {hi:.4g}: the escape time of this "
            f"transient is ill-conditioned; {agree} ({each})"
        )

    @property
    def exponents(self) -> np.ndarray:
        last: np.ndarray = self.running[-1]
        return last

    @property
    def largest(self) -> float:
        return float(self.exponents.max())

    @property
    def exponent_sum(self) -> float:
        return float(self.exponents.sum())

    @property
    def trace_gap(self) -> float:
        """|sum of exponents - time-averaged tr J|."""
        return abs(self.exponent_sum - self.divergence_mean)

    def convergence(self, fractions: tuple[float, ...] = (0.25, 0.5, 0.75, 1.0)) -> list[tuple[float, float]]:
        """(t, running largest exponent) at fractions of the horizon."""
        out = []
        for f in fractions:
            i = max(0, min(len(self.times) - 1, round(f * len(self.times)) - 1))
            out.append((float(self.times[i]), float(self.running[i].max())))
        return out

    def spread(self) -> float:
        """max - min of the running largest exponent over the second half of the horizon."""
        half = self.running[len(self.running) // 2 :].max(axis=1)
        return float(half.max() - half.min())

    def verdict(self) -> str:
        lam, spr = self.largest, self.spread()
        second = self.running[len(self.running) // 2 :].max(axis=1)
        positive = bool(second.min() > 0) and spr < lam  # the band of the running estimate stays above 0
        if self.escape_time is not None:
            kind = "transient chaos" if positive else "transient"
            return (
                f"{kind}: the finite-time largest exponent over the bounded part [0, {self.horizon:.4g}] "
                f"is {lam:.3g} (spread {spr:.2g} over its second half), then the orbit escapes to infinity "
                f"(|x| >= {self.escape_radius:g}); not a bounded chaotic attractor from x0"
            )
        if positive:
            return (
                f"chaotic: bounded over [0, {self.t_final:g}] (max |x| = {self.state_max:.3g}), largest exponent "
                f"{lam:.3g} > 0 with spread {spr:.2g} over the second half"
            )
        return (
            f"not shown chaotic: bounded, largest exponent {lam:.3g} with spread {spr:.2g} over the second half "
            "(no clear positive exponent)"
        )


def open_loop_rhs(
    spec: Spec, *, forced: bool, scenario: str | None = None, parameters: dict[str, float] | None = None
) -> tuple[sp.Matrix, sp.Matrix, tuple[sp.Symbol, ...]]:
    """The open-loop ODEs (u = 0; w from the scenario if ``forced``, else 0) and their symbolic Jacobian."""
    plant = spec.plant
    vals = dict(plant.parameter_values)
    for k, v in (parameters or {}).items():
        if k not in plant.parameters:
            raise KeyError(f"open_loop: unknown plant parameter {k!r}; the plant has {list(plant.parameters)}")
        vals[sp.Symbol(k, real=True)] = sp.Rational(repr(float(v)))
    sc = spec.scenario(scenario)
    wexpr = list(sc.disturbance) if forced else [sp.Integer(0)] * plant.m
    sub = dict(vals)
    sub.update({u: 0 for u in plant.u})
    sub.update(dict(zip(plant.w, wexpr, strict=True)))
    rhs = sp.Matrix(plant.dynamics).xreplace(sub).xreplace(vals)
    J = rhs.jacobian(sp.Matrix(plant.x))
    return rhs, J, plant.x


def _gram_schmidt(Y: ca.SX, n: int) -> tuple[ca.SX, ca.SX]:
    """Modified Gram-Schmidt on the columns of Y: (Q, log |diag R|)."""
    cols = [Y[:, j] for j in range(n)]
    logs = []
    for j in range(n):
        v = cols[j]
        for i in range(j):
            v = v - ca.dot(cols[i], v) * cols[i]
        r = ca.norm_2(v)
        logs.append(ca.log(r))
        cols[j] = v / r
    return ca.horzcat(*cols), ca.vertcat(*logs)


def _functions(
    rhs: sp.Matrix, J: sp.Matrix, xs: tuple[sp.Symbol, ...], dt: float, K: int
) -> tuple[ca.Function, ca.Function]:
    n = len(xs)
    X = ca.SX.sym("x", n)
    T = ca.SX.sym("t")
    memo = {s: X[i] for i, s in enumerate(xs)}
    memo[sp.Symbol("t", real=True)] = T
    f_sx = ca.vertcat(*[to_casadi(e, memo) for e in rhs])
    J_sx = ca.vertcat(*[ca.horzcat(*[to_casadi(J[i, j], memo) for j in range(n)]) for i in range(n)])
    f = ca.Function("f", [X, T], [f_sx])
    Jf = ca.Function("J", [X, T], [J_sx, ca.trace(J_sx)])

    # state-only RK4 step, mapped over the whole horizon: outputs |x_k+1|
    S = ca.SX.sym("s", n + 1)  # x, t
    x, t = S[:n], S[n]
    k1 = f(x, t)
    k2 = f(x + dt / 2 * k1, t + dt / 2)
    k3 = f(x + dt / 2 * k2, t + dt / 2)
    k4 = f(x + dt * k3, t + dt)
    xn = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    state_step = ca.Function("state_step", [S], [ca.vertcat(xn, t + dt), ca.norm_2(xn)])

    # Benettin block: K RK4 steps of (x, Y, int tr J), then Gram-Schmidt
    Z = ca.SX.sym("z", n + n * n + 2)  # x, vec(Y), c = int tr J, t
    x, Y, c, t = Z[:n], ca.reshape(Z[n : n + n * n], n, n), Z[n + n * n], Z[n + n * n + 1]

    def aug(x: ca.SX, Y: ca.SX, t: ca.SX) -> tuple[ca.SX, ca.SX, ca.SX]:
        Jx, tr = Jf(x, t)
        return f(x, t), ca.mtimes(Jx, Y), tr

    xmax = ca.SX(0)
    for _ in range(K):
        a1 = aug(x, Y, t)
        a2 = aug(x + dt / 2 * a1[0], Y + dt / 2 * a1[1], t + dt / 2)
        a3 = aug(x + dt / 2 * a2[0], Y + dt / 2 * a2[1], t + dt / 2)
        a4 = aug(x + dt * a3[0], Y + dt * a3[1], t + dt)
        x = x + dt / 6 * (a1[0] + 2 * a2[0] + 2 * a3[0] + a4[0])
        Y = Y + dt / 6 * (a1[1] + 2 * a2[1] + 2 * a3[1] + a4[1])
        c = c + dt / 6 * (a1[2] + 2 * a2[2] + 2 * a3[2] + a4[2])
        t = t + dt
        xmax = ca.fmax(xmax, ca.norm_2(x))
    Qm, logs = _gram_schmidt(Y, n)
    block = ca.Function("block", [Z], [ca.vertcat(x, ca.reshape(Qm, n * n, 1), c, t), logs, xmax])
    return state_step, block


def _first_escape(norms: np.ndarray, radius: float, dt: float) -> float | None:
    bad = ~(norms < radius)  # NaN counts as escaped
    return float((int(np.argmax(bad)) + 1) * dt) if bad.any() else None


def _reference_escape(  # noqa: PLR0913  the system, its start and horizon, the reference run's radius, rtol
    rhs: sp.Matrix, xs: tuple[sp.Symbol, ...], x0: np.ndarray, t_final: float, *, radius: float, rtol: float
) -> float | None:
    from scipy.integrate import solve_ivp

    t = sp.Symbol("t", real=True)
    fn = sp.lambdify((t, xs), list(rhs), "numpy")

    def event(_t: float, y: np.ndarray) -> float:
        return float(np.linalg.norm(y) - radius)

    event.terminal = True  # type: ignore[attr-defined]
    sol = solve_ivp(fn, (0.0, t_final), x0, method="DOP853", rtol=rtol, atol=rtol * 1e-2, events=event)
    hits = sol.t_events[0] if sol.t_events is not None else np.empty(0)  # None only without events
    return float(hits[0]) if hits.size else None


def lyapunov_spectrum(  # noqa: PLR0913  public API: the system, its start, Benettin's options as keywords
    rhs: sp.Matrix,
    xs: Sequence[sp.Symbol],
    x0: Sequence[float],
    *,
    name: str = "",
    t_final: float = 500.0,
    dt: float = 0.005,
    renorm_steps: int = 20,
    escape_radius: float = 1e3,
    box_radius: float = 100.0,
    reference_rtols: tuple[float, ...] = (1e-8, 1e-12),
    forced: bool = False,
    disturbance: str = "0",
    parameters: dict[str, float] | None = None,
) -> OpenLoopResult:
    """Benettin's method for x' = rhs(x, t) (SymPy, in ``xs`` and ``t``) from ``x0``.

    The Jacobian is ``rhs.jacobian(xs)`` (symbolic).  See the module docstring.
    """
    t0 = time.perf_counter()
    xs = tuple(xs)
    J = sp.Matrix(rhs).jacobian(sp.Matrix(xs))
    n = len(xs)
    x_init = np.array(x0, float)
    N = round(t_final / dt)
    K = renorm_steps
    state_step, block = _functions(rhs, J, xs, dt, K)
    half_step, _ = _functions(rhs, J, xs, dt / 2, K)

    def norms(step: ca.Function, steps: int) -> np.ndarray:
        out = step.mapaccum("run", steps)(np.append(x_init, 0.0))
        return np.asarray(out[1], float).ravel()

    nrm = norms(state_step, N)
    nrm_half = norms(half_step, 2 * N)
    escapes = {
        f"RK4 dt={dt:g}": _first_escape(nrm, escape_radius, dt),
        f"RK4 dt={dt / 2:g}": _first_escape(nrm_half, escape_radius, dt / 2),
    }
    for r in reference_rtols:
        escapes[f"DOP853 rtol={r:g}"] = _reference_escape(rhs, xs, x_init, t_final, radius=escape_radius, rtol=r)
    # the bounded horizon: before the orbit (at dt and dt/2) first leaves |x| <= box_radius
    boxes = [
        t for t in (_first_escape(nrm, box_radius, dt), _first_escape(nrm_half, box_radius, dt / 2)) if t is not None
    ]
    n_blocks = N // K
    if boxes:
        n_blocks = max(1, int(min(boxes) / (K * dt)) - 1)  # the last renormalisation inside the box
    z0 = np.concatenate([x_init, np.eye(n).ravel(order="F"), [0.0, 0.0]])
    zs, logs, xmax = block.mapaccum("benettin", n_blocks)(z0)
    logs = np.asarray(logs, float).T  # (n_blocks, n)
    zs = np.asarray(zs, float)
    times = (np.arange(n_blocks) + 1) * K * dt
    running = np.cumsum(logs, axis=0) / times[:, None]
    horizon = float(times[-1])
    div = float(zs[n + n * n, -1]) / horizon
    return OpenLoopResult(
        name=name,
        forced=forced,
        disturbance=disturbance,
        parameters=dict(parameters or {}),
        x0=tuple(float(v) for v in x_init),
        t_final=t_final,
        dt=dt,
        renorm=K * dt,
        escape_radius=escape_radius,
        box_radius=box_radius,
        escape_times=escapes,
        horizon=horizon,
        times=times,
        running=running,
        divergence_mean=div,
        state_max=float(np.asarray(xmax, float).max()),
        wall_s=time.perf_counter() - t0,
    )


def open_loop(
    spec: Spec,
    *,
    scenario: str | None = None,
    forced: bool = False,
    parameters: dict[str, float] | None = None,
    **options: Any,
) -> OpenLoopResult:
    """Lyapunov spectrum, escape time and divergence of the open-loop plant (u = 0) from the scenario's x0.

    Parameters
    ----------
    forced
        Use the scenario's disturbance w(t) (True) or w = 0.
    parameters
        Plant parameter values to use instead of the spec's (e.g. ``{"c": 0}``).
    options
        Passed to :func:`lyapunov_spectrum` (t_final, dt, renorm_steps, escape_radius, box_radius, ...).
    """
    sc = spec.scenario(scenario)
    rhs, _, xs = open_loop_rhs(spec, forced=forced, scenario=scenario, parameters=parameters)
    params = {k: float(v) for k, v in spec.plant.parameters.items()} | {
        k: float(v) for k, v in (parameters or {}).items()
    }
    return lyapunov_spectrum(
        rhs,
        xs,
        sc.x0,
        name=spec.name,
        forced=forced,
        parameters=params,
        disturbance=", ".join(sc.disturbance_text) if forced else "0",
        **options,
    )
