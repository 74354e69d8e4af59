"""A state-dependent input gain B(x) (CONTRACT.md 5.4), and the two-link arm of derivation/.

B may depend on the states and parameters (not u, w, t); every law uses B(y)^-1; B(x0) must be
nonsingular (exit 2) and a B(y_k) with rcond_1 < 1e-12 fails the run at sample k (exit 3). Checked
against the independent implementation on the paper plant with B = 1 + 0.5 x^2, on coupled4 with
B(q) (n = 4, m = 2) and on the arm (B = M(q)^-1, gravity in f, tracking with limits on both
torques); both engines bit for bit; export; sweeps.  The artifacts here skip `verify` (its checks
are verify's tests), so the module stays fast.
"""

from __future__ import annotations

import functools
import json
import subprocess
import sys

import numpy as np
import pytest

from conftest import ROOT, needs_cc, run_split, smcgen_run
from feature_helpers import compare, independent, same_bits
from plants import ARM, INPUT_GAIN_CASES, SPECS
from smcgen.core.errors import SpecError
from smcgen.engines.simulator import simulate

pytestmark = needs_cc


def _written(spec_path, folder):
    from smcgen.derivation.design import derive
    from smcgen.emit.codegen import write_artifacts
    from smcgen.model.spec import load_spec

    return write_artifacts(derive(load_spec(spec_path)), folder)


def _artifacts(spec_path, folder):
    from smcgen.runtime.loader import load_artifacts

    return load_artifacts(_written(spec_path, folder))


@pytest.fixture(scope="module")
def arts(tmp_path_factory):
    from smcgen.runtime.loader import load_artifacts

    # once per session, one part per spec: the xdist workers share the three derivations out (conftest)
    parts = [functools.partial(_written, c.spec) for c in INPUT_GAIN_CASES.values()]
    folders = run_split(tmp_path_factory, "input_gain_artifacts", [lambda base, f=f: f(base / "art") for f in parts])
    return {name: load_artifacts(folder) for name, folder in zip(INPUT_GAIN_CASES, folders, strict=True)}


