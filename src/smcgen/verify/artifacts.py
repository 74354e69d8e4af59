"""The generated code as a verification subject (issue 10, CONTRACT.md 5.6): ``code.*`` checks.

The identity checks of :mod:`smcgen.verify` prove statements about the design's SymPy
expressions.  The checks here prove that the generated CasADi functions compute those
expressions, by a second translation that shares nothing with the code generator
(:mod:`smcgen.model.to_casadi`, :mod:`smcgen.emit.codegen`, :mod:`smcgen.engines.steps`):

* every expression is translated to NumPy by SymPy's own ``lambdify`` (its printer, not ours);
* the plant's RK4 step is written here again in NumPy, from the spec's ODE text and the
  scenario's disturbance text, with the sub-steps of 5.5 and the clip of 5.3;
* the reference's derivative is differentiated here again from its text.

Each function is evaluated at random points and at samples of the scenario's own trajectory
(every law, every scenario, every output: u, s, sigma, v_hat, mode, guard, switched, the
controller state, x_next) and compared to :data:`CODE_TOL` relative to the output's scale.  The
subject is the functions a design produces in memory (what ``generate`` is about to write: the
serialized SX of the manifest and so of the C code) and, with ``verify --artifacts DIR``, the
compiled library and the manifest's functions of DIR.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import casadi as ca
import numpy as np
import sympy as sp

from ..derivation.design import Design
from ..laws import REGISTRY, LogLayout
from .base import SEED, Check
from .independent import _Independent, code_independent

__all__ = [
    "CODE_TOL",
    "IDENTITIES",
    "artifact_checks",
    "code_checks",
    "emitted_checks",
    "gates_generation",
    "memory_artifacts",
]

#: |generated - independent| <= CODE_TOL * (1 + max |independent|) per output vector (rounding only:
#: both evaluate the same expression in double precision, in different orders)
CODE_TOL = 1e-9
#: the runtime's parameter vector against the design's numbers: the same numbers, so bits up to the last
PARAM_TOL = 1e-12
N_RANDOM = 24  # random points per function
N_TRAJECTORY = 40  # trajectory samples per law and scenario
_CHUNK = 500  # samples per rolled call of the step along a trajectory
N_EMITTED_STEPS = 500  # steps of each trajectory in generate's check of the emitted C (emitted_checks)


def memory_artifacts(design: Design) -> Any:
    """The design's generated functions as an in-memory :class:`~smcgen.runtime.loader.Artifacts` (CasADi's VM).

    Nothing is written or compiled: the manifest is the one ``generate`` would write, without files.
    """
    from ..artifacts.files import json_safe
    from ..artifacts.manifest import Manifest
    from ..emit.codegen import build_functions, manifest_for
    from ..runtime.loader import Artifacts

    funcs = build_functions(design)
    man = Manifest.seal(json_safe(manifest_for(design, {}, funcs, [], False)))
    return Artifacts(folder=Path(f"<memory:{design.spec.name}>"), manifest=man, backend="vm", library=None, build=None)


# --------------------------------------------------------------------------- comparisons


class _Tally:
    """The worst mismatch of one check over its evaluations."""

    def __init__(self, tol: float = CODE_TOL) -> None:
        self.tol = tol
        self.count = 0
        self.worst = 0.0
        self.where = ""

    def compare(self, got: Any, want: Any, where: str) -> None:
        g, w = np.asarray(got, float).reshape(-1), np.asarray(want, float).reshape(-1)
        self.count += 1
        if g.shape != w.shape:
            self.worst, self.where = math.inf, f"{where}: {g.size} outputs, expected {w.size}"
            return
        both_nan = np.isnan(g) & np.isnan(w)
        scale = 1.0 + float(np.max(np.abs(w[np.isfinite(w)]), initial=0.0))
        with np.errstate(invalid="ignore"):
            err = np.where(both_nan, 0.0, np.abs(g - w) / scale)
        err = np.where(np.isnan(err), math.inf, err)
        e = float(err.max(initial=0.0))
        if e > self.worst:
            self.worst = e
            i = int(err.argmax())
            self.where = f"{where}: output {i} is {g[i]:.17g}, the reference {w[i]:.17g}"

    def check(self, name: str, equation: str, what: str) -> Check:
        ok = self.worst <= self.tol
        if ok:
            detail = (
                f"{what}: {self.count} evaluations agree with the independent evaluation, worst relative "
                f"difference {self.worst:.2g} (need <= {self.tol:g})"
            )
        else:
            detail = f"{what}: differs from the independent evaluation by {self.worst:.3g} relative; {self.where}"
        return Check(name, equation, ok, detail, residual=self.worst, method="samples", kind="design")


def _call(fn: ca.Function, *args: Any) -> list[np.ndarray]:
    return [np.asarray(o, float).reshape(-1) for o in fn.call([np.asarray(a, float) for a in args])]


def state_point(rng: np.random.Generator, state: list[Any], j: int, scale: float = 1.0) -> np.ndarray:
    """A controller state to evaluate a law at: mode 0 or 1 (by ``j``), gains (v_a, k) positive, the
    integrals of both signs around ``0.1 * scale``; one draw of ``rng`` per state."""
    out = []
    for s in state:
        nm = str(s).lower()
        if "mode" in nm:
            out.append(float(j % 2))
        elif nm == "observer_started":  # CONTRACT.md 5.10: the differentiator started (1) or not (0)
            out.append(float(j % 2))
        elif nm.endswith(("v_a", "_k")) or nm == "k":
            out.append(abs(rng.standard_normal()) * 10)
        else:
            out.append(rng.standard_normal() * 0.1 * scale)
    return np.array(out)


def _observer_state(d: Design) -> list[str]:
    """The names of the observer's controller state (CONTRACT.md 5.10), none without one."""
    if d.spec.observer is None:
        return []
    return [f"zhat_{v}" for v in d.spec.plant.states] + ["observer_started"]


