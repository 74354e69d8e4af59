"""The loop engine's per-sample work, counted rather than timed (issue 28).

The loop engine (``smcgen.engines.simulator._loop``) evaluates the compiled step once per sample. Every
Python-level call it makes is counted with ``sys.setprofile`` (a Python function entered, a C
function called from Python code) and every Python line with ``sys.settrace``, over two horizons
N1 < N2 of the same run; the marginal count per sample is ``(c(N2) - c(N1)) / (N2 - N1)``. N1 and
N2 are multiples of the check interval (512 samples), so the marginal is exact: what the engine
does per block of ``RING`` samples and per check, divided by their lengths. Nothing is timed, so
the test does not depend on the machine; one more Python call (or line) per sample fails it.
"""

from __future__ import annotations

import sys
from typing import Any

import numpy as np
import pytest

from smcgen.engines import simulator as sim
from smcgen.engines.interface import RunInputs

N1, N2 = 1024, 3072

# The budget, exact: per block of RING = 64 samples and per check of CHECK_EVERY = 512 samples.
# Per block _loop makes no Python-level call: `deque` and `map` are types, the 64 evaluations of
# the step are called by `map` from C, slicing and copying memoryviews are operators. Its 5 lines
# per block: the `for` over the blocks, the inputs' memoryview copy, `deque(map(evaluate, selves), 0)`,
# the records' copy, the state's copy. Per check it calls min(), np.maximum.reduce, np.minimum.reduce
# and math.isfinite twice (5 calls; first_bad's exact search only runs for a block that fails the
# filter) in 10 lines (the `for` over the checks, stop, full, the block loop's end, `if full < stop`,
# x_stop, the chunk, its maximum and minimum, the filter, `continue`). Without and with limits the
# loop is the same (the limits are a constant input bound once per run).
CALLS_PER_BLOCK, CALLS_PER_CHECK = 0, 5
LINES_PER_BLOCK, LINES_PER_CHECK = 5, 10
CALLS_PER_SAMPLE = CALLS_PER_BLOCK / sim.RING + CALLS_PER_CHECK / sim.CHECK_EVERY  # 5/512 = 0.0098
LINES_PER_SAMPLE = LINES_PER_BLOCK / sim.RING + LINES_PER_CHECK / sim.CHECK_EVERY  # 50/512 = 0.098


def _count(run: Any, event_kind: str) -> int:
    """Profile (``"calls"``) or trace (``"lines"``) events while ``run()`` runs."""
    count = 0

    def profile(frame: Any, event: str, arg: Any) -> None:
        nonlocal count
        if event in ("call", "c_call"):
            count += 1

    def trace(frame: Any, event: str, arg: Any) -> Any:
        nonlocal count
        if event == "line":
            count += 1
        return trace

    if event_kind == "calls":
        sys.setprofile(profile)
        try:
            run()
        finally:
            sys.setprofile(None)
    else:
        sys.settrace(trace)
        try:
            run()
        finally:
            sys.settrace(None)
    return count


def _runner(art: Any, overrides: dict[str, Any] | None, N: int) -> Any:
    """The plan's loop run of the paper's nominal adaptive run, cut to its first N samples."""
    rv = art.resolve("adaptive", "nominal", overrides)
    plan = sim._plan(art, rv, "loop", 1.0, 1.0)
    assert plan.structure.limits == bool(overrides)
    W3, NZ = plan.W3[:N], plan.NZ[:N]
    extras = [e[:N] if e.ndim == 2 else e for e in plan.extras]

    def run() -> Any:
        return plan.run(RunInputs(plan.x0, plan.xc0, rv.p, W3, NZ, rv.scenario.dt, 1e8, extras))

    run()  # the ring and the step are built before counting
    return run


def _per_sample(art: Any, overrides: dict[str, Any] | None, kind: str) -> float:
    c1 = _count(_runner(art, overrides, N1), kind)
    c2 = _count(_runner(art, overrides, N2), kind)
    return (c2 - c1) / (N2 - N1)