@pytest.mark.parametrize("name", list(INPUT_GAIN_CASES))
def test_the_hand_written_plant_is_the_spec(arts, name):
    """rhs and B(x) of tests/plants.py against the generated plant and blocks, at random points."""
    art, p = arts[name], INPUT_GAIN_CASES[name].plant
    assert art.manifest["input_gain"] == "state-dependent"
    rv = art.resolve(None, next(iter(art.manifest.scenario_names)))
    rhs, blocks = art.function(f"{name}_rhs"), art.function(f"{name}_blocks")
    rng = np.random.default_rng(3)
    for _ in range(20):
        x, u, w = rng.normal(size=p.n), rng.normal(size=p.m), rng.normal(size=p.m)
        np.testing.assert_allclose(np.asarray(rhs(x, u, w, rv.p)).ravel(), p.rhs(x, u, w), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(np.asarray(blocks(x, rv.p)[2]), p.B_of_x(x), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(p.blocks_rhs(x, u, w), p.rhs(x, u, w), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("name", list(INPUT_GAIN_CASES))
def test_the_gate_memo_of_the_blocks_is_a_direct_evaluation(arts, name):
    """The gate evaluates A11, A12, B(x0) once per value of what they depend on (x, plant parameters):
    each memoised answer is the blocks function's own at that x0 and p, and another x0 is another B."""
    from smcgen.runtime.gate import resolver as gate

    art = arts[name]
    scen = next(iter(art.manifest.scenario_names))
    fn, on_x, on_p = gate._blocks_function(art.manifest)
    assert on_x.size > 0  # B depends on the state
    x0 = np.asarray(art.resolve(None, scen).scenario.x0, float)
    rng = np.random.default_rng(5)
    seen = set()
    for k in range(6):
        x = x0 + (0.05 * rng.normal(size=x0.size) if k % 2 else 0.0)
        rv = art.resolve(None, scen, x0=list(x))
        A11, A12, B, cond = gate._blocks(art.manifest, x, rv.p)
        direct = [np.asarray(M) for M in fn(x, rv.p)]
        for got, want in zip((A11, A12, B), direct, strict=True):
            assert np.array_equal(got.ravel(order="F"), want.ravel(order="F"))
        assert cond == np.linalg.cond(direct[2])
        seen.add(B.tobytes())
    assert len(seen) == 4  # x0 itself and three perturbed states


def test_the_arm_design_gives_M_back():
    """B = M(q)^-1 as written: the laws' B(y)^-1 is M(q), simplified, and gravity is in f (f(0) != 0)."""
    import sympy as sp

    from smcgen.derivation.design import derive
    from smcgen.model.spec import load_spec

    d = derive(load_spec(ARM.spec))
    a1, a2, a3 = (sp.Symbol(k, real=True) for k in ("a1", "a2", "a3"))
    q2 = sp.Symbol("q2", real=True)
    M = sp.Matrix([[a1 + 2 * a2 * sp.cos(q2), a3 + a2 * sp.cos(q2)], [a3 + a2 * sp.cos(q2), a3]])
    assert (d.B_inv - M).applyfunc(sp.simplify) == sp.zeros(2, 2)
    assert d.rf.A21 == sp.zeros(2, 2) and d.rf.A22 == sp.zeros(2, 2)
    f0 = d.rf.f.xreplace({s: 0 for s in d.spec.plant.x}).xreplace(d.spec.plant.parameter_values)
    np.testing.assert_allclose(np.array(f0, float).ravel(), ARM.plant.f(np.zeros(4)), rtol=1e-12)
    assert d.tracking is not None and d.tracking.f_tilde.shape == (2, 1)


CASES = [
    ("plasma_bx", "nominal", "adaptive", {}),
    ("plasma_bx", "abrupt", "fixed", {}),
    ("plasma_bx", "noise", "reference", {}),
    ("plasma_bx", "nominal", "super_twisting", {}),
    ("coupled4_bx", "nominal", "adaptive", {}),
    ("coupled4_bx", "nominal", "reference", {}),
    ("coupled4_bx", "nominal", "super_twisting", {"u_max": [3.0, 2.0], "plant_substeps": 2}),
    ("two_link_arm", "track", "adaptive", {}),
]


@pytest.mark.parametrize(("name", "scenario", "law", "extra"), CASES)
def test_matches_the_independent_implementation(arts, name, scenario, law, extra):
    c = INPUT_GAIN_CASES[name]
    t_final = 2.0
    ov = {"scenario.t_final": t_final, **{f"scenario.{k}": v for k, v in extra.items()}}
    res = simulate(arts[name], scenario, law, overrides=ov)
    mine = independent(c.plant, c.ctrl, dict(c.scenarios[scenario], t_final=t_final, **extra), law)
    compare(res, mine, {"u_cmd": (res.u_cmd, mine["u_cmd"])} if res.u_cmd is not None else None)


def test_loop_and_fused_agree_bit_for_bit(arts):
    for name, sc, law in (("coupled4_bx", "nominal", "super_twisting"), ("two_link_arm", "track", "adaptive")):
        ov = {"scenario.t_final": 1.0, "scenario.plant_substeps": 2}
        loop = simulate(arts[name], sc, law, overrides=ov)
        fused = simulate(arts[name], sc, law, overrides=ov, engine="fused")
        assert loop.ok
        same_bits(loop, fused, ("t", "x", "x_final", "u", "s", "sigma", "vhat", "mode"))


def test_the_arm_tracks_with_both_torques_limited(arts):
    res = simulate(arts["two_link_arm"], "track", "adaptive")
    s = res.summary()
    assert res.ok and res.limits == {"u_max": (60.0, 25.0), "du_max": (5.0, 5.0), "anti_windup": "freeze"}
    assert np.all(np.abs(res.u) <= [60.0, 25.0]) and 0 < s["saturated_fraction"] < 0.05
    assert np.any(res.u[:, 0] == 60.0) or np.any(res.u[:, 0] == -60.0)  # the limits bind
    e = res.error
    assert np.abs(e[5000:, :2]).max() < 5e-3  # joint error after 5 s, rad
    assert s["iae"] == pytest.approx(0.531, abs=1e-3)


def test_a_singular_gain_fails_the_run_at_its_sample(tmp_path):
    art = _artifacts(SPECS / "singular_bx.toml", tmp_path / "art")
    for engine in ("loop", "fused"):
        res = simulate(art, "nominal", "adaptive", engine=engine)
        assert res.failed_at == 84 and res.status.startswith(
            "failed: the input gain B(y) is singular at sample 84 (t = 0.084): reciprocal condition number in the "
            "1-norm 9.59e-13 < 1e-12"
        ), res.status
    from smcgen.engines.simulator import input_gain_rcond
    from smcgen.runtime.gate import rcond_1

    rc = input_gain_rcond(art, res.x, art.resolve().p)
    assert rc[0] > 1e-12 and np.all(np.diff(rc[:80]) < 0)
    B = np.array([[1.0, 1.0], [1.0, 1.0 + 1e-13]])
    assert rcond_1(B) == pytest.approx(1.0 / np.linalg.cond(B, 1), rel=1e-6) and rcond_1(np.ones((2, 2))) == 0.0
    r = smcgen_run(
        [sys.executable, "-m", "smcgen", "simulate", str(SPECS / "singular_bx.toml"), "--artifacts",
         str(tmp_path / "art"), "-o", str(tmp_path / "o")],
        capture_output=True, text=True, cwd=ROOT, check=False,
    )  # fmt: skip
    assert r.returncode == 3 and "the input gain B(y) is singular at sample 84" in r.stderr, r.stderr
    assert json.loads((tmp_path / "o" / "summary.json").read_text())["failed_at"] == 84


def test_export_matches_the_simulation(arts, tmp_path):
    from smcgen.apps.export import export_controller
    from test_export import _build, _run

    art = arts["coupled4_bx"]
    sim = simulate(art, "nominal", "adaptive", overrides={"scenario.t_final": 1.0})
    out = export_controller(art, tmp_path / "c4", "adaptive", "nominal", {"scenario.t_final": 1.0})
    assert _build(out, "coupled4_bx_adaptive").returncode == 0
    want = np.column_stack([sim.u, sim.u, sim.s, sim.sigma, sim.vhat, sim.mode, sim.guard, sim.switched])
    assert np.array_equal(_run(out, sim.x), want)
    # the arm: B(q), a reference and limits on both torques
    arm = arts["two_link_arm"]
    ov = {"scenario.t_final": 1.0}
    sim = simulate(arm, "track", "adaptive", overrides=ov)
    out = export_controller(arm, tmp_path / "arm", "adaptive", "track", ov)
    built = _build(out, "two_link_arm_adaptive")
    assert built.returncode == 0 and built.stderr == "", built.stderr
    rows = np.column_stack([sim.t, sim.x])
    text = "\n".join(" ".join(repr(float(v)) for v in row) for row in rows) + "\n"
    run = subprocess.run([str(out / "controller")], input=text, capture_output=True, text=True, check=True)
    got = np.loadtxt(run.stdout.splitlines(), ndmin=2)
    want = np.column_stack([sim.u, sim.u, sim.s, sim.sigma, sim.vhat, sim.mode, sim.guard, sim.switched, sim.u_cmd])
    assert np.array_equal(got, want)


def test_sweep(arts):
    from smcgen.apps.sweep import sweep

    art = arts["coupled4_bx"]
    runs = [{"x0": [0.3, -0.2, 0.0, 0.1]}, {"overrides": {"mu": 30.0, "scenario.t_final": 1.0}}]
    got = sweep(art, runs, workers=1, progress=False)
    for run, row in zip(runs, got, strict=True):
        s = simulate(art, "nominal", "adaptive", overrides=run.get("overrides"), x0=run.get("x0")).summary()
        assert row["status"] == "ok" and row["iae"] == s["iae"]


BAD_DYNAMICS = [
    ('"y", "z", "u**3 + w"', "plant.dynamics[2]: expected x2' affine in the inputs, with a gain B that does not "
     "depend on inputs or disturbances (form (2)), found d/du = [3*u**2]"),
    ('"y", "z", "u*w + w"', "plant.dynamics[2]: expected x2' affine in the inputs, with a gain B that does not "
     "depend on inputs or disturbances (form (2)), found d/du = [w]"),
    ('"y", "z", "(x - 0.4)*u + w"', "scenario.nominal.x0: expected an initial state at which the input gain B(x) "
     "is nonsingular (reciprocal condition number in the 1-norm >= 1e-12), found B(x0) = [[0]] with rcond 0"),
    ('"y", "z", "(x - x)*u + w"', "plant.dynamics: expected a nonsingular input matrix B, found B = [[0]] (singular)"),
]  # fmt: skip


@pytest.mark.parametrize(("dynamics", "message"), BAD_DYNAMICS, ids=["u3", "uw", "singular-at-x0", "zero"])
def test_bad_input_gains(dynamics, message):
    from smcgen.core._toml import read_toml
    from smcgen.model.spec import parse_spec

    raw = read_toml(ROOT / "derivation" / "plasma_torch.toml")
    raw["plant"]["dynamics"] = json.loads(f"[{dynamics}]")
    for sc in list(raw["scenario"])[1:]:
        raw["scenario"].pop(sc)
    with pytest.raises(SpecError) as err:
        parse_spec(raw)
    assert str(err.value) == message


def test_singular_at_an_overridden_x0_gets_the_same_message(arts):
    """B(x0) is checked by the gate too (a --set of x0): the spec path's message."""
    from smcgen.core._toml import read_toml
    from smcgen.model.spec import parse_spec

    raw = read_toml(SPECS / "singular_bx.toml")
    raw["scenario"]["nominal"]["x0"] = [2.0, 0.0, 0.0]
    with pytest.raises(SpecError) as spec_err:
        parse_spec(raw)
    art = _artifacts(SPECS / "singular_bx.toml", arts["plasma_bx"].folder.parent / "sing")
    with pytest.raises(SpecError) as gate_err:
        art.resolve("adaptive", "nominal", {"scenario.x0": [2.0, 0.0, 0.0]})
    assert str(spec_err.value) == str(gate_err.value)
    assert str(gate_err.value).startswith("scenario.nominal.x0: expected an initial state at which the input gain")


def test_the_arm_spec_simulates_through_the_command_line(arts, tmp_path):
    """`smcgen simulate derivation/two_link_arm.toml` (1 s), columns of a reference and of limits."""
    r = smcgen_run(
        [sys.executable, "-m", "smcgen", "simulate", str(ARM.spec), "--set", "scenario.t_final=1.0",
         "--artifacts", str(arts["two_link_arm"].folder), "-o", str(tmp_path / "o")],
        capture_output=True, text=True, cwd=ROOT, check=False,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    header = (tmp_path / "o" / "trajectory.csv").read_text().splitlines()[0].split(",")
    assert header == ["t", "q1", "q2", "dq1", "dq2", "ref_q1", "ref_q2", "ref_dq1", "ref_dq2", "u1", "u2",
                      "ucmd1", "ucmd2", "s1", "s2", "sigma1", "sigma2", "vhat", "mode"]  # fmt: skip
    assert json.loads((tmp_path / "o" / "summary.json").read_text())["status"] == "ok"