def _random_states(rng: np.random.Generator, x0: np.ndarray, state: list[Any], k: int) -> Iterable[tuple[Any, Any]]:
    """k points (y, xc) around x0's scale (:func:`state_point` for xc)."""
    scale = max(float(np.abs(x0).max(initial=0.0)), 0.1)
    for j in range(k):
        y = rng.standard_normal(x0.size) * scale * (0.05, 0.5, 2.0)[j % 3]
        yield y, state_point(rng, state, j, scale)


class _Subject:
    """One backend's functions: the in-memory VM of a design, or a folder's compiled library or manifest."""

    def __init__(self, art: Any, label: str, vm: bool) -> None:
        self.art, self.label, self.vm = art, label, vm
        self.man = art.manifest

    def fn(self, name: str) -> ca.Function:
        return cast(ca.Function, self.man.deserialize(name) if self.vm else self.art.function(name))


def code_checks(
    d: Design,
    art: Any = None,
    *,
    subjects: list[tuple[Any, str, bool]] | None = None,
    library_only: bool = False,
    roll_with: Path | None = None,
) -> list[Check]:
    """The ``code.*`` checks of the generated functions against the independent evaluation.

    ``art``: artifacts of this design to check (their compiled library, or the VM where there is none,
    and their manifest's serialized functions); default the design's own functions in memory.
    ``library_only``: the trajectories only of the structures whose step is the library's own function
    (a composed step, limits or tracking, is built from the manifest's functions: the ``code.*``
    checks' subject), each over its first :data:`N_EMITTED_STEPS` steps, for :func:`emitted_checks`.
    ``roll_with``: a compiled library of these functions (``generate``'s, compiled while the checks run) whose
    steps roll the trajectories in C (:func:`_rolled`); a compiled subject rolls with its own library.
    """
    if subjects is None:
        if art is None:
            art = memory_artifacts(d)
            subjects = [(art, "the design's functions (CasADi VM, in memory)", True)]
        else:
            subjects = [(art, f"{art.folder}'s {art.backend} functions", art.backend == "vm")]
            if art.backend != "vm":
                subjects.append((art, f"{art.folder}'s manifest functions (VM)", True))
    ref = code_independent(d)
    tallies = {k: _Tally(PARAM_TOL if k == "parameters" else CODE_TOL) for _, _, k, _ in _CODES}
    rng = np.random.default_rng(SEED)
    errors: list[str] = []
    for art_, label, vm in subjects:
        try:
            own = None if vm or art_.backend != "compiled" else art_.library
            _check_subject(_Run(d, ref, _Subject(art_, label, vm), tallies, rng, library_only, roll_with or own))
        except Exception as exc:  # a function missing or of the wrong shape: the code does not match the design
            errors.append(f"{label}: {type(exc).__name__}: {exc}")
    what = "; ".join(label for _, label, _ in subjects)
    out = []
    for name, eq, key, desc in _CODES:
        t = tallies[key]
        if errors:
            out.append(Check(name, eq, False, f"could not be evaluated: {'; '.join(errors)}", kind="design"))
        elif t.count == 0:
            out.append(Check(name, eq, True, "not applicable: no such function", status="skipped", method="-"))
        else:
            out.append(t.check(name, eq, f"{desc}; {what}"))
    return out


#: the code checks: name, equation, the tally that feeds it, what it evaluates
_CODES = [
    ("code.controller", "(13)-(33), 5.1-5.3", "controller", "every law's u, s, sigma, v_hat, mode, guard, switched "
     "and controller state (with limits and tracking where a scenario has them; every switching code 0-3)"),
    ("code.step", "CONTRACT 3, 5.5", "step", "the step's x_next against an RK4 of the spec's ODE text (K sub-steps, "
     "the applied input), and its controller outputs"),
    ("code.rhs", "(1)-(2)", "rhs", "the plant's ODEs against the spec's text"),
    ("code.disturbance", "CONTRACT 3", "disturbance", "every scenario's w(t) against its text"),
    ("code.reference", "5.2", "reference", "x_r(t) and d/dt x_r(t) against the reference's text and its derivative"),
    ("code.blocks", "(1)-(2), 5.4", "blocks", "A11, A12 and B(x) against the Jacobians of the spec's ODEs"),
    ("code.parameters", "(3), section 1", "parameters", f"the parameter vector p the runtime packs (the gate: P "
     f"re-solved from (3)) against the design's numbers, every law and scenario, to {PARAM_TOL:g} relative"),
]  # fmt: skip


@dataclass(frozen=True)
class _Run:
    """One subject's comparisons: the design, its independent evaluation, the functions under test, the
    tallies the comparisons feed and the random stream their points are drawn from."""

    d: Design
    ref: _Independent
    sub: _Subject
    tallies: dict[str, _Tally]
    rng: Any
    library_only: bool = False  # code_checks' library_only: the trajectories of the library's own steps only
    roll_with: Path | None = None  # a compiled library of these functions: its steps roll the trajectories in C


