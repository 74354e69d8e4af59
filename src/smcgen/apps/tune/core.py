"""``tune``: optimise a :class:`Problem`, accept a verified candidate, evaluate it nominally and held out."""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from smcgen import SpecError

from .ad import AdObjective
from .heldout import heldout, sign_report
from .problem import METHODS, Problem
from .search import Evaluator, Trace, cmaes, ipopt

log = logging.getLogger(__package__)


@dataclass
class TuneResult:
    """What :func:`tune` found; :meth:`as_json` is tune.json (CONTRACT.md 5.6)."""

    problem: Problem = field(repr=False)
    method: str
    theta: np.ndarray
    tuned: dict[str, Any]
    baseline_objective: float
    tuned_objective: float
    baseline_metrics: dict[str, dict[str, Any]]
    tuned_metrics: dict[str, dict[str, Any]]
    heldout: dict[str, Any]
    evaluations: int
    wall_s: float
    history: list[tuple[int, float, float]]
    solver: dict[str, Any]
    sign: dict[str, Any] | None = None
    verify: dict[str, Any] | None = None

    @property
    def overrides(self) -> dict[str, Any]:
        """Everything tuned.toml changes in the spec: the tuned values, the switching, fixed numbers."""
        return {**self.problem.fixed, **self.tuned}

    def as_json(self) -> dict[str, Any]:
        pb = self.problem
        variables = []
        for v, th in pb.split(self.theta):
            variables.append({**v.describe(), "baseline": v.baseline, "tuned": v.value(th), "at_bound": v.at_bound(th)})
        out: dict[str, Any] = {
            "variables": variables,
            "method": self.method,
            "objective": pb.objective.text,
            "draws": {**pb.draw_settings, "runs": len(pb.draws)},
            "baseline": {"objective": self.baseline_objective, "metrics": self.baseline_metrics},
            "tuned": {"objective": self.tuned_objective, "metrics": self.tuned_metrics},
            "heldout": self.heldout,
            "evaluations": self.evaluations,
            "wall_s": self.wall_s,
            "law": pb.law,
            "switching": {
                "spec": pb.spec_switching,
                "tuned": pb.switching.get("switching", pb.spec_switching),
                "boundary_layer": pb.switching.get("boundary_layer"),
            },
            "fixed": {k: v for k, v in pb.fixed.items()},
            "simulations": pb.simulations,
            "solver": self.solver,
            "history": [list(p) for p in self.history],
        }
        if self.sign is not None:
            out["sign"] = self.sign
        if self.verify is not None:
            out["verify"] = self.verify
        return out


@dataclass
class _Box:
    """The unit box of the optimisers: theta = lo + z span (span 1 where a coordinate's box is a point)."""

    lo: np.ndarray
    hi: np.ndarray
    span: np.ndarray

    def to_theta(self, z: np.ndarray) -> np.ndarray:
        return np.asarray(self.lo + np.asarray(z) * self.span, float)


@dataclass
class _Search:
    """What an optimiser left: its trace, the candidates best first, the simulated objectives, its report."""

    trace: Trace
    ranked: list[np.ndarray]
    simulated: dict[bytes, float]
    evaluations: int
    solver: dict[str, Any]


def _check_tune(pb: Problem, method: str, max_evaluations: int | None) -> None:
    if method not in METHODS:
        raise SpecError(f"--method: expected one of {list(METHODS)}, found {method!r}")
    if method == "gradient" and not pb.objective.smooth:
        raise SpecError("--objective: not differentiable in the gains; use --method derivative-free")
    if max_evaluations is not None and (isinstance(max_evaluations, bool) or max_evaluations < 1):
        raise SpecError(f"--max-evaluations: expected a positive integer, found {max_evaluations!r}")


def _derivative_free(pb: Problem, box: _Box, z0: np.ndarray, max_evaluations: int | None, seed: int) -> _Search:
    """CMA-ES in the unit box, each generation simulated in one batch."""
    from tqdm import tqdm

    trace = Trace()
    d = len(z0)
    budget = max_evaluations or max(100, 100 * d)
    bar = tqdm(total=budget, unit="eval", desc="tune", disable=not pb.progress, mininterval=0.5)
    try:
        why = cmaes(
            Evaluator(lambda zs: pb.evaluate([box.to_theta(z) for z in zs]), trace, box.to_theta, bar),
            z0,
            budget,
            seed=seed,
        )
    finally:
        bar.close()
    solver = {"name": "CMA-ES", "stop": why, "seed": seed, "popsize": 4 + int(3 * math.log(d))}
    simulated = {th.tobytes(): f for th, f in zip(trace.thetas, (p[1] for p in trace.points), strict=True)}
    return _Search(trace, trace.ranked(), simulated, len(trace.points), solver)


