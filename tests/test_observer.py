"""CONTRACT.md 5.10 ``[observer]``: the controller measures the outputs only and differentiates them.

Levant's differentiator (Livne-Levant discretisation, smcgen.model.observer) runs inside the generated
controller; here it is checked against tests/independent.py's own implementation along a simulated
run, the paper's plant measuring x only settles with an IAE within 2x of the full-state run, the
engines agree, the rows carry the estimates, and what the observer does not do is refused.
"""

from __future__ import annotations

import copy
import math
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

import independent as ind
import smcgen
from smcgen.core._toml import read_toml
from smcgen.core.errors import SpecError
from smcgen.engines.simulator import write_results
from smcgen.model.observer import gains
from smcgen.model.spec import parse_spec
from smcgen.verify import observer_differentiator_5_10
from smcgen.verify.artifacts import code_checks, memory_artifacts

ROOT = Path(__file__).resolve().parents[1]
SPECS = Path(__file__).parent / "specs"
XONLY = SPECS / "plasma_x_only.toml"
MOTOR = SPECS / "motor_physical.toml"


@pytest.fixture(scope="module")
def xonly() -> tuple:
    d = smcgen.derive(smcgen.load_spec(XONLY))
    art = memory_artifacts(d)
    return d, art, smcgen.simulate(art)


def test_gains_are_levants() -> None:
    for k in range(6):
        want = ind.levant_gains(k)  # for z_0 .. z_k
        got = gains(k)  # lt_0 .. lt_k, lt_(k-j) for z_j
        assert np.allclose([got[k - j] for j in range(k + 1)], want, rtol=1e-12, atol=0)
    assert np.allclose(ind.levant_gains(2), [2.0, 2.1213203, 1.1], atol=1e-6)
    assert np.allclose(ind.levant_gains(3), [3.0, 4.160168, 3.0594, 1.1], atol=1e-3)


def test_estimates_against_the_independent_differentiator(xonly: tuple) -> None:
    """The est_* rows are z-hat_k; z-hat_(k+1) = the independent step from z-hat_k, x_k and u_k."""
    d, _, res = xonly
    assert res.estimate_names == ["est_x", "est_x_d1", "est_x_d2"]
    E, X, U = res.estimates, res.x, res.u[:, 0]
    a, b, c = 5.0, 3.0, 0.1
    dt, L = res.dt, 20.0
    assert np.array_equal(E[0], [X[0, 0], 0.0, 0.0])  # started from the first measurement
    worst = 0.0
    for k in range(len(E) - 1):
        x, y, z = E[k]
        known = a * x - b * y - z - c * x * y - x**3 + U[k]  # the model's x''' at the estimate, w = 0
        nxt = ind.levant_step(E[k], X[k, 0], L, dt, known)
        worst = max(worst, float(np.max(np.abs(nxt - E[k + 1]) / (1.0 + np.abs(E[k + 1])))))
    assert worst <= 1e-12