@dataclass(frozen=True)
class _Probe:
    """One law's controller at the default scenario's p and dt, evaluated at random points around x0's scale;
    ``singular`` is the guard of CONTRACT.md 5.4 on the reference's outputs."""

    law: str
    ctrl: ca.Function
    lref: Callable[..., np.ndarray]
    state: list[Any]
    p: np.ndarray
    dt: float
    x0: np.ndarray
    singular: Callable[[np.ndarray, Any, Any], np.ndarray]


@dataclass(frozen=True)
class _Inputs:
    """The inputs of a step along a run: p, the disturbance samples W (one row a step), dt, and where the
    structure has them the reference REF (one row a step) and the limits ``lim`` of CONTRACT.md 5.3."""

    p: np.ndarray
    W: np.ndarray
    dt: float
    REF: np.ndarray | None
    lim: np.ndarray | None

    def extras(self, k: int) -> list[np.ndarray]:
        """The step's and the controller's inputs after dt at step k: the reference's row, the limits."""
        return ([self.REF[k]] if self.REF is not None else []) + ([self.lim] if self.lim is not None else [])


@dataclass(frozen=True)
class _SpecRK4:
    """The plant's step written again from the spec's text: ``rhs`` its ODEs, ``w`` the scenario's disturbance
    (``rhs_many``, ``w_many``: the same at many points, for :meth:`many`)."""

    rhs: Callable[..., np.ndarray]
    w: Callable[[float, Any], np.ndarray]
    dt: float
    K: int
    rhs_many: Callable[..., np.ndarray]
    w_many: Callable[[np.ndarray, Any], np.ndarray]

    def many(self, X: np.ndarray, U: np.ndarray, p: np.ndarray, ks: np.ndarray) -> np.ndarray:
        """:meth:`__call__` from the samples ``ks`` at once: X (n, S), U (m, S), one column a sample; the same
        operations in the same order on every column (the columns equal the point-by-point results)."""
        return cast(np.ndarray, _rk4_steps(self.rhs_many, self.w_many, X, U, p, ks, self.dt, self.K))

    def __call__(self, x: np.ndarray, u: np.ndarray, p: np.ndarray, k: int) -> np.ndarray:
        """K classic RK4 steps of h = dt / K from sample k with u held (CONTRACT.md section 3 step 4 and 5.5)."""
        return cast(np.ndarray, _rk4_steps(self.rhs, self.w, x, u, p, k, self.dt, self.K))


def _rk4_steps(  # noqa: PLR0913  the spec's ODE and w, the start, the numbers, the sample(s), dt and K
    rhs: Callable[..., np.ndarray], w: Callable[..., np.ndarray], x: Any, u: Any, p: Any, k: Any, dt: float, K: int
) -> Any:
    """K classic RK4 steps of dt / K from sample(s) ``k`` with ``u`` held, w at the stage times of 5.5: for a
    point (``k`` an int, x a vector) or for many (``k`` an array, x one column a sample) alike."""
    h = dt / K
    for j in range(K):
        i = k * K + j
        w0, wh, w1 = w(i * h, p), w((i + 0.5) * h, p), w((i + 1) * h, p)
        k1 = rhs(x, u, w0, p)
        k2 = rhs(x + h / 2 * k1, u, wh, p)
        k3 = rhs(x + h / 2 * k2, u, wh, p)
        k4 = rhs(x + h * k3, u, w1, p)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


@dataclass(frozen=True)
class _Traj:
    """One law along one scenario with the scenario's structure: the functions under test (the controller
    and the step), the law's reference and the guard of 5.4 on it, the run's inputs, the spec's RK4;
    ``nc`` the law's own controller states (the limits' previous input follows them), ``freeze`` whether
    ``anti_windup = "freeze"`` holds the integrators where the input clips."""

    law: str
    scenario: str
    ctrl: ca.Function
    step: ca.Function
    lref: Callable[..., np.ndarray]
    singular: Callable[[np.ndarray, Any, Any], np.ndarray]
    inputs: _Inputs
    rk4: _SpecRK4
    nc: int
    freeze: bool
    lay: LogLayout


def _check_subject(run: _Run) -> None:
    d, art = run.d, run.sub.art
    spec = d.spec
    default = spec.scenario().name
    p0 = art.parameter_vector(scenario=default, force=True)
    x0 = np.asarray(spec.scenarios[default].x0, float)
    _check_plant(run, x0, p0)
    _check_parameters(run)
    singular = _singular_guard(d, run.ref, run.sub.man.m)
    for law in d.laws:  # every law's controller at random points
        _check_controller(run, law, x0, singular)
    # every scenario: w(t), x_r(t), and the trajectory of each law with the scenario's structure
    for sname, sc in spec.scenarios.items():
        entry = art.scenario(sname)
        _check_signals(run, sname, sc, entry)
        for law in d.law_names:  # every law of the design (barrier included) along every scenario
            _check_trajectory(run, law, sname, entry, singular)


