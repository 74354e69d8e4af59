"""Compiled horizons: the "fused" engine's chunks and the disturbance grid.

With a C compiler, ``simulate(engine="fused")`` runs :mod:`smcgen.engines.native` (the step in a C loop,
the disturbance evaluated inside it).  The chunk functions below are what the fused engine runs
on CasADi's VM (no compiler), and what ``benchmarks/run.py`` compares against.

**The chunks.**  The step ``<name>_step_<law>`` is rolled with CasADi's
``mapaccum`` inside an MX wrapper (wrapping the SX step in SX would unroll
every sample and take minutes to compile)::

    <name>_fused_<law>_K(x0[n], xc0[nc], p[np], w[3m x K], nz[n x K], dt)
        -> (X[n x K], XC[nc x K], LOG[nlog x K])

with ``X = [x_1 .. x_K]`` and ``LOG = [log_0 .. log_(K-1)]``.  CasADi matrices
are column-major, so ``w`` is exactly NumPy's C-ordered ``(K, 3m)`` block of
the disturbance grid and ``X`` the block ``(K, n)`` of the state trajectory:
the engine binds rows of its preallocated arrays, nothing is copied.

*Any horizon N with one library.*  The library holds chunks of K = 1000, 100
and 10 samples, and the step itself serves K = 1; N runs as its decimal digits
(N = 20000: twenty calls of the 1000-chunk; N = 12345: 12 + 3 + 4 + 5 calls).
A call costs about 10 microseconds of Python (binding buffers) against about
0.1 ms of computation per 1000 samples.  Measured on the paper scenario
(docs/benchmarks.md): a 10000-chunk is slower than the 1000-chunk (its
``repmat`` of p and its work vectors leave the L2 cache), and generating one
function per N saves the call overhead only, at the price of a code generation
and a C compile (about 1 s) for every new N.

**The disturbance grid.**  The scenario's ``w(t)`` is a generated function of
t; the simulator needs it at t_k, t_k + dt/2 and t_k + dt for every k.  The
grid function evaluates ``w_run(t) = amp * w(freq * t)`` (elementwise per
disturbance channel; amp = freq = 1 is the scenario as written) at 4096 times
per call in compiled code (CasADi's ``map``); calling the generated ``w``
through ``Function.map`` from Python costs about 70 ns per time point instead.

Both are generated from the serialized functions of the manifest, so this
module needs CasADi and NumPy only.  The C sources live in the compile cache
(``$SMCGEN_CACHE/fused/<key>/``) keyed by the functions' content, the chunk
sizes, the code generator options and :data:`smcgen.artifacts.cache.LIBRARY_VERSION`, and are compiled
by :func:`smcgen.artifacts.cache.function_library` like the artifacts (keyed by the C hash, compiler and
flags).  Helpers are emitted ``static`` (CasADi's ``static_aux``), which lets the
compiler inline them in a ``-fPIC`` library.  Where the artifacts run on
CasADi's VM (no compiler), the same MX functions run on the VM.

The step inside a chunk is the same CasADi-generated C code as the artifacts'
step, compiled with the same flags, so the fused engine's results equal the
"loop" engine's bit for bit (tests/test_fused.py).
"""

from __future__ import annotations

import math
import threading
from collections import OrderedDict
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import casadi as ca
import numpy as np

from ..artifacts.cache import function_library
from ..core.errors import SpecError
from ..runtime.loader import Artifacts
from .interface import RunInputs, RunOutput

if TYPE_CHECKING:
    from .steps import Structure

__all__ = [
    "CHUNKS",
    "GRID_POINTS",
    "DisturbanceGrid",
    "FusedHorizon",
    "build_chunk_functions",
    "build_grid_function",
    "chunk_plan",
    "disturbance_grid",
    "fused_horizon",
    "scaling",
]

#: chunk sizes in samples, largest first; the step itself serves K = 1
CHUNKS = (1000, 100, 10)
#: mapaccum's "base": the tower unrolls at most this many calls per level
BASE = 10
#: samples between checks for NaN/Inf and the state bound (the run stops at the first failed check)
CHECK_SPAN = 10000
#: time points per call of the disturbance grid function
GRID_POINTS = 4096


def chunk_plan(N: int, chunks: Sequence[int]) -> list[int]:
    """Chunk sizes (largest first, then 1s) whose sum is ``N``."""
    plan: list[int] = []
    rest = int(N)
    for K in (*sorted(set(chunks) - {1}, reverse=True), 1):
        q, rest = divmod(rest, K)
        plan.extend([K] * q)
    return plan