LIMITS = {"scenario.u_max": [50.0], "scenario.du_max": [400.0]}


@pytest.mark.parametrize("overrides", [None, LIMITS], ids=["plain", "limits"])
def test_the_loop_engine_makes_no_python_call_per_sample(paper_artifacts, overrides):
    calls = _per_sample(paper_artifacts, overrides, "calls")
    lines = _per_sample(paper_artifacts, overrides, "lines")
    assert 0 < calls <= CALLS_PER_SAMPLE, calls
    assert 0 < lines <= LINES_PER_SAMPLE, lines


def test_the_count_sees_one_more_call_per_sample(paper_artifacts, monkeypatch):
    """The counter is not blind to the step's evaluations: one Python wrapper per sample adds 2 calls
    (the wrapper and the evaluation it calls from Python) and its line."""
    take = sim._take_ring

    def planted(step: Any, layout: Any) -> Any:
        ring = take(step, layout)
        evaluate = ring.evaluate

        def wrapper(me: Any) -> Any:
            return evaluate(me)

        ring.evaluate = wrapper
        return ring

    monkeypatch.setattr(sim, "_take_ring", planted)
    monkeypatch.setattr(sim, "_give_ring", lambda step, layout, ring: None)  # not back into the cache
    calls = _per_sample(paper_artifacts, None, "calls")
    lines = _per_sample(paper_artifacts, None, "lines")
    assert calls > 2 and calls - 2 <= CALLS_PER_SAMPLE, calls
    assert lines > 1 and lines - 1 <= LINES_PER_SAMPLE, lines


def test_the_loop_engine_evaluates_the_step_once_per_sample(paper_artifacts, monkeypatch):
    """The same wrapper counts the evaluations themselves: N per run of N samples, and the run's numbers."""
    seen = []
    take = sim._take_ring

    def counted(step: Any, layout: Any) -> Any:
        ring = take(step, layout)
        evaluate = ring.evaluate

        def wrapper(me: Any) -> Any:
            seen.append(1)
            return evaluate(me)

        ring.evaluate = wrapper
        return ring

    plain = _runner(paper_artifacts, None, 1000)()
    monkeypatch.setattr(sim, "_take_ring", counted)
    monkeypatch.setattr(sim, "_give_ring", lambda step, layout, ring: None)
    again = _runner(paper_artifacts, None, 1000)
    seen.clear()
    X, LOG, failed = again()
    assert len(seen) == 1000 and failed is None
    assert np.array_equal(X, plain[0]) and np.array_equal(LOG, plain[1])


def test_concurrent_loop_runs_each_take_their_own_ring(paper_artifacts):
    """Threads running the same plan at once (a thread-pool sweep) each take a ring of their own."""
    import concurrent.futures as cf

    rv = paper_artifacts.resolve("adaptive", "nominal")
    plan = sim._plan(paper_artifacts, rv, "loop", 1.0, 1.0)
    W3, NZ = plan.W3, plan.NZ  # 20000 samples: longer than the interpreter's switch interval (5 ms)
    starts = [plan.x0 * (1 + 0.1 * i) for i in range(6)]

    def run(x0: np.ndarray) -> Any:
        return plan.run(RunInputs(x0, plan.xc0, rv.p, W3, NZ, rv.scenario.dt, 1e8, plan.extras))

    serial = [run(x0) for x0 in starts]
    with cf.ThreadPoolExecutor(3) as ex:
        got = list(ex.map(run, starts * 3))
    for (X, LOG, failed), (Xs, LOGs, fs) in zip(got, serial * 3, strict=True):
        assert failed is fs is None and np.array_equal(X, Xs) and np.array_equal(LOG, LOGs)
    assert len({X[-1].tobytes() for X, _, _ in serial}) == len(starts)
