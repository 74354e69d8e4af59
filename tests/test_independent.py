"""Tests of the independent NumPy implementation (tests/independent.py) alone.

These do not need smcgen. They check the hand-written plants against their
spec files, the design equation (3), the discrete-time semantics of
CONTRACT.md section 3 and the closed-loop behaviour the paper claims.
"""

from __future__ import annotations

import ast
import math
import operator
import sys
import tomllib
from functools import cache
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from independent import design_P, lyapunov_P, noise_sequence, simulate, summarize
from plants import CASES, PAPER


@cache
def run(name: str, scenario: str, law: str, t_final: float | None = None, dt: float | None = None):
    case = CASES[name]
    scen = dict(case.scenarios[scenario])
    if t_final is not None:
        scen["t_final"] = t_final
    if dt is not None:
        scen["dt"] = dt
    return simulate(case.plant, case.ctrl, scen, law)


def x1norm(name: str, x: np.ndarray) -> np.ndarray:
    p = CASES[name].plant
    return np.linalg.norm(np.atleast_2d(x)[:, : p.n - p.m], axis=1)


# ---------------------------------------------------------------------------
# A tiny interpreter of the spec expression language (CONTRACT.md section 1),
# used only to check the hand-written plants against their TOML text. It walks
# the syntax tree and allows nothing but the documented constructs.
# ---------------------------------------------------------------------------

_BIN = {
    ast.Add: operator.add,
    ast.Sub: operator.sub,
    ast.Mult: operator.mul,
    ast.Div: operator.truediv,
    ast.Pow: operator.pow,
}
_CMP = {
    ast.Lt: operator.lt,
    ast.LtE: operator.le,
    ast.Gt: operator.gt,
    ast.GtE: operator.ge,
    ast.Eq: operator.eq,
    ast.NotEq: operator.ne,
}
_FUN = {
    "sin": math.sin,
    "cos": math.cos,
    "tan": math.tan,
    "exp": math.exp,
    "log": math.log,
    "sqrt": math.sqrt,
    "tanh": math.tanh,
    "abs": abs,
    "sign": lambda v: float(np.sign(v)),
    "min": min,
    "max": max,
}


def spec_eval(text: str, env: dict) -> float:
    def ev(node):
        if isinstance(node, ast.Expression):
            return ev(node.body)
        if isinstance(node, ast.Constant) and isinstance(node.value, (int, float)):
            return float(node.value)
        if isinstance(node, ast.Name):
            if node.id == "pi":
                return math.pi
            return env[node.id]
        if isinstance(node, ast.BinOp):
            return _BIN[type(node.op)](ev(node.left), ev(node.right))
        if isinstance(node, ast.UnaryOp):
            v = ev(node.operand)
            return {ast.USub: lambda: -v, ast.UAdd: lambda: v, ast.Not: lambda: not v}[type(node.op)]()
        if isinstance(node, ast.Compare):
            left = ev(node.left)
            for op, comp in zip(node.ops, node.comparators):
                right = ev(comp)
                if not _CMP[type(op)](left, right):
                    return False
                left = right
            return True
        if isinstance(node, ast.BoolOp):
            vals = [ev(v) for v in node.values]
            return all(vals) if isinstance(node.op, ast.And) else any(vals)
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name):
            if node.func.id == "ifelse":
                c, a, b = node.args
                return ev(a) if ev(c) else ev(b)
            return _FUN[node.func.id](*[ev(a) for a in node.args])
        raise ValueError(f"construct not allowed in a spec expression: {ast.dump(node)}")

    return ev(ast.parse(text, mode="eval"))


def load_spec(path: Path) -> dict:
    with open(path, "rb") as fh:
        return tomllib.load(fh)


# ---------------------------------------------------------------------------
# The hand-written plants
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("name", list(CASES))
def test_blocks_reproduce_the_ode(name):
    """(1)-(2) assembled from the hand-derived blocks equals the written ODE."""
    p = CASES[name].plant
    rng = np.random.default_rng(0)
    for _ in range(20):
        x = rng.normal(size=p.n)
        u = rng.normal(size=p.m)
        w = rng.normal(size=p.m)
        np.testing.assert_allclose(p.blocks_rhs(x, u, w), p.rhs(x, u, w), rtol=1e-13, atol=1e-13)