def _chunk_name(step_name: str, K: int) -> str:
    return step_name.replace("_step_", "_fused_", 1) + f"_{K}"


def build_chunk_functions(
    step: ca.Function, chunks: Sequence[int], per_sample: Sequence[int] = (3, 4)
) -> list[ca.Function]:
    """The MX functions that run ``K`` steps of ``step`` in one call, one per chunk size.

    Inputs 0 and 1 (x, xc) are accumulated; the inputs ``per_sample`` (w, nz, and a reference where
    the structure tracks one) take one column per sample; every other input (p, dt, actuator limits)
    is the same for all samples.
    """
    out = []
    names_in = ["x0", "xc0", *(step.name_in(i) for i in range(2, step.n_in()))]
    for K in chunks:
        acc = step.mapaccum(f"{step.name()}_acc{K}", K, 2, {"base": BASE})
        args, call = [], []
        for i, nm in enumerate(names_in):
            if i < 2:
                a = ca.MX.sym(nm, step.sparsity_in(i))
                call.append(a)
            elif i in per_sample:
                a = ca.MX.sym(nm, step.size1_in(i), K)
                call.append(a)
            else:
                a = ca.MX.sym(nm, step.sparsity_in(i))
                call.append(ca.repmat(a, 1, K))
            args.append(a)
        X, XC, LOG = acc(*call)
        out.append(ca.Function(_chunk_name(step.name(), K), args, [X, XC, LOG], names_in, ["X", "XC", "LOG"]))
    return out


def build_grid_function(fw: ca.Function, M: int = GRID_POINTS) -> ca.Function:
    """``<fw>_grid(t[1 x M], amp[m], freq[m], theta) -> w[m x M]`` with ``w_i = amp_i * fw(freq_i * t, theta)_i``.

    ``fw`` is a generated ``<name>_w_<scenario>(t, theta)``, theta the plant parameters.
    """
    m, nth = fw.size1_out(0), fw.size1_in(1)
    t, amp, freq, th = ca.MX.sym("t"), ca.MX.sym("amp", m), ca.MX.sym("freq", m), ca.MX.sym("theta", nth)
    T, A, Fq, TH = ca.MX.sym("t", 1, M), ca.MX.sym("amp", m), ca.MX.sym("freq", m), ca.MX.sym("theta", nth)
    if nth:
        w = ca.vertcat(*[fw(freq[i] * t, th)[i] for i in range(m)])
        h = ca.Function(f"{fw.name()}_scaled", [t, amp, freq, th], [amp * w], ["t", "amp", "freq", "theta"], ["w"])
        W = h.map(M)(T, ca.repmat(A, 1, M), ca.repmat(Fq, 1, M), ca.repmat(TH, 1, M))
    else:  # no plant parameters: no empty theta through the map (CasADi's C for it does not compile cleanly)
        w = ca.vertcat(*[fw(freq[i] * t, ca.MX(0, 1))[i] for i in range(m)])
        h = ca.Function(f"{fw.name()}_scaled", [t, amp, freq], [amp * w], ["t", "amp", "freq"], ["w"])
        W = h.map(M)(T, ca.repmat(A, 1, M), ca.repmat(Fq, 1, M))
    return ca.Function(f"{fw.name()}_grid", [T, A, Fq, TH], [W], ["t", "amp", "freq", "theta"], ["w"])


class _PerThread:
    """One ``Function.buffer()`` per function and thread (a buffer owns work memory)."""

    def __init__(self, functions: dict[Any, ca.Function]) -> None:
        self.functions = functions
        self._local = threading.local()

    def buffers(self) -> dict[Any, Any]:
        bufs = getattr(self._local, "buffers", None)
        if bufs is None:
            bufs = self._local.buffers = {k: f.buffer() for k, f in self.functions.items()}
        return bufs


