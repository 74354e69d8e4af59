"""Batches and Monte Carlo studies: many simulations of one artifact set, summary metrics per run.

A *run* is a dict; every key is optional::

    {"x0": [0.4, 0.2, 0.2],                 # initial plant state (default: the scenario's)
     "overrides": {"mu": 120, "va0": 0.1},  # parameters by name, as in simulate()
     "disturbance_amplitude": 1.5,          # w_run(t) = amplitude * w(frequency * t),
     "disturbance_frequency": 0.8,          #   one number or one per disturbance
     "noise_seed": 7,                       # the scenario's noise with another seed
     "scenario": "abrupt", "law": "fixed"}  # else the sweep's

The disturbance of a scenario is a generated function of t, so amplitude and
frequency are varied without regeneration as ``amplitude * w(frequency * t)``
(a frequency factor also scales the switching times of an ``ifelse`` in t).

Runs go to an executor in batches; each worker process loads the artifacts
once (a per-process cache) and returns only the metrics, so a sweep's memory
does not grow with the trajectories.  The default executor is a
``ProcessPoolExecutor`` over all local cores; any ``concurrent.futures.Executor``
can be passed, and a Dask ``distributed.Client`` is turned into one with
``client.get_executor()``.
"""

from __future__ import annotations

import concurrent.futures as cf
import csv
import io
import itertools
import json
import math
import os
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from smcgen.errors import SpecError, VerificationError
from smcgen.files import atomic_write, json_safe
from smcgen.runtime import Artifacts, load_artifacts
from smcgen.simulator import ENGINES, SimulationResult, simulate

__all__ = ["DEFAULT_METRICS", "RUN_KEYS", "monte_carlo_runs", "sweep", "write_sweep"]

RUN_KEYS = ("x0", "overrides", "disturbance_amplitude", "disturbance_frequency", "noise_seed", "scenario", "law")
#: summary() keys returned per run by default
DEFAULT_METRICS = (
    "status",
    "failed_at",
    "reach_time",
    "switch_time",
    "max_abs_sigma_after_switch",
    "guard_events",
    "guard_episodes",
    "iae",
    "ise",
    "control_energy",
    "control_total_variation",
    "peak_abs_u",
    "saturated_fraction",
    "final_state",
)

Metrics = Sequence[str] | Callable[[SimulationResult], dict[str, Any]]

_WORKER_ARTIFACTS: dict[str, Artifacts] = {}


def _artifacts(folder: str) -> Artifacts:
    """The artifacts in ``folder``, loaded once per process."""
    art = _WORKER_ARTIFACTS.get(folder)
    if art is None:
        art = _WORKER_ARTIFACTS[folder] = load_artifacts(folder)
    return art


def _check_run(i: int, run: Any) -> dict[str, Any]:
    if not isinstance(run, dict):
        raise SpecError(f"run {i}: expected a dict with keys among {list(RUN_KEYS)}, found {type(run).__name__}")
    unknown = sorted(set(run) - set(RUN_KEYS))
    if unknown:
        raise SpecError(f"run {i}: unknown key {unknown[0]!r}; expected keys among {list(RUN_KEYS)}")
    if run.get("overrides") is not None and not isinstance(run["overrides"], dict):
        raise SpecError(f"run {i}: overrides: expected a dict of parameter values by name")
    return run


def _one(
    art: Artifacts,
    i: int,
    run: dict[str, Any],
    scenario: str | None,
    law: str | None,
    engine: str,
    metrics: Metrics,
    keep: bool,
) -> dict[str, Any]:
    try:
        res = simulate(
            art,
            run.get("scenario", scenario),
            run.get("law", law),
            overrides=run.get("overrides"),
            engine=engine,
            x0=run.get("x0"),
            disturbance_amplitude=run.get("disturbance_amplitude", 1.0),
            disturbance_frequency=run.get("disturbance_frequency", 1.0),
            noise_seed=run.get("noise_seed"),
        )
    except (SpecError, VerificationError) as exc:
        # a value that breaks a rule of the spec or a design check: the sample is refused, never "ok"
        refused: dict[str, Any] = {"run": i, "status": f"refused: {exc}"}
        if not callable(metrics):
            refused.update({k: None for k in metrics if k != "status"})
        return refused
    if callable(metrics):
        out = dict(metrics(res))
    else:
        summary = res.summary()
        unknown = [k for k in metrics if k not in summary]
        if unknown:
            raise SpecError(f"metrics: {unknown[0]!r} is not a summary key; known: {sorted(summary)}")
        out = {k: summary[k] for k in metrics}
    out = {"run": i, **out}
    if keep:
        out["result"] = res
    return out


