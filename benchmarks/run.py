"""Speed benchmark: every way of simulating the paper scenario, side by side in one process.

    python benchmarks/run.py                # everything, writes docs/benchmarks.md and benchmarks/results.json
    python benchmarks/run.py --quick        # fewer repetitions, a 1000-run sweep, no n = 15 plants

The paper scenario: plasma torch (34), law "adaptive", scenario "nominal" (20 s,
dt = 1 ms, N = 20000 samples, every sample logged).  Each entry is timed R
times and reported as the median (and the spread min..max); ratios are of
medians.  The hand-written C (benchmarks/paper_floor.c) is the floor; every
implementation that computes the same sampled-data closed loop is checked
against the generated code's trajectory before it is timed.

A benchmark, not a test: nothing here asserts a speed (STYLE.md).  The machine
is shared (2 cores); the numbers move by some 10-20 % between runs.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import math
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

# as the smcgen command sets it (smcgen/cli.py): one BLAS thread per process, for every row alike
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))
SPEC = ROOT / "derivation" / "plasma_torch.toml"

import casadi as ca  # noqa: E402

import smcgen.derivation.design  # noqa: E402
import smcgen.emit.codegen  # noqa: E402 - imported before any timing ("inside the process, after imports")
import smcgen.verify  # noqa: E402, F401
from smcgen.artifacts.cache import CODEGEN_OPTIONS, COMPILE_FLAGS, compiler_command  # noqa: E402
from smcgen.build.pipeline import ensure_artifacts, generate  # noqa: E402
from smcgen.engines import fused  # noqa: E402
from smcgen.engines.interface import RunInputs  # noqa: E402
from smcgen.engines.simulator import RING, PingPong, _disturbance_grid, simulate  # noqa: E402
from smcgen.runtime.loader import Artifacts, load_artifacts  # noqa: E402

LOG_FIELDS = ("u", "s", "sigma", "vhat", "mode", "guard", "switched")


_DEFERRED: list[tuple[dict[str, Any], Any, Any, list[float]]] | None = None


def paper_inputs(art: Artifacts) -> tuple[int, float, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The paper scenario's inputs to a step loop: N, dt, x0, p, xc0, the w grid and zero noise."""
    scen = art.scenario("nominal")
    N, dt = 20000, 1e-3
    x0 = np.array(scen["x0"])
    p = art.parameter_vector(x0=x0)
    xc0 = art.initial_controller_state("adaptive")
    W3 = np.ascontiguousarray(_disturbance_grid(art, scen, N, dt))
    return N, dt, x0, p, xc0, W3, np.zeros((N, 3))


def run_interleaved() -> None:
    """Time every deferred entry round-robin: each round runs each entry once, so a load that comes and goes
    (the machine is shared) falls on all of them alike and their ratios stay meaningful."""
    global _DEFERRED
    items, _DEFERRED = _DEFERRED or [], None
    for r in range(max((d["reps"] for d, *_ in items), default=0)):
        for d, fn, setup, ts in items:
            if r < d["reps"]:
                if setup is not None:
                    setup()
                t0 = time.perf_counter()
                fn()
                ts.append(time.perf_counter() - t0)
    for d, _, _, ts in items:
        d.update(median=statistics.median(ts), min=min(ts), max=max(ts), interleaved=True)


def timeit(fn, reps: int, setup=None) -> dict[str, Any]:
    """Median, min and max wall time of ``fn()`` over ``reps`` calls (``setup()`` untimed before each).

    While ``_DEFERRED`` is a list the entry is only registered; ``run_interleaved()`` fills its dict in.
    """
    if _DEFERRED is not None:
        d: dict[str, Any] = {"reps": reps}
        _DEFERRED.append((d, fn, setup, []))
        return d
    ts = []
    out = None
    for _ in range(reps):
        if setup is not None:
            setup()
        t0 = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t0)
    return {"median": statistics.median(ts), "min": min(ts), "max": max(ts), "reps": reps, "last": out}


def paper_params(art: Artifacts) -> dict[str, float]:
    """The numbers of the paper scenario, from the artifacts' parameter table."""
    rv = art.resolve(scenario="nominal")
    p = rv.p
    off = {e["name"]: e["offset"] for e in art.manifest["parameters"]}
    x1_ref = p[off["x1_ref"] : off["x1_ref"] + 2]
    return {
        "a": p[off["plant.a"]],
        "b": p[off["plant.b"]],
        "c": p[off["plant.c"]],
        "F1": p[off["F"]],
        "F2": p[off["F"] + 1],
        "P11": p[off["P"]],
        "P12": p[off["P"] + 1],
        "P22": p[off["P"] + 2],
        "gamma": p[off["gamma"]],
        "omega": p[off["omega"]],
        "mu": p[off["mu"]],
        "epsilon": p[off["epsilon"]],
        "Gamma": p[off["Gamma"]],
        "switch_fraction": p[off["switch_fraction"]],
        "x1_ref_sq": float(x1_ref @ x1_ref),
        "exponent": 5 / 3,
        "va0": float(rv.values["va0"]),
        "w_amp": 0.2,
        "w_freq": 1.5 * math.pi,
    }


def reference(art: Artifacts) -> tuple[np.ndarray, np.ndarray]:
    res = simulate(art, "nominal", "adaptive", engine="loop")
    log = np.column_stack([res.u, res.s, res.sigma, res.vhat, res.mode, res.guard, res.switched])
    return np.vstack([res.x, res.x_final]), log


def agreement(X: np.ndarray, LOG: np.ndarray, Xr: np.ndarray, Lr: np.ndarray) -> dict[str, Any]:
    rows = min(len(X), len(Xr))
    dx = float(np.abs(X[:rows] - Xr[:rows]).max())
    du = float(np.abs(LOG[: rows - 1, 0] - Lr[: rows - 1, 0]).max())
    same_modes = bool(np.array_equal(LOG[: rows - 1, 4:], Lr[: rows - 1, 4:]))
    return {
        "max_abs_dx": dx,
        "max_abs_du": du,
        "same_mode_guard_switch": same_modes,
        "bitwise": bool(np.array_equal(X[:rows], Xr[:rows]) and np.array_equal(LOG[: rows - 1], Lr[: rows - 1])),
    }


# ---------------------------------------------------------------- the floor


class FloorParams(ctypes.Structure):
    _fields_ = [
        (k, ctypes.c_double)
        for k in (
            "a",
            "b",
            "c",
            "F1",
            "F2",
            "P12",
            "P22",
            "gamma",
            "omega",
            "mu",
            "epsilon",
            "Gamma",
            "switch_fraction",
            "x1_ref_sq",
            "exponent",
            "va0",
            "w_amp",
            "w_freq",
        )
    ]


def bench_floor(art: Artifacts, ref, reps: int, tmp: Path, defines: tuple[str, ...] = ()) -> dict[str, Any]:
    lib_path = tmp / f"paper_floor{''.join(defines)}.so"
    cmd = [
        shutil.which(compiler_command()) or "cc",
        *COMPILE_FLAGS,
        *defines,
        str(HERE / "paper_floor.c"),
        "-o",
        str(lib_path),
        "-lm",
    ]
    subprocess.run(cmd, check=True)
    lib = ctypes.CDLL(str(lib_path))
    fn = lib.paper_floor_run
    fn.restype = ctypes.c_int
    prm = paper_params(art)
    cp = FloorParams(**{k: prm[k] for k, _ in FloorParams._fields_})
    N, dt = 20000, 1e-3
    x0 = np.array(art.scenario("nominal")["x0"])

    def run() -> tuple[np.ndarray, np.ndarray, int]:
        X, LOG = np.empty((N + 1, 3)), np.empty((N, 7))  # allocated per run, as every engine must
        k = fn(
            ctypes.byref(cp),
            x0.ctypes.data_as(ctypes.c_void_p),
            ctypes.c_int(N),
            ctypes.c_double(dt),
            X.ctypes.data_as(ctypes.c_void_p),
            LOG.ctypes.data_as(ctypes.c_void_p),
        )
        return X, LOG, k

    X, LOG, k = run()
    assert k == N, k
    t = timeit(run, reps)
    X0, L0 = np.empty((N + 1, 3)), np.empty((N, 7))
    args = (
        ctypes.byref(cp),
        x0.ctypes.data_as(ctypes.c_void_p),
        ctypes.c_int(N),
        ctypes.c_double(dt),
        X0.ctypes.data_as(ctypes.c_void_p),
        L0.ctypes.data_as(ctypes.c_void_p),
    )
    t_reuse = timeit(lambda: fn(*args), reps)
    return {
        "time": t,
        "time_reused_arrays": t_reuse,
        "agreement": agreement(X, LOG, *ref),
        "command": " ".join([*cmd[:1], *COMPILE_FLAGS, *defines, "benchmarks/paper_floor.c", "-lm"]),
    }


# ---------------------------------------------------------------- engines


def bench_engine(art: Artifacts, engine: str, reps: int, ref) -> dict[str, Any]:
    grid = fused.disturbance_grid(art)
    res = simulate(art, "nominal", "adaptive", engine=engine)
    X = np.vstack([res.x, res.x_final])
    L = np.column_stack([res.u, res.s, res.sigma, res.vhat, res.mode, res.guard, res.switched])
    from smcgen.engines import simulator as sim

    def fresh() -> None:  # the first call with these numbers: no grid, no plan of the run (the gate's memo stays)
        grid._memo.clear()
        sim._PLANS.clear()

    def call() -> Any:
        return simulate(art, "nominal", "adaptive", engine=engine)

    first = timeit(call, reps, setup=fresh)
    repeated = timeit(call, reps)
    # the fused row: the call repeated (its plan and result arrays reused); the loop row: its grid computed
    total, cached = (repeated, first) if engine == "fused" else (first, repeated)
    _, _, x0, p, xc0, W3, NZ = paper_inputs(art)
    step = art.step("adaptive")
    from smcgen.engines.simulator import _loop

    if engine == "fused":  # the native C loop (smcgen.engines.native): w evaluated inside it, no grid
        from smcgen.engines.native import coded_values, native_horizon
        from smcgen.engines.steps import structure_of

        rv = art.resolve("adaptive", "nominal")
        coded = coded_values(art, rv.p)
        nh = native_horizon(art, structure_of(art, "adaptive"), art.scenario("nominal")["function"], coded)
        one, th = np.ones(art.m), np.asarray(rv.theta, float)
        Xb, Lb = np.empty((len(NZ) + 1, art.n)), np.empty((len(NZ), nh.nlog))

        def core_fn() -> Any:
            return nh.run(x0, xc0, p, th, one, one, None, None, None, 1e-3, len(NZ), 1e8, Xb, Lb)
    else:

        def core_fn() -> Any:
            return _loop(step, x0, xc0, p, W3, NZ, 1e-3, 1e8)

    core = timeit(core_fn, reps)
    return {"time": total, "time_grid_cached": cached, "engine_only": core, "agreement": agreement(X, L, *ref)}