def _gradient(pb: Problem, box: _Box, z0: np.ndarray, max_evaluations: int | None, j0: float) -> _Search:
    """IPOPT on the differentiated horizon; its result and best iterate simulated, best first."""
    trace = Trace()
    ad = AdObjective(pb, threads=pb.workers)
    j_ad = ad.value(pb.start)
    if not math.isclose(j_ad, j0, rel_tol=1e-7, abs_tol=1e-9):
        raise RuntimeError(f"tune: the differentiated horizon gives {j_ad!r} at the baseline, the simulator {j0!r}")
    z, info, hist = ipopt(ad, z0, box.lo, box.hi, max_evaluations or 60)
    for k, (fk, zk) in enumerate(hist):
        trace.add(k, fk, box.to_theta(zk))
    by_ad = trace.ranked()
    first = [box.to_theta(z), *by_ad[:1]]
    sims = pb.evaluate(first)
    simulated = {th.tobytes(): f for th, f in zip(first, sims, strict=True)}
    ranked = [first[i] for i in np.argsort(sims, kind="stable")] + by_ad[1:]
    solver = {"name": "IPOPT", **info, "objective_ad_baseline": j_ad}
    return _Search(trace, ranked, simulated, info["objective_evaluations"], solver)


def _warn_at_bounds(pb: Problem, theta: np.ndarray) -> None:
    for v, th in pb.split(theta):
        sides = [b for b in v.at_bound(th) if b]
        if sides:
            log.warning(
                "%s: tuned to the %s bound of its box (%s); the optimum may lie beyond: widen --vary %s=LO:HI",
                v.name,
                "/".join(sorted(set(sides))),
                v.describe()["parametrisation"],
                v.name,
            )


def tune(
    problem: Problem,
    *,
    method: str = "derivative-free",
    max_evaluations: int | None = None,
    seed: int = 0,
    verify: bool = True,
) -> TuneResult:
    """Optimise the problem's objective; simulate baseline and tuned values nominally and on held-out draws.

    ``max_evaluations``: the derivative-free method's budget of objective evaluations (default
    100 per tuned coordinate, at least 100), or IPOPT's iteration limit (default 60).  With
    ``verify`` the tuned spec is run through every check of ``smcgen verify`` (SymPy); where one
    fails, the next best evaluated candidate is taken (at most :data:`VERIFY_TRIES` are tried) and
    tune.json says so.
    """
    pb = problem
    _check_tune(pb, method, max_evaluations)
    t0 = time.perf_counter()
    lo, hi = pb.lower, pb.upper
    box = _Box(lo, hi, np.where(hi > lo, hi - lo, 1.0))
    z0 = (pb.start - lo) / box.span
    j0 = pb.objective_of(pb.baseline_M)
    if method == "derivative-free":
        found = _derivative_free(pb, box, z0, max_evaluations, seed)
    else:
        found = _gradient(pb, box, z0, max_evaluations, j0)
    theta, checked = _accept(pb, found.ranked, verify)
    tuned = pb.values(theta)
    _warn_at_bounds(pb, theta)
    jt = found.simulated.get(theta.tobytes())
    if jt is None:
        jt = pb.evaluate([theta])[0]
    base_nom = pb.nominal(pb.baseline_overrides)
    tuned_nom = pb.nominal(tuned)
    held = heldout(pb, tuned)
    sign = sign_report(pb, tuned) if pb.switching else None
    if checked is not None:
        found.solver["verify_tries"] = checked.pop("tries")
    return TuneResult(
        problem=pb,
        method=method,
        theta=theta,
        tuned=tuned,
        baseline_objective=j0,
        tuned_objective=jt,
        baseline_metrics=base_nom,
        tuned_metrics=tuned_nom,
        heldout=held,
        evaluations=found.evaluations,
        wall_s=time.perf_counter() - t0,
        history=found.trace.points,
        solver=found.solver,
        sign=sign,
        verify=checked,
    )


#: candidates tried, best first, until one passes every check of ``smcgen verify``
VERIFY_TRIES = 5


def _accept(pb: Problem, ranked: list[np.ndarray], verify: bool) -> tuple[np.ndarray, dict[str, Any] | None]:
    """The best candidate (feasible) whose tuned spec passes ``smcgen verify`` (when ``verify``)."""
    good = []
    for th in ranked:
        if pb.feasible(th):
            good.append(th)
            if len(good) >= VERIFY_TRIES:
                break
    good = good or [pb.start]
    if not verify:
        return good[0], None
    first: dict[str, Any] | None = None
    for i, th in enumerate(good):
        res = verify_overrides(pb, {**pb.fixed, **pb.values(th)})
        res["tries"] = i + 1
        if res["passed"]:
            return th, res
        if first is None:
            first = res
        log.warning(
            "the tuned values fail %s of smcgen verify; trying the next best candidate", ", ".join(res["failed"])
        )
    assert first is not None
    first["tries"] = len(good)
    return good[0], first


def verify_overrides(pb: Problem, overrides: dict[str, Any]) -> dict[str, Any]:
    """Every check of ``smcgen verify`` on the spec with ``overrides`` (as tuned.toml has them)."""
    from smcgen import apply_overrides, derive, parse_spec, run_checks

    raw = pb.art.manifest.spec
    for s in pb.scenarios:
        raw = apply_overrides(raw, overrides, s)
    checks = run_checks(derive(parse_spec(raw, source="tuned.toml")))
    failed = [c.name for c in checks if not c.passed]
    return {"passed": not failed, "checks": len(checks), "failed": failed}
