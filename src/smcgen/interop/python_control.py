"""The generated controller and plant as python-control systems (CONTRACT.md 5.6; docs/interop.md).

Three functions give python-control's own objects, so the rest of that package works on them
(``interconnect``, ``input_output_response``, ``linearize``, ``find_operating_point``, ...)::

    import control as ct
    from smcgen.control import closed_loop_iosys, controller_iosys, plant_iosys

    sys, x0 = closed_loop_iosys(art, "adaptive", "nominal")        # the loop of CONTRACT.md section 3
    T = art.scenario("nominal")["dt"] * np.arange(N + 1)
    res = ct.input_output_response(sys, T, 0, x0)                   # res.outputs[:, k] is x_k of simulate

- :func:`controller_iosys`: the compiled controller ``<name>_controller_<law>`` as a discrete-time
  :class:`control.NonlinearIOSystem` with the scenario's sample time ``dt``: inputs the measured
  states (named as the spec's states), outputs u (named as the spec's inputs), states the law's
  controller state (``Artifacts.law_entry(law)["controller_state"]``: ``I1.., v_a, mode`` for
  the proposed laws, ``k`` for the reference method, ``z1..`` for super-twisting).  Its numbers
  are those of :meth:`smcgen.runtime.loader.Artifacts.resolve`, the gate: the overrides are checked by
  the spec's rules and the design checks, and P is re-solved from (3).  python-control's own
  ``params`` argument is not used: a number of the design is changed through ``overrides``,
  never alone.
- :func:`plant_iosys`: the plant ``<name>_rhs(x, u, w, p)`` as a continuous-time system
  (``dt=None``; inputs u and w, outputs the states), or discretized with the contract's step
  (``dt`` given): one classic RK4 step over [t_k, t_k + dt] with u held and the disturbance at
  the stage times t_k, t_k + dt/2, t_k + dt/2, t_k + dt (CONTRACT.md section 3, step 4).  With
  ``scenario`` the scenario's disturbance is built in (its generated function
  ``<name>_w_<scenario>(t, theta)``) and u is the only input; t_k is k dt with k the sample index
  (``round(t / dt)`` of the time python-control passes), never accumulated, and the stage times
  are computed as ``k * dt``, ``(k + 0.5) * dt`` and ``(k + 1) * dt`` as the simulator does.
  Without a scenario the discretized plant holds its input w over the sample, like u.
- :func:`closed_loop_iosys`: both, connected by :func:`control.interconnect`; no external inputs,
  outputs the plant states named as in the spec; measurement noise is left out.  It returns
  ``(sys, x0)`` with x0 the plant's and the controller's initial state.  On a noise-free scenario
  ``control.input_output_response(sys, t_0..t_N, 0, x0).outputs[:, k]`` equals x_k of
  :func:`smcgen.engines.simulator.simulate` (tests/test_control.py measures it; the difference is 0 on
  this machine, where both sides run the same floating-point operations).

**Continuous plant, discrete controller.**  python-control cannot simulate a continuous-time
plant with a discrete-time controller: ``interconnect`` refuses them ("incompatible timebases").
A sampled-data study therefore uses the discretized plant (``plant_iosys(art, dt, scenario)``,
which is what ``closed_loop_iosys`` does, and what the contract defines), or integrates the
continuous plant between samples with python-control's adaptive integrator in a loop of one
``input_output_response`` per sample (docs/interop.md shows both).  Plant sub-steps (several
RK4 steps per controller sample, CONTRACT.md 5.5, ``plant_substeps``) are not implemented here
yet: the discretized plant takes one RK4 step per sample, and a scenario with
``plant_substeps > 1`` is refused (a :class:`~smcgen.core.errors.SpecError`) rather than run
differently from the simulator.  Likewise actuator limits (CONTRACT.md 5.3, ``u_max``,
``du_max``): the controller system outputs the law's commanded u, and ``closed_loop_iosys``
refuses a scenario with limits.  The plant that is not the model (CONTRACT.md 5.8: ``true_plant``,
``delay``, ``actuator_tau``) is carried: the discretized plant of such a scenario integrates the
spec's ODEs at the true plant's parameters, and has the delay line (``<input>_delay1..D``) and the
actuator state (``<input>_actuator``) as states of its own after x (:func:`mismatch_step_function`);
its outputs stay the plant states, and ``closed_loop_iosys``'s x0 holds zeros for them.

python-control is imported when one of these functions runs, not when this module is imported;
the simulator and the runtime never import it.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import casadi as ca
import numpy as np

from ..core.errors import SmcgenWarning, SpecError

if TYPE_CHECKING:
    from ..runtime.gate import Resolved
    from ..runtime.loader import Artifacts

__all__ = ["closed_loop_iosys", "controller_iosys", "mismatch_step_function", "plant_iosys", "rk4_step_function"]


def _control() -> Any:
    """python-control, imported on first use (the runtime never imports it)."""
    try:
        import control
    except ImportError as exc:  # pragma: no cover - it is a dependency of the package
        raise ImportError("smcgen.control needs python-control: pip install control") from exc
    return control


class _Evaluate:
    """A CasADi function called with NumPy vectors, returning its outputs as 1-D float arrays.

    python-control asks for the output and the update of a system at the same (x, u), and
    ``interconnect`` evaluates the outputs several times per sample; the last few calls are
    kept, keyed by the bytes of the arguments, so each distinct evaluation runs once.
    """

    def __init__(self, fn: ca.Function, fixed: dict[int, np.ndarray], keep: int = 4) -> None:
        self.fn = fn
        self.fixed = fixed  # argument position -> value that stays (p, dt)
        self.n_in = fn.n_in()
        self.keep = keep
        self._memo: dict[bytes, tuple[np.ndarray, ...]] = {}

    def __call__(self, *args: np.ndarray) -> tuple[np.ndarray, ...]:
        arrays = [np.asarray(a, float).reshape(-1) for a in args]
        key = b"\0".join(a.tobytes() for a in arrays)
        hit = self._memo.get(key)
        if hit is not None:
            return hit
        it = iter(arrays)
        full = [self.fixed[i] if i in self.fixed else next(it) for i in range(self.n_in)]
        out = tuple(np.asarray(r, float).reshape(-1) for r in self.fn.call(full))
        if len(self._memo) >= self.keep:
            self._memo.pop(next(iter(self._memo)))
        self._memo[key] = out
        return out


def rk4_step_function(rhs: ca.Function) -> ca.Function:
    """``step(x, u, w[3m], p, dt) -> x_next``: one classic RK4 step of ``rhs(x, u, w, p)`` (CONTRACT.md section 3).

    ``w`` holds the disturbance at t_k, t_k + dt/2 and t_k + dt.  The expression is the one
    :mod:`smcgen.emit.codegen` builds into ``<name>_step_<law>``, operation for operation, so it
    gives the simulator's numbers.
    """
    n, m, npar = rhs.size1_in(0), rhs.size1_in(1), rhs.size1_in(3)
    x, u, w3, p, dt = ca.SX.sym("x", n), ca.SX.sym("u", m), ca.SX.sym("w", 3 * m), ca.SX.sym("p", npar), ca.SX.sym("dt")
    w0, wh, w1 = w3[:m], w3[m : 2 * m], w3[2 * m :]
    k1 = rhs(x, u, w0, p)
    k2 = rhs(x + dt / 2 * k1, u, wh, p)
    k3 = rhs(x + dt / 2 * k2, u, wh, p)
    k4 = rhs(x + dt * k3, u, w1, p)
    x_next = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function(f"{rhs.name()}_rk4", [x, u, w3, p, dt], [x_next], ["x", "u", "w", "p", "dt"], ["x_next"])


def _positive_dt(dt: Any) -> float:
    try:
        value = float(dt)
    except (TypeError, ValueError):
        value = float("nan")
    if not (value > 0 and np.isfinite(value)):
        raise SpecError(f"dt: expected a positive finite sample time (or None: continuous time), found {dt!r}")
    return value


def _one_plant_step(rv: Resolved, what: str) -> None:
    """Refuse a scenario with plant sub-steps (CONTRACT.md 5.5): this module takes one RK4 step per sample."""
    K = int(getattr(rv.scenario, "plant_substeps", 1))
    if K != 1:
        raise SpecError(
            f"{what}: scenario {rv.scenario.name!r} has plant_substeps = {K}; smcgen.control takes one RK4 step "
            "per sample (plant sub-steps are not implemented here yet), so it would not be that scenario's run"
        )


def _no_actuator_limits(rv: Resolved, what: str) -> None:
    """Refuse a scenario with actuator limits (CONTRACT.md 5.3): the controller system outputs the commanded u."""
    given = [k for k in ("u_max", "du_max") if getattr(rv.scenario, k, None) is not None]
    if given:
        raise SpecError(
            f"{what}: scenario {rv.scenario.name!r} has actuator limits ({', '.join(given)}); smcgen.control's "
            "controller outputs the commanded u (limits are not implemented here yet), so it would not be that "
            "scenario's run"
        )


def mismatch_step_function(rhs: ca.Function, delay: int, actuator: bool) -> ca.Function:
    """``step(z, u, w[3m], p, dt, tau[m]) -> z_next``: the plant that is not the model (CONTRACT.md 5.8), one sample.

    ``z = [x, ubar_{k-1}, ..., ubar_{k-D}, a]`` (the delay line newest first, then the actuator state);
    the plant, or its actuator a' = (v - a) / tau, receives v = ubar_{k-D}, integrated with x in one
    classic RK4 step, the expression :func:`smcgen.engines.steps.build_step` composes (the same numbers).
    ``p`` is the plant's own parameter vector (the true plant's where the scenario gives one).
    """
    from ..engines.steps import _rk4, _rk4_actuated

    n, m, npar = rhs.size1_in(0), rhs.size1_in(1), rhs.size1_in(3)
    nz = n + delay * m + (m if actuator else 0)
    z, u, w3, p = ca.SX.sym("z", nz), ca.SX.sym("u", m), ca.SX.sym("w", 3 * m), ca.SX.sym("p", npar)
    dt, tau = ca.SX.sym("dt"), ca.SX.sym("tau", m)
    w0, wh, w1 = w3[:m], w3[m : 2 * m], w3[2 * m :]
    x = z[:n]
    v = u
    parts = []
    if delay:
        line = z[n : n + delay * m]
        v = line[(delay - 1) * m : delay * m]
        parts.append(ca.vertcat(u, line[: (delay - 1) * m]))
    if actuator:
        xa = _rk4_actuated(rhs, ca.vertcat(x, z[nz - m :]), v, w0, wh, w1, p, dt, tau, n)
        z_next = ca.vertcat(xa[:n], *parts, xa[n:])
    else:
        z_next = ca.vertcat(_rk4(rhs, x, v, w0, wh, w1, p, dt), *parts)
    return ca.Function(f"{rhs.name()}_rk4_5_8", [z, u, w3, p, dt, tau], [z_next], ["z", "u", "w", "p", "dt", "tau"],
                       ["z_next"])  # fmt: skip


def _plant_system(art: Artifacts, dt: float | None, scenario: str | None, rv: Resolved, name: str) -> Any:
    """The plant as a python-control system with the parameter vector ``rv.p`` (see :func:`plant_iosys`).

    In discrete time with a scenario, the plant of CONTRACT.md 5.8 where ``rv`` has one: its own parameters
    ``rv.p_true``, the delay line and the actuator state as further states of the system (its outputs stay
    the plant's x).
    """
    ct = _control()
    if dt is not None and scenario is not None and (
            rv.p_true is not None or rv.scenario.delay or rv.scenario.actuator_tau is not None):  # fmt: skip
        return _mismatch_system(art, dt, scenario, rv, name)
    p = rv.p
    states = list(art.manifest.states)
    inputs = list(art.manifest["inputs"])
    disturbances = list(art.manifest["disturbances"])
    m = art.m
    rhs = art.function(f"{art.name}_rhs")
    pv = np.array(p, float)
    fw: Callable[[float], np.ndarray] | None = None
    if scenario is not None:
        w_fn = art.function(art.scenario(scenario)["function"])
        # the plant parameters of p (the disturbance may use them: generated w(t, theta))
        theta = np.concatenate(
            [pv[e.offset : e.offset + e.size] for e in art.manifest.parameters if e.name.startswith("plant.")]
            or [np.zeros(0)]
        )

        def fw(t: float) -> np.ndarray:
            return np.asarray(w_fn(t, theta), float).reshape(-1)

    else:
        inputs = inputs + disturbances

    if dt is None:
        f = _Evaluate(rhs, {3: pv})

        def updfcn_c(t: float, x: np.ndarray, uw: np.ndarray, params: Any) -> np.ndarray:
            u = np.asarray(uw, float).reshape(-1)
            w = fw(t) if fw is not None else u[m:]
            return f(x, u[:m], w)[0]

        return ct.NonlinearIOSystem(updfcn_c, None, inputs=inputs, outputs=states, states=states, name=name)

    h = float(dt)
    g = _Evaluate(rk4_step_function(art.casadi_function(f"{art.name}_rhs")), {3: pv, 4: np.array([h])})

    def updfcn_d(t: float, x: np.ndarray, uw: np.ndarray, params: Any) -> np.ndarray:
        u = np.asarray(uw, float).reshape(-1)
        if fw is not None:
            k = round(float(t) / h)  # t_k = k dt from the sample index, as the simulator's grid
            w3 = np.concatenate([fw(k * h), fw((k + 0.5) * h), fw((k + 1) * h)])
        else:
            w3 = np.tile(u[m:], 3)  # w held over the sample, like u
        return g(x, u[:m], w3)[0]

    return ct.NonlinearIOSystem(updfcn_d, None, inputs=inputs, outputs=states, states=states, dt=h, name=name)


def _mismatch_system(art: Artifacts, dt: float, scenario: str, rv: Resolved, name: str) -> Any:
    """The discretized plant of CONTRACT.md 5.8 (:func:`mismatch_step_function`) with the scenario's disturbance."""
    ct = _control()
    sc = rv.scenario
    m, n = art.m, art.n
    inputs = list(art.manifest["inputs"])
    states = list(art.manifest.states)
    p = np.array(rv.p if rv.p_true is None else rv.p_true, float)
    theta = np.asarray(rv.theta if rv.theta is not None else np.zeros(0), float)
    w_fn = art.function(art.scenario(scenario)["function"])
    tau = np.array(sc.actuator_tau if sc.actuator_tau is not None else np.ones(m), float)
    step = mismatch_step_function(art.casadi_function(f"{art.name}_rhs"), sc.delay, sc.actuator_tau is not None)
    g = _Evaluate(step, {3: p, 4: np.array([dt]), 5: tau})
    h = float(dt)
    extra = [f"{inputs[i]}_delay{j + 1}" for j in range(sc.delay) for i in range(m)]
    extra += [f"{inputs[i]}_actuator" for i in range(m)] if sc.actuator_tau is not None else []

    def fw(t: float) -> np.ndarray:
        return np.asarray(w_fn(t, theta), float).reshape(-1)

    def updfcn(t: float, z: np.ndarray, u: np.ndarray, params: Any) -> np.ndarray:
        k = round(float(t) / h)
        w3 = np.concatenate([fw(k * h), fw((k + 0.5) * h), fw((k + 1) * h)])
        return g(z, np.asarray(u, float).reshape(-1)[:m], w3)[0]

    def outfcn(t: float, z: np.ndarray, u: np.ndarray, params: Any) -> np.ndarray:
        return np.asarray(z, float).reshape(-1)[:n]

    return ct.NonlinearIOSystem(updfcn, outfcn, inputs=inputs, outputs=states, states=states + extra, dt=h, name=name)


def plant_iosys(
    art: Artifacts,
    dt: float | None = None,
    scenario: str | None = None,
    overrides: dict[str, Any] | None = None,
    *,
    name: str | None = None,
) -> Any:
    """The plant of ``art`` as a :class:`control.NonlinearIOSystem`.

    Parameters
    ----------
    art : Artifacts
        From :func:`smcgen.load_artifacts`.
    dt : float, optional
        ``None``: continuous time, the right-hand side ``<name>_rhs(x, u, w, p)`` of the spec's
        ODEs.  A sample time: discrete time, one classic RK4 step per sample with u held and the
        disturbance at the stage times (CONTRACT.md section 3, step 4).
    scenario : str, optional
        Build this scenario's disturbance in (its generated ``<name>_w_<scenario>(t, theta)``; in
        discrete time at ``k dt``, ``(k + 0.5) dt``, ``(k + 1) dt`` with k = round(t / dt)):
        the inputs are then u only.  Without it the inputs are u and w (named as in the spec);
        the discretized plant holds w over the sample.
    overrides : dict, optional
        Plant parameters (``plant.<name>``) and other keys of the spec, through the gate
        (:meth:`~smcgen.runtime.loader.Artifacts.resolve`, with the spec's own law).
    name : str, optional
        The system's name (default ``<name>_plant``).

    Returns
    -------
    control.NonlinearIOSystem
        Outputs and states are the plant states, named as in the spec.
    """
    _control()  # python-control first: without it nothing else runs
    h = None if dt is None else _positive_dt(dt)
    rv = art.resolve(None, scenario, overrides)
    if h is not None and scenario is not None:
        _one_plant_step(rv, "plant_iosys")
    return _plant_system(art, h, scenario, rv, name or f"{art.name}_plant")


def _controller_system(art: Artifacts, rv: Resolved, name: str) -> Any:
    ct = _control()
    entry = art.law_entry(rv.law)
    dt = float(rv.scenario.dt)
    f = _Evaluate(art.controller_for(rv.law), {2: np.array(rv.p, float), 3: np.array([dt])})

    def updfcn(t: float, xc: np.ndarray, y: np.ndarray, params: Any) -> np.ndarray:
        return f(y, xc)[1]

    def outfcn(t: float, xc: np.ndarray, y: np.ndarray, params: Any) -> np.ndarray:
        return f(y, xc)[0]

    return ct.NonlinearIOSystem(
        updfcn,
        outfcn,
        inputs=list(art.manifest.states),
        outputs=list(art.manifest["inputs"]),
        states=list(entry["controller_state"]),
        dt=dt,
        name=name,
    )


def controller_iosys(  # noqa: PLR0913  the public signature of docs/interop.md: art, law, scenario, overrides as closed_loop_iosys takes them, force and name keyword-only
    art: Artifacts,
    law: str | None = None,
    scenario: str | None = None,
    overrides: dict[str, Any] | None = None,
    *,
    force: bool = False,
    name: str | None = None,
) -> Any:
    """The compiled controller of ``law`` as a discrete-time :class:`control.NonlinearIOSystem`.

    Parameters
    ----------
    art : Artifacts
        From :func:`smcgen.load_artifacts`.
    law, scenario : str, optional
        Default: the spec's law and its default scenario, whose ``dt`` is the sample time.
    overrides : dict, optional
        Values by the spec's keys (``mu``, ``F``, ``scenario.dt``, ...), checked by the gate
        (:meth:`~smcgen.runtime.loader.Artifacts.resolve`): the spec's rules, the design checks with the
        new numbers (refused unless ``force``), P re-solved from (3).
    name : str, optional
        The system's name (default ``<name>_controller_<law>``).

    Returns
    -------
    control.NonlinearIOSystem
        Inputs: the measured states (the spec's state names); outputs: u (the spec's input
        names); states: the law's controller state.  Its initial state is
        ``art.initial_controller_state(law, overrides, scenario=scenario)`` (``barrier``: mode 1).
    """
    _control()  # python-control first: without it nothing else runs
    rv = art.resolve(law, scenario, overrides, force=force)
    return _controller_system(art, rv, name or f"{art.name}_controller_{rv.law}")


def closed_loop_iosys(
    art: Artifacts,
    law: str | None = None,
    scenario: str | None = None,
    overrides: dict[str, Any] | None = None,
    *,
    force: bool = False,
) -> tuple[Any, np.ndarray]:
    """The discrete-time closed loop of CONTRACT.md section 3 built with :func:`control.interconnect`.

    The discretized plant with the scenario's disturbance built in (:func:`plant_iosys` with the
    scenario's ``dt``) and the controller (:func:`controller_iosys`), both with the numbers of one
    :meth:`~smcgen.runtime.loader.Artifacts.resolve`.  No external inputs; the outputs are the plant
    states, named as in the spec.  Measurement noise is left out (a scenario with a noise table
    gives a warning): on a noise-free scenario
    ``control.input_output_response(sys, T, 0, x0).outputs[:, k]`` with ``T = dt * arange(N + 1)``
    is x_k of :func:`smcgen.engines.simulator.simulate`.

    Returns
    -------
    (control.InterconnectedSystem, numpy.ndarray)
        The system (subsystems ``plant`` and ``controller``; states ``plant_<state>`` then
        ``controller_<state>``) and its initial state: the scenario's x0 and the law's xc_0.
    """
    ct = _control()
    rv = art.resolve(law, scenario, overrides, force=force)
    sc = rv.scenario
    _one_plant_step(rv, "closed_loop_iosys")
    _no_actuator_limits(rv, "closed_loop_iosys")
    if sc.noise is not None:
        warnings.warn(
            f"scenario {sc.name!r} has measurement noise; the python-control closed loop leaves it out",
            SmcgenWarning,
            stacklevel=2,
        )
    dt = float(sc.dt)
    plant = _plant_system(art, dt, sc.name, rv, "plant")
    ctrl = _controller_system(art, rv, "controller")
    states = list(art.manifest.states)
    sys = ct.interconnect(
        [plant, ctrl],
        inplist=[],
        outlist=states,
        outputs=states,
        name=f"{art.name}_closed_loop_{rv.law}",
    )
    # CONTRACT.md 5.8: the delay line (zeros: u = 0 before the first D samples) and a_0 = 0 after x0
    z0 = np.zeros(sc.delay * art.m + (art.m if sc.actuator_tau is not None else 0))
    x0 = np.concatenate([np.asarray(sc.x0, float), z0, np.asarray(rv.xc0, float)])
    return sys, x0