def bench_grid(art: Artifacts, reps: int) -> dict[str, Any]:
    grid = fused.disturbance_grid(art)
    scen = art.scenario("nominal")
    fast = timeit(lambda: grid.grid(scen["function"], 20000, 1e-3), reps, setup=grid._memo.clear)
    fw = art.disturbance("nominal")
    tt = np.arange(40001) * 0.5e-3

    def via_map() -> np.ndarray:
        return np.asarray(fw.map(tt.size)(tt.reshape(1, -1)))

    return {"compiled_grid": fast, "function_map_from_python": timeit(via_map, reps)}


def old_loop(step, x0, xc0, p, W3, NZ, dt):
    """The loop engine before this work: NumPy row copies in and out (six per sample)."""
    N, n = NZ.shape
    nlog = step.size1_out(2)
    X, LOG = np.empty((N + 1, n)), np.empty((N, nlog))
    X[0] = x0
    xin, xc, xo, xco = np.array(x0, float), np.array(xc0, float), np.empty(n), np.empty(len(xc0))
    w3, nz, logo, pv, dtv = np.empty(W3.shape[1]), np.empty(n), np.empty(nlog), np.array(p, float), np.array([dt])
    buf, trigger = step.buffer()
    for i, a in enumerate((xin, xc, pv, w3, nz, dtv)):
        buf.set_arg(i, memoryview(a))
    for i, r in enumerate((xo, xco, logo)):
        buf.set_res(i, memoryview(r))
    for k in range(N):
        w3[:] = W3[k]
        nz[:] = NZ[k]
        trigger()
        LOG[k] = logo
        X[k + 1] = xo
        xin[:] = xo
        xc[:] = xco
    return X, LOG


def rebind_loop(step, x0, xc0, p, W3, NZ, dt):
    """Bind every argument and result to its row with set_arg/set_res each sample (no copies)."""
    N, n = NZ.shape
    nlog, nc = step.size1_out(2), len(xc0)
    X, LOG, XC = np.empty((N + 1, n)), np.empty((N, nlog)), np.empty((N + 1, nc))
    X[0], XC[0] = x0, xc0
    pv, dtv = np.array(p, float), np.array([dt])
    W3 = np.ascontiguousarray(W3)
    buf, trigger = step.buffer()
    buf.set_arg(2, memoryview(pv))
    buf.set_arg(5, memoryview(dtv))
    mX, mXC, mL, mW, mN = (memoryview(a.reshape(-1)) for a in (X, XC, LOG, W3, NZ))
    m3 = W3.shape[1]
    for k in range(N):
        buf.set_arg(0, mX[k * n : (k + 1) * n])
        buf.set_arg(1, mXC[k * nc : (k + 1) * nc])
        buf.set_arg(3, mW[k * m3 : (k + 1) * m3])
        buf.set_arg(4, mN[k * n : (k + 1) * n])
        buf.set_res(0, mX[(k + 1) * n : (k + 2) * n])
        buf.set_res(1, mXC[(k + 1) * nc : (k + 2) * nc])
        buf.set_res(2, mL[k * nlog : (k + 1) * nlog])
        trigger()
    return X, LOG


def views_loop(step, x0, xc0, p, W3, NZ, dt):
    """The ping-pong loop with precomputed row views (built before the loop, counted in the time)."""
    N, n = NZ.shape
    nc, m3 = len(xc0), W3.shape[1]
    pp = PingPong(step, x0, xc0, p, dt, m3)  # the engine's own two buffers
    rec = pp.rec
    R, IN = np.empty((N + 1, rec)), np.concatenate([W3, NZ], axis=1)
    trig, ins, recs = pp.triggers, pp.inputs, pp.records
    mIN, mR = memoryview(IN.reshape(-1)), memoryview(R.reshape(-1))
    s = m3 + n
    in_rows = [mIN[k * s : (k + 1) * s] for k in range(N)]
    out_rows = [mR[k * rec : (k + 1) * rec] for k in range(N)]
    ta, tb = trig
    ia, ib = ins
    ra, rb = recs
    for k in range(0, N, 2):
        ia[:] = in_rows[k]
        ta()
        out_rows[k][:] = ra
        ib[:] = in_rows[k + 1]
        tb()
        out_rows[k + 1][:] = rb
    return R[:, :n], R[:N, n + nc :]


def bench_loop_variants(art: Artifacts, reps: int, ref) -> dict[str, Any]:
    N, dt, x0, p, xc0, W3, NZ = paper_inputs(art)
    step = art.step("adaptive")
    out = {}
    for name, fn in (
        ("numpy row copies (before)", old_loop),
        ("set_arg per row", rebind_loop),
        ("precomputed row views", views_loop),
    ):
        X, L = fn(step, x0, xc0, p, W3, NZ, dt)
        out[name] = {
            "time": timeit(lambda fn=fn: fn(step, x0, xc0, p, W3, NZ, dt), reps),
            "bitwise": bool(np.array_equal(X[:N], ref[0][:N]) and np.array_equal(L, ref[1])),
        }
    return out


def bench_fused_alternatives(art: Artifacts, reps: int, ref) -> dict[str, Any]:
    """Chunk sets, and one function per N (generated and compiled for N = 20000)."""
    out: dict[str, Any] = {}
    N, dt, x0, p, xc0, W3, NZ = paper_inputs(art)
    for chunks in ((1000, 100, 10), (10000, 1000, 100, 10), (100, 10)):
        t0 = time.perf_counter()
        fh = fused.FusedHorizon(art, "adaptive", chunks)
        load = time.perf_counter() - t0
        X, L, _ = fh.run(RunInputs(x0, xc0, p, W3, NZ, dt, 1e8))
        out[f"chunks {','.join(map(str, chunks))}"] = {
            "time": timeit(lambda fh=fh: fh.run(RunInputs(x0, xc0, p, W3, NZ, dt, 1e8)), reps),
            "first_load_s": load,
            "bitwise": bool(np.array_equal(X, ref[0]) and np.array_equal(L, ref[1])),
        }
    # one function for exactly this N
    step = ca.Function.deserialize(art.manifest["functions"]["plasma_torch_step_adaptive"])
    t0 = time.perf_counter()
    (f,) = fused.build_chunk_functions(step, (N,))
    tmp = Path(tempfile.mkdtemp(prefix="smcgen-bench-"))
    cg = ca.CodeGenerator("fused_N.c", CODEGEN_OPTIONS)
    cg.add(f)
    cg.generate(str(tmp) + "/")
    subprocess.run(
        [
            shutil.which(compiler_command()) or "cc",
            *COMPILE_FLAGS,
            str(tmp / "fused_N.c"),
            "-o",
            str(tmp / "fused_N.so"),
            "-lm",
        ],
        check=True,
    )
    fe = ca.external(f.name(), str(tmp / "fused_N.so"))
    build = time.perf_counter() - t0
    buf, trigger = fe.buffer()
    X = np.empty((N + 1, 3))
    X[0] = x0
    XC, L = np.empty((N, 3)), np.empty((N, 7))
    xcv, pv, dtv = np.array(xc0), np.array(p), np.array([dt])
    for i, a in enumerate((X[0], xcv, pv, W3, NZ, dtv)):
        buf.set_arg(i, memoryview(np.ascontiguousarray(a).reshape(-1)))
    for i, a in enumerate((X[1:], XC, L)):
        buf.set_res(i, memoryview(a.reshape(-1)))
    trigger()
    out["one function per N (N = 20000)"] = {
        # the lambda keeps the buffer and the bound arrays alive until the deferred timing has run
        "time": timeit(lambda keep=(buf, fe, X, XC, L, W3, NZ, xcv, pv, dtv): trigger(), reps),
        "first_load_s": build,
        "bitwise": bool(np.array_equal(X, ref[0]) and np.array_equal(L, ref[1])),
    }
    shutil.rmtree(tmp, ignore_errors=True)
    return out


def bench_vm(art: Artifacts, reps: int, ref) -> dict[str, Any]:
    vm = Artifacts(art.folder, art.manifest, "vm", None, None)
    out = {}
    for engine in ("loop", "fused"):
        res = simulate(vm, "nominal", "adaptive", engine=engine)
        X = np.vstack([res.x, res.x_final])
        L = np.column_stack([res.u, res.s, res.sigma, res.vhat, res.mode, res.guard, res.switched])
        out[engine] = {
            "time": timeit(lambda e=engine: simulate(vm, "nominal", "adaptive", engine=e), reps),
            "agreement": agreement(X, L, *ref),
        }
    return out


def bench_naive(art: Artifacts, reps: int, ref) -> dict[str, Any]:
    """The step called the ordinary way, f(*args) -> DM, once per sample."""
    N, dt, x0, p, xc0, W3, _ = paper_inputs(art)
    step = art.step("adaptive")

    def run() -> tuple[np.ndarray, np.ndarray]:
        X, LOG = np.empty((N + 1, 3)), np.empty((N, 7))
        X[0] = x0
        x, xc, nz = x0, xc0, np.zeros(3)
        for k in range(N):
            x, xc, log = step(x, xc, p, W3[k], nz, dt)
            X[k + 1] = np.asarray(x).ravel()
            LOG[k] = np.asarray(log).ravel()
        return X, LOG

    X, L = run()
    return {"time": timeit(run, reps), "agreement": agreement(X, L, *ref)}


def bench_numpy(art: Artifacts, reps: int, ref) -> dict[str, Any]:
    import numpy_loop

    prm = paper_params(art)
    x0 = np.array(art.scenario("nominal")["x0"])
    X, L = numpy_loop.run(20000, 1e-3, x0, prm)
    return {"time": timeit(lambda: numpy_loop.run(20000, 1e-3, x0, prm), reps), "agreement": agreement(X, L, *ref)}


