"""The gradient method's objective: the closed loop as a CasADi graph of theta (automatic differentiation)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import casadi as ca
import numpy as np

from smcgen import VerificationError

from .objective import METRICS, SMOOTH_METRICS
from .variables import INITIAL_STATE_KEYS

if TYPE_CHECKING:
    from .problem import Problem


def lyapunov_P(A11: np.ndarray, A12: np.ndarray, F: Any, Q: np.ndarray) -> Any:
    """P of (3), Acl^T P + P Acl = -Q with Acl = A11 - A12 F, solved in CasADi (F symbolic), symmetrised.

    vec(P) from (I kron Acl^T + Acl^T kron I) vec(P) = -vec(Q) (column-major vec).
    """
    r = A11.shape[0]
    Acl = ca.DM(A11) - ca.mtimes(ca.DM(A12), F)
    eye = ca.DM.eye(r)
    K = ca.kron(eye, Acl.T) + ca.kron(Acl.T, eye)
    P = ca.reshape(ca.solve(K, -ca.vec(ca.DM(Q))), r, r)
    return 0.5 * (P + P.T)


class AdObjective:
    """The tuning objective of a :class:`Problem` as a differentiable CasADi function of theta.

    Per draw: the parameter vector p(theta) (the draw's p from the gate with the variables'
    entries replaced, and P(F) from (3) where F varies), the initial controller state, the
    disturbance grid and noise of the draw; the horizon is the manifest's serialized step
    rolled with ``mapaccum`` (MX), its metrics (:data:`SMOOTH_METRICS`) and the objective
    against the draw's baseline metrics; the mean over the draws.  A P that is not positive
    definite (A11 - A12 F not Hurwitz) makes the objective NaN: an evaluation error for IPOPT.

    At construction the p and xc0 it builds are checked against the gate's at the start and
    at a perturbed theta (P re-solved by the gate's SciPy solver): a mismatch is a bug.
    """

    def __init__(self, problem: Problem, threads: int = 1) -> None:
        self.problem = pb = problem
        art = pb.art
        step = art.manifest.deserialize(art.law_entry(pb.law)["step"])
        nth = self.theta_size = len(pb.lower)
        theta = ca.MX.sym("theta", nth)
        rv0 = art.resolve(pb.law, pb.scenarios[0], {**pb.fixed, **pb.baseline_overrides})
        self.Q = np.asarray(rv0.Q, float)
        pd, xc_terms = self._parameters(theta)
        self._initial_state(theta, xc_terms, len(rv0.xc0))
        self._draws()
        self._check(theta_fn_inputs=pb.start)
        # the graph: theta -> per-draw metrics -> objective
        J, metrics_all = self._graph(theta, step, threads)
        J = ca.if_else(pd, J, np.nan)
        self.theta = theta
        self.J = J
        self.f = ca.Function("tune_J", [theta], [J])
        self.fg = ca.Function("tune_J_grad", [theta], [J, ca.gradient(J, theta)])
        order = [k for idx, _ in metrics_all for k in idx]
        Mcat = ca.horzcat(*[Mg for _, Mg in metrics_all])
        self._order = order
        self.metrics_fn = ca.Function("tune_metrics", [theta], [Mcat])

    def _parameters(self, theta: Any) -> tuple[Any, list[tuple[str, Any, float]]]:
        """p(theta) - p (the entries of the variables, and P(F) from (3) where F varies) as ``p_fn``, the
        entries of p it replaces (``keep`` 0), and whether P > 0; the initial-state variables."""
        pb = self.problem
        man = pb.art.manifest
        layout = {e.name: e for e in man.parameters}
        npar = man.n_params
        keep = np.ones(npar)
        scatter: list[tuple[int, Any]] = []
        xc_terms: list[tuple[str, Any, float]] = []
        i = 0
        F_expr = None
        for v in pb.variables:
            vals = v.flat_ca(theta[i : i + v.size])
            i += v.size
            if v.name == "F":
                F_expr = ca.reshape(vals, v.shape[1], v.shape[0]).T  # row-major entries -> m x r
            if v.name in layout:
                e = layout[v.name]
                for j in range(e.size):
                    keep[e.offset + j] = 0
                    scatter.append((e.offset + j, vals[j]))
            elif v.name in INITIAL_STATE_KEYS:
                xc_terms.append((v.name, vals[0], float(v.baseline)))
        self.P_fn: Any = None
        pd = ca.MX(1)
        if F_expr is not None:
            pd = self._P_entries(theta, F_expr, layout["P"], keep, scatter)
        rows = [s[0] for s in scatter]
        S = ca.DM(ca.Sparsity.triplet(npar, len(rows), rows, list(range(len(rows)))), 1.0)
        delta = ca.mtimes(S, ca.vertcat(*[s[1] for s in scatter])) if scatter else ca.MX.zeros(npar)
        self.p_fn = ca.Function("tune_p", [theta], [delta])
        self.keep = keep
        return pd, xc_terms

    def _P_entries(self, theta: Any, F_expr: Any, e: Any, keep: np.ndarray, scatter: list[tuple[int, Any]]) -> Any:
        """P(F) of (3) into the upper-triangle entries ``e`` of p (``P_fn``); returns P > 0 (leading minors)."""
        pb = self.problem
        r = pb.art.n - pb.art.m
        P = lyapunov_P(pb.A11, pb.A12, F_expr, self.Q)
        self.P_fn = ca.Function("tune_P", [theta], [P])
        iu = np.triu_indices(r)
        for j, (a, b) in enumerate(zip(*iu, strict=True)):
            keep[e.offset + j] = 0
            scatter.append((e.offset + j, P[int(a), int(b)]))
        minors = [ca.det(P[:k, :k]) for k in range(1, r + 1)]
        pd = minors[0] > 0
        for mn in minors[1:]:
            pd = ca.logic_and(pd, mn > 0)
        return pd

    def _initial_state(self, theta: Any, xc_terms: list[tuple[str, Any, float]], nxc: int) -> None:
        """The initial controller state: affine in the initial-state keys (``xc_fn``, checked against the gate)."""
        pb = self.problem
        art = pb.art
        self.xc_slopes: dict[str, np.ndarray] = {}
        for name, _, base in xc_terms:
            xa = art.resolve(pb.law, pb.scenarios[0], {**pb.fixed, **pb.baseline_overrides, name: base}).xc0
            xb = art.resolve(pb.law, pb.scenarios[0], {**pb.fixed, **pb.baseline_overrides, name: 2 * base}).xc0
            self.xc_slopes[name] = (np.asarray(xb) - np.asarray(xa)) / base
        self.xc_fn = ca.Function(
            "tune_xc",
            [theta],
            [sum((ca.DM(self.xc_slopes[nm]) * (val - base) for nm, val, base in xc_terms), ca.MX.zeros(nxc))],
        )

    def _draws(self) -> None:
        """Per draw: p (from the gate, with the draw's x0 and noise seed), xc0, disturbance grid, noise;
        the draws grouped by (N, dt) (``groups``)."""
        from smcgen import band_limited_noise, disturbance_grid
        from smcgen import disturbance_scaling as scaling

        pb = self.problem
        art = pb.art
        n, m = art.n, art.m
        grid = disturbance_grid(art)
        groups: dict[tuple[int, float], list[int]] = {}
        self.data: list[dict[str, Any]] = []
        for k, d in enumerate(pb.draws):
            rv = art.resolve(
                pb.law,
                d["scenario"],
                {**pb.fixed, **pb.baseline_overrides},
                x0=d.get("x0"),
                noise_seed=d.get("noise_seed"),
            )
            sc = rv.scenario
            N, dt = sc.steps, sc.dt
            amp = scaling(d.get("disturbance_amplitude", 1.0), m, "disturbance amplitude")
            freq = scaling(d.get("disturbance_frequency", 1.0), m, "disturbance frequency")
            W3 = grid.grid(art.scenario(sc.name)["function"], N, dt, amp, freq, theta=rv.theta)
            if sc.noise is None:
                NZ = np.zeros((N, n))
            else:
                NZ = band_limited_noise(N, n, dt, sc.noise.power, sc.noise.sample_time, sc.noise.seed)
            self.data.append(
                {
                    "p": np.asarray(rv.p, float),
                    "x0": np.asarray(sc.x0, float),
                    "xc0": np.asarray(rv.xc0),
                    "W": W3,
                    "NZ": NZ,
                }
            )
            groups.setdefault((N, dt), []).append(k)
        self.groups = groups

    def _graph(self, theta: Any, step: Any, threads: int) -> tuple[Any, list[tuple[list[int], Any]]]:
        """The mean over the draws of the objective (MX of theta), and each group's metrics."""
        pb = self.problem
        dims = (pb.art.n, pb.art.m)
        J: Any = 0
        p_delta = self.p_fn(theta)
        xc_delta = self.xc_fn(theta)
        self.metric_fns: dict[tuple[int, float], Any] = {}
        metrics_all = []
        for (N, dt), idx in self.groups.items():
            H = _horizon(step, dims, N, dt, pb.scales)
            self.metric_fns[(N, dt)] = H
            D = len(idx)
            Hmap = H.map(D, "thread", max(1, min(threads, D))) if D > 1 else H
            PB = np.column_stack([self.data[k]["p"] * self.keep for k in idx])
            X0 = np.column_stack([self.data[k]["x0"] for k in idx])
            XC0 = np.column_stack([self.data[k]["xc0"] for k in idx])
            W = np.hstack([self.data[k]["W"].T for k in idx])
            NZ = np.hstack([self.data[k]["NZ"].T for k in idx])
            Mg = Hmap(
                ca.DM(PB) + ca.repmat(p_delta, 1, D),
                ca.DM(X0),
                ca.DM(XC0) + ca.repmat(xc_delta, 1, D),
                ca.DM(W),
                ca.DM(NZ),
            )
            K0 = len(METRICS) - len(SMOOTH_METRICS)
            full = ca.vertcat(Mg[:6, :], ca.MX.zeros(K0, D), Mg[6:, :])  # in the order of METRICS
            M0 = ca.DM(np.nan_to_num(pb.baseline_M[idx].T, nan=0.0))
            obj = pb.objective.function.map(D) if D > 1 else pb.objective.function
            J = J + ca.sum2(obj(full, M0))
            metrics_all.append((idx, Mg))
        return J / len(pb.draws), metrics_all

    def _check(self, theta_fn_inputs: np.ndarray) -> None:
        """p and xc0 built here equal the gate's (P re-solved by SciPy) at theta and at a perturbed theta."""
        pb = self.problem
        for th0 in (
            theta_fn_inputs,
            theta_fn_inputs + 0.05 * (pb.upper - pb.lower) * np.linspace(0.3, 1.0, len(pb.lower)),
        ):
            th = np.clip(th0, pb.lower, pb.upper)
            if not pb.feasible(th):
                continue
            vals = pb.values(th)
            d = pb.draws[0]
            try:
                rv = pb.art.resolve(
                    pb.law, d["scenario"], {**pb.fixed, **vals}, x0=d.get("x0"), noise_seed=d.get("noise_seed")
                )
            except VerificationError:
                continue
            p_ad = self.data[0]["p"] * self.keep + np.asarray(self.p_fn(th)).ravel()
            xc_ad = self.data[0]["xc0"] + np.asarray(self.xc_fn(th)).ravel()
            err = float(np.max(np.abs(p_ad - rv.p) / (1 + np.abs(rv.p))))
            if err > 1e-9 or not np.allclose(xc_ad, rv.xc0, rtol=1e-12, atol=1e-12):
                raise RuntimeError(
                    f"tune: the parameter vector built for the gradient differs from the gate's by {err:.3g} "
                    "(a bug in smcgen.apps.tune)"
                )

    def P(self, theta: np.ndarray) -> np.ndarray:
        """P(F(theta)) solved from (3) in CasADi (only where F varies)."""
        if self.P_fn is None:
            raise ValueError("F is not a tuned variable")
        return np.asarray(self.P_fn(np.asarray(theta, float)))

    def value(self, theta: np.ndarray) -> float:
        return float(self.f(np.asarray(theta, float)))

    def value_and_gradient(self, theta: np.ndarray) -> tuple[float, np.ndarray]:
        J, g = self.fg(np.asarray(theta, float))
        return float(J), np.asarray(g, float).ravel()

    def metrics(self, theta: np.ndarray) -> np.ndarray:
        """The :data:`SMOOTH_METRICS` of every draw at theta (rows: draws, in the problem's order)."""
        Mcat = np.asarray(self.metrics_fn(np.asarray(theta, float))).T
        out = np.empty_like(Mcat)
        out[self._order] = Mcat
        return out


def _horizon(step: Any, dims: tuple[int, int], N: int, dt: float, scales: Sequence[float] | None = None) -> Any:
    """``(p, x0, xc0, W[3m x N], NZ[n x N]) -> SMOOTH_METRICS`` of one run of N samples (MX, mapaccum); dims (n, m)."""
    n, m = dims
    acc = step.mapaccum(f"tune_acc_{N}", N, 2, {"base": 10})
    p = ca.MX.sym("p", step.size1_in(2))
    x0 = ca.MX.sym("x0", n)
    xc0 = ca.MX.sym("xc0", step.size1_in(1))
    W = ca.MX.sym("W", step.size1_in(3), N)
    NZ = ca.MX.sym("NZ", n, N)
    X, _, LOG = acc(x0, xc0, ca.repmat(p, 1, N), W, NZ, ca.repmat(dt, 1, N))
    Xk = ca.horzcat(x0, X[:, : N - 1]) if N > 1 else x0
    U = LOG[:m, :]
    iae = dt * ca.sum1(ca.sum2(ca.fabs(Xk)))
    sc = ca.DM(list(scales) if scales is not None else [1.0] * n)
    iae_scaled = dt * ca.sum1(ca.sum2(ca.fabs(Xk) / ca.repmat(sc, 1, N)))
    ise = dt * ca.sum1(ca.sum2(Xk * Xk))
    energy = dt * ca.sum1(ca.sum2(U * U))
    tv = ca.sum1(ca.sum2(ca.fabs(U[:, 1:] - U[:, : N - 1]))) if N > 1 else ca.MX(0)
    peak = ca.mmax(ca.fabs(U))
    final = ca.norm_2(X[:, N - 1])
    return ca.Function(
        f"tune_horizon_{N}",
        [p, x0, xc0, W, NZ],
        [ca.vertcat(iae, ise, energy, tv, peak, final, iae_scaled)],
        ["p", "x0", "xc0", "W", "NZ"],
        ["metrics"],
    )
