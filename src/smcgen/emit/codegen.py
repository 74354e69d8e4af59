"""From a :class:`~smcgen.derivation.design.Design` to CasADi functions, C code and a manifest.

Emitted per law ``L`` that owns functions (:mod:`smcgen.laws`: ``fixed``, ``adaptive``, which
``barrier`` also runs, ``reference`` and ``super_twisting`` where the spec has their tables)::

    <name>_controller_L(y[n], xc[nc], p[np], dt) -> (u[m], xc_next[nc], log[3m+4])
    <name>_step_L(x[n], xc[nc], p[np], w[3m], nz[n], dt) -> (x_next[n], xc_next[nc], log[3m+4])

``log = [u, s, sigma, vhat, mode, guard, switched]``; ``w`` holds the disturbance
at t_k, t_k + dt/2 and t_k + dt; ``nz`` is the measurement noise n_k.  The step
is CONTRACT.md section 3 exactly: controller at y = x + n, one RK4 step of the
plant with u held.  Also ``<name>_rhs(x, u, w, p)`` (the plant), ``<name>_blocks(x, p)``
(A11, A12 and B of (1)-(2) for the runtime's design checks, :mod:`smcgen.runtime.gate`) and
``<name>_w_<scenario>(t, theta)`` (each scenario's disturbance, theta the plant parameters).
The controller state layout of each law is its own (``Law.state_names``), recorded in the manifest.
"""

from __future__ import annotations

import hashlib
import tempfile
from pathlib import Path
from typing import Any, cast

import casadi as ca
import sympy as sp

from ..artifacts.cache import COMPILE_FLAGS, compiler_command
from ..artifacts.manifest import FORMAT, Manifest, key_order
from ..artifacts.writer import write_rendered
from ..core._hashing import GENERATOR_VERSION, json_safe
from ..core.errors import CodegenError
from ..derivation.design import Design
from ..laws import REGISTRY, log_fields
from ..model.to_casadi import to_casadi

__all__ = ["build_functions", "manifest_for", "render_artifacts", "write_artifacts"]


def _param_memo(design: Design, p: ca.SX) -> dict[sp.Basic, Any]:
    memo: dict[sp.Basic, Any] = {}
    k = 0
    for par in design.params:
        for s in par.symbols:
            memo[s] = p[k]
            k += 1
    return memo


def n_params(design: Design) -> int:
    return sum(len(par.symbols) for par in design.params)


def _convert(exprs: sp.Matrix | list[Any], memo: dict[sp.Basic, Any]) -> ca.SX:
    return cast(ca.SX, ca.vertcat(*[to_casadi(e, memo) for e in exprs]))


def _matrix(M: sp.Matrix, memo: dict[sp.Basic, Any]) -> ca.SX:
    rows, cols = M.shape
    return cast(ca.SX, ca.vertcat(*[ca.horzcat(*[to_casadi(M[i, j], memo) for j in range(cols)]) for i in range(rows)]))


#: the generated controllers of a plant with B(x) fail (u = NaN) where rcond_1(B(y)) is below this (CONTRACT.md 5.4)
RCOND_MIN = 1e-12


def _singular_guard(u: ca.SX, design: Design, memo: dict[sp.Basic, Any]) -> ca.SX:
    """u, or NaN where the input gain B(y) is singular: rcond in the 1-norm, 1 / (|B|_1 |B^-1|_1) < 1e-12.

    Only for a B that depends on the states (``design.B_inv``); the simulator then reports the sample.
    """
    if design.B_inv is None:
        return u
    B, Bi = _matrix(design.rf.B, memo), _matrix(design.B_inv, memo)
    rcond = 1 / (ca.mmax(ca.sum1(ca.fabs(B))) * ca.mmax(ca.sum1(ca.fabs(Bi))))
    ok = rcond >= RCOND_MIN
    return ca.vertcat(*[ca.if_else(ok, u[i], ca.SX(float("nan"))) for i in range(u.shape[0])])