def bench_opensmc(art: Artifacts, reps: int) -> dict[str, Any]:
    """OpenSMC 2.0's Simulator (RK4, u held over dt) on the plasma torch with its closest law.

    OpenSMC's controllers are written for second-order plants (e = xref[0] - x[0],
    edot); its closest law is AdaptiveSMC (eta' = gamma |s|, u = u_eq + eta sgn(s)
    + lam s).  Here it is an OpenSMC Controller subclass with that adaptation on the
    paper's surface s = F x1 + z (phi = 0, no integral term, no barrier) and the
    equivalent control of (34); the plant is an OpenSMC Plant subclass.
    """
    try:
        import opensmc
        from opensmc.core import Controller, Plant
        from opensmc.simulator import Simulator
    except ImportError as exc:
        return {"error": f"opensmc is not installed ({exc}); pip install opensmc"}
    prm = paper_params(art)
    a, b, c = prm["a"], prm["b"], prm["c"]
    F1, F2 = prm["F1"], prm["F2"]

    class Torch(Plant):
        def __init__(self) -> None:
            super().__init__(3, 1, 3, "plasma torch (34)")

        def dynamics(self, t, x, u, d=None):
            w = 0.0 if d is None else d[0]
            return np.array(
                [x[1], x[2], a * x[0] - b * x[1] - x[2] - c * x[0] * x[1] - x[0] ** 3 + float(np.atleast_1d(u)[0]) + w]
            )

    class Closest(Controller):
        def __init__(self) -> None:
            super().__init__()
            self.gamma, self.eta0, self.mu, self.dt = prm["Gamma"], prm["va0"], prm["mu"], 1e-3
            self._eta = self.eta0

        def compute(self, t, x, xref, plant=None, **kwargs):
            s = F1 * x[0] + F2 * x[1] + x[2]
            self._eta += self.dt * self.gamma * abs(s)
            u_eq = -((a) * x[0] + (F1 - b) * x[1] + (F2 - 1.0) * x[2] - c * x[0] * x[1] - x[0] ** 3)
            u = u_eq - (self._eta + self.mu) * np.sign(s)
            return u, {"s": s, "eta": self._eta}

        def reset(self) -> None:
            self._eta = self.eta0

    x0 = np.array(art.scenario("nominal")["x0"])
    sim = Simulator(dt=1e-3, T=20.0, method="rk4")

    def run() -> dict[str, Any]:
        return sim.run(Closest(), Torch(), dist_fn=lambda t: np.array([0.2 * math.sin(1.5 * math.pi * t), 0, 0]), x0=x0)

    res = run()
    return {
        "time": timeit(run, reps),
        "version": opensmc.__version__,
        "samples": len(res["t"]),
        "final_state": res["x"][-1].tolist(),
        "max_abs_x1_after_5s": float(np.abs(res["x"][5000:, :2]).max()),
    }


def bench_step_loop(art: Artifacts, reps: int, ref, tmp: Path) -> dict[str, Any]:
    """The artifacts' generated step called from a plain C loop (same compiler flags as the cache)."""
    lib_path = tmp / "step_loop.so"
    c_file = Path(art.folder) / f"{art.name}.c"
    subprocess.run(
        [
            shutil.which(compiler_command()) or "cc",
            *COMPILE_FLAGS,
            str(HERE / "step_loop.c"),
            str(c_file),
            "-o",
            str(lib_path),
            "-lm",
        ],
        check=True,
    )
    fn = ctypes.CDLL(str(lib_path)).step_loop_run
    fn.restype = ctypes.c_int
    N, dt, x0, p, xc0, W3, NZ = paper_inputs(art)
    ptr = ctypes.c_void_p

    def run() -> tuple[np.ndarray, np.ndarray]:
        X, LOG = np.empty((N + 1, 3)), np.empty((N, 7))
        fn(
            p.ctypes.data_as(ptr),
            x0.ctypes.data_as(ptr),
            xc0.ctypes.data_as(ptr),
            W3.ctypes.data_as(ptr),
            NZ.ctypes.data_as(ptr),
            ctypes.c_int(N),
            ctypes.c_double(dt),
            X.ctypes.data_as(ptr),
            LOG.ctypes.data_as(ptr),
        )
        return X, LOG

    X, L = run()
    return {"time": timeit(run, reps), "agreement": agreement(X, L, *ref)}


def bench_ivp(art: Artifacts, limit: float, method: str = "RK45") -> dict[str, Any]:
    """scipy solve_ivp with the adaptive law (21)-(24) in the right-hand side (continuous time, no sampling)."""
    from scipy.integrate import solve_ivp

    prm = paper_params(art)
    a, b, c = prm["a"], prm["b"], prm["c"]
    F1, F2, P12, P22 = prm["F1"], prm["F2"], prm["P12"], prm["P22"]
    gamma, omega, mu, eps, Gam = prm["gamma"], prm["omega"], prm["mu"], prm["epsilon"], prm["Gamma"]
    sf, ref2 = prm["switch_fraction"], prm["x1_ref_sq"]
    state = {"mode": 0, "evals": 0, "t": 0.0}
    t_start = time.perf_counter()

    class OutOfTime(Exception):
        pass

    def rhs(t: float, z: np.ndarray) -> np.ndarray:
        state["evals"] += 1
        if state["evals"] % 1000 == 0 and time.perf_counter() - t_start > limit:
            raise OutOfTime
        state["t"] = max(state["t"], t)
        x, y, zz, I, va = z
        phi = -gamma * math.exp(-(x * x + y * y) / ref2)
        C11, C12 = F1 - phi * P12, F2 - phi * P22
        s = C11 * x + C12 * y + zz
        dphi = phi * (-2.0 * (x * y + y * zz) / ref2)
        sigma = s + omega * I
        spow = math.copysign(abs(s) ** (5 / 3), s)
        nsig = abs(sigma)
        if state["mode"] == 0 and nsig <= sf * eps:
            state["mode"] = 1
        vhat = va if state["mode"] == 0 or nsig >= eps else nsig / (eps - nsig)
        f = -c * x * y - x**3
        u = -(
            (a - dphi * P12) * x
            + (C11 - b - dphi * P22) * y
            + (C12 - 1.0) * zz
            + f
            + omega * spow
            + (vhat + mu) * math.copysign(1.0, sigma) * (sigma != 0)
        )
        w = 0.2 * math.sin(1.5 * math.pi * t)
        return np.array(
            [y, zz, a * x - b * y - zz - c * x * y - x**3 + u + w, spow, Gam * nsig if state["mode"] == 0 else 0.0]
        )

    z0 = np.array([0.4, 0.2, 0.2, 0.0, prm["va0"]])
    try:
        sol = solve_ivp(rhs, (0.0, 20.0), z0, method=method, rtol=1e-6, atol=1e-9, t_eval=np.arange(20000) * 1e-3)
        wall = time.perf_counter() - t_start
        return {
            "method": method,
            "finished": True,
            "success": bool(sol.success),
            "wall_s": wall,
            "rhs_evals": state["evals"],
            "status": sol.message,
            "t_reached": float(sol.t[-1]) if sol.t.size else 0.0,
            "final_state": sol.y[:3, -1].tolist() if sol.t.size else None,
            "limit_s": limit,
        }
    except OutOfTime:
        return {
            "method": method,
            "finished": False,
            "success": False,
            "wall_s": time.perf_counter() - t_start,
            "limit_s": limit,
            "t_reached": state["t"],
            "rhs_evals": state["evals"],
        }


# ---------------------------------------------------------------- regeneration


def bench_regenerate(reps_cold: int, reps_cached: int) -> dict[str, Any]:
    from sympy.core.cache import clear_cache

    from smcgen.verify.base import clear_lambdified

    old = os.environ.get("SMCGEN_CACHE")
    colds, stages, edits = [], [], []
    try:
        for _ in range(reps_cold):
            tmp = Path(tempfile.mkdtemp(prefix="smcgen-bench-regen-"))
            os.environ["SMCGEN_CACHE"] = str(tmp / "cache")
            clear_cache()  # SymPy's, and verify's lambdified functions: each run derives and verifies cold
            clear_lambdified()
            t0 = time.perf_counter()
            generate(SPEC, tmp / "art", quiet=True)
            t1 = time.perf_counter()
            load_artifacts(tmp / "art")
            t2 = time.perf_counter()
            colds.append(t2 - t0)
            stages.append({"derive_verify_generate": t1 - t0, "compile_load": t2 - t1})
            # a number of the spec edited (mu), generated again in the same process: the user's edit-and-run
            # loop (the same C, found in the compile cache; verify's lambdified functions reused)
            edited = tmp / "edited.toml"
            text = SPEC.read_text()
            assert "\nmu = 150" in text
            edited.write_text(text.replace("\nmu = 150", "\nmu = 140"))
            t3 = time.perf_counter()
            generate(edited, tmp / "edited", quiet=True)
            load_artifacts(tmp / "edited")
            edits.append(time.perf_counter() - t3)
            shutil.rmtree(tmp, ignore_errors=True)
        tmp = Path(tempfile.mkdtemp(prefix="smcgen-bench-regen-"))
        os.environ["SMCGEN_CACHE"] = str(tmp / "cache")
        ensure_artifacts(SPEC, tmp / "art", quiet=True)
        cached = timeit(lambda: ensure_artifacts(SPEC, tmp / "art", quiet=True), reps_cached)
        shutil.rmtree(tmp, ignore_errors=True)
    finally:
        if old is None:
            os.environ.pop("SMCGEN_CACHE", None)
        else:
            os.environ["SMCGEN_CACHE"] = old
    return {
        "cold": {
            "median": statistics.median(colds),
            "min": min(colds),
            "max": max(colds),
            "reps": reps_cold,
            "stages": stages,
        },
        "edited": {"median": statistics.median(edits), "min": min(edits), "max": max(edits), "reps": reps_cold},
        "cached": {k: v for k, v in cached.items() if k != "last"},
    }


