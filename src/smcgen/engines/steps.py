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

from ..artifacts.manifest import Manifest
from ..core.errors import SpecError
from ..runtime.loader import Artifacts

__all__ = [
    "UNROLL",
    "Structure",
    "build_step",
    "controller_function",
    "initial_state",
    "limit_vector",
    "log_fields",
    "rk4",
    "rk4_actuated",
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
    # CONTRACT.md 5.8: the plant's rhs at its own parameter vector (input ``pt``), a delay line of D samples of
    # the applied input, a first-order actuator (input ``tau``, state a integrated with x)
    true_plant: bool = False
    delay: int = 0
    actuator: bool = False

    @property
    def base(self) -> bool:
        """The artifacts' own step serves it (CONTRACT.md section 3 as before)."""
        return self.substeps == 1 and not self.limits and not self.track and not self.mismatch

    @property
    def mismatch(self) -> bool:
        """The plant is not the model (CONTRACT.md 5.8): true parameters, a delay or an actuator."""
        return self.true_plant or self.delay > 0 or self.actuator

    @property
    def controller_suffix(self) -> str:
        return ("_track" if self.track else "") + (("_lim_freeze" if self.freeze else "_lim") if self.limits else "")

    @property
    def plant_suffix(self) -> str:
        """The step name's part for CONTRACT.md 5.8 (empty without it)."""
        return ("_true" if self.true_plant else "") + (f"_D{self.delay}" if self.delay else "") + (
            "_act" if self.actuator else "")  # fmt: skip

    @property
    def suffix(self) -> str:
        return self.controller_suffix + self.plant_suffix + (f"_K{self.substeps}" if self.substeps != 1 else "")

    def step_name(self, prefix: str) -> str:
        """This structure's step, ``<prefix>_step_<law><suffix>``: the artifacts' own where :attr:`base`, else the
        composed one (the one place the name is spelled for the engines)."""
        return f"{prefix}_step_{self.function}{self.suffix}"

    def controller_name(self, prefix: str) -> str:
        """This structure's controller, ``<prefix>_controller_<law><controller suffix>``."""
        return f"{prefix}_controller_{self.function}{self.controller_suffix}"

    def generated_controller(self, prefix: str) -> str:
        """The generated controller the structure builds on: the law's, or its tracking one (CONTRACT.md 5.2)."""
        return f"{prefix}_controller_{self.function}" + ("_track" if self.track else "")

    def plant_state(self, m: int) -> int:
        """Numbers of the step's controller state after the controller's own: the delay line and the actuator."""
        return self.delay * m + (m if self.actuator else 0)

    def disturbance_width(self, m: int) -> int:
        """Numbers of ``w`` per sample: the disturbance at the 2K + 1 stage times."""
        return (2 * self.substeps + 1) * m

    def extra_inputs(self, n: int, m: int, npar: int = 0) -> list[tuple[str, int, bool]]:
        """The inputs after ``dt`` of the controller and the step: ``(name, size, per sample)``.

        With a true plant (CONTRACT.md 5.8) ``pt``, the plant's parameter vector (``npar`` numbers, the
        layout of ``p``), and with an actuator ``tau`` (m time constants) follow the controller's.
        """
        if self.true_plant and npar <= 0:
            raise ValueError("extra_inputs: a true plant's input pt needs the size of p (npar)")
        return ([("ref", n + m, True)] * self.track + [("lim", 2 * m, False)] * self.limits
                + [("pt", npar, False)] * self.true_plant + [("tau", m, False)] * self.actuator)  # fmt: skip


def structure_of(  # noqa: PLR0913  keyword-only, one per field of Structure
    art: Artifacts,
    law: str,
    substeps: int = 1,
    *,
    limits: bool = False,
    freeze: bool = False,
    track: bool = False,
    true_plant: bool = False,
    delay: int = 0,
    actuator: bool = False,
) -> Structure:
    """The structure of a run of ``law`` (its generated functions), K plant sub-steps, actuator limits, tracking,
    and the plant that is not the model (CONTRACT.md 5.8)."""
    st = Structure(
        art.law_entry(law)["function"], int(substeps), bool(limits), bool(limits and freeze), bool(track),
        bool(true_plant), int(delay), bool(actuator),
    )  # fmt: skip
    if track and st.generated_controller(art.name) not in art.manifest["functions"]:
        raise SpecError(f"--law {law}: the artifacts have no tracking functions (no scenario with a reference)")
    return st


def log_fields(m: int, st: Structure) -> list[str]:
    """The names of the step's log: section 3's, and with limits ``u`` applied and ``ucmd`` commanded after it."""
    from ..laws import log_fields as base

    return base(m) + ([f"ucmd{i + 1}" for i in range(m)] if st.limits else [])


def initial_state(st: Structure, xc0: Any, m: int) -> np.ndarray:
    """The step's initial controller state: the law's, with limits ubar_{-1} = 0 after it, then (CONTRACT.md 5.8)
    the delay line (zeros: the plant receives 0 before the first D samples) and the actuator state a_0 = 0."""
    xc0 = np.asarray(xc0, float)
    xc0 = np.concatenate([xc0, np.zeros(m)]) if st.limits else xc0
    return np.concatenate([xc0, np.zeros(st.plant_state(m))]) if st.mismatch else xc0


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
    base = man.deserialize(st.generated_controller(man.name))
    if not st.limits:
        return base
    from ..laws import REGISTRY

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
        st.controller_name(name),
        [y, xce, p, dt, *ref, lim],
        [ub, ca.vertcat(xc_next, ub), ca.vertcat(ub, log[m:], u)],
        ["y", "xc", "p", "dt", *(["ref"] if st.track else []), "lim"],
        ["u", "xc_next", "log"],
    )


