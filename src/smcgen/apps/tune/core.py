"""``tune``: optimise a :class:`Problem`, accept a verified candidate, evaluate it nominally and held out."""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from smcgen.errors import SpecError

from .objective import METRICS, _metric_vector
from .problem import METHODS, Problem
from .search import _cmaes, _ipopt, _Trace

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


def _heldout(pb: Problem, tuned: dict[str, Any]) -> dict[str, Any]:
    """The objective of baseline and tuned values on draws not used for tuning, paired by draw."""
    N = int(pb.draw_settings["samples"])
    if not N:
        return {"baseline": None, "tuned": None, "draws": {"samples": 0, "seed": None, "runs": 0}}
    draws = pb.make_draws(N, N)  # seed N: other draws, and noise seeds N.. after the tuning seeds 0..N-1
    base_rows, tuned_rows = pb.run_many([pb.baseline_overrides, tuned], draws)
    M0 = np.array([_metric_vector(r, pb.t_final[d["scenario"]]) for r, d in zip(base_rows, draws)])
    M1 = np.array([_metric_vector(r, pb.t_final[d["scenario"]]) for r, d in zip(tuned_rows, draws)])
    per0 = [pb.objective(a, a) for a in M0]
    per1 = [pb.objective(b, a) for a, b in zip(M0, M1, strict=True)]
    jb, jt = float(np.mean(per0)), float(np.mean(per1))
    return {
        "baseline": jb,
        "tuned": jt,
        "draws": {"samples": N, "seed": N, "runs": len(draws)},
        # CONTRACT.md 5.9: on how many held-out draws each design does its job
        "settled": {
            "baseline": sum(r.get("verdict") == "settled" for r in base_rows),
            "tuned": sum(r.get("verdict") == "settled" for r in tuned_rows),
        },
        "relative_change": (jt - jb) / jb if jb else None,
        "tuned_better_on": int(sum(b < a for a, b in zip(per0, per1, strict=True))),
        "mean_metrics": {
            "baseline": dict(zip(METRICS, np.nanmean(M0, axis=0).tolist(), strict=True)),
            "tuned": dict(zip(METRICS, np.nanmean(M1, axis=0).tolist(), strict=True)),
        },
    }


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
    from tqdm import tqdm

    pb = problem
    if method not in METHODS:
        raise SpecError(f"--method: expected one of {list(METHODS)}, found {method!r}")
    if method == "gradient" and not pb.objective.smooth:
        raise SpecError("--objective: not differentiable in the gains; use --method derivative-free")
    if max_evaluations is not None and (isinstance(max_evaluations, bool) or max_evaluations < 1):
        raise SpecError(f"--max-evaluations: expected a positive integer, found {max_evaluations!r}")
    t0 = time.perf_counter()
    lo, hi = pb.lower, pb.upper
    span = np.where(hi > lo, hi - lo, 1.0)
    z0 = (pb.start - lo) / span

    def to_theta(z: np.ndarray) -> np.ndarray:
        return np.asarray(lo + np.asarray(z) * span, float)

    trace = _Trace()
    j0 = pb.objective_of(pb.baseline_M)
    solver: dict[str, Any]
    simulated: dict[bytes, float] = {}
    if method == "derivative-free":
        d = len(z0)
        budget = max_evaluations or max(100, 100 * d)
        bar = tqdm(total=budget, unit="eval", desc="tune", disable=not pb.progress, mininterval=0.5)
        try:
            why = _cmaes(
                lambda zs: pb.evaluate([to_theta(z) for z in zs]),
                z0,
                budget,
                seed=seed,
                trace=trace,
                to_theta=to_theta,
                bar=bar,
            )
        finally:
            bar.close()
        evaluations = len(trace.points)
        solver = {"name": "CMA-ES", "stop": why, "seed": seed, "popsize": 4 + int(3 * math.log(d))}
        ranked = trace.ranked()
        simulated = {th.tobytes(): f for th, f in zip(trace.thetas, (p[1] for p in trace.points), strict=True)}
    else:
        ad = pb.ad()
        j_ad = ad.value(pb.start)
        if not math.isclose(j_ad, j0, rel_tol=1e-7, abs_tol=1e-9):
            raise RuntimeError(f"tune: the differentiated horizon gives {j_ad!r} at the baseline, the simulator {j0!r}")
        z, info, hist = _ipopt(ad, z0, lo, hi, max_evaluations or 60)
        for k, (fk, zk) in enumerate(hist):
            trace.add(k, fk, to_theta(zk))
        by_ad = trace.ranked()
        first = [to_theta(z), *by_ad[:1]]
        sims = pb.evaluate(first)
        simulated = {th.tobytes(): f for th, f in zip(first, sims, strict=True)}
        ranked = [first[i] for i in np.argsort(sims, kind="stable")] + by_ad[1:]
        evaluations = info["objective_evaluations"]
        solver = {"name": "IPOPT", **info, "objective_ad_baseline": j_ad}
    theta, checked = _accept(pb, ranked, verify)
    tuned = pb.values(theta)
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
    jt = simulated.get(theta.tobytes())
    if jt is None:
        jt = pb.evaluate([theta])[0]
    base_nom = pb.nominal(pb.baseline_overrides)
    tuned_nom = pb.nominal(tuned)
    heldout = _heldout(pb, tuned)
    sign = _sign_report(pb, tuned) if pb.switching else None
    if checked is not None:
        solver["verify_tries"] = checked.pop("tries")
    return TuneResult(
        problem=pb,
        method=method,
        theta=theta,
        tuned=tuned,
        baseline_objective=j0,
        tuned_objective=jt,
        baseline_metrics=base_nom,
        tuned_metrics=tuned_nom,
        heldout=heldout,
        evaluations=evaluations,
        wall_s=time.perf_counter() - t0,
        history=trace.points,
        solver=solver,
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
    from smcgen.design import derive
    from smcgen.gate import apply_overrides
    from smcgen.spec import parse_spec
    from smcgen.verify import run_checks

    raw = pb.art.manifest.spec
    for s in pb.scenarios:
        raw = apply_overrides(raw, overrides, s)
    checks = run_checks(derive(parse_spec(raw, source="tuned.toml")))
    failed = [c.name for c in checks if not c.passed]
    return {"passed": not failed, "checks": len(checks), "failed": failed}


def _sign_report(pb: Problem, tuned: dict[str, Any]) -> dict[str, Any]:
    """The spec's sgn switching with the baseline and the tuned gains (the gradient method tuned with tanh)."""
    extra = {"switching": pb.spec_switching}
    saved_fixed, saved_M, saved_rows = pb.fixed, pb.baseline_M, pb.baseline_rows
    try:
        pb.fixed = {k: v for k, v in pb.fixed.items() if k not in ("switching", "boundary_layer")} | extra
        base_rows, tuned_rows = pb.run_many([pb.baseline_overrides, tuned], pb.draws)
        M0 = np.array([_metric_vector(r, pb.t_final[d["scenario"]]) for r, d in zip(base_rows, pb.draws)])
        M1 = np.array([_metric_vector(r, pb.t_final[d["scenario"]]) for r, d in zip(tuned_rows, pb.draws)])
        pb.baseline_M = M0
        out = {
            "switching": pb.spec_switching,
            "baseline": {"objective": pb.objective_of(M0, M0), "metrics": pb.nominal(pb.baseline_overrides)},
            "tuned": {"objective": pb.objective_of(M1, M0), "metrics": pb.nominal(tuned)},
            "heldout": _heldout(pb, tuned),
        }
    finally:
        pb.fixed, pb.baseline_M, pb.baseline_rows = saved_fixed, saved_M, saved_rows
    return out