def _check_plant(run: _Run, x0: np.ndarray, p0: np.ndarray) -> None:
    """The plant's right-hand side and its blocks A11, A12, B(x) at random points around x0's scale."""
    ref, sub, rng, tallies = run.ref, run.sub, run.rng, run.tallies
    name, n, m = sub.man.name, sub.man.n, sub.man.m
    rhs_ref, rhs = ref.rhs(), sub.fn(f"{name}_rhs")
    blk_ref, blk = ref.blocks(), sub.fn(f"{name}_blocks")
    scale = max(float(np.abs(x0).max(initial=0.0)), 0.1)
    for j in range(N_RANDOM):
        x = rng.standard_normal(n) * scale * (0.1, 1.0, 3.0)[j % 3]
        u, w = rng.standard_normal(m) * 10, rng.standard_normal(m)
        tallies["rhs"].compare(_call(rhs, x, u, w, p0)[0], rhs_ref(x, u, w, p0), f"{sub.label} {name}_rhs at x = {x}")
        A11, A12, B = _call(blk, x, p0)
        R11, R12, RB = blk_ref(x, p0)
        tallies["blocks"].compare(np.concatenate([A11, A12, B]), np.concatenate([R11.ravel(), R12.ravel(),
                                  RB.ravel()]), f"{sub.label} {name}_blocks at x = {x}")  # fmt: skip


def _check_parameters(run: _Run) -> None:
    """The numbers: the gate's p of every law and scenario against the design's (P from (3) included)."""
    d, ref, sub = run.d, run.ref, run.sub
    design_p = [d.values.get(s) for s in ref.params]
    for law in d.law_names:
        for sname in d.spec.scenarios:
            pv = sub.art.parameter_vector(law=law, scenario=sname, force=True)
            known = [i for i, v in enumerate(design_p) if v is not None and not _scenario_default(ref.params[i])]
            run.tallies["parameters"].compare(pv[known], [float(design_p[i]) for i in known],  # type: ignore[arg-type]
                                              f"{sub.label} p of law {law}, scenario {sname}")  # fmt: skip


def _check_controller(
    run: _Run, law: str, x0: np.ndarray, singular: Callable[[np.ndarray, Any, Any], np.ndarray]
) -> None:
    """The controller of ``law`` at random points, then with every switching code (:func:`_switching_sweep`)."""
    d, sub = run.d, run.sub
    default = d.spec.scenario().name
    dt = d.spec.scenarios[default].dt
    ctrl, lref = sub.fn(f"{sub.man.name}_controller_{law}"), run.ref.law(law, False)
    state = list(d.laws[law]["state"]) + _observer_state(d)
    pl = sub.art.parameter_vector(law=law, scenario=default, force=True)
    probe = _Probe(law, ctrl, lref, state, pl, dt, x0, singular)
    m = sub.man.m
    for y, xc in _random_states(run.rng, x0, state, N_RANDOM):
        u, xcn, log = _call(ctrl, y, xc, pl, dt)
        want = singular(lref(y, xc, pl, dt), y, pl)
        run.tallies["controller"].compare(np.concatenate([log, xcn]), want, f"{sub.label} {law} at y = {y}, xc = {xc}")
        run.tallies["controller"].compare(u, want[:m], f"{sub.label} {law}: u against its log at y = {y}")
    _switching_sweep(run, probe)


def _check_signals(run: _Run, sname: str, sc: Any, entry: dict[str, Any]) -> None:
    """The scenario's w(t) and, where it has one, its reference x_r(t) and d/dt x_r(t) at random times."""
    ref, sub, tallies = run.ref, run.sub, run.tallies
    man = sub.man
    wfn = sub.fn(entry["function"])
    w_ref = ref.disturbance(sname)
    ps = sub.art.parameter_vector(scenario=sname, force=True)
    ts = np.concatenate([run.rng.uniform(0, sc.t_final, N_RANDOM), [0.0, sc.dt / 2, sc.t_final]])
    for t in ts:
        tallies["disturbance"].compare(_call(wfn, t, *_theta_args(wfn, man, ps))[0], w_ref(t, ps),
                                       f"{sub.label} {entry['function']} at t = {t!r}")  # fmt: skip
    if sc.reference is not None:
        rfn, r_ref = sub.fn(entry["reference"]["function"]), ref.reference(sname)
        theta = _plant_theta(man, ps)
        for t in ts:
            r, rdot = _call(rfn, t, theta)
            want_r, want_rd = r_ref(t, ps)
            tallies["reference"].compare(np.concatenate([r, rdot]), np.concatenate([want_r, want_rd]),
                                         f"{sub.label} {rfn.name()} at t = {t!r}")  # fmt: skip


