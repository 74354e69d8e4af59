"""CONTRACT.md 5.10: a plant in physical coordinates, put in normal form by its outputs (``plant.output``).

The DC motor with pendulum load written from physics (tests/specs/motor_physical.toml, states theta,
omega, i) must give the closed loop of the same motor put in normal form by hand
(tests/specs/motor_byhand.toml), with the same controller numbers, and of the independent NumPy
loop (tests/independent.py: the z-plant derived by hand below, the physical plant by RK4).  What
the normal form cannot do is refused with its reason: the cart-pole (relative degree 2 < 4, zero
dynamics named), no relative degree, a singular decoupling matrix, a reference.
"""

from __future__ import annotations

import copy
import math
import sys
from pathlib import Path

import numpy as np
import pytest

import independent as ind
import smcgen
from conftest import smcgen_run
from smcgen.core._toml import read_toml
from smcgen.core.errors import SpecError
from smcgen.model.spec import parse_spec
from smcgen.verify import normal_form_5_10, run_checks
from smcgen.verify.artifacts import code_checks, memory_artifacts
from smcgen.verify.base import LISTED

SPECS = Path(__file__).parent / "specs"
PHYS = SPECS / "motor_physical.toml"
BYHAND = SPECS / "motor_byhand.toml"
CARTPOLE = SPECS / "cartpole_output.toml"

# the motor's numbers (both specs)
J, b, Km, R, L, mgl = 0.01, 0.001, 0.05, 1.0, 0.05, 0.196


def _short(raw: dict, t_final: float = 2.0) -> dict:
    raw = copy.deepcopy(raw)
    for sc in raw["scenario"].values():
        sc["t_final"] = t_final
    return raw


@pytest.fixture(scope="module")
def runs() -> dict:
    out = {}
    for path in (PHYS, BYHAND):
        spec = smcgen.load_spec(path)
        d = smcgen.derive(spec)
        art = memory_artifacts(d)
        out[path.stem] = (spec, d, art, smcgen.simulate(art, "nominal"))
    return out


def test_physical_motor_is_the_by_hand_normal_form(runs: dict) -> None:
    """theta to 1e-6 over the run, u to 1e-4 of its peak, omega too, and the same controller numbers."""
    _, dp, ap, rp = runs["motor_physical"]
    _, dh, ah, rh = runs["motor_byhand"]
    assert rp.status == rh.status == "ok"
    assert rp.states == ["theta", "omega", "i"]  # rows record the physical plant's states
    assert np.max(np.abs(rp.x[:, 0] - rh.x[:, 0])) <= 1e-6
    assert np.max(np.abs(rp.x[:, 1] - rh.x[:, 1])) <= 1e-6
    assert np.max(np.abs(rp.u - rh.u)) <= 1e-4 * np.max(np.abs(rh.u))
    # the third state: i of the physical plant is alpha = theta'' of the by-hand one through T
    alpha = (Km * rp.x[:, 2] - b * rp.x[:, 1] + mgl * np.sin(rp.x[:, 0])) / J
    assert np.max(np.abs(alpha - rh.x[:, 2])) <= 1e-6 * max(1.0, np.max(np.abs(rh.x[:, 2])))
    # the same controller numbers: P and the whole parameter vector of every law
    assert np.array_equal(np.asarray(dp.lyap.P, float), np.asarray(dh.lyap.P, float))
    for law in dh.law_names:
        assert np.array_equal(
            ap.parameter_vector(law=law, scenario="nominal", force=True),
            ah.parameter_vector(law=law, scenario="nominal", force=True),
        )
    assert rp.summary()["verdict"] == rh.summary()["verdict"]


def _motor_zplant() -> ind.Plant:
    """The motor in z = (theta, theta', theta''), derived by hand (tests/specs/motor_byhand.toml's comment)."""
    A21 = [[R * mgl / (L * J), -R * b / (L * J) - Km**2 / (J * L) + mgl / J]]
    A22 = [[-R / L - b / J]]

    def r(z: np.ndarray) -> float:
        th, om, al = z
        return (
            -(R / L) * (al + (b / J) * om - (mgl / J) * math.sin(th))
            - Km**2 / (J * L) * om
            - (b / J) * al
            + (mgl / J) * math.cos(th) * om
        )

    def f(z: np.ndarray) -> np.ndarray:
        return np.array([r(z) - A21[0][0] * z[0] - A21[0][1] * z[1] - A22[0][0] * z[2]])

    def rhs(z: np.ndarray, u: np.ndarray, w: np.ndarray) -> np.ndarray:
        return np.array([z[1], z[2], r(z) + Km / (J * L) * u[0] + w[0]])

    return ind.Plant("motor_z", ["theta", "theta_d1", "theta_d2"], [[0, 1], [0, 0]], [[0], [1]], A21, A22,
                     [[Km / (J * L)]], f, rhs)  # fmt: skip


def _phys_rhs(x: np.ndarray, u: np.ndarray, w: np.ndarray) -> np.ndarray:
    th, om, i = x
    return np.array([om, (Km * i - b * om + mgl * math.sin(th)) / J, (u[0] - R * i - Km * om) / L + J / Km * w[0]])