def bench_growth(sizes: list[tuple[int, int]], rounds: int = 3) -> list[dict[str, Any]]:
    """Cold regeneration of each chain plant, ``rounds`` times round-robin over the sizes (a load or a slow
    spell of the shared machine falls on every size alike); each column is the median over the rounds."""
    runs: dict[tuple[int, int], list[dict[str, Any]]] = {}
    for k in range(rounds):
        for row in _growth_round(sizes, verbose=k == rounds - 1):
            runs.setdefault((row["n"], row["m"]), []).append(row)
    out = []
    for n, m in sizes:
        rs = runs[(n, m)]
        row = dict(rs[-1])
        for key in ("parse", "derive", "verify", "generate", "compile_load", "total", "fused_ns_per_step"):
            row[key] = float(np.median([r[key] for r in rs]))
        row["total_all"] = [r["total"] for r in rs]
        row["rounds"] = len(rs)
        row["failed_checks"] = sorted({c for r in rs for c in r["failed_checks"]})
        out.append(row)
    return out


def _growth_round(sizes: list[tuple[int, int]], verbose: bool) -> list[dict[str, Any]]:
    from chain_plants import chain_spec
    from sympy.core.cache import clear_cache

    from smcgen.derivation.design import derive
    from smcgen.emit.codegen import write_artifacts
    from smcgen.model.spec import load_spec
    from smcgen.verify import code_checks, run_checks
    from smcgen.verify.base import clear_lambdified

    rows = []
    old = os.environ.get("SMCGEN_CACHE")
    try:
        for n, m in sizes:
            tmp = Path(tempfile.mkdtemp(prefix="smcgen-bench-grow-"))
            os.environ["SMCGEN_CACHE"] = str(tmp / "cache")
            spec_path = tmp / "spec.toml"
            spec_path.write_text(chain_spec(n, m))
            row: dict[str, Any] = {"n": n, "m": m}
            clear_cache()  # SymPy's and verify's functions: every run derives cold, not from the previous round's
            clear_lambdified()
            t = [time.perf_counter()]
            spec = load_spec(spec_path)
            t.append(time.perf_counter())
            design = derive(spec)
            t.append(time.perf_counter())
            # the checks generate runs, in series and on CasADi's VM (generate compiles the C beside them and rolls
            # the trajectories with it): the derivation's growth, comparable from stop to stop
            checks = run_checks(design) + code_checks(design)
            t.append(time.perf_counter())
            failed = [ch.name for ch in checks if not ch.passed and ch.assumption]
            write_artifacts(design, tmp / "art", checks=[ch.as_dict() for ch in checks], forced=bool(failed))
            t.append(time.perf_counter())
            art = load_artifacts(tmp / "art")
            t.append(time.perf_counter())
            row.update(
                {
                    "parse": t[1] - t[0],
                    "derive": t[2] - t[1],
                    "verify": t[3] - t[2],
                    "generate": t[4] - t[3],
                    "compile_load": t[5] - t[4],
                    "total": t[5] - t[0],
                    "failed_checks": failed,
                    "c_bytes": (tmp / "art" / f"{spec.name}.c").stat().st_size,
                }
            )
            res = simulate(art, engine="fused")  # compiles the fused library once
            t0 = time.perf_counter()
            res = simulate(art, engine="fused", repeat=5)
            row["fused_ns_per_step"] = res.wall_s_per_run / 1000 * 1e9
            row["simulate_status"] = res.status
            row["fused_first_use_s"] = t0 - t[5]
            rows.append(row)
            if verbose:
                print(
                    f"  n = {n:2d}, m = {m}: total {row['total']:.2f} s (derive {row['derive']:.2f}, verify "
                    f"{row['verify']:.2f}, generate {row['generate']:.2f}, compile {row['compile_load']:.2f})",
                    file=sys.stderr,
                )
            shutil.rmtree(tmp, ignore_errors=True)
    finally:
        if old is None:
            os.environ.pop("SMCGEN_CACHE", None)
        else:
            os.environ["SMCGEN_CACHE"] = old
    return rows


def bench_run_costs(art: Artifacts, reps: int) -> dict[str, Any]:
    """What one sweep run costs in one process, part by part: the whole call with the gate's numbers cached,
    the gate with a new override (rules, blocks, P, checks, packing), the summary of the result."""
    from smcgen.runtime.gate import resolver as gate

    rng = np.random.default_rng(7)
    man = art.manifest
    res = simulate(art, "nominal", "adaptive", engine="fused")

    def new_override() -> Any:
        return gate._resolve(man, "adaptive", "nominal", {"mu": float(rng.uniform(100, 200))}, None, False)

    def full_run() -> Any:
        r = simulate(art, "nominal", "adaptive", engine="fused", overrides={"mu": float(rng.uniform(100, 200))})
        return r.summary()

    fresh: list[Any] = []

    def new_result() -> None:  # untimed: the run whose summary is timed next, as a sweep's worker has it
        mu = float(rng.uniform(100, 200))
        fresh[:] = [simulate(art, "nominal", "adaptive", engine="fused", overrides={"mu": mu})]

    def fresh_summary() -> Any:
        return fresh[0].summary()

    return {
        "whole_call": timeit(lambda: simulate(art, "nominal", "adaptive", engine="fused"), reps),
        "resolve_new_override": timeit(new_override, reps),
        "summary": timeit(res.summary, reps),
        # the same summary of a result just computed (its arrays are not in the cache as a repeated summary's are)
        "summary_fresh": timeit(fresh_summary, reps, setup=new_result),
        "run_with_new_override_and_summary": timeit(full_run, reps),
    }


