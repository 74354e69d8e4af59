"""smcgen.control (python-control systems) and the CasADi / NumPy boundary of Artifacts (issue 13, CONTRACT.md 5.6).

- ``closed_loop_iosys`` run by python-control's own ``input_output_response`` reproduces
  ``simulate`` to 1e-9 relative (measured: exactly) on the paper plant and on coupled4
  (n = 4, m = 2, B != I), for several laws, with overrides;
- the discretized plant, the continuous plant and the controller systems are what they say;
- ``Artifacts.casadi_function`` differentiates: ``casadi.jacobian`` of u w.r.t. y with tanh
  switching equals central finite differences of the compiled controller;
- ``Artifacts.controller_numpy`` gives simulate's u_k and log from its x_k;
- python-control is imported only when smcgen.control's functions run, never by the runtime;
- the Python blocks of docs/interop.md run as written.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from conftest import ROOT, needs_cc, shared_artifacts
from smcgen.core.errors import CodegenError, SmcgenWarning, SpecError
from smcgen.engines.simulator import simulate

pytestmark = needs_cc

COUPLED4 = Path(__file__).resolve().parent / "specs" / "coupled4.toml"
REL = 1e-9


@pytest.fixture(scope="module")
def c4_artifacts(tmp_path_factory):
    return shared_artifacts(tmp_path_factory, COUPLED4)  # once per session (conftest)


@pytest.fixture(params=["paper", "coupled4"])
def any_artifacts(request, paper_artifacts, c4_artifacts):
    return paper_artifacts if request.param == "paper" else c4_artifacts


def _python_control_run(art, law, scenario, overrides):
    import control as ct

    from smcgen.control import closed_loop_iosys

    sys_, x0 = closed_loop_iosys(art, law, scenario, overrides)
    res = simulate(art, scenario, law, overrides=overrides)
    T = res.dt * np.arange(len(res.t) + 1)
    out = ct.input_output_response(sys_, T, 0, x0)
    return out, res


# ---------------------------------------------------------------------------- the closed loop


@pytest.mark.parametrize(
    ("which", "law", "scenario", "overrides"),
    [
        ("paper", "adaptive", "nominal", {"scenario.t_final": 1.0}),
        ("paper", "super_twisting", "abrupt", {"scenario.t_final": 1.0}),
        ("paper", "barrier", "nominal", {"scenario.t_final": 0.6, "mu": 100}),
        ("paper", "reference", "nominal", {"scenario.t_final": 0.6}),
        ("coupled4", "adaptive", "nominal", {"scenario.t_final": 1.0}),
        (
            "coupled4",
            "super_twisting",
            "nominal",
            {"scenario.t_final": 1.0, "switching": "tanh", "boundary_layer": 0.02},
        ),
        ("coupled4", "fixed", "nominal", {"scenario.t_final": 0.8, "F": [[2, 0.4], [-2.5, 1.5]], "plant.k1": 0.7}),
    ],
)
def test_closed_loop_reproduces_simulate(paper_artifacts, c4_artifacts, which, law, scenario, overrides):
    art = paper_artifacts if which == "paper" else c4_artifacts
    out, res = _python_control_run(art, law, scenario, overrides)
    assert res.ok
    X = np.vstack([res.x, res.x_final])  # x_0 .. x_N
    Y = out.outputs.T
    assert Y.shape == X.shape
    err = np.abs(Y - X).max() / np.abs(X).max()
    assert err <= REL, (which, law, err)
    assert list(out.output_labels) == art.manifest.states


def test_closed_loop_structure(paper_artifacts):
    from smcgen.control import closed_loop_iosys

    art = paper_artifacts
    sys_, x0 = closed_loop_iosys(art, "adaptive")
    assert sys_.ninputs == 0
    assert sys_.output_labels == ["x", "y", "z"]
    assert sys_.state_labels == ["plant_x", "plant_y", "plant_z", "controller_I1", "controller_v_a", "controller_mode"]
    assert sys_.dt == art.scenario()["dt"]
    np.testing.assert_array_equal(x0, [0.4, 0.2, 0.2, 0.0, 0.2, 0.0])
    _, x0b = closed_loop_iosys(art, "barrier")
    assert x0b[-1] == 1.0  # barrier: mode_0 = 1


def test_closed_loop_warns_that_noise_is_left_out(paper_artifacts):
    from smcgen.control import closed_loop_iosys

    with pytest.warns(SmcgenWarning, match="measurement noise"):
        closed_loop_iosys(paper_artifacts, "adaptive", "noise")


def test_closed_loop_goes_through_the_gate(paper_artifacts):
    from smcgen.control import closed_loop_iosys, controller_iosys
    from smcgen.core.errors import VerificationError

    with pytest.raises(VerificationError, match="closed_loop_hurwitz"):
        closed_loop_iosys(paper_artifacts, "adaptive", overrides={"F": [[1, -3]]})
    with pytest.raises(SpecError, match="mu"):
        controller_iosys(paper_artifacts, "adaptive", overrides={"mu": -1})
    sys_ = controller_iosys(paper_artifacts, "adaptive", overrides={"scenario.dt": 0.002})
    assert sys_.dt == 0.002


# ---------------------------------------------------------------------------- the parts


def test_controller_system(c4_artifacts):
    from smcgen.control import controller_iosys

    art = c4_artifacts
    c = controller_iosys(art, "super_twisting")
    assert c.input_labels == ["q1", "q2", "p1", "p2"]
    assert c.output_labels == ["u1", "u2"]
    assert c.state_labels == art.law_entry("super_twisting")["controller_state"] == ["z1", "z2"]
    assert c.dt == 0.001
    rv = art.resolve("super_twisting")
    y, xc = np.array([0.1, -0.2, 0.3, 0.05]), np.array([0.01, -0.02])
    u, xc_next, _ = art.controller("super_twisting")(y, xc, rv.p, 0.001)
    np.testing.assert_array_equal(c._out(0.0, xc, y), np.asarray(u).ravel())
    np.testing.assert_array_equal(c._rhs(0.0, xc, y), np.asarray(xc_next).ravel())


def test_continuous_plant(c4_artifacts):
    import control as ct

    from smcgen.control import controller_iosys, plant_iosys

    art = c4_artifacts
    plant = plant_iosys(art)
    assert ct.isctime(plant, strict=True)
    assert plant.input_labels == ["u1", "u2", "w1", "w2"]
    assert plant.output_labels == plant.state_labels == ["q1", "q2", "p1", "p2"]
    p = art.resolve().p
    x, u, w = np.array([0.1, -0.2, 0.3, 0.05]), np.array([0.5, -1.0]), np.array([0.02, 0.03])
    np.testing.assert_array_equal(
        plant._rhs(0.3, x, np.r_[u, w]), np.asarray(art.function("coupled4_rhs")(x, u, w, p)).ravel()
    )
    # with a scenario the disturbance is built in: u is the only input
    ps = plant_iosys(art, scenario="nominal")
    assert ps.input_labels == ["u1", "u2"]
    wt = np.asarray(art.function("coupled4_w_nominal")(0.3, art.theta)).ravel()
    np.testing.assert_array_equal(ps._rhs(0.3, x, u), plant._rhs(0.3, x, np.r_[u, wt]))
    # a plant parameter override reaches the plant
    pk = plant_iosys(art, overrides={"plant.k1": 2.0})
    assert not np.array_equal(pk._rhs(0.0, x, np.r_[u, w]), plant._rhs(0.0, x, np.r_[u, w]))
    # python-control cannot connect a continuous plant to a discrete controller (docs/interop.md says so)
    with pytest.raises(ValueError, match="incompatible timebases"):
        ct.interconnect([ps, controller_iosys(art)], inplist=[], outlist=art.manifest.states)


def test_discretized_plant_is_one_rk4_step(c4_artifacts):
    from smcgen.control import plant_iosys

    art = c4_artifacts
    dt = 0.01
    plant = plant_iosys(art, dt)
    assert plant.dt == dt and plant.input_labels == ["u1", "u2", "w1", "w2"]
    p = art.resolve().p
    rhs = art.numpy_function("rhs")
    x, u, w = np.array([0.1, -0.2, 0.3, 0.05]), np.array([0.5, -1.0]), np.array([0.02, 0.03])
    k1 = rhs(x, u, w, p)
    k2 = rhs(x + dt / 2 * k1, u, w, p)
    k3 = rhs(x + dt / 2 * k2, u, w, p)
    k4 = rhs(x + dt * k3, u, w, p)
    expected = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)  # w held over the sample without a scenario
    np.testing.assert_allclose(plant._rhs(0.0, x, np.r_[u, w]), expected, rtol=1e-14, atol=1e-15)
    # with the scenario: the stage times k dt, (k + 1/2) dt, (k + 1) dt from the index k = round(t / dt)
    ps = plant_iosys(art, dt, "nominal")
    fw0 = art.numpy_function("w_nominal")  # w(t, theta): theta the plant parameters
    fw = lambda t: fw0(t, art.theta)  # noqa: E731
    k = 37
    w0, wh, w1 = fw(k * dt), fw((k + 0.5) * dt), fw((k + 1) * dt)
    k1 = rhs(x, u, w0, p)
    k2 = rhs(x + dt / 2 * k1, u, wh, p)
    k3 = rhs(x + dt / 2 * k2, u, wh, p)
    k4 = rhs(x + dt * k3, u, w1, p)
    expected = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    np.testing.assert_allclose(ps._rhs(k * dt * (1 + 1e-13), x, u), expected, rtol=1e-14, atol=1e-15)
    with pytest.raises(SpecError, match="dt"):
        plant_iosys(art, -1.0)


def test_python_control_is_imported_lazily(tmp_path, paper_artifacts):
    code = (
        "import sys\n"
        "import numpy as np\n"
        "import smcgen.control\n"
        "from smcgen.runtime.loader import load_artifacts\n"
        "from smcgen.engines.simulator import simulate\n"
        f"art = load_artifacts({str(paper_artifacts.folder)!r})\n"
        "ctrl = art.controller_numpy('adaptive')\n"
        "u = ctrl(np.array([0.4, 0.2, 0.2]))\n"
        "f = art.casadi_function('controller_adaptive')\n"
        "J = art.numpy_function('blocks')(np.zeros(3), art.resolve().p)\n"
        "res = simulate(art, 'nominal', overrides={'scenario.t_final': 0.1})\n"
        "bad = [m for m in sys.modules if m.split('.')[0] in ('sympy', 'control', 'mpmath')]\n"
        "assert not bad, bad\n"
        "smcgen.control.controller_iosys(art)\n"
        "assert 'control' in sys.modules\n"
        "print('lazy')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path, check=False)
    assert out.returncode == 0, out.stderr
    assert "lazy" in out.stdout


# ---------------------------------------------------------------------------- CasADi and NumPy


@pytest.mark.parametrize("mode", [0.0, 1.0])
def test_casadi_jacobian_matches_finite_differences(any_artifacts, mode):
    """d u / d y of the adaptive controller with tanh switching: CasADi's AD against central differences."""
    art = any_artifacts
    rv = art.resolve("adaptive", overrides={"switching": "tanh", "boundary_layer": 0.5})
    f = art.casadi_function("controller_adaptive")  # SX, differentiable
    assert isinstance(f, ca.Function) and f.is_a("SXFunction")
    n, m = art.n, art.m
    y = ca.SX.sym("y", n)
    compiled = art.casadi_function("controller_adaptive", differentiable=False)
    assert compiled is art.function(f"{art.name}_controller_adaptive")
    y0 = 0.5 * np.asarray(art.scenario()["x0"], float)
    xc = np.array(rv.xc0, float)
    xc[-1] = mode
    s0 = np.asarray(compiled(y0, xc, rv.p, 0.001)[2]).ravel()[m : 2 * m]
    omega = rv.values["omega"]
    xc[:m] = (0.1 - s0) / omega  # sigma = s + omega I = 0.1 per channel: inside the band of the barrier (24)
    sigma = np.asarray(compiled(y0, xc, rv.p, 0.001)[2]).ravel()[2 * m : 3 * m]
    np.testing.assert_allclose(sigma, 0.1)
    u = f(y, xc, rv.p, 0.001)[0]
    J = ca.Function("J", [y], [ca.jacobian(u, y)])
    Jad = np.asarray(J(y0))
    h = 1e-6
    Jfd = np.empty((m, n))
    for j in range(n):
        e = np.zeros(n)
        e[j] = h
        up = np.asarray(compiled(y0 + e, xc, rv.p, 0.001)[0]).ravel()
        um = np.asarray(compiled(y0 - e, xc, rv.p, 0.001)[0]).ravel()
        Jfd[:, j] = (up - um) / (2 * h)
    assert np.all(np.isfinite(Jad))
    np.testing.assert_allclose(Jad, Jfd, rtol=1e-6, atol=1e-6 * np.abs(Jfd).max())