@pytest.mark.parametrize("name", list(CASES))
def test_f_is_the_purely_nonlinear_part(name):
    """CONTRACT.md section 2: f(0) = 0 and df/dx(0) = 0, B nonsingular."""
    p = CASES[name].plant
    assert np.all(p.f(np.zeros(p.n)) == 0)
    h = 1e-6
    for j in range(p.n):
        e = np.zeros(p.n)
        e[j] = h
        np.testing.assert_allclose((p.f(e) - p.f(-e)) / (2 * h), 0, atol=1e-9)
    assert abs(np.linalg.det(p.B)) > 1e-6


@pytest.mark.parametrize("name", list(CASES))
def test_hand_written_plant_matches_its_spec_text(name):
    """The ODE, controller numbers and scenarios of plants.py are the spec's."""
    case = CASES[name]
    spec = load_spec(case.spec)
    p = case.plant
    pl = spec["plant"]
    assert pl["states"] == p.states
    assert len(pl["inputs"]) == p.m and len(pl["disturbances"]) == p.m
    rng = np.random.default_rng(1)
    for _ in range(20):
        x, u, w = rng.normal(size=p.n), rng.normal(size=p.m), rng.normal(size=p.m)
        env = dict(pl.get("parameters", {}))
        env.update(zip(pl["states"], x))
        env.update(zip(pl["inputs"], u))
        env.update(zip(pl["disturbances"], w))
        spec_rhs = [spec_eval(e, env) for e in pl["dynamics"]]
        np.testing.assert_allclose(p.rhs(x, u, w), spec_rhs, rtol=1e-13, atol=1e-13)

    c = spec["controller"]
    for key, val in c.items():
        if key in ("reference", "super_twisting"):
            for rk, rv in val.items():
                np.testing.assert_array_equal(np.asarray(case.ctrl[key][rk], float), np.asarray(rv, float))
        elif isinstance(val, str):
            assert case.ctrl[key] == val, key
        else:
            np.testing.assert_array_equal(np.asarray(case.ctrl[key], float), np.asarray(val, float), err_msg=key)
    for key, val in case.ctrl.items():  # nothing in plants.py that the spec lacks
        if val is not None:
            assert key in c, key

    assert set(spec["scenario"]) == set(case.scenarios)
    for sname, sc in spec["scenario"].items():
        mine = case.scenarios[sname]
        assert sc["t_final"] == mine["t_final"] and sc["dt"] == mine["dt"]
        assert list(map(float, sc["x0"])) == list(map(float, mine["x0"]))
        assert sc.get("noise") == mine["noise"] or (
            {k: np.asarray(v, float).tolist() for k, v in sc["noise"].items()}
            == {k: np.asarray(v, float).tolist() for k, v in mine["noise"].items()}
        )
        ts = np.concatenate([np.arange(0, sc["t_final"], 0.0371), [1.2503, 5.0, 5.0005, 7.0, 10.0, 10.001]])
        for t in ts:
            want = [spec_eval(e, {"t": float(t)}) for e in sc["disturbance"]]
            np.testing.assert_allclose(mine["disturbance"](float(t)), want, rtol=1e-14, atol=1e-15)


# ---------------------------------------------------------------------------
# The design equation (3)
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("name", list(CASES))
def test_P_solves_the_lyapunov_equation(name):
    case = CASES[name]
    p = case.plant
    F = np.atleast_2d(case.ctrl["F"])
    Acl = p.A11 - p.A12 @ F
    assert np.all(np.linalg.eigvals(Acl).real < 0), "A11 - A12 F must be Hurwitz"
    # Assumption 1: (A11, A12) controllable
    k = p.n - p.m
    ctrb = np.hstack([np.linalg.matrix_power(p.A11, i) @ p.A12 for i in range(k)])
    assert np.linalg.matrix_rank(ctrb) == k
    P = design_P(p, case.ctrl)
    np.testing.assert_allclose(P, P.T, atol=1e-14)
    assert np.all(np.linalg.eigvalsh(P) > 0)
    Q = case.ctrl.get("Q")
    if Q is None:  # dcmotor: P given, (3) holds with Q = diag(2, 2.5)
        Q = np.diag([2.0, 2.5])
    np.testing.assert_allclose(Acl.T @ P + P @ Acl, -np.asarray(Q, float), atol=1e-12)