def _rk4_substep(rhs: ca.Function, n: int, m: int, npar: int) -> ca.Function:
    """One classic RK4 step of length h with u held: ``(x, u, w0, wh, w1, p, h) -> x_next``."""
    x, u, p, h = ca.SX.sym("x", n), ca.SX.sym("u", m), ca.SX.sym("p", npar), ca.SX.sym("h")
    w0, wh, w1 = ca.SX.sym("w0", m), ca.SX.sym("wh", m), ca.SX.sym("w1", m)
    x_next = _rk4(rhs, x, u, w0, wh, w1, p, h)
    return ca.Function("rk4_substep", [x, u, w0, wh, w1, p, h], [x_next])


def _rk4(  # noqa: PLR0913  CONTRACT.md 3's symbols; export_targets, interop call it
    rhs: ca.Function, x: Any, u: Any, w0: Any, wh: Any, w1: Any, p: Any, h: Any
) -> Any:
    """The RK4 step of CONTRACT.md section 3, step 4, written as the artifacts' step writes it."""
    k1 = rhs(x, u, w0, p)
    k2 = rhs(x + h / 2 * k1, u, wh, p)
    k3 = rhs(x + h / 2 * k2, u, wh, p)
    k4 = rhs(x + h * k3, u, w1, p)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def build_step(man: Manifest, st: Structure) -> ca.Function:
    """The step of structure ``st`` from the manifest's serialized functions (see the module docs)::

        (x[n], xc, p, w[(2K+1) m], nz[n], dt, *extra) -> (x_next, xc_next, log)

    ``extra`` as :meth:`Structure.extra_inputs` (``lim`` with actuator limits, ``pt`` and ``tau`` for the
    plant that is not the model).  With CONTRACT.md 5.8 the controller state ``xc`` is the controller's,
    then the delay line ``[ubar_{k-1}, ..., ubar_{k-D}]`` (D m numbers, newest first), then the actuator
    state a (m numbers): the plant receives v_k = ubar_{k-D} (0 before the first D samples) through
    a' = (v_k - a) / tau, integrated with x in the same RK4 (the plant's rhs at ``pt`` in place of p).
    """
    name, n, m = man.name, man.n, man.m
    ctrl = controller_function(man, st)
    rhs = man.deserialize(f"{name}_rhs")
    npar, ncc = ctrl.size1_in(2), ctrl.size1_in(1)
    nc = ncc + st.plant_state(m)
    K = st.substeps
    S: Any = ca.SX if K <= UNROLL else ca.MX
    x, xc, p = S.sym("x", n), S.sym("xc", nc), S.sym("p", npar)
    w, nz, dt = S.sym("w", st.disturbance_width(m)), S.sym("nz", n), S.sym("dt")
    names = [nm for nm, _, _ in st.extra_inputs(n, m, npar)]
    extra = [S.sym(nm, size) for nm, size, _ in st.extra_inputs(n, m, npar)]
    by_name = dict(zip(names, extra, strict=True))
    ctrl_extra = [by_name[nm] for nm in ("ref", "lim") if nm in by_name]
    v: Any = None  # with CONTRACT.md 5.8: the input the plant (or its actuator) receives
    if not st.mismatch:
        u, xc_next, log = ctrl(x + nz, xc, p, dt, *ctrl_extra)
    else:
        u, xcc_next, log = ctrl(x + nz, xc[:ncc], p, dt, *ctrl_extra)
        tail = []
        v = u
        if st.delay:  # CONTRACT.md 5.8: the plant receives ubar_{k-D}; the line shifts by one sample
            line = xc[ncc : ncc + st.delay * m]
            v = line[(st.delay - 1) * m : st.delay * m]
            tail.append(ca.vertcat(u, line[: (st.delay - 1) * m]))
        xc_next = ca.vertcat(xcc_next, *tail)
    h = dt / K
    pp = by_name.get("pt", p)
    if st.actuator:  # the augmented state [x; a], a' = (v - a) / tau, v held over the sample
        tau = by_name["tau"]
        a0 = xc[nc - m : nc]
        xa = ca.vertcat(x, a0)
        for j in range(K):
            w0, wh, w1 = (w[(2 * j + c) * m : (2 * j + c + 1) * m] for c in range(3))
            xa = _rk4_actuated(rhs, xa, v, w0, wh, w1, pp, h, tau, n)
        x_next = xa[:n]
        xc_next = ca.vertcat(xc_next, xa[n:])
    elif K <= UNROLL:
        uu = v if st.mismatch else u
        xk = x
        for j in range(K):
            w0, wh, w1 = (w[(2 * j + c) * m : (2 * j + c + 1) * m] for c in range(3))
            xk = _rk4(rhs, xk, uu, w0, wh, w1, pp, h)
        x_next = xk
    else:
        uu = v if st.mismatch else u
        Wm = ca.reshape(w, m, 2 * K + 1)  # column c: w at stage time c h / 2 of the sample
        sub = _rk4_substep(rhs, n, m, npar).mapaccum("rk4_substeps", K)
        X = sub(x, ca.repmat(uu, 1, K), Wm[:, 0 : 2 * K : 2], Wm[:, 1 : 2 * K : 2], Wm[:, 2 : 2 * K + 1 : 2],
                ca.repmat(pp, 1, K), ca.repmat(h, 1, K))  # fmt: skip
        x_next = X[:, K - 1]
    return ca.Function(
        st.step_name(name),
        [x, xc, p, w, nz, dt, *extra],
        [x_next, xc_next, log],
        ["x", "xc", "p", "w", "nz", "dt", *names],
        ["x_next", "xc_next", "log"],
    )