def bench_sweep(art: Artifacts, runs: int) -> dict[str, Any]:
    """``runs`` Monte Carlo runs on the local process pool and on a Dask LocalCluster (if installed)."""
    from smcgen.apps.sweep import monte_carlo_runs, sweep

    todo = monte_carlo_runs(
        art, runs, seed=1, x0_spread=0.1, amplitude=(0.5, 2.0), frequency=(0.5, 2.0), vary={"mu": (100.0, 200.0)}
    )
    sweep(art, todo[:64], progress=False)  # warm: the workers' libraries are in the cache
    import resource

    def cpu(who: int) -> float:
        ru = resource.getrusage(who)
        return ru.ru_utime + ru.ru_stime

    def whole_call() -> tuple[float, float]:
        """The fused whole call of the paper run and of the sweep's own runs (their x0, disturbance and mu),
        interleaved and timed next to a sweep (the shared machine's speed drifts within a run)."""
        paper, own = [], []
        for k in range(60):
            t = time.perf_counter()
            simulate(art, "nominal", "adaptive", engine="fused")
            paper.append(time.perf_counter() - t)
            run = todo[k]
            t = time.perf_counter()
            simulate(
                art,
                "nominal",
                "adaptive",
                engine="fused",
                overrides=run.get("overrides"),
                x0=run.get("x0"),
                disturbance_amplitude=run.get("disturbance_amplitude", 1.0),
                disturbance_frequency=run.get("disturbance_frequency", 1.0),
            )
            own.append(time.perf_counter() - t)
        return statistics.median(paper), statistics.median(own)

    def around(a: tuple[float, float], b: tuple[float, float]) -> dict[str, float]:
        return {"whole_call_s": (a[0] + b[0]) / 2, "own_runs_whole_call_s": (a[1] + b[1]) / 2}

    before = whole_call()
    p0, c0 = cpu(resource.RUSAGE_SELF), cpu(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    out = sweep(art, todo, progress=False)
    wall = time.perf_counter() - t0
    # the pool's workers are reaped when the sweep ends, so their CPU time is the children's
    parent_cpu, workers_cpu = cpu(resource.RUSAGE_SELF) - p0, cpu(resource.RUSAGE_CHILDREN) - c0
    res: dict[str, Any] = {
        "runs": runs,
        "wall_s": wall,
        "workers": os.cpu_count(),
        "ok": sum(r["status"] == "ok" for r in out),
        "varied": "x0 +- 0.1, amplitude 0.5..2, frequency 0.5..2, mu 100..200",
        "local": {
            "wall_s": wall,
            "runs_per_s": runs / wall,
            "parent_cpu_s": parent_cpu,
            "workers_cpu_s": workers_cpu,
            **around(before, whole_call()),
        },
    }
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        return res
    import dask

    # Dask's nanny starts its workers with MALLOC_TRIM_THRESHOLD_=65536 (distributed.nanny.pre-spawn-environ):
    # glibc then hands every freed block above 64 KiB back to the system and each run's arrays are faulted in
    # again, which a sweep's batch now undoes while it runs (smcgen.apps.sweep._heap_for_runs). Timed with the
    # variable unset (first: the nanny writes it into this process's environment, where a later cluster would
    # inherit it whatever the setting) and as Dask configures it; the workers' CPU and page faults per run.
    for key, cfg in (
        ("dask_no_trim", {"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}),
        ("dask", {}),
    ):
        if key == "dask_no_trim":
            os.environ.pop("MALLOC_TRIM_THRESHOLD_", None)
        with (
            dask.config.set(cfg),
            LocalCluster(n_workers=os.cpu_count() or 1, threads_per_worker=1, processes=True) as cluster,
            Client(cluster) as client,
        ):
            sweep(art, todo[:64], executor=client, progress=False)
            before = whole_call()
            u0 = client.run(_usage)
            t0 = time.perf_counter()
            out = sweep(art, todo, executor=client, progress=False)
            dwall = time.perf_counter() - t0
            u1 = client.run(_usage)
            trim = client.run(os.environ.get, "MALLOC_TRIM_THRESHOLD_")
            after = whole_call()
        res[key] = {
            "wall_s": dwall,
            "runs_per_s": runs / dwall,
            "ok": sum(r["status"] == "ok" for r in out),
            "workers_cpu_ms_per_run": sum(u1[w][0] - u0[w][0] for w in u1) / runs * 1e3,
            "workers_faults_per_run": sum(u1[w][1] - u0[w][1] for w in u1) / runs,
            "workers_trim_threshold": sorted({str(v) for v in trim.values()}),
            **around(before, after),
        }
    return res


def _usage() -> tuple[float, int]:
    """A process's CPU seconds and minor page faults so far (run in each Dask worker)."""
    import resource

    ru = resource.getrusage(resource.RUSAGE_SELF)
    return ru.ru_utime + ru.ru_stime, ru.ru_minflt


def bench_tune(evaluations: int) -> dict[str, Any]:
    """``smcgen tune`` (derivative-free: CMA-ES) of mu and Gamma over 8 Monte Carlo draws, in this process: the
    rate of the simulations inside the search (:meth:`Problem.run_many`: each CMA-ES generation one sweep call
    on the tune's pool, refused candidates included, nothing simulated for them) beside the whole command's
    (the baselines, the accepted candidate's design checks, the held-out draws)."""
    from smcgen.apps.tune import problem
    from smcgen.cli import main as cli

    spent = {"s": 0.0, "runs": 0, "batches": 0}
    real = problem.Problem.run_many

    def timed(self: Any, candidates: Any, draws: Any) -> Any:
        t = time.perf_counter()
        out = real(self, candidates, draws)
        spent["s"] += time.perf_counter() - t
        spent["runs"] += len(candidates) * len(draws)
        spent["batches"] += 1
        return out

    tmp = Path(tempfile.mkdtemp(prefix="smcgen-bench-tune-"))
    problem.Problem.run_many = timed  # type: ignore[method-assign]
    try:
        t = time.perf_counter()
        rc = cli(["tune", str(SPEC), "--vary", "mu=100:200", "--vary", "Gamma", "--samples", "8", "--x0-spread",
                  "0.1", "--method", "derivative-free", "--max-evaluations", str(evaluations), "--no-progress",
                  "-o", str(tmp / "out")])  # fmt: skip
        wall = time.perf_counter() - t
        tj = json.loads((tmp / "out" / "tune.json").read_text())
    finally:
        problem.Problem.run_many = real  # type: ignore[method-assign]
        shutil.rmtree(tmp, ignore_errors=True)
    return {
        "exit": rc,
        "evaluations": tj["evaluations"],
        "simulations": tj["simulations"],
        "tune_wall_s": tj["wall_s"],
        "command_wall_s": wall,
        "search_s": spent["s"],
        "search_runs": spent["runs"],
        "batches": spent["batches"],
        "runs_per_s": spent["runs"] / spent["s"] if spent["s"] else None,
    }


def bench_noop_generate(reps: int) -> dict[str, Any]:
    """``smcgen generate SPEC -o DIR`` as a process when DIR is current (imports included)."""
    tmp = Path(tempfile.mkdtemp(prefix="smcgen-bench-noop-"))
    cmd = [sys.executable, "-m", "smcgen", "generate", str(SPEC), "-o", str(tmp / "art")]
    subprocess.run(cmd, check=True, capture_output=True)
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True)
        times.append(time.perf_counter() - t0)
    shutil.rmtree(tmp, ignore_errors=True)
    return {"median": statistics.median(times), "min": min(times), "max": max(times), "reps": reps}


def bench_startup(reps: int) -> dict[str, Any]:
    """Start-up as processes (issue 28): ``python -c pass`` (the interpreter alone), ``python -c "import smcgen"``
    and ``smcgen --help`` (``python -m smcgen --help``: the CLI's parser, no command run); each timed ``reps``
    times, interleaved so that a drift of the machine meets all three alike; medians and minima in seconds.
    The modules that ``--help`` imports are listed too (``-X importtime`` would time them; the names are what a
    regression shows first)."""
    cmds = {
        "bare": [sys.executable, "-c", "pass"],
        "import": [sys.executable, "-c", "import smcgen"],
        "help": [sys.executable, "-m", "smcgen", "--help"],
    }
    times: dict[str, list[float]] = {k: [] for k in cmds}
    for _ in range(reps):
        for k, cmd in cmds.items():
            t0 = time.perf_counter()
            subprocess.run(cmd, check=True, capture_output=True)
            times[k].append(time.perf_counter() - t0)
    probe = (
        "import sys, runpy; sys.argv = ['smcgen', '--help']\n"
        "try:\n    runpy.run_module('smcgen', run_name='__main__')\nexcept SystemExit:\n    pass\n"
        "top = {m.split('.')[0] for m in sys.modules}\n"
        "print(' '.join(sorted(top & {'sympy', 'control', 'casadi', 'scipy', 'numpy'})), file=sys.stderr)"
    )
    heavy = subprocess.run([sys.executable, "-c", probe], check=True, capture_output=True, text=True).stderr.split()
    out: dict[str, Any] = {k: {"median": statistics.median(v), "min": min(v), "reps": reps} for k, v in times.items()}
    out["help_imports"] = heavy
    return out


# ---------------------------------------------------------------- report


def ms1(t: dict[str, Any]) -> str:
    """A median in ms, two decimals."""
    return f"{t['median'] * 1e3:.2f} ms"


def ms(t: dict[str, Any] | float) -> str:
    if isinstance(t, dict):
        return f"{t['median'] * 1e3:.2f} ({t['min'] * 1e3:.2f}..{t['max'] * 1e3:.2f})"
    return f"{t * 1e3:.2f}"


HISTORY = HERE / "history.json"


def history_entry(R: dict[str, Any]) -> dict[str, Any]:
    """One line of benchmarks/history.json: the machine's state and the headline ratios of a run."""
    floor = R["floor"]["time"]["median"]
    sw = R["sweep"]["local"]
    own = sw.get("own_runs_whole_call_s")
    g = {(r["n"], r["m"]): r["total"] for r in R["growth"]}
    return {
        "when": R["when"],
        "commit": R.get("commit"),
        "steal": R.get("steal"),
        "floor_ms": floor * 1e3,
        "fused_ratio": R["engines"]["fused"]["time"]["median"] / floor,
        "loop_ratio": R["engines"]["loop"]["time"]["median"] / floor,
        "sweep_efficiency": sw["runs_per_s"] * own / R["sweep"]["workers"] if own else None,
        "regen_ratio": g[(15, 3)] / g[(3, 1)] if (15, 3) in g and (3, 1) in g else None,
    }


def history_rows(R: dict[str, Any]) -> list[dict[str, Any]]:
    """The recorded runs, this one included (once)."""
    rows = json.loads(HISTORY.read_text()) if HISTORY.exists() else []
    this = history_entry(R)
    if not any(h["when"] == this["when"] for h in rows):
        rows.append(this)
    return rows


def write_report(R: dict[str, Any], path: Path) -> None:
    floor = R["floor"]["time"]["median"]

    def row(name: str, t: float | None, note: str, spread: str = "") -> str:
        if t is None:
            return f"| {name} | – | – | {note} |"
        return f"| {name} | {t * 1e3:.2f}{spread} | {t / floor:.1f}× | {note} |"

    def sp(t: dict[str, Any]) -> str:
        return f" ({t['min'] * 1e3:.2f}..{t['max'] * 1e3:.2f})"

    def agree(a: dict[str, Any]) -> str:
        if a["bitwise"]:
            return "bit-identical to the loop engine"
        return f"max abs diff from the generated trajectory: x {a['max_abs_dx']:.1e}, u {a['max_abs_du']:.1e}" + (
            "" if a["same_mode_guard_switch"] else "; mode/guard/switch differ"
        )

    L = [
        "# Benchmarks",
        "",
        "Written by `python benchmarks/run.py` (do not edit by hand); raw numbers in `benchmarks/results.json`.",
        f"Machine: {R['machine']}. {R['when']}."
        + (
            f" The hypervisor took {R['steal']:.0%} of the busy CPU time during the run (steal, /proc/stat): "
            "the shared machine's speed is not constant, compare rows of one run."
            if R.get("steal") is not None
            else ""
        ),
        "",
        (
            f"OPENBLAS_NUM_THREADS={R['blas_threads']} in this process and its workers, as the `smcgen` command sets "
            "it "
            "(the idle threads of NumPy's and SciPy's OpenBLAS pools otherwise spin beside the loops on the 2 cores)."
            if R.get("blas_threads")
            else "OpenBLAS with its default threads."
        ),
        "",
        "The paper scenario: plasma torch (34), law `adaptive`, scenario `nominal`: 20 s, dt = 1 ms, "
        "N = 20000 samples, every sample logged (x, u, s, sigma, vhat, mode, guard, switched).",
        "Times are medians of R runs in one process (min..max in brackets); the ratio is to the hand-written C. "
        "The rows from the hand C down to the loop variants are timed round-robin (one run of each per round), so a "
        "load on the shared machine falls on all of them alike.",
        "",
        "## One simulation",
        "",
        "| implementation | ms per run | vs hand C | notes |",
        "| --- | --- | --- | --- |",
    ]
    fl = R["floor"]
    L.append(
        row(
            "hand-written C (`benchmarks/paper_floor.c`, -O3)",
            floor,
            f"the floor; output arrays allocated per run; {agree(fl['agreement'])}; "
            f"{fl['time_reused_arrays']['median'] * 1e3:.2f} ms with reused arrays",
            sp(fl["time"]),
        )
    )
    fb = R["floor_all_branches"]
    L.append(
        row(
            "hand-written C, also computing sat and tanh each sample",
            fb["time"]["median"],
            "`-DFLOOR_ALL_BRANCHES`: the branches the generated step evaluates for the runtime switching kind",
            sp(fb["time"]),
        )
    )
    for eng in ("fused", "loop"):
        e = R["engines"][eng]
        L.append(
            row(
                f'smcgen `simulate(engine="{eng}")`',
                e["time"]["median"],
                (
                    f"whole call repeated (the run's plan and result arrays reused; "
                    f"{e['time_grid_cached']['median'] * 1e3:.2f} ms as the first call with these numbers); w(t) "
                    f"inside the C loop (`smcgen.engines.native`), no grid; the C loop alone "
                    f"{e['engine_only']['median'] * 1e3:.2f} ms; {agree(e['agreement'])}"
                    if eng == "fused"
                    else f"whole call, disturbance grid computed; {e['time_grid_cached']['median'] * 1e3:.2f} ms "
                    f"with the grid cached (a sweep over gains); engine alone {e['engine_only']['median'] * 1e3:.2f} "
                    f"ms; {agree(e['agreement'])}"
                ),
                sp(e["time"]),
            )
        )
    sl = R["step_loop"]
    L.append(
        row(
            "generated step in a plain C loop (`benchmarks/step_loop.c`)",
            sl["time"]["median"],
            f"the artifacts' C, same flags, precomputed w grid: what the generated arithmetic costs; "
            f"{agree(sl['agreement'])}",
            sp(sl["time"]),
        )
    )
    for name, v in R["fused_alternatives"].items():
        L.append(
            row(
                f"fused engine core, {name}",
                v["time"]["median"],
                f"{'bit-identical' if v['bitwise'] else 'DIFFERS'}; loading it took {v['first_load_s']:.2f} s "
                "(generate + compile, or 0 when found in the compile cache)",
                sp(v["time"]),
            )
        )
    for name, v in R["loop_variants"].items():
        L.append(
            row(
                f"loop engine core, {name}",
                v["time"]["median"],
                "bit-identical" if v["bitwise"] else "DIFFERS",
                sp(v["time"]),
            )
        )
    for eng, v in R["vm"].items():
        L.append(
            row(
                f'CasADi VM (no compiler), `engine="{eng}"`',
                v["time"]["median"],
                f"the fallback without a C compiler; {agree(v['agreement'])}",
                sp(v["time"]),
            )
        )
    nv = R["naive"]
    L.append(
        row(
            "naive Python loop, `step(x, xc, p, w, nz, dt)` per sample",
            nv["time"]["median"],
            agree(nv["agreement"]),
            sp(nv["time"]),
        )
    )
    npl = R["numpy"]
    L.append(
        row(
            "plain NumPy loop (`benchmarks/numpy_loop.py`)",
            npl["time"]["median"],
            agree(npl["agreement"]),
            sp(npl["time"]),
        )
    )
    osmc = R["opensmc"]
    if "error" in osmc:
        L.append(row("OpenSMC 2.0", None, osmc["error"]))
    else:
        L.append(
            row(
                f"OpenSMC {osmc['version']} `Simulator` (rk4, dt = 1 ms)",
                osmc["time"]["median"],
                f"its closest law (AdaptiveSMC's adaptation on s = F x1 + z, no NTSM integral, no barrier), "
                f"same plant; {osmc['samples']} samples; a different controller, so no trajectory check "
                f"(max |x1| after 5 s: {osmc['max_abs_x1_after_5s']:.1e})",
                sp(osmc["time"]),
            )
        )
    for ivp in R["ivp"]:
        name = f"scipy `solve_ivp` ({ivp['method']}, rtol 1e-6, atol 1e-9), law in the RHS"
        if ivp["finished"] and ivp["success"]:
            L.append(row(name, ivp["wall_s"], f"continuous time (no sampling), {ivp['rhs_evals']} RHS evaluations"))
        elif ivp["finished"]:
            L.append(
                f"| {name} | failed after {ivp['wall_s'] * 1e3:.0f} | – | gave up at t = {ivp['t_reached']:.3g} "
                f's of 20 s after {ivp["rhs_evals"]} RHS evaluations: "{ivp["status"]}" (the sign switching '
                "and the switch of (22) make the right-hand side discontinuous) |"
            )
        else:
            L.append(
                f"| {name} | > {ivp['limit_s'] * 1e3:.0f} (stopped) | > {ivp['limit_s'] / floor:.0f}× | did not "
                f"finish within the {ivp['limit_s']:.0f} s limit: reached t = {ivp['t_reached']:.3g} s of 20 s "
                f"after {ivp['rhs_evals']} RHS evaluations (the sign switching makes the step size collapse) |"
            )
    g = R["grid"]
    L += [
        "",
        f"Disturbance grid (w at t_k, t_k + dt/2, t_k + dt, 40001 times): compiled grid function "
        f"{ms(g['compiled_grid'])} ms; the generated `w` through `Function.map` from Python "
        f"{ms(g['function_map_from_python'])} ms.",
        "",
        "## Targets",
        "",
        "| target | measured | met |",
        "| --- | --- | --- |",
    ]
    for t in R["targets"]:
        L.append(f"| {t['target']} | {t['measured']} | {'yes' if t['met'] else 'no'} |")
    rg = R["regenerate"]
    L += [
        "",
        "## Regeneration (derive + verify + generate + compile), paper plant",
        "",
        f"- cold (empty compile cache, new folder, in-process after imports, SymPy's cache and verify's lambdified "
        f"functions cleared): {ms(rg['cold'])} ms over "
        f"{rg['cold']['reps']} runs; stages of the last: derive + verify + generate "
        f"{rg['cold']['stages'][-1]['derive_verify_generate'] * 1e3:.0f} ms, compile + load "
        f"{rg['cold']['stages'][-1]['compile_load'] * 1e3:.0f} ms",
        f"- a number edited (mu 150 -> 140 in the spec file), generated and loaded again in the same process (the "
        f"same C, found in the compile cache): {ms(rg['edited'])} ms over {rg['edited']['reps']} runs",
        f"- nothing changed (`ensure_artifacts`: stale check + load): {ms(rg['cached'])} ms over "
        f"{rg['cached']['reps']} runs",
        "",
        "## How regeneration grows (`benchmarks/chain_plants.py`: m damped chains with nonlinear tops)",
        "",
        "| n | m | parse | derive | verify | generate | compile + load | total | C bytes | fused ns/sample |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in R["growth"]:
        L.append(
            f"| {r['n']} | {r['m']} | {r['parse']:.2f} | {r['derive']:.2f} | {r['verify']:.2f} | "
            f"{r['generate']:.2f} | {r['compile_load']:.2f} | {r['total']:.2f} | {r['c_bytes']} | "
            f"{r['fused_ns_per_step']:.0f} |"
        )
    L.append("")
    L.append(
        f"Seconds, medians of {R['growth'][0].get('rounds', 1)} cold runs each (empty compile cache, SymPy's "
        "cache cleared; the sizes run round-robin, so a slow spell of the machine falls on all of them; the "
        "target ratio round by round in the targets table). (n, m) = (3, 3) has no x1 (n - m = 0) and is "
        "not a plant of form (1)-(2). "
        + (
            "Checks that failed (emitted with force): "
            + "; ".join(
                f"n={r['n']} m={r['m']}: {', '.join(r['failed_checks'])}" for r in R["growth"] if r["failed_checks"]
            )
            if any(r["failed_checks"] for r in R["growth"])
            else "Every design check passed."
        )
    )
    sw = R["sweep"]
    L += [
        "",
        "## Sweep",
        "",
        f"{sw['runs']} simulations of the paper scenario (fused engine, default executor: {sw['workers']} "
        f"processes), {sw['varied']}: {sw['wall_s']:.1f} s ({sw['runs'] / sw['wall_s']:.0f} runs/s), "
        f"{sw['ok']} ok."
        + (
            f" On a Dask LocalCluster ({sw['workers']} worker processes, 1 thread each, as Dask configures it: "
            f"`MALLOC_TRIM_THRESHOLD_` {', '.join(sw['dask'].get('workers_trim_threshold', ['?']))} in the workers, "
            f"which a sweep's batch undoes while it runs): {sw['dask']['wall_s']:.1f} s "
            f"({sw['dask']['runs_per_s']:.0f} runs/s, {sw['dask']['runs_per_s'] / (sw['runs'] / sw['wall_s']):.0%} of "
            f"the local pool's){_dask_usage(sw['dask'])}"
            + (
                f"; with the variable unset (before the first cluster of the process, and out of its environment): "
                f"{sw['dask_no_trim']['wall_s']:.1f} s ({sw['dask_no_trim']['runs_per_s']:.0f} runs/s)"
                f"{_dask_usage(sw['dask_no_trim'])}."
                if "dask_no_trim" in sw
                else "."
            )
            if "dask" in sw
            else ""
        ),
        "",
    ]
    tu = R.get("tune")
    if tu is not None:
        L += [
            "## Tune",
            "",
            f"`smcgen tune derivation/plasma_torch.toml --vary mu=100:200 --vary Gamma --samples 8 --x0-spread 0.1 "
            f"--method derivative-free` (CMA-ES): {tu['evaluations']} evaluations, {tu['simulations']} simulations. "
            f"Inside the search ({tu['batches']} batches, each CMA-ES generation one sweep call on the tune's pool): "
            f"{tu['search_runs']} runs in {tu['search_s']:.2f} s, {tu['runs_per_s']:.0f} runs/s, "
            f"{tu['runs_per_s'] / (sw['runs'] / sw['wall_s']):.0%} of the sweep's rate above; the whole command "
            f"{tu['command_wall_s']:.1f} s (the baselines, the accepted candidate's design checks with its numbers, "
            "the held-out draws and the report included).",
            "",
        ]
    noop = R.get("noop_generate")
    if noop is not None:
        L += [
            "## Regeneration when nothing changed, as a process",
            "",
            f"`python -m smcgen generate derivation/plasma_torch.toml -o DIR` with DIR current: {noop['median']:.3f} s "
            f"({noop['min']:.3f}..{noop['max']:.3f}) over {noop['reps']} runs, imports included.",
            "",
        ]
    st = R.get("startup")
    if st is not None:
        bare = st["bare"]["median"]
        L += [
            "## Start-up, as processes",
            "",
            "| command | median | min | beyond `python -c pass` |",
            "| --- | --- | --- | --- |",
        ]
        for key, label in (("bare", "`python -c pass`"), ("import", '`python -c "import smcgen"`'),
                           ("help", "`python -m smcgen --help`")):  # fmt: skip
            s = st[key]
            L.append(f"| {label} | {s['median'] * 1e3:.0f} ms | {s['min'] * 1e3:.0f} ms | "
                     f"{(s['median'] - bare) * 1e3:+.0f} ms |")  # fmt: skip
        heavy = ", ".join(st["help_imports"]) or "none of SymPy, python-control, CasADi, SciPy, NumPy"
        L += ["", f"{st['bare']['reps']} runs of each, interleaved. `--help` imports: {heavy}.", ""]
    suite = HERE / "suite.json"
    if suite.exists():
        S = json.loads(suite.read_text())
        L += ["## The test suite", "", S["how"], ""]
        for label in ("before", "after"):
            part = S[label]
            L += [f"**{label}**: {part['wall']}; the ten slowest:", "", "| s | test |", "| --- | --- |"]
            L += [f"| {s} | `{name}` |" for s, name in part["slowest"]]
            L.append("")
        if S.get("where"):
            for paragraph in S["where"]:
                L += [paragraph, ""]
    L += notes(R)
    path.write_text("\n".join(L) + "\n")


def targets(R: dict[str, Any]) -> list[dict[str, Any]]:
    floor = R["floor"]["time"]["median"]
    fz, lp = R["engines"]["fused"]["time"]["median"], R["engines"]["loop"]["time"]["median"]
    npy = R["numpy"]["time"]["median"]
    osmc = R["opensmc"].get("time", {}).get("median")
    out = [
        {"target": "fused whole call ≤ 1.2× hand C (aim 1.05×)", "measured": f"{fz / floor:.2f}×",
         "met": fz <= 1.2 * floor},
        {"target": "loop whole call ≤ 5× hand C (aim 4×)", "measured": f"{lp / floor:.1f}×", "met": lp <= 5 * floor},
    ]  # fmt: skip
    out += [
        {
            "target": "fused ≥ 100× faster than the plain NumPy loop",
            "measured": f"{npy / fz:.0f}×",
            "met": npy / fz >= 100,
        },
        {
            "target": "loop ≥ 20× faster than the plain NumPy loop",
            "measured": f"{npy / lp:.0f}×",
            "met": npy / lp >= 20,
        },
    ]
    if osmc is not None:
        out += [
            {"target": "fused ≥ 100× faster than OpenSMC", "measured": f"{osmc / fz:.0f}×", "met": osmc / fz >= 100},
            {"target": "loop ≥ 20× faster than OpenSMC", "measured": f"{osmc / lp:.0f}×", "met": osmc / lp >= 20},
        ]
    rg = R["regenerate"]
    out += [
        {
            "target": "regenerate the paper plant cold ≤ 3 s",
            "measured": f"{rg['cold']['median']:.2f} s",
            "met": rg["cold"]["median"] <= 3,
        },
        {
            "target": "regenerate when nothing changed ≤ 0.3 s",
            "measured": f"{rg['cached']['median'] * 1e3:.1f} ms",
            "met": rg["cached"]["median"] <= 0.3,
        },
    ]
    sw = R["sweep"]
    limit = sw["workers"] / fz  # runs per second that the cores allow at the fused whole-call time
    for label, key in (
        ("local processes", "local"),
        ("Dask LocalCluster", "dask"),
        ("Dask LocalCluster, MALLOC_TRIM_THRESHOLD_ unset", "dask_no_trim"),
    ):
        rate = sw.get(key, {}).get("runs_per_s")
        if rate is None:
            continue
        # the limit at the whole call timed next to this sweep (the machine's speed drifts within a run);
        # the one of the engines table beside it
        near, own = sw[key].get("whole_call_s"), sw[key].get("own_runs_whole_call_s")
        if near and own:
            # parallel efficiency: the rate against the cores' worth of the sweep's own runs, each a whole call
            # (their disturbances differ from the paper run's, and so does the cost of their arithmetic);
            # beside it the paper run's whole call, timed at the same moment, and the engines table's
            lim = sw["workers"] / own
            measured = (
                f"{rate:.0f} runs/s = {rate / lim:.0%} of {lim:.0f} (the sweep's runs, each a whole call of "
                f"{own * 1e3:.2f} ms beside the sweep); {rate * near / sw['workers']:.0%} of the paper run's "
                f"{near * 1e3:.2f} ms then, {rate / limit:.0%} of the engines table's {fz * 1e3:.2f} ms"
            )
        else:
            lim, measured = limit, f"{rate:.0f} runs/s = {rate / limit:.0%} of {limit:.0f}"
        out.append(
            {
                "target": f"sweep runs/s ≥ 90 % of cores ÷ fused whole call ({label}, {sw['workers']} cores)",
                "measured": measured,
                "met": rate >= 0.9 * lim,
            }
        )
    local = sw.get("local", {}).get("runs_per_s")
    for label, key in (("as Dask configures it", "dask"), ("MALLOC_TRIM_THRESHOLD_ unset", "dask_no_trim")):
        rate = sw.get(key, {}).get("runs_per_s")
        if rate is None or not local:
            continue
        out.append(
            {
                "target": f"Dask LocalCluster sweep ≥ 85 % of the local pool's runs/s ({label})",
                "measured": f"{rate:.0f} runs/s = {rate / local:.0%} of {local:.0f}{_dask_usage(sw[key])}",
                "met": rate >= 0.85 * local,
            }
        )
    g = {(r["n"], r["m"]): r["total"] for r in R["growth"]}
    if (3, 1) in g and (15, 3) in g:
        ratio = g[(15, 3)] / g[(3, 1)]
        every = {(r["n"], r["m"]): r.get("total_all", [r["total"]]) for r in R["growth"]}
        per_round = [a / b for a, b in zip(every[(15, 3)], every[(3, 1)], strict=False)]
        spread = f"; round by round {min(per_round):.1f}..{max(per_round):.1f}×" if len(per_round) > 1 else ""
        out.append(
            {
                "target": "regeneration n = 15, m = 3 within 5× of n = 3, m = 1 (aim 3×)",
                "measured": f"{ratio:.1f}× ({g[(15, 3)]:.2f} s / {g[(3, 1)]:.2f} s, medians{spread})",
                "met": ratio <= 5,
            }
        )
    noop = R.get("noop_generate")
    if noop is not None:
        out.append(
            {
                "target": "`smcgen generate` with nothing changed < 0.5 s as a process",
                "measured": f"{noop['median']:.2f} s",
                "met": noop["median"] < 0.5,
            }
        )
    tu, sw = R.get("tune"), R.get("sweep")
    if tu is not None and sw is not None and tu.get("runs_per_s"):
        share = tu["runs_per_s"] / (sw["runs"] / sw["wall_s"])
        out.append(
            {
                "target": "a derivative-free tune simulates at sweep speed (≥ 90 % of the local sweep's runs/s)",
                "measured": f"{tu['runs_per_s']:.0f} runs/s in the search = {share:.0%} of "
                f"{sw['runs'] / sw['wall_s']:.0f}",
                "met": share >= 0.9,
            }
        )
    st = R.get("startup")
    if st is not None:
        out.append(
            {
                "target": "`smcgen --help` as a process within 150 ms of the bare interpreter, no SymPy or "
                "python-control at start-up",
                "measured": f"{(st['help']['median'] - st['bare']['median']) * 1e3:+.0f} ms; imports "
                f"{', '.join(st['help_imports']) or 'none of them'}",
                "met": st["help"]["median"] - st["bare"]["median"] <= 0.15
                and not {"sympy", "control"} & set(st["help_imports"]),
            }
        )
    return out


def _dask_usage(d: dict[str, Any]) -> str:
    """The workers' CPU and page faults per run of a Dask sweep, where measured."""
    if "workers_cpu_ms_per_run" not in d:
        return ""
    cpu, faults = d["workers_cpu_ms_per_run"], d["workers_faults_per_run"]
    return f", the workers' CPU {cpu:.2f} ms and {faults:.0f} page faults a run"


def _commit() -> str | None:
    """The checkout's commit (``+`` when its tracked files differ from it), or None outside git."""
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, check=False)
        dirty = subprocess.run(["git", "status", "--porcelain", "-uno"], cwd=ROOT, capture_output=True, check=False)
    except OSError:
        return None
    if head.returncode != 0:
        return None
    return head.stdout.decode().strip() + ("+" if dirty.stdout.strip() else "")


def _cpu_ticks() -> list[int] | None:
    """The machine's CPU time counters (/proc/stat: user, nice, system, idle, iowait, irq, softirq, steal)."""
    try:
        with open("/proc/stat") as f:
            return [int(v) for v in f.readline().split()[1:9]]
    except (OSError, ValueError):
        return None


def _steal_share(a: list[int] | None, b: list[int] | None) -> float | None:
    """The share of the busy CPU time the hypervisor took (steal) between two readings of /proc/stat."""
    if a is None or b is None:
        return None
    d = [y - x for x, y in zip(a, b, strict=True)]
    busy = sum(d) - d[3] - d[4]  # all but idle and iowait
    return d[7] / busy if busy > 0 else None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repetitions, a 1000-run sweep, n <= 10")
    ap.add_argument("--ivp-limit", type=float, default=30.0, help="seconds for solve_ivp (default 30)")
    ap.add_argument("--out", default=str(ROOT / "docs" / "benchmarks.md"))
    ap.add_argument("--report-only", action="store_true", help="rewrite the table from benchmarks/results.json")
    a = ap.parse_args()
    if a.report_only:
        write_report(json.loads((HERE / "results.json").read_text()), Path(a.out))
        return
    q = a.quick
    reps, reps_slow = (5, 1) if q else (31, 3)
    tmp = Path(tempfile.mkdtemp(prefix="smcgen-bench-"))
    os.environ.setdefault("SMCGEN_CACHE", str(tmp / "cache"))
    R: dict[str, Any] = {
        "blas_threads": os.environ.get("OPENBLAS_NUM_THREADS"),
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"Python {platform.python_version()}, casadi {ca.__version__}, numpy "
        f"{np.__version__}",
        "when": time.strftime("%Y-%m-%d %H:%M"),
        "commit": _commit(),
    }
    cpu0 = _cpu_ticks()
    print("regeneration ...", file=sys.stderr)
    R["regenerate"] = bench_regenerate(5 if not q else 1, 21)  # 5: the first run of a process pays its lazy imports
    art = ensure_artifacts(SPEC, tmp / "art", quiet=True)
    fused.fused_horizon(art, "adaptive")  # compile the helpers before timing
    fused.disturbance_grid(art)
    ref = reference(art)
    print("floor, engines ...", file=sys.stderr)
    global _DEFERRED  # noqa: PLW0603
    _DEFERRED = []  # the rows compared with each other are timed round-robin
    R["floor"] = bench_floor(art, ref, reps, tmp)
    R["floor_all_branches"] = bench_floor(art, ref, reps, tmp, ("-DFLOOR_ALL_BRANCHES",))
    R["engines"] = {e: bench_engine(art, e, reps, ref) for e in ("fused", "loop")}
    R["grid"] = bench_grid(art, reps)
    R["step_loop"] = bench_step_loop(art, reps, ref, tmp)
    R["fused_alternatives"] = bench_fused_alternatives(art, reps, ref)
    R["loop_variants"] = bench_loop_variants(art, max(3, reps // 4), ref)
    run_interleaved()
    print("VM, naive, NumPy, OpenSMC ...", file=sys.stderr)
    R["vm"] = bench_vm(art, reps_slow, ref)
    R["naive"] = bench_naive(art, reps_slow, ref)
    R["numpy"] = bench_numpy(art, reps_slow, ref)
    R["opensmc"] = bench_opensmc(art, reps_slow)
    print("solve_ivp ...", file=sys.stderr)
    R["ivp"] = [bench_ivp(art, a.ivp_limit, m) for m in ("RK45", "LSODA")]
    print("sweep ...", file=sys.stderr)
    R["run_costs"] = bench_run_costs(art, 50 if q else 300)
    R["sweep"] = bench_sweep(art, 1000 if q else 10000)
    print("tune ...", file=sys.stderr)
    R["tune"] = bench_tune(60 if q else 200)
    print("growth ...", file=sys.stderr)
    sizes = [(n, m) for n in (3, 6, 10) + (() if q else (15,)) for m in (1, 2, 3) if m < n]
    R["growth"] = bench_growth(sizes)
    print("no-op generate ...", file=sys.stderr)
    R["noop_generate"] = bench_noop_generate(5 if q else 11)
    print("start-up ...", file=sys.stderr)
    R["startup"] = bench_startup(5 if q else 21)
    R["steal"] = _steal_share(cpu0, _cpu_ticks())
    R["targets"] = targets(R)
    for part in (
        "floor",
        "floor_all_branches",
        "engines",
        "vm",
        "naive",
        "numpy",
        "opensmc",
        "fused_alternatives",
        "loop_variants",
        "grid",
        "step_loop",
        "run_costs",
    ):
        _drop_last(R[part])
    (HERE / "results.json").write_text(json.dumps(R, indent=1, default=str) + "\n")
    if not q:  # a --quick run (fewer repetitions, a 1000-run sweep) is not comparable with the others
        HISTORY.write_text(json.dumps(history_rows(R), indent=1) + "\n")  # this run appended
    write_report(R, Path(a.out))
    print(Path(a.out).read_text())
    shutil.rmtree(tmp, ignore_errors=True)


def _drop_last(d: Any) -> None:
    if isinstance(d, dict):
        d.pop("last", None)
        for v in d.values():
            _drop_last(v)


def notes(R: dict[str, Any]) -> list[str]:
    """The prose under the tables, with the numbers of this run."""
    floor = R["floor"]["time"]["median"]
    fz, lp = R["engines"]["fused"], R["engines"]["loop"]
    core = fz["engine_only"]["median"]
    step_c = R["step_loop"]["time"]["median"]
    per_sample = (lp["engine_only"]["median"] - step_c) / 20000
    missed = [t for t in R["targets"] if not t["met"]]
    out = [
        "## Notes",
        "",
        "- **What is timed.** For the smcgen engines, the whole `simulate()` call: the gate, the run's plan "
        "(structure, disturbance grid or native loop, noise), the horizon and the result arrays; repeated with the "
        "same numbers, the gate's memo and the plan are reused (the fused row; its first call with new numbers is "
        "in its notes), and the loop row computes its disturbance grid every call. The hand C is called through "
        "ctypes with freshly "
        "allocated output arrays; it evaluates w(t) = 0.2 sin(1.5 pi t) inline (twice per sample: w(t_k + dt) "
        "is kept for the next sample).",
        f"- **Fused vs the floor.** {fz['time']['median'] * 1e3:.2f} ms against {floor * 1e3:.2f} ms. The fused "
        f"engine is one C call (`smcgen.engines.native`): the horizon alone takes {core * 1e3:.2f} ms, and "
        f"{(fz['time']['median'] - core) * 1e3:.2f} ms are `simulate()` around it (the gate's memoised numbers, the "
        "run's plan, the result object; run after the 1.6 MB the loop wrote, this Python runs from cold caches). "
        "The C loop calls one generated function per sample (w at the stage times and the step, composed "
        "symbolically) compiled for the run's codes (switching function, guard: the untaken branches folded away), "
        "so what is left against the hand C is the generated arithmetic itself: the artifacts' generic step in a "
        f"plain C loop over a precomputed w grid takes {step_c * 1e3:.2f} ms, about the floor with its 40000 sines, "
        "i.e. the step's formulas cost about what two sines a sample cost (every number a runtime parameter, the "
        "(21) control in the expanded form the derivation gives, each parameter read through CasADi's argument "
        "pointers). Computing sat and tanh next to sgn costs the hand C "
        f"{(R['floor_all_branches']['time']['median'] - floor) * 1e3:+.2f} ms (what the coded step no longer does). "
        "What 1.2× would take: numbers folded into the step at generation (a controller compiled per gain set: the "
        "opposite of one gate for every number), or hand-shaped C for the law's formulas.",
        f"- **Loop engine.** A ring of {RING} `Function.buffer()`s of the compiled step, each bound to its row of "
        "one block (`smcgen.engines.simulator.Ring`): the inputs of a block are written in one NumPy copy, "
        "the block runs "
        "as `deque(map(evaluate, buffers), 0)` with no Python-level call per sample (`tests/test_loop_calls.py` "
        f"counts them), and its records leave in one copy: {per_sample * 1e9:.0f} ns per sample on top of the "
        "step's arithmetic. The alternatives in the table are the engine's earlier forms: binding each argument to "
        "its row with `set_arg` (seven bindings per sample); NumPy row copies (six per sample); precomputed row "
        "views of two buffers taking turns.",
        "- **The mapaccum chunks** (rows 'fused engine core, chunks ...': the fused engine before "
        "`smcgen.engines.native`, "
        "and still its path on CasADi's VM) hold chunks of 1000, 100 and 10 samples and run the horizon as its "
        "decimal digits; each level of `mapaccum`'s tower copies its outputs and p is `repmat`ed, and the "
        "disturbance grid is a separate pass, which is what the native loop saves.",
        f"- **Bit-identity.** The fused, loop, rebinding and view variants give the same bits (same generated C, "
        f"same flags, `static_aux` only changes inlining). The hand C and the NumPy loop agree with the generated "
        f"code to rounding (x to {R['floor']['agreement']['max_abs_dx']:.0e}).",
    ]
    rc = R.get("run_costs")
    sw = R["sweep"]
    if rc is not None:
        per_core = sw["workers"] / sw["local"]["runs_per_s"]
        out.append(
            f"- **Where a sweep run's time goes** (one process, medians): the whole call with the gate's numbers "
            f"cached {ms1(rc['whole_call'])}, the gate with a new override (the spec's rules, the blocks, P of (3) "
            f"and the checks memoised, p packed) {ms1(rc['resolve_new_override'])}, the summary "
            f"{ms1(rc['summary'])} repeated on one result"
            + (
                f" and {ms1(rc['summary_fresh'])} on a result just computed (as in a sweep: its 2 MB of arrays "
                "are read from memory, not the cache)"
                if "summary_fresh" in rc
                else ""
            )
            + f"; a run with a new override and its summary "
            f"{ms1(rc['run_with_new_override_and_summary'])}. "
            f"In the sweep a run took {per_core * 1e3:.2f} ms of a core"
            + (
                f" ({sw['local']['workers_cpu_s'] / sw['runs'] * 1e3:.2f} ms of the workers' CPU per run, their start "
                f"included, and {sw['local']['parent_cpu_s'] / sw['runs'] * 1e3:.3f} ms of the parent's)"
                if "workers_cpu_s" in sw["local"]
                else ""
            )
            + ": what is not the whole call is the gate and the summary above, the pool's pickling of runs and "
            "rows, and the workers' start (importing NumPy and CasADi, loading the artifacts). "
            "On Dask the workers run the same code; the distance is Dask's own (scheduler, nannies, client and "
            "the workers' event loops on the same two cores), with the workers' CPU and page faults per run above "
            "beside the local pool's."
        )
    g = {(r["n"], r["m"]): r for r in R["growth"]}
    if (3, 1) in g and (15, 3) in g:
        a, b = g[(3, 1)], g[(15, 3)]
        out.append(
            f"- **Regeneration growth.** n = 15, m = 3 against n = 3, m = 1 (medians): derive {b['derive']:.2f} s "
            f"against {a['derive']:.2f}, verify {b['verify']:.2f} against {a['verify']:.2f}, compile and load "
            f"{b['compile_load']:.2f} against {a['compile_load']:.2f} (the C grows from {a['c_bytes']} to "
            f"{b['c_bytes']} bytes). Verification is the symbolic checks plus the code checks' `lambdify` of every "
            "law (SymPy's CSE and printing of the laws' expressions: the largest single part at n = 15). Cut in "
            "this round: SymPy's `Max`/`Min` evaluation in the sat branch (it factors the difference of every "
            "argument pair: 0.8 s of the n = 15 derivation), `lambdify`'s renaming as a tree walk and its search "
            "for implemented functions (about a third of the code checks' `lambdify`); every check still runs, "
            "exact where the numbers are rational, with the same results."
        )
    out.append(
        "- **One machine, one run.** The machine is a shared VM: the same hand-written C took 1.44 ms in one "
        "session and 1.91 ms in another; compare rows of one run (the interleaved rows share the load), not runs. "
        "The runs of this benchmark so far (`benchmarks/history.json`, one line per run of `benchmarks/run.py`):"
    )
    out += ["", "| run | code | steal | hand C ms | fused × | loop × | sweep (own runs) | regeneration 15/3 ÷ 3/1 |"]
    out.append("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for h in history_rows(R):
        steal = "–" if h.get("steal") is None else f"{h['steal']:.0%}"
        sweep = "–" if h.get("sweep_efficiency") is None else f"{h['sweep_efficiency']:.0%}"
        regen = "–" if h.get("regen_ratio") is None else f"{h['regen_ratio']:.1f}×"
        out.append(
            f"| {h['when']} | {h.get('commit') or '–'} | {steal} | {h['floor_ms']:.2f} | {h['fused_ratio']:.2f} | "
            f"{h['loop_ratio']:.1f} | "
            f"{sweep} | {regen} |"
        )
    out.append("")
    if missed:
        out.append(
            "- **Missed targets.** "
            + "; ".join(f"{t['target']}: {t['measured']}" for t in missed)
            + ". The fused engine's distance to the floor is the sum above; the ratios to OpenSMC and NumPy "
            "follow from it."
        )
    out.append("")
    return out


if __name__ == "__main__":
    main()