def _batch(
    folder: str,
    batch: list[tuple[int, dict[str, Any]]],
    scenario: str | None,
    law: str | None,
    engine: str,
    metrics: Metrics,
    keep: bool,
) -> list[dict[str, Any]]:
    """One task: a few runs in one worker (module level, so that it pickles)."""
    art = _artifacts(folder)
    return [_one(art, i, run, scenario, law, engine, metrics, keep) for i, run in batch]


class _KeyCheck:
    """Refuses, before anything runs, a run whose keys the artifacts do not have (checked once per key set).

    Values are the gate's business in the worker (a bad value refuses that sample only); an
    unknown override key, scenario or law is a malformed sweep and stops it with the run named.
    """

    def __init__(self, art: Artifacts, scenario: str | None, law: str | None) -> None:
        self.art, self.scenario, self.law = art, scenario, law
        self.seen: set[tuple[Any, ...]] = set()

    def __call__(self, i: int, run: dict[str, Any]) -> dict[str, Any]:
        from smcgen.gate import apply_overrides

        _check_run(i, run)
        keys = (run.get("scenario", self.scenario), run.get("law", self.law), tuple(sorted(run.get("overrides") or {})))
        if keys in self.seen:
            return run
        try:
            scen = self.art.scenario(keys[0])["name"]
            self.art.law_entry(keys[1] or self.art.manifest.law)
            apply_overrides(self.art.manifest["spec"], dict.fromkeys(keys[2]), scen)
        except SpecError as exc:
            raise SpecError(f"run {i}: {exc}") from None
        self.seen.add(keys)
        return run


def _batches(runs: Iterable[Any], size: int, check: _KeyCheck) -> Iterator[list[tuple[int, dict[str, Any]]]]:
    it = iter(enumerate(runs))
    while batch := [(i, check(i, r)) for i, r in itertools.islice(it, size)]:
        yield batch


def sweep(
    art_or_folder: Artifacts | str | os.PathLike[str],
    runs: Iterable[dict[str, Any]],
    *,
    scenario: str | None = None,
    law: str | None = None,
    engine: str = "fused",
    executor: Any = None,
    workers: int | None = None,
    metrics: Metrics = DEFAULT_METRICS,
    keep_results: bool = False,
    batch_size: int | None = None,
    progress: bool = True,
) -> list[dict[str, Any]]:
    """Simulate every run and return its metrics, in the order of ``runs``.

    Parameters
    ----------
    art_or_folder : Artifacts or path
        The artifact set (workers load it from its folder).
    runs : iterable of dict
        See the module docstring; read lazily (a generator of a million runs is fine).
    scenario, law, engine
        Defaults of every run, as in :func:`smcgen.simulator.simulate` (engine: "fused").
    executor : concurrent.futures.Executor or distributed.Client, optional
        Where the batches run.  Default: a ``ProcessPoolExecutor`` with ``workers``
        processes (default: all local cores); ``workers=1`` without an executor runs
        in this process.
    metrics : sequence of summary() keys, or callable
        What is kept of each run: summary keys (default :data:`DEFAULT_METRICS`), or
        ``metrics(result) -> dict`` (picklable, for process executors).
    keep_results : bool
        Also return each run's :class:`~smcgen.simulator.SimulationResult` (key "result").
    batch_size : int, optional
        Runs per task (default: a few per worker, at most 64).
    progress : bool
        Show a tqdm progress bar on stderr.

    Returns
    -------
    list of dict
        ``{"run": i, **metrics}`` per run, ``status`` "ok", what failed (a
        failed run is a result, not an error), or ``"refused: ..."`` where the run's values
        break a rule of the spec or a design check (:mod:`smcgen.gate`; nothing ran).

    Raises
    ------
    SpecError
        A run is malformed or names an unknown parameter, scenario or law (the
        message names the run).
    """
    from tqdm import tqdm

    art = art_or_folder if isinstance(art_or_folder, Artifacts) else load_artifacts(art_or_folder)
    folder = str(Path(art.folder).resolve())
    if engine not in ENGINES:
        raise SpecError(f"engine: expected one of {list(ENGINES)}, found {engine!r}")
    if not callable(metrics):
        metrics = tuple(metrics)
        if isinstance(metrics, str) or not all(isinstance(k, str) for k in metrics):
            raise SpecError("metrics: expected a sequence of summary() keys or a callable")
    total = len(runs) if hasattr(runs, "__len__") else None  # type: ignore[arg-type]
    own = executor is None and workers != 1
    if own:
        workers = workers or os.cpu_count() or 1
        executor = cf.ProcessPoolExecutor(max_workers=workers)
    elif executor is not None and not isinstance(executor, cf.Executor) and hasattr(executor, "get_executor"):
        executor = executor.get_executor()  # a Dask distributed Client
    n_workers = workers or os.cpu_count() or 1
    if batch_size is None:
        batch_size = max(1, min(64, math.ceil((total or 64 * n_workers) / (4 * n_workers))))
    # compile the helpers once here, so that workers find them in the cache instead of racing to build them
    if art.backend == "compiled" and engine == "fused":
        from smcgen.fused import disturbance_grid, fused_horizon

        disturbance_grid(art)
        for lw in {law or art.manifest["law"]}:
            fused_horizon(art, lw)
    check = _KeyCheck(art, scenario, law)
    results: dict[int, dict[str, Any]] = {}
    bar = tqdm(total=total, unit="run", desc=f"sweep {art.name}", disable=not progress, mininterval=0.5)
    try:
        if executor is None:
            for batch in _batches(runs, batch_size, check):
                for r in _batch(folder, batch, scenario, law, engine, metrics, keep_results):
                    results[r["run"]] = r
                bar.update(len(batch))
        else:
            _dispatch(
                executor,
                folder,
                runs,
                batch_size,
                4 * n_workers,
                (scenario, law, engine, metrics, keep_results),
                results,
                bar,
                check,
            )
    finally:
        bar.close()
        if own:
            executor.shutdown(wait=True, cancel_futures=True)
    return [results[i] for i in sorted(results)]


