"""The optimisers of ``smcgen tune``: CMA-ES (derivative-free) and IPOPT (gradient)."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from .ad import AdObjective
from .problem import BAND_MARGIN_IPOPT

# --------------------------------------------------------------------------- the optimisers


@dataclass
class _Trace:
    """The optimiser's history: (evaluations so far, objective, best so far) and theta per point."""

    points: list[tuple[int, float, float]] = field(default_factory=list)
    thetas: list[np.ndarray] = field(default_factory=list)
    best: float = math.inf
    best_theta: np.ndarray | None = None

    def add(self, evaluations: int, f: float, theta: np.ndarray) -> None:
        th = np.array(theta, float)
        if f < self.best:
            self.best, self.best_theta = f, th
        self.points.append((evaluations, f, self.best))
        self.thetas.append(th)

    def ranked(self) -> list[np.ndarray]:
        """Distinct thetas with a finite objective, best first."""
        order = sorted((f, i) for i, (_, f, _) in enumerate(self.points) if math.isfinite(f))
        seen: set[bytes] = set()
        out = []
        for _, i in order:
            key = self.thetas[i].tobytes()
            if key not in seen:
                seen.add(key)
                out.append(self.thetas[i])
        return out


def _reflect(z: np.ndarray) -> np.ndarray:
    """Mirror into [0, 1] (a box constraint handling that keeps the distribution's shape)."""
    z = np.mod(z, 2.0)
    return np.where(z > 1, 2 - z, z)


def _cmaes(
    f: Callable[[list[np.ndarray]], list[float]],
    z0: np.ndarray,
    budget: int,
    *,
    sigma0: float = 0.2,
    seed: int = 0,
    popsize: int | None = None,
    trace: _Trace,
    to_theta: Callable[[np.ndarray], np.ndarray],
    bar: Any = None,
) -> str:
    """(mu/mu_w, lambda)-CMA-ES (Hansen's tutorial, 2016) in the unit box; returns why it stopped."""
    d = len(z0)
    rng = np.random.default_rng(seed)
    lam = popsize or 4 + int(3 * math.log(d))
    mu = lam // 2
    w = math.log(mu + 0.5) - np.log(np.arange(1, mu + 1))
    w /= w.sum()
    mueff = 1 / float((w**2).sum())
    cc = (4 + mueff / d) / (d + 4 + 2 * mueff / d)
    cs = (mueff + 2) / (d + mueff + 5)
    c1 = 2 / ((d + 1.3) ** 2 + mueff)
    cmu = min(1 - c1, 2 * (mueff - 2 + 1 / mueff) / ((d + 2) ** 2 + mueff))
    damps = 1 + 2 * max(0.0, math.sqrt((mueff - 1) / (d + 1)) - 1) + cs
    chin = math.sqrt(d) * (1 - 1 / (4 * d) + 1 / (21 * d * d))
    mean, sigma = np.array(z0, float), sigma0
    C, pc, ps = np.eye(d), np.zeros(d), np.zeros(d)
    evals = 0
    f0 = f([mean])[0]
    evals += 1
    trace.add(evals, f0, to_theta(mean))
    if bar is not None:
        bar.update(1)
    gen = 0
    stall = 0
    while evals + lam <= budget:
        gen += 1
        vals, vecs = np.linalg.eigh(C)
        vals = np.maximum(vals, 1e-20)
        Dm = np.sqrt(vals)
        arz = rng.standard_normal((lam, d))
        ary = arz @ (vecs * Dm).T
        X = _reflect(mean + sigma * ary)
        Y = (X - mean) / sigma  # the repaired steps
        fs = f(list(X))
        for x, fx in zip(X, fs, strict=True):
            evals += 1
            trace.add(evals, fx, to_theta(x))
        if bar is not None:
            bar.update(lam)
        order = np.argsort(np.where(np.isfinite(fs), fs, np.inf), kind="stable")
        if not np.isfinite(fs[order[0]]):
            sigma *= 0.5  # every candidate was an evaluation error: look closer to the mean
            continue
        old = mean
        sel = order[:mu]
        yw = w @ Y[sel]
        mean = old + sigma * yw
        Cinvsqrt = (vecs / Dm) @ vecs.T
        ps = (1 - cs) * ps + math.sqrt(cs * (2 - cs) * mueff) * (Cinvsqrt @ yw)
        hsig = float(np.linalg.norm(ps) / math.sqrt(1 - (1 - cs) ** (2 * gen)) / chin < 1.4 + 2 / (d + 1))
        pc = (1 - cc) * pc + hsig * math.sqrt(cc * (2 - cc) * mueff) * yw
        rank_mu = (Y[sel].T * w) @ Y[sel]
        C = (1 - c1 - cmu) * C + c1 * (np.outer(pc, pc) + (1 - hsig) * cc * (2 - cc) * C) + cmu * rank_mu
        C = 0.5 * (C + C.T)
        sigma *= math.exp((cs / damps) * (np.linalg.norm(ps) / chin - 1))
        sigma = min(sigma, 1.0)
        if sigma * float(np.sqrt(vals.max())) < 1e-5:
            return "converged (step size below 1e-5 of the box)"
        recent = [p[2] for p in trace.points[-(20 * lam) :]]
        stall = stall + 1 if recent and recent[0] - recent[-1] <= 1e-9 * abs(recent[-1]) else 0
        if gen > 20 and len(trace.points) > 20 * lam and stall > 20:
            return "converged (no improvement in 20 generations)"
    return f"budget of {budget} evaluations reached"


