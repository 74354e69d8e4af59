"""The step function of a run's structure, built on demand from the manifest's serialized functions.

A run's *structure* is what is compiled into its step (:class:`Structure`): the law's generated
functions and the number K of plant sub-steps per controller sample (CONTRACT.md 5.5).  The
artifacts hold the step of K = 1 (``<name>_step_<law>``, CONTRACT.md section 3); every other
structure gets its own step, composed here from the artifacts' serialized controller and the
plant ``<name>_rhs``::

    <name>_step_<law>_K<K>(x[n], xc[nc], p, w[(2K+1) m], nz[n], dt) -> (x_next, xc_next, log)

The controller runs at y = x + n, u is held, and the plant takes K classic RK4 steps of
h = dt / K; ``w`` holds the disturbance at the stage times of the sample, in time order:
w((kK + j) h), w((kK + j + 1/2) h) for j = 0..K-1, then w((kK + K) h) (m values each).  For
K = 1 this is the artifacts' own step (and its ``w`` layout), which is what runs.

Up to :data:`UNROLL` sub-steps are unrolled into one SX function; beyond, the sub-step is one SX
function rolled K times by CasADi's ``mapaccum`` (an MX function), so that the C code stays small.
Either way the loop engine calls, and the fused engine maps, the same function, compiled once per
structure into the compile cache (``$SMCGEN_CACHE/fused/<key>``, keyed by the serialized functions
it is built from), so the two engines agree bit for bit.  CasADi and NumPy only.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Any

import casadi as ca

from .manifest import Manifest
from .runtime import Artifacts

__all__ = ["UNROLL", "Structure", "build_step", "step_function", "structure_of"]

#: sub-steps up to this many are unrolled into one SX expression
UNROLL = 16


@dataclass(frozen=True)
class Structure:
    """What is compiled into a run's step: the law's functions and the plant sub-steps."""

    function: str  # the law whose generated functions run (``barrier`` runs ``adaptive``'s)
    substeps: int = 1

    @property
    def base(self) -> bool:
        """The artifacts' own step serves it (CONTRACT.md section 3 as before)."""
        return self.substeps == 1

    @property
    def suffix(self) -> str:
        return f"_K{self.substeps}" if self.substeps != 1 else ""

    def disturbance_width(self, m: int) -> int:
        """Numbers of ``w`` per sample: the disturbance at the 2K + 1 stage times."""
        return (2 * self.substeps + 1) * m


def structure_of(art: Artifacts, law: str, substeps: int = 1) -> Structure:
    """The structure of a run of ``law`` (its generated functions) with K plant sub-steps."""
    return Structure(art.law_entry(law)["function"], int(substeps))


def _rk4_substep(rhs: ca.Function, n: int, m: int, npar: int) -> ca.Function:
    """One classic RK4 step of length h with u held: ``(x, u, w0, wh, w1, p, h) -> x_next``."""
    x, u, p, h = ca.SX.sym("x", n), ca.SX.sym("u", m), ca.SX.sym("p", npar), ca.SX.sym("h")
    w0, wh, w1 = ca.SX.sym("w0", m), ca.SX.sym("wh", m), ca.SX.sym("w1", m)
    x_next = _rk4(rhs, x, u, w0, wh, w1, p, h)
    return ca.Function("rk4_substep", [x, u, w0, wh, w1, p, h], [x_next])


def _rk4(rhs: ca.Function, x: Any, u: Any, w0: Any, wh: Any, w1: Any, p: Any, h: Any) -> Any:
    """The RK4 step of CONTRACT.md section 3, step 4, written as the artifacts' step writes it."""
    k1 = rhs(x, u, w0, p)
    k2 = rhs(x + h / 2 * k1, u, wh, p)
    k3 = rhs(x + h / 2 * k2, u, wh, p)
    k4 = rhs(x + h * k3, u, w1, p)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def build_step(man: Manifest, st: Structure) -> ca.Function:
    """The step of structure ``st`` from the manifest's serialized functions (see the module docs)."""
    name, n, m = man.name, man.n, man.m
    ctrl = man.deserialize(f"{name}_controller_{st.function}")
    rhs = man.deserialize(f"{name}_rhs")
    npar, nc = ctrl.size1_in(2), ctrl.size1_in(1)
    K = st.substeps
    x: Any
    xc: Any
    p: Any
    w: Any
    nz: Any
    dt: Any
    if K <= UNROLL:
        x, xc, p = ca.SX.sym("x", n), ca.SX.sym("xc", nc), ca.SX.sym("p", npar)
        w, nz, dt = ca.SX.sym("w", st.disturbance_width(m)), ca.SX.sym("nz", n), ca.SX.sym("dt")
        u, xc_next, log = ctrl(x + nz, xc, p, dt)
        h = dt / K
        xk = x
        for j in range(K):
            w0, wh, w1 = (w[(2 * j + c) * m : (2 * j + c + 1) * m] for c in range(3))
            xk = _rk4(rhs, xk, u, w0, wh, w1, p, h)
        x_next = xk
    else:
        x, xc, p = ca.MX.sym("x", n), ca.MX.sym("xc", nc), ca.MX.sym("p", npar)
        w, nz, dt = ca.MX.sym("w", st.disturbance_width(m)), ca.MX.sym("nz", n), ca.MX.sym("dt")
        u, xc_next, log = ctrl(x + nz, xc, p, dt)
        h = dt / K
        Wm = ca.reshape(w, m, 2 * K + 1)  # column c: w at stage time c h / 2 of the sample
        sub = _rk4_substep(rhs, n, m, npar).mapaccum("rk4_substeps", K)
        X = sub(x, ca.repmat(u, 1, K), Wm[:, 0 : 2 * K : 2], Wm[:, 1 : 2 * K : 2], Wm[:, 2 : 2 * K + 1 : 2],
                ca.repmat(p, 1, K), ca.repmat(h, 1, K))  # fmt: skip
        x_next = X[:, K - 1]
    return ca.Function(
        f"{name}_step_{st.function}{st.suffix}",
        [x, xc, p, w, nz, dt],
        [x_next, xc_next, log],
        ["x", "xc", "p", "w", "nz", "dt"],
        ["x_next", "xc_next", "log"],
    )


_CACHE: dict[tuple[Any, ...], ca.Function] = {}
_LOCK = threading.Lock()


def step_function(art: Artifacts, st: Structure) -> ca.Function:
    """The step of structure ``st``: the artifacts' own for K = 1, else built and compiled once (cached)."""
    if st.base:
        return art.function(art.manifest["laws"][st.function]["step"])
    key = (str(art.folder), art.manifest.digest, art.backend, st)
    with _LOCK:
        hit = _CACHE.get(key)
    if hit is not None:
        return hit
    man = art.manifest
    if art.backend == "compiled":
        from .fused import _library

        fname = f"{man.name}_step_{st.function}{st.suffix}"
        sources = [man.function_text(f"{man.name}_controller_{st.function}"), man.function_text(f"{man.name}_rhs")]
        lib = _library(["step", str(UNROLL), repr(st), *sources], fname, lambda: [build_step(man, st)])
        fn = ca.external(fname, str(lib))
    else:  # CasADi's VM: the same function, evaluated without compiling
        fn = build_step(man, st)
    with _LOCK:
        _CACHE[key] = fn
    return fn