class FusedHorizon:
    """The chunk functions of one run structure of an artifact set, ready to run any horizon.

    ``law`` is a law name or a :class:`smcgen.engines.steps.Structure` (plant sub-steps, ...); the
    chunks roll the structure's step (:func:`smcgen.engines.steps.step_function`).
    """

    def __init__(self, art: Artifacts, law: str | Structure, chunks: Sequence[int] = CHUNKS) -> None:
        from .steps import build_step, sources, step_function, structure_of

        st = structure_of(art, law) if isinstance(law, str) else law
        self.structure = st
        self.chunks = tuple(sorted(set(chunks) - {1}, reverse=True))
        self.step = step_function(art, st)
        self.backend = art.backend
        man = art.manifest
        extra = st.extra_inputs(art.n, art.m, self.step.size1_in(2))
        per_sample = [3, 4] + [6 + i for i, (_, _, each) in enumerate(extra) if each]
        self.per_sample = tuple(per_sample)
        if st.base:
            step_name = man["laws"][st.function]["step"]
            serialized = man["functions"][step_name]
            parts = ["fused", str(BASE), ",".join(map(str, self.chunks)), step_name, serialized]
            source: Callable[[], ca.Function] = lambda: ca.Function.deserialize(serialized)  # noqa: E731
        else:
            step_name = self.step.name()
            parts = ["fused", str(BASE), ",".join(map(str, self.chunks)), step_name, repr(st), *sources(man, st)]
            source = lambda: build_step(man, st)  # noqa: E731
        if art.backend == "compiled":
            lib = function_library(
                parts,
                step_name.replace("_step_", "_fused_", 1),
                lambda: build_chunk_functions(source(), self.chunks, self.per_sample),
            )
            functions = {K: ca.external(_chunk_name(step_name, K), str(lib)) for K in self.chunks}
        else:  # CasADi's VM: the same MX functions, evaluated without compiling
            functions = dict(
                zip(self.chunks, build_chunk_functions(self.step, self.chunks, self.per_sample), strict=True)
            )
        functions[1] = self.step
        self.functions = functions
        self._bufs = _PerThread(functions)

    def run(self, inputs: RunInputs) -> RunOutput:
        """Run N = len(NZ) samples; the same ``(X, LOG, failed)`` as the loop engine.

        ``X`` is ``(N + 1, n)`` with ``X[0] = x0``, ``LOG`` is ``(N, nlog)``.  ``extras`` are the
        step's inputs after dt (:meth:`smcgen.engines.steps.Structure.extra_inputs`): ``(N, size)`` per
        sample, else one vector.  The NaN/Inf and state-bound check runs every :data:`CHECK_SPAN`
        samples (the run stops there); ``failed`` is the first bad sample, as in the loop.
        """
        x0, xc0, p, W3, NZ, dt = inputs.x0, inputs.xc0, inputs.p, inputs.W3, inputs.NZ, inputs.dt
        bound, extras = inputs.bound, inputs.extras
        N, n = NZ.shape
        nlog = self.step.size1_out(2)
        nc = len(xc0)
        W3 = np.ascontiguousarray(W3, float)
        NZ = np.ascontiguousarray(NZ, float)
        ex = [np.ascontiguousarray(e, float) for e in extras]
        X = np.empty((N + 1, n))
        LOG = np.empty((N, nlog))
        X[0] = x0
        XC = np.empty((max(self.chunks, default=1), nc))  # the controller states of the current chunk
        pv, dtv = np.array(p, float), np.array([dt])
        xcin = np.array(xc0, float)  # the controller state going into the next chunk
        if self.backend != "compiled":
            return self._run_vm(X, LOG, xcin, pv, W3, NZ, dt, bound, ex)
        bufs = self._bufs.buffers()
        mX, mL, mW, mN = (_view(a) for a in (X, LOG, W3, NZ))
        mXC, m3 = _view(XC), W3.shape[1]
        mE = [(6 + i, _view(e), e.shape[1] if (6 + i) in self.per_sample else 0) for i, e in enumerate(ex)]
        bound_now: set[int] = set()
        start = checked = 0
        for K in chunk_plan(N, self.chunks):
            buf, trigger = bufs[K]
            if K not in bound_now:  # arguments that stay put during this run
                buf.set_arg(1, _view(xcin))
                buf.set_arg(2, _view(pv))
                buf.set_arg(5, _view(dtv))
                for i, me, width in mE:
                    if not width:
                        buf.set_arg(i, me)
                buf.set_res(1, mXC[: K * nc])
                bound_now.add(K)
            stop = start + K
            buf.set_arg(0, mX[start * n : (start + 1) * n])
            buf.set_arg(3, mW[start * m3 : stop * m3])
            buf.set_arg(4, mN[start * n : stop * n])
            for i, me, width in mE:
                if width:
                    buf.set_arg(i, me[start * width : stop * width])
            buf.set_res(0, mX[(start + 1) * n : (stop + 1) * n])
            buf.set_res(2, mL[start * nlog : stop * nlog])
            trigger()
            if stop - checked >= CHECK_SPAN or stop == N:
                failed = first_bad(X, LOG, checked, stop, bound)
                if failed is not None:
                    return X, LOG, failed
                checked = stop
            xcin[:] = XC[K - 1]
            start = stop
        return X, LOG, None

    def _run_vm(  # noqa: PLR0913  run()'s arrays, contiguous, for the VM's chunks
        self,
        X: np.ndarray,
        LOG: np.ndarray,
        xc: np.ndarray,
        pv: np.ndarray,
        W3: np.ndarray,
        NZ: np.ndarray,
        dt: float,
        bound: float,
        ex: Sequence[np.ndarray],
    ) -> tuple[np.ndarray, np.ndarray, int | None]:
        start = 0
        for K in chunk_plan(len(NZ), self.chunks):
            more = [e[start : start + K].T if (6 + i) in self.per_sample else e for i, e in enumerate(ex)]
            Xk, XCk, Lk = self.functions[K](
                X[start], xc, pv, W3[start : start + K].T, NZ[start : start + K].T, dt, *more
            )
            X[start + 1 : start + K + 1] = np.asarray(Xk).T
            LOG[start : start + K] = np.asarray(Lk).T
            xc = np.asarray(XCk)[:, -1].copy()
            failed = first_bad(X, LOG, start, start + K, bound)
            if failed is not None:
                return X, LOG, failed
            start += K
        return X, LOG, None


