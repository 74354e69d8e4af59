"""The fused engine's compiled horizon: the generated step in a C loop, the disturbance inside it.

What ``simulate(engine="fused")`` runs where there is a C compiler (issue 15).  One C function,
compiled once per run structure into the compile cache, runs the whole horizon::

    long smcgen_horizon(x0, xc0, p, theta, amp, freq, NZ, REF, LIM, dt, N, bound, X, LOG)

It calls one function per sample (:func:`sample_function`): the scenario's generated ``w(t, theta)``
at the sample's stage times (CONTRACT.md sections 3 and 5.5, each time that multiple of h = dt / K,
``amp_i * w(freq_i * t)_i`` per channel, as the disturbance grid computes them) and the
structure's step (the artifacts' step or the composed step of :mod:`smcgen.engines.steps`, compiled for
the run's codes, :func:`specialise`), composed symbolically and generated as one function with
the same flags, so the results equal the loop engine's bit for bit.  The controller state and w
at the sample's end (w at the start of the next) live in two buffers that take turns; x_(k+1)
and log_k are written straight into the caller's arrays.  ``NZ`` (measurement noise), ``REF`` (a
tracked reference, one row per sample) and ``LIM`` (actuator limits) are optional.  After every
sample the NaN/Inf and state-bound check of the loop engine runs (a few comparisons): the run
stops at the first bad sample, whose index is returned (-1: none).
"""

from __future__ import annotations

import ctypes
import itertools
import sys
import threading
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any

import casadi as ca
import numpy as np

if TYPE_CHECKING:
    from ..runtime.loader import Artifacts
    from .steps import Structure

__all__ = [
    "CODED",
    "NATIVE_VERSION",
    "NativeGrid",
    "NativeHorizon",
    "StepRoller",
    "coded_values",
    "native_grid",
    "native_horizon",
]

NATIVE_VERSION = "5"

#: the parameters whose value selects a branch of the law (codes of ``smcgen.derivation.design.SWITCHING_CODES`` and
#: ``GUARD_CODES``): the native horizon is compiled for the run's codes (a structure), every other number stays
#: an input
CODED = ("switching", "guard")


def _template(name: str) -> str:
    """A C template of the fused engine (``smcgen/templates/NAME``), as the engine compiles it: without the file's
    first line (its comment), after a newline."""
    text = (resources.files("smcgen") / "templates" / name).read_text(encoding="utf-8")
    return "\n" + text.split("\n", 1)[1]


#: what both C loops share: the work arrays of CasADi's calling convention, and w(t) of one time
_SMC_W = _template("smc_w.c")


def _smc_w(fw: ca.Function) -> str:
    """The shared C of both loops for the generated disturbance function ``fw``."""
    code = _SMC_W.replace("{wname}", fw.name())
    if fw.n_in() == 1:  # w(t) of artifacts without plant parameters in the disturbance: theta unused
        code = code.replace("arg[1] = theta;", "(void)theta;")
    return code


_DRIVER = _template("horizon.c")


