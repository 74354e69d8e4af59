"""The step function of a run's structure, built on demand from the manifest's serialized functions.

A run's *structure* is what is compiled into its step (:class:`Structure`): the law's generated
functions, actuator limits with or without anti-windup (CONTRACT.md 5.3) and the number K of plant
sub-steps per controller sample (5.5).  The artifacts hold the step of section 3
(``<name>_step_<law>``: K = 1, no limits), which is what runs without the new keys; every other
structure gets its own step, composed here from the artifacts' serialized controller and the
plant ``<name>_rhs``::

    <name>_step_<law>[_lim[_freeze]][_K<K>](x[n], xc, p, w[(2K+1) m], nz[n], dt[, lim[2m]])
        -> (x_next, xc_next, log)

The controller runs at y = x + n (with limits: :func:`controller_function`, its ubar applied), u
is held, and the plant takes K classic RK4 steps of h = dt / K; ``w`` holds the disturbance at
the stage times of the sample, in time order: w((kK + j) h), w((kK + j + 1/2) h) for
j = 0..K-1, then w((kK + K) h) (m values each); for K = 1 the artifacts' layout.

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
import numpy as np

from .errors import SpecError
from .manifest import Manifest
from .runtime import Artifacts

__all__ = [
    "UNROLL",
    "Structure",
    "build_step",
    "controller_function",
    "initial_state",
    "limit_vector",
    "log_fields",
    "sources",
    "step_function",
    "structure_of",
]

#: sub-steps up to this many are unrolled into one SX expression
UNROLL = 16


@dataclass(frozen=True)
class Structure:
    """What is compiled into a run's step: the law's functions, actuator limits and the plant sub-steps."""

    function: str  # the law whose generated functions run (``barrier`` runs ``adaptive``'s)
    substeps: int = 1
    limits: bool = False  # CONTRACT.md 5.3: the plant receives the limited input ubar
    freeze: bool = False  # with limits: anti_windup = "freeze"
    track: bool = False  # CONTRACT.md 5.2: the law in the error e = y - x_r, input ref = [x_r, d/dt x2r]

    @property
    def base(self) -> bool:
        """The artifacts' own step serves it (CONTRACT.md section 3 as before)."""
        return self.substeps == 1 and not self.limits and not self.track

    @property
    def controller_suffix(self) -> str:
        return ("_track" if self.track else "") + (("_lim_freeze" if self.freeze else "_lim") if self.limits else "")

    @property
    def suffix(self) -> str:
        return self.controller_suffix + (f"_K{self.substeps}" if self.substeps != 1 else "")

    def disturbance_width(self, m: int) -> int:
        """Numbers of ``w`` per sample: the disturbance at the 2K + 1 stage times."""
        return (2 * self.substeps + 1) * m

    def extra_inputs(self, n: int, m: int) -> list[tuple[str, int, bool]]:
        """The inputs after ``dt`` of the controller and the step: ``(name, size, per sample)``."""
        return [("ref", n + m, True)] * self.track + [("lim", 2 * m, False)] * self.limits


def structure_of(
    art: Artifacts, law: str, substeps: int = 1, *, limits: bool = False, freeze: bool = False, track: bool = False
) -> Structure:
    """The structure of a run of ``law`` (its generated functions), K plant sub-steps, actuator limits, tracking."""
    fn = art.law_entry(law)["function"]
    if track and f"{art.name}_controller_{fn}_track" not in art.manifest["functions"]:
        raise SpecError(f"--law {law}: the artifacts have no tracking functions (no scenario with a reference)")
    return Structure(fn, int(substeps), bool(limits), bool(limits and freeze), bool(track))


def log_fields(m: int, st: Structure) -> list[str]:
    """The names of the step's log: section 3's, and with limits ``u`` applied and ``ucmd`` commanded after it."""
    from .laws import log_fields as base

    return base(m) + ([f"ucmd{i + 1}" for i in range(m)] if st.limits else [])


def initial_state(st: Structure, xc0: Any, m: int) -> np.ndarray:
    """The step's initial controller state: the law's, and with limits ubar_{-1} = 0 after it."""
    xc0 = np.asarray(xc0, float)
    return np.concatenate([xc0, np.zeros(m)]) if st.limits else xc0


def limit_vector(u_max: Any, du_max: Any, m: int) -> np.ndarray:
    """The ``lim`` input ``[u_max (m), du_max (m)]``; a key not given is +inf (that clip does nothing)."""
    inf = np.full(m, np.inf)
    return np.concatenate([inf if u_max is None else np.asarray(u_max, float), inf if du_max is None else
                           np.asarray(du_max, float)])  # fmt: skip