def test_casadi_function_names(paper_artifacts):
    art = paper_artifacts
    assert art.casadi_function("rhs").name() == "plasma_torch_rhs"
    assert art.casadi_function("plasma_torch_step_fixed").name() == "plasma_torch_step_fixed"
    with pytest.raises(CodegenError, match=r"no function .controller_barrier.*plasma_torch_controller_adaptive"):
        art.casadi_function("controller_barrier")


def test_numpy_function(paper_artifacts):
    art = paper_artifacts
    p = art.resolve().p
    xdot = art.numpy_function("rhs")([0.4, 0.2, 0.2], [1.0], [0.0], p)
    assert isinstance(xdot, np.ndarray) and xdot.shape == (3,)
    A11, A12, B = art.numpy_function("blocks")(np.zeros(3), p)
    assert A11.shape == (2, 2) and A12.shape == (2, 1) and B.shape == (1, 1)
    with pytest.raises(SpecError, match="expected 4 arguments"):
        art.numpy_function("rhs")([0.4, 0.2, 0.2])


@pytest.mark.parametrize("law", ["adaptive", "super_twisting"])
def test_controller_numpy_gives_simulates_u(c4_artifacts, law):
    art = c4_artifacts
    ov = {"scenario.t_final": 0.5}
    res = simulate(art, "nominal", law, overrides=ov)
    ctrl = art.controller_numpy(law, "nominal", ov)
    assert ctrl.dt == res.dt and ctrl.k == 0 and ctrl.log is None
    for _ in range(2):  # and again after reset()
        U = np.array([ctrl(x) for x in res.x])
        np.testing.assert_array_equal(U, res.u)
        np.testing.assert_array_equal(ctrl.log["sigma"], res.sigma[-1])
        assert ctrl.log["vhat"] == res.vhat[-1] and ctrl.log["mode"] == res.mode[-1]
        assert ctrl.k == len(res.x)
        ctrl.reset()
    with pytest.raises(SpecError, match="4 states"):
        ctrl(np.zeros(3))


