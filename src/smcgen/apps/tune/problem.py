"""The tuning problem of ``smcgen tune``: variables, objective, draws and their baseline runs."""

from __future__ import annotations

import functools
import logging
import math
import os
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np

from smcgen import Artifacts, SimulationError, SpecError, VerificationError, get_law
from smcgen.apps.sweep import local_executor, max_workers, sweep

from .draws import checked_true_plant, make_draws
from .objective import (
    SMOOTH_METRICS,
    Objective,
    metric_vector,
    nominal_summary,
    parse_objective,
    run_metrics,
    settle_rule,
)
from .variables import (
    DOMAINS,
    INITIAL_STATE_KEYS,
    P_EXACT_TOLERANCE,
    SURFACE_KEYS,
    F_variable,
    Variable,
    log_variable,
    p_exact_error,
    parse_vary,
)

log = logging.getLogger(__package__)

METHODS = ("derivative-free", "gradient")
#: boundary layer of tanh where the spec uses sgn (gradient method): this fraction of the spec's epsilon
BOUNDARY_LAYER_FRACTION = 0.5
#: relative margin of the quasi-sliding-band condition (candidates; IPOPT's constraint uses BAND_MARGIN_IPOPT)
BAND_MARGIN = 1e-3
BAND_MARGIN_IPOPT = 0.05


def _checked_options(
    vary: dict[str, tuple[float, float] | None] | Sequence[str] | str, method: str, samples: int, workers: int | None
) -> dict[str, tuple[float, float] | None]:
    """The method, samples and workers checked (in this order), and ``vary`` parsed."""
    if method not in METHODS:
        raise SpecError(f"--method: expected one of {list(METHODS)}, found {method!r}")
    if isinstance(samples, bool) or not isinstance(samples, int) or samples < 0:
        raise SpecError(f"--samples: expected a positive integer, found {samples!r}")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise SpecError(f"--workers: expected a positive integer, found {workers!r}")
    return vary if isinstance(vary, dict) else parse_vary(vary)


def _checked_objective(objective: str | None, method: str) -> Objective:
    """The objective parsed; the gradient method takes only objectives with a useful derivative."""
    obj = parse_objective(objective)
    if method == "gradient" and not obj.smooth:
        bad = [u for u in obj.used if u not in SMOOTH_METRICS]
        raise SpecError(
            f"--objective: {', '.join(bad)} is piecewise constant in the gains (no useful derivative); "
            "use --method derivative-free, or an objective of " + ", ".join(SMOOTH_METRICS)
        )
    return obj