def test_lyapunov_solver_agrees_with_scipy():
    scipy_linalg = pytest.importorskip("scipy.linalg")
    rng = np.random.default_rng(2)
    for _ in range(5):
        A = rng.normal(size=(3, 3)) - 4 * np.eye(3)
        M = rng.normal(size=(3, 3))
        Q = M @ M.T + np.eye(3)
        want = scipy_linalg.solve_continuous_lyapunov(A.T, -Q)  # A^T P + P A = -Q
        np.testing.assert_allclose(lyapunov_P(A, Q), want, rtol=1e-10, atol=1e-12)


def test_paper_P():
    """For F = [5 5], Q = I, (3) gives P = [[1.1, 0.1], [0.1, 0.12]]; the printed
    P = [[0.6, -0.5], [-0.5, 0.6]] of section 4.2 does not solve (3)."""
    P = design_P(PAPER.plant, PAPER.ctrl)
    np.testing.assert_allclose(P, [[1.1, 0.1], [0.1, 0.12]], atol=1e-12)
    Acl = PAPER.plant.A11 - PAPER.plant.A12 @ np.array([[5.0, 5.0]])
    printed = np.array([[0.6, -0.5], [-0.5, 0.6]])
    assert not np.allclose(Acl.T @ printed + printed @ Acl, -np.eye(2), atol=0.1)


# ---------------------------------------------------------------------------
# Closed-loop behaviour
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("law", ["adaptive", "barrier", "fixed"])
def test_paper_nominal_converges(law):
    r = run("plasma_torch", "nominal", law, t_final=5.0)
    assert r["status"] == "ok"
    n1 = x1norm("plasma_torch", r["x"])
    assert x1norm("plasma_torch", r["x_final"])[0] < 0.01
    assert n1[-1] < 0.01
    assert np.all(np.abs(r["x"]) < 5)
    sm = summarize(r, PAPER.ctrl)
    assert sm["reach_time"] is not None and sm["reach_time"] < 0.05  # |sigma_0| ~ 3.2, rate >= mu = 150
    if law == "fixed":
        assert sm["switch_time"] is None and np.all(r["mode"] == 0) and np.all(r["vhat"] == 0.2)
    else:
        assert sm["switch_time"] is not None and sm["switch_time"] < 0.05
        assert np.all(r["mode"][r["t"] > sm["switch_time"]] == 1)  # stays in the barrier phase
        # after the switch the barrier gain stays small: |sigma| well inside epsilon
        assert sm["max_abs_sigma_after_switch"] < PAPER.ctrl["epsilon"]


def test_paper_barrier_law_engages_guard_at_start():
    """Law "barrier": mode_0 = 1 with |sigma_0| > epsilon, so "readapt" engages at k = 0."""
    r = run("plasma_torch", "nominal", "barrier", t_final=5.0)
    assert r["mode"][0] == 1 and r["guard"][0] and r["vhat"][0] == PAPER.ctrl["va0"]
    assert r["mode"][1] == 0
    assert summarize(r, PAPER.ctrl)["guard_episodes"] == 1


@pytest.mark.parametrize("name", ["plasma_torch", "coupled4", "pendulum", "dcmotor"])
def test_reaching_rate_is_first_order_in_dt(name):
    """In the reaching phase (sigma_{k+1} - sigma_k)/dt = -(vhat_k + mu) sgn(sigma_k) + w(t_k) + O(dt)."""
    case = CASES[name]
    mu = case.ctrl["mu"]
    errs = []
    for dt in (0.001, 0.0005):
        r = run(name, "nominal", "adaptive", t_final=0.1, dt=dt)
        sig = r["sigma"]
        nsig = np.linalg.norm(sig, axis=1)
        kr = np.flatnonzero(nsig <= case.ctrl["epsilon"])[0]  # reach sample
        ks = np.arange(kr)
        ks = ks[np.all(np.sign(sig[ks + 1]) == np.sign(sig[ks]), axis=1)]
        assert ks.size >= 10
        w = np.array([case.scenarios["nominal"]["disturbance"](r["t"][k]) for k in ks])
        pred = -(r["vhat"][ks] + mu)[:, None] * np.sign(sig[ks]) + w
        err = np.max(np.abs((sig[ks + 1] - sig[ks]) / dt - pred))
        assert err < 0.005 * (mu + np.max(r["vhat"][ks])) * (dt / 0.001)
        errs.append(err)
    assert 1.8 < errs[0] / errs[1] < 2.2  # O(dt), not O(1)