def _view(a: np.ndarray) -> memoryview:
    """The flat memory of a C-contiguous array (what ``Function.buffer`` binds)."""
    return a.reshape(-1).data


def first_bad(X: np.ndarray, LOG: np.ndarray, start: int, stop: int, bound: float) -> int | None:
    """The first sample k in [start, stop) with a non-finite log entry or |x_(k+1)| beyond ``bound``.

    A sum and a max decide quickly that there is none (a NaN or Inf makes
    either non-finite); only then is the sample located.
    """
    L, Xn = LOG[start:stop], X[start + 1 : stop + 1]
    if stop <= start or (np.isfinite(L.sum()) and Xn.max() <= bound and Xn.min() >= -bound):
        return None
    bad = ~np.isfinite(L).all(axis=1) | ~(np.abs(Xn) <= bound).all(axis=1)
    return start + int(np.argmax(bad)) if bad.any() else None


def scaling(value: Any, m: int, what: str) -> tuple[float, ...]:
    """A disturbance amplitude or frequency factor: one finite number, or m of them."""
    if type(value) in (float, int) and math.isfinite(value):
        return (float(value),) * m  # one number, the common case (1.0: the scenario as written)
    arr = np.asarray(value, float).reshape(-1) if np.size(value) else np.empty(0)
    if arr.size == 1:
        arr = np.repeat(arr, m)
    if arr.size != m or not np.all(np.isfinite(arr)):
        raise SpecError(
            f"{what}: expected one finite number or {m} of them (one per disturbance), "
            f"found {np.asarray(value).tolist()!r}"
        )
    return tuple(float(v) for v in arr)