def controller_function(man: Manifest, st: Structure) -> ca.Function:
    """The controller of structure ``st``: the artifacts' own, or with actuator limits (CONTRACT.md 5.3)::

        <name>_controller_<law>_lim[_freeze](y[n], xc[nc + m], p, dt, lim[2m]) -> (ubar[m], xc_next, log)

    ``xc`` is the law's controller state followed by ubar_{k-1}; ``lim = [u_max, du_max]`` (+inf where
    a key is not given).  ubar = clip(clip(u, ubar_{k-1} - du_max, ubar_{k-1} + du_max), -u_max, u_max),
    elementwise, from the commanded u of the law; a non-finite u passes through unclipped (the run fails
    there).  With ``freeze``, where ubar != u (any input) the law's integrator states keep their value
    (:meth:`smcgen.laws.Law.integrators`).  ``log`` is section 3's with u the applied input, then ucmd.
    """
    name, n, m = man.name, man.n, man.m
    base = man.deserialize(_controller_name(man, st))
    if not st.limits:
        return base
    from .laws import REGISTRY

    nc, npar = base.size1_in(1), base.size1_in(2)
    y, xce, p, dt, lim = (ca.SX.sym("y", n), ca.SX.sym("xc", nc + m), ca.SX.sym("p", npar), ca.SX.sym("dt"),
                          ca.SX.sym("lim", 2 * m))  # fmt: skip
    ref = [ca.SX.sym("ref", n + m)] if st.track else []
    xc, prev = xce[:nc], xce[nc:]
    u, xc_next, log = base(y, xc, p, dt, *ref)
    ubar = []
    for i in range(m):
        v = ca.fmin(ca.fmax(u[i], prev[i] - lim[m + i]), prev[i] + lim[m + i])
        v = ca.fmin(ca.fmax(v, -lim[i]), lim[i])
        finite = ca.logic_and(u[i] == u[i], ca.fabs(u[i]) < ca.inf)
        ubar.append(ca.if_else(finite, v, u[i]))
    ub = ca.vertcat(*ubar)
    if st.freeze:
        limited = ubar[0] != u[0]
        for i in range(1, m):
            limited = ca.logic_or(limited, ubar[i] != u[i])
        held = set(REGISTRY[st.function].integrators(m))
        xc_next = ca.vertcat(*[ca.if_else(limited, xc[i], xc_next[i]) if i in held else xc_next[i] for i in range(nc)])
    return ca.Function(
        f"{name}_controller_{st.function}{st.controller_suffix}",
        [y, xce, p, dt, *ref, lim],
        [ub, ca.vertcat(xc_next, ub), ca.vertcat(ub, log[m:], u)],
        ["y", "xc", "p", "dt", *(["ref"] if st.track else []), "lim"],
        ["u", "xc_next", "log"],
    )


def _controller_name(man: Manifest, st: Structure) -> str:
    """The generated controller a structure builds on: the law's, or its tracking one (CONTRACT.md 5.2)."""
    return f"{man.name}_controller_{st.function}" + ("_track" if st.track else "")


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
    """The step of structure ``st`` from the manifest's serialized functions (see the module docs)::

        (x[n], xc, p, w[(2K+1) m], nz[n], dt, *extra) -> (x_next, xc_next, log)

    ``extra`` as :meth:`Structure.extra_inputs` (``lim`` with actuator limits).
    """
    name, n, m = man.name, man.n, man.m
    ctrl = controller_function(man, st)
    rhs = man.deserialize(f"{name}_rhs")
    npar, nc = ctrl.size1_in(2), ctrl.size1_in(1)
    K = st.substeps
    S: Any = ca.SX if K <= UNROLL else ca.MX
    x, xc, p = S.sym("x", n), S.sym("xc", nc), S.sym("p", npar)
    w, nz, dt = S.sym("w", st.disturbance_width(m)), S.sym("nz", n), S.sym("dt")
    extra = [S.sym(nm, size) for nm, size, _ in st.extra_inputs(n, m)]
    u, xc_next, log = ctrl(x + nz, xc, p, dt, *extra)
    h = dt / K
    if K <= UNROLL:
        xk = x
        for j in range(K):
            w0, wh, w1 = (w[(2 * j + c) * m : (2 * j + c + 1) * m] for c in range(3))
            xk = _rk4(rhs, xk, u, w0, wh, w1, p, h)
        x_next = xk
    else:
        Wm = ca.reshape(w, m, 2 * K + 1)  # column c: w at stage time c h / 2 of the sample
        sub = _rk4_substep(rhs, n, m, npar).mapaccum("rk4_substeps", K)
        X = sub(x, ca.repmat(u, 1, K), Wm[:, 0 : 2 * K : 2], Wm[:, 1 : 2 * K : 2], Wm[:, 2 : 2 * K + 1 : 2],
                ca.repmat(p, 1, K), ca.repmat(h, 1, K))  # fmt: skip
        x_next = X[:, K - 1]
    return ca.Function(
        f"{name}_step_{st.function}{st.suffix}",
        [x, xc, p, w, nz, dt, *extra],
        [x_next, xc_next, log],
        ["x", "xc", "p", "w", "nz", "dt", *(nm for nm, _, _ in st.extra_inputs(n, m))],
        ["x_next", "xc_next", "log"],
    )


def sources(man: Manifest, st: Structure) -> list[str]:
    """The serialized functions a structure's step is built from (part of its compile-cache key)."""
    return [man.function_text(_controller_name(man, st)), man.function_text(f"{man.name}_rhs")]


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
        from .cache import function_library

        fname = f"{man.name}_step_{st.function}{st.suffix}"
        lib = function_library(["step", str(UNROLL), repr(st), *sources(man, st)], fname, lambda: [build_step(man, st)])
        fn = ca.external(fname, str(lib))
    else:  # CasADi's VM: the same function, evaluated without compiling
        fn = build_step(man, st)
    with _LOCK:
        _CACHE[key] = fn
    return fn
