"""switching = "implicit" (issue 24, CONTRACT.md 5.11): the backward-Euler multiplier of docs/laws.md (I1)-(I7).

Against the plain-NumPy loop of tests/independent.py (``simulate_implicit``), the acceptance numbers of the
issue on the paper's scenario 1, loop against fused, the finite reaching of the disturbance-free loop, the
bound |sigma| = O(dt sup|w|), verify's check against a planted wrong multiplier, spec rules and export.
"""

from __future__ import annotations

import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from conftest import HAS_CC, shared_artifacts
from independent import (
    implicit_channel_multiplier,
    implicit_multiplier,
    implicit_super_twisting,
    simulate_implicit,
)
from plants import COUPLED4, PAPER
from smcgen.core.errors import SpecError
from smcgen.engines.simulator import simulate

ROOT = Path(__file__).resolve().parents[1]
IMPLICIT = {"switching": "implicit"}


def _independent(case, scenario: str, law: str, t_final: float) -> dict:
    scen = dict(case.scenarios[scenario], t_final=t_final)
    return simulate_implicit(case.plant, case.ctrl, scen, law)


def _close(a: np.ndarray, b: np.ndarray, tol: float) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.max(np.abs(a - b)) / (1.0 + np.max(np.abs(b))))


# ------------------------------------------------------------------ the multiplier, by its definition


def test_independent_multiplier_solves_the_inclusion():
    """The NumPy multiplier: sigma+ = sigma - layer lam is 0 inside the layer, lam its unit vector outside."""
    rng = np.random.default_rng(5)
    for _ in range(200):
        sig = rng.standard_normal(rng.integers(1, 4)) * 10 ** rng.uniform(-3, 1)
        layer = 10 ** rng.uniform(-2, 0)
        lam = implicit_multiplier(sig, layer)
        nxt = sig - layer * lam
        assert np.linalg.norm(lam) <= 1 + 1e-12
        if np.linalg.norm(nxt) > 1e-12:
            np.testing.assert_allclose(lam, nxt / np.linalg.norm(nxt), atol=1e-12)
    lam = implicit_channel_multiplier(np.array([0.05, -3.0]), np.array([0.1, 0.1]))
    np.testing.assert_allclose(lam, [0.5, -1.0])


def test_independent_super_twisting_step_is_the_backward_euler_step():
    """(I5): s+ = s + dt(-k1 sig(s+)^(1/2) + z+), z+ = z - dt k2 lam, lam in Sgn(s+), for both cases."""
    dt, k1, k2 = 0.01, 10.0, 40.0
    for s0, z0 in ((0.5, 0.0), (-0.2, 1.0), (1e-4, 0.0), (0.0, 0.3)):
        s, z = np.array([s0]), np.array([z0])
        v, z_next, s_next = implicit_super_twisting(s, z, dt, k1, k2)
        np.testing.assert_allclose(s_next, s + dt * v, atol=1e-15)
        lam = (z - z_next) / (dt * k2)
        assert abs(lam[0]) <= 1 + 1e-12
        if s_next[0] != 0:
            assert lam[0] == pytest.approx(math.copysign(1.0, s_next[0]))


# ------------------------------------------------------------------ the toolchain against the independent loop


@pytest.mark.parametrize("law", ["adaptive", "fixed", "barrier", "reference", "super_twisting"])
def test_paper_implicit_matches_the_independent_loop(paper_artifacts, law):
    """2 s of the paper's nominal scenario with switching = implicit, every law, sample by sample."""
    if law not in paper_artifacts.laws and law != "barrier":
        pytest.skip(f"no law {law}")
    res = simulate(paper_artifacts, "nominal", law, engine="loop", overrides={**IMPLICIT, "scenario.t_final": 2.0})
    ref = _independent(PAPER, "nominal", law, 2.0)
    assert res.status == "ok"
    assert _close(res.x, ref["x"], 0) <= 1e-8
    assert _close(res.u, ref["u"], 0) <= 1e-7
    assert _close(res.sigma, ref["sigma"], 0) <= 1e-8
    assert _close(res.x_final, ref["x_final"], 0) <= 1e-8


