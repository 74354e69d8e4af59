"""Plant sub-steps (CONTRACT.md 5.5): K RK4 steps of dt / K per controller sample, u held.

K = 1 is bit for bit the artifacts' own step; the loop and fused engines agree bit for bit for
every K (unrolled up to smcgen.engines.steps.UNROLL, rolled beyond); the run matches the independent
implementation on the paper plant and on coupled4 (n = 4, m = 2); export, sweeps and the gate.
"""

from __future__ import annotations

import sys

import numpy as np
import pytest

from conftest import PAPER_SPEC, ROOT, needs_cc, shared_artifacts, smcgen_run
from feature_helpers import compare, independent, same_bits
from plants import COUPLED4, PAPER
from smcgen.core.errors import SpecError
from smcgen.engines.simulator import simulate
from smcgen.engines.steps import UNROLL

pytestmark = needs_cc

SHORT = {"scenario.t_final": 1.0}


@pytest.fixture(scope="module")
def coupled4(tmp_path_factory):

    return shared_artifacts(tmp_path_factory, COUPLED4.spec)  # once per session (conftest)


def test_k1_is_the_artifacts_step_bit_for_bit(paper_artifacts, tmp_path):
    base = simulate(paper_artifacts, "noise_abrupt", "adaptive", overrides=SHORT)
    k1 = simulate(paper_artifacts, "noise_abrupt", "adaptive", overrides={**SHORT, "scenario.plant_substeps": 1})
    same_bits(base, k1)
    # a spec that writes plant_substeps = 1 gives the same bits
    from smcgen.build.pipeline import generate
    from smcgen.runtime.loader import load_artifacts

    text = PAPER_SPEC.read_text().replace("t_final = 20.0", "t_final = 1.0")
    text = text.replace(
        "[scenario.nominal]                  # section 4.2\n", "[scenario.nominal]\nplant_substeps = 1\n"
    )
    assert "plant_substeps = 1" in text
    spec = tmp_path / "k1.toml"
    spec.write_text(text)
    art = load_artifacts(generate(spec, tmp_path / "art", quiet=True))
    same_bits(simulate(paper_artifacts, "nominal", "adaptive", overrides=SHORT), simulate(art, "nominal", "adaptive"))


@pytest.mark.parametrize("K", [3, UNROLL + 4])
def test_loop_and_fused_agree_bit_for_bit(paper_artifacts, coupled4, K):
    for art, law, sc in ((paper_artifacts, "adaptive", "noise_abrupt"), (coupled4, "super_twisting", "nominal")):
        ov = {"scenario.t_final": 0.5, "scenario.plant_substeps": K}
        loop = simulate(art, sc, law, overrides=ov)
        fused = simulate(art, sc, law, overrides=ov, engine="fused")
        assert loop.ok and loop.plant_substeps == K and loop.summary()["plant_substeps"] == K
        same_bits(loop, fused)


@pytest.mark.parametrize(
    ("case", "scenario", "law", "K"),
    [
        ("paper", "abrupt", "adaptive", 5),
        ("paper", "noise", "fixed", 2),
        ("coupled4", "nominal", "adaptive", 3),
        ("coupled4", "nominal", "reference", UNROLL + 1),
        ("coupled4", "nominal", "super_twisting", 4),
    ],
)
def test_matches_the_independent_implementation(paper_artifacts, coupled4, case, scenario, law, K):
    art, c = (paper_artifacts, PAPER) if case == "paper" else (coupled4, COUPLED4)
    t_final = 6.0 if scenario == "abrupt" else 1.5  # abrupt: the change at t = 5 is in the run
    res = simulate(art, scenario, law, overrides={"scenario.t_final": t_final, "scenario.plant_substeps": K})
    mine = independent(c.plant, c.ctrl, dict(c.scenarios[scenario], t_final=t_final, plant_substeps=K), law)
    compare(res, mine)
    # and K changes the run (it is not silently ignored)
    k1 = simulate(art, scenario, law, overrides={"scenario.t_final": t_final})
    assert not np.array_equal(k1.x, res.x)