def sample_function(  # noqa: PLR0913  the two functions fused and their sizes n, m, K, extras
    step: ca.Function, fw: ca.Function, n: int, m: int, K: int, extra: list[tuple[str, int]]
) -> ca.Function:
    """One sample of the fused engine: the disturbance at the sample's stage times, then the step, as one function::

        <step>_sample(x, xc, p, theta, amp, freq, w0[m], k, dt, nz[, ref][, lim]) -> (x_next, xc_next, log, w_end[m])

    ``w0`` is w at t_k (the last sample's ``w_end``); the stage times are t = ((kK + j) + 1/2) h and
    (kK + j + 1) h with h = dt / K, j < K, and w there is ``amp_i * w(freq_i t)_i``: the operations
    of the disturbance grid (:class:`NativeGrid`: with amp = freq = 1 the products are by 1, exact),
    so the result is the loop engine's, bit for bit; compiled into one function, the generated
    arithmetic of w and of the step run without a call between them.  SX where both are SX, else MX.
    """
    S: Any = ca.SX if step.is_a("SXFunction") and fw.is_a("SXFunction") else ca.MX
    x, xc, p = S.sym("x", n), S.sym("xc", step.size1_in(1)), S.sym("p", step.size1_in(2))
    theta = S.sym("theta", fw.size1_in(1) if fw.n_in() > 1 else 1)
    amp, freq, w0, k, dt, nz = (
        S.sym("amp", m),
        S.sym("freq", m),
        S.sym("w0", m),
        S.sym("k"),
        S.sym("dt"),
        S.sym("nz", n),
    )
    # per-sample inputs (ref) stay one argument each; the constant ones (lim, and for CONTRACT.md 5.8 pt
    # and tau) are one argument ``lim`` of the C loop, split here into the step's inputs
    per = [(nm, sz) for nm, sz in extra if nm == "ref"]
    const = [(nm, sz) for nm, sz in extra if nm != "ref"]
    if len(const) <= 1:
        extras = [S.sym(name, size) for name, size in extra]
        step_extras = extras
        arg_names = [name for name, _ in extra]
    else:
        refs = [S.sym(name, size) for name, size in per]
        lim = S.sym("lim", sum(sz for _, sz in const))
        offsets = np.cumsum([0] + [sz for _, sz in const])
        step_extras = refs + [lim[int(a) : int(b)] for a, b in itertools.pairwise(offsets)]
        extras = [*refs, lim]
        arg_names = [name for name, _ in per] + ["lim"]
    h = dt / K

    def w_at(t: Any) -> Any:
        rows = []
        for i in range(m):
            wi = fw(freq[i] * t, theta) if fw.n_in() > 1 else fw(freq[i] * t)
            rows.append(amp[i] * wi[i])
        return ca.vertcat(*rows)

    stages = [w0]
    for j in range(K):
        stages += [w_at(((k * K + j) + 0.5) * h), w_at((k * K + j + 1) * h)]
    x_next, xc_next, log = step(x, xc, p, ca.vertcat(*stages), nz, dt, *step_extras)
    names = ["x", "xc", "p", "theta", "amp", "freq", "w0", "k", "dt", "nz", *arg_names]
    return ca.Function(f"{step.name()}_sample", [x, xc, p, theta, amp, freq, w0, k, dt, nz, *extras],
                       [x_next, xc_next, log, stages[-1]], names, ["x_next", "xc_next", "log", "w_end"])  # fmt: skip


_GRID = _template("grid.c")


class NativeGrid:
    """``amp_i * w(freq_i * t)_i`` at many times: the generated ``w`` called from a C loop (the disturbance grid).

    The same evaluations, in the same order of operations, as the native horizon's (so the loop engine, which
    reads this grid, and the fused engine, which evaluates w inside its loop, agree bit for bit).
    """

    def __init__(self, art: Artifacts, w_function: str) -> None:
        from ..artifacts.cache import compiled_library

        self.m = art.manifest.m
        lib, _ = compiled_library(*grid_source(art.manifest, w_function))
        self._dll = ctypes.CDLL(str(lib))
        fn = self._dll.smcgen_grid
        vp = ctypes.c_void_p
        fn.argtypes = [vp, ctypes.c_long, vp, vp, vp, vp]
        fn.restype = ctypes.c_long
        self._fn = fn

    def values(self, t: np.ndarray, theta: np.ndarray, amp: np.ndarray, freq: np.ndarray) -> np.ndarray:
        """w at the times ``t``: shape ``(len(t), m)``."""
        tt = np.ascontiguousarray(t, float)
        th = np.ascontiguousarray(theta, float) if theta.size else np.zeros(1)
        a, f = np.ascontiguousarray(amp, float), np.ascontiguousarray(freq, float)
        out = np.zeros((len(tt), self.m))
        rc = self._fn(tt.ctypes.data, len(tt), th.ctypes.data, a.ctypes.data, f.ctypes.data, out.ctypes.data)
        if rc == -2:
            raise MemoryError("smcgen_grid: no memory for the work arrays")
        if rc == -3:
            raise RuntimeError("smcgen_grid: the generated disturbance function reported an error")
        return out