# ---------------------------------------------------------------------------- docs/interop.md


def test_interop_doc_examples_run(paper_artifacts):
    text = (ROOT / "docs" / "interop.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    assert len(blocks) >= 3
    namespace = {"ART": paper_artifacts}
    for block in blocks:
        code = block.replace('smcgen.load_artifacts("generated/plasma_torch")', "ART")
        exec(compile(code, "docs/interop.md", "exec"), namespace)
    assert namespace["resp"].outputs.shape == (3, 1001)


def test_plant_substeps_are_refused_not_run_differently(paper_artifacts):
    from smcgen.control import closed_loop_iosys, plant_iosys

    ov = {"scenario.plant_substeps": 2}
    try:
        paper_artifacts.resolve("adaptive", "nominal", ov)
    except SpecError as exc:  # a tree without CONTRACT.md 5.5: the key is unknown to the gate
        pytest.skip(f"plant_substeps is not a key here: {exc}")
    with pytest.raises(SpecError, match="plant_substeps = 2"):
        closed_loop_iosys(paper_artifacts, "adaptive", "nominal", ov)
    with pytest.raises(SpecError, match="plant_substeps = 2"):
        plant_iosys(paper_artifacts, 0.001, "nominal", ov)
    plant_iosys(paper_artifacts, None, "nominal", ov)  # continuous time: nothing to refuse


def test_actuator_limits_are_refused_not_run_differently(paper_artifacts):
    from smcgen.control import closed_loop_iosys

    ov = {"scenario.u_max": [300.0]}
    try:
        paper_artifacts.resolve("adaptive", "nominal", ov)
    except SpecError as exc:  # a tree without CONTRACT.md 5.3: the key is unknown to the gate
        pytest.skip(f"u_max is not a key here: {exc}")
    with pytest.raises(SpecError, match=r"actuator limits \(u_max\)"):
        closed_loop_iosys(paper_artifacts, "adaptive", "nominal", ov)