@pytest.mark.parametrize("law", ["adaptive", "reference", "super_twisting"])
def test_two_input_plant_uses_the_unit_ball(tmp_path_factory, law):
    """m = 2 (coupled4): the proposed laws' multiplier is the projection on the unit ball, per channel for [1]."""
    art = shared_artifacts(tmp_path_factory, COUPLED4.spec)
    res = simulate(art, "nominal", law, overrides={**IMPLICIT, "scenario.t_final": 1.0})
    ref = _independent(COUPLED4, "nominal", law, 1.0)
    assert res.status == "ok"
    assert _close(res.x, ref["x"], 0) <= 1e-8
    assert _close(res.u, ref["u"], 0) <= 1e-7


def test_loop_and_fused_give_the_same_bits(paper_artifacts):
    """The native loop compiles switching code 3 in (specialise): the same numbers as the fused engine."""
    ov = {**IMPLICIT, "scenario.t_final": 1.0}
    a = simulate(paper_artifacts, "abrupt", "adaptive", engine="loop", overrides=ov)
    b = simulate(paper_artifacts, "abrupt", "adaptive", engine="fused", overrides=ov)
    assert np.array_equal(a.x, b.x) and np.array_equal(a.u, b.u) and np.array_equal(a.sigma, b.sigma)


# ------------------------------------------------------------------ what the issue asks of the closed loop


def test_scenario_1_at_1ms_tv_is_below_one_percent_of_sgn_and_10ms_settles(paper_artifacts):
    """Done-when of issue 24: TV(u) <= 1 % of sgn's, residual |x1| no worse; at 10 ms the loop still settles."""
    from smcgen.core.metrics import run_metrics

    sgn = run_metrics(simulate(paper_artifacts, "nominal", "adaptive", engine="fused"))
    imp = run_metrics(simulate(paper_artifacts, "nominal", "adaptive", engine="fused", overrides=IMPLICIT))
    assert imp["control_total_variation"] <= 0.01 * sgn["control_total_variation"]
    assert imp["residual_x1"] <= sgn["residual_x1"]
    slow = simulate(paper_artifacts, "nominal", "adaptive", engine="fused", overrides={**IMPLICIT, "scenario.dt": 0.01})
    m10 = run_metrics(slow)
    assert slow.status == "ok" and m10["residual_x1"] < 0.01 * np.linalg.norm(slow.x[0, :2])


def _after_layer(res, mu: float) -> np.ndarray:
    ns = np.linalg.norm(res.sigma, axis=1)
    inside = ns <= res.dt * (res.vhat + mu)
    k = int(np.argmax(inside))
    assert inside.any()
    return ns[k + 2 :]


def test_sigma_reaches_zero_in_finitely_many_samples_without_disturbance(tmp_path_factory):
    """Nominal loop, w = 0: sigma enters the layer in <= |sigma_0|/(dt mu) + 1 samples and then stays at the
    O(dt^2) level of the explicit-Euler prediction's error (the plant is RK4), far below the sgn loop's band."""
    text = (ROOT / "derivation" / "plasma_torch.toml").read_text().replace('"0.2*sin(1.5*pi*t)"', '"0"')
    art = shared_artifacts(tmp_path_factory, ROOT / "derivation" / "plasma_torch.toml", text)
    mu = 150.0
    for dt in (0.001, 0.01):
        ov = {**IMPLICIT, "scenario.dt": dt, "scenario.t_final": 2.0}
        res = simulate(art, "nominal", "fixed", engine="fused", overrides=ov)
        ns = np.linalg.norm(res.sigma, axis=1)
        k = int(np.argmax(ns <= dt * (res.vhat + mu)))
        assert k <= ns[0] / (dt * mu) + 1
        after = ns[k + 1 :]
        # measured: about 24 dt^2 at dt = 10, 1, 0.1 ms (60 dt^2 at the landing sample of 1 ms)
        assert after.max() <= 100 * dt**2 and after[5:].max() <= 30 * dt**2, (dt, after.max() / dt**2)
        sgn = simulate(art, "nominal", "fixed", engine="fused", overrides={"scenario.dt": dt, "scenario.t_final": 2.0})
        assert after.max() < 1e-2 * np.linalg.norm(sgn.sigma, axis=1)[k + 1 :].max()