def _states_of(design: Design, x: ca.SX, p: ca.SX) -> list[Any]:
    """The design's state symbols in terms of the functions' input ``x``: ``x`` itself, or with
    ``plant.output`` (CONTRACT.md 5.10) z = T(x) of the physical measurement, computed in the function."""
    nf = design.spec.normal
    if nf is None:
        return list(ca.vertsplit(x))
    memo = _param_memo(design, p)
    memo.update(zip(nf.physical.x, ca.vertsplit(x), strict=True))
    return [to_casadi(e, memo) for e in nf.T]


class _CasadiOps:
    """The operations :func:`smcgen.model.observer.differentiator_step` needs, CasADi's."""

    fabs = staticmethod(ca.fabs)
    sign = staticmethod(ca.sign)

    @staticmethod
    def pow(a: Any, q: float) -> Any:
        return a**q


def _estimate(design: Design, y: ca.SX, xo: ca.SX, p: ca.SX) -> list[Any]:
    """The estimates z-hat the law runs at (CONTRACT.md 5.10): ``xo = [zhat (n, the z-plant's state order),
    started]``; at started = 0 the estimate is (h(y), 0, ...) per output (:mod:`smcgen.model.observer`)."""
    from ..model.observer import chain_positions

    spec = design.spec
    nf, ob = spec.normal, spec.observer
    assert nf is not None and ob is not None
    n = design.n
    mp = _param_memo(design, p)
    mp.update(zip(nf.physical.x, ca.vertsplit(y), strict=True))
    zo, started = ca.vertsplit(xo[:n]), xo[n]
    est: list[Any] = list(zo)
    for i, chain in enumerate(chain_positions(nf.degrees)):
        f = to_casadi(ob.measured[i], mp)
        for j, k in enumerate(chain):
            est[k] = ca.if_else(started > 0.5, zo[k], f if j == 0 else ca.SX(0.0))
    return est


def _observer_next(design: Design, y_p_dt: tuple[ca.SX, ca.SX, ca.SX], est: list[Any], u: ca.SX) -> ca.SX:
    """The differentiator's next state ``[zhat_next, 1]`` from the estimates and h(y_k) (:mod:`smcgen.model.observer`);
    kind ``levant_input`` adds the model's part of h^(r) at the estimate with the commanded u.  ``y_p_dt``: the
    controller's inputs y, p and dt."""
    from ..model.observer import Differentiator, chain_positions, differentiator_step

    y, p, dt = y_p_dt
    spec = design.spec
    nf, ob = spec.normal, spec.observer
    assert nf is not None and ob is not None
    mp = _param_memo(design, p)
    mp.update(zip(nf.physical.x, ca.vertsplit(y), strict=True))
    mk = _param_memo(design, p)
    mk.update(zip(spec.plant.x, est, strict=True))
    mk.update(zip(spec.plant.u, ca.vertsplit(u), strict=True))
    mk.update(dict.fromkeys(spec.plant.w, ca.SX(0.0)))
    nxt: list[Any] = list(est)
    for i, chain in enumerate(chain_positions(nf.degrees)):
        f = to_casadi(ob.measured[i], mp)
        known = to_casadi(spec.plant.dynamics[chain[-1]], mk) if ob.kind == "levant_input" else None
        diff = Differentiator(ob.L[i], dt, _CasadiOps)
        for k, v in zip(chain, differentiator_step([est[k] for k in chain], f, diff, known), strict=True):
            nxt[k] = v
    return ca.vertcat(*nxt, ca.SX(1.0))


def build_functions(design: Design) -> dict[str, ca.Function]:
    """Every CasADi function of the artifact set, keyed by its name."""
    spec = design.spec
    out: dict[str, ca.Function] = {}
    rhs = _plant_functions(design, out)
    for law, exprs in design.laws.items():
        ctrl = _controller(design, law, exprs)
        out[ctrl.name()] = ctrl
        step = _step(design, law, ctrl, rhs)
        out[step.name()] = step
    tr = design.tracking
    if tr is not None:  # CONTRACT.md 5.2: the laws in the error coordinates, ref = [x_r (n), d/dt x2r (m)]
        for law, exprs in tr.laws.items():
            ctrl = _tracking_controller(design, law, exprs)
            out[ctrl.name()] = ctrl
    tsym = ca.SX.sym("t")
    theta = ca.SX.sym("theta", len(spec.plant.theta))
    for sname, scen in spec.scenarios.items():
        _scenario_functions(design, sname, scen, (tsym, theta), out)
    return out