def _dispatch(
    executor: cf.Executor,
    folder: str,
    runs: Iterable[Any],
    batch_size: int,
    in_flight: int,
    args: tuple,
    results: dict[int, dict[str, Any]],
    bar: Any,
    check: _KeyCheck,
) -> None:
    """Submit batches with at most ``in_flight`` outstanding; collect as they finish."""
    pending: set[cf.Future] = set()
    batches = _batches(runs, batch_size, check)
    exhausted = False
    try:
        while pending or not exhausted:
            while not exhausted and len(pending) < in_flight:
                batch = next(batches, None)
                if batch is None:
                    exhausted = True
                    break
                pending.add(executor.submit(_batch, folder, batch, *args))
            if not pending:
                break
            done, pending = cf.wait(pending, return_when=cf.FIRST_COMPLETED)
            for fut in done:
                rows = fut.result()
                for r in rows:
                    results[r["run"]] = r
                bar.update(len(rows))
    except BaseException:
        for fut in pending:
            fut.cancel()
        raise


def _interval(value: Any, what: str) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise SpecError(f"{what}: expected two numbers LO, HI, found {value!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
        raise SpecError(f"{what}: expected finite LO <= HI, found {lo}, {hi}")
    return lo, hi


def monte_carlo_runs(
    art: Artifacts,
    samples: int,
    *,
    seed: int = 0,
    scenario: str | None = None,
    x0_spread: float | Sequence[float] = 0.0,
    amplitude: tuple[float, float] | None = None,
    frequency: tuple[float, float] | None = None,
    vary: dict[str, tuple[float, float]] | None = None,
    noise_seeds: bool = False,
) -> list[dict[str, Any]]:
    """``samples`` runs drawn with ``numpy.random.default_rng(seed)``, each quantity uniformly.

    ``x0`` = the scenario's x0 + U(-spread, spread) per state; amplitude and
    frequency factors in [LO, HI]; each scalar parameter in ``vary`` in
    [LO, HI]; with ``noise_seeds``, run i gets noise seed ``seed + i``.
    """
    if isinstance(samples, bool) or not isinstance(samples, int) or samples < 1:
        raise SpecError(f"samples: expected a positive integer, found {samples!r}")
    scen = art.scenario(scenario)
    if noise_seeds and not scen.get("noise"):
        raise SpecError(f"noise seeds: scenario {scen['name']!r} has no noise table")
    rng = np.random.default_rng(seed)
    x0 = np.asarray(scen["x0"], float)
    spread = np.broadcast_to(np.asarray(x0_spread, float), x0.shape)
    vary = dict(vary or {})
    for name, iv in vary.items():
        lo_hi = _interval(iv, f"vary {name}")
        vary[name] = lo_hi
        # a range that breaks a rule of the spec is refused before any run (a design check that
        # fails inside the range only refuses those samples)
        for end in lo_hi:
            try:
                art.resolve(scenario=scen["name"], overrides={name: end}, force=True)
            except SpecError as exc:
                raise SpecError(f"vary {name}={lo_hi[0]:g}:{lo_hi[1]:g}: {exc}") from None
    amp = _interval(amplitude, "amplitude") if amplitude is not None else None
    freq = _interval(frequency, "frequency") if frequency is not None else None
    runs = []
    for i in range(samples):
        run: dict[str, Any] = {}
        if np.any(spread > 0):
            run["x0"] = (x0 + rng.uniform(-spread, spread)).tolist()
        if amp is not None:
            run["disturbance_amplitude"] = float(rng.uniform(*amp))
        if freq is not None:
            run["disturbance_frequency"] = float(rng.uniform(*freq))
        if vary:
            run["overrides"] = {k: float(rng.uniform(*iv)) for k, iv in vary.items()}
        if noise_seeds:
            run["noise_seed"] = int(seed) + i
        runs.append(run)
    return runs


def _flat(prefix: str, value: Any, names: Sequence[str] | None = None) -> dict[str, Any]:
    if isinstance(value, dict):
        out: dict[str, Any] = {}
        for k, v in value.items():
            out.update(_flat(f"{prefix}{k}" if not prefix else f"{prefix}_{k}", v))
        return out
    if isinstance(value, (list, tuple, np.ndarray)):
        vals = list(np.asarray(value, float).ravel()) if not isinstance(value, list) else value
        labels = names if names is not None and len(names) == len(vals) else [str(j + 1) for j in range(len(vals))]
        return {f"{prefix}_{lab}": v for lab, v in zip(labels, vals, strict=True)}
    return {prefix: value}


def write_sweep(
    out: str | Path,
    runs: Sequence[dict[str, Any]],
    results: Sequence[dict[str, Any]],
    states: Sequence[str],
    extra: dict[str, Any] | None = None,
) -> Path:
    """``runs.csv`` (a row per run: its inputs and metrics) and ``sweep.json`` (what was run, aggregates)."""
    out = Path(out)
    rows = []
    for run, res in zip(runs, results, strict=True):
        row: dict[str, Any] = {"run": res["run"]}
        for k, v in run.items():
            row.update(
                _flat(k if k != "overrides" else "", v, states if k == "x0" else None)
                if k == "overrides"
                else _flat(k, v, states if k == "x0" else None)
            )
        for k, v in res.items():
            if k not in ("run", "result"):
                row.update(_flat(k, v, states if k == "final_state" else None))
        rows.append(row)
    header: list[str] = []
    for row in rows:
        header.extend(k for k in row if k not in header)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=header, lineterminator="\n")
    w.writeheader()
    for row in rows:
        w.writerow({k: ("" if v is None else (repr(v) if isinstance(v, float) else v)) for k, v in row.items()})
    atomic_write(out / "runs.csv", buf.getvalue())
    ok = [r for r in results if r.get("status") == "ok"]
    agg: dict[str, Any] = {}
    for key in (
        "reach_time",
        "switch_time",
        "max_abs_sigma_after_switch",
        "iae",
        "ise",
        "control_energy",
        "control_total_variation",
        "peak_abs_u",
        "saturated_fraction",
    ):
        vals = np.array([r[key] for r in ok if isinstance(r.get(key), (int, float))], float)
        if vals.size:
            agg[key] = {
                "min": float(vals.min()),
                "median": float(np.median(vals)),
                "max": float(vals.max()),
                "count": int(vals.size),
            }
    refused = sum(str(r.get("status", "")).startswith("refused") for r in results)
    summary = {
        "runs": len(results),
        "ok": len(ok),
        "refused": refused,
        "failed": len(results) - len(ok) - refused,
        "metrics": agg,
        **(extra or {}),
    }
    atomic_write(out / "sweep.json", json.dumps(json_safe(summary), indent=1, allow_nan=False) + "\n")
    return out


