"""``smcgen export`` carries the plant that is not the model (CONTRACT.md 5.8): the host closed loop of the
single-precision check and the closed-loop FMU simulate the true plant's parameters, the whole-sample delay and
the first-order actuator as ``smcgen simulate`` does, to the 1e-12 of tests/test_export_targets.py."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import needs_cc
from smcgen.apps.export import export_controller
from smcgen.engines.simulator import simulate

sys.path.insert(0, str(Path(__file__).resolve().parent))
pytestmark = needs_cc
P = "plasma_torch_adaptive"
#: the paper plant with c and a changed, two samples of delay and a 5 ms actuator, 1.5 s
MISMATCH = {"true_plant.c": 0.3, "true_plant.a": 6.0, "scenario.delay": 2, "scenario.actuator_tau": [0.005],
            "scenario.t_final": 1.5}  # fmt: skip

try:
    import fmpy  # noqa: F401

    HAS_FMPY = True
except ImportError:
    HAS_FMPY = False


def _host(art, tmp_path, overrides, scenario="nominal"):
    """host_closed_loop with the double export of ``overrides``' controller and the scenario's plant."""
    from smcgen.apps.export_targets import host_closed_loop
    from smcgen.engines.simulator import _disturbance_grid

    out = export_controller(art, tmp_path / "d", "adaptive", scenario, overrides)
    rec = json.loads((out / "export.json").read_text())
    files = {f.name: f.read_bytes() for f in out.iterdir()}
    rv = art.resolve("adaptive", scenario, overrides)
    sc = rv.scenario
    N = int(sc.steps)
    W = _disturbance_grid(art, art.scenario(scenario), N, sc.dt, substeps=int(sc.plant_substeps), theta=rv.theta)
    (tmp_path / "w").mkdir()
    X, U = host_closed_loop(files, P, art.manifest, int(sc.plant_substeps), np.asarray(W), np.zeros((N, art.n)),
                            np.asarray(sc.x0, float), rv.p, sc.dt, False, tmp_path / "w", p_true=rv.p_true,
                            delay=int(sc.delay), actuator_tau=sc.actuator_tau)  # fmt: skip
    return rec, X, U


@pytest.mark.parametrize(
    "overrides",
    [
        MISMATCH,
        {"true_plant.c": 0.3, "scenario.t_final": 1.0},  # the true plant alone
        {"scenario.delay": 3, "scenario.t_final": 1.0, "scenario.plant_substeps": 2},  # the delay alone, K = 2
        {"scenario.actuator_tau": [0.01], "scenario.t_final": 1.0, "scenario.u_max": [40.0]},  # actuator, limits
    ],
    ids=["all", "true_plant", "delay_K2", "actuator_limits"],
)
def test_host_closed_loop_carries_the_true_plant(paper_artifacts, tmp_path, overrides):
    rec, X, U = _host(paper_artifacts, tmp_path, overrides)
    sim = simulate(paper_artifacts, "nominal", "adaptive", overrides=overrides)
    assert rec["plant"] == json.loads(json.dumps(sim.plant))  # export.json says which plant the closed loops simulate
    np.testing.assert_allclose(X[:-1], sim.x, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(X[-1], sim.x_final, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(U, sim.u, rtol=1e-12, atol=1e-12)
    # and it is not the model's run: the harness did simulate the other plant
    model = simulate(
        paper_artifacts, "nominal", "adaptive", overrides={"scenario.t_final": overrides["scenario.t_final"]}
    )
    assert np.max(np.abs(sim.x - model.x)) > 1e-6


def test_host_closed_loop_matches_the_independent_implementation(paper_artifacts, tmp_path):
    """The exported controller with the harness's true plant, delay and actuator against tests/independent.py
    (CONTRACT.md 5.8 written out by hand in NumPy): the first 200 samples to 1e-7, the run (up to a decision of
    the controller within 1e-9 of flipping) to 1e-6, as tests/test_true_plant.py holds simulate to it."""
    import math

    from independent import simulate_true_plant
    from plants import CASES

    _, X, U = _host(paper_artifacts, tmp_path, MISMATCH)

    def rhs(x, u, w, a=6.0, b=3.0, c=0.3):
        X_, Y, Z = x
        return np.array([Y, Z, a * X_ - b * Y - Z - c * X_ * Y - X_**3 + u[0] + w[0]])

    case = CASES["plasma_torch"]
    scen = dict(case.scenarios["nominal"], t_final=MISMATCH["scenario.t_final"])
    ref = simulate_true_plant(case.plant, case.ctrl, scen, rhs, 2, np.array([0.005]), "adaptive")
    assert ref["status"] == "ok" and math.isfinite(float(np.abs(X).max()))
    scale = np.maximum(np.abs(ref["x"]), 1e-3).max()
    np.testing.assert_allclose(X[:200], ref["x"][:200], rtol=1e-7, atol=1e-7 * scale)
    np.testing.assert_allclose(U[:200], ref["u"][:200], rtol=1e-7, atol=1e-7 * max(1.0, np.abs(ref["u"]).max()))
    close = np.flatnonzero(ref["margin"] < 1e-9)
    stop = int(close[0]) if close.size else len(ref["t"])
    assert stop > 200
    np.testing.assert_allclose(X[:stop], ref["x"][:stop], rtol=1e-6, atol=1e-6 * scale)


def test_export_without_the_keys_records_no_plant(paper_artifacts, tmp_path):
    out = export_controller(paper_artifacts, tmp_path / "e", "adaptive")
    assert "plant" not in json.loads((out / "export.json").read_text())


def test_single_precision_check_runs_the_true_plant(paper_artifacts, tmp_path):
    out = export_controller(paper_artifacts, tmp_path / "s", "adaptive", "nominal", MISMATCH, precision="single")
    chk = json.loads((out / "export.json").read_text())["single_precision_check"]
    sim = simulate(paper_artifacts, "nominal", "adaptive", overrides=MISMATCH)
    assert chk["double"]["final_state"] == sim.x_final.tolist()  # the double reference is the mismatched run
    assert 0 < chk["max_abs_state_deviation"] < 1e-3  # float against double on the same (true) plant


@pytest.mark.skipif(not HAS_FMPY, reason="fmpy is not installed (pip install fmpy; .ci/run installs it)")
def test_closed_loop_fmu_carries_the_true_plant(paper_artifacts, tmp_path):
    from fmpy import read_model_description, simulate_fmu

    out = export_controller(paper_artifacts, tmp_path / "f", "adaptive", "nominal", MISMATCH, fmu=True)
    fmu = str(out / f"{P}_closed_loop.fmu")
    rec = json.loads((out / "export.json").read_text())["fmu"]["closed_loop"]
    assert rec["plant"]["delay"] == 2 and rec["plant"]["parameters"][-1] == "scenario.actuator_tau[1]"
    v = {x.name: x for x in read_model_description(fmu).modelVariables}
    assert float(v["true_plant.c"].start) == 0.3 and float(v["plant.c"].start) == 0.1
    assert float(v["scenario.actuator_tau[1]"].start) == 0.005
    sim = simulate(paper_artifacts, "nominal", "adaptive", overrides=MISMATCH)
    T = float(len(sim.t)) * 1e-3
    res = simulate_fmu(fmu, stop_time=T, step_size=1e-3, output_interval=1e-3, output=["x", "y", "z", "u", "sigma1"])
    X = np.column_stack([res["x"], res["y"], res["z"]])
    np.testing.assert_allclose(X[:-1], sim.x, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(X[-1], sim.x_final, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(res["u"][:-1], sim.u[:, 0], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(res["sigma1"][:-1], sim.sigma[:, 0], rtol=1e-12, atol=1e-12)
    # the true plant and the actuator are tunable in the FMU: the same as simulate with those overrides
    ov = {**MISMATCH, "true_plant.c": 0.5, "scenario.actuator_tau": [0.002]}
    sim2 = simulate(paper_artifacts, "nominal", "adaptive", overrides=ov)
    res2 = simulate_fmu(fmu, stop_time=T, step_size=1e-3, output_interval=1e-3, output=["x", "y", "z"],
                        start_values={"true_plant.c": 0.5, "scenario.actuator_tau[1]": 0.002})  # fmt: skip
    X2 = np.column_stack([res2["x"], res2["y"], res2["z"]])
    np.testing.assert_allclose(X2[:-1], sim2.x, rtol=1e-12, atol=1e-12)
    assert np.max(np.abs(X2[:-1] - X[:-1])) > 1e-6