@pytest.mark.parametrize(
    "name,scenario,law,t_final",
    [
        ("coupled4", "nominal", "adaptive", None),
        ("coupled4", "nominal", "reference", None),
        ("pendulum", "nominal", "fixed", None),
        ("pendulum", "noisy", "fixed", None),
        ("pendulum", "nominal", "adaptive", None),
        ("dcmotor", "nominal", "adaptive", None),
        ("dcmotor", "nominal", "barrier", None),
        ("dcmotor", "noisy", "adaptive", None),
    ],
)
def test_own_plants_converge(name, scenario, law, t_final):
    case = CASES[name]
    r = run(name, scenario, law, t_final)
    assert r["status"] == "ok"
    n1 = x1norm(name, r["x"])
    # a small band near 0 by the end, and it stays there over the last second
    assert np.all(n1[r["t"] >= r["t"][-1] - 1.0] < 0.01), n1[-1]
    # the sampled loop is tame: one step of the switching term is well inside epsilon
    assert case.ctrl["mu"] * r["dt"] <= 0.25 * case.ctrl["epsilon"]
    assert np.all(np.isfinite(r["u"])) and np.max(np.abs(r["u"])) < 200


def test_reference_law_on_the_paper_plant_is_bounded_and_slower():
    ref = run("plasma_torch", "nominal", "reference", t_final=5.0)
    ada = run("plasma_torch", "nominal", "adaptive", t_final=5.0)
    assert ref["status"] == "ok" and np.all(np.abs(ref["x"]) < 5)
    assert np.all(ref["mode"] == 0)
    np.testing.assert_allclose(ref["s"][:, 0], ref["y"][:, 0] + ref["y"][:, 1], rtol=1e-15)  # zeta = x + y
    # k_{k+1} = k_k + dt rate |sigma_r,k|
    k = ref["vhat"]
    np.testing.assert_allclose(np.diff(k), 0.001 * 0.3 * np.abs(ref["sigma"][:-1, 0]), rtol=1e-9, atol=1e-15)
    # the paper's claim: the proposed law brings x1 into 0.01 earlier
    t_ref = ref["t"][np.flatnonzero(x1norm("plasma_torch", ref["x"]) >= 0.01)[-1]]
    t_ada = ada["t"][np.flatnonzero(x1norm("plasma_torch", ada["x"]) >= 0.01)[-1]]
    assert t_ada < t_ref


# ---------------------------------------------------------------------------
# Discrete-time semantics (CONTRACT.md section 3, steps 2 and 5)
# ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    "name,scenario,law",
    [("plasma_torch", "noise", "adaptive"), ("plasma_torch", "noise", "barrier"), ("dcmotor", "nominal", "barrier")],
)
def test_gain_and_mode_logic(name, scenario, law):
    case = CASES[name]
    ctrl = case.ctrl
    r = run(name, scenario, law, t_final=3.0)
    eps, Gamma, sf = ctrl["epsilon"], ctrl["Gamma"], ctrl["switch_fraction"]
    nsig = np.linalg.norm(r["sigma"], axis=1)
    mode, va, vhat, guard = r["mode"], r["va"], r["vhat"], r["guard"]
    assert mode[0] == (1 if law == "barrier" else 0) and va[0] == ctrl["va0"]
    for k in range(len(r["t"]) - 1):
        if mode[k] == 0:
            assert vhat[k] == va[k] and not guard[k]
            assert va[k + 1] == pytest.approx(va[k] + r["dt"] * Gamma * nsig[k], rel=1e-14)
            assert mode[k + 1] == int(nsig[k] <= sf * eps)
        else:
            assert va[k + 1] == va[k]
            assert guard[k] == (nsig[k] >= eps)
            if not guard[k]:
                assert vhat[k] == pytest.approx(nsig[k] / (eps - nsig[k]), rel=1e-14)
                assert mode[k + 1] == 1
            elif ctrl["guard"] == "readapt":
                assert vhat[k] == va[k] and mode[k + 1] == 0
            else:
                assert vhat[k] == ctrl["v_max"] and mode[k + 1] == 1
    # the integral of (12): I_{k+1} = I_k + dt sign(s_k)|s_k|^(a/b)
    a, b = ctrl["exponent"]
    spow = np.sign(r["s"]) * np.abs(r["s"]) ** (a / b)
    np.testing.assert_allclose(np.diff(r["I"], axis=0), r["dt"] * spow[:-1], rtol=1e-9, atol=1e-16)
    np.testing.assert_allclose(r["sigma"], r["s"] + ctrl["omega"] * r["I"], rtol=1e-15, atol=1e-15)
    if law != "barrier" or name == "plasma_torch":
        assert guard.any()