def _plant_functions(design: Design, out: dict[str, ca.Function]) -> ca.Function:
    """The plant's functions into ``out``: its right-hand side (returned), z = T(x) with ``plant.output`` and the
    blocks of (1)-(2)."""
    spec = design.spec
    name, n, m = spec.name, design.n, design.m
    npar = n_params(design)
    # the plant (34)-style ODE exactly as written in the spec (with plant.output: the physical plant, 5.10)
    plant = spec.plant if spec.normal is None else spec.normal.physical
    xs, us, ws, ps = ca.SX.sym("x", n), ca.SX.sym("u", m), ca.SX.sym("w", m), ca.SX.sym("p", npar)
    memo = _param_memo(design, ps)
    memo.update(zip(plant.x, ca.vertsplit(xs)))
    memo.update(zip(plant.u, ca.vertsplit(us)))
    memo.update(zip(plant.w, ca.vertsplit(ws)))
    rhs = ca.Function(
        f"{name}_rhs", [xs, us, ws, ps], [_convert(list(plant.dynamics), memo)], ["x", "u", "w", "p"], ["xdot"]
    )
    out[rhs.name()] = rhs
    if spec.normal is not None:  # z = T(x): the coordinates of the outputs (CONTRACT.md 5.10)
        xz, th = ca.SX.sym("x", n), ca.SX.sym("theta", len(spec.plant.theta))
        mz: dict[sp.Basic, Any] = dict(zip(spec.plant.theta, ca.vertsplit(th), strict=True))
        mz.update(zip(plant.x, ca.vertsplit(xz), strict=True))
        zx = _convert(list(spec.normal.T), mz)
        out[f"{name}_normal_form"] = ca.Function(f"{name}_normal_form", [xz, th], [zx], ["x", "theta"], ["z"])

    # the blocks of (1)-(2) as functions of p (and B of x): the runtime's design checks (smcgen.runtime.gate)
    xb, pb = ca.SX.sym("x", n), ca.SX.sym("p", npar)
    memo = _param_memo(design, pb)
    memo.update(zip(spec.plant.x, _states_of(design, xb, pb), strict=True))
    blocks = ca.Function(
        f"{name}_blocks",
        [xb, pb],
        [_matrix(design.rf.A11, memo), _matrix(design.rf.A12, memo), _matrix(design.rf.B, memo)],
        ["x", "p"],
        ["A11", "A12", "B"],
    )
    out[blocks.name()] = blocks
    return rhs


def _log(exprs: dict[str, Any], u: ca.SX, memo: dict[sp.Basic, Any]) -> ca.SX:
    """The log of section 3: [u, s, sigma, vhat, mode, guard, switched]."""
    return ca.vertcat(
        u,
        _convert(exprs["s"], memo),
        _convert(exprs["sigma"], memo),
        to_casadi(exprs["vhat"], memo),
        to_casadi(exprs["mode"], memo),
        to_casadi(exprs["guard"], memo),
        to_casadi(exprs["switched"], memo),
    )


