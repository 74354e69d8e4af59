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

Resources (docs/engines.md): runs are drawn and sent lazily, at most a few batches per
worker in flight, and the command line streams each result row to disk, so a sweep's
memory does not grow with its number of runs.  Local worker processes are capped at the
usable cores (:func:`max_workers`, with a warning) and die with the process that started
them (``PR_SET_PDEATHSIG`` on Linux, and a watchdog on the parent's pid); a Dask cluster
you pass in is yours to manage.
"""

from __future__ import annotations

import collections
import concurrent.futures as cf
import contextlib
import csv
import itertools
import json
import math
import os
import random
import signal
import sys
import threading
import time
import warnings
from array import array
from collections.abc import Callable, Generator, Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from smcgen import (
    ENGINES,
    NEW_FILE_MODE,
    Artifacts,
    SimulationResult,
    SmcgenError,
    SmcgenIOError,
    SmcgenWarning,
    SpecError,
    VerificationError,
    atomic_write,
    check_output_dir,
    json_safe,
    open_artifacts,
    simulate,
)

__all__ = [
    "DEFAULT_METRICS",
    "RUN_KEYS",
    "SweepWriter",
    "iter_monte_carlo_runs",
    "iter_sweep",
    "local_executor",
    "max_workers",
    "monte_carlo_runs",
    "parse_interval",
    "split_interval",
    "sweep",
    "terminate_executor",
    "write_sweep",
]

RUN_KEYS = ("x0", "overrides", "disturbance_amplitude", "disturbance_frequency", "noise_seed", "scenario", "law")
#: summary() keys returned per run by default
DEFAULT_METRICS = (
    "status",
    "verdict",  # CONTRACT.md 5.9: settled | not settled | diverged | failed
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
        art = _WORKER_ARTIFACTS[folder] = open_artifacts(folder)
    return art


def _check_run(i: int, run: Any) -> dict[str, Any]:
    if not isinstance(run, dict):
        raise SpecError(f"run {i}: expected a dict with keys among {list(RUN_KEYS)}, found {type(run).__name__}")
    unknown = sorted(set(run) - set(RUN_KEYS))
    if unknown:
        raise SpecError(f"run {i}: unknown key {unknown[0]!r}; expected keys among {list(RUN_KEYS)}")
    if run.get("overrides") is not None and not isinstance(run["overrides"], dict):
        raise SpecError(f"run {i}: overrides: expected a dict of parameter values by name")
    # the types of the values (their ranges are the gate's business, per sample)
    if "x0" in run and not _numbers(run["x0"], scalar=False):
        raise SpecError(f"run {i}: x0: expected a list of numbers, found {_short(run['x0'])}")
    for key in ("disturbance_amplitude", "disturbance_frequency"):
        if key in run and not _numbers(run[key], scalar=True):
            raise SpecError(f"run {i}: {key}: expected a number or a list of numbers, found {_short(run[key])}")
    seed = run.get("noise_seed")
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0):
        raise SpecError(f"run {i}: noise_seed: expected a non-negative integer, found {_short(seed)}")
    for key in ("scenario", "law"):
        if run.get(key) is not None and not isinstance(run[key], str):
            raise SpecError(f"run {i}: {key}: expected a name, found {_short(run[key])}")
    return run


def _number(v: Any) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))


def _numbers(value: Any, *, scalar: bool) -> bool:
    if scalar and _number(value):
        return True
    if isinstance(value, np.ndarray):
        return value.ndim == 1 and value.dtype.kind in "iuf"
    return isinstance(value, (list, tuple)) and all(_number(v) for v in value)


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


@dataclass(frozen=True)
class _Task:
    """What every run of a sweep shares, sent with each batch to a worker (module level, so that it pickles):
    the artifacts' folder, the default scenario and law, the engine, the metrics kept and whether results are."""

    folder: str
    scenario: str | None
    law: str | None
    engine: str
    metrics: Metrics
    keep: bool


def _one(art: Artifacts, i: int, run: dict[str, Any], task: _Task) -> dict[str, Any]:
    metrics = task.metrics
    try:
        res = simulate(
            art,
            run.get("scenario", task.scenario),
            run.get("law", task.law),
            overrides=run.get("overrides"),
            engine=task.engine,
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
    if task.keep:
        out["result"] = res
    return out


def _batch(task: _Task, batch: list[tuple[int, dict[str, Any]]]) -> list[dict[str, Any]]:
    """One task: a few runs in one worker (module level, so that it pickles)."""
    art = _artifacts(task.folder)
    with _heap_for_runs():
        return [_one(art, i, run, task) for i, run in batch]


#: glibc's ``mallopt`` parameters (malloc.h) and the values a batch runs with: freed blocks up to the
#: largest mmap threshold glibc accepts (32 MiB on 64 bits) stay in the heap
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
_RUN_MMAP_THRESHOLD = 32 << 20
_GLIBC_MMAP_THRESHOLD = 128 << 10  # glibc's default, fixed once MALLOC_TRIM_THRESHOLD_ is set


@contextlib.contextmanager
def _heap_for_runs() -> Iterator[None]:
    """While a batch runs: glibc keeps each run's freed arrays instead of handing them back to the system.

    Only where the environment set ``MALLOC_TRIM_THRESHOLD_`` (a Dask nanny starts its workers with 65536,
    ``distributed.nanny.pre-spawn-environ``): glibc then returns every freed block above 64 KiB, and a
    block above 128 KiB is a new mapping each time (the variable also stops glibc raising that threshold),
    so every run's result and summary arrays are page-faulted in again: about 590 faults and 2 ms a paper
    run, 5.4 against 3.4 ms (docs/engines.md).  The thresholds are raised for the batch and set back after
    it, the memory trimmed then as the variable asks; nothing changes where the variable is not set or
    the C library is not glibc.
    """
    trim = os.environ.get("MALLOC_TRIM_THRESHOLD_")
    libc = _glibc() if trim is not None else None
    try:
        back = int(trim or ""), int(os.environ.get("MALLOC_MMAP_THRESHOLD_", _GLIBC_MMAP_THRESHOLD))
    except ValueError:  # a value glibc would not read either: left as it is
        libc = None
    if libc is None:
        yield
        return
    libc.mallopt(_M_MMAP_THRESHOLD, _RUN_MMAP_THRESHOLD)
    libc.mallopt(_M_TRIM_THRESHOLD, 2 * _RUN_MMAP_THRESHOLD)
    try:
        yield
    finally:
        libc.mallopt(_M_TRIM_THRESHOLD, back[0])
        libc.mallopt(_M_MMAP_THRESHOLD, back[1])
        libc.malloc_trim(0)


_GLIBC: list[Any] = []  # found once per process: [libc or None]


def _glibc() -> Any:
    """This process's C library where it is glibc (``mallopt`` and ``malloc_trim``), else None."""
    if not _GLIBC:
        import ctypes
        import platform

        libc = None
        if platform.libc_ver()[0] == "glibc":
            try:
                libc = ctypes.CDLL(None)
                libc.mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
                libc.malloc_trim.argtypes = [ctypes.c_size_t]
            except (OSError, AttributeError):
                libc = None
        _GLIBC.append(libc)
    return _GLIBC[0]


class _KeyCheck:
    """Refuses, before anything runs, a run whose keys the artifacts do not have (checked once per key set).

    Values are the gate's business in the worker (a bad value refuses that sample only); an
    unknown override key, scenario or law is a malformed sweep and stops it with the run named.
    """

    def __init__(self, art: Artifacts, scenario: str | None, law: str | None) -> None:
        self.art, self.scenario, self.law = art, scenario, law
        self.seen: set[tuple[Any, ...]] = set()

    def __call__(self, i: int, run: dict[str, Any]) -> dict[str, Any]:
        from smcgen import apply_overrides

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


#: the most local worker processes a sweep starts, whatever is asked: the usable cores
def max_workers() -> int:
    """The usable cores of this process (its CPU affinity), the cap on local workers."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def _capped(workers: int | None) -> int:
    cap = max_workers()
    if workers is None:
        return cap
    if workers > cap:
        warnings.warn(
            f"--workers {workers}: more than the {cap} usable cores; using {cap} worker processes",
            SmcgenWarning,
            stacklevel=3,
        )
        return cap
    return workers


_PR_SET_PDEATHSIG = 1


def _watch_parent(parent: int) -> None:
    while True:
        if os.getppid() != parent:
            os._exit(1)
        time.sleep(0.5)


def _worker_init(parent: int) -> None:
    """In each local worker: die with the parent (SIGKILL on its death, Linux), and a watchdog
    thread for where that is not available (or the parent died before this line)."""
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
        except (OSError, AttributeError):
            pass
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle; it ends the workers
    signal.signal(signal.SIGTERM, signal.SIG_DFL)  # not the parent's handler (inherited through fork)
    if os.getppid() != parent:
        os._exit(1)
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True, name="smcgen-parent-watchdog").start()


def local_executor(workers: int | None = None) -> cf.ProcessPoolExecutor:
    """A ``ProcessPoolExecutor`` of at most :func:`max_workers` processes that die with this one.

    Each worker sets ``PR_SET_PDEATHSIG`` (Linux) and watches its parent's pid, so a sweep
    killed with SIGKILL leaves no worker behind; end it with :func:`terminate_executor` (or ``shutdown``).
    """
    return cf.ProcessPoolExecutor(max_workers=_capped(workers), initializer=_worker_init, initargs=(os.getpid(),))


def terminate_executor(executor: cf.ProcessPoolExecutor) -> None:
    """Stop a local pool now: cancel what is queued, kill the workers, reap them."""
    procs = list((getattr(executor, "_processes", None) or {}).values())  # private, but stable since 3.3
    executor.shutdown(wait=False, cancel_futures=True)
    for proc in procs:  # SIGKILL: a worker holds nothing to clean up (and one just forked may still
        if proc.is_alive():  # have the parent's SIGTERM handler, which would print a traceback)
            proc.kill()
    for proc in procs:
        proc.join(timeout=5)


def sweep(  # noqa: PLR0913  public API (docs/engines.md): the artifacts, the runs, a keyword per option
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
        Defaults of every run, as in :func:`smcgen.engines.simulator.simulate` (engine: "fused").
    executor : concurrent.futures.Executor or distributed.Client, optional
        Where the batches run.  Default: :func:`local_executor` with ``workers``
        processes (default and cap: the usable cores, :func:`max_workers`; more is
        capped with a warning); ``workers=1`` without an executor runs in this process.
    metrics : sequence of summary() keys, or callable
        What is kept of each run: summary keys (default :data:`DEFAULT_METRICS`), or
        ``metrics(result) -> dict`` (picklable, for process executors).
    keep_results : bool
        Also return each run's :class:`~smcgen.engines.simulator.SimulationResult` (key "result").
    batch_size : int, optional
        Runs per task (default: a few per worker, at most 64).
    progress : bool
        Show a tqdm progress bar on stderr.

    Returns
    -------
    list of dict
        ``{"run": i, **metrics}`` per run, ``status`` "ok", what failed (a
        failed run is a result, not an error), or ``"refused: ..."`` where the run's values
        break a rule of the spec or a design check (:mod:`smcgen.runtime.gate`; nothing ran).
        :func:`iter_sweep` yields the same rows one by one (memory independent of the runs).

    Raises
    ------
    SpecError
        A run is malformed or names an unknown parameter, scenario or law (the
        message names the run).
    """
    return list(
        iter_sweep(
            art_or_folder,
            runs,
            scenario=scenario,
            law=law,
            engine=engine,
            executor=executor,
            workers=workers,
            metrics=metrics,
            keep_results=keep_results,
            batch_size=batch_size,
            progress=progress,
        )
    )


def iter_sweep(  # noqa: PLR0913  public API: sweep()'s keywords, and total for the progress bar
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
    total: int | None = None,
) -> Generator[dict[str, Any], None, None]:
    """:func:`sweep`, as a generator of the rows in the order of ``runs``: at most a few batches
    per worker are drawn, in flight or waiting to be yielded, so memory does not grow with the
    number of runs.  ``total``: the number of runs, for the progress bar (default ``len(runs)``).
    Closing the generator early (or an exception) stops a local pool's workers at once."""
    from tqdm import tqdm

    art = art_or_folder if isinstance(art_or_folder, Artifacts) else open_artifacts(art_or_folder)
    folder = str(Path(art.folder).resolve())
    metrics = _checked_options(engine, metrics, workers)
    if total is None and hasattr(runs, "__len__"):
        total = len(runs)  # type: ignore[arg-type]
    own = executor is None and workers != 1
    if own:
        workers = _capped(workers)
    elif executor is not None and not isinstance(executor, cf.Executor) and hasattr(executor, "get_executor"):
        executor = executor.get_executor()  # a Dask distributed Client
    n_workers = workers or max_workers()
    if batch_size is None:
        batch_size = max(1, min(64, math.ceil((total or 64 * n_workers) / (4 * n_workers))))
    _build_once(art, scenario, law, engine)
    task = _Task(folder, scenario, law, engine, metrics, keep_results)
    batches = _batches(runs, batch_size, _KeyCheck(art, scenario, law))
    bar = tqdm(total=total, unit="run", desc=f"sweep {art.name}", disable=not progress, mininterval=0.5)
    pool = local_executor(workers) if own else None
    clean = False
    try:
        if pool is None and executor is None:
            for batch in batches:
                rows = _batch(task, batch)
                bar.update(len(rows))
                yield from rows
        else:
            for rows in _ordered(pool or executor, task, batches, 4 * n_workers):
                bar.update(len(rows))
                yield from rows
        clean = True
    finally:
        bar.close()
        if pool is not None:
            if clean:
                pool.shutdown(wait=True)
            else:
                terminate_executor(pool)


def _checked_options(engine: str, metrics: Metrics, workers: int | None) -> Metrics:
    """The options of :func:`iter_sweep` checked before anything runs; the metrics, a tuple unless a callable."""
    if engine not in ENGINES:
        raise SpecError(f"engine: expected one of {list(ENGINES)}, found {engine!r}")
    if not callable(metrics):
        metrics = tuple(metrics)
        if isinstance(metrics, str) or not all(isinstance(k, str) for k in metrics):
            raise SpecError("metrics: expected a sequence of summary() keys or a callable")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise SpecError(f"workers: expected a positive integer, found {workers!r}")
    return metrics


_BUILT: set[tuple[str, str, str | None, str | None]] = set()  # what _build_once built in this process


def _build_once(art: Artifacts, scenario: str | None, law: str | None, engine: str) -> None:
    """Compile the helpers once here, so that workers find them in the cache instead of racing to build them;
    once per process and artifacts, scenario and law (a tune calls sweep once per generation of its search)."""
    key = (str(art.folder), art.manifest.digest, scenario, law)
    if art.backend != "compiled" or engine != "fused" or key in _BUILT:
        return
    with contextlib.suppress(SmcgenError), np.errstate(all="ignore"):  # one run builds the native horizon
        simulate(art, scenario, law, engine="fused", force=True)
    _BUILT.add(key)


def _ordered(
    executor: cf.Executor, task: _Task, batches: Iterator[list[tuple[int, dict[str, Any]]]], in_flight: int
) -> Iterator[list[dict[str, Any]]]:
    """The rows of each batch, in order; at most ``in_flight`` batches submitted and not yet yielded."""
    window: collections.deque[cf.Future[list[dict[str, Any]]]] = collections.deque()
    exhausted = False
    try:
        while True:
            while not exhausted and len(window) < in_flight:
                batch = next(batches, None)
                if batch is None:
                    exhausted = True
                    break
                window.append(executor.submit(_batch, task, batch))
            if not window:
                return
            yield window.popleft().result()
    finally:
        for fut in window:
            fut.cancel()


def _interval(value: Any, what: str) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise SpecError(f"{what}: expected two numbers LO, HI, found {value!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
        raise SpecError(f"{what}: expected finite LO <= HI, found {lo}, {hi}")
    return lo, hi


def monte_carlo_runs(  # noqa: PLR0913  public API: the artifacts, the run count, a keyword per quantity drawn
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
    :func:`iter_monte_carlo_runs` draws the same runs lazily.
    """
    return list(
        iter_monte_carlo_runs(
            art,
            samples,
            seed=seed,
            scenario=scenario,
            x0_spread=x0_spread,
            amplitude=amplitude,
            frequency=frequency,
            vary=vary,
            noise_seeds=noise_seeds,
        )
    )


def iter_monte_carlo_runs(  # noqa: PLR0913  public API: monte_carlo_runs()'s keywords, drawn lazily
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
) -> Iterator[dict[str, Any]]:
    """The runs of :func:`monte_carlo_runs`, drawn one at a time (memory independent of ``samples``).

    Every argument is checked here, before the first run is drawn (:class:`SpecError`).
    """
    if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or samples < 1:
        raise SpecError(f"samples: expected a positive integer, found {samples!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise SpecError(f"seed: expected a non-negative integer, found {seed!r}")
    scen = art.scenario(scenario)
    if noise_seeds and not scen.get("noise"):
        raise SpecError(f"noise seeds: scenario {scen['name']!r} has no noise table")
    x0 = np.asarray(scen["x0"], float)
    try:
        spread = np.broadcast_to(np.asarray(x0_spread, float), x0.shape)
    except (TypeError, ValueError):
        raise SpecError(
            f"x0 spread: expected a number or {x0.size} numbers (one per state), found {x0_spread!r}"
        ) from None
    if not (np.all(np.isfinite(spread)) and np.all(spread >= 0)):
        raise SpecError(f"x0 spread: expected finite numbers >= 0, found {x0_spread!r}")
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
    return _Draws(x0, spread, amp, freq, vary, noise_seeds).runs(int(samples), int(seed))


@dataclass(frozen=True)
class _Draws:
    """What each Monte Carlo run is drawn from, checked: the scenario's x0 and its spread per state, the
    amplitude and frequency intervals, the interval of each varied parameter, and whether runs get noise seeds."""

    x0: npt.NDArray[np.float64]
    spread: npt.NDArray[np.float64]
    amp: tuple[float, float] | None
    freq: tuple[float, float] | None
    vary: dict[str, tuple[float, float]]
    noise_seeds: bool

    def runs(self, samples: int, seed: int) -> Iterator[dict[str, Any]]:
        rng = np.random.default_rng(seed)
        spread_any = bool(np.any(self.spread > 0))
        for i in range(samples):
            run: dict[str, Any] = {}
            if spread_any:
                run["x0"] = (self.x0 + rng.uniform(-self.spread, self.spread)).tolist()
            if self.amp is not None:
                run["disturbance_amplitude"] = float(rng.uniform(*self.amp))
            if self.freq is not None:
                run["disturbance_frequency"] = float(rng.uniform(*self.freq))
            if self.vary:
                run["overrides"] = {k: float(rng.uniform(*iv)) for k, iv in self.vary.items()}
            if self.noise_seeds:
                run["noise_seed"] = seed + i
            yield run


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


AGGREGATED = (
    "reach_time",
    "switch_time",
    "max_abs_sigma_after_switch",
    "iae",
    "ise",
    "control_energy",
    "control_total_variation",
    "peak_abs_u",
    "saturated_fraction",
)
#: values kept per metric for the exact median; beyond, a uniform sample of this many (docs/engines.md)
MEDIAN_SAMPLE = 1 << 20
#: metrics that are one number per state
_PER_STATE = ("final_state", "final_error")


#: override keys whose values are one number per input (CONTRACT.md 5.3, 5.8): their columns are named by the inputs
_PER_INPUT = ("scenario.u_max", "scenario.du_max", "scenario.actuator_tau")
#: run keys with one number per disturbance
_PER_DISTURBANCE = ("disturbance_amplitude", "disturbance_frequency")


def _inputs_of(run: dict[str, Any], states: Sequence[str], names: dict[str, Sequence[str]]) -> dict[str, Any]:
    """The columns of a run's inputs, vectors' entries named as the spec names them where it does (``x0_<state>``,
    ``scenario.u_max_<input>``, ``disturbance_amplitude_<disturbance>``), else numbered from 1."""
    out: dict[str, Any] = {}
    for k, v in run.items():
        if k == "overrides":
            for key, val in v.items():
                labels = names.get("inputs") if key in _PER_INPUT else states if key == "scenario.x0" else None
                out.update(_flat(key, val, labels))
        else:
            labels = states if k == "x0" else names.get("disturbances") if k in _PER_DISTURBANCE else None
            out.update(_flat(k, v, labels))
    return out


def _row(
    run: dict[str, Any], res: dict[str, Any], states: Sequence[str], names: dict[str, Sequence[str]] | None = None
) -> dict[str, Any]:
    row: dict[str, Any] = {"run": res["run"]}
    row.update(_inputs_of(run, states, names or {}))
    for k, v in res.items():
        if k not in ("run", "result"):
            row.update(_flat(k, v, states if k in _PER_STATE else None))
    return row


class SweepWriter:
    """``runs.csv`` written row by row, and ``sweep.json`` at the end, in the folder ``out``.

    The table goes to a temporary file in ``out`` that becomes ``runs.csv`` on :meth:`close`
    (``os.replace``); on :meth:`abort` (an interrupted sweep) the rows written so far become
    ``runs.partial.csv``.  Counts, min and max of each metric are exact; the median is exact up
    to :data:`MEDIAN_SAMPLE` values, else that of a uniform sample of them (``sweep.json`` says
    which).  The columns: ``run``, the inputs (``columns``), then the metrics; a row with other
    columns is refused (:class:`SpecError`).  Write failures raise :class:`SmcgenIOError`
    naming the file.
    """

    def __init__(
        self, out: str | Path, columns: Sequence[str], states: Sequence[str],
        names: dict[str, Sequence[str]] | None = None,
    ) -> None:  # fmt: skip
        import tempfile

        self.out = Path(out)
        self.states = list(states)
        self.names = dict(names or {})  # the spec's inputs and disturbances, for the columns of vectors
        self.header = ["run", *(c for c in columns if c != "run")]
        self.rows = 0
        self.counts = {"ok": 0, "refused": 0, "failed": 0}
        self.verdicts: dict[str, int] = {}  # CONTRACT.md 5.9: runs per verdict (refused runs have none)
        self.values: dict[str, array[float]] = {k: array("d") for k in AGGREGATED}
        self.seen: dict[str, int] = dict.fromkeys(AGGREGATED, 0)
        self.lo: dict[str, float] = {}
        self.hi: dict[str, float] = {}
        self._rng = random.Random(0)
        self.path = self.out / "runs.csv"
        try:
            self.out.mkdir(parents=True, exist_ok=True)
            fd, self.tmp = tempfile.mkstemp(dir=self.out, prefix=".runs.csv.", suffix=".tmp")
            self._fh = os.fdopen(fd, "w", newline="")
        except OSError as exc:
            raise SmcgenIOError(f"cannot write {self.path}: {exc.strerror or exc}") from None
        self._csv = csv.DictWriter(self._fh, fieldnames=self.header, lineterminator="\n")
        self._io(self._csv.writeheader)

    def _io(self, fn: Callable[..., Any], *a: Any) -> None:
        try:
            fn(*a)
        except OSError as exc:
            self._discard()
            raise SmcgenIOError(f"cannot write {self.path}: {exc.strerror or exc}") from None

    def add(self, run: dict[str, Any], res: dict[str, Any]) -> None:
        row = _row(run, res, self.states, self.names)
        extra = [k for k, v in row.items() if k not in self._csv.fieldnames and v is not None]
        if extra:
            self._discard()
            raise SpecError(f"run {res['run']}: column {extra[0]!r} is not among the sweep's columns {self.header}")
        cells = {k: ("" if v is None else (repr(v) if isinstance(v, float) else v)) for k, v in row.items()}
        self._io(self._csv.writerow, {k: cells.get(k, "") for k in self.header})
        self.rows += 1
        status = str(res.get("status", ""))
        kind = "ok" if status == "ok" else "refused" if status.startswith("refused") else "failed"
        self.counts[kind] += 1
        verdict = res.get("verdict")
        if isinstance(verdict, str):
            self.verdicts[verdict] = self.verdicts.get(verdict, 0) + 1
        if kind == "ok":
            for key in AGGREGATED:
                v = res.get(key)
                if isinstance(v, (int, float)) and not isinstance(v, bool):
                    self._keep(key, float(v))

    def _keep(self, key: str, v: float) -> None:
        if not math.isfinite(v):
            return
        self.lo[key] = min(self.lo.get(key, v), v)
        self.hi[key] = max(self.hi.get(key, v), v)
        self.seen[key] += 1
        vals = self.values[key]
        if len(vals) < MEDIAN_SAMPLE:
            vals.append(v)
        else:  # reservoir sampling: every value so far equally likely to be kept
            j = self._rng.randrange(self.seen[key])
            if j < MEDIAN_SAMPLE:
                vals[j] = v

    def summary(self, extra: dict[str, Any] | None = None) -> dict[str, Any]:
        agg: dict[str, Any] = {}
        for key in AGGREGATED:
            if self.seen[key]:
                agg[key] = {
                    "min": self.lo[key],
                    "median": float(np.median(np.frombuffer(self.values[key], float))),
                    "max": self.hi[key],
                    "count": self.seen[key],
                }
                if self.seen[key] > MEDIAN_SAMPLE:
                    agg[key]["median_of_sample"] = MEDIAN_SAMPLE
        return {"runs": self.rows, **self.counts, "verdicts": dict(self.verdicts), "metrics": agg, **(extra or {})}

    def close(self, extra: dict[str, Any] | None = None) -> Path:
        """``runs.csv`` into place, then ``sweep.json`` (both whole or absent)."""
        self._io(self._fh.close)
        try:
            os.chmod(self.tmp, NEW_FILE_MODE)
            os.replace(self.tmp, self.path)
        except OSError as exc:
            self._discard()
            raise SmcgenIOError(f"cannot write {self.path}: {exc.strerror or exc}") from None
        summary = self.summary(extra)
        atomic_write(self.out / "sweep.json", json.dumps(json_safe(summary), indent=1, allow_nan=False) + "\n")
        return self.out

    def abort(self) -> Path | None:
        """Keep the rows written so far as ``runs.partial.csv`` (None if there are none)."""
        try:
            self._fh.close()
            if self.rows:
                partial = self.out / "runs.partial.csv"
                os.chmod(self.tmp, NEW_FILE_MODE)
                os.replace(self.tmp, partial)
                return partial
        except OSError:
            pass
        self._discard()
        return None

    def _discard(self) -> None:
        try:
            self._fh.close()
        except OSError:
            pass
        if os.path.exists(self.tmp):
            os.unlink(self.tmp)


def _columns(
    runs: Iterable[dict[str, Any]], metrics: Sequence[str], states: Sequence[str],
    names: dict[str, Sequence[str]] | None = None,
) -> list[str]:  # fmt: skip
    """The columns of runs.csv: the runs' inputs (in order of appearance), then the metrics."""
    cols: dict[str, None] = {}
    for run in runs:
        cols.update(dict.fromkeys(_inputs_of(run, states, names or {})))
    for k in metrics:
        if k in _PER_STATE:
            cols.update(dict.fromkeys(f"{k}_{s}" for s in states))
        elif k != "run":
            cols[k] = None
    return list(cols)


def write_sweep(  # noqa: PLR0913  public API: folder, runs, rows, states, and SweepWriter's optional tables
    out: str | Path,
    runs: Sequence[dict[str, Any]],
    results: Sequence[dict[str, Any]],
    states: Sequence[str],
    extra: dict[str, Any] | None = None,
    names: dict[str, Sequence[str]] | None = None,
) -> Path:
    """``runs.csv`` (a row per run: its inputs and metrics) and ``sweep.json`` (what was run, aggregates).

    ``names``: the spec's ``inputs`` and ``disturbances``, naming the columns of per-input and per-disturbance
    vectors (numbered from 1 without)."""
    rows = [_row(run, res, states, names) for run, res in zip(runs, results, strict=True)]
    header: dict[str, None] = {}
    for row in rows:
        header.update(dict.fromkeys(row))
    writer = SweepWriter(out, list(header), states, names)
    try:
        for run, res in zip(runs, results, strict=True):
            writer.add(run, res)
    except BaseException:
        writer._discard()
        raise
    return writer.close(extra)


def split_interval(text: str, what: str) -> tuple[float, float]:
    """``"LO:HI"`` -> the two numbers, unchecked (``sweep``'s and ``tune``'s options check their own range)."""
    parts = text.split(":")
    if len(parts) != 2:
        raise SpecError(f"{what}: expected LO:HI, found {text!r}")
    try:
        lo, hi = float(parts[0]), float(parts[1])
    except ValueError:
        raise SpecError(f"{what}: expected LO:HI with numbers, found {text!r}") from None
    return lo, hi


def parse_interval(text: str | None, what: str) -> tuple[float, float] | None:
    """``"LO:HI"`` -> (LO, HI)."""
    if text is None:
        return None
    return _interval(split_interval(text, what), what)


def _read_runs(path: str) -> list[dict[str, Any]]:
    from smcgen import MAX_INPUT_BYTES, InputRefused, parse_json, read_bytes

    try:
        data = parse_json(read_bytes(path, MAX_INPUT_BYTES), f"--runs: {path}", SpecError)
    except InputRefused as exc:  # /dev/zero, a FIFO: refused, never read (issue 27)
        raise SpecError(f"--runs: {exc}") from None
    except OSError as exc:
        raise SpecError(f"--runs: cannot read {path}: {exc.strerror}") from None
    if not isinstance(data, list) or not data:
        raise SpecError(f"--runs: expected a non-empty JSON list of runs in {path}")
    try:
        return [_check_run(i, r) for i, r in enumerate(data)]
    except SpecError as exc:
        raise SpecError(f"--runs {path}: {exc}") from None


class _Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread so that the sweep stops its workers and keeps its rows."""


def _on_sigterm(signum: int, frame: Any) -> None:
    raise _Terminated


def _vary_option(items: Sequence[str]) -> dict[str, tuple[float, float]]:
    """``--vary NAME=LO:HI`` (repeated) -> {NAME: (LO, HI)}."""
    vary: dict[str, tuple[float, float]] = {}
    for item in items:
        name, sep, iv = item.partition("=")
        interval = parse_interval(iv, f"--vary {name}") if sep and name else None
        if interval is None:
            raise SpecError(f"--vary: expected NAME=LO:HI, found {item!r}")
        vary[name.strip()] = interval
    return vary


def _cli_options(a: Any) -> dict[str, Any]:
    """The options of ``smcgen sweep`` checked, in their order; those of the Monte Carlo draw as keyword
    arguments of :func:`iter_monte_carlo_runs` (and the ``monte_carlo`` entry of sweep.json)."""
    if (a.runs is None) == (a.samples is None):
        raise SpecError("sweep: give either --runs FILE or --samples N")
    if a.workers is not None and a.workers < 1:
        raise SpecError("--workers: expected a positive integer")
    if a.samples is not None and a.samples < 1:
        raise SpecError("--samples: expected a positive integer")
    if a.seed < 0:
        raise SpecError(f"--seed: expected a non-negative integer, found {a.seed}")
    if not (math.isfinite(a.x0_spread) and a.x0_spread >= 0):
        raise SpecError(f"--x0-spread: expected a finite number >= 0, found {a.x0_spread}")
    vary = _vary_option(a.vary)
    amplitude = parse_interval(a.amplitude, "--amplitude")
    frequency = parse_interval(a.frequency, "--frequency")
    return {
        "seed": a.seed,
        "x0_spread": a.x0_spread,
        "amplitude": amplitude,
        "frequency": frequency,
        "vary": vary,
        "noise_seeds": a.noise_seeds,
    }


def _cli_runs(
    art: Artifacts, samples: int | None, scenario: str, draw: dict[str, Any], runs_in: list[dict[str, Any]] | None
) -> tuple[Iterable[dict[str, Any]], list[dict[str, Any]], int]:
    """The runs of ``smcgen sweep`` (those of --runs, or drawn lazily), the runs its columns are read from
    (every drawn run has the same keys: the first), and their number."""
    if runs_in is not None:
        return runs_in, runs_in, len(runs_in)
    assert samples is not None  # _cli_options: --runs or --samples
    runs = iter_monte_carlo_runs(art, samples, scenario=scenario, **draw)
    first = next(iter_monte_carlo_runs(art, 1, scenario=scenario, **draw))
    return runs, [first], samples


def _write_rows(
    writer: SweepWriter, rows: Generator[dict[str, Any], None, None], pending: collections.deque[dict[str, Any]]
) -> None:
    """Each row of the sweep to ``runs.csv`` with the inputs of its run, as it comes."""
    try:
        for res in rows:
            writer.add(pending.popleft(), res)
    finally:
        rows.close()


def _report(writer: SweepWriter, out: Path, heading: str, wall: float, plot: bool) -> int:
    """What ``smcgen sweep`` prints once the sweep is written, and its exit code."""
    n, c = writer.rows, writer.counts
    print(
        f"{heading}, {n} runs in {wall:.2f} s "
        f"({n / wall:.0f} runs/s); {c['ok']} ok, {c['refused']} refused, {c['failed']} failed"
    )
    if writer.verdicts:  # CONTRACT.md 5.9: whether the controller did its job, run by run
        order = ["settled", "not settled", "diverged", "failed"]
        counted = sorted(writer.verdicts, key=lambda v: order.index(v) if v in order else len(order))
        print("  verdicts: " + ", ".join(f"{writer.verdicts[v]} {v}" for v in counted))
    print(f"results: {out}", file=sys.stdout)
    if plot and n:
        from .plot import plot_sweep

        figures = plot_sweep(out)
        print(f"figures: {figures[0].parent if figures else out} ({len(figures)} PNG)")
    if c["ok"] == 0 and c["failed"]:
        print(
            f"smcgen: error: no run of the sweep ended ok ({c['failed']} failed, {c['refused']} refused); "
            f"the rows are in {out / 'runs.csv'}",
            file=sys.stderr,
        )
        return 3
    if c["ok"] == 0:
        print(
            f"smcgen: error: every run was refused (their values break a rule of the spec or a design check); "
            f"the reasons are in {out / 'runs.csv'}",
            file=sys.stderr,
        )
        return 2
    return 0


def run_cli(a: Any) -> int:
    """``smcgen sweep``: see ``smcgen sweep --help`` and docs/engines.md."""
    draw = _cli_options(a)
    if a.out:
        check_output_dir(a.out)
    runs_in = _read_runs(a.runs) if a.runs else None  # read before any work is done
    from smcgen import resolve_artifacts

    art = resolve_artifacts(a.spec, a.artifacts)
    scen = art.scenario(a.scenario)
    states = art.manifest["states"]
    names: dict[str, Sequence[str]] = {
        "inputs": list(art.manifest["inputs"]),
        "disturbances": list(art.manifest["disturbances"]),
    }
    runs, first, total = _cli_runs(art, a.samples, scen["name"], draw, runs_in)
    columns = _columns(first, DEFAULT_METRICS, states, names)
    law = a.law or art.manifest["law"]
    from smcgen import plant_units

    units = plant_units(art.manifest["spec"]["plant"])
    out = Path(a.out) if a.out else Path("results") / art.name / f"sweep_{scen['name']}"
    check_output_dir(out)
    workers = _capped(a.workers)
    writer = SweepWriter(out, columns, states, names)
    old = signal.signal(signal.SIGTERM, _on_sigterm) if threading.current_thread() is threading.main_thread() else None
    t0 = time.perf_counter()
    runs_iter = iter(runs)
    try:
        # the inputs of each row: the runs are drawn once, here, and sent to the workers
        pending: collections.deque[dict[str, Any]] = collections.deque()

        def feed() -> Iterator[dict[str, Any]]:
            for run in runs_iter:
                pending.append(run)
                yield run

        rows = iter_sweep(
            art,
            feed(),
            scenario=scen["name"],
            law=law,
            engine=a.engine,
            workers=workers,
            progress=not a.no_progress,
            total=total,
        )
        _write_rows(writer, rows, pending)
        wall = time.perf_counter() - t0
        n = writer.rows
        writer.close(
            extra={
                "spec": str(a.spec),
                "artifacts": str(art.folder),
                "scenario": scen["name"],
                "law": law,
                "engine": a.engine,
                "workers": workers,
                "wall_s": wall,
                "runs_per_s": n / wall if wall > 0 else None,
                # the names (and [plant] units, where the spec gives them) the figures label their axes with
                "states": list(states),
                "inputs": list(art.manifest["inputs"]),
                **({"units": units} if units else {}),
                "monte_carlo": None if a.runs else {"samples": a.samples, **draw},
            }
        )
    except BaseException as exc:
        partial = writer.abort()  # what was computed is kept
        kept = f"the {writer.rows} runs done are in {partial}" if partial else "no run was done"
        if isinstance(exc, _Terminated):
            print(f"smcgen: terminated (SIGTERM); {kept}", file=sys.stderr)
            return 143
        if partial:
            print(f"smcgen: the sweep stopped; {kept}", file=sys.stderr)
        raise
    finally:
        if old is not None:
            signal.signal(signal.SIGTERM, old)
    heading = f"{art.name} / {scen['name']}: law {law}, engine {a.engine}"
    return _report(writer, out, heading, wall, getattr(a, "plot", False))
