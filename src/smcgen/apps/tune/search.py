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


@dataclass
class Trace:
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


#: CMA-ES's initial step size, in units of the box
SIGMA0 = 0.2


@dataclass
class Evaluator:
    """The objective of a batch of points of the unit box; each point recorded in the trace (and the bar)."""

    f: Callable[[list[np.ndarray]], list[float]]
    trace: Trace
    to_theta: Callable[[np.ndarray], np.ndarray]
    bar: Any = None
    evals: int = 0

    def __call__(self, zs: list[np.ndarray]) -> list[float]:
        fs = self.f(zs)
        for z, fz in zip(zs, fs, strict=True):
            self.evals += 1
            self.trace.add(self.evals, fz, self.to_theta(z))
        if self.bar is not None:
            self.bar.update(len(zs))
        return fs


@dataclass(frozen=True)
class _Strategy:
    """The strategy parameters of (mu/mu_w, lambda)-CMA-ES in dimension d (Hansen's tutorial, 2016)."""

    d: int
    lam: int
    mu: int
    w: np.ndarray
    mueff: float
    cc: float
    cs: float
    c1: float
    cmu: float
    damps: float
    chin: float

    @classmethod
    def of(cls, d: int, popsize: int | None) -> _Strategy:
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
        return cls(d, lam, mu, w, mueff, cc, cs, c1, cmu, damps, chin)


@dataclass
class _State:
    """CMA-ES's distribution: mean, step size, covariance and evolution paths; generations and stalls."""

    mean: np.ndarray
    sigma: float
    C: np.ndarray
    pc: np.ndarray
    ps: np.ndarray
    gen: int = 0
    stall: int = 0

    def update(self, s: _Strategy, Ysel: np.ndarray, vecs: np.ndarray, Dm: np.ndarray) -> None:
        """Mean, paths, covariance and step size from the selected (repaired) steps ``Ysel``, best first."""
        yw = s.w @ Ysel
        self.mean = self.mean + self.sigma * yw
        Cinvsqrt = (vecs / Dm) @ vecs.T
        self.ps = (1 - s.cs) * self.ps + math.sqrt(s.cs * (2 - s.cs) * s.mueff) * (Cinvsqrt @ yw)
        hsig = float(
            np.linalg.norm(self.ps) / math.sqrt(1 - (1 - s.cs) ** (2 * self.gen)) / s.chin < 1.4 + 2 / (s.d + 1)
        )
        self.pc = (1 - s.cc) * self.pc + hsig * math.sqrt(s.cc * (2 - s.cc) * s.mueff) * yw
        rank_mu = (Ysel.T * s.w) @ Ysel
        C = self.C
        C = (
            (1 - s.c1 - s.cmu) * C
            + s.c1 * (np.outer(self.pc, self.pc) + (1 - hsig) * s.cc * (2 - s.cc) * C)
            + s.cmu * rank_mu
        )
        self.C = 0.5 * (C + C.T)
        self.sigma *= math.exp((s.cs / s.damps) * (np.linalg.norm(self.ps) / s.chin - 1))
        self.sigma = min(self.sigma, 1.0)


def _generation(ev: Evaluator, st: _State, s: _Strategy, rng: np.random.Generator) -> str | None:
    """One generation: sample, evaluate, update; why it stops (None: go on)."""
    st.gen += 1
    vals, vecs = np.linalg.eigh(st.C)
    vals = np.maximum(vals, 1e-20)
    Dm = np.sqrt(vals)
    arz = rng.standard_normal((s.lam, s.d))
    ary = arz @ (vecs * Dm).T
    X = _reflect(st.mean + st.sigma * ary)
    Y = (X - st.mean) / st.sigma  # the repaired steps
    fs = ev(list(X))
    order = np.argsort(np.where(np.isfinite(fs), fs, np.inf), kind="stable")
    if not np.isfinite(fs[order[0]]):
        st.sigma *= 0.5  # every candidate was an evaluation error: look closer to the mean
        return None
    st.update(s, Y[order[: s.mu]], vecs, Dm)
    if st.sigma * float(np.sqrt(vals.max())) < 1e-5:
        return "converged (step size below 1e-5 of the box)"
    points = ev.trace.points
    recent = [p[2] for p in points[-(20 * s.lam) :]]
    st.stall = st.stall + 1 if recent and recent[0] - recent[-1] <= 1e-9 * abs(recent[-1]) else 0
    if st.gen > 20 and len(points) > 20 * s.lam and st.stall > 20:
        return "converged (no improvement in 20 generations)"
    return None


def cmaes(ev: Evaluator, z0: np.ndarray, budget: int, *, seed: int = 0, popsize: int | None = None) -> str:
    """(mu/mu_w, lambda)-CMA-ES (Hansen's tutorial, 2016) in the unit box; returns why it stopped."""
    d = len(z0)
    rng = np.random.default_rng(seed)
    s = _Strategy.of(d, popsize)
    st = _State(np.array(z0, float), SIGMA0, np.eye(d), np.zeros(d), np.zeros(d))
    ev([st.mean])
    while ev.evals + s.lam <= budget:
        why = _generation(ev, st, s, rng)
        if why is not None:
            return why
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


def ipopt(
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