def _controller(design: Design, law: str, exprs: dict[str, Any]) -> ca.Function:
    """``<name>_controller_<law>(y, xc, p, dt) -> (u, xc_next, log)``; with ``[observer]`` the law runs at the
    estimates, which the log gains and the controller state carries (CONTRACT.md 5.10)."""
    spec = design.spec
    n, npar = design.n, n_params(design)
    state = list(exprs["state"])
    nc = len(state)
    nobs = 0 if spec.observer is None else n + 1  # CONTRACT.md 5.10: the estimates and the flag started
    y, xc, p, dt = ca.SX.sym("y", n), ca.SX.sym("xc", nc + nobs), ca.SX.sym("p", npar), ca.SX.sym("dt")
    memo = _param_memo(design, p)
    if spec.observer is None:
        memo.update(zip(spec.plant.x, _states_of(design, y, p), strict=True))
    else:
        est = _estimate(design, y, xc[nc:], p)
        memo.update(zip(spec.plant.x, est, strict=True))
    memo[design.dt] = dt
    memo.update(zip(state, ca.vertsplit(xc[:nc]) if nobs else ca.vertsplit(xc), strict=True))
    u = _singular_guard(_convert(exprs["u"], memo), design, memo)
    log = _log(exprs, u, memo)
    xc_next = _convert(exprs["state_next"], memo)
    if nobs:  # the log gains the estimates the law ran at, the state the differentiator's next
        log = ca.vertcat(log, *est)
        xc_next = ca.vertcat(xc_next, _observer_next(design, (y, p, dt), est, u))
    return ca.Function(
        f"{spec.name}_controller_{law}",
        [y, xc, p, dt],
        [u, xc_next, log],
        ["y", "xc", "p", "dt"],
        ["u", "xc_next", "log"],
    )


def _step(design: Design, law: str, ctrl: ca.Function, rhs: ca.Function) -> ca.Function:
    """``<name>_step_<law>(x, xc, p, w, nz, dt)``: CONTRACT.md section 3, the controller at y = x + n, then one
    RK4 step of the plant with u held."""
    n, m = design.n, design.m
    xc, p, dt = ctrl.sx_in(1), ctrl.sx_in(2), ctrl.sx_in(3)
    x, w3, nz = ca.SX.sym("x", n), ca.SX.sym("w", 3 * m), ca.SX.sym("nz", n)
    uk, xck, logk = ctrl(x + nz, xc, p, dt)
    w0, wh, w1 = w3[:m], w3[m : 2 * m], w3[2 * m :]
    k1 = rhs(x, uk, w0, p)
    k2 = rhs(x + dt / 2 * k1, uk, wh, p)
    k3 = rhs(x + dt / 2 * k2, uk, wh, p)
    k4 = rhs(x + dt * k3, uk, w1, p)
    x_next = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function(
        f"{design.spec.name}_step_{law}",
        [x, xc, p, w3, nz, dt],
        [x_next, xck, logk],
        ["x", "xc", "p", "w", "nz", "dt"],
        ["x_next", "xc_next", "log"],
    )


def _tracking_controller(design: Design, law: str, exprs: dict[str, Any]) -> ca.Function:
    """``<name>_controller_<law>_track(y, xc, p, dt, ref)``: the law in the error coordinates e = y - x_r (5.2)."""
    spec, tr = design.spec, design.tracking
    assert tr is not None
    n, m, npar = design.n, design.m, n_params(design)
    state = list(exprs["state"])
    nc = len(state)
    y, xc, p, dt = ca.SX.sym("y", n), ca.SX.sym("xc", nc), ca.SX.sym("p", npar), ca.SX.sym("dt")
    ref = ca.SX.sym("ref", n + m)
    memo = _param_memo(design, p)
    ys, rs = ca.vertsplit(y), ca.vertsplit(ref)
    memo.update(zip(spec.plant.x, ys, strict=True))
    memo.update(zip(tr.e, [ys[i] - rs[i] for i in range(n)], strict=True))
    memo.update(zip(tr.xr, rs[:n], strict=True))
    memo.update(zip(tr.x2r_dot, rs[n:], strict=True))
    memo[design.dt] = dt
    memo.update(zip(state, ca.vertsplit(xc), strict=True))
    u = _singular_guard(_convert(exprs["u"], memo), design, memo)
    log = _log(exprs, u, memo)
    return ca.Function(
        f"{spec.name}_controller_{law}_track",
        [y, xc, p, dt, ref],
        [u, _convert(exprs["state_next"], memo), log],
        ["y", "xc", "p", "dt", "ref"],
        ["u", "xc_next", "log"],
    )