def _T(x: np.ndarray) -> np.ndarray:
    th, om, i = x
    return np.array([th, om, (Km * i - b * om + mgl * math.sin(th)) / J])


def _T_inv(z: np.ndarray) -> np.ndarray:
    th, om, al = z
    return np.array([th, om, (J * al + b * om - mgl * math.sin(th)) / Km])


def test_physical_motor_against_the_independent_loop(runs: dict) -> None:
    spec, _, _, rp = runs["motor_physical"]
    raw = spec.raw
    c = raw["controller"]
    ctrl = {k: c[k] for k in c}
    sc = raw["scenario"]["nominal"]
    scen = {
        "t_final": sc["t_final"],
        "dt": sc["dt"],
        "x0": sc["x0"],
        "disturbance": lambda t: np.array([0.5 * math.sin(2 * t)]),
        "noise": None,
    }
    res = ind.simulate_normal_form(_motor_zplant(), ctrl, scen, _phys_rhs, _T, _T_inv)
    assert res["status"] == "ok"
    assert np.max(np.abs(rp.x[:, 0] - res["x_phys"][:, 0])) <= 1e-6
    assert np.max(np.abs(rp.u[:, 0] - res["u"][:, 0])) <= 1e-4 * np.max(np.abs(res["u"]))
    assert np.max(np.abs(rp.x[:, 2] - res["x_phys"][:, 2])) <= 1e-6 * max(1.0, np.max(np.abs(res["x_phys"][:, 2])))


def test_normal_form_found() -> None:
    spec = smcgen.load_spec(PHYS)
    nf = spec.normal
    assert nf is not None and nf.degrees == (3,)
    assert spec.plant.states == ("theta", "theta_d1", "theta_d2")
    assert nf.matched
    assert [str(e) for e in nf.T][:2] == ["theta", "omega"]
    # the by-hand spec has no output: nothing of this path
    assert smcgen.load_spec(BYHAND).normal is None


def test_checks_and_code_checks_pass() -> None:
    """The design checks (the two of 5.10 among them) and the code.* checks of the composed functions."""
    d = smcgen.derive(parse_spec(_short(read_toml(PHYS))))
    checks = {c.name: c for c in run_checks(d)}
    assert checks["normal_form_5_10"].passed, checks["normal_form_5_10"].detail
    assert checks["normal_form_region_5_10"].passed, checks["normal_form_region_5_10"].detail
    assert not [c.name for c in checks.values() if not c.passed]
    code = code_checks(d)
    bad = [(c.name, c.detail) for c in code if not c.passed]
    assert not bad
    assert {c.name for c in code if c.status != "skipped"} >= {"code.controller", "code.step", "code.rhs",
                                                                "code.blocks"}  # fmt: skip
    # a spec without plant.output does not list them
    dh = smcgen.derive(parse_spec(_short(read_toml(BYHAND))))
    assert not LISTED["normal_form_5_10"](dh) and not LISTED["normal_form_region_5_10"](dh)


def test_unmatched_disturbance_is_a_failed_design_check() -> None:
    """A load torque (w in the omega equation) reaches theta'' and theta''': not matched in z."""
    raw = _short(read_toml(PHYS))
    raw["plant"]["dynamics"] = ["omega", "(Km*i - b*omega + mgl*sin(theta) + w)/J", "(V - R*i - Km*omega)/L"]
    c = normal_form_5_10(smcgen.derive(parse_spec(raw)))
    assert not c.passed
    assert "not matched in z" in c.detail and "theta_d1'" in c.detail
    # a gain other than 1: w on the voltage, Km/(J L) w on theta'''
    raw["plant"]["dynamics"] = ["omega", "(Km*i - b*omega + mgl*sin(theta))/J", "(V - R*i - Km*omega + w)/L"]
    c = normal_form_5_10(smcgen.derive(parse_spec(raw)))
    assert not c.passed and "not matched in z" in c.detail


@pytest.mark.parametrize("output", ["x", "th"])
def test_cartpole_refused_with_relative_degree_and_zero_dynamics(output: str) -> None:
    raw = read_toml(CARTPOLE)
    raw["plant"]["output"] = [output]
    with pytest.raises(SpecError) as e:
        parse_spec(raw)
    msg = str(e.value)
    assert msg.startswith("plant.output: relative degree 2")
    assert "less than n = 4" in msg and "zero dynamics of dimension 2" in msg
    if output == "x":
        assert "th' = thd, thd' = g*sin(th)/l" in msg  # the pole, unstable, left to itself
    else:
        assert "x' = xd, xd' = 0" in msg  # the cart drifts
    assert "\n" not in msg


def test_cartpole_cli_exit_2() -> None:
    p = smcgen_run([sys.executable, "-m", "smcgen", "verify", str(CARTPOLE)], capture_output=True, text=True)
    assert p.returncode == 2
    assert p.stderr.count("\n") == 1 and "relative degree 2" in p.stderr and "Traceback" not in p.stderr