class DisturbanceGrid:
    """The scenarios' disturbance functions of an artifact set, evaluated on time grids."""

    def __init__(self, art: Artifacts) -> None:
        self.m = art.m
        self.backend = art.backend
        #: the spec's plant parameters (the default theta of the disturbance functions)
        self.theta0 = tuple(
            float(v) for e in art.manifest.parameters if e.name.startswith("plant.") for v in e.value if v is not None
        )
        names = sorted(s["function"] for s in art.manifest["scenarios"].values())
        self._art = art
        functions: dict[str, ca.Function] = {}
        if art.backend != "compiled":  # compiled: smcgen.engines.native's C loop over the generated w (below)
            functions = {k: build_grid_function(art.function(k)) for k in names}
        self.functions = functions
        self._memo: OrderedDict[tuple[Any, ...], np.ndarray] = OrderedDict()
        self._lock = threading.Lock()

    def values(
        self,
        function: str,
        t: np.ndarray,
        amp: tuple[float, ...],
        freq: tuple[float, ...],
        theta: tuple[float, ...] | None = None,
    ) -> np.ndarray:
        """``amp * w(freq * t, theta)`` at the times ``t``: shape ``(len(t), m)`` (theta: the spec's by default)."""
        th = np.array(self.theta0 if theta is None else theta, float)
        a, f = np.array(amp, float), np.array(freq, float)
        if self.backend == "compiled":  # the generated w called from a C loop, as inside the native horizon
            from .native import native_grid

            return native_grid(self._art, function).values(np.asarray(t, float), th, a, f)
        # the VM: the mapped grid function over chunks of GRID_POINTS times (the last one padded)
        M, m = GRID_POINTS, self.m
        L = -(-len(t) // M) * M
        tt = np.zeros(L)
        tt[: len(t)] = t
        out = np.zeros((L, m))  # zeros: a structurally zero w (disturbance "0") writes no entry
        fn = self.functions[function]
        for j in range(0, L, M):
            out[j : j + M] = np.asarray(fn(tt[j : j + M].reshape(1, -1), a, f, th)).T
        return out[: len(t)]

    def grid(  # noqa: PLR0913  the fields of the grid's memo key
        self,
        function: str,
        N: int,
        dt: float,
        amp: tuple[float, ...] = (),
        freq: tuple[float, ...] = (),
        substeps: int = 1,
        theta: Any = None,
    ) -> np.ndarray:
        """w at the stage times of every sample k = 0..N-1: shape ``(N, (2K + 1) m)``, read-only.

        ``theta``: the run's plant parameters (``Resolved.theta``: an override of a plant parameter
        changes the disturbance that uses it); default the spec's.

        K = ``substeps`` (CONTRACT.md 5.5): with h = dt / K, row k holds w at (kK + j) h and
        (kK + j + 1/2) h for j = 0..K-1, then at (kK + K) h, each time computed as that multiple
        of h.  K = 1: w at t_k, t_k + dt/2 and t_k + dt, t_k = k dt (section 3).  The last few
        grids are kept (a sweep over gains reuses them).
        """
        m = self.m
        amp, freq = amp or (1.0,) * m, freq or (1.0,) * m
        K = int(substeps)
        th = self.theta0 if theta is None else tuple(float(v) for v in np.asarray(theta, float).ravel())
        key = (function, int(N), float(dt), amp, freq, K, th)
        with self._lock:
            if key in self._memo:
                self._memo.move_to_end(key)
                return self._memo[key]
        if K == 1:
            tt = np.empty(2 * N + 1)
            tt[0::2] = np.arange(N + 1) * dt
            tt[1::2] = (np.arange(N) + 0.5) * dt
            W = self.values(function, tt, amp, freq, th)
            out = np.empty((N, 3 * m))
            out[:, :m] = W[0 : 2 * N : 2]
            out[:, m : 2 * m] = W[1 : 2 * N : 2]
            out[:, 2 * m :] = W[2 : 2 * N + 1 : 2]
        else:
            h = dt / K
            NK = N * K
            tt = np.empty(2 * NK + 1)
            tt[0::2] = np.arange(NK + 1) * h
            tt[1::2] = (np.arange(NK) + 0.5) * h
            W = self.values(function, tt, amp, freq, th)
            idx = 2 * K * np.arange(N)[:, None] + np.arange(2 * K + 1)[None, :]
            out = W[idx].reshape(N, (2 * K + 1) * m)
        out.flags.writeable = False
        with self._lock:
            self._memo[key] = out
            while len(self._memo) > 4:
                self._memo.popitem(last=False)
        return out


_CACHE: dict[tuple[Any, ...], Any] = {}
_LOCK = threading.Lock()


def _key(art: Artifacts, *extra: str) -> tuple[Any, ...]:
    return (str(art.folder), art.manifest["manifest_sha256"], art.backend, *extra)


def fused_horizon(art: Artifacts, law: str | Structure) -> FusedHorizon:
    """The :class:`FusedHorizon` of ``law`` (a name or a run structure), built (or loaded from the cache) once."""
    if isinstance(law, str):
        from .steps import structure_of

        law = structure_of(art, law)
    key = _key(art, "fused", repr(law))
    with _LOCK:
        if key not in _CACHE:
            _CACHE[key] = FusedHorizon(art, law)
        horizon: FusedHorizon = _CACHE[key]
        return horizon


def disturbance_grid(art: Artifacts) -> DisturbanceGrid:
    """The :class:`DisturbanceGrid` of the artifacts, built (or loaded from the cache) once per process."""
    key = _key(art, "grid")
    with _LOCK:
        if key not in _CACHE:
            _CACHE[key] = DisturbanceGrid(art)
        grid: DisturbanceGrid = _CACHE[key]
        return grid