def _check_trajectory(
    run: _Run, law: str, sname: str, entry: dict[str, Any], singular: Callable[[np.ndarray, Any, Any], np.ndarray]
) -> None:
    """``law`` along scenario ``sname`` with the scenario's structure: the trajectory of the subject's step,
    and at samples of it the controller and the step against the reference (:func:`_check_samples`)."""
    from ..engines.simulator import _disturbance_grid, reference_values
    from ..engines.steps import initial_state, limit_vector, structure_of

    art, man = run.sub.art, run.sub.man
    n, m = man.n, man.m
    rv = art.resolve(law, sname, force=True)
    rsc = rv.scenario
    K = rsc.plant_substeps
    tracks = bool(rv.tracks)
    st = structure_of(art, law, K, limits=rsc.limited, freeze=rv.controller.anti_windup == "freeze",
                      track=tracks)  # fmt: skip
    if run.library_only and not st.base:
        return
    ctrl, step = _structure_functions(run.sub, st)
    N, dt = rsc.steps, rsc.dt
    if run.library_only:  # the emitted C's step along the run's start: its cost bounded, whatever t_final
        N = min(N, N_EMITTED_STEPS)
    W = np.asarray(_disturbance_grid(art, entry, N, dt, 1.0, 1.0, K))
    REF = None
    if rv.reference is not None:
        XR, XRD = reference_values(art, rv, N, dt)
        if tracks:
            REF = np.hstack([XR[:N], XRD[:N, n - m :]])
    lim = limit_vector(rsc.u_max, rsc.du_max, m) if st.limits else None
    inputs = _Inputs(p=rv.p, W=W, dt=dt, REF=REF, lim=lim)
    x0, xc0 = np.asarray(rsc.x0, float), initial_state(st, rv.xc0, m)
    rolled = _rolled(run, st, step, (x0, xc0), inputs) if st.base and run.roll_with is not None else None
    X, XC = rolled if rolled is not None else _trajectory(step, x0, xc0, inputs)
    lay = LogLayout(m, estimates=0 if run.d.spec.observer is None else n)  # [observer]: the log ends with them
    ref = run.ref
    rk4 = _SpecRK4(ref.rhs(), ref.disturbance(sname), dt, K, ref.rhs_many(), ref.disturbance_many(sname))
    lref = ref.law_many(art.law_entry(law)["function"], tracks)
    tr = _Traj(law=law, scenario=sname, ctrl=ctrl, step=step, lref=lref, singular=singular, inputs=inputs, rk4=rk4,
               nc=len(rv.xc0), freeze=st.freeze, lay=lay)  # fmt: skip
    ks = _samples(N, len(X) - 1)
    if ks:
        _check_samples(run, tr, np.array(ks), X[ks], XC[ks])


def _rolled(
    run: _Run, st: Any, step: ca.Function, start: tuple[np.ndarray, np.ndarray], inputs: _Inputs
) -> tuple[np.ndarray, np.ndarray] | None:
    """The trajectory of :func:`_trajectory`, rolled by ``run.roll_with``'s compiled step in a C loop
    (:class:`smcgen.engines.native.StepRoller`, 0.1 us a sample for CasADi's 3 us), or None (then CasADi rolls it).

    The trajectory only places the samples the checks evaluate the subject at. So that they are the subject's own
    trajectory, the subject's step (``step``) is evaluated at every sample k of the C roll and must give its
    sample k + 1 to the last bit; where it does not (a compiler that rounds otherwise), CasADi rolls it again.
    """
    from ..engines.native import StepRoller

    name = run.sub.man["laws"][st.function]["step"]
    if not StepRoller.fits(step) or inputs.REF is not None or inputs.lim is not None:
        return None
    try:
        out = StepRoller(cast(Path, run.roll_with), name, step).roll(*start, inputs.p, inputs.W, inputs.dt)
    except Exception:  # the roller or the library cannot be built or loaded: CasADi's roll (which reports its own)
        return None
    if out is None:
        return None
    X, XC = _truncated(*out)
    ks = np.array([k for k in _samples(inputs.W.shape[0], len(X) - 1) if k + 1 < len(X)], dtype=int)
    if ks.size:
        n = run.sub.man.n
        sx, sxc, _ = _call_many(step, ks.size, X[ks].T, XC[ks].T, inputs.p, inputs.W[ks].T, np.zeros(n), inputs.dt)
        same = np.array_equal(sx.view(np.int64), X[ks + 1].view(np.int64)) and np.array_equal(
            sxc.view(np.int64), XC[ks + 1].view(np.int64)
        )
        if not same:
            return None
    return X, XC


def _truncated(X: np.ndarray, XC: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The rows before the first one that is not finite or beyond 1e8 (where :func:`_trajectory` stops)."""
    good = np.all(np.isfinite(X), axis=1) & np.all(np.isfinite(XC), axis=1) & (np.abs(X).max(axis=1) < 1e8)
    stop = int(np.argmin(good)) if not good.all() else len(X)
    return X[:stop], XC[:stop]


def _structure_functions(sub: _Subject, st: Any) -> tuple[ca.Function, ca.Function]:
    """The controller and the step of a structure: the artifacts' own generated step (codegen) where the
    structure is the base one, otherwise the composition of the manifest's functions (or of the library's)."""
    from ..engines.steps import build_step, controller_function, step_function

    art, man = sub.art, sub.man
    ctrl = controller_function(man, st) if sub.vm else _structure_controller(art, man, st)
    if st.base:  # the artifacts' own generated step (codegen), not a composition
        step = sub.fn(man["laws"][st.function]["step"])
    else:
        step = build_step(man, st) if sub.vm else step_function(art, st)
    return ctrl, step


def _call_many(fn: ca.Function, S: int, *args: Any) -> list[np.ndarray]:
    """``fn`` at S points in one call of ``fn.map(S)``: an argument of S columns is one column a point, one of
    the input's own size the same for every point; each output as rows, one a point (S, size)."""
    outs = fn.map(S).call([np.asarray(a, float) for a in args])
    return [np.asarray(o, float).reshape(-1, S).T for o in outs]