def _scenario_functions(
    design: Design, sname: str, scen: Any, t_theta: tuple[ca.SX, ca.SX], out: dict[str, ca.Function]
) -> None:
    """A scenario's w(t) and, where it has one, its x_r(t) and d/dt x_r(t), both in the plant parameters
    (``t_theta``: the symbols t and theta all scenarios share) into ``out``."""
    spec, name = design.spec, design.spec.name
    tsym, theta = t_theta
    # w(t) in the plant parameters: an override of one (plant.k) changes the disturbance too
    memo = {design.t: tsym, **dict(zip(spec.plant.theta, ca.vertsplit(theta), strict=True))}
    wexpr = _convert(list(scen.disturbance), memo)
    fw = ca.Function(f"{name}_w_{sname}", [tsym, theta], [wexpr], ["t", "theta"], ["w"])
    out[fw.name()] = fw
    if scen.reference is not None:  # x_r(t) and d/dt x_r(t) in the plant parameters (re-checked on override)
        memo = {design.t: tsym, **dict(zip(spec.plant.theta, ca.vertsplit(theta), strict=True))}
        fr = ca.Function(
            f"{name}_ref_{sname}",
            [tsym, theta],
            [_convert(list(scen.reference.expressions), memo), _convert(list(scen.reference.derivative), memo)],
            ["t", "theta"],
            ["r", "rdot"],
        )
        out[fr.name()] = fr


def _parameter_table(design: Design) -> list[dict[str, Any]]:
    table, offset = [], 0
    for par in design.params:
        vals = [design.values.get(s) for s in par.symbols]
        table.append(
            {
                "name": par.name,
                "shape": list(par.shape),
                "symmetric": par.symmetric,
                "offset": offset,
                "size": len(par.symbols),
                "value": [None if v is None else float(v) for v in vals],
            }
        )
        offset += len(par.symbols)
    return table


def _normal_form_entry(design: Design) -> dict[str, Any]:
    """What the manifest says of ``plant.output`` (CONTRACT.md 5.10): the map z = T(x) and its function."""
    nf = design.spec.normal
    assert nf is not None
    return {
        "output": list(nf.output_text),
        "relative_degree": list(nf.degrees),
        "coordinates": list(nf.names),
        "map": [sp.sstr(e) for e in nf.T],
        "inverse": [sp.sstr(e) for e in nf.inverse],
        "function": f"{design.spec.name}_normal_form",
    }


def _observer_state(design: Design) -> list[str]:
    return [f"zhat_{v}" for v in design.spec.plant.states] + ["observer_started"]


def _observer_entry(design: Design) -> dict[str, Any]:
    """What the manifest says of ``[observer]`` (CONTRACT.md 5.10): the differentiator, its gains, the estimates."""
    from ..model.observer import chain_positions, gains

    ob, nf = design.spec.observer, design.spec.normal
    assert ob is not None and nf is not None
    return {
        "kind": ob.kind,
        "measured": list(ob.measured_text),
        "L": list(ob.L),
        "order": list(ob.orders),
        "gains": [list(gains(k)) for k in ob.orders],
        "chains": chain_positions(nf.degrees),
        "estimates": [f"est_{v}" for v in design.spec.plant.states],
        "state": _observer_state(design),
    }