def parse_interval(text: str | None, what: str) -> tuple[float, float] | None:
    """``"LO:HI"`` -> (LO, HI)."""
    if text is None:
        return None
    parts = text.split(":")
    if len(parts) != 2:
        raise SpecError(f"{what}: expected LO:HI, found {text!r}")
    try:
        lo, hi = float(parts[0]), float(parts[1])
    except ValueError:
        raise SpecError(f"{what}: expected LO:HI with numbers, found {text!r}") from None
    return _interval((lo, hi), what)


def _read_runs(path: str) -> list[dict[str, Any]]:
    try:
        data = json.loads(Path(path).read_text())
    except OSError as exc:
        raise SpecError(f"--runs: cannot read {path}: {exc.strerror}") from None
    except ValueError as exc:
        raise SpecError(f"--runs: {path} is not valid JSON ({exc})") from None
    if not isinstance(data, list) or not data:
        raise SpecError(f"--runs: expected a non-empty JSON list of runs in {path}")
    return [_check_run(i, r) for i, r in enumerate(data)]


def run_cli(a: Any) -> int:
    """``smcgen sweep``: see ``smcgen sweep --help`` and docs/sweeps.md."""
    import sys

    if (a.runs is None) == (a.samples is None):
        raise SpecError("sweep: give either --runs FILE or --samples N")
    if a.workers is not None and a.workers < 1:
        raise SpecError("--workers: expected a positive integer")
    if a.samples is not None and a.samples < 1:
        raise SpecError("--samples: expected a positive integer")
    vary: dict[str, tuple[float, float]] = {}
    for item in a.vary:
        name, sep, iv = item.partition("=")
        interval = parse_interval(iv, f"--vary {name}") if sep and name else None
        if interval is None:
            raise SpecError(f"--vary: expected NAME=LO:HI, found {item!r}")
        vary[name.strip()] = interval
    amplitude = parse_interval(a.amplitude, "--amplitude")
    frequency = parse_interval(a.frequency, "--frequency")
    runs_in = _read_runs(a.runs) if a.runs else None  # read before any work is done
    from smcgen.pipeline import resolve_artifacts

    art = resolve_artifacts(a.spec, a.artifacts)
    scen = art.scenario(a.scenario)
    if runs_in is None:
        runs_in = monte_carlo_runs(
            art,
            a.samples,
            seed=a.seed,
            scenario=scen["name"],
            x0_spread=a.x0_spread,
            amplitude=amplitude,
            frequency=frequency,
            vary=vary,
            noise_seeds=a.noise_seeds,
        )
    law = a.law or art.manifest["law"]
    out = Path(a.out) if a.out else Path("results") / art.name / f"sweep_{scen['name']}"
    t0 = time.perf_counter()
    results = sweep(
        art, runs_in, scenario=scen["name"], law=law, engine=a.engine, workers=a.workers, progress=not a.no_progress
    )
    wall = time.perf_counter() - t0
    refused = sum(str(r["status"]).startswith("refused") for r in results)
    failed = sum(r["status"] != "ok" for r in results) - refused
    write_sweep(
        out,
        runs_in,
        results,
        art.manifest["states"],
        extra={
            "spec": str(a.spec),
            "artifacts": str(art.folder),
            "scenario": scen["name"],
            "law": law,
            "engine": a.engine,
            "workers": a.workers or os.cpu_count(),
            "wall_s": wall,
            "runs_per_s": len(results) / wall if wall > 0 else None,
            "monte_carlo": None
            if a.runs
            else {
                "samples": a.samples,
                "seed": a.seed,
                "x0_spread": a.x0_spread,
                "amplitude": amplitude,
                "frequency": frequency,
                "vary": vary,
                "noise_seeds": a.noise_seeds,
            },
        },
    )
    print(
        f"{art.name} / {scen['name']}: law {law}, engine {a.engine}, {len(results)} runs in {wall:.2f} s "
        f"({len(results) / wall:.0f} runs/s); {len(results) - failed - refused} ok, {refused} refused, {failed} failed"
    )
    print(f"results: {out}", file=sys.stdout)
    return 0