def _check_samples(run: _Run, tr: _Traj, ks: np.ndarray, Y: np.ndarray, XC: np.ndarray) -> None:
    """At the samples ``ks`` of the trajectory (rows of Y, XC): the controller's outputs, and the step's (x_next
    from an RK4 of the spec's text), against the reference's, with the clip and the freeze of CONTRACT.md 5.3
    applied to them.  Each function is evaluated at every sample in one call (CasADi's ``map``, NumPy
    arrays: the same operations on every point as point by point), then compared sample by sample."""
    inp, m, n, nc, S = tr.inputs, run.sub.man.m, run.sub.man.n, tr.nc, len(ks)
    extras = ([inp.REF[ks].T] if inp.REF is not None else []) + ([inp.lim] if inp.lim is not None else [])
    got_u, got_xcn, got_log = _call_many(tr.ctrl, S, Y.T, XC.T, inp.p, inp.dt, *extras)
    want_all = tr.lref(Y, XC[:, :nc], inp.p, inp.dt, inp.REF[ks] if inp.REF is not None else None)
    want_all = _singular_many(tr.singular, want_all, Y, inp.p)
    ubars, wants = [], []
    for j, k in enumerate(ks):
        want = want_all[j]
        ucmd = want[:m]
        ubar, xcn_want = ucmd, want[tr.lay.size :]
        if inp.lim is not None:
            xc = XC[j]
            ubar = _clip(ucmd, xc[nc:], inp.lim, m)
            if tr.freeze and np.any(ubar != ucmd):
                held = frozen_states(run.sub.art.law_entry(tr.law)["controller_state"], m)
                xcn_want = np.array([xc[i] if i in held else xcn_want[i] for i in range(nc)])
            xcn_want = np.concatenate([xcn_want, ubar])
            want_log = np.concatenate([ubar, want[m : tr.lay.base], ucmd])
        else:
            want_log = want[: tr.lay.size]
        where = f"{run.sub.label} law {tr.law}, scenario {tr.scenario}, sample {k}"
        run.tallies["controller"].compare(np.concatenate([got_u[j], got_xcn[j], got_log[j]]),
                                          np.concatenate([ubar, xcn_want, want_log]), where)  # fmt: skip
        ubars.append(ubar)
        wants.append((xcn_want, want_log, where))
    # the step: the same controller outputs, and x_next from an RK4 of the spec's text
    sx, sxc, slog = _call_many(tr.step, S, Y.T, XC.T, inp.p, inp.W[ks].T, np.zeros(n), inp.dt, *extras)
    x_next = tr.rk4.many(np.ascontiguousarray(Y.T), np.array(ubars, float).reshape(S, m).T, inp.p, ks)
    for j, (xcn_want, want_log, where) in enumerate(wants):
        run.tallies["step"].compare(np.concatenate([sx[j], sxc[j], slog[j]]),
                                    np.concatenate([x_next[:, j], xcn_want, want_log]), where)  # fmt: skip


def _singular_many(singular: Any, out: np.ndarray, Y: np.ndarray, p: Any) -> np.ndarray:
    """:func:`_singular_guard`'s guard at every row of ``out`` (its ``many`` where it has one)."""
    many = getattr(singular, "many", None)
    if many is not None:
        return cast(np.ndarray, many(out, Y, p))
    return np.stack([singular(out[j], Y[j], p) for j in range(len(out))]) if len(out) else out


#: the switching codes every law is evaluated with (CONTRACT.md 5.1, laws/symbolic.py): 0 sgn, 1 sat,
#: 2 tanh, 3 implicit; whatever the spec chose, the generated code can run each of them (p's entry)
SWITCHING_CODES = (0, 1, 2, 3)
N_SWITCHING = 8  # random points per law and switching code


def _switching_sweep(run: _Run, probe: _Probe) -> None:
    """The controller of ``law`` with p's ``switching`` entry set to every code of :data:`SWITCHING_CODES`.

    The switching code is a runtime parameter: a spec that chooses sgn still ships the branches of sat,
    tanh and the implicit multiplier, and ``gate.resolve`` or a tuned p can select them.  Each code is
    evaluated at :data:`N_SWITCHING` random points with the boundary layer delta set, point by point,
    to half or twice the point's largest |sigma_i| (so sat and tanh are evaluated inside and outside
    the layer, where they differ from sgn and where a wrong clip shows).
    """
    sub, m, lref, dt = run.sub, run.sub.man.m, probe.lref, probe.dt
    offsets = {e.name: e.offset for e in sub.man.parameters}
    if "switching" not in offsets or "boundary_layer" not in offsets:
        return
    i_sw, i_bl = offsets["switching"], offsets["boundary_layer"]
    rng = np.random.default_rng(SEED + 7)  # its own stream: the other samples do not move with this sweep
    for code in SWITCHING_CODES:
        for j, (y, xc) in enumerate(_random_states(rng, probe.x0, probe.state, N_SWITCHING)):
            pc = np.array(probe.p, float)
            pc[i_sw] = float(code)
            sigma = lref(y, xc, pc, dt)[LogLayout(m).sigma]
            size = float(np.max(np.abs(sigma[np.isfinite(sigma)]), initial=0.0))
            pc[i_bl] = size * (0.5, 2.0)[j % 2] if size > 0 else 1.0
            u, xcn, log = _call(probe.ctrl, y, xc, pc, dt)
            want = probe.singular(lref(y, xc, pc, dt), y, pc)
            where = f"{sub.label} {probe.law} with switching code {code}, delta = {pc[i_bl]:.6g} at y = {y}, xc = {xc}"
            run.tallies["controller"].compare(np.concatenate([log, xcn]), want, where)
            run.tallies["controller"].compare(u, want[:m], where + " (u)")


def frozen_states(names: Iterable[str], m: int) -> set[int]:
    """The controller states that ``anti_windup = "freeze"`` holds, from CONTRACT.md 5.3 as written.

    "the integrator states stay: I_{k+1} = I_k (all channels), and z_{k+1} = z_k for super_twisting;
    v_a and k still adapt": the states named ``I1..Im`` (the proposed laws' integral of (12)) and
    ``z1..zm`` (the super-twisting laws' integrator), whatever the law registry under test
    (:meth:`smcgen.laws.base.Law.integrators`, which the generated code uses) says.
    """
    held = {f"I{i + 1}" for i in range(m)} | {f"z{i + 1}" for i in range(m)}
    return {i for i, nm in enumerate(names) if nm in held}