def test_switch_fraction_zero_never_switches():
    case = CASES["plasma_torch"]
    ctrl = dict(case.ctrl, switch_fraction=0.0)
    r = simulate(case.plant, ctrl, dict(case.scenarios["nominal"], t_final=0.5), "adaptive")
    assert np.all(r["mode"] == 0) and not r["switched"].any()
    assert summarize(r, ctrl)["switch_time"] is None
    assert np.all(np.diff(r["va"]) > 0)  # adaptive gain only: (23) integrates all the time


def test_summary_quantities():
    r = run("plasma_torch", "nominal", "adaptive", t_final=5.0)
    sm = summarize(r, PAPER.ctrl)
    assert sm["steps"] == 5000 and len(r["t"]) == 5000 and sm["status"] == "ok"
    k = int(round(sm["switch_time"] / 0.001))
    assert r["switched"][k] and r["mode"][k] == 0 and r["mode"][k + 1] == 1
    assert sm["final_state"] == list(r["x_final"])
    np.testing.assert_allclose(sm["ise"], 0.001 * np.sum(np.linalg.norm(r["x"], axis=1) ** 2))
    assert r["t"][1234] == 1234 * 0.001  # t_k computed from k


# ---------------------------------------------------------------------------
# Measurement noise
# ---------------------------------------------------------------------------


def test_noise_sequence_definition():
    scen = PAPER.scenarios["noise"]
    N, n = 20000, 3
    nz = noise_sequence(scen, N, n)
    r = 10  # sample_time / dt
    # exactly the draws of CONTRACT.md section 3
    draws = np.random.default_rng(1).standard_normal((math.ceil(N / r), n)) * math.sqrt(1e-4 / 0.01)
    np.testing.assert_array_equal(nz, draws[np.arange(N) // r])
    # piecewise constant over r samples, and changing at the block boundaries
    blocks = nz.reshape(N // r, r, n)
    assert np.all(blocks == blocks[:, :1, :])
    assert np.all(blocks[1:, 0, :] != blocks[:-1, 0, :])
    # the stated variance power / sample_time = 0.01 (6000 independent draws: 2% sd)
    var = np.var(blocks[:, 0, :])
    assert abs(var / 0.01 - 1) < 0.08
    assert abs(np.mean(blocks[:, 0, :])) < 4 * math.sqrt(0.01 / blocks[:, 0, :].size)


def test_noise_per_state_power_and_partial_last_block():
    scen = CASES["pendulum"].scenarios["noisy"]  # power = [1e-6, 4e-6], sample_time = 0.005, dt = 0.001
    N = 40003  # not a multiple of r = 5: ceil(N / r) draws, the last one partly used
    nz = noise_sequence(scen, N, 2)
    assert np.all(nz[-3:] == nz[-3])
    assert not np.all(nz[-4] == nz[-3])
    uniq = nz[::5]
    assert uniq.shape == (math.ceil(N / 5), 2)
    var = np.var(uniq, axis=0)
    np.testing.assert_allclose(var, [1e-6 / 0.005, 4e-6 / 0.005], rtol=0.06)


def test_controller_sees_the_measurement():
    r = run("plasma_torch", "noise", "adaptive", t_final=3.0)
    np.testing.assert_allclose(r["y"] - r["x"], r["noise"], rtol=0, atol=1e-15)
    assert np.any(r["noise"] != 0)
    # s_k is computed from y_k, not from x_k
    ctrl = PAPER.ctrl
    P = design_P(PAPER.plant, ctrl)
    y = r["y"]
    y1 = y[:, :2]
    phi = -0.1 * np.exp(-np.sum(y1**2, axis=1) / (0.4**2 + 0.2**2))
    C1 = np.array(ctrl["F"])[0][None, :] - phi[:, None] * (PAPER.plant.A12.T @ P)[0][None, :]
    np.testing.assert_allclose(r["s"][:, 0], np.sum(C1 * y1, axis=1) + y[:, 2], rtol=1e-12, atol=1e-14)
    # and the truth converges only to the noise level
    assert x1norm("plasma_torch", r["x"])[-1] < 0.1