class Problem:
    """A tuning problem: the variables, the objective, the draws and their baseline runs.

    Built by :meth:`build` (every input checked first: :class:`SpecError` before anything runs).
    ``theta`` is the vector of all variables' reparametrised coordinates, in ``variables`` order.
    Use as a context manager (or call :meth:`close`) to shut its process pool down.
    """

    def __init__(self) -> None:
        self.art: Artifacts
        self.law: str
        self.scenarios: list[str]
        self.variables: list[Variable]
        self.objective: Objective
        self.fixed: dict[str, Any]
        self.spec_switching: str
        self.switching: dict[str, Any]
        self.draw_settings: dict[str, Any]
        self.draws: list[dict[str, Any]]
        self.t_final: dict[str, float]
        self.scales: tuple[float, ...] | None = None  # each state's scale in iae (issue 22; Problem._scales)
        self.worst_case = False  # the objective of the worst draw instead of the mean (robust tuning)
        self.baseline_overrides: dict[str, Any]
        self.baseline_rows: list[dict[str, Any]]
        self.baseline_M: np.ndarray
        self.A11: np.ndarray
        self.A12: np.ndarray
        self.Q: np.ndarray
        self.base_values: dict[str, Any]
        self.band: list[tuple[float, float]]
        self.workers: int
        self.progress = False
        self._executor: Any = None
        self._own_executor = False
        self.simulations = 0

    # ------------------------------------------------------------------ construction
    @classmethod
    def build(  # noqa: PLR0913  one keyword argument per option of `smcgen tune` (docs/tune.md)
        cls,
        art: Artifacts,
        vary: dict[str, tuple[float, float] | None] | Sequence[str] | str,
        *,
        objective: str | None = None,
        scenarios: Sequence[str] | None = None,
        law: str | None = None,
        samples: int = 0,
        x0_spread: float = 0.0,
        amplitude: tuple[float, float] | None = None,
        frequency: tuple[float, float] | None = None,
        noise_seeds: bool = False,
        true_plant: dict[str, tuple[float, float]] | None = None,
        worst_case: bool = False,
        method: str = "derivative-free",
        overrides: dict[str, Any] | None = None,
        workers: int | None = None,
        executor: Any = None,
        progress: bool = False,
    ) -> Problem:
        """Check every input, draw the Monte Carlo runs and simulate the baseline on each.

        ``overrides`` are fixed numbers of every run (e.g. ``{"scenario.t_final": 2.0}``), written
        into tuned.toml too.  ``workers`` (default: all cores; 1: this process) or ``executor``
        (any ``concurrent.futures.Executor``, or a Dask client) run the simulations.
        """
        self = cls()
        self.art = art
        self.progress = progress
        vary_d = _checked_options(vary, method, samples, workers)
        # issue 22: robust tuning over true-plant draws (CONTRACT.md 5.8), the mean or the worst draw
        true_plant = checked_true_plant(true_plant, samples, method)
        self.worst_case = bool(worst_case)
        self.objective = _checked_objective(objective, method)
        self._set_scenarios(law, scenarios, overrides, vary_d)
        rv0 = self._set_switching(method)
        self._set_design(vary_d, rv0)
        self.draw_settings = {
            "samples": samples,
            "seed": 0,
            "x0_spread": x0_spread,
            "amplitude": list(amplitude) if amplitude is not None else None,
            "frequency": list(frequency) if frequency is not None else None,
            "noise_seeds": bool(noise_seeds),
            "scenarios": list(self.scenarios),
            "true_plant": {k: list(v) for k, v in true_plant.items()},
            "worst_case": self.worst_case,
        }
        self.draws = self.make_draws(samples, 0)
        self.workers = min(workers or os.cpu_count() or 1, max_workers())
        if executor is not None:
            self._executor = executor
        elif self.workers > 1:
            # sweep's pool: at most the usable cores, its workers die with this process (docs/engines.md)
            self._executor = local_executor(self.workers)
            self._own_executor = True
        try:
            self._run_baseline()
        except BaseException:
            self.close()
            raise
        return self

    def _set_scenarios(
        self,
        law: str | None,
        scenarios: Sequence[str] | None,
        overrides: dict[str, Any] | None,
        vary: dict[str, tuple[float, float] | None],
    ) -> None:
        """The law, the scenarios and the fixed numbers (none of them a tuned variable)."""
        art = self.art
        self.law = art.resolve(law).law
        names = list(scenarios) if scenarios else [art.manifest.default_scenario]
        if len(set(names)) != len(names):
            raise SpecError(f"--scenario: a scenario is given twice in {names}")
        self.scenarios = [art.scenario(s)["name"] for s in names]
        self.fixed = dict(overrides or {})
        for key in self.fixed:
            if key.split(".")[-1] in vary or key in vary:
                raise SpecError(f"overrides: {key} is also a tuned variable")

    def _set_switching(self, method: str) -> Any:
        """The switching that is tuned (the gradient method: tanh where the spec uses sgn); the resolved values."""
        art = self.art
        rv0 = art.resolve(self.law, self.scenarios[0], self.fixed)  # the rules on the fixed numbers
        self.spec_switching = rv0.controller.switching
        self.switching = {}
        if method == "gradient" and self.spec_switching == "sign":
            eps = rv0.controller.epsilon
            if eps is None:
                raise SpecError(
                    "--method gradient: the spec uses sgn, which has no useful derivative, and has no epsilon to "
                    'state a boundary layer from; write switching = "tanh" and boundary_layer = DELTA in the spec'
                )
            self.switching = {"switching": "tanh", "boundary_layer": BOUNDARY_LAYER_FRACTION * float(eps)}
        elif method == "gradient" and self.spec_switching == "sat":
            log.info("--method gradient: the spec's sat switching is differentiable almost everywhere; tuned as it is")
        elif method == "gradient" and self.spec_switching == "implicit":
            log.info(
                "--method gradient: the implicit multiplier sigma / max(|sigma|, dt K) is Lipschitz and smooth off "
                "|sigma| = dt K (docs/tune.md); tuned as it is"
            )
        self.fixed.update(self.switching)
        rv0 = art.resolve(self.law, self.scenarios[0], self.fixed)  # with the switching that is tuned
        for s in self.scenarios[1:]:
            art.resolve(self.law, s, self.fixed)
        return rv0

    def _set_design(self, vary: dict[str, tuple[float, float] | None], rv0: Any) -> None:
        """The blocks of (2), Q, the variables (their boxes checked against the rules), the band, the scales."""
        art = self.art
        blocks = art.function(f"{art.name}_blocks")
        r, m = art.n - art.m, art.m
        self.A11, self.A12 = (
            np.array(M, float).reshape(shape)
            for M, shape in zip(blocks(np.array(rv0.scenario.x0), rv0.p)[:2], ((r, r), (r, m)), strict=True)
        )
        self.Q = np.asarray(rv0.Q, float)
        self.variables = self._variables(vary, rv0)
        self.base_values = dict(rv0.values)
        self.band = self._band_terms() if {"mu", "epsilon"} & set(vary) else []
        self.baseline_overrides = {v.name: v.baseline for v in self.variables}
        # every value of the variables at the ends of their boxes must pass the spec's rules
        for v in self.variables:
            for th in (v.lower, v.upper):
                try:
                    art.resolve(self.law, self.scenarios[0], {**self.fixed, v.name: v.value(th)}, force=True)
                except SpecError as exc:
                    raise SpecError(f"--vary {v.name}: the bounds break a rule: {exc}") from None
        self.t_final = {s: art.resolve(self.law, s, self.fixed).scenario.t_final for s in self.scenarios}
        self.scales = self._scales(rv0)

    def _run_baseline(self) -> None:
        """The baseline on every tuning draw: each must run, and the objective must be finite there."""
        self.baseline_rows = self.run(self.baseline_overrides, self.draws)
        self.baseline_M = np.array(
            [metric_vector(r, self.t_final[d["scenario"]]) for r, d in zip(self.baseline_rows, self.draws)]
        )
        settled = sum(r.get("verdict") == "settled" for r in self.baseline_rows)
        if not settled:
            log.warning(
                "tune: the baseline settles on none of the %d tuning draws (CONTRACT.md 5.9 verdicts); "
                "the objective scores them by their metrics alone",
                len(self.draws),
            )
        failed = [i for i, r in enumerate(self.baseline_rows) if r.get("status") != "ok"]
        if failed:
            k = failed[0]
            raise SimulationError(f"the baseline run of draw {k} ({self.draws[k]}) {self.baseline_rows[k]['status']}")
        j0 = self.objective_of(self.baseline_M)
        if not math.isfinite(j0):
            raise SpecError(
                f"--objective: {self.objective.text!r} is not a finite number at the baseline (a metric that is "
                "0 at the baseline in a denominator?)"
            )

    def _scales(self, rv: Any) -> tuple[float, ...]:
        """Each state's scale for ``iae`` (issue 22): ``[plant] scales``, else the state's peak |error| in the
        baseline's nominal run of the first scenario (1 for a state that stays at 0)."""
        if rv.scales is not None:
            return tuple(float(v) for v in rv.scales)
        from smcgen import simulate

        res = simulate(self.art, self.scenarios[0], self.law, overrides={**self.fixed, **self.baseline_overrides})
        E = np.vstack([res.error, res.final_error])
        peak = np.max(np.abs(np.where(np.isfinite(E), E, 0.0)), axis=0)
        return tuple(float(v) if v > 0 else 1.0 for v in peak)

    def _variables(self, vary: dict[str, tuple[float, float] | None], rv: Any) -> list[Variable]:
        art, law = self.art, self.law
        entry = art.law_entry(law)
        usable = set(SURFACE_KEYS) | set(entry["parameters"])
        for k in INITIAL_STATE_KEYS:  # those that set this law's initial controller state
            v0 = rv.values.get(k)
            if isinstance(v0, (int, float)):
                other = art.resolve(law, self.scenarios[0], {**self.fixed, k: 2 * v0 + 1}, force=True).xc0
                if not np.array_equal(other, rv.xc0):
                    usable.add(k)
        usable = {k for k in usable if k in DOMAINS}
        if rv.controller.switching == "sign":
            usable.discard("boundary_layer")
        tunable = sorted(usable, key=lambda k: (k.lower(), k))  # gamma and Gamma in one order, whatever the hash seed
        out = []
        for name, bounds in vary.items():
            if name not in DOMAINS or name not in usable:
                raise SpecError(f"--vary {name}: {self._why_not(name, law)}; tunable here: {tunable}")
            base = rv.values[name]
            if name == "F":
                try:
                    art.resolve(law, self.scenarios[0], {**self.fixed, "F": base}, force=True)
                except SpecError as exc:
                    raise SpecError(f"--vary F: {exc}") from None
                out.append(F_variable(name, np.array(base, float), self.A11, self.A12, bounds))
            else:
                shape: tuple[int, ...] = () if np.ndim(base) == 0 else (len(base),)
                out.append(log_variable(name, DOMAINS[name], shape, base, bounds))
        return out

    def _why_not(self, name: str, law: str) -> str:
        """Why ``name`` cannot be tuned: the gate's message for a key the spec lacks, or the reason."""
        from smcgen import apply_overrides

        if name in DOMAINS:
            return "switching 'sign' does not use it" if name == "boundary_layer" else f"law {law!r} does not use it"
        try:
            apply_overrides(self.art.manifest.spec, {name: 0}, self.scenarios[0])
        except SpecError as exc:
            return str(exc).split("; expected")[0].removeprefix(f"{name}: ")
        reasons = {
            "P": "derived from (3) with Q (tune F)",
            "Q": "the weight of (3), not a gain (tune F)",
            "x1_ref": "the scale of (6), not a gain",
            "switching": "a choice, not a number",
            "guard": "a choice, not a number",
        }
        if name.startswith("scenario."):
            return "a number of the scenario, not of the controller"
        if name.startswith("plant.") or name in self.art.manifest.spec["plant"].get("parameters", {}):
            return "a plant parameter, not a number of the controller"
        return reasons.get(name, "not a tunable number of the design")

    # ------------------------------------------------------------------ theta
    @property
    def lower(self) -> np.ndarray:
        return np.concatenate([v.lower for v in self.variables])

    @property
    def upper(self) -> np.ndarray:
        return np.concatenate([v.upper for v in self.variables])

    @property
    def start(self) -> np.ndarray:
        """theta of the spec's values (clipped into the bounds)."""
        return np.concatenate([v.start for v in self.variables])

    def split(self, theta: np.ndarray) -> Iterator[tuple[Variable, np.ndarray]]:
        i = 0
        for v in self.variables:
            yield v, np.asarray(theta[i : i + v.size], float)
            i += v.size

    def values(self, theta: np.ndarray) -> dict[str, Any]:
        """The variables' values at ``theta``, as overrides."""
        return {v.name: v.value(th) for v, th in self.split(theta)}

    def feasible(self, theta: np.ndarray) -> bool:
        """Within the bounds, the barrier phase can hold at the sample time, and (where F varies) P of (3)
        is as accurate as ``smcgen generate`` requires."""
        if not all(v.feasible(th) for v, th in self.split(theta)):
            return False
        values = self.values(theta)
        return self.band_ok(values) and self.design_ok(values)

    def _band_terms(self) -> list[tuple[float, float]]:
        """(dt, max |w|) of every scenario of the spec, for the quasi-sliding band (laws adaptive, barrier).

        max |w| as ``smcgen verify`` takes it: over t_k and the half steps, the Euclidean norm over channels.
        """
        from smcgen import disturbance_grid

        if get_law(self.law).quasi_sliding not in ("switch", "barrier_phase"):  # no barrier phase: no band to hold
            return []
        grid = disturbance_grid(self.art)
        scenario_keys = {k: v for k, v in self.fixed.items() if k.startswith("scenario.")}
        other = {k: v for k, v in self.fixed.items() if k not in scenario_keys}
        out = []
        for name in self.art.manifest.scenario_names:
            ov = self.fixed if name in self.scenarios else other
            rv = self.art.resolve(self.law, name, ov)
            sc = rv.scenario
            W3 = grid.grid(self.art.scenario(name)["function"], sc.steps, sc.dt, theta=rv.theta)
            m = self.art.m
            W = max(float(np.linalg.norm(W3[:, j * m : (j + 1) * m], axis=1).max()) for j in range(3))
            out.append((sc.dt, W))
        return out

    def band_ok(self, values: dict[str, Any], margin: float = BAND_MARGIN) -> bool:
        """``smcgen verify``'s quasi_sliding_band: b = dt (b / (epsilon - b) + mu + |w|) has a root b < epsilon.

        It has one iff epsilon >= dt (1 + sqrt(mu + |w|))^2 (the maximum of b - dt (b / (epsilon - b) + mu + |w|)
        over b, at b = epsilon - sqrt(dt epsilon), is (sqrt(epsilon) - sqrt(dt))^2 - dt (mu + |w|)).
        """
        if not self.band:
            return True
        mu = float(values.get("mu", self.base_values["mu"]))
        eps = float(values.get("epsilon", self.base_values["epsilon"]))
        return all(eps >= (1 + margin) * dt * (1 + math.sqrt(mu + W)) ** 2 for dt, W in self.band)

    def design_ok(self, values: dict[str, Any]) -> bool:
        """The gate accepts ``values`` and P of (3) is within :data:`P_EXACT_TOLERANCE` of the exact P.

        The second is the design assumption p_solves_3 of ``smcgen verify`` (1e-12): the gate accepts a
        residual of 1e-9, so an ill-conditioned F could pass the gate and yet not ``generate``.
        """
        if "F" not in values:
            return True
        try:
            rv = self.art.resolve(self.law, self.scenarios[0], {**self.fixed, **values})
        except (SpecError, VerificationError):
            return False
        err = p_exact_error(self.A11, self.A12, np.array(values["F"], float), self.Q, np.asarray(rv.P, float))
        return err <= P_EXACT_TOLERANCE

    # ------------------------------------------------------------------ draws and simulations
    def make_draws(self, samples: int, seed: int) -> list[dict[str, Any]]:
        """The runs of every scenario (without overrides): its nominal run, or ``samples`` Monte Carlo draws."""
        return make_draws(self.art, self.scenarios, self.draw_settings, samples, seed)

    def run(self, values: dict[str, Any], draws: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
        """The metrics of the runs ``draws`` with the variables at ``values`` (through the gate, via sweep)."""
        return self.run_many([values], draws)[0]

    def run_many(
        self, candidates: Sequence[dict[str, Any]], draws: Sequence[dict[str, Any]]
    ) -> list[list[dict[str, Any]]]:
        """:meth:`run` of several candidates in one parallel batch."""
        # a draw's own overrides (true-plant draws) under the fixed numbers and the candidate's
        runs = [{**d, "overrides": {**d.get("overrides", {}), **self.fixed, **c}} for c in candidates for d in draws]
        if not runs:
            return [[] for _ in candidates]
        rows = sweep(
            self.art,
            runs,
            law=self.law,
            engine="fused",
            executor=self._executor,
            workers=1 if self._executor is None else self.workers,
            metrics=functools.partial(run_metrics, scales=self.scales),
            progress=False,
        )
        self.simulations += len(runs)
        D = len(draws)
        return [rows[i * D : (i + 1) * D] for i in range(len(candidates))]

    def objective_of(self, M: np.ndarray, M0: np.ndarray | None = None) -> float:
        """Mean over the draws of the objective of metrics ``M`` (rows: draws) against their baselines ``M0``."""
        M0 = self.baseline_M if M0 is None else M0
        if np.isnan(M).any():
            return math.inf
        vals = [self.objective(m, m0) for m, m0 in zip(M, M0, strict=True)]
        j = float(np.max(vals) if self.worst_case else np.mean(vals))
        return j if math.isfinite(j) else math.inf

    def evaluate(self, thetas: Sequence[np.ndarray]) -> list[float]:
        """The objective at each theta (simulated; ``inf`` for a candidate refused by a check or that failed)."""
        ok = [i for i, th in enumerate(thetas) if self.feasible(th)]
        out = [math.inf] * len(thetas)
        results = self.run_many([self.values(thetas[i]) for i in ok], self.draws)
        for i, rows in zip(ok, results, strict=True):
            M = np.array([metric_vector(r, self.t_final[d["scenario"]]) for r, d in zip(rows, self.draws)])
            out[i] = self.objective_of(settle_rule(M, rows, self.baseline_rows))
        return out

    def nominal(self, values: dict[str, Any], extra: dict[str, Any] | None = None) -> dict[str, dict[str, Any]]:
        """The nominal (undrawn) run of each scenario with ``values``: :data:`NOMINAL_KEYS` by scenario."""
        saved = self.fixed
        try:
            if extra is not None:
                self.fixed = {**self.fixed, **extra}
            rows = self.run(values, [{"scenario": s} for s in self.scenarios])
        finally:
            self.fixed = saved
        return {s: nominal_summary(r) for s, r in zip(self.scenarios, rows, strict=True)}

    def close(self) -> None:
        if self._own_executor and self._executor is not None:
            self._executor.shutdown(wait=True, cancel_futures=True)
        self._executor = None
        self._own_executor = False

    def __enter__(self) -> Problem:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