def manifest_for(
    design: Design, files: dict[str, str], functions: dict[str, ca.Function], checks: list[dict[str, Any]], forced: bool
) -> dict[str, Any]:
    spec, c = design.spec, design.spec.controller
    # the runtime face of every law these functions run (smcgen.laws), in the registry's order
    laws = {name: REGISTRY[name].descriptor(design.m, spec.name) for name in design.law_names}
    if spec.observer is not None:  # CONTRACT.md 5.10: the differentiator's state follows the law's
        for entry in laws.values():
            entry["controller_state"] = [*entry["controller_state"], *_observer_state(design)]
    scenarios = {
        k: {
            "t_final": s.t_final,
            "dt": s.dt,
            "x0": list(s.x0),
            "disturbance": list(s.disturbance_text),
            "function": f"{spec.name}_w_{k}",
            "noise": None
            if s.noise is None
            else {"power": list(s.noise.power), "sample_time": s.noise.sample_time, "seed": s.noise.seed},
            **(
                {}
                if s.reference is None
                else {
                    "reference": {
                        "expressions": list(s.reference.text),
                        "function": f"{spec.name}_ref_{k}",
                        "zero": s.reference.zero,
                        "check": s.reference.check,
                        "equations": list(s.reference.equations),
                    }
                }
            ),
        }
        for k, s in spec.scenarios.items()
    }
    return {
        "format": FORMAT,
        "generator": GENERATOR_VERSION,
        "name": spec.name,
        "spec_hash": spec.hash,
        "versions": {"casadi": ca.CasadiMeta.version(), "sympy": sp.__version__},
        "compiler": {"command": compiler_command(), "flags": list(COMPILE_FLAGS)},
        "forced": forced,
        # the outcome only: residuals and details (rounding-level numbers) are `smcgen verify`'s
        "checks": [
            {k: c[k] for k in ("name", "equation", "kind", "status", "passed", "assumption") if k in c} for c in checks
        ],
        "states": list(spec.plant.states if spec.normal is None else spec.normal.physical.states),
        "inputs": list(spec.plant.inputs),
        "disturbances": list(spec.plant.disturbances),
        "n": design.n,
        "m": design.m,
        "law": c.law,
        **({"input_gain": "state-dependent"} if design.B_inv is not None else {}),  # CONTRACT.md 5.4
        **({} if spec.normal is None else {"normal_form": _normal_form_entry(design)}),  # CONTRACT.md 5.10
        **({} if spec.observer is None else {"observer": _observer_entry(design)}),
        "exponent": None if c.exponent is None else list(c.exponent),
        "laws": laws,
        "log_fields": log_fields(design.m) + ([] if spec.observer is None else [f"est_{v}" for v in spec.plant.states]),
        # the spec's content: the numbers every run starts from (smcgen.runtime.gate), and its scenarios' order
        "spec": spec.raw,
        "scenario_order": list(spec.scenarios),
        "spec_order": key_order(spec.raw),  # every table's keys in the file's order (issue 27: parameters)
        "default_scenario": spec.scenario().name,
        "parameters": _parameter_table(design),
        "lyapunov": {"P": design.lyap.P.tolist(), "Q": design.lyap.Q.tolist(), "source": design.lyap.source},
        "scenarios": scenarios,
        "files": files,
        "functions": {k: f.serialize() for k, f in sorted(functions.items())},
    }


def render_artifacts(
    design: Design, *, checks: list[dict[str, Any]] | None = None, forced: bool = False
) -> tuple[dict[str, bytes], Manifest]:
    """The generated files (name -> bytes) and the sealed manifest of ``design``, in memory."""
    funcs = build_functions(design)
    name = design.spec.name
    with tempfile.TemporaryDirectory(prefix="smcgen-cg-") as tmp:
        # static_aux: CasADi's helpers (casadi_sq, casadi_sign, ...) become static, so the
        # compiler can inline them in the -fPIC library (1.72 -> 1.47 ms per paper run)
        cg = ca.CodeGenerator(f"{name}.c", {"with_header": True, "static_aux": True})
        for f in funcs.values():
            cg.add(f)
        cg.generate(tmp + "/")
        produced = {p.name: p.read_bytes() for p in Path(tmp).iterdir()}
    if f"{name}.c" not in produced:
        raise CodegenError(f"CasADi's code generator did not write {name}.c")
    files = {fname: hashlib.sha256(produced[fname]).hexdigest() for fname in sorted(produced)}
    manifest = Manifest.seal(json_safe(manifest_for(design, files, funcs, checks or [], forced)))  # strict JSON
    return produced, manifest


def write_artifacts(
    design: Design, out_dir: str | Path, *, checks: list[dict[str, Any]] | None = None, forced: bool = False
) -> Path:
    """Emit C source, header and ``manifest.json`` into ``out_dir`` (atomically, file by file).

    The manifest is written last, so an interrupted run leaves artifacts that
    :func:`smcgen.runtime.loader.load_artifacts` sees as stale, never as valid.  The artifact set is
    then recorded as trusted in the cache (generated by this machine: docs/security.md).
    """
    produced, manifest = render_artifacts(design, checks=checks, forced=forced)
    return write_rendered(produced, manifest, out_dir)