class _IterationRecorder(ca.Callback):
    """IPOPT's iteration callback: records x and f of every iteration."""

    def __init__(self, nx: int, ng: int) -> None:
        ca.Callback.__init__(self)
        self.nx, self.ng = nx, ng
        self.history: list[tuple[float, np.ndarray]] = []
        self.construct("tune_iterations", {})

    def get_n_in(self) -> int:
        return int(ca.nlpsol_n_out())

    def get_n_out(self) -> int:
        return 1

    def get_name_in(self, i: int) -> str:
        return str(ca.nlpsol_out(i))

    def get_name_out(self, i: int) -> str:
        return "ret"

    def get_sparsity_in(self, i: int) -> Any:
        name = ca.nlpsol_out(i)
        if name == "f":
            return ca.Sparsity.scalar()
        if name in ("x", "lam_x"):
            return ca.Sparsity.dense(self.nx)
        if name in ("g", "lam_g"):
            return ca.Sparsity.dense(self.ng)
        return ca.Sparsity(0, 0)

    def eval(self, arg: Any) -> Any:
        self.history.append((float(arg[1]), np.asarray(arg[0], float).ravel()))
        return [0]


def _ipopt(
    ad: AdObjective, z0: np.ndarray, lo: np.ndarray, hi: np.ndarray, max_iter: int
) -> tuple[np.ndarray, dict[str, Any], list[tuple[float, np.ndarray]]]:
    """IPOPT (L-BFGS Hessian) on z in [0, 1]^d with theta = lo + z (hi - lo); the F-box where it is not exact."""
    pb = ad.problem
    d = len(z0)
    z = ca.MX.sym("z", d)
    theta = ca.DM(lo) + z * ca.DM(hi - lo)
    J = ad.f(theta)
    g, lbg, ubg = [], [], []
    i = 0
    for v in pb.variables:
        if not v.exact_box and v.bounds is not None:
            g.append(v.flat_ca(theta[i : i + v.size]))
            lbg += [v.bounds[0]] * v.size
            ubg += [v.bounds[1]] * v.size
        i += v.size
    if pb.band:
        vals: dict[str, Any] = {}
        i = 0
        for v in pb.variables:
            if v.name in ("mu", "epsilon"):
                vals[v.name] = v.flat_ca(theta[i : i + v.size])
            i += v.size
        mu = vals.get("mu", float(pb.base_values["mu"]))
        eps = vals.get("epsilon", float(pb.base_values["epsilon"]))
        for dt, W in pb.band:  # the quasi-sliding band of smcgen verify, with a margin (see Problem.band_ok)
            g.append(eps - (1 + BAND_MARGIN_IPOPT) * dt * (1 + ca.sqrt(mu + W)) ** 2)
            lbg.append(0.0)
            ubg.append(math.inf)
    gg = ca.vertcat(*g) if g else ca.MX(0, 1)
    rec = _IterationRecorder(d, gg.size1())
    opts: dict[str, Any] = {
        "ipopt.hessian_approximation": "limited-memory",
        "ipopt.max_iter": int(max_iter),
        "ipopt.tol": 1e-6,
        "ipopt.acceptable_tol": 1e-4,
        "ipopt.acceptable_iter": 5,
        "ipopt.print_level": 0,
        "ipopt.sb": "yes",
        "print_time": False,
        "show_eval_warnings": False,  # a NaN candidate is an evaluation error IPOPT handles, not news
        "iteration_callback": rec,
    }
    nlp: dict[str, Any] = {"x": z, "f": J, "g": gg}
    solver = ca.nlpsol("tune_ipopt", "ipopt", nlp, opts)
    res = solver(x0=z0, lbx=np.zeros(d), ubx=np.ones(d), lbg=lbg, ubg=ubg)
    stats = dict(solver.stats())
    info = {
        "return_status": stats.get("return_status"),
        "iterations": int(stats.get("iter_count", 0)),
        "objective_evaluations": int(stats.get("n_call_nlp_f", 0)),
        "gradient_evaluations": int(stats.get("n_call_nlp_grad_f", 0)),
    }
    return np.asarray(res["x"], float).ravel(), info, rec.history


# --------------------------------------------------------------------------- tune