def grid_source(man: Any, w_function: str) -> tuple[Path, str]:
    """The C of :class:`NativeGrid` for the manifest's disturbance function (written into the compile cache) and
    its SHA-256: what generate compiles aside for the emitted C's checks (smcgen.build.pipeline)."""
    from ..artifacts.cache import function_source

    fw = man.deserialize(w_function)
    driver = _GRID.format(m=man.m, smc_w=_smc_w(fw), wname=fw.name())
    serialized = man["functions"][w_function]
    key = ["native-grid", NATIVE_VERSION, w_function, serialized]
    build = lambda: [ca.Function.deserialize(serialized)]  # noqa: E731
    return function_source(key, f"{man.name}_native_grid", build, suffix=driver)


_GRIDS: dict[tuple[Any, ...], NativeGrid] = {}


def native_grid(art: Artifacts, w_function: str) -> NativeGrid:
    """The :class:`NativeGrid` of a disturbance function, built once per process."""
    key = (str(art.folder), art.manifest.digest, w_function)
    with _LOCK:
        hit = _GRIDS.get(key)
        if hit is None:
            hit = _GRIDS[key] = NativeGrid(art, w_function)
        return hit


_ROLL = _template("roll.c")
_ROLLER: list[Any] = []  # the compiled roller, loaded once per process


def roller() -> Any:
    """``smcgen_roll`` of ``templates/roll.c``: compiled once per machine (the compile cache), loaded once here."""
    import hashlib
    import tempfile

    from ..artifacts.cache import compiled_library

    with _LOCK:
        if not _ROLLER:
            text = _ROLL.encode()
            with tempfile.TemporaryDirectory(prefix="smcgen-roll-") as tmp:
                c_file = Path(tmp) / "smcgen_roll.c"
                c_file.write_bytes(text)
                lib, _ = compiled_library(c_file, hashlib.sha256(text).hexdigest())
            fn = ctypes.CDLL(str(lib)).smcgen_roll
            vp, lg = ctypes.c_void_p, ctypes.c_long
            fn.argtypes = [vp, vp, vp, vp, lg, lg, lg, lg, lg, vp, vp, ctypes.c_double, vp, vp]
            fn.restype = lg
            _ROLLER.append(fn)
        return _ROLLER[0]