def test_the_known_bound_dt_sup_w_after_reaching(paper_artifacts):
    """|sigma| <= dt sup|w| + O(dt^2) after reaching (the prediction misses only the disturbance's integral)."""
    for scen, wmax in (("nominal", 0.2), ("abrupt", 7.5)):
        for dt in (0.001, 0.0001):
            res = simulate(paper_artifacts, scen, "adaptive", engine="fused", overrides={**IMPLICIT, "scenario.dt": dt})
            after = _after_layer(res, 150.0)
            assert after.max() <= dt * wmax * 1.05 + 30 * dt**2, (scen, dt, after.max() / (dt * wmax))


# ------------------------------------------------------------------ verify, rules, export


def test_verify_catches_a_planted_wrong_multiplier(paper_spec, monkeypatch):
    """implicit_inclusion_5_11 passes on the design and fails with the layer doubled (the mutation suite has it too)."""
    import smcgen.laws.symbolic as sym
    from smcgen.derivation.design import derive
    from smcgen.verify.implicit import implicit_inclusion_5_11

    good = implicit_inclusion_5_11(derive(paper_spec))
    assert good.passed, good.detail
    right = sym.implicit_ball
    monkeypatch.setattr(sym, "implicit_ball", lambda sigma, layer: right(sigma, 2 * layer))
    bad = implicit_inclusion_5_11(derive(paper_spec))
    assert not bad.passed and "misses its inclusion" in bad.detail


def test_implicit_needs_no_boundary_layer_and_unknown_switching_is_refused(paper_artifacts):
    from smcgen.core.rules import SWITCHINGS

    assert "implicit" in SWITCHINGS
    paper_artifacts.resolve("adaptive", "nominal", IMPLICIT)  # no boundary_layer asked for
    with pytest.raises(SpecError, match=r"controller\.switching"):
        paper_artifacts.resolve("adaptive", "nominal", {"switching": "backward"})
    with pytest.raises(SpecError, match="boundary_layer"):
        paper_artifacts.resolve("adaptive", "nominal", {"switching": "sat"})


@pytest.mark.skipif(not HAS_CC, reason="no C compiler on this machine")
def test_export_with_implicit_computes_what_simulate_computes(paper_artifacts, tmp_path):
    """`export` with switching = implicit: the standalone C gives the simulation's u bit for bit."""
    from smcgen.apps.export import STRICT_FLAGS, SUPPRESSIONS, export_controller

    out = export_controller(paper_artifacts, tmp_path / "e", "adaptive", overrides=IMPLICIT)
    cc = shutil.which("cc") or "cc"
    prefix = "plasma_torch_adaptive"
    build = subprocess.run(
        [cc, *STRICT_FLAGS, *SUPPRESSIONS, "-O2", f"{prefix}.c", f"{prefix}_casadi.c", "example_main.c", "-lm",
         "-o", "controller"],
        cwd=out, capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert build.returncode == 0, build.stderr
    sim = simulate(paper_artifacts, "nominal", "adaptive", overrides={**IMPLICIT, "scenario.t_final": 1.0})
    text = "\n".join(" ".join(repr(float(v)) for v in row) for row in sim.x) + "\n"
    run = subprocess.run([str(out / "controller")], input=text, capture_output=True, text=True, check=True)
    got = np.loadtxt(run.stdout.splitlines(), ndmin=2)
    assert np.array_equal(got[:, 0], sim.u[:, 0])


def test_chattering_study_writes_its_table_and_figure(paper_artifacts, tmp_path):
    """The study of `smcgen paper` on one scenario and dt = 10 ms: four rows, the sweep's layers, the files."""
    import json

    from smcgen.apps.paper.chattering import LAYERS, chattering_study, write_chattering

    st = chattering_study(paper_artifacts, scenarios=("nominal",), dts=(0.01,))
    assert [r["switching"] for r in st.rows] == ["sign", "sat", "tanh", "implicit"]
    assert set(st.layers["0.01"].values()) <= set(LAYERS)
    by = {r["switching"]: r for r in st.rows}
    assert by["implicit"]["control_total_variation"] < 1e-2 * by["sign"]["control_total_variation"]
    assert by["implicit"]["bound_ratio"] < 2.0 < by["sign"]["bound_ratio"]
    write_chattering(tmp_path, st)
    assert (tmp_path / "figures" / "chattering.png").stat().st_size > 10_000
    assert "| nominal | 10 | implicit |" in (tmp_path / "chattering.md").read_text()
    assert json.loads((tmp_path / "chattering.json").read_text())["headline"]["implicit_10ms"]["status"] == "ok"