@pytest.mark.parametrize(
    ("change", "expected"),
    [
        ({"output": ["mgl"]}, "plant.output[0]: expected an expression in the states"),
        ({"output": ["theta", "omega"]}, "plant.output: expected 1 expression"),
        ({"output": "theta"}, "plant.output: expected a list"),
        ({"output": ["thta"]}, "plant.output[0]"),
        ({"dynamics": ["omega", "(Km*i - b*omega)/J", "(V*V - R*i)/L"]}, "affine in the inputs"),
        ({"dynamics": ["omega", "-b*omega/J", "(V - R*i)/L"]}, "has no relative degree"),
        ({"states": ["theta", "theta_d1", "i"], "dynamics": ["theta_d1", "(Km*i - b*theta_d1)/J", "(V - R*i)/L"]},
         "already a name of the plant"),
    ],
)  # fmt: skip
def test_refusals(change: dict, expected: str) -> None:
    raw = read_toml(PHYS)
    raw["plant"].update(change)
    with pytest.raises(SpecError, match=None) as e:
        parse_spec(raw)
    assert expected in str(e.value), str(e.value)


def test_singular_decoupling_refused() -> None:
    """Two outputs that are the same signal: the decoupling matrix is singular for every x."""
    raw = {
        "name": "twin",
        "plant": {
            "states": ["p1", "v1", "p2", "v2"],
            "inputs": ["u1", "u2"],
            "disturbances": ["w1", "w2"],
            "dynamics": ["v1", "u1 + u2 + w1", "v2", "u1 + u2 + w2"],
            "output": ["p1", "2*p1"],
        },
        "controller": {"law": "super_twisting", "F": [[1, 0], [0, 1]], "Q": [[1, 0], [0, 1]], "gamma": [0, 0],
                       "super_twisting": {"k1": 3, "k2": 5}},
        "scenario": {"nominal": {"t_final": 1.0, "dt": 0.01, "x0": [0.1, 0, 0, 0], "disturbance": ["0", "0"]}},
    }  # fmt: skip
    with pytest.raises(SpecError) as e:
        parse_spec(raw)
    assert "plant.output" in str(e.value) and "singular" in str(e.value)


def test_reference_refused() -> None:
    raw = read_toml(PHYS)
    raw["scenario"]["nominal"]["reference"] = ["0", "0", "0"]
    with pytest.raises(SpecError) as e:
        parse_spec(raw)
    assert str(e.value).startswith("scenario.nominal.reference: a reference is not supported with plant.output")


def test_default_x1_ref_is_in_z() -> None:
    """x1_ref defaults to the x1 part of z(x0) (here (0.5, 0)): the same p as the by-hand spec's default."""
    raw, rawh = read_toml(PHYS), read_toml(BYHAND)
    for r in (raw, rawh):
        r["controller"].pop("x1_ref", None)
        r["controller"]["gamma"] = [0.3]
    a = memory_artifacts(smcgen.derive(parse_spec(raw)))
    h = memory_artifacts(smcgen.derive(parse_spec(rawh)))
    assert np.array_equal(a.parameter_vector(scenario="nominal", force=True),
                          h.parameter_vector(scenario="nominal", force=True))  # fmt: skip


def test_two_outputs_with_and_without_observer() -> None:
    """m = 2: outputs p1 + p2 and p1 - p2 of two double integrators, chains (y1, y1_d1), (y2, y2_d1);
    the design checks and code checks pass, the loop settles (with the observer too)."""
    raw = {
        "name": "twin",
        "plant": {"states": ["p1", "v1", "p2", "v2"], "inputs": ["u1", "u2"], "disturbances": ["w1", "w2"],
                  "dynamics": ["v1", "u1 + (w1 + w2)/2", "v2", "u2 + (w1 - w2)/2"], "output": ["p1 + p2", "p1 - p2"]},
        "controller": {"law": "super_twisting", "F": [[2, 0], [0, 2]], "Q": [[1, 0], [0, 1]], "gamma": [0, 0],
                       "super_twisting": {"k1": 3, "k2": 5}},
        "scenario": {"nominal": {"t_final": 3.0, "dt": 0.001, "x0": [0.3, 0, 0.1, 0],
                                 "disturbance": ["0.1*sin(t)", "0"]}},
    }  # fmt: skip
    spec = parse_spec(raw)
    assert spec.plant.states == ("y1", "y2", "y1_d1", "y2_d1")
    assert spec.plant.dynamics_text[2:] == ("u1 + u2 + w1", "u1 - u2 + w2")
    for observer in (None, {"measured": ["p1 + p2", "p1 - p2"], "L": [5, 5], "kind": "levant_input"}):
        if observer is not None:
            raw["observer"] = observer
        d = smcgen.derive(parse_spec(raw))
        assert not [c.name for c in run_checks(d) + code_checks(d) if not c.passed]
        res = smcgen.simulate(memory_artifacts(d))
        assert res.summary()["verdict"] == "settled"
        assert (res.estimates is None) == (observer is None)