def test_disturbance_at_the_substep_times(paper_artifacts):
    """Row k holds w at (kK + j) h and (kK + j + 1/2) h, j < K, then (kK + K) h, h = dt / K."""
    from smcgen.engines.fused import disturbance_grid

    K, N, dt = 7, 50, 1e-3
    fn = paper_artifacts.scenario("abrupt")["function"]
    W = disturbance_grid(paper_artifacts).grid(fn, N, dt, substeps=K)
    assert W.shape == (N, 2 * K + 1)
    h = dt / K
    times = np.array([[(k * K + c / 2) * h if c % 2 == 0 else (k * K + (c - 1) / 2 + 0.5) * h for c in range(2 * K + 1)]
                      for k in range(N)])  # fmt: skip
    w = PAPER.scenarios["abrupt"]["disturbance"]
    want = np.array([[w(float(t))[0] for t in row] for row in times])
    np.testing.assert_allclose(W, want, rtol=1e-14, atol=1e-16)
    # K = 1 is the grid of section 3
    W1 = disturbance_grid(paper_artifacts).grid(fn, N, dt)
    assert np.array_equal(W1, disturbance_grid(paper_artifacts).grid(fn, N, dt, substeps=1))
    # the sample times are (kK) h here, k dt there: equal up to the rounding of h (the contract's multiples of h)
    np.testing.assert_allclose(W[:, [0, -1]], W1[:, [0, -1]], rtol=1e-12, atol=1e-16)


def test_export_matches_a_substepped_run(paper_artifacts, tmp_path):
    """The controller does not change with K: the exported C reproduces a K = 4 run's inputs bit for bit."""
    from smcgen.apps.export import export_controller
    from test_export import _build, _run

    ov = {"scenario.t_final": 0.5, "scenario.plant_substeps": 4}
    sim = simulate(paper_artifacts, "nominal", "adaptive", overrides=ov)
    out = export_controller(paper_artifacts, tmp_path / "e", "adaptive", "nominal", ov)
    assert _build(out, "plasma_torch_adaptive").returncode == 0
    got = _run(out, sim.x)
    want = np.column_stack([sim.u, sim.u, sim.s, sim.sigma, sim.vhat, sim.mode, sim.guard, sim.switched])
    assert np.array_equal(got, want)


def test_sweep_varies_the_substeps(paper_artifacts):
    from smcgen.apps.sweep import sweep

    runs = [{"overrides": {"scenario.plant_substeps": K, "scenario.t_final": 0.5}} for K in (1, 2, 8)]
    runs.append({"overrides": {"scenario.plant_substeps": 0}})
    got = sweep(paper_artifacts, runs, workers=1, progress=False, engine="fused")
    for run, row in zip(runs[:3], got[:3], strict=True):
        s = simulate(paper_artifacts, "nominal", "adaptive", overrides=run["overrides"]).summary()
        assert row["status"] == "ok" and row["iae"] == s["iae"] and row["final_state"] == s["final_state"]
    assert got[3]["status"].startswith("refused: scenario.nominal.plant_substeps: expected an integer >= 1")


BAD = [
    (0, "expected an integer >= 1 (RK4 steps of the plant per controller sample), found 0"),
    (-2, "expected an integer >= 1 (RK4 steps of the plant per controller sample), found -2"),
    (2.0, "expected an integer >= 1 (RK4 steps of the plant per controller sample), found float 2.0"),
    (True, "expected an integer >= 1 (RK4 steps of the plant per controller sample), found boolean True"),
    ("4", "expected an integer >= 1 (RK4 steps of the plant per controller sample), found string '4'"),
    (1000, "expected at most 10,000,000 plant steps t_final / dt * plant_substeps"),
]


@pytest.mark.parametrize(("value", "message"), BAD, ids=[repr(b[0]) for b in BAD])
def test_bad_plant_substeps(paper_artifacts, value, message):
    """One message, the same from a spec and from an override (exit 2 on the command line)."""
    from smcgen.core._toml import read_toml
    from smcgen.model.spec import parse_spec

    raw = read_toml(PAPER_SPEC)
    raw["scenario"]["nominal"]["plant_substeps"] = value
    with pytest.raises(SpecError) as spec_err:
        parse_spec(raw)
    with pytest.raises(SpecError) as gate_err:
        paper_artifacts.resolve("adaptive", "nominal", {"scenario.plant_substeps": value})
    assert str(spec_err.value) == str(gate_err.value)
    assert str(spec_err.value).startswith("scenario.nominal.plant_substeps: " + message), str(spec_err.value)


def test_bad_plant_substeps_on_the_command_line(tmp_path):
    r = smcgen_run(
        [sys.executable, "-m", "smcgen", "simulate", str(PAPER_SPEC), "--set", "scenario.plant_substeps=0",
         "--artifacts", str(tmp_path / "a"), "-o", str(tmp_path / "o")],
        capture_output=True, text=True, cwd=ROOT, check=False,
    )  # fmt: skip
    assert r.returncode == 2, r.stderr
    # the key is checked before the generation of the (new) folder, the number once, by the gate
    assert r.stderr.strip().splitlines()[-1] == (
        "smcgen: error: scenario.nominal.plant_substeps: expected an integer >= 1 (RK4 steps of the plant per "
        "controller sample), found 0"
    )
    assert not (tmp_path / "o").exists()