def _singular_guard(d: Design, ref: _Independent, m: int) -> Callable[[np.ndarray, Any, Any], np.ndarray]:
    """CONTRACT.md 5.4 on the reference's outputs: u is NaN where rcond_1(B(y)) < 1e-12 (B depending on x only)."""
    from ..core.numeric import RCOND_MIN
    from .base import rcond_many

    if d.B_inv is None:
        return lambda out, y, p: out
    gain = ref.input_gain()

    def apply(out: np.ndarray, y: Any, p: Any) -> np.ndarray:
        if float(rcond_many(gain(np.asarray(y, float), p))[0]) < RCOND_MIN:
            out = out.copy()
            out[:m] = np.nan
        return out

    def many(out: np.ndarray, Y: np.ndarray, p: Any) -> np.ndarray:
        """The guard at every row: out's rows, Y's the points."""
        bad = rcond_many(gain(np.asarray(Y, float), p)) < RCOND_MIN
        if np.any(bad):
            out = out.copy()
            out[bad, :m] = np.nan
        return out

    apply.many = many  # type: ignore[attr-defined]  # the trajectories' samples, at once (_singular_many)
    return apply


def _scenario_default(sym: sp.Symbol) -> bool:
    """A parameter whose default the runtime takes from the scenario (x1_ref from x0 - x_r(0))."""
    return str(sym).startswith("_x1_ref")


def _theta_args(wfn: ca.Function, man: Any, p: np.ndarray) -> list[np.ndarray]:
    """The disturbance function's inputs after t: none, or the plant parameters (where it takes them)."""
    if wfn.n_in() == 1:
        return []
    if wfn.size1_in(1) == p.size:
        return [p]
    return [_plant_theta(man, p)]


def _plant_theta(man: Any, p: np.ndarray) -> np.ndarray:
    """The plant parameters' values in p, in the spec's order."""
    vals = [p[e.offset] for e in man.parameters if e.name.startswith("plant.")]
    return np.array(vals, float)


def _structure_controller(art: Any, man: Any, st: Any) -> ca.Function:
    """The compiled controller of a structure: the library's own where the structure is the artifacts'."""
    from ..engines.steps import controller_function

    if not st.limits:
        return cast(ca.Function, art.function(st.generated_controller(man.name)))
    return controller_function(man, st)


def _samples(N: int, available: int) -> list[int]:
    """Trajectory samples to check: the first few, then evenly spread over the run."""
    last = min(N, available) - 1
    if last < 0:
        return []
    head = list(range(min(8, last + 1)))
    spread = np.linspace(0, last, N_TRAJECTORY - len(head)).round().astype(int).tolist()
    return sorted(set(head + spread))


def _trajectory(step: ca.Function, x0: np.ndarray, xc0: np.ndarray, inputs: _Inputs) -> tuple[np.ndarray, np.ndarray]:
    """(x_k, xc_k), k = 0..N, by one call of the step rolled over the horizon (stopped where it diverges)."""
    p, W, dt, REF, lim = inputs.p, inputs.W, inputs.dt, inputs.REF, inputs.lim
    N, n = W.shape[0], x0.size
    L = min(N, _CHUNK)
    acc = step.mapaccum("trajectory", L, [0, 1], [0, 1])  # built once: its cost grows faster than L
    xs, xcs = [], []
    x, xc = x0, xc0
    with np.errstate(all="ignore"):
        for a in range(0, N, L):
            b = min(a + L, N)
            pad = L - (b - a)  # the last chunk padded with its last column (those samples are dropped)
            Wc = np.vstack([W[a:b], np.repeat(W[b - 1 : b], pad, axis=0)]).T
            extras = []
            if REF is not None:
                extras.append(np.vstack([REF[a:b], np.repeat(REF[b - 1 : b], pad, axis=0)]).T)
            if lim is not None:
                extras.append(lim)
            Xc, XCc, _ = acc(x, xc, p, Wc, np.zeros((n, L)), dt, *extras)
            Xc, XCc = np.asarray(Xc, float)[:, : b - a], np.asarray(XCc, float).reshape(xc0.size, L)[:, : b - a]
            xs.append(Xc.T)
            xcs.append(XCc.T)
            x, xc = Xc[:, -1], XCc[:, -1]
            if not (np.all(np.isfinite(x)) and np.all(np.isfinite(xc)) and np.abs(x).max(initial=0.0) < 1e8):
                break
    Xn, XCn = np.vstack(xs).T, np.vstack(xcs).T
    return _truncated(np.vstack([x0, Xn.T]), np.vstack([xc0, XCn.T]))


def _clip(u: np.ndarray, prev: np.ndarray, lim: np.ndarray, m: int) -> np.ndarray:
    """ubar of CONTRACT.md 5.3: clip(clip(u, prev - du_max, prev + du_max), -u_max, u_max); non-finite u passes."""
    umax, dumax = lim[:m], lim[m:]
    v = np.minimum(np.maximum(u, prev - dumax), prev + dumax)
    v = np.minimum(np.maximum(v, -umax), umax)
    return np.where(np.isfinite(u), v, u)