def test_paper_plant_measuring_x_only_settles(xonly: tuple) -> None:
    """Noise-free: the verdict is settled and the IAE within 2x of the full-state run of the paper's spec."""
    _, _, res = xonly
    full = smcgen.simulate(memory_artifacts(smcgen.derive(smcgen.load_spec(ROOT / "derivation/plasma_torch.toml"))),
                           "nominal")  # fmt: skip
    s, f = res.summary(), full.summary()
    assert s["verdict"] == "settled" and f["verdict"] == "settled"
    assert s["iae"] <= 2.0 * f["iae"]
    assert np.max(np.abs(res.estimates[len(res.t) // 2 :, 0] - res.x[len(res.t) // 2 :, 0])) < 1e-3


def test_pure_levant_on_the_motor() -> None:
    """kind = "levant" (no model term): L bounds |theta'''| including the input; the motor settles on theta."""
    raw = read_toml(MOTOR)
    raw["observer"] = {"measured": ["theta"], "kind": "levant", "L": 300.0}
    res = smcgen.simulate(memory_artifacts(smcgen.derive(parse_spec(raw))))
    full = smcgen.simulate(memory_artifacts(smcgen.derive(smcgen.load_spec(MOTOR))))
    assert res.summary()["verdict"] == "settled"
    assert res.summary()["iae"] <= 2.0 * full.summary()["iae"]


def test_rows_carry_the_estimates(xonly: tuple, tmp_path: Path) -> None:
    _, _, res = xonly
    write_results(res, tmp_path)
    header = (tmp_path / "trajectory.csv").read_text().splitlines()[0].split(",")
    assert header == ["t", "x", "y", "z", "u1", "s1", "sigma1", "vhat", "mode", "est_x", "est_x_d1", "est_x_d2"]


def test_engines_agree_with_the_observer(xonly: tuple) -> None:
    _, art, res = xonly
    fused = smcgen.simulate(art, engine="fused")
    assert np.array_equal(fused.x, res.x) and np.array_equal(fused.estimates, res.estimates)


def _short(path: Path) -> dict:
    raw = copy.deepcopy(read_toml(path))
    for sc in raw["scenario"].values():
        sc["t_final"] = 1.0
    return raw


def test_code_checks_cover_the_observer() -> None:
    d = smcgen.derive(parse_spec(_short(XONLY)))
    checks = code_checks(d)
    assert not [(c.name, c.detail) for c in checks if not c.passed]
    assert next(c for c in checks if c.name == "code.controller").residual is not None


def test_differentiator_check_passes_and_can_fail(monkeypatch: pytest.MonkeyPatch) -> None:
    d = smcgen.derive(parse_spec(_short(XONLY)))
    c = observer_differentiator_5_10(d)
    assert c.passed, c.detail
    assert "order in dt 3.00, 2.00, 1.00" in c.detail
    import smcgen.model.observer as obs

    monkeypatch.setattr(obs, "LAMBDA", (1.1, 0.05, 0.05, 0.05, 0.05, 0.05))  # gains too small: no convergence
    assert not observer_differentiator_5_10(d).passed


@pytest.mark.parametrize(
    ("change", "expected"),
    [
        (lambda r: r["plant"].pop("output"), "observer: needs plant.output"),
        (lambda r: r["observer"].update(measured=["y"]), "observer.measured[0]: expected the output"),
        (lambda r: r["observer"].update(measured=["x", "y"]), "observer.measured: expected a list of 1"),
        (lambda r: r["observer"].update(L=-1), "observer.L: expected a positive number"),
        (lambda r: r["observer"].update(L=math.nan), "observer.L"),
        (lambda r: r["observer"].update(kind="luenberger"), "observer.kind: expected one of"),
        (lambda r: r["observer"].update(gain=3), "observer: unknown key 'gain'"),
        (lambda r: r["observer"].pop("L"), "observer.L: missing required key"),
        (lambda r: r["scenario"]["nominal"].update(u_max=[100.0]), "scenario.nominal.u_max: actuator limits"),
    ],
)
def test_refusals(change, expected: str) -> None:
    raw = read_toml(XONLY)
    change(raw)
    with pytest.raises(SpecError) as e:
        parse_spec(raw)
    assert expected in str(e.value), str(e.value)
    assert "\n" not in str(e.value)


def test_limits_by_override_refused(xonly: tuple) -> None:
    """The gate refuses actuator limits set by an override too (their log and the estimates' would overlap)."""
    _, art, _ = xonly
    with pytest.raises(SpecError, match="actuator limits are not supported with \\[observer\\]"):
        smcgen.simulate(art, overrides={"scenario.u_max": [100.0]})


def test_closed_loop_iosys_carries_the_observer(xonly: tuple) -> None:
    """python-control's closed loop (smcgen.control, CONTRACT 5.6) runs the differentiator in its controller
    state: its response is simulate's, the estimates included (measured on 1 s of the x-only paper plant)."""
    import control as ct

    from smcgen.control import closed_loop_iosys

    _, art, _ = xonly
    overrides = {"scenario.t_final": 1.0}
    sys_, x0 = closed_loop_iosys(art, "adaptive", "nominal", overrides)
    res = smcgen.simulate(art, "nominal", "adaptive", overrides=overrides)
    assert res.ok and res.estimates is not None
    out = ct.input_output_response(sys_, res.dt * np.arange(len(res.t) + 1), 0, x0)
    X = np.vstack([res.x, res.x_final])
    assert np.abs(out.outputs.T - X).max() <= 1e-9 * np.abs(X).max()
    # the differentiator's z-hat and its start flag are part of the loop's state, after the law's
    assert list(sys_.state_labels)[-4:] == [
        "controller_zhat_x", "controller_zhat_x_d1", "controller_zhat_x_d2", "controller_observer_started"
    ]  # fmt: skip


@pytest.mark.skipif(shutil.which(os.environ.get("CC", "cc")) is None, reason="no C compiler on this machine")
def test_exported_controller_runs_the_observer(tmp_path_factory: pytest.TempPathFactory, tmp_path: Path) -> None:
    """``smcgen export`` of the x-only paper plant: the exported C controller (its differentiator inside) in the
    export's host closed loop gives simulate's states and inputs exactly (measured: a difference of 0.0)."""
    from conftest import shared_artifacts
    from smcgen.apps.export import export_controller
    from smcgen.apps.export_targets import host_closed_loop
    from smcgen.engines.simulator import _disturbance_grid

    art = shared_artifacts(tmp_path_factory, XONLY)
    ov = {"scenario.t_final": 1.0}
    out = export_controller(art, tmp_path / "export", "adaptive", "nominal", ov)
    files = {f.name: f.read_bytes() for f in out.iterdir()}
    rv = art.resolve("adaptive", "nominal", ov)
    sc = rv.scenario
    N = int(sc.steps)
    W = _disturbance_grid(art, art.scenario("nominal"), N, sc.dt, substeps=int(sc.plant_substeps), theta=rv.theta)
    (tmp_path / "work").mkdir()
    X, U = host_closed_loop(files, "plasma_x_only_adaptive", art.manifest, int(sc.plant_substeps), np.asarray(W),
                            np.zeros((N, art.n)), np.asarray(sc.x0, float), rv.p, sc.dt, False, tmp_path / "work",
                            p_true=rv.p_true, delay=int(sc.delay), actuator_tau=sc.actuator_tau)  # fmt: skip
    sim = smcgen.simulate(art, "nominal", "adaptive", overrides=ov)
    assert sim.ok and sim.estimates is not None
    np.testing.assert_allclose(X[:-1], sim.x, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(U, sim.u, rtol=1e-12, atol=1e-12)


@pytest.mark.skipif(shutil.which(os.environ.get("CC", "cc")) is None, reason="no C compiler on this machine")
def test_closed_loop_fmu_runs_the_observer(tmp_path_factory: pytest.TempPathFactory, tmp_path: Path) -> None:
    """The closed-loop FMU of the x-only paper plant (its controller measures x and differentiates it), run by
    fmpy, the independent FMI implementation, gives simulate's states and input."""
    fmpy = pytest.importorskip("fmpy")
    from conftest import shared_artifacts
    from smcgen.apps.export import export_controller

    art = shared_artifacts(tmp_path_factory, XONLY)
    ov = {"scenario.t_final": 1.0}
    out = export_controller(art, tmp_path / "fmu", "adaptive", "nominal", ov, fmu=True)
    fmu = str(out / "plasma_x_only_adaptive_closed_loop.fmu")
    sim = smcgen.simulate(art, "nominal", "adaptive", overrides=ov)
    T = float(len(sim.t)) * sim.dt
    res = fmpy.simulate_fmu(fmu, stop_time=T, step_size=sim.dt, output_interval=sim.dt, output=["x", "y", "z", "u"])
    X = np.column_stack([res["x"], res["y"], res["z"]])
    np.testing.assert_allclose(X[:-1], sim.x, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(res["u"][:-1], sim.u[:, 0], rtol=1e-12, atol=1e-12)