def _rk4_actuated(  # noqa: PLR0913  CONTRACT.md 5.8's symbols; export_targets, interop call it
    rhs: ca.Function, xa: Any, v: Any, w0: Any, wh: Any, w1: Any, p: Any, h: Any, tau: Any, n: int
) -> Any:
    """One classic RK4 step of the plant driven by a first-order actuator (CONTRACT.md 5.8)::

    d/dt [x; a] = [rhs(x, a, w, p); (v - a) / tau]     (v held, elementwise division by tau)
    """

    def f(z: Any, w: Any) -> Any:
        a = z[n:]
        return ca.vertcat(rhs(z[:n], a, w, p), (v - a) / tau)

    k1 = f(xa, w0)
    k2 = f(xa + h / 2 * k1, wh)
    k3 = f(xa + h / 2 * k2, wh)
    k4 = f(xa + h * k3, w1)
    return xa + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


#: the RK4 steps as the steps write them, for the plant models of ``smcgen export``'s closed loops
rk4 = _rk4
rk4_actuated = _rk4_actuated


def sources(man: Manifest, st: Structure) -> list[str]:
    """The serialized functions a structure's step is built from (part of its compile-cache key)."""
    return [man.function_text(st.generated_controller(man.name)), man.function_text(f"{man.name}_rhs")]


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
        from ..artifacts.cache import function_library

        fname = st.step_name(man.name)
        lib = function_library(["step", str(UNROLL), repr(st), *sources(man, st)], fname, lambda: [build_step(man, st)])
        fn = ca.external(fname, str(lib))
    else:  # CasADi's VM: the same function, evaluated without compiling
        fn = build_step(man, st)
    with _LOCK:
        _CACHE[key] = fn
    return fn
