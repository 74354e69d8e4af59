"""The thin simulator: CONTRACT.md section 3, calling the generated step function.

Imports CasADi and NumPy only.  The disturbance is evaluated for the whole
horizon at once (at t_k and t_k + dt/2, t_k = k dt from k), the noise is
pre-sampled, and the "loop" engine calls the compiled step through
``Function.buffer()`` with preallocated arrays.
"""

from __future__ import annotations

import functools
import json
import math
import operator
import os
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..core._hashing import atomic_open, atomic_write, file_sha256, finite_or_none, json_safe
from ..core.errors import SmcgenIOError, SpecError
from ..laws import LogLayout
from ..runtime.loader import Artifacts
from .fused import first_bad
from .interface import EngineRun, RunInputs, RunOutput
from .steps import Structure, initial_state, limit_vector, log_fields, step_function, structure_of

__all__ = [
    "ENGINES",
    "SimulationResult",
    "band_limited_noise",
    "check_memory",
    "input_gain_rcond",
    "memory_limit",
    "reference_values",
    "simulate",
    "write_results",
]

ENGINES = ("loop", "fused")
CHECK_EVERY = 512  # samples between checks for NaN/Inf and the state bound
RING = 64  # samples per block of the loop engine: one buffer of the step per row (divides CHECK_EVERY)


@dataclass
class SimulationResult:
    """Arrays of one run; rows are samples k = 0..N-1 (``x_final`` is x_N)."""

    law: str
    engine: str
    scenario: str
    dt: float
    t: np.ndarray
    x: np.ndarray
    x_final: np.ndarray
    u: np.ndarray
    s: np.ndarray
    sigma: np.ndarray
    vhat: np.ndarray
    mode: np.ndarray
    guard: np.ndarray
    switched: np.ndarray
    status: str = "ok"
    failed_at: int | None = None
    wall_s_per_run: float = 0.0
    backend: str = "compiled"
    epsilon: float = math.nan
    states: list[str] = field(default_factory=list)
    inputs: list[str] = field(default_factory=list)  # the spec's input names (CSV columns stay u1..um)
    forced: list[str] = field(default_factory=list)  # design checks that failed and were run anyway
    overrides: dict[str, Any] = field(default_factory=dict)
    plant_substeps: int = 1  # K: RK4 steps of the plant per sample (CONTRACT.md 5.5)
    u_cmd: np.ndarray | None = None  # with actuator limits: the commanded input (u is the applied one)
    limits: dict[str, Any] | None = None  # with actuator limits: u_max, du_max, anti_windup (CONTRACT.md 5.3)
    x_ref: np.ndarray | None = None  # with a reference: x_r(t_k) per row (CONTRACT.md 5.2)
    x_ref_final: np.ndarray | None = None  # x_r(t_N)
    #: CONTRACT.md 5.10, with [observer]: the estimates z-hat_k the law ran at (columns est_<coordinate>)
    estimates: np.ndarray | None = None
    estimate_names: list[str] = field(default_factory=list)
    # CONTRACT.md 5.9: what the verdict reads beyond the arrays ([plant] scales, [scenario.X.settle], the bound)
    scales: tuple[float, ...] | None = None
    settle: Any = None  # smcgen.core.rules.SettleValues or None
    state_bound: float = 1e8
    plant: dict[str, Any] | None = None  # CONTRACT.md 5.8: true_plant, delay, actuator_tau where given

    @property
    def error(self) -> np.ndarray:
        """x_k - x_r(t_k) (x_k without a reference): what iae and ise measure."""
        return self.x if self.x_ref is None else self.x - self.x_ref

    @property
    def final_error(self) -> np.ndarray:
        """x_N - x_r(t_N) (CONTRACT.md 5.2; x_N without a reference)."""
        return self.x_final if self.x_ref_final is None else self.x_final - self.x_ref_final

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    @property
    def saturated(self) -> np.ndarray:
        """Samples at which the applied input differs from the commanded one (any input; CONTRACT.md 5.3)."""
        if self.u_cmd is None:
            return np.zeros(len(self.t), bool)
        return np.asarray((self.u != self.u_cmd).any(axis=1))

    @property
    def saturated_fraction(self) -> float:
        """The share of samples with ubar_k != u_k (0 without actuator limits)."""
        return float(self.saturated.mean()) if len(self.t) and self.u_cmd is not None else 0.0

    def summary(self) -> dict[str, Any]:
        """The metrics of CONTRACT.md section 4 (``summary.json``)."""
        with np.errstate(over="ignore", invalid="ignore"):  # a failed run may hold huge or Inf values
            return self._summary()

    def _summary(self) -> dict[str, Any]:
        # one pass per quantity over the logged columns, first indices by argmax (a sweep computes this
        # for every run: it was a tenth of a run's time); the sums are NumPy's as before, the same bits
        dt, t = self.dt, self.t
        sig = self.sigma
        ns = np.abs(sig[:, 0]) if sig.shape[1] == 1 else np.sqrt(np.add.reduce(sig * sig, axis=1))
        reach = _first(ns <= self.epsilon)
        sw = _first(self.switched > 0.5)
        g = self.guard > 0.5
        events = int(np.count_nonzero(g))
        episodes = int(np.count_nonzero(g[1:] & ~g[:-1]) + (1 if g.size and g[0] else 0)) if events else 0
        after = float(ns[sw:].max()) if sw is not None else None
        u = np.ascontiguousarray(self.u)
        du = 0.0
        if len(u) > 1:  # np.abs(np.diff(u, axis=0)).sum() with one temporary: the same differences, the same sum
            d = np.subtract(u[1:], u[:-1])
            du = np.abs(d, out=d).sum()
        err, err_N = self.error, self.final_error  # x - x_r with a reference: computed once for the verdict too
        return {
            "law": self.law,
            "engine": self.engine,
            "backend": self.backend,
            "scenario": self.scenario,
            "inputs": list(self.inputs),
            "steps": len(t),
            "dt": dt,
            "plant_substeps": self.plant_substeps,
            "status": self.status,
            "failed_at": self.failed_at,
            "wall_s_per_run": self.wall_s_per_run,
            "reach_time": float(t[reach]) if reach is not None else None,
            "switch_time": float(t[sw]) if sw is not None else None,
            "final_state": [finite_or_none(v) for v in self.x_final],
            "max_abs_sigma_after_switch": after,
            "guard_events": events,
            "guard_episodes": episodes,
            "final_error": [finite_or_none(v) for v in err_N],
            "iae": float(dt * np.abs(err).sum()),
            "ise": float(dt * (err**2).sum()),
            "control_energy": float(dt * (u**2).sum()),
            "control_total_variation": float(du),
            "peak_abs_u": float(np.abs(u).max()) if u.size else None,
            "saturated_fraction": self.saturated_fraction,
            "limits": self.limits,
            "overrides": self.overrides,
            "forced": self.forced,
            "plant": self.plant,
            **self._verdict(err, err_N),
        }

    def verdict(self) -> dict[str, Any]:
        """CONTRACT.md 5.9: ``verdict``, its reason, the window and per state the settling time, overshoot,
        final error, scale and band (:func:`smcgen.core.metrics.verdict`)."""
        return self._verdict(self.error, self.final_error)

    def _verdict(self, err: np.ndarray, err_N: np.ndarray) -> dict[str, Any]:
        from ..core.metrics import verdict

        st = self.settle
        return verdict(
            self.t, err, err_N, self.status, self.dt, self.states or
            [f"x{i + 1}" for i in range(self.x.shape[1])], self.scales,
            None if st is None else st.band, None if st is None else st.fraction,
            None if st is None else st.window, self.state_bound,
        )  # fmt: skip