class StepRoller:
    """A compiled library's generated step ``x+, xc+, log = step(x, xc, p, w, nz, dt)`` rolled over a horizon in a
    C loop, through the step's CasADi C API (``templates/roll.c``; nz = 0): what verify's trajectories need, about
    0.1 us a sample where CasADi's ``mapaccum`` takes 2.5-3 us (compiled or VM).

    ``shape``: the step as a CasADi Function (the manifest's): its inputs and outputs must be dense vectors of
    sizes n, nc, len(p), mw, n, 1 and n, nc, nlog (:meth:`fits`).
    """

    def __init__(self, library: Path, name: str, shape: ca.Function) -> None:
        self._dll = ctypes.CDLL(str(library))
        self._keep = [getattr(self._dll, name), getattr(self._dll, f"{name}_work")]
        self._f = ctypes.cast(self._keep[0], ctypes.c_void_p)
        self._work = ctypes.cast(self._keep[1], ctypes.c_void_p)
        hooks = [getattr(self._dll, f"{name}_{h}", None) for h in ("checkout", "release")]
        self._hooks = [None if h is None else ctypes.cast(h, ctypes.c_void_p) for h in hooks]
        self.n, self.nc, self.mw = shape.size1_in(0), shape.size1_in(1), shape.size1_in(3)
        self.nlog = shape.nnz_out(2)

    @staticmethod
    def fits(shape: ca.Function) -> bool:
        """Whether the step has the six dense vector inputs and three outputs the roller passes."""
        if shape.n_in() != 6 or shape.n_out() != 3:
            return False
        dense = all(shape.sparsity_in(i).is_dense() and shape.size2_in(i) == 1 for i in range(6))
        n = shape.size1_in(0)
        return bool(dense and shape.size1_in(4) == n and shape.size1_in(5) == 1
                    and all(shape.sparsity_out(i).is_dense() for i in range(2))
                    and (shape.size1_out(0), shape.size1_out(1)) == (n, shape.size1_in(1)))  # fmt: skip

    def roll(
        self, x0: np.ndarray, xc0: np.ndarray, p: np.ndarray, W: np.ndarray, dt: float
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """(X, XC): rows 0..N, from x0, xc0 with the disturbance rows W (N, mw); None where the step reports an
        error (CasADi's own call of it raises, saying which)."""
        N = W.shape[0]
        X = np.empty((N + 1, self.n))
        XC = np.empty((N + 1, self.nc))
        X[0], XC[0] = x0, xc0
        pp = np.ascontiguousarray(p, float)
        WW = np.ascontiguousarray(W, float).reshape(N, self.mw)
        rc = roller()(self._f, self._work, self._hooks[0], self._hooks[1], N, self.n, self.nc, self.mw, self.nlog,
                       pp.ctypes.data, WW.ctypes.data, float(dt), X.ctypes.data, XC.ctypes.data)  # fmt: skip
        if rc == -1:
            raise MemoryError("smcgen_roll: no memory for the work arrays")
        return None if rc == -2 else (X, XC)


def coded_values(art: Artifacts, p: np.ndarray) -> tuple[tuple[int, float], ...]:
    """``(offset, value)`` in the parameter vector ``p`` of every :data:`CODED` parameter the artifacts have."""
    return tuple(
        (int(e["offset"]), float(p[int(e["offset"])])) for e in art.manifest["parameters"] if e["name"] in CODED
    )


def specialise(step: ca.Function, coded: tuple[tuple[int, float], ...]) -> ca.Function:
    """``step`` with the entries ``coded`` of its input ``p`` (the third) fixed: the branches they rule out dropped.

    CasADi folds an operation on constants where the expression is built, so the comparisons of a
    coded parameter become constants and ``if_else`` keeps the branch taken: the sign switching
    no longer computes tanh and sat beside it (the paper run's C loop 3.55 -> 3.32 ms, A/B).  The operations that remain
    are those the generic step performs, in the same order, so the result is the same number (an
    untaken branch's ``+ 0`` is gone: at most the sign of an exact zero differs).  A step that is not
    an SX function (rolled sub-steps, ``mapaccum``) is returned as it is (its codes stay inputs).
    """
    if not coded or not step.is_a("SXFunction"):
        return step
    ins = step.sx_in()
    p = ins[2]
    entries = [p[i] for i in range(p.numel())]
    for offset, value in coded:
        entries[offset] = ca.SX(value)
    outs = step.call([*ins[:2], ca.vertcat(*entries), *ins[3:]])
    return ca.Function(f"{step.name()}_coded", ins, outs, step.name_in(), step.name_out(), {"cse": True})


class NativeHorizon:
    """The compiled C loop of one run structure, its coded parameters and scenario disturbance (module docs).

    ``coded`` (:func:`coded_values`) are compiled in (:func:`specialise`): a run with other codes
    needs another horizon (:func:`native_horizon` builds it), a run with other numbers does not.
    """

    def __init__(
        self, art: Artifacts, st: Structure, w_function: str, coded: tuple[tuple[int, float], ...] = ()
    ) -> None:
        from ..artifacts.cache import function_library
        from .steps import build_step, sources

        man = art.manifest
        n, m = man.n, man.m
        if st.base:
            step_name = man["laws"][st.function]["step"]
            serialized = man["functions"][step_name]
            parts = [step_name, serialized]

            def source() -> ca.Function:
                return ca.Function.deserialize(serialized)
        else:
            step_name = st.step_name(man.name)
            parts = [step_name, repr(st), *sources(man, st)]

            def source() -> ca.Function:
                return build_step(man, st)

        fw = man.deserialize(w_function)
        step = specialise(source(), coded)
        extra = st.extra_inputs(n, m, step.size1_in(2))
        self.n, self.m, self.K = n, m, st.substeps

        fs = sample_function(step, fw, n, m, self.K, [(nm, sz) for nm, sz, _ in extra])
        self.coded = coded
        self.nc, self.nlog = fs.size1_in(1), fs.size1_out(2)
        self.nref = sum(size for nm, size, _ in extra if nm == "ref")
        self.nlim = sum(size for nm, size, _ in extra if nm != "ref")  # the constant inputs, one vector
        driver = _DRIVER.format(
            n=n, m=m, nc=self.nc, nlog=self.nlog, nref=self.nref, nlim=self.nlim,
            sample=fs.name(), wname=fw.name(), smc_w=_smc_w(fw),
        )  # fmt: skip

        def build() -> list[Any]:
            return [fs, fw]

        stem = f"{man.name}_native"
        key = ["native", NATIVE_VERSION, w_function, man["functions"][w_function], repr(coded), *parts]
        lib = function_library(key, stem, build, suffix=driver)
        dll = ctypes.CDLL(str(lib))
        fn = dll.smcgen_horizon
        vp = ctypes.c_void_p  # addresses of float64 arrays (a.ctypes.data): cheaper than typed pointers
        fn.argtypes = [vp] * 9 + [ctypes.c_double, ctypes.c_long, ctypes.c_double, vp, vp]
        fn.restype = ctypes.c_long
        self._fn = fn
        self._dll = dll
        self._buffers: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._lock = threading.Lock()

    def buffers(self, N: int) -> tuple[np.ndarray, np.ndarray]:
        """Result arrays ``X`` ((N + 1, n)) and ``LOG`` ((N, nlog)) for a run of N samples.

        The arrays of the last run of this length are handed out again when nothing refers to them
        any more (no result, view or copy of a view: their reference count says so), so repeated
        runs whose results are dropped (a timing loop, a sweep keeping metrics) write into memory that
        is already mapped; arrays still referenced are never reused, so a result stays valid.
        """
        with self._lock:
            held = self._buffers.get(N)
            # references: the dict's tuple, `held` and getrefcount's argument
            if held is not None and all(sys.getrefcount(a) == 3 for a in held):
                return held
            fresh = (np.empty((N + 1, self.n)), np.empty((N, self.nlog)))
            self._buffers = {N: fresh}  # one length kept: a sweep over dt does not pile up buffers
            return fresh

    def run(  # noqa: PLR0913  one per argument of horizon.c's C loop (ctypes)
        self,
        x0: np.ndarray,
        xc0: np.ndarray,
        p: np.ndarray,
        theta: np.ndarray,
        amp: np.ndarray,
        freq: np.ndarray,
        NZ: np.ndarray | None,
        REF: np.ndarray | None,
        LIM: np.ndarray | None,
        dt: float,
        N: int,
        bound: float,
        X: np.ndarray,
        LOG: np.ndarray,
    ) -> int | None:
        """Run N samples into ``X`` ((N + 1, n), C order) and ``LOG`` ((N, nlog)); the first bad sample or None."""

        def ptr(a: np.ndarray | None) -> int | None:
            if a is None:
                return None
            if a.dtype != np.float64 or not a.flags.c_contiguous:
                raise TypeError("smcgen_horizon: expected C-contiguous float64 arrays")
            return int(a.ctypes.data)

        for offset, value in self.coded:
            if p[offset] != value:
                raise ValueError(f"smcgen_horizon: compiled for p[{offset}] = {value}, called with {p[offset]}")
        # every array bound to a name for the duration of the call (ptr() passes bare addresses)
        xc = np.zeros(self.nc + 1)
        xc[: self.nc] = xc0
        x0c = np.ascontiguousarray(x0, float)
        th = np.ascontiguousarray(theta, float) if theta.size else np.zeros(1)
        out = self._fn(
            ptr(x0c), ptr(xc), ptr(p), ptr(th), ptr(amp), ptr(freq), ptr(NZ),
            ptr(REF), ptr(LIM), float(dt), int(N), float(bound), ptr(X), ptr(LOG),
        )  # fmt: skip
        if out == -2:
            raise MemoryError("smcgen_horizon: no memory for the work arrays")
        if out == -3:
            raise RuntimeError("smcgen_horizon: a generated function reported an error")
        return None if out < 0 else int(out)


_CACHE: dict[tuple[Any, ...], NativeHorizon] = {}
_LOCK = threading.Lock()


def native_horizon(
    art: Artifacts, st: Structure, w_function: str, coded: tuple[tuple[int, float], ...] = ()
) -> NativeHorizon:
    """The :class:`NativeHorizon` of a structure, coded parameters and disturbance function, built once per process."""
    key = (str(art.folder), art.manifest.digest, st, w_function, coded)
    with _LOCK:
        hit = _CACHE.get(key)
        if hit is None:
            hit = _CACHE[key] = NativeHorizon(art, st, w_function, coded)
        return hit