#: the identities of the derivation: like the design assumptions and the code checks, ``generate``
#: refuses a design that fails one of them unless forced (issue 10; docs/verification.md)
IDENTITIES = frozenset(
    {
        "regular_form_1_2",
        "phi_5_6",
        "sliding_dynamics_7_8",
        "lyapunov_derivative_10",
        "terminal_manifold_12",
        "sigma_dot_13_14",
        "sigma_dot_21",
        "sigma_dot_29",
        "switch_rule_22",
        "implicit_inclusion_5_11",
        "state_updates",
        "normal_form_5_10",
        "normal_form_region_5_10",
        "observer_differentiator_5_10",
        "tracking_error_coordinates_5_2",
        "gate_override_3",
    }
    # each law's own closed loop (smcgen.verify.closed_loop): super_twisting_5_1, ...
    | {law.closed_loop.check for law in REGISTRY.values() if law.closed_loop is not None}
)


def gates_generation(c: Check) -> bool:
    """Whether a failure of ``c`` stops ``generate`` (unless forced): an assumption, an identity, a code check."""
    return c.assumption or c.name in IDENTITIES or c.name.startswith(("code.", "artifacts.", "emitted."))


# --------------------------------------------------------------------------- the artifacts of a folder


def artifact_checks(folder: str | Path, d: Design, prov: Check) -> list[Check]:
    """``verify --artifacts DIR``: ``artifacts.provenance`` (``prov``), then the code checks of DIR's functions.

    ``prov`` is DIR's provenance check (:func:`smcgen.build.provenance.provenance_check`: it regenerates the
    spec, the build layer's work).  DIR's code is loaded (and compiled, through the trust model of
    docs/security.md) only once its provenance has passed; otherwise the other checks fail saying so.
    """
    from ..runtime.loader import load_artifacts

    names = [("artifacts." + c.split(".", 1)[1], eq) for c, eq, _, _ in _CODES]
    if not prov.passed:
        return [prov] + [
            Check(nm, eq, False, f"not run: the artifacts in {folder} are not this design's (artifacts.provenance)")
            for nm, eq in names
        ]
    try:
        art = load_artifacts(folder, spec_hash=d.spec.hash)
    except Exception as exc:  # refused by the trust model, or a library that does not load
        return [prov] + [Check(nm, eq, False, f"not run: {folder} could not be loaded: {exc}") for nm, eq in names]
    out = [prov]
    for c in code_checks(d, art):
        out.append(Check(**{**c.as_dict(), "name": "artifacts." + c.name.split(".", 1)[1]}))
    return out


# --------------------------------------------------------------------------- the C that generate writes


def emitted_checks(
    d: Design,
    produced: dict[str, bytes],
    manifest: Any,
    *,
    compiled: Callable[[str], tuple[Path, dict[str, Any]] | None] | None = None,
) -> list[Check]:
    """``generate``'s check of the C it is about to write (issue 26): the ``emitted.*`` checks.

    The rendered C file (``produced``, the bytes :func:`smcgen.artifacts.writer.write_rendered` writes) is
    compiled through the compile cache (keyed by the C's SHA-256: the library a later load of the
    folder uses, so the compile is not paid twice) and its functions go through the code checks,
    as ``verify --artifacts`` does with a folder's library.  A wrong constant or a hand-made change
    in the emitted C, which the in-memory functions cannot show, fails here and nothing is written.
    Without a C compiler the check is skipped (the artifacts then run on CasADi's VM, whose functions
    are the manifest's: the ``code.*`` checks' subject); so it is where the compiler fails (a broken
    toolchain, a timeout, an unwritable cache: the load of the folder reports it, as before).

    ``compiled``: the library of a compile started earlier (``generate`` compiles the C while the checks run),
    given the C's SHA-256: ``(library, build record)``, None where that compile was of other C (then this C is
    compiled here), or the compile's exception raised.
    """
    import tempfile

    from ..artifacts.cache import compiled_library
    from ..core.errors import CompilerNotFound, SmcgenError
    from ..runtime.loader import Artifacts

    c_files = sorted(f for f in produced if f.endswith(".c"))
    if not c_files:
        return [Check("emitted.code", "CONTRACT 5.6", True, "not applicable: no C file", status="skipped", method="-")]
    c_sha = str(manifest["files"][c_files[0]])
    with tempfile.TemporaryDirectory(prefix="smcgen-emitted-") as tmp:
        c_file = Path(tmp) / c_files[0]
        c_file.write_bytes(produced[c_files[0]])
        try:
            early = compiled(c_sha) if compiled is not None else None
            lib, build = early if early is not None else compiled_library(c_file, c_sha)
        except (CompilerNotFound, SmcgenError) as exc:
            # no compiler, or one that fails (a broken toolchain, a timeout, an unwritable cache): the
            # environment's, reported where the folder is loaded as before; CasADi's C does compile
            why = f"skipped: the emitted C was not compiled ({type(exc).__name__}: {exc})"
            return [Check("emitted.code", "CONTRACT 5.6", True, why, status="skipped", method="-")]
    art = Artifacts(folder=Path(f"<emitted:{c_files[0]}>"), manifest=manifest, backend="compiled", library=lib,
                    build=build)  # fmt: skip
    out = []
    for c in code_checks(d, subjects=[(art, f"the emitted {c_files[0]} (compiled)", False)], library_only=True):
        out.append(Check(**{**c.as_dict(), "name": "emitted." + c.name.split(".", 1)[1]}))
    return out