def _times(rows: int, dt: float) -> np.ndarray:
    """t_k = k dt, k < rows: ``np.arange(rows) * dt`` (the same bits), read-only, kept for the next run."""
    key = (rows, dt)
    t = _TIMES.get(key)
    if t is None:
        t = np.arange(rows, dtype=float)
        t *= dt
        t.flags.writeable = False
        if len(_TIMES) >= 4:
            _TIMES.clear()
        _TIMES[key] = t
    return t


_TIMES: dict[tuple[int, float], np.ndarray] = {}


def _first(mask: np.ndarray) -> int | None:
    """The first index where ``mask`` holds, or None."""
    k = int(np.argmax(mask)) if mask.size else 0
    return k if mask.size and mask[k] else None


def band_limited_noise(  # noqa: PLR0913  the grid N, n, dt and Simulink's block parameters
    N: int, n: int, dt: float, power: Any, sample_time: float, seed: int
) -> np.ndarray:
    """Simulink's band-limited white noise, sampled at the controller rate (CONTRACT.md section 3).

    ``r = sample_time / dt`` samples per draw, ``draws ~ N(0, power / sample_time)``,
    ``n_k = draws[k // r]``.
    """
    r = round(sample_time / dt)
    rng = np.random.default_rng(seed)
    draws = rng.standard_normal((math.ceil(N / r), n)) * np.sqrt(np.asarray(power, float) / sample_time)
    return draws[np.arange(N) // r]


def _disturbance_grid(  # noqa: PLR0913  DisturbanceGrid.grid's inputs; tests, benchmarks call it so
    art: Artifacts,
    scen: dict[str, Any],
    N: int,
    dt: float,
    amplitude: Any = 1.0,
    frequency: Any = 1.0,
    substeps: int = 1,
    theta: Any = None,
) -> np.ndarray:
    """w_run at the RK4 stage times of every sample: shape (N, (2K + 1) m), read-only.

    K = 1: at t_k, t_k + dt/2, t_k + dt; K sub-steps: at the stage times of CONTRACT.md 5.5.
    ``w_run(t) = amplitude * w(frequency * t)`` per disturbance channel, with ``w``
    the scenario's generated function (evaluated in compiled code, see
    :mod:`smcgen.engines.fused`); 1 and 1 give the scenario as written.
    """
    from .fused import disturbance_grid, scaling

    amp = scaling(amplitude, art.m, "disturbance amplitude")
    freq = scaling(frequency, art.m, "disturbance frequency")
    return disturbance_grid(art).grid(scen["function"], N, dt, amp, freq, substeps, theta)


class PingPong:
    """Two ``Function.buffer()``s of the step that take turns: the loop engine before issue 28.

    Kept for benchmarks/run.py's loop variants (per sample two memoryview slice copies and one
    trigger from Python); the engine is now :class:`Ring` (see :func:`_loop`).

    ``z[j]`` is buffer j's memory ``[x, xc, log, w, nz, e]`` (``e``: the step's inputs after dt
    that change every sample, e.g. a reference); ``inputs[j]`` is its ``[w, nz, e]`` part,
    ``records[j]`` its ``[x, xc, log]`` part, ``triggers[j]`` evaluates the step from ``z[j]`` into
    ``z[1 - j]``'s x and xc and ``z[j]``'s log.  ``constants`` are the step's other inputs after dt
    (e.g. actuator limits), ``(index, vector)``; ``each`` the per-sample ones, ``(index, size)``.
    """

    def __init__(  # noqa: PLR0913  benchmarks/run.py's loop variants build it so
        self,
        step: Any,
        x0: np.ndarray,
        xc0: np.ndarray,
        p: np.ndarray,
        dt: float,
        m3: int,
        each: Sequence[tuple[int, int]] = (),
        constants: Sequence[tuple[int, np.ndarray]] = (),
    ) -> None:
        n, nc, nlog = len(x0), len(xc0), step.size1_out(2)
        self.rec = rec = n + nc + nlog  # the record of sample k: x_k, xc_k, log_k
        extra = sum(size for _, size in each)
        width = rec + m3 + n + extra  # and the inputs of sample k: w_k, nz_k, e_k
        self.z = (np.empty(width), np.empty(width))
        self.z[0][:n], self.z[0][n : n + nc] = x0, xc0
        self._pv, self._dtv = np.array(p, float), np.array([dt])
        self._constants = [(i, np.array(v, float)) for i, v in constants]
        self._buffers, self.triggers, self.inputs, self.records = [], [], [], []
        for me, other in ((self.z[0], self.z[1]), (self.z[1], self.z[0])):
            buf, trigger = step.buffer()
            mm, mo = me.data, other.data
            for i, a in enumerate(
                (
                    mm[:n],
                    mm[n : n + nc],
                    self._pv.data,
                    mm[rec : rec + m3],
                    mm[rec + m3 : rec + m3 + n],
                    self._dtv.data,
                )
            ):
                buf.set_arg(i, a)
            at = rec + m3 + n
            for i, size in each:
                buf.set_arg(i, mm[at : at + size])
                at += size
            for i, v in self._constants:
                buf.set_arg(i, v.data)
            for i, r in enumerate((mo[:n], mo[n : n + nc], mm[n + nc : rec])):
                buf.set_res(i, r)
            self._buffers.append(buf)  # a buffer must outlive its trigger
            self.triggers.append(trigger)
            self.inputs.append(mm[rec:])
            self.records.append(mm[:rec])


class Ring:
    """``B`` ``Function.buffer()``s of the step bound to the ``B + 1`` rows of one block (see :func:`_loop`).

    Row j of ``Z`` is the record ``[x, xc, log]`` of the block's sample j and row j of ``I`` its
    inputs ``[w, nz, e]`` (``e``: the step's inputs after dt that change every sample, e.g. a
    reference); buffer j reads x, xc from ``Z[j]`` and the inputs from ``I[j]``, and writes x, xc
    into ``Z[j + 1]`` and log into ``Z[j]``: evaluating buffers 0..B-1 in order runs B samples
    with nothing moved in between.  ``p``, ``dt`` and the constant inputs after dt (e.g. actuator
    limits, ``(index, size)`` in ``constants``) are bound to vectors of the ring that a run fills
    first; ``each`` are the per-sample inputs after dt, ``(index, size)``.  ``evaluate(selves[j])``
    evaluates buffer j (CasADi's ``Function.buffer()`` caller is ``partial(evaluate, self_j)``):
    ``collections.deque(map(evaluate, selves), 0)`` runs the block without a Python-level call.
    """

    def __init__(  # noqa: PLR0913  the layout _take_ring keys rings by
        self,
        step: Any,
        n: int,
        nc: int,
        m3: int,
        each: Sequence[tuple[int, int]] = (),
        constants: Sequence[tuple[int, int]] = (),
        size: int = RING,
    ) -> None:
        nlog = step.size1_out(2)
        self.size, self.rec = size, n + nc + nlog
        self.s = m3 + n + sum(k for _, k in each)
        rec, s = self.rec, self.s
        self.Z, self.I = np.zeros((size + 1, rec)), np.zeros((size, s))
        self.p, self.dt = np.zeros(step.size1_in(2)), np.zeros(1)
        self.constants = [(i, np.zeros(k)) for i, k in constants]
        mz, mi = self.Z.reshape(-1).data, self.I.reshape(-1).data
        self.zview, self.iview = mz, mi
        self.state = [mz[j * rec : j * rec + n + nc] for j in range(size + 1)]  # x, xc of each row
        self._buffers: list[Any] = []
        triggers: list[Any] = []
        for j in range(size):
            buf, trigger = step.buffer()
            r, o, i = j * rec, (j + 1) * rec, j * s
            args = [mz[r : r + n], mz[r + n : r + n + nc], self.p.data, mi[i : i + m3], mi[i + m3 : i + m3 + n],
                    self.dt.data]  # fmt: skip
            for a, arg in enumerate(args):
                buf.set_arg(a, arg)
            at = i + m3 + n
            for a, k in each:
                buf.set_arg(a, mi[at : at + k])
                at += k
            for a, v in self.constants:
                buf.set_arg(a, v.data)
            for a, res in enumerate((mz[o : o + n], mz[o + n : o + n + nc], mz[r + n + nc : r + rec])):
                buf.set_res(a, res)
            self._buffers.append(buf)  # a buffer must outlive its caller
            triggers.append(trigger)
        # CasADi's caller is partial(_function_buffer_eval, self): map that function over the selves
        fast = all(
            isinstance(t, functools.partial) and t.func is triggers[0].func and len(t.args) == 1 and not t.keywords
            for t in triggers
        )
        self.evaluate: Callable[[Any], Any] = triggers[0].func if fast else operator.call
        self.selves: list[Any] = [t.args[0] for t in triggers] if fast else triggers


_RINGS: dict[tuple[Any, ...], tuple[Any, list[Ring]]] = {}
_RINGS_SIZE = 16
_RINGS_LOCK = threading.Lock()


def _ring_key(step: Any, layout: tuple[Any, ...]) -> tuple[Any, ...]:
    return (id(step), *layout)


def _take_ring(step: Any, layout: tuple[Any, ...]) -> Ring:
    """A free ring of the step for this layout ``(n, nc, m3, each, constants)``, else a new one.

    Building a ring binds ``RING`` buffers, 13 arguments each for the paper's step (about 1.3 ms),
    so rings are kept for the next run of the same step: a repeated call, a sweep's runs.  A ring
    is used by one run at a time (a thread takes it from the free list and gives it back).
    """
    key = _ring_key(step, layout)
    with _RINGS_LOCK:
        entry = _RINGS.get(key)
        if entry is not None and entry[0] is step and entry[1]:
            return entry[1].pop()
    n, nc, m3, each, constants = layout
    return Ring(step, n, nc, m3, each, constants)


def _give_ring(step: Any, layout: tuple[Any, ...], ring: Ring) -> None:
    key = _ring_key(step, layout)
    with _RINGS_LOCK:
        entry = _RINGS.get(key)
        if entry is None or entry[0] is not step:  # the entry holds the step: its id stays its own
            while len(_RINGS) >= _RINGS_SIZE:
                _RINGS.pop(next(iter(_RINGS)))
            _RINGS[key] = entry = (step, [])
        if len(entry[1]) < 4:
            entry[1].append(ring)


def _loop_inputs(W3: np.ndarray, NZ: np.ndarray, extras: Sequence[np.ndarray]) -> np.ndarray:
    """The per-sample inputs of the horizon as one ``(N, s)`` array: rows ``[w_k, nz_k, e_k]``."""
    N, n = NZ.shape
    m3 = W3.shape[1]
    s = m3 + n + sum(e.shape[1] for e in extras if e.ndim == 2)
    IN = np.empty((N, s))
    IN[:, :m3] = W3
    IN[:, m3 : m3 + n] = NZ
    at = m3 + n
    for e in extras:
        if e.ndim == 2:
            IN[:, at : at + e.shape[1]] = e
            at += e.shape[1]
    return IN


def _loop(  # noqa: PLR0913  hot: run() and the prebuilt rows in one frame
    step: Any,
    x0: np.ndarray,
    xc0: np.ndarray,
    p: np.ndarray,
    W3: np.ndarray,
    NZ: np.ndarray,
    dt: float,
    bound: float,
    extras: Sequence[np.ndarray] = (),
    inputs: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, int | None]:
    """The "loop" engine: one ``Function.buffer()`` evaluation of the compiled step per sample.

    A :class:`Ring` of ``RING`` buffers of the step runs the horizon in blocks of ``RING``
    samples: per block Python copies the block's inputs into the ring (one memoryview copy),
    evaluates the buffers in order (``deque(map(evaluate, selves), 0)``: the iteration and the
    calls are in C, no Python-level call per sample), copies the block's records
    ``[x_k, xc_k, log_k]`` out (another) and moves x, xc of the block's end to its start.
    Per sample that leaves the evaluation of the step; per block a handful of calls
    (tests/test_loop_calls.py counts them).  ``extras`` are the step's inputs after dt:
    ``(N, size)`` arrays change every sample (they join the inputs' rows), vectors stay put.
    ``inputs``: the rows of :func:`_loop_inputs` for these ``W3``, ``NZ``, ``extras`` if already built.
    """
    N, n = NZ.shape
    nc, m3 = len(xc0), W3.shape[1]
    each = tuple((6 + i, e.shape[1]) for i, e in enumerate(extras) if e.ndim == 2)
    constants = tuple((6 + i, e) for i, e in enumerate(extras) if e.ndim == 1)
    layout = (n, nc, m3, each, tuple((i, len(e)) for i, e in constants))
    IN = _loop_inputs(W3, NZ, extras) if inputs is None else inputs
    ring = _take_ring(step, layout)
    rec, s, B = ring.rec, ring.s, ring.size
    ring.p[:] = p
    ring.dt[0] = dt
    for (_, v), (_, e) in zip(ring.constants, constants, strict=True):
        v[:] = e
    ring.Z[0, :n] = x0
    ring.Z[0, n : n + nc] = xc0
    R = np.empty((N + 1, rec))
    R[N, n + nc :] = np.nan  # there is no log row N
    mIN, mR = IN.reshape(-1).data, R.reshape(-1).data
    zview, iview, state, evaluate, selves = ring.zview, ring.iview, ring.state, ring.evaluate, ring.selves
    first, block_records, block_inputs = state[0], B * rec, B * s
    X, LOG = R[:, :n], R[:N, n + nc :]
    flat, high, low, isfinite = R.reshape(-1), np.maximum.reduce, np.minimum.reduce, math.isfinite
    failed = None
    for start in range(0, N, CHECK_EVERY):  # CHECK_EVERY is a multiple of RING
        stop = min(start + CHECK_EVERY, N)
        full = start + (stop - start) // B * B
        for k in range(start, full, B):
            iview[:] = mIN[k * s : k * s + block_inputs]
            deque(map(evaluate, selves), 0)
            mR[k * rec : k * rec + block_records] = zview[:block_records]
            first[:] = state[B]  # x, xc after the block: the next block's start
        if full < stop:  # the last samples of the horizon: the ring's first stop - full buffers
            j = stop - full
            iview[: j * s] = mIN[full * s : stop * s]
            deque(map(evaluate, selves[:j]), 0)
            mR[full * rec : stop * rec] = zview[: j * rec]
            first[:] = state[j]
        R[stop, : n + nc] = ring.Z[0, : n + nc]  # x_stop, for the check (sample stop records it again)
        # the check's filter: the records of the samples and x_stop, contiguous, every entry finite and within
        # the bound clears them (a failure has a non-finite log entry or a state beyond it); else the exact search
        chunk = flat[start * rec : stop * rec + n]
        top, bottom = high(chunk), low(chunk)
        if isfinite(top) and isfinite(bottom) and top <= bound and bottom >= -bound:
            continue
        failed = first_bad(X, LOG, start, stop, bound)
        if failed is not None:
            break
    _give_ring(step, layout, ring)
    return X, LOG, failed


class _LoopRun:
    """The loop engine's run of one plan: :func:`_loop` with the inputs' rows built once for the plan's arrays."""

    def __init__(self, step: Any) -> None:
        self.step = step
        self._inputs: tuple[tuple[Any, ...], np.ndarray] | None = None

    def __call__(self, inputs: RunInputs) -> RunOutput:
        x0, xc0, p, W3, NZ, dt = inputs.x0, inputs.xc0, inputs.p, inputs.W3, inputs.NZ, inputs.dt
        bound, extras = inputs.bound, inputs.extras
        held = self._inputs
        arrays = (W3, NZ, *extras)
        if held is None or len(held[0]) != len(arrays) or any(a is not b for a, b in zip(held[0], arrays)):
            held = self._inputs = (arrays, _loop_inputs(W3, NZ, extras))
        return _loop(self.step, x0, xc0, p, W3, NZ, dt, bound, extras, held[1])


def simulate(  # noqa: PLR0913  keyword-only: the options of `smcgen simulate`
    art: Artifacts,
    scenario: str | None = None,
    law: str | None = None,
    *,
    overrides: dict[str, Any] | None = None,
    engine: str = "loop",
    x0: Any = None,
    state_bound: float = 1e8,
    repeat: int = 1,
    disturbance_amplitude: Any = 1.0,
    disturbance_frequency: Any = 1.0,
    noise_seed: int | None = None,
    force: bool = False,
) -> SimulationResult:
    """Simulate one scenario with the generated step function.

    Parameters
    ----------
    art : Artifacts
        From :func:`smcgen.runtime.loader.load_artifacts`.
    scenario, law : str, optional
        Default: the spec's ``nominal`` scenario (else the first) and its law.
    overrides : dict, optional
        Values by the spec's keys (CONTRACT.md 5.6): ``mu``, ``F``, ``reference.G``,
        ``plant.<name>``, ``scenario.dt``, ... Each goes through :mod:`smcgen.runtime.gate`: the spec's
        rules (:class:`~smcgen.core.errors.SpecError`), the design checks with the new numbers
        (:class:`~smcgen.core.errors.VerificationError` unless ``force``), P re-solved from (3).
    engine : {"loop", "fused"}
        "loop" calls the compiled step once per sample from Python; "fused" runs
        the horizon in compiled chunks (:mod:`smcgen.engines.fused`).  Same numbers.
    x0 : array, optional
        Initial plant state (default: the scenario's).
    state_bound : float
        A state beyond this (or NaN/Inf anywhere) stops the run with status "failed".
    repeat : int
        Run this many times (for timing); the last run is returned.
    disturbance_amplitude, disturbance_frequency : float or m floats
        The run's disturbance is ``amplitude * w(frequency * t)`` per channel,
        with ``w`` the scenario's (1 and 1: as written).
    noise_seed : int, optional
        Seed of the scenario's measurement noise instead of the spec's (the
        scenario must have a noise table).
    force : bool
        Run even if a design check fails with these numbers (recorded in ``summary()["forced"]``).
    """
    if engine not in ENGINES:
        raise SpecError(f"--engine: expected one of {list(ENGINES)}, found {engine!r}")
    if isinstance(state_bound, bool) or not (isinstance(state_bound, (int, float)) and state_bound > 0):
        raise SpecError(f"state_bound: expected a positive number (inf: no bound), found {state_bound!r}")
    # every number through the gate: the spec's rules, the design checks, P from (3) (memoised on its inputs)
    rv = art.resolve(law, scenario, overrides, x0=x0, noise_seed=noise_seed, force=force)
    plan = _plan(art, rv, engine, disturbance_amplitude, disturbance_frequency)
    law, sc, structure, m = rv.law, rv.scenario, plan.structure, art.m
    dt, N, K = sc.dt, sc.steps, sc.plant_substeps
    x0, p, xc0 = plan.x0, rv.p, plan.xc0
    check_memory(N, plan.floats_per_sample)  # the memory available now
    run, W3, NZ, XR, extras = plan.run, plan.W3, plan.NZ, plan.XR, plan.extras
    inputs = RunInputs(x0, xc0, p, W3, NZ, dt, state_bound, extras)
    t0 = time.perf_counter()
    for _ in range(max(1, repeat)):
        X, LOG, failed = run(inputs)
    wall = (time.perf_counter() - t0) / max(1, repeat)
    status = "ok"
    rows = N
    if failed is not None:
        rows = failed + 1
        status = plan.failure_message(art, X, LOG, failed, state_bound)
    lay = LogLayout(m, m if structure.limits else 0, len(_estimate_names(art)))
    return SimulationResult(
        law=law,
        engine=engine,
        scenario=plan.scenario,
        dt=dt,
        t=_times(rows, dt),
        x=X[:rows],
        x_final=X[rows],
        u=LOG[:rows, lay.u],
        s=LOG[:rows, lay.s],
        sigma=LOG[:rows, lay.sigma],
        vhat=LOG[:rows, lay.vhat],
        mode=LOG[:rows, lay.mode],
        guard=LOG[:rows, lay.guard],
        switched=LOG[:rows, lay.switched],
        status=status,
        failed_at=failed,
        wall_s_per_run=wall,
        backend=art.backend,
        epsilon=rv.epsilon,
        states=art.manifest.states,
        inputs=list(art.manifest["inputs"]),
        forced=list(rv.forced),
        overrides=rv.overrides,
        plant_substeps=K,
        u_cmd=LOG[:rows, lay.u_cmd] if structure.limits else None,
        limits=plan.limits,
        x_ref=None if XR is None else XR[:rows],
        x_ref_final=None if XR is None else XR[rows],
        scales=rv.scales,
        settle=sc.settle,
        state_bound=state_bound,
        plant=_plant_entry(sc),
        **_estimates(art, LOG, rows, lay),
    )


def _estimate_names(art: Artifacts) -> list[str]:
    """The observer's estimates (``est_<coordinate>``, CONTRACT.md 5.10); none without an observer."""
    entry = art.manifest.get("observer")
    return [] if entry is None else list(entry["estimates"])


def _estimates(art: Artifacts, LOG: np.ndarray, rows: int, lay: LogLayout) -> dict[str, Any]:
    """The observer's estimates in the log after section 3's fields (CONTRACT.md 5.10); nothing without one."""
    names = _estimate_names(art)
    if not names:
        return {}
    return {"estimates": LOG[:rows, lay.est], "estimate_names": names}


def _plant_entry(sc: Any) -> dict[str, Any] | None:
    """summary.json's ``plant``: the plant that is not the model (CONTRACT.md 5.8), None where it is the model."""
    if not (sc.true_plant or sc.delay or sc.actuator_tau is not None):
        return None
    return {"true_plant": dict(sc.true_plant), "delay": sc.delay, "actuator_tau": sc.actuator_tau}


@dataclass(frozen=True, eq=False)
class _Plan:
    """What :func:`simulate` computes from the gate's numbers before the run (memoised by :func:`_plan`)."""

    rv: Any  # the gate's Resolved: the plan holds it, so its id stays its own
    scenario: str
    structure: Any
    x0: np.ndarray
    xc0: np.ndarray
    floats_per_sample: int
    W3: Any
    NZ: np.ndarray
    XR: np.ndarray | None
    extras: list[np.ndarray]
    limits: dict[str, Any] | None
    run: EngineRun

    def failure_message(self, art: Artifacts, X: np.ndarray, LOG: np.ndarray, k: int, bound: float) -> str:
        """Why sample k of this plan's run failed: the first non-finite log entry, else the state that left the bound.

        With actuator limits the commanded input is looked at first: a non-finite u_k fails the run
        before any clip (CONTRACT.md 5.3).  Where B depends on the states and B(y_k) is singular
        (rcond in the 1-norm below 1e-12), that is the reason given (CONTRACT.md 5.4).
        """
        names, dt = log_fields(art.m, self.structure), self.rv.scenario.dt
        if art.manifest.get("input_gain") == "state-dependent":
            from ..core.numeric import RCOND_MIN

            rc = float(input_gain_rcond(art, X[k] + self.NZ[k], self.rv.p)[0])
            if not rc >= RCOND_MIN:
                return (
                    f"failed: the input gain B(y) is singular at sample {k} (t = {k * dt:g}): reciprocal condition "
                    f"number in the 1-norm {rc:.3g} < {RCOND_MIN:g}"
                )
        order = sorted(range(len(names)), key=lambda j: not names[j].startswith("ucmd"))
        for j in order:
            v = LOG[k, j]
            if not math.isfinite(v):
                what = " (the commanded input, before the actuator limits)" if names[j].startswith("ucmd") else ""
                return f"failed: {names[j]}{what} is {v} at sample {k} (t = {k * dt:g})"
        for j, v in enumerate(X[k + 1]):
            if not abs(v) <= bound:
                what = "not finite" if not math.isfinite(v) else f"beyond the state bound {bound:g}"
                return f"failed: state {art.manifest['states'][j]} is {what} at sample {k + 1} (t = {(k + 1) * dt:g})"
        return f"failed at sample {k}"


_PLANS: dict[tuple[Any, ...], _Plan] = {}
_PLANS_SIZE = 16
_PLANS_LOCK = threading.Lock()


def _factor_key(value: Any) -> Any:
    """A disturbance amplitude or frequency as a key (a float, or its floats' bytes)."""
    if isinstance(value, (int, float)):
        return float(value)
    return np.asarray(value, float).tobytes()


def _plan(art: Artifacts, rv: Any, engine: str, amplitude: Any, frequency: Any) -> _Plan:
    """The structure, the inputs and the engine's run of a resolved run, built once per resolved numbers.

    The gate returns the same :class:`~smcgen.runtime.gate.Resolved` for the same artifacts and overrides, so a
    repeated call (a timing loop, ``repeat``, the same run again) reuses what was built from it:
    the disturbance grid or the native loop, the noise, the reference, the limits.  Every array
    in it is only read by the engines.
    """
    key = (str(art.folder), art.manifest.digest, art.backend, id(rv), engine, _factor_key(amplitude),
           _factor_key(frequency))  # fmt: skip
    with _PLANS_LOCK:
        hit = _PLANS.get(key)
    if hit is not None and hit.rv is rv:
        return hit
    sc = rv.scenario
    dt, N, m, K = sc.dt, sc.steps, art.m, sc.plant_substeps
    scen = art.scenario(sc.name)
    structure = structure_of(
        art, rv.law, K, limits=sc.limited, freeze=rv.controller.anti_windup == "freeze", track=rv.tracks,
        true_plant=rv.p_true is not None, delay=sc.delay, actuator=sc.actuator_tau is not None,
    )  # fmt: skip
    xc0 = initial_state(structure, rv.xc0, m)
    floats = _floats_per_sample(art, structure, len(xc0), engine, rv.reference is not None)
    check_memory(N, floats)  # before the grids of this plan are allocated
    # the fused engine with a compiler evaluates w(t) inside its C loop (smcgen.engines.native): no grid
    native = engine == "fused" and art.backend == "compiled"
    W3: Any = None if native else _disturbance_grid(art, scen, N, dt, amplitude, frequency, K, rv.theta)
    NZ = _noise(art, sc, N, dt)
    XR, extras, limits = _step_extras(art, rv, structure)
    run: EngineRun
    if native:
        run = _native(art, structure, rv, (scen["function"], amplitude, frequency))
    elif engine == "fused":
        from .fused import fused_horizon

        run = fused_horizon(art, structure).run
    else:
        run = _LoopRun(step_function(art, structure))
    for a in (NZ, *extras):
        a.flags.writeable = False
    plan = _Plan(rv, scen["name"], structure, np.asarray(sc.x0, float), xc0, floats, W3, NZ, XR, extras, limits, run)
    with _PLANS_LOCK:
        while len(_PLANS) >= _PLANS_SIZE:
            _PLANS.pop(next(iter(_PLANS)))
        _PLANS[key] = plan
    return plan


def _step_extras(
    art: Artifacts, rv: Any, structure: Structure
) -> tuple[np.ndarray | None, list[np.ndarray], dict[str, Any] | None]:
    """x_r(t_k) for k = 0..N (None without a reference), the step's inputs after dt in the order of
    :meth:`~smcgen.engines.steps.Structure.extra_inputs`, and summary.json's ``limits`` (None without)."""
    sc = rv.scenario
    N, m = sc.steps, art.m
    XR = None  # x_r(t_k), k = 0..N (CONTRACT.md 5.2); zeros for a zero reference
    extras: list[np.ndarray] = []
    if rv.reference is not None:
        XR, XRD = reference_values(art, rv, N, sc.dt)
        if structure.track:
            extras.append(np.hstack([XR[:N], XRD[:N, art.n - m :]]))  # ref = [x_r, d/dt x2r] per sample
    limits = None
    if structure.limits:
        extras.append(limit_vector(sc.u_max, sc.du_max, m))
        limits = {"u_max": sc.u_max, "du_max": sc.du_max, "anti_windup": rv.controller.anti_windup}
    if structure.true_plant:  # CONTRACT.md 5.8: the simulated plant's parameter vector
        extras.append(np.array(rv.p_true, float))
    if structure.actuator:
        extras.append(np.array(sc.actuator_tau, float))
    return XR, extras, limits


def _native(art: Artifacts, st: Structure, rv: Any, disturbance: tuple[str, Any, Any]) -> EngineRun:
    """The fused engine's run with the C loop of :mod:`smcgen.engines.native` (the same signature as the others).

    The C loop is the one compiled for the codes (switching function, guard policy) of the run's ``p``;
    ``disturbance``: the scenario's generated w, the amplitude and the frequency of the run's.
    """
    from .fused import scaling
    from .native import coded_values, native_horizon

    w_function, amplitude, frequency = disturbance
    theta, noisy = rv.theta, rv.scenario.noise is not None
    nh = native_horizon(art, st, w_function, coded_values(art, rv.p))
    amp = np.array(scaling(amplitude, art.m, "disturbance amplitude"), float)
    freq = np.array(scaling(frequency, art.m, "disturbance frequency"), float)
    th = np.asarray(theta if theta is not None else (), float).reshape(-1)

    def run(inputs: RunInputs) -> RunOutput:
        NZ, extras, N = inputs.NZ, inputs.extras, inputs.N
        X, LOG = nh.buffers(N)  # reused when the last run's result is gone
        ref = next((np.ascontiguousarray(e, float) for e in extras if e.ndim == 2), None)
        # the constant inputs (limits, true plant, actuator) in one vector: the C loop's LIM (smcgen.engines.native)
        constants = [e for e in extras if e.ndim == 1]
        lim = None if not constants else np.ascontiguousarray(np.concatenate(constants), float)
        nz = np.ascontiguousarray(NZ, float) if noisy else None
        pv = np.ascontiguousarray(inputs.p, float)
        failed = nh.run(inputs.x0, inputs.xc0, pv, th, amp, freq, nz, ref, lim, inputs.dt, N, inputs.bound, X, LOG)
        return X, LOG, failed

    return run


def reference_values(art: Artifacts, rv: Any, N: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """x_r(t_k) and d/dt x_r(t_k) for k = 0..N, t_k = k dt: two ``(N + 1, n)`` arrays (CONTRACT.md 5.2).

    From the generated ``<name>_ref_<scenario>(t, theta)`` with the run's plant parameters; zeros for
    a zero reference (whose run is the regulation run).
    """
    n = art.n
    if rv.reference is None or rv.reference["zero"]:
        return np.zeros((N + 1, n)), np.zeros((N + 1, n))
    key = (rv.reference["function"], N, dt, tuple(rv.theta))
    hit = _REFERENCES.get(key)
    if hit is None:
        fr = art.function(rv.reference["function"]).map(N + 1)
        T = np.arange(N + 1) * dt
        R, RD = fr(T.reshape(1, -1), np.repeat(np.asarray(rv.theta, float).reshape(-1, 1), N + 1, axis=1))
        hit = (np.asarray(R, float).T.copy(), np.asarray(RD, float).T.copy())
        for a in hit:
            a.flags.writeable = False
        if len(_REFERENCES) >= 4:
            _REFERENCES.clear()
        _REFERENCES[(key)] = hit
    return hit


_REFERENCES: dict[tuple[Any, ...], tuple[np.ndarray, np.ndarray]] = {}


_ZEROS: dict[tuple[int, int], np.ndarray] = {}


def _zeros(N: int, n: int) -> np.ndarray:
    """A read-only zero noise table, kept for reuse (a fresh one costs its page faults every run)."""
    z = _ZEROS.get((N, n))
    if z is None:
        if len(_ZEROS) >= 4:
            _ZEROS.clear()
        z = _ZEROS[(N, n)] = np.zeros((N, n))
        z.flags.writeable = False
    return z


def _noise(art: Artifacts, sc: Any, N: int, dt: float) -> np.ndarray:
    """n_k for k < N from the scenario's (resolved) noise table; zeros without one."""
    nz = sc.noise
    if nz is None:
        return _zeros(N, art.n)
    return band_limited_noise(N, art.n, dt, nz.power, nz.sample_time, nz.seed)


def input_gain_rcond(art: Artifacts, X: np.ndarray, p: np.ndarray) -> np.ndarray:
    """rcond_1(B(x)) at every row of ``X`` (CONTRACT.md 5.4), from the generated ``<name>_blocks``.

    :func:`smcgen.runtime.gate.rcond_1` of B(x_k); the design check of ``verify`` along a scenario's
    trajectory calls it with the simulated states (or the measurements y_k = x_k + n_k).
    """
    from ..core.numeric import rcond_1

    X = np.atleast_2d(np.asarray(X, float))
    m = art.m
    if not len(X):
        return np.empty(0)
    blocks = art.function(f"{art.name}_blocks").map(len(X))
    Bs = np.asarray(blocks(X.T, np.repeat(np.asarray(p, float).reshape(-1, 1), len(X), axis=1))[2], float)
    # the map stacks the m x m blocks side by side: column block k is B(x_k)
    return np.array([rcond_1(Bs[:, k * m : (k + 1) * m]) for k in range(len(X))])


def _columns(res: SimulationResult) -> tuple[list[str], list[np.ndarray]]:
    m = res.u.shape[1]
    cmd = [] if res.u_cmd is None else [res.u_cmd]
    ref = [] if res.x_ref is None else [res.x_ref]
    header = (
        ["t", *res.states]
        + ([f"ref_{s}" for s in res.states] if ref else [])
        + [f"u{i}" for i in range(1, m + 1)]
        + ([f"ucmd{i}" for i in range(1, m + 1)] if cmd else [])
        + [f"s{i}" for i in range(1, m + 1)]
        + [f"sigma{i}" for i in range(1, m + 1)]
        + ["vhat", "mode"]
    )
    if res.estimates is not None:  # CONTRACT.md 5.10: the observer's estimates after the section 4 columns
        return header + res.estimate_names, [res.t, res.x, *ref, res.u, *cmd, res.s, res.sigma, res.vhat, res.mode,
                                             res.estimates]  # fmt: skip
    return header, [res.t, res.x, *ref, res.u, *cmd, res.s, res.sigma, res.vhat, res.mode]


def trajectory_table(res: SimulationResult) -> tuple[list[str], np.ndarray]:
    """Header and rows of ``trajectory.csv`` (CONTRACT.md section 4)."""
    header, cols = _columns(res)
    return header, np.column_stack(cols)


#: rows of trajectory.csv formatted at a time: the memory of writing does not grow with the horizon
WRITE_CHUNK = 1 << 15


def write_results(res: SimulationResult, out: str | Path, extra: dict[str, Any] | None = None) -> Path:
    """Write ``trajectory.csv`` and ``summary.json`` into ``out`` (each atomically, the pair under the folder's lock).

    ``summary.json`` records ``trajectory``: the file and the SHA-256 of the table it was written with.

    The table is formatted in chunks of :data:`WRITE_CHUNK` rows into a temporary file that
    replaces ``trajectory.csv`` when complete.  A failure to write (read-only, disk full) raises
    :class:`~smcgen.core.errors.SmcgenIOError` naming the file and leaves no partial file.
    """
    from ..artifacts.cache import folder_lock

    out = Path(out)
    header, cols = _columns(res)
    rows = len(res.t)
    summary = res.summary()
    summary.update(extra or {})
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise SmcgenIOError(f"cannot create the result folder {out}: {exc.strerror or exc}") from None
    # the folder is written as one unit: two runs into one folder take turns (the lock), and the summary
    # names the trajectory it was written with (its SHA-256), so a pair from two runs is seen (issue 27)
    with folder_lock(out):
        with atomic_open(out / "trajectory.csv", "w") as fh:
            fh.write(",".join(header) + "\n")
            for start in range(0, rows, WRITE_CHUNK):
                chunk = np.column_stack([c[start : start + WRITE_CHUNK] for c in cols])
                np.savetxt(fh, chunk, fmt="%.17g", delimiter=",")
        summary["trajectory"] = {"file": "trajectory.csv", "sha256": file_sha256(out / "trajectory.csv")}
        atomic_write(out / "summary.json", json.dumps(json_safe(summary), indent=1, allow_nan=False) + "\n")
    return out


# --------------------------------------------------------------------------- memory

#: environment variable: the most memory one simulation may take, in bytes (suffixes K, M, G)
MEMORY_ENV = "SMCGEN_MAX_MEMORY"


def _floats_per_sample(art: Artifacts, structure: Structure, nc: int, engine: str, reference: bool) -> int:
    """The float64 values held per sample of the horizon while a run is computed (an upper estimate)."""
    n, m, K, nlog = art.n, art.m, structure.substeps, len(log_fields(art.m, structure))
    w3 = (2 * K + 1) * m  # the disturbance grid, and its time points
    held = w3 + 2 * K + 1 + n  # + the noise
    held += n + nc + nlog  # the record (loop) or X and LOG (fused)
    if engine == "loop":
        held += w3 + n  # the per-sample input rows
    if reference:
        held += 4 * n  # x_r, its derivative, and the tracking input
    return held + n + 8  # summary temporaries (errors, masks) and the write chunk's share


def _parse_bytes(text: str) -> int:
    t = text.strip().upper().removesuffix("B")
    scale = {"K": 1 << 10, "M": 1 << 20, "G": 1 << 30, "T": 1 << 40}.get(t[-1:], 1)
    value = float(t[:-1] if scale > 1 else t)
    if not (math.isfinite(value) and value > 0):
        raise ValueError(text)
    return int(value * scale)


def memory_limit() -> tuple[int | None, str]:
    """The most memory one simulation may take, and where that number comes from.

    ``$SMCGEN_MAX_MEMORY`` (bytes, or with a suffix K, M, G, T) if set, else half the memory
    available now (``MemAvailable`` of /proc/meminfo); ``None`` where neither is known.
    """
    env = os.environ.get(MEMORY_ENV)
    room = _address_space_left()
    if room is not None:  # a `ulimit -v`: what is left of it bounds every other limit (issue 27, cause 7)
        limit, why = memory_limit_without_rlimit(env)
        if limit is None or room < limit:
            return room, "what is left of the address-space limit (ulimit -v)"
        return limit, why
    return memory_limit_without_rlimit(env)


def _address_space_left() -> int | None:
    """Bytes left under ``RLIMIT_AS`` (``ulimit -v``) for this process, or ``None`` without such a limit."""
    try:
        import resource

        soft, _ = resource.getrlimit(resource.RLIMIT_AS)
    except (ImportError, OSError, ValueError):
        return None
    if soft == resource.RLIM_INFINITY or soft <= 0:
        return None
    used = 0
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmSize:"):
                    used = int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return max(int(soft) - used, 0) // 2  # half of it: NumPy's temporaries and the C loop's work arrays besides


def memory_limit_without_rlimit(env: str | None) -> tuple[int | None, str]:
    """:func:`memory_limit` before the address-space limit: ``$SMCGEN_MAX_MEMORY``, else half the available."""
    if env:
        try:
            return _parse_bytes(env), f"${MEMORY_ENV}"
        except (ValueError, IndexError, OverflowError):  # the environment, not the spec: exit 4 (issue 27)
            raise SmcgenIOError(f"${MEMORY_ENV}: expected a number of bytes such as 4G, found {env!r}") from None
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    half = int(line.split()[1]) * 1024 // 2
                    return half, f"half the available memory; set ${MEMORY_ENV} to change it"
    except (OSError, ValueError, IndexError):
        pass
    return None, "unknown"


def _gb(nbytes: float) -> str:
    if nbytes >= 1e8:
        return f"{nbytes / 1e9:.3g} GB"
    return f"{nbytes / 1e6:.3g} MB" if nbytes >= 1e5 else f"{int(nbytes)} bytes"


#: runs below this many bytes are not checked against the available memory (unless $SMCGEN_MAX_MEMORY is set)
_SMALL_RUN = 64 * 2**20


def check_memory(N: int, floats_per_sample: int) -> None:
    """Refuse, before anything is allocated, a run whose arrays would exceed :func:`memory_limit`.

    Raises :class:`~smcgen.core.errors.SmcgenIOError` (exit 4) with the estimate and how to lower it.
    """
    need = 8 * (N + 1) * floats_per_sample
    if need <= _SMALL_RUN and not os.environ.get(MEMORY_ENV) and _address_space_left() is None:
        return  # a few MB: not worth reading /proc/meminfo on every call (a sweep's runs)
    limit, why = memory_limit()
    if limit is not None and need > limit:
        raise SmcgenIOError(
            f"the run needs about {_gb(need)} of memory ({N} samples of {floats_per_sample} numbers), more than "
            f"the limit {_gb(limit)} ({why}); shorten the horizon (scenario.t_final) or lengthen the "
            "step (--set scenario.dt=...)"
        )
